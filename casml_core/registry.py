"""One registry for every kind of contribution: plain tables, filled from outside.

Strategies (retrieval, reuse, retention, revision, scoring), backends, transition
models, experiment kinds, planners, tasks and trajectory sources all live in
one :class:`Registry`: a table of :class:`Entry` per kind, each entry a name,
the object it stands for (a class, or a lazy ``"module:attribute"`` string
imported on first use, as gymnasium's ``register(entry_point=...)``), the
plugin that contributed it and, where given, the pydantic model of its
parameters.

The registry never imports the plugin manager.  The manager
(:class:`casml.hooks.manager.PluginManager`) creates a registry and lets
every plugin's ``casml_register`` hook fill it, the built-in plugin first,
the way tox's ``REGISTER.populate(manager)`` fills its environment register.
Code that runs without a manager (``casml.CASML()``,
``casml.make_backend("mujoco")``) uses :func:`builtin_registry`: the same
built-in plugin modules, their ``casml_register`` called directly, with no
entry point loaded.

A new kind of contribution costs one entry in :data:`KINDS`.

Examples
--------
>>> from casml.registry import Registry
>>> registry = Registry()
>>> entry = registry.add("backend", "mine", "mypackage.arm:MyArm", plugin="mypackage")
>>> registry.names("backend")
['mine']
>>> registry.add("backend", "mine", "other:Arm", plugin="other")
Traceback (most recent call last):
...
casml.errors.RegistryConflict: backend 'mine' from plugin 'other' is already registered by \
plugin 'mypackage'
"""

from __future__ import annotations

import difflib
import importlib
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from casml.errors import ConfigError, ConfigIssue, RegistryConflict
from casml.learner.strategies import ALL_STRATEGY_KINDS

__all__ = [
    "BUILTIN_PLUGIN",
    "BUILTIN_TABLE",
    "KINDS",
    "Entry",
    "KindSpec",
    "Registration",
    "Registry",
    "builtin_registry",
    "load_target",
    "registry_of",
]

BUILTIN_PLUGIN = "casml"
"""The name under which casml's own contributions are registered."""

BUILTIN_TABLE = "casml.plugins.table:register_builtins"
"""The function that adds every built-in contribution to a :class:`Registration`.

A lazy ``"module:attribute"`` reference like every entry's target: the table
(:data:`casml.plugins.table.BUILTINS`) is read when a registry is filled,
and names its contributions by strings, so filling a registry imports none
of them."""


@dataclass(frozen=True)
class KindSpec:
    """What one kind of contribution is.

    Parameters
    ----------
    name : str
        The kind, e.g. ``"retrieval"`` or ``"backend"``.
    what : str
        How messages call one contribution of it: ``"retrieval strategy"``.
    strategy : bool, default=False
        A learner strategy: the target must be a class whose ``kind`` is this
        kind and that carries ``name`` and a pydantic ``Params`` model.
    params_attribute : str, default="Params"
        The target's attribute that holds its config section's pydantic model
        (``Section`` for experiment kinds, whose parameters are the
        ``experiment`` section).
    """

    name: str
    what: str
    strategy: bool = False
    params_attribute: str = "Params"


KINDS: dict[str, KindSpec] = {
    spec.name: spec
    for spec in (
        *(KindSpec(kind, f"{kind} strategy", strategy=True) for kind in ALL_STRATEGY_KINDS),
        KindSpec("backend", "backend"),
        KindSpec("model", "transition model"),
        KindSpec("experiment", "experiment kind", params_attribute="Section"),
        KindSpec("planner", "planner"),
        KindSpec("task", "task"),
        KindSpec("source", "trajectory source"),
    )
}
"""Every kind of contribution, by name: a new plugin kind is one entry here."""


