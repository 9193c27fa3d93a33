"""The plugin manager: built-ins first, then the ``casml`` entry points, behind a typed facade.

:class:`PluginManager` wraps a :class:`pluggy.PluginManager` for the project
``"casml"``.  It registers the built-in plugin (:mod:`casml.plugins.builtin`)
explicitly, then loads every entry point of the group ``casml`` unless told
not to (``load_entrypoints=False``, or the environment variable
``CASML_DISABLE_PLUGINS``: ``1``/``all`` skips every third-party plugin, a
comma-separated list of names blocks those).  A plugin that fails to import,
to register or inside a hook raises :class:`casml.errors.PluginLoadError`
naming it.

The strategies and backends plugins contribute end up in :attr:`PluginManager.strategies`
and :attr:`PluginManager.backends`; the runner calls the observer hooks only
through the facade methods (:meth:`PluginManager.run_start` and the rest),
with keyword arguments.
"""

from __future__ import annotations

import importlib
import os
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from importlib import metadata
from types import TracebackType
from typing import Any

import pluggy
from pydantic import BaseModel

from casml.backends.registry import BackendRegistry
from casml.errors import PluginLoadError
from casml.plugins import hookspecs
from casml.plugins.hookspecs import PROJECT_NAME
from casml.plugins.registry import StrategyRegistry
from casml.strategies import STRATEGY_KINDS, Strategy

__all__ = [
    "BUILTIN_PLUGINS",
    "DISABLE_ENV",
    "PluginInfo",
    "PluginManager",
    "Registration",
    "current_plugin_manager",
    "get_plugin_manager",
    "set_plugin_manager",
]

DISABLE_ENV = "CASML_DISABLE_PLUGINS"
"""Environment variable: ``1``/``all`` skips third-party plugins; ``a,b`` blocks those names."""

BUILTIN_PLUGINS = (("casml", "casml.plugins.builtin"),)
"""(name, module) of the plugins registered explicitly, before any entry point."""

_ALL = {"1", "true", "yes", "on", "all", "*"}
_NONE = {"", "0", "false", "no", "off"}


@dataclass
class _Contributions:
    strategies: list[type[Strategy]] = field(default_factory=list)
    backends: list[tuple[str, str]] = field(default_factory=list)
    backend_params: dict[str, type[BaseModel]] = field(default_factory=dict)


@dataclass(frozen=True)
class PluginInfo:
    """What ``casml plugins`` shows about one registered plugin.

    Parameters
    ----------
    name : str
        The plugin's name (its entry point name for third-party plugins).
    origin : {"builtin", "entry point", "registered"}
        How it was registered.
    module : str
        The module (or class) that implements its hooks.
    distribution : str or None
        ``"name version"`` of the distribution that ships an entry point plugin.
    hooks : tuple of str
        The hooks it implements.
    strategies : tuple of type
        The strategy classes it contributed.
    backends : tuple of (str, str)
        ``(name, entry_point)`` of the backends it contributed.
    """

    name: str
    origin: str
    module: str
    distribution: str | None
    hooks: tuple[str, ...]
    strategies: tuple[type[Strategy], ...]
    backends: tuple[tuple[str, str], ...]


