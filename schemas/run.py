"""The run config: fixed sections plus ``experiment``, ``model`` and ``backend`` from a registry.

A ``model.retrieval`` section ``{name: radius, radius: 0.001}`` is validated
by the ``Params`` model of the strategy registered as ``radius``, a
``backend`` section by the ``Params`` model of its backend, a ``model``
section by its model's (``name``, default ``casml``), and the ``experiment``
section by its experiment kind's ``Section``, so every plugin contribution
(and its parameters) appears in the config schema.  :func:`build_run_config`
builds the classes for one registry and caches them by its contents;
``casml.schemas.RunConfig`` is the class of the built-in registry.
"""

from __future__ import annotations

import copy
import inspect
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Optional, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    SerializerFunctionWrapHandler,
    Tag,
    create_model,
    field_serializer,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError
from typing_extensions import TypeAliasType

from casml.learner.presets import DEFAULT_PRESET, PRESETS, apply_preset, preset_sections
from casml.learner.strategies import STRATEGY_KINDS, Strategy
from casml.registry import registry_of
from casml.schemas.sections import (
    ConfigBool,
    ConfigInt,
    ExecutorConfig,
    LoggingConfig,
    PoliciesConfig,
    Section,
    field_error,
    strict_scalars,
)
from casml.schemas.unions import _TAGS, tagged_union

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = [
    "DEFAULT_BACKEND",
    "DEFAULT_MODEL",
    "RunConfigBase",
    "backend_section",
    "build_model_config",
    "build_run_config",
    "default_strategy_names",
    "generated_class",
    "output_problem",
    "strategy_section",
]

DEFAULT_BACKEND = "mujoco"
"""The backend of a config without a ``backend`` section (for kinds that use one)."""

DEFAULT_MODEL = "casml"
"""The model of a ``model`` section without ``name``."""


PUBLIC_MODULE = "casml.schemas"

# every generated class of the default manager's schema, by name (for pickle)
_PUBLIC: dict[str, type[BaseModel]] = {}


def _camel(name: str) -> str:
    return "".join(part[:1].upper() + part[1:] for part in re.split(r"[^0-9A-Za-z]+", name) if part)


def _summary(obj: object) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


def default_strategy_names() -> dict[str, str]:
    """The strategy of each kind a model section defaults to: the default preset's."""
    sections = preset_sections(DEFAULT_PRESET)
    return {kind: sections[kind]["name"] for kind in STRATEGY_KINDS}


def _strict_fields(params: type[BaseModel]) -> dict[str, Any]:
    """The fields of a ``Params`` model redeclared with strict scalars, for its config section.

    A strategy's or backend's own ``Params`` may coerce (``true`` to 1, ``'5'``
    to 5); in a config that is a mistake, so the section that subclasses it
    redeclares each int, float and bool field with
    :func:`~casml.schemas.sections.strict_scalars`, keeping its default,
    constraints and description.
    """
    fields: dict[str, Any] = {}
    for field_name, info in params.model_fields.items():
        strict = strict_scalars(info.annotation)
        if strict is not info.annotation:
            fields[field_name] = (strict, copy.copy(info))
    return fields


def strategy_section(kind: str, cls: type[Strategy], plugin: str = "casml") -> type[BaseModel]:
    """The config section of one strategy: its ``Params`` model plus ``name``.

    Parameters
    ----------
    kind : str
        One of ``casml.learner.strategies.STRATEGY_KINDS``.
    cls : type of Strategy
        The registered class.
    plugin : str
        The plugin that registered it (named in the description).

    Returns
    -------
    type of pydantic.BaseModel
        A subclass of ``cls.Params`` with a ``name`` field that must equal ``cls.name``.
    """
    params = cls.Params
    if "name" in params.model_fields:
        raise ValueError(
            f"{kind} strategy {cls.name!r} (plugin {plugin!r}): its Params model may not have a "
            "field called 'name', which selects the strategy in a config"
        )
    name_field: Any = (
        Literal[cls.name],
        Field(
            cls.name,
            description=f"Selects the {kind} strategy {cls.name!r} (plugin {plugin!r}).",
        ),
    )
    section: type[BaseModel] = create_model(
        f"{_camel(kind)}{_camel(cls.name)}Section",
        __base__=params,
        __doc__=_summary(cls) or f"The {kind} strategy {cls.name!r}.",
        __module__=PUBLIC_MODULE,
        **_strict_fields(params),
        name=name_field,
    )
    return section