def load_target(target: str) -> Any:
    """The object a ``"module:attribute"`` string names (``attribute`` may be dotted).

    Parameters
    ----------
    target : str

    Returns
    -------
    object

    Raises
    ------
    ImportError
        If the module cannot be imported.
    AttributeError
        If it has no such attribute.
    """
    module_name, _, attribute = target.partition(":")
    module = importlib.import_module(module_name)
    obj: Any = module
    for part in attribute.split("."):
        obj = getattr(obj, part)
    return obj


def _check_entry_point(kind: str, name: str, target: str, plugin: str) -> None:
    module_name, sep, attribute = target.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(
            f"{KINDS[kind].what} {name!r} from plugin {plugin!r}: a lazy entry must be "
            f"'module:attribute', got {target!r}"
        )


@dataclass(eq=False)
class Entry:
    """One registered contribution.

    Parameters
    ----------
    kind : str
        Its kind, a key of :data:`KINDS`.
    name : str
        The name configs and factories use.
    target : object or str
        The class (or factory), or ``"module:attribute"`` imported on first
        :meth:`load`.
    plugin : str
        The contributing plugin (``"casml"`` for the built-ins).
    params : type of pydantic.BaseModel or None
        The parameters' model, when given without importing ``target``.
    """

    kind: str
    name: str
    target: Any
    plugin: str
    params: type[BaseModel] | None = None
    _loaded: Any = field(default=None, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def lazy(self) -> bool:
        """Whether the target is a ``"module:attribute"`` string not imported yet."""
        return isinstance(self.target, str) and self._loaded is None

    def load(self) -> Any:
        """The target object, importing its module on first use.

        Raises
        ------
        ImportError
            If the module cannot be imported (e.g. its simulator is not installed).
        ValueError
            If the module has no such attribute.
        """
        if not isinstance(self.target, str):
            return self.target
        with self._lock:
            if self._loaded is None:
                try:
                    loaded = load_target(self.target)
                except AttributeError:
                    raise ValueError(
                        f"{KINDS[self.kind].what} {self.name!r} (plugin {self.plugin!r}): "
                        f"{self.target!r} names no attribute of its module"
                    ) from None
                if self.kind in KINDS and KINDS[self.kind].strategy:
                    _check_strategy(self.kind, self.name, loaded, self.plugin)
                self._loaded = loaded
            return self._loaded

    def params_model(self) -> type[BaseModel] | None:
        """The pydantic model of its parameters: given, or the target's ``Params``.

        Returns
        -------
        type of pydantic.BaseModel or None
            The kind's :attr:`KindSpec.params_attribute` of the target
            (``Section`` for an experiment kind); None when it has none.
        """
        if self.params is not None:
            return self.params
        attribute = KINDS[self.kind].params_attribute if self.kind in KINDS else "Params"
        params = getattr(self.load(), attribute, None)
        if isinstance(params, type) and issubclass(params, BaseModel):
            return params
        return None


class Registry:
    """Named contributions of every kind: the plain tables the plugin manager fills.

    Parameters
    ----------
    kinds : mapping of str to KindSpec, optional
        The kinds it holds (default :data:`KINDS`).

    Attributes
    ----------
    generation : int
        Incremented on every change; caches built from a registry (the config
        schema) key on :meth:`signature`.

    Notes
    -----
    A registry may be frozen (:meth:`freeze`): :func:`builtin_registry` is,
    since every model and backend built without a manager shares it.  Copies
    (``copy.deepcopy``, as ``sklearn.base.clone`` makes of estimator
    parameters) return the registry itself: it is a shared table, not state.
    """

    def __init__(self, kinds: Mapping[str, KindSpec] | None = None) -> None:
        self.kinds = dict(KINDS if kinds is None else kinds)
        self._tables: dict[str, dict[str, Entry]] = {k: {} for k in self.kinds}
        self._frozen = False
        self.generation = 0

    def __deepcopy__(self, memo: dict[int, Any]) -> Registry:
        return self

    def __copy__(self) -> Registry:
        return self

    def __reduce__(self) -> Any:
        # registries hold classes and plugin objects; a process rebuilds its own
        raise TypeError(
            "a casml Registry cannot be pickled; worker processes build theirs from the "
            "plugins (see casml.hooks.manager.PluginManager)"
        )

    # -- registration ----------------------------------------------------------------
    def _table(self, kind: str) -> dict[str, Entry]:
        try:
            return self._tables[kind]
        except KeyError:
            raise ValueError(
                f"unknown kind of contribution {kind!r}; expected one of {', '.join(self.kinds)}"
            ) from None

    def add(
        self,
        kind: str,
        name: str | None,
        target: Any,
        *,
        plugin: str = "casml",
        params: type[BaseModel] | None = None,
    ) -> Entry:
        """Register ``target`` under ``kind`` and ``name``.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.
        name : str or None
            The name; None takes ``target.name`` (a class attribute).
        target : object or str
            The class or factory, or ``"module:attribute"`` (imported lazily).
        plugin : str, default="casml"
            The contributing plugin, named in conflicts.
        params : type of pydantic.BaseModel, optional
            The parameters' model, so configs can be validated without
            importing a lazy target.

        Returns
        -------
        Entry
            The new entry.

        Raises
        ------
        casml.errors.RegistryConflict
            If the name is taken; the message names both plugins.
        ValueError
            For an unknown kind, a missing name, a malformed lazy target, or
            a strategy class without a matching ``kind`` or a ``Params`` model.
        """
        if self._frozen:
            raise RuntimeError(
                "this registry is frozen (the built-in one is shared by every model); "
                "register plugins with a casml.plugins.PluginManager"
            )
        table = self._table(kind)
        spec = self.kinds[kind]
        if name is None:
            name = getattr(target, "name", None)
        if not isinstance(name, str) or not name:
            raise ValueError(
                f"{spec.what} {target!r} from plugin {plugin!r} has no name (give one, or set "
                "the class attribute 'name')"
            )
        if isinstance(target, str):
            _check_entry_point(kind, name, target, plugin)
        elif spec.strategy:
            _check_strategy(kind, name, target, plugin)
        if params is not None and not (isinstance(params, type) and issubclass(params, BaseModel)):
            raise ValueError(
                f"{spec.what} {name!r} from plugin {plugin!r}: params must be a pydantic model "
                f"class, got {params!r}"
            )
        if name in table:
            raise RegistryConflict(kind, name, plugin, table[name].plugin, spec.what)
        entry = Entry(kind, name, target, plugin, params)
        table[name] = entry
        self.generation += 1
        return entry

    def remove_plugin(self, plugin: str) -> None:
        """Drop every entry a plugin contributed (its names become free again).

        Parameters
        ----------
        plugin : str
            The plugin's name.
        """
        if self._frozen:
            raise RuntimeError("this registry is frozen")
        for table in self._tables.values():
            for name in [n for n, e in table.items() if e.plugin == plugin]:
                del table[name]
        self.generation += 1

    def freeze(self) -> Registry:
        """Refuse further changes; returns the registry."""
        self._frozen = True
        return self

    # -- lookup ------------------------------------------------------------------------
    def names(self, kind: str) -> list[str]:
        """Registered names of one kind, sorted.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.

        Returns
        -------
        list of str
        """
        return sorted(self._table(kind))

    def entries(self, kind: str) -> list[Entry]:
        """Entries of one kind, sorted by name.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.

        Returns
        -------
        list of Entry
        """
        table = self._table(kind)
        return [table[n] for n in sorted(table)]

    def __iter__(self) -> Iterator[Entry]:
        for kind in self.kinds:
            yield from self.entries(kind)

    def __contains__(self, key: object) -> bool:
        if not (isinstance(key, tuple) and len(key) == 2):
            return False
        kind, name = key
        return kind in self._tables and name in self._tables[kind]

    def get(self, kind: str, name: str, path: str | None = None) -> Entry:
        """The entry of ``name``.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.
        name : str
            The name a config gives.
        path : str, optional
            The config section's dotted path for the error (default: ``kind``).

        Returns
        -------
        Entry

        Raises
        ------
        casml.ConfigError
            At ``<path>.name`` for an unknown name, listing the names that
            exist and the closest one.
        """
        table = self._table(kind)
        entry = table.get(name) if isinstance(name, str) else None
        if entry is None:
            raise ConfigError([ConfigIssue(f"{path or kind}.name", self.unknown(kind, name))])
        return entry

    def unknown(self, kind: str, name: object) -> str:
        """The message for an unknown name: the names that exist, and a did-you-mean.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.
        name : object
            What was asked for.

        Returns
        -------
        str
        """
        known = self.names(kind)
        message = f"unknown {self.kinds[kind].what} {name!r}; registered: " + (
            ", ".join(repr(n) for n in known) or "none"
        )
        if isinstance(name, str):
            lowered = {n.lower(): n for n in known}
            close = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.6)
            if close:
                message += f" (did you mean {lowered[close[0]]!r}?)"
        return message

    def load(self, kind: str, name: str, path: str | None = None) -> Any:
        """The object registered as ``name``, imported if lazy.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.
        name : str
            The registered name.
        path : str, optional
            The config section's dotted path for the error (see :meth:`get`).

        Returns
        -------
        object
            The class or factory.

        Raises
        ------
        casml.ConfigError
            For an unknown name.
        ImportError
            If a lazy target's module cannot be imported.
        """
        return self.get(kind, name, path).load()

    def owner(self, kind: str, name: str) -> str:
        """The plugin that registered ``name``.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.
        name : str
            A registered name.

        Returns
        -------
        str

        Raises
        ------
        KeyError
            If no plugin registered it.
        """
        return self._table(kind)[name].plugin

    def signature(self) -> tuple[tuple[str, str, str, str | int, int], ...]:
        """What identifies the registry's contents, for caches built from it.

        Returns
        -------
        tuple
            ``(kind, name, plugin, target, params)`` per entry: a lazy target
            as its string, another by ``id``, the params model by ``id``.
        """
        return tuple(
            (
                e.kind,
                e.name,
                e.plugin,
                e.target if isinstance(e.target, str) else id(e.target),
                id(e.params),
            )
            for e in self
        )

    # -- building ----------------------------------------------------------------------
    def create_strategy(self, kind: str, spec: Any, path: str | None = None) -> Any:
        """Build a strategy from an instance, a name, or a ``{name, **params}`` mapping.

        A fresh instance is returned even for an instance spec, so fitting it
        never mutates the caller's object.

        Parameters
        ----------
        kind : str
            A strategy kind (:data:`casml.learner.strategies.ALL_STRATEGY_KINDS`).
        spec : str, mapping, pydantic.BaseModel or casml.learner.strategies.Strategy
            A name (default parameters), a ``{"name": ..., **params}`` mapping
            or model (a config section), or a strategy of this kind.
        path : str, optional
            The spec's dotted config path, for messages (default: ``kind``).

        Returns
        -------
        casml.learner.strategies.Strategy
            A new strategy with validated parameters.

        Raises
        ------
        casml.ConfigError
            Unknown name, missing ``name`` or invalid parameters, each at its
            dotted path under ``path``.
        """
        from casml.learner.strategies import Strategy

        path = path or kind
        if isinstance(spec, Strategy):
            if spec.kind != kind:
                raise ConfigError(
                    [ConfigIssue(path, f"expected a {kind} strategy, got {spec.kind} {spec!r}")]
                )
            return type(spec)(spec.params)
        values = _spec_mapping(spec, path, f"a {kind} strategy object")
        name = values.pop("name", None)
        if not isinstance(name, str):
            raise ConfigError([ConfigIssue(f"{path}.name", "required: the strategy's name")])
        cls = self.load(kind, name, path)
        try:
            return cls(**values)
        except ConfigError as exc:
            raise ConfigError(
                [ConfigIssue(path + issue.path[len(kind) :], issue.message) for issue in exc.errors]
            ) from None

    def make_backend(self, name: str, **params: Any) -> Any:
        """Build the backend registered as ``name`` with keyword parameters.

        Parameters
        ----------
        name : str
            A registered backend name.
        **params
            Its parameters, validated by its ``Params`` model.

        Returns
        -------
        casml.backends.Backend

        Raises
        ------
        casml.ConfigError
            (a ValueError) for an unknown name, at ``backend.name``, or an
            invalid parameter.
        casml.errors.BackendUnavailable
            If its simulator is not installed.
        """
        return self.load("backend", name, "backend")(**params)