class Registration:
    """The ``registry`` argument of ``casml_register``: one plugin's way to contribute.

    Every ``add_*`` call checks at once that the name is free, naming the
    plugin that has it; the contributions reach the manager's registries only
    when the plugin's ``casml_register`` returns without error.

    Parameters
    ----------
    plugin : str
        The name of the registering plugin.
    strategies : StrategyRegistry
        The manager's strategies, checked for conflicts.
    backends : BackendRegistry
        The manager's backends, checked for conflicts.
    """

    def __init__(
        self, plugin: str, strategies: StrategyRegistry, backends: BackendRegistry
    ) -> None:
        self.plugin = plugin
        self._strategies = strategies
        self._backends = backends
        self._staged_strategies = StrategyRegistry()
        self._staged_backends = BackendRegistry()
        self.contributions = _Contributions()

    def add_strategy(self, cls: type[Strategy]) -> None:
        """Add a strategy class under its ``kind`` and ``name``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class (not an instance): configs build it by ``name``, with
            parameters validated by its ``Params`` model.

        Raises
        ------
        ValueError
            If the class has no valid kind, name or ``Params`` model, or the
            name is taken (the message names both plugins).
        """
        kind, name = getattr(cls, "kind", ""), getattr(cls, "name", "")
        if kind in STRATEGY_KINDS and name in self._strategies.names(kind):
            owner = self._strategies.owner(kind, name)
            raise ValueError(
                f"{kind} strategy {name!r} from plugin {self.plugin!r} is already registered "
                f"by plugin {owner!r}"
            )
        self._staged_strategies.add(cls, plugin=self.plugin)
        self.contributions.strategies.append(cls)

    def _add_kind(self, kind: str, cls: type[Strategy]) -> None:
        if getattr(cls, "kind", None) != kind:
            raise ValueError(
                f"{getattr(cls, '__qualname__', cls)!r} from plugin {self.plugin!r} has kind "
                f"{getattr(cls, 'kind', None)!r}, not {kind!r}"
            )
        self.add_strategy(cls)

    def add_retrieval(self, cls: type[Strategy]) -> None:
        """Add a retrieval strategy class, checking that its ``kind`` is ``"retrieval"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "retrieval"``.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add_strategy`.
        """
        self._add_kind("retrieval", cls)

    def add_reuse(self, cls: type[Strategy]) -> None:
        """Add a reuse strategy class, checking that its ``kind`` is ``"reuse"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "reuse"``.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add_strategy`.
        """
        self._add_kind("reuse", cls)

    def add_retention(self, cls: type[Strategy]) -> None:
        """Add a retention strategy class, checking that its ``kind`` is ``"retention"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "retention"``.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add_strategy`.
        """
        self._add_kind("retention", cls)

    def add_scoring(self, cls: type[Strategy]) -> None:
        """Add a scoring strategy class, checking that its ``kind`` is ``"scoring"``.

        Parameters
        ----------
        cls : type of casml.strategies.Strategy
            The class, with ``kind = "scoring"``.

        Raises
        ------
        ValueError
            If ``cls.kind`` is another kind, or as :meth:`add_strategy`.
        """
        self._add_kind("scoring", cls)

    def add_backend(
        self, name: str, entry_point: str, params_model: type[BaseModel] | None = None
    ) -> None:
        """Add a backend built from ``"module:Class"``, imported only when first needed.

        Parameters
        ----------
        name : str
            The name configs and ``casml.make_backend`` use.
        entry_point : str
            ``"package.module:Class"``; the class takes its parameters as
            keywords and has a pydantic ``Params`` model.
        params_model : type of pydantic.BaseModel, optional
            The parameters' model, if it can be given without importing the
            backend's module (configs are then validated without the simulator).

        Raises
        ------
        ValueError
            If the name is taken (naming both plugins) or the entry point is malformed.
        """
        if isinstance(name, str) and name in self._backends.names():
            owner = self._backends.spec(name).plugin
            raise ValueError(
                f"backend {name!r} from plugin {self.plugin!r} is already registered "
                f"by plugin {owner!r}"
            )
        if params_model is not None and not (
            isinstance(params_model, type) and issubclass(params_model, BaseModel)
        ):
            raise ValueError(
                f"backend {name!r} from plugin {self.plugin!r}: params_model must be a pydantic "
                f"model class, got {params_model!r}"
            )
        self._staged_backends.add(name, entry_point, plugin=self.plugin)
        self.contributions.backends.append((name, entry_point))
        if params_model is not None:
            self.contributions.backend_params[name] = params_model


def _disabled_from_env() -> tuple[bool, list[str]]:
    """(skip all third-party plugins, names to block) from ``CASML_DISABLE_PLUGINS``."""
    value = os.environ.get(DISABLE_ENV, "").strip()
    if value.lower() in _NONE:
        return False, []
    if value.lower() in _ALL:
        return True, []
    return False, [n.strip() for n in value.split(",") if n.strip()]