class CASMLModelSection(Section):
    """Base of the ``casml`` model's section: the preset applied, ``revision: null`` left out.

    ``preset`` (default ``default``) gives every strategy section the config
    leaves out; a section without ``name`` changes the preset's parameters
    (:func:`casml.learner.presets.apply_preset`).  The dump holds every
    section and no ``preset``, so it rebuilds the same model under any preset.
    ``revision: null`` is left out of the dump, so a config without revision
    dumps (and hashes: a run folder's ``config_hash``) exactly as before the
    revision kind existed, and a resumed run of an older config finds its units.
    """

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        preset = data.get("preset", DEFAULT_PRESET)
        if not isinstance(preset, str) or preset not in PRESETS:
            return data  # the preset field reports it
        sections = preset_sections(preset)
        return {
            **data,
            **{kind: apply_preset(kind, data.get(kind), sections) for kind in STRATEGY_KINDS},
        }

    @model_serializer(mode="wrap")
    def _no_revision(self, handler: SerializerFunctionWrapHandler) -> Any:
        data = handler(self)
        if isinstance(data, dict) and "revision" in data and data["revision"] is None:
            del data["revision"]
        return data


def build_model_config(registry: Registry) -> type[BaseModel]:
    """The ``casml`` model's section for the strategies of one registry.

    Each of ``retrieval``, ``reuse``, ``retention`` and ``scoring`` is a union
    of the registered strategies' sections, chosen by ``name``; a missing one
    takes the default strategy with its default parameters.  ``revision``
    (when any revision strategy is registered) is such a union or null, the
    default: no revision.

    Parameters
    ----------
    registry : casml.registry.Registry
        The registered strategies, with the plugin that owns each.  A kind's
        default is ``casml.CASML``'s default strategy when registered, else
        its first registered name.

    Returns
    -------
    type of pydantic.BaseModel
        A :class:`~casml.schemas.sections.Section` subclass named
        ``ModelConfig``: ``name`` (``"casml"``) and one field per strategy kind.

    Raises
    ------
    ValueError
        If a strategy's ``Params`` model has a field called ``name``.
    """
    defaults = default_strategy_names()
    fields: dict[str, Any] = {
        "preset": (
            Literal[tuple(PRESETS)],
            Field(
                DEFAULT_PRESET,
                exclude=True,
                description="The settings of the strategy sections left out: 'default' (any "
                "robot, no number in the robot's units: knn k 12 on standardised states, "
                "local_regression reuse, retention all, uniform scoring) or 'paper' (the "
                "paper's Figure-4 model, metres: radius 1 mm, cosine rho 0.97, tau 5 mm, sigma "
                "1 mm, a 2-state HMM). A section with a name replaces the preset's, one "
                "without changes its parameters.",
            ),
        )
    }
    for kind in STRATEGY_KINDS:
        members = {
            e.name: strategy_section(kind, e.load(), e.plugin) for e in registry.entries(kind)
        }
        default = defaults[kind] if defaults[kind] in members else next(iter(members))
        fields[kind] = (
            tagged_union("name", f"{kind} strategy", members, default=default),
            Field(
                default_factory=members[default],
                description=f"The {kind} strategy: {{name: ..., ...parameters}}, one of "
                + ", ".join(repr(n) for n in members)
                + "; default: the preset's.",
            ),
        )
    revisions = {
        e.name: strategy_section("revision", e.load(), e.plugin)
        for e in registry.entries("revision")
    }
    if revisions:
        # an alias keeps the tagged union's unhashable metadata out of Optional/Union
        one: Any = TypeAliasType(  # type: ignore[misc]
            "RevisionStrategy", tagged_union("name", "revision strategy", revisions)
        )
        _TAGS.update(("revision=one", "revision=list"))  # no config keys: paths drop them
        either: Any = Annotated[
            Union[  # noqa: UP007
                Annotated[one, Tag("revision=one")],
                Annotated[list[one], Field(min_length=1), Tag("revision=list")],  # type: ignore[valid-type]
            ],
            Discriminator(lambda v: "revision=list" if isinstance(v, list) else "revision=one"),
        ]
        fields["revision"] = (
            Optional[either],  # noqa: UP045
            Field(
                None,
                description="The revision strategy, run after retention once per learned "
                "episode: {name: ..., ...parameters}, one of "
                + ", ".join(repr(n) for n in revisions)
                + ", or a list of them (run in order); null (the default): no revision, the "
                "paper's learner.",
            ),
        )
    name_field: Any = (
        Literal[DEFAULT_MODEL],
        Field(DEFAULT_MODEL, description="Selects the CASML model (the default)."),
    )
    return create_model(
        "ModelConfig",
        __base__=CASMLModelSection,
        __doc__="The CASML model: its retrieval, reuse, retention, scoring and (optional) "
        "revision strategies.",
        __module__=PUBLIC_MODULE,
        name=name_field,
        **fields,
    )


