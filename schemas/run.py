"""The run config: fixed sections plus ``model`` and ``backend`` built from the registries.

A ``model.retrieval`` section ``{name: radius, radius: 0.001}`` is validated
by the ``Params`` model of the strategy registered as ``radius``, and a
``backend`` section by the ``Params`` model of its backend, so plugin
strategies and backends (and their parameters) appear in the config schema.
:func:`build_run_config` builds the classes for one plugin manager and caches
them; ``casml.schemas.RunConfig`` is the class of the process-wide manager.
"""

from __future__ import annotations

import copy
import inspect
import os
import re
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator
from pydantic_core import PydanticCustomError

from casml.schemas.sections import (
    ConfigInt,
    ExecutorConfig,
    Experiment,
    LoggingConfig,
    PoliciesConfig,
    Section,
    field_error,
    strict_scalars,
)
from casml.schemas.unions import tagged_union
from casml.strategies import STRATEGY_KINDS, Strategy

if TYPE_CHECKING:
    from casml.plugins.manager import PluginManager
    from casml.plugins.registry import StrategyRegistry

__all__ = [
    "DEFAULT_BACKEND",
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
"""The backend of a config without a ``backend`` section."""

PUBLIC_MODULE = "casml.schemas"

# every generated class of the default manager's schema, by name (for pickle)
_PUBLIC: dict[str, type[BaseModel]] = {}


def _camel(name: str) -> str:
    return "".join(part[:1].upper() + part[1:] for part in re.split(r"[^0-9A-Za-z]+", name) if part)


def _summary(obj: object) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


def default_strategy_names() -> dict[str, str]:
    """The strategy of each kind a model section defaults to: ``casml.CASML``'s defaults."""
    from casml.model import CASML

    parameters = inspect.signature(CASML.__init__).parameters
    return {kind: parameters[kind].default for kind in STRATEGY_KINDS}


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
        One of ``casml.strategies.STRATEGY_KINDS``.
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


def build_model_config(strategies: StrategyRegistry) -> type[BaseModel]:
    """The ``model`` section's class for the strategies of one registry.

    Each of ``retrieval``, ``reuse``, ``retention`` and ``scoring`` is a union
    of the registered strategies' sections, chosen by ``name``; a missing one
    takes the default strategy with its default parameters.

    Parameters
    ----------
    strategies : casml.plugins.registry.StrategyRegistry
        The registered strategies, with the plugin that owns each.  A kind's
        default is ``casml.CASML``'s default strategy when registered, else
        its first registered name.

    Returns
    -------
    type of pydantic.BaseModel
        A :class:`~casml.schemas.sections.Section` subclass named
        ``ModelConfig``, with one field per strategy kind.

    Raises
    ------
    ValueError
        If a strategy's ``Params`` model has a field called ``name``.
    """
    defaults = default_strategy_names()
    fields: dict[str, Any] = {}
    for kind in STRATEGY_KINDS:
        members = {
            name: strategy_section(kind, strategies.get(kind, name), strategies.owner(kind, name))
            for name in strategies.names(kind)
        }
        default = defaults[kind] if defaults[kind] in members else next(iter(members))
        fields[kind] = (
            tagged_union("name", f"{kind} strategy", members, default=default),
            Field(
                default_factory=members[default],
                description=f"The {kind} strategy: {{name: ..., ...parameters}}, one of "
                + ", ".join(repr(n) for n in members)
                + f"; default {default!r} with its default parameters.",
            ),
        )
    return create_model(
        "ModelConfig",
        __base__=Section,
        __doc__="The CASML model: its retrieval, reuse, retention and scoring strategies.",
        __module__=PUBLIC_MODULE,
        **fields,
    )


def backend_section(name: str, manager: PluginManager) -> type[BaseModel]:
    """The config section of one backend: its ``Params`` model plus ``name``.

    A backend whose module cannot be imported here (its simulator is not
    installed) gets a section that checks only the name; building it then
    fails with ``casml.BackendUnavailable``.

    Parameters
    ----------
    name : str
        A backend registered with ``manager``.
    manager : casml.plugins.manager.PluginManager
        The plugin manager whose backends, and the ``Params`` models plugins
        contributed for them, are used.

    Returns
    -------
    type of pydantic.BaseModel
        A subclass of the backend's ``Params`` model with a ``name`` field
        that must equal ``name``; or, when the parameters cannot be loaded, a
        model that allows any other key.

    Raises
    ------
    ValueError
        If ``name`` is not a registered backend.
    """
    spec = manager.backends.spec(name)
    title = f"Backend{_camel(name)}Section"
    name_field: Any = (
        Literal[name],
        Field(name, description=f"Selects the backend {name!r} (plugin {spec.plugin!r})."),
    )
    try:
        params = manager.backend_params_model(name)
    except Exception as exc:  # an unavailable simulator must not make configs unreadable
        return create_model(
            title,
            __config__=ConfigDict(extra="allow"),
            __doc__=f"Backend {name!r}; its parameters are not checked here because "
            f"{spec.entry_point} cannot be imported ({type(exc).__name__}: {exc}).",
            __module__=PUBLIC_MODULE,
            name=name_field,
        )
    return create_model(
        title,
        __base__=params,
        __doc__=_summary(params) or f"The backend {name!r}.",
        __module__=PUBLIC_MODULE,
        **_strict_fields(params),
        name=name_field,
    )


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


class RunConfigBase(Section):
    """One run: an experiment on a simulated robot with a CASML model.

    The base of every ``RunConfig`` class; the ``model`` and ``backend``
    fields of a ``RunConfig`` are typed by the registered strategies and
    backends (see :func:`build_run_config`).
    """

    experiment: Experiment = Field(
        description="What to measure: kind 'approximation' (paper, Figure 4), 'radius_sweep' "
        "(Figure 5) or 'generalization' (Figures 6-7), with its counts."
    )
    backend: Any = Field(
        description="The simulated robot: {name: ..., ...parameters} of a registered backend."
    )
    policies: PoliciesConfig = Field(description="The policies to learn and approximate.")
    model: Any = Field(description="The CASML model's strategies and their parameters.")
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

    @field_validator("output")
    @classmethod
    def _output_is_folder(cls, output: str) -> str:
        problem = output_problem(output)
        if problem is not None:
            raise PydanticCustomError(problem[0], "{message}", {"message": problem[1]})
        return output

    @model_validator(mode="after")
    def _experiment_fits(self) -> RunConfigBase:
        kind = self.experiment.kind
        if kind == "generalization" and not self.policies.train:
            raise field_error(
                "policies.train",
                "a generalization experiment needs at least one training policy, got none",
            )
        if kind == "radius_sweep":
            retrieval = self.model.retrieval
            if "radius" not in type(retrieval).model_fields:
                raise field_error(
                    "model.retrieval.name",
                    "a radius_sweep experiment sweeps model.retrieval.radius, but the "
                    f"{retrieval.name!r} retrieval has no radius",
                )
        return self


_CACHE: weakref.WeakKeyDictionary[Any, tuple[int, type[RunConfigBase]]] = (
    weakref.WeakKeyDictionary()
)


def build_run_config(manager: PluginManager | None = None) -> type[RunConfigBase]:
    """The ``RunConfig`` class for the strategies and backends of a plugin manager.

    Parameters
    ----------
    manager : PluginManager, optional
        Default: :func:`casml.plugins.manager.get_plugin_manager`.  When one
        is given, only it is used: the process-wide manager is not created
        (so its entry points are not loaded).

    Returns
    -------
    type of RunConfigBase
        Cached per manager until a plugin is registered or unregistered.
    """
    from casml.plugins.manager import current_plugin_manager, get_plugin_manager

    # only the manager given is used: creating the process-wide one would load every
    # entry point, which ``PluginManager(load_entrypoints=False)`` is there to avoid
    manager = manager if manager is not None else get_plugin_manager()
    cached = _CACHE.get(manager)
    if cached is not None and cached[0] == manager.generation:
        run_config = cached[1]
    else:
        run_config = _build(manager)
        _CACHE[manager] = (manager.generation, run_config)
    # casml.schemas.<name> (and pickle) follow the process-wide manager, which
    # set_plugin_manager (and casml.run with a plugin_manager) can swap back and forth
    if manager is current_plugin_manager() and _PUBLIC.get("RunConfig") is not run_config:
        _PUBLIC.clear()
        _PUBLIC.update(_collect(run_config))
    return run_config


def _build(manager: PluginManager) -> type[RunConfigBase]:
    """:func:`build_run_config` without the cache."""
    model_config = build_model_config(manager.strategies)
    backends = {name: backend_section(name, manager) for name in manager.backends.names()}
    default_backend = DEFAULT_BACKEND if DEFAULT_BACKEND in backends else next(iter(backends))
    run_config: type[RunConfigBase] = create_model(
        "RunConfig",
        __base__=RunConfigBase,
        __doc__=RunConfigBase.__doc__,
        __module__=PUBLIC_MODULE,
        backend=(
            tagged_union("name", "backend", backends, default=default_backend),
            Field(
                default_factory=backends[default_backend],
                description="The simulated robot: {name: ..., ...parameters}, one of "
                + ", ".join(repr(n) for n in backends)
                + f"; default {default_backend!r}.",
            ),
        ),
        model=(
            model_config,
            Field(
                default_factory=model_config,
                description="The CASML model's strategies and their parameters.",
            ),
        ),
    )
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
    """A generated class of the default schema by name (``RunConfig``, ``ModelConfig``, ...).

    What ``casml.schemas.<name>`` resolves to (and pickle, which finds the
    generated classes there).  The schema is built, or taken from the cache,
    for the process-wide plugin manager, so it follows the plugins loaded.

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