def _describe_exception(exc: BaseException) -> str:
    if isinstance(exc, SystemExit):
        return f"SystemExit: it called sys.exit({exc.code!r})"
    return f"{type(exc).__name__}: {exc}"


class PluginManager:
    """The registered casml plugins: their hooks, strategies and backends.

    Parameters
    ----------
    load_entrypoints : bool, default=True
        Load third-party plugins from the entry point group ``casml``.  The
        environment variable ``CASML_DISABLE_PLUGINS=1`` has the same effect
        as False; ``CASML_DISABLE_PLUGINS=a,b`` blocks the plugins ``a`` and ``b``.
    blocked : iterable of str, default=()
        Further plugin names never to register.

    Attributes
    ----------
    strategies : StrategyRegistry
        Every registered strategy, by kind and name.
    backends : casml.backends.BackendRegistry
        Every registered backend.
    load_entrypoints : bool
        Whether the entry points were loaded (False also when
        ``CASML_DISABLE_PLUGINS`` skipped them).
    blocked : tuple of str
        The names blocked, by the argument and by ``CASML_DISABLE_PLUGINS``.
    generation : int
        Incremented whenever a plugin that contributes strategies or backends
        is registered or unregistered (caches built from the registries, such
        as the config schema, key on it).

    Raises
    ------
    casml.errors.PluginLoadError
        If a plugin fails to import, to validate against the hook
        specifications or to register; ``.plugin`` names it.

    Examples
    --------
    >>> from casml.plugins.manager import PluginManager
    >>> manager = PluginManager(load_entrypoints=False)
    >>> manager.strategies.names("retrieval")
    ['knn', 'radius']
    """

    def __init__(self, *, load_entrypoints: bool = True, blocked: Iterable[str] = ()) -> None:
        self._pm = pluggy.PluginManager(PROJECT_NAME)
        self._pm.add_hookspecs(hookspecs)
        self.strategies = StrategyRegistry()
        self.backends = BackendRegistry()
        self._backend_params: dict[str, type[BaseModel]] = {}
        self._plugins: dict[str, tuple[str, str | None, _Contributions]] = {}
        self.generation = 0
        skip_all, env_blocked = _disabled_from_env()
        self.load_entrypoints = load_entrypoints and not skip_all
        self.blocked = tuple(dict.fromkeys([*blocked, *env_blocked]))
        for name in self.blocked:
            self._pm.set_blocked(name)
        for name, module_name in BUILTIN_PLUGINS:
            self._register(importlib.import_module(module_name), name, origin="builtin")
        if load_entrypoints and not skip_all:
            self._load_entrypoints()
        self.check_pending()

    # -- registration ------------------------------------------------------------------------
    def _load_entrypoints(self) -> None:
        for ep in metadata.entry_points(group=PROJECT_NAME):
            if self._pm.is_blocked(ep.name) or self._pm.has_plugin(ep.name):
                continue
            try:
                plugin = ep.load()
            except KeyboardInterrupt:
                raise
            # SystemExit and other BaseExceptions too: a plugin that calls sys.exit at
            # import must not end casml without a word
            except BaseException as exc:
                message = f"failed to import entry point {ep.value!r}: {_describe_exception(exc)}"
                raise PluginLoadError(ep.name, message) from exc
            dist = getattr(ep, "dist", None)
            label = f"{dist.name} {dist.version}" if dist is not None else None
            self._register(plugin, ep.name, origin="entry point", distribution=label)

    def register(self, plugin: object, name: str | None = None) -> str | None:
        """Register a plugin (a module, class or instance with hooks) and let it contribute.

        Its ``casml_register`` hook, if any, runs at once, so its strategies
        and backends are usable on return; ``casml plugins`` lists it as
        ``"registered"``.

        Parameters
        ----------
        plugin : object
            The plugin: anything with functions or methods named like the hook
            specifications and marked with :data:`casml.hookimpl`.
        name : str, optional
            Its name; pluggy derives one when omitted.

        Returns
        -------
        str or None
            The name it was registered under; None if the name is blocked.

        Raises
        ------
        casml.errors.PluginLoadError
            If the plugin is invalid, its name is taken, or its ``casml_register``
            raises or contributes a name that exists.
        """
        return self._register(plugin, name, origin="registered")

    def _register(
        self, plugin: object, name: str | None, *, origin: str, distribution: str | None = None
    ) -> str | None:
        """:meth:`register`, recording how the plugin came (for :meth:`list_plugins`)."""
        label = name or getattr(plugin, "__name__", None) or type(plugin).__name__
        try:
            registered = self._pm.register(plugin, name=name)
        except (ValueError, pluggy.PluginValidationError) as exc:
            raise PluginLoadError(label, str(exc)) from None
        if registered is None:
            return None
        contributions = _Contributions()
        impl = next(
            (i for i in self._pm.hook.casml_register.get_hookimpls() if i.plugin is plugin), None
        )
        if impl is not None:
            registration = Registration(registered, self.strategies, self.backends)
            try:
                impl.function(**{arg: registration for arg in impl.argnames})
            except KeyboardInterrupt:
                raise
            except BaseException as exc:
                self._pm.unregister(name=registered)
                raise PluginLoadError(
                    registered, f"casml_register failed: {_describe_exception(exc)}"
                ) from exc
            contributions = registration.contributions
        self._plugins[registered] = (origin, distribution, contributions)
        if contributions.strategies or contributions.backends:
            self._apply(registered, contributions)
            self.generation += 1
        return registered

    def _apply(self, name: str, contributions: _Contributions) -> None:
        for cls in contributions.strategies:
            self.strategies.add(cls, plugin=name)
        for backend, entry_point in contributions.backends:
            self.backends.add(backend, entry_point, plugin=name)
        self._backend_params.update(contributions.backend_params)

    def unregister(self, name: str) -> None:
        """Remove a plugin, its hooks, strategies and backends.

        The registries are rebuilt from the remaining plugins, so a strategy
        name the removed plugin held becomes free again.

        Parameters
        ----------
        name : str
            The name the plugin was registered under.

        Raises
        ------
        KeyError
            If no plugin of that name is registered.
        """
        if name not in self._plugins:
            raise KeyError(f"no plugin named {name!r}; registered: {', '.join(self._plugins)}")
        self._pm.unregister(name=name)
        _, _, gone = self._plugins.pop(name)
        if not (gone.strategies or gone.backends):
            return
        self.strategies = StrategyRegistry()
        self.backends = BackendRegistry()
        self._backend_params = {}
        for other, (_, _, contributions) in self._plugins.items():
            self._apply(other, contributions)
        self.generation += 1

    def check_pending(self) -> None:
        """Fail on hook implementations that match no specification (a misspelled hook).

        Raises
        ------
        casml.errors.PluginLoadError
            Naming the plugin with the unknown hook.
        """
        try:
            self._pm.check_pending()
        except pluggy.PluginValidationError as exc:
            name = self._pm.get_name(exc.plugin) or repr(exc.plugin)
            raise PluginLoadError(name, str(exc)) from None

    def has_plugin(self, name: str) -> bool:
        """Tell whether a plugin of that name is registered.

        Parameters
        ----------
        name : str
            A plugin name, e.g. an entry point name.

        Returns
        -------
        bool
            True if it is registered (blocked names never are).
        """
        return name in self._plugins

    def is_blocked(self, name: str) -> bool:
        """Tell whether a plugin name is blocked from registering.

        Parameters
        ----------
        name : str
            A plugin name.

        Returns
        -------
        bool
            True if it was blocked by the ``blocked`` argument or by
            ``CASML_DISABLE_PLUGINS``.
        """
        return self._pm.is_blocked(name)

    # -- information -------------------------------------------------------------------------
    def list_plugins(self) -> list[PluginInfo]:
        """Every registered plugin with its hooks and contributions, in registration order."""
        infos = []
        for name, (origin, distribution, contributions) in self._plugins.items():
            plugin = self._pm.get_plugin(name)
            module = getattr(plugin, "__name__", None) or (
                f"{type(plugin).__module__}.{type(plugin).__qualname__}"
            )
            hooks = tuple(sorted(caller.name for caller in self._pm.get_hookcallers(plugin) or ()))
            infos.append(
                PluginInfo(
                    name=name,
                    origin=origin,
                    module=module,
                    distribution=distribution,
                    hooks=hooks,
                    strategies=tuple(contributions.strategies),
                    backends=tuple(contributions.backends),
                )
            )
        return infos

    def backend_params_model(self, name: str) -> type[BaseModel]:
        """The pydantic ``Params`` model of a registered backend.

        Given by the plugin, or read from the backend class (importing its
        module); a plugin that gives it lets configs be validated without the
        simulator installed.

        Parameters
        ----------
        name : str
            A registered backend name, e.g. ``"mujoco"``.

        Returns
        -------
        type of pydantic.BaseModel
            The model that validates the config's ``backend`` section.

        Raises
        ------
        ValueError
            If the backend is unknown (the message lists the registered names).
        ImportError
            If its module (or simulator) cannot be imported.
        """
        if name in self._backend_params:
            return self._backend_params[name]
        return self.backends.params_model(name)

    # -- run-phase hooks (the typed facade) ----------------------------------------------------
    def _call(self, hook_name: str, **kwargs: Any) -> None:
        caller = getattr(self._pm.hook, hook_name)
        try:
            caller(**kwargs)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            plugin = self._culprit(caller, exc.__traceback__)
            raise PluginLoadError(
                plugin, f"hook {hook_name} raised {_describe_exception(exc)}"
            ) from exc

    @staticmethod
    def _culprit(caller: pluggy.HookCaller, tb: TracebackType | None) -> str:
        """The plugin whose hook implementation appears first in a traceback."""
        codes = {}
        for impl in caller.get_hookimpls():
            code = getattr(impl.function, "__code__", None)
            if code is not None:
                codes[code] = impl.plugin_name
        for frame_code in _traceback_codes(tb):
            if frame_code in codes:
                return codes[frame_code]
        return "<unknown plugin>"

    def run_start(self, *, config: Any, output_dir: Any, units: list[str]) -> None:
        """Call ``casml_run_start`` on every plugin.

        The facade methods take keyword arguments only, so that a new hook
        argument never shifts the others, and turn a plugin's exception into a
        :class:`casml.errors.PluginLoadError` naming it.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated run configuration.
        output_dir : pathlib.Path
            The folder the run writes its results to.
        units : list of str
            The run's work units, in the order their results are reported.

        Raises
        ------
        casml.errors.PluginLoadError
            If a plugin's hook raises; ``.plugin`` names it.

        See Also
        --------
        casml.plugins.hookspecs.casml_run_start : The specification.
        """
        self._call("casml_run_start", config=config, output_dir=output_dir, units=units)

    def trajectory(
        self,
        *,
        unit: str,
        role: str,
        index: int,
        states: Any,
        actions: Any,
        candidates: Any = None,
    ) -> None:
        """Call ``casml_trajectory`` on every plugin.

        Parameters
        ----------
        unit : str
            The work unit the trajectory belongs to.
        role : {"sampled", "approximated", "reference"}
            Where the trajectory comes from (simulator, model, or simulator
            samples of an unseen policy).
        index : int
            The trajectory's index among those of its unit and role.
        states : ndarray of shape (n_steps + 1, state_dim)
            The states, metres for the Nao arm.
        actions : ndarray of shape (n_steps, action_dim)
            The actions.
        candidates : casml.SuccessorsBatch or None, default=None
            For an approximated trajectory, the candidate successors at each step.

        Raises
        ------
        casml.errors.PluginLoadError
            If a plugin's hook raises; ``.plugin`` names it.

        See Also
        --------
        casml.plugins.hookspecs.casml_trajectory : The specification.
        """
        self._call(
            "casml_trajectory",
            unit=unit,
            role=role,
            index=index,
            states=states,
            actions=actions,
            candidates=candidates,
        )

    def prediction_failure(self, *, unit: str, attempt: int, step: int, state: Any) -> None:
        """Call ``casml_prediction_failure`` on every plugin.

        Parameters
        ----------
        unit : str
            The work unit whose model failed.
        attempt : int
            The 0-based attempt at approximating the policy.
        step : int
            The 0-based index of the action that had no prediction.
        state : ndarray of shape (state_dim,)
            The state at which the prediction failed.

        Raises
        ------
        casml.errors.PluginLoadError
            If a plugin's hook raises; ``.plugin`` names it.

        See Also
        --------
        casml.plugins.hookspecs.casml_prediction_failure : The specification.
        """
        self._call("casml_prediction_failure", unit=unit, attempt=attempt, step=step, state=state)

    def unit_finished(self, *, unit: str, record: dict[str, Any]) -> None:
        """Call ``casml_unit_finished`` on every plugin.

        Parameters
        ----------
        unit : str
            The finished work unit.
        record : dict
            Its JSON-able results (metrics in metres, ``n_cases``, ``failures``,
            timings in seconds).

        Raises
        ------
        casml.errors.PluginLoadError
            If a plugin's hook raises; ``.plugin`` names it.

        See Also
        --------
        casml.plugins.hookspecs.casml_unit_finished : The specification.
        """
        self._call("casml_unit_finished", unit=unit, record=record)

    def run_end(self, *, result: Any) -> None:
        """Call ``casml_run_end`` on every plugin.

        Parameters
        ----------
        result : casml.RunResult
            The finished run's metrics, counts and output paths.

        Raises
        ------
        casml.errors.PluginLoadError
            If a plugin's hook raises; ``.plugin`` names it.

        See Also
        --------
        casml.plugins.hookspecs.casml_run_end : The specification.
        """
        self._call("casml_run_end", result=result)

    def __repr__(self) -> str:
        return f"PluginManager(plugins={list(self._plugins)})"