def model_section(name: str, registry: Registry) -> type[BaseModel]:
    """The ``model`` section of one registered transition model.

    ``casml`` gets :func:`build_model_config`; another model its ``Params``
    model plus ``name`` (or, without one, a section that checks the name only).

    Parameters
    ----------
    name : str
        A registered model name.
    registry : casml.registry.Registry

    Returns
    -------
    type of pydantic.BaseModel
    """
    if name == DEFAULT_MODEL:
        return build_model_config(registry)
    entry = registry.get("model", name, "model")
    return _named_section(f"Model{_camel(name)}Section", "model", entry, entry.params_model(), name)


def _named_section(
    title: str, what: str, entry: Any, params: type[BaseModel] | None, name: str
) -> type[BaseModel]:
    name_field: Any = (
        Literal[name],
        Field(name, description=f"Selects the {what} {name!r} (plugin {entry.plugin!r})."),
    )
    if params is None:
        return create_model(
            title,
            __base__=Section,
            __doc__=f"The {what} {name!r}; it takes no parameters.",
            __module__=PUBLIC_MODULE,
            name=name_field,
        )
    if "name" in params.model_fields:
        raise ValueError(
            f"{what} {name!r} (plugin {entry.plugin!r}): its Params model may not have a field "
            "called 'name', which selects it in a config"
        )
    return create_model(
        title,
        __base__=params,
        __doc__=_summary(params) or f"The {what} {name!r}.",
        __module__=PUBLIC_MODULE,
        **_strict_fields(params),
        name=name_field,
    )


def backend_section(name: str, registry: Registry) -> type[BaseModel]:
    """The config section of one backend: its ``Params`` model plus ``name``.

    A backend whose module cannot be imported here (its simulator is not
    installed) gets a section that checks only the name; building it then
    fails with ``casml.BackendUnavailable``.

    Parameters
    ----------
    name : str
        A backend registered in ``registry``.
    registry : casml.registry.Registry
        The backends, and the ``Params`` models plugins contributed for them.

    Returns
    -------
    type of pydantic.BaseModel
        A subclass of the backend's ``Params`` model with a ``name`` field
        that must equal ``name``; or, when the parameters cannot be loaded, a
        model that allows any other key.

    Raises
    ------
    casml.ConfigError
        If ``name`` is not a registered backend.
    """
    entry = registry.get("backend", name, "backend")
    title = f"Backend{_camel(name)}Section"
    try:
        params = entry.params_model()
    except Exception as exc:  # an unavailable simulator must not make configs unreadable
        name_field: Any = (
            Literal[name],
            Field(name, description=f"Selects the backend {name!r} (plugin {entry.plugin!r})."),
        )
        return create_model(
            title,
            __config__=ConfigDict(extra="allow"),
            __doc__=f"Backend {name!r}; its parameters are not checked here because "
            f"{entry.target} cannot be imported ({type(exc).__name__}: {exc}).",
            __module__=PUBLIC_MODULE,
            name=name_field,
        )
    return _named_section(title, "backend", entry, params, name)


def output_problem(output: str | os.PathLike[str]) -> tuple[str, str] | None:
    """Why ``output`` cannot be the folder a run writes to, or None if it can.

    It can if it is a folder, or does not exist and its nearest existing
    ancestor is a folder (the run creates the rest).

    Parameters
    ----------
    output : path-like
        The output folder, ``~`` allowed.

    Returns
    -------
    (str, str) or None
        ``(error type, message)``: ``"output_is_file"`` when ``output`` is an
        existing file, ``"output_under_file"`` when one of its parents is.
    """
    path = Path(output).expanduser()
    if path.exists() and not path.is_dir():
        return (
            "output_is_file",
            f"expected a folder to write results to (existing or not), got the existing file "
            f"{path}",
        )
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                return (
                    "output_under_file",
                    f"expected a folder to write results to, but {parent} is a file, so "
                    f"{path} cannot be created",
                )
            break
    return None


