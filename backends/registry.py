"""Named backends, resolved lazily from ``"module:Class"`` entry points.

Like gymnasium's registry: registering a backend stores a string, and the
module (with its simulator) is imported only when the backend is built or its
parameters are asked for, so ``import casml`` never loads MuJoCo or PyBullet.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Protocol

from pydantic import BaseModel

from .base import Backend

__all__ = ["BackendRegistry", "BackendSpec", "get_backend_registry", "make_backend"]

BUILTIN_BACKENDS = (
    ("mujoco", "casml.backends.mujoco_nao:MujocoNaoBackend"),
    ("pybullet", "casml.backends.pybullet_nao:PybulletNaoBackend"),
)


class _BackendClass(Protocol):
    """What an entry point names: a backend class with a pydantic ``Params`` model.

    Not :class:`Backend` itself: the protocol describes instances, and a
    backend need not derive from :class:`~casml.backends.base.BaseBackend`.
    """

    Params: type[BaseModel]

    def __call__(self, **params: Any) -> Backend: ...


@dataclass(frozen=True)
class BackendSpec:
    """One registered backend.

    Parameters
    ----------
    name : str
        The name ``make_backend`` takes.
    entry_point : str
        ``"package.module:Class"``.
    plugin : str
        Who registered it (``"casml"`` for the built-ins).
    """

    name: str
    entry_point: str
    plugin: str

    def load(self) -> _BackendClass:
        """Import and return the backend class."""
        module_name, sep, attribute = self.entry_point.partition(":")
        if not sep or not module_name or not attribute:
            raise ValueError(
                f"backend {self.name!r}: entry_point must be 'module:Class', "
                f"got {self.entry_point!r}"
            )
        module = importlib.import_module(module_name)
        try:
            return getattr(module, attribute)
        except AttributeError:
            raise ValueError(
                f"backend {self.name!r}: module {module_name!r} has no attribute {attribute!r}"
            ) from None


class BackendRegistry:
    """A name → entry point table of backends.

    Examples
    --------
    >>> registry = BackendRegistry()
    >>> registry.add("mine", "mypackage.arm:MyBackend", plugin="mypackage")
    >>> registry.names()
    ['mine']
    """

    def __init__(self) -> None:
        self._specs: dict[str, BackendSpec] = {}

    def add(self, name: str, entry_point: str, *, plugin: str = "casml") -> None:
        """Register a backend.

        Parameters
        ----------
        name : str
            Name to build it by.
        entry_point : str
            ``"module:Class"``; the class takes its parameters as keywords and
            has a pydantic ``Params`` model.
        plugin : str
            The registering plugin, named in conflicts.

        Raises
        ------
        ValueError
            If ``name`` is already registered (naming both plugins) or the
            entry point is not of the form ``"module:Class"``.
        """
        if not isinstance(name, str) or not name:
            raise ValueError(f"backend name must be a non-empty str, got {name!r}")
        module_name, sep, attribute = entry_point.partition(":")
        if not sep or not module_name or not attribute:
            raise ValueError(
                f"backend {name!r}: entry_point must be 'module:Class', got {entry_point!r}"
            )
        if name in self._specs:
            other = self._specs[name].plugin
            raise ValueError(
                f"backend {name!r} from plugin {plugin!r} is already registered by plugin {other!r}"
            )
        self._specs[name] = BackendSpec(name, entry_point, plugin)

    def names(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._specs)

    def spec(self, name: str) -> BackendSpec:
        """The registration of ``name``; unknown names raise ValueError listing the known.

        Parameters
        ----------
        name : str
            A registered backend name, e.g. ``"mujoco"``.

        Returns
        -------
        BackendSpec
            Its entry point and registering plugin; nothing is imported.

        Raises
        ------
        ValueError
            If ``name`` is not registered (or not a str); the message lists
            the registered names.
        """
        try:
            return self._specs[name]
        except (KeyError, TypeError):
            known = ", ".join(repr(n) for n in self.names()) or "none"
            raise ValueError(f"unknown backend {name!r}; registered backends: {known}") from None

    def params_model(self, name: str) -> type[BaseModel]:
        """The pydantic ``Params`` model of backend ``name`` (imports its module).

        Parameters
        ----------
        name : str
            A registered backend name.

        Returns
        -------
        type of pydantic.BaseModel
            The backend class's ``Params``: its parameters, with their
            defaults, constraints and units in the field descriptions.

        Raises
        ------
        ValueError
            For an unknown name, or an entry point whose module lacks the class.
        ImportError
            If the backend's module cannot be imported (the built-in modules
            import their simulator only when a backend is built).
        """
        return self.spec(name).load().Params

    def make(self, name: str, **params: Any) -> Backend:
        """Build backend ``name`` with keyword parameters.

        Parameters
        ----------
        name : str
            A registered backend name.
        **params
            The backend's parameters, validated by its ``Params`` model
            (e.g. ``servo_noise=0.0`` for ``"mujoco"``).

        Returns
        -------
        Backend
            A new backend instance; call ``reset`` before ``step``, and
            ``close`` when done.

        Raises
        ------
        ValueError
            For an unknown name or an invalid parameter (``backend.<param>: ...``).
        casml.errors.BackendUnavailable
            If the backend's simulator is not installed.
        """
        cls = self.spec(name).load()
        return cls(**params)


def get_backend_registry() -> BackendRegistry:
    """The process-wide backends: the built-ins and those plugins contribute.

    This is :attr:`casml.plugins.PluginManager.backends` of
    :func:`casml.plugins.get_plugin_manager`, so a backend a third-party
    plugin registers is built by :func:`make_backend` too, and replacing the
    manager (:func:`casml.plugins.set_plugin_manager`) replaces the backends.

    Returns
    -------
    BackendRegistry
        The current manager's registry (fetch it anew rather than keeping it:
        unregistering a plugin rebuilds it).
    """
    from casml.plugins.manager import get_plugin_manager  # plugins import this module

    return get_plugin_manager().backends


def make_backend(name: str, **params: Any) -> Backend:
    """Build a registered backend by name, like ``gymnasium.make``.

    Parameters
    ----------
    name : str
        ``"mujoco"``, ``"pybullet"`` or a plugin's backend.
    **params
        The backend's parameters, validated by its ``Params`` model.

    Returns
    -------
    Backend

    Examples
    --------
    >>> import casml
    >>> backend = casml.make_backend("mujoco", servo_noise=0.0)
    >>> backend.reset(seed=1).shape
    (3,)
    >>> backend.close()
    """
    return get_backend_registry().make(name, **params)
