"""The plugin manager: built-ins first, then the ``casml`` entry points, behind a typed facade.

:class:`PluginManager` wraps a :class:`pluggy.PluginManager` for the project
``"casml"``.  It owns a :class:`casml.registry.Registry` and fills it: the
built-in plugin (the rows of :mod:`casml.plugins.table`) registers first, through the
same ``casml_register`` hook as a third-party plugin, then every entry point
of the group ``casml`` unless told not to (``load_entrypoints=False``, or the
environment variable ``CASML_DISABLE_PLUGINS``: ``1``/``all`` skips every
third-party plugin, a comma-separated list of names blocks those).  A plugin
that fails to import, to register or inside a hook raises
:class:`casml.errors.PluginLoadError` naming it, and the message says how to
skip it.

There is no process-wide manager: like pytest's one ``PluginManager`` per
invocation, a run (``casml.run``, the ``casml`` command) builds or is given
one and passes it, or its :attr:`PluginManager.registry`, down.  The core
never imports this module; a bare ``casml.CASML()`` uses
:func:`casml.registry.builtin_registry`.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from importlib import metadata
from types import TracebackType
from typing import Any

import pluggy

from casml.errors import PluginLoadError
from casml.hooks import specs as hookspecs
from casml.hooks.specs import PROJECT_NAME
from casml.registry import BUILTIN_PLUGIN, BUILTIN_TABLE, Entry, Registration, Registry, load_target

__all__ = ["DISABLE_ENV", "PluginInfo", "PluginManager"]

DISABLE_ENV = "CASML_DISABLE_PLUGINS"
"""Environment variable: ``1``/``all`` skips third-party plugins; ``a,b`` blocks those names."""

_ALL = {"1", "true", "yes", "on", "all", "*"}
_NONE = {"", "0", "false", "no", "off"}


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
    entries : tuple of casml.registry.Entry
        What it contributed, of every kind.
    """

    name: str
    origin: str
    module: str
    distribution: str | None
    hooks: tuple[str, ...]
    entries: tuple[Entry, ...]

    def of_kind(self, kind: str) -> tuple[Entry, ...]:
        """Its contributions of one kind.

        Parameters
        ----------
        kind : str
            A key of :data:`casml.registry.KINDS`.

        Returns
        -------
        tuple of casml.registry.Entry
        """
        return tuple(e for e in self.entries if e.kind == kind)


_SKIP_HINT = (
    "; to run without it, set {env}={name} (or {env}=1 to skip every third-party plugin), "
    "or pass --disable-plugins to the casml command"
)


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


def _skip_hint(name: str) -> str:
    return _SKIP_HINT.format(env=DISABLE_ENV, name=name)


class _BuiltinPlugin:
    """casml's own contributions as a pluggy plugin: :data:`casml.plugins.table.BUILTINS`."""

    @hookspecs.hookimpl
    def casml_register(self, registry: Registration) -> None:
        """Add every built-in contribution; see :func:`casml.hooks.specs.casml_register`."""
        load_target(BUILTIN_TABLE)(registry)