FigureFormat = Literal["png", "svg", "pdf"]
"""A file format a run's figures can be written in."""

_PNG_ONLY: list[FigureFormat] = ["png"]


class RunConfigBase(Section):
    """One run: an experiment kind with its sections (a robot, policies, a model).

    The base of every ``RunConfig`` class; the ``experiment``, ``model`` and
    ``backend`` fields of a ``RunConfig`` are typed by the registered
    experiment kinds, models, strategies and backends (see
    :func:`build_run_config`).  ``backend`` and ``policies`` belong to the
    kinds that read them (:attr:`casml.experiments.ExperimentKind.sections`):
    a kind that reads a backend gets the default one when the section is
    missing; a kind that reads none refuses the section.
    """

    experiment: Any = Field(description="What to measure: {kind: ..., ...} of a registered kind.")
    backend: Any = Field(
        None,
        description="The simulated robot: {name: ..., ...parameters} of a registered backend; "
        "for the experiment kinds that use one.",
    )
    policies: PoliciesConfig | None = Field(
        None,
        description="The policies to learn and approximate; for the experiment kinds that "
        "use them.",
    )
    model: Any = Field(description="The transition model: {name: ..., ...parameters}.")
    logging: LoggingConfig = Field(
        default_factory=LoggingConfig, description="Rerun recording and progress bars."
    )
    executor: ExecutorConfig = Field(
        default_factory=ExecutorConfig, description="How work units are run in parallel."
    )
    seed: ConfigInt = Field(
        0, ge=0, description="Seed of every random choice of the run (>= 0); one seed, one result."
    )
    output: str = Field(
        "results/run",
        min_length=1,
        description="Folder the results are written to, relative to the current directory; "
        "load_config defaults it to results/<config file stem>.",
    )
    save_models: ConfigBool = Field(
        False,
        description="Keep each unit's fitted model in its units/<unit>.npz (arrays under "
        "'model.'; casml.load_model, casml inspect and casml sample read that file), for "
        "the experiment kinds that fit one. Not part of the results' hash: units finished "
        "before it was switched on keep no model.",
    )

    figure_formats: list[FigureFormat] = Field(
        default_factory=lambda: _PNG_ONLY.copy(),
        description="File formats of the run's figures, each beside the other in figures/ "
        "(png for a quick look, svg or pdf for a paper); [] draws none (a sweep whose "
        "figures casml plot draws later). Not part of the results' hash: changing it and "
        "running again redraws the figures without recomputing a unit.",
    )

    casml_kinds: ClassVar[dict[str, Any]] = {}
    casml_registry: ClassVar[Any] = None

    @field_serializer("backend", mode="wrap")
    def _absent_backend(self, value: Any, handler: SerializerFunctionWrapHandler) -> Any:
        # a kind without a robot has backend None, which the union's serializer does not know
        return None if value is None else handler(value)

    @field_validator("output")
    @classmethod
    def _output_is_folder(cls, output: str) -> str:
        problem = output_problem(output)
        if problem is not None:
            raise PydanticCustomError(problem[0], "{message}", {"message": problem[1]})
        return output

    @model_validator(mode="after")
    def _experiment_fits(self) -> RunConfigBase:
        kind_name = self.experiment.kind
        kind = type(self).casml_kinds.get(kind_name)
        if kind is None:
            return self
        needs = set(kind.sections)
        for section in ("backend", "policies"):
            given = section in self.model_fields_set and getattr(self, section) is not None
            if section not in needs and not given:
                setattr(self, section, None)  # a default backend means nothing to this kind
            if section in needs and getattr(self, section) is None:
                raise field_error(
                    section, f"required, but missing (the experiment kind {kind_name!r} reads it)"
                )
            if section not in needs and given:
                raise field_error(
                    section,
                    f"the experiment kind {kind_name!r} takes no {section} section (it reads "
                    f"{', '.join(kind.sections) or 'no other section'}); remove it",
                )
        for path, message in kind.check_config(self, type(self).casml_registry):
            raise field_error(path, message)
        return self