def _spec_mapping(spec: Any, path: str, instance: str) -> dict[str, Any]:
    if isinstance(spec, str):
        return {"name": spec}
    if isinstance(spec, BaseModel):
        return spec.model_dump()
    if not isinstance(spec, Mapping):
        raise ConfigError(
            [
                ConfigIssue(
                    path,
                    f"expected a name, a {{name: ..., ...}} mapping or {instance}, got "
                    f"{type(spec).__name__}",
                )
            ]
        )
    return dict(spec)


def _check_strategy(kind: str, name: str, cls: Any, plugin: str) -> None:
    what = getattr(cls, "__qualname__", repr(cls))
    if getattr(cls, "kind", None) != kind:
        raise ValueError(
            f"{what} from plugin {plugin!r} has kind {getattr(cls, 'kind', None)!r}, not {kind!r}"
        )
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and issubclass(params, BaseModel)):
        raise ValueError(f"{kind} strategy {what} from plugin {plugin!r} needs a pydantic Params")
    if getattr(cls, "name", None) != name:
        raise ValueError(
            f"{kind} strategy {what} from plugin {plugin!r} is called "
            f"{getattr(cls, 'name', None)!r}, not {name!r}: a strategy registers under its own name"
        )


class Registration:
    """The ``registry`` argument of ``casml_register``: one plugin's way to contribute.

    Every ``add*`` call checks at once that the name is free, naming the
    plugin that has it.  What a plugin adds is staged and reaches the registry
    only when its ``casml_register`` returns without error, so a plugin that
    fails halfway leaves nothing behind.

    ``add_<kind>(target, ...)`` exists for every kind of :data:`KINDS`
    (``add_retrieval``, ``add_backend``, ``add_model``, ``add_experiment``,
    ``add_planner`` ...), each :meth:`add` with the kind filled in.

    Parameters
    ----------
    plugin : str
        The registering plugin's name.
    registry : Registry
        The registry the contributions go to.
    """

    def __init__(self, plugin: str, registry: Registry) -> None:
        self.plugin = plugin
        self._registry = registry
        self._staged = Registry(registry.kinds)
        self.entries: list[Entry] = []

    def add(
        self,
        kind: str,
        target: Any,
        name: str | None = None,
        *,
        params: type[BaseModel] | None = None,
    ) -> Entry:
        """Contribute ``target`` as ``name`` of ``kind``.

        Parameters
        ----------
        kind : str
            A key of :data:`KINDS`.
        target : object or str
            The class or factory, or ``"module:attribute"`` imported on first use.
        name : str, optional
            Default: ``target.name``.
        params : type of pydantic.BaseModel, optional
            Its parameters' model, if it can be given without importing a lazy target.

        Returns
        -------
        Entry

        Raises
        ------
        casml.errors.RegistryConflict
            If another plugin (or this one) registered the name.
        ValueError
            As :meth:`Registry.add`.
        """
        resolved = name if name is not None else getattr(target, "name", None)
        if isinstance(resolved, str) and (kind, resolved) in self._registry:
            owner = self._registry.owner(kind, resolved)
            what = self._registry.kinds[kind].what
            raise RegistryConflict(kind, resolved, self.plugin, owner, what)
        entry = self._staged.add(kind, resolved, target, plugin=self.plugin, params=params)
        self.entries.append(entry)
        return entry

    def add_strategy(self, cls: Any) -> Entry:
        """Contribute a strategy class under its own ``kind`` and ``name``.

        Parameters
        ----------
        cls : type of casml.learner.strategies.Strategy
            The class (not an instance), with ``kind``, ``name`` and ``Params``.

        Returns
        -------
        Entry
        """
        kind = getattr(cls, "kind", None)
        if kind not in ALL_STRATEGY_KINDS:
            raise ValueError(
                f"strategy {getattr(cls, '__qualname__', cls)!r} from plugin {self.plugin!r} has "
                f"kind {kind!r}; expected one of {', '.join(ALL_STRATEGY_KINDS)}"
            )
        return self.add(kind, cls)

    def add_backend(
        self, name: str, entry_point: Any, params_model: type[BaseModel] | None = None
    ) -> Entry:
        """Contribute a backend: ``"module:Class"`` (imported when first built) or a class.

        Parameters
        ----------
        name : str
            The name configs and ``casml.make_backend`` use.
        entry_point : str or type
            ``"package.module:Class"`` or the class; it takes its parameters
            as keywords and has a pydantic ``Params`` model.
        params_model : type of pydantic.BaseModel, optional
            The parameters' model, so configs validate without the simulator.

        Returns
        -------
        Entry
        """
        return self.add("backend", entry_point, name, params=params_model)

    def __getattr__(self, attribute: str) -> Callable[..., Entry]:
        registry = self.__dict__.get("_registry")
        kind = attribute.removeprefix("add_")
        if registry is not None and attribute.startswith("add_") and kind in registry.kinds:
            spec = registry.kinds[kind]

            def add_kind(target: Any, name: str | None = None, **kwargs: Any) -> Entry:
                if spec.strategy and getattr(target, "kind", None) != kind:
                    raise ValueError(
                        f"{getattr(target, '__qualname__', target)!r} from plugin "
                        f"{self.plugin!r} has kind {getattr(target, 'kind', None)!r}, "
                        f"not {kind!r}"
                    )
                return self.add(kind, target, name, **kwargs)

            add_kind.__name__ = attribute
            add_kind.__doc__ = f"Contribute a {spec.what}: :meth:`add` with kind {kind!r}."
            return add_kind
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {attribute!r}")

    def commit(self) -> None:
        """Move the staged contributions into the registry (the manager calls this)."""
        for entry in self.entries:
            self._registry.add(
                entry.kind, entry.name, entry.target, plugin=entry.plugin, params=entry.params
            )