class PluginManager:
    """The registered casml plugins: their hooks and the registry they fill.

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
    registry : casml.registry.Registry
        Every contribution of every registered plugin, by kind and name.
    load_entrypoints : bool
        Whether the entry points were loaded (False also when
        ``CASML_DISABLE_PLUGINS`` skipped them).
    blocked : tuple of str
        The names blocked, by the argument and by ``CASML_DISABLE_PLUGINS``.

    Raises
    ------
    casml.errors.PluginLoadError
        If a plugin fails to import, to validate against the hook
        specifications or to register; ``.plugin`` names it.

    Examples
    --------
    >>> from casml.hooks.manager import PluginManager
    >>> manager = PluginManager(load_entrypoints=False)
    >>> manager.registry.names("retrieval")
    ['knn', 'radius']
    """

    def __init__(self, *, load_entrypoints: bool = True, blocked: Iterable[str] = ()) -> None:
        self._pm = pluggy.PluginManager(PROJECT_NAME)
        self._pm.add_hookspecs(hookspecs)
        self.registry = Registry()
        self._plugins: dict[str, tuple[str, str | None, tuple[Entry, ...]]] = {}
        skip_all, env_blocked = _disabled_from_env()
        self.load_entrypoints = load_entrypoints and not skip_all
        self.blocked = tuple(dict.fromkeys([*blocked, *env_blocked]))
        for name in self.blocked:
            self._pm.set_blocked(name)
        self._register(_BuiltinPlugin(), BUILTIN_PLUGIN, origin="builtin")
        if self.load_entrypoints:
            self._load_entrypoints()
        self.check_pending()

    @property
    def generation(self) -> int:
        """Changes whenever a plugin's contributions are added or removed."""
        return self.registry.generation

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
                raise PluginLoadError(ep.name, message + _skip_hint(ep.name)) from exc
            dist = getattr(ep, "dist", None)
            label = f"{dist.name} {dist.version}" if dist is not None else None
            self._register(plugin, ep.name, origin="entry point", distribution=label)

    def register(self, plugin: object, name: str | None = None) -> str | None:
        """Register a plugin (a module, class or instance with hooks) and let it contribute.

        Its ``casml_register`` hook, if any, runs at once, so its
        contributions are in :attr:`registry` on return; ``casml plugins``
        lists it as ``"registered"``.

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
        entries: tuple[Entry, ...] = ()
        impl = next(
            (i for i in self._pm.hook.casml_register.get_hookimpls() if i.plugin is plugin), None
        )
        if impl is not None:
            registration = Registration(registered, self.registry)
            try:
                impl.function(**{arg: registration for arg in impl.argnames})
                registration.commit()
            except KeyboardInterrupt:
                raise
            except BaseException as exc:
                self._pm.unregister(name=registered)
                hint = _skip_hint(registered) if origin == "entry point" else ""
                raise PluginLoadError(
                    registered, f"casml_register failed: {_describe_exception(exc)}{hint}"
                ) from exc
            entries = tuple(registration.entries)
        self._plugins[registered] = (origin, distribution, entries)
        return registered

    def unregister(self, name: str) -> None:
        """Remove a plugin, its hooks and its contributions (their names become free).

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
        if gone:
            self.registry.remove_plugin(name)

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
        """Tell whether a plugin of that name is registered (blocked names never are).

        Parameters
        ----------
        name : str
            A plugin name, e.g. an entry point's.

        Returns
        -------
        bool
        """
        return name in self._plugins

    def is_blocked(self, name: str) -> bool:
        """Tell whether a plugin name is blocked (argument or ``CASML_DISABLE_PLUGINS``).

        Parameters
        ----------
        name : str
            A plugin name.

        Returns
        -------
        bool
        """
        return self._pm.is_blocked(name)

    def origin(self, plugin: str) -> str | None:
        """How a plugin came: ``"builtin"``, ``"entry point"``, ``"registered"``, or None.

        Parameters
        ----------
        plugin : str
            A plugin name.

        Returns
        -------
        str or None
            None when no such plugin is registered.
        """
        record = self._plugins.get(plugin)
        return None if record is None else record[0]

    # -- information -------------------------------------------------------------------------
    def list_plugins(self) -> list[PluginInfo]:
        """Every registered plugin with its hooks and contributions, in registration order."""
        infos = []
        for name, (origin, distribution, entries) in self._plugins.items():
            plugin = self._pm.get_plugin(name)
            if isinstance(plugin, _BuiltinPlugin):  # its contributions are the table's rows
                module = BUILTIN_TABLE.partition(":")[0]
            else:
                module = getattr(plugin, "__name__", None) or (
                    f"{type(plugin).__module__}.{type(plugin).__qualname__}"
                )
            hooks = tuple(sorted(caller.name for caller in self._pm.get_hookcallers(plugin) or ()))
            infos.append(PluginInfo(name, origin, module, distribution, hooks, entries))
        return infos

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

    # Each facade method calls the hook of the same name with keyword arguments only (so
    # a new hook argument never shifts the others) and turns a plugin's exception into a
    # PluginLoadError naming it.  Their docstrings are made from the hook specifications
    # below the class (_facade_doc), so the parameters are written once, in hookspecs.
    def run_start(self, *, config: Any, output_dir: Any, units: list[str]) -> None:
        """Call :func:`~casml.hooks.specs.casml_run_start` on every plugin."""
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
        """Call :func:`~casml.hooks.specs.casml_trajectory` on every plugin."""
        self._call(
            "casml_trajectory",
            unit=unit,
            role=role,
            index=index,
            states=states,
            actions=actions,
            candidates=candidates,
        )

    def plans(
        self,
        *,
        unit: str,
        episode: int,
        states: Any,
        candidates: Any,
        returns: Any,
        best: Any,
    ) -> None:
        """Call :func:`~casml.hooks.specs.casml_plans` on every plugin."""
        self._call(
            "casml_plans",
            unit=unit,
            episode=episode,
            states=states,
            candidates=candidates,
            returns=returns,
            best=best,
        )

    def prediction_failure(self, *, unit: str, attempt: int, step: int, state: Any) -> None:
        """Call :func:`~casml.hooks.specs.casml_prediction_failure` on every plugin."""
        self._call("casml_prediction_failure", unit=unit, attempt=attempt, step=step, state=state)

    def unit_finished(self, *, unit: str, record: dict[str, Any]) -> None:
        """Call :func:`~casml.hooks.specs.casml_unit_finished` on every plugin."""
        self._call("casml_unit_finished", unit=unit, record=record)

    def run_end(self, *, result: Any) -> None:
        """Call :func:`~casml.hooks.specs.casml_run_end` on every plugin."""
        self._call("casml_run_end", result=result)

    def __repr__(self) -> str:
        return f"PluginManager(plugins={list(self._plugins)})"


_FACADE = {
    "run_start": "casml_run_start",
    "trajectory": "casml_trajectory",
    "plans": "casml_plans",
    "prediction_failure": "casml_prediction_failure",
    "unit_finished": "casml_unit_finished",
    "run_end": "casml_run_end",
}
"""Facade method -> the hook it calls."""


def _facade_doc(hook_name: str) -> str:
    """A facade method's docstring: the hook's own sections, and the error it raises."""
    spec_doc = inspect.cleandoc(getattr(hookspecs, hook_name).__doc__ or "")
    _, _, sections = spec_doc.partition("\n\n")
    raises = (
        "Raises\n------\ncasml.errors.PluginLoadError\n"
        "    If a plugin's hook raises; ``.plugin`` names it."
    )
    return (
        f"Call ``{hook_name}`` on every plugin, with keyword arguments.\n\n"
        f"{sections}\n\n{raises}\n\nSee Also\n--------\n"
        f"casml.hooks.specs.{hook_name} : The specification.\n"
    )


for _method, _hook in _FACADE.items():
    getattr(PluginManager, _method).__doc__ = _facade_doc(_hook)


def _traceback_codes(tb: TracebackType | None) -> Iterator[Any]:
    while tb is not None:
        yield tb.tb_frame.f_code
        tb = tb.tb_next