_CACHE: dict[tuple[Any, ...], type[RunConfigBase]] = {}


def build_run_config(registry: Any = None) -> type[RunConfigBase]:
    """The ``RunConfig`` class for the contributions of a registry.

    Parameters
    ----------
    registry : casml.registry.Registry, casml.hooks.manager.PluginManager or None
        None: the built-in registry (no plugin is loaded).

    Returns
    -------
    type of RunConfigBase
        Cached by the registry's contents (:meth:`casml.registry.Registry.signature`),
        so managers with the same plugins share one class.
    """
    registry = registry_of(registry)
    key = registry.signature()
    run_config = _CACHE.get(key)
    if run_config is None:
        run_config = _CACHE[key] = _build(registry)
    from casml.registry import builtin_registry

    if registry is builtin_registry() and not _PUBLIC:
        _PUBLIC.update(_collect(run_config))
    return run_config


def _build(registry: Registry) -> type[RunConfigBase]:
    """:func:`build_run_config` without the cache."""
    kinds = {e.name: e.load()() for e in registry.entries("experiment")}
    if not kinds:
        raise ValueError("no experiment kind is registered")
    sections = {n: k.section(registry) for n, k in kinds.items()}
    experiment = tagged_union("kind", "experiment kind", sections)
    models = {e.name: model_section(e.name, registry) for e in registry.entries("model")}
    model_default = DEFAULT_MODEL if DEFAULT_MODEL in models else next(iter(models))
    backends = {name: backend_section(name, registry) for name in registry.names("backend")}
    fields: dict[str, Any] = {
        "experiment": (
            experiment,
            Field(
                description="What to measure: kind "
                + ", ".join(repr(n) for n in kinds)
                + ", with its counts."
            ),
        ),
        "model": (
            tagged_union("name", "model", models, default=model_default),
            Field(
                default_factory=models[model_default],
                description="The transition model: {name: ..., ...parameters}, one of "
                + ", ".join(repr(n) for n in models)
                + f"; default {model_default!r}.",
            ),
        ),
    }
    if backends:
        default_name = DEFAULT_BACKEND if DEFAULT_BACKEND in backends else next(iter(backends))
        default_backend = backends[default_name]
        fields["backend"] = (
            tagged_union("name", "backend", backends, default=default_name),
            Field(
                default_factory=default_backend,
                description="The simulated robot: {name: ..., ...parameters}, one of "
                + ", ".join(repr(n) for n in backends)
                + f"; default {default_name!r} for the experiment kinds that use one.",
            ),
        )
    run_config: type[RunConfigBase] = create_model(
        "RunConfig",
        __base__=RunConfigBase,
        __doc__=RunConfigBase.__doc__,
        __module__=PUBLIC_MODULE,
        **fields,
    )
    run_config.casml_kinds = kinds
    run_config.casml_registry = registry
    return run_config


def _collect(model: type[BaseModel]) -> dict[str, type[BaseModel]]:
    """Every generated model class reachable from ``model``, by name."""
    found: dict[str, type[BaseModel]] = {}
    stack: list[Any] = [model]
    while stack:
        item = stack.pop()
        if isinstance(item, type) and issubclass(item, BaseModel):
            if item.__module__ != PUBLIC_MODULE or item.__name__ in found:
                continue
            found[item.__name__] = item
            stack.extend(info.annotation for info in item.model_fields.values())
        for arg in getattr(item, "__args__", ()) or ():
            stack.append(arg)
        for meta in getattr(item, "__metadata__", ()) or ():
            stack.append(meta)
        origin = getattr(item, "__origin__", None)
        if origin is not None:
            stack.append(origin)
    return found


def generated_class(name: str) -> type[BaseModel]:
    """A generated class of the built-in schema by name (``RunConfig``, ``ModelConfig``, ...).

    What ``casml.schemas.<name>`` resolves to (and pickle, which finds the
    generated classes there): the classes of the built-in registry.

    Parameters
    ----------
    name : str
        The class's name, e.g. ``"RunConfig"``, ``"ModelConfig"`` or a
        section such as ``"RetrievalRadiusSection"``.

    Returns
    -------
    type of pydantic.BaseModel
        The generated class.

    Raises
    ------
    AttributeError
        If there is no such class.
    """
    build_run_config()
    try:
        return _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 'casml.schemas' has no attribute {name!r}") from None