def _traceback_codes(tb: TracebackType | None) -> Iterator[Any]:
    while tb is not None:
        yield tb.tb_frame.f_code
        tb = tb.tb_next


_default: PluginManager | None = None
_lock = threading.Lock()


def get_plugin_manager() -> PluginManager:
    """The process-wide plugin manager, created on first use (with entry points).

    Its :attr:`~PluginManager.backends` are what
    :func:`casml.backends.get_backend_registry` returns, so
    ``casml.make_backend`` builds the backends third-party plugins contribute.

    Raises
    ------
    casml.errors.PluginLoadError
        If a third-party plugin fails to load.
    """
    global _default
    with _lock:
        if _default is None:
            _default = PluginManager()
        return _default


def set_plugin_manager(manager: PluginManager | None) -> PluginManager | None:
    """Replace the process-wide plugin manager (None: create it anew on next use).

    Tests and embedding applications use it to run with a controlled set of
    plugins; its backends become those of :func:`casml.backends.make_backend`.

    Parameters
    ----------
    manager : PluginManager or None
        The new process-wide manager.

    Returns
    -------
    PluginManager or None
        The previous one, to restore later.
    """
    global _default
    with _lock:
        previous, _default = _default, manager
    return previous


def current_plugin_manager() -> PluginManager | None:
    """The process-wide plugin manager if it exists, without creating it.

    Unlike :func:`get_plugin_manager`, this never loads entry points.

    Returns
    -------
    PluginManager or None
        The manager :func:`get_plugin_manager` would return, or None when it
        has not been created (or was reset with ``set_plugin_manager(None)``).
    """
    with _lock:
        return _default