_builtin: Registry | None = None
_builtin_lock = threading.Lock()


def builtin_registry() -> Registry:
    """The registry of the built-in plugins only: no entry point is ever loaded.

    Built once per process and frozen.  It is what a model or backend uses
    when no registry is passed (``casml.CASML()``,
    ``casml.make_backend("mujoco")``).  The built-in plugins register through
    the same ``casml_register`` function the plugin manager calls.

    Returns
    -------
    Registry
    """
    global _builtin
    with _builtin_lock:
        if _builtin is None:
            registry = Registry()
            registration = Registration(BUILTIN_PLUGIN, registry)
            load_target(BUILTIN_TABLE)(registration)
            registration.commit()
            _builtin = registry.freeze()
        return _builtin


def registry_of(source: Any = None) -> Registry:
    """The registry a schema is built from: given, a manager's, or the built-in one.

    Parameters
    ----------
    source : casml.registry.Registry, casml.hooks.manager.PluginManager or None
        None: :func:`casml.registry.builtin_registry` (no plugin loaded).

    Returns
    -------
    casml.registry.Registry
    """
    if source is None:
        return builtin_registry()
    if isinstance(source, Registry):
        return source
    registry = getattr(source, "registry", None)
    if not isinstance(registry, Registry):
        raise TypeError(
            f"expected a casml Registry, a PluginManager or None, got {type(source).__name__}"
        )
    return registry
