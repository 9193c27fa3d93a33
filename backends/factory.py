"""Named backends, built like ``gymnasium.make`` from the registry.

Registering a backend stores a ``"module:Class"`` string, and the module
(with its simulator) is imported only when the backend is built or its
parameters are asked for, so ``import casml`` never loads MuJoCo or PyBullet.
Without a registry, :func:`make_backend` builds the built-in backends
(:func:`casml.registry.builtin_registry`); a run passes the registry its
plugin manager filled, so plugin backends are built the same way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from casml.registry import Registry

    from .base import Backend

__all__ = ["make_backend"]


def make_backend(name: str, /, *, registry: Registry | None = None, **params: Any) -> Backend:
    """Build a registered backend by name, like ``gymnasium.make``.

    Parameters
    ----------
    name : str
        ``"mujoco"``, ``"pybullet"`` or a plugin's backend.
    registry : casml.registry.Registry, optional
        Where to look the name up; default: the built-in backends only (no
        plugin is loaded).  Pass ``PluginManager().registry`` for the
        backends of installed plugins.
    **params
        The backend's parameters, validated by its ``Params`` model.

    Returns
    -------
    Backend

    Raises
    ------
    casml.ConfigError
        (a ValueError) for an unknown name, listing the registered ones.
    casml.BackendUnavailable
        If the backend's simulator is not installed.

    Examples
    --------
    >>> import casml
    >>> backend = casml.make_backend("mujoco", servo_noise=0.0)
    >>> backend.reset(seed=1).shape
    (3,)
    >>> backend.close()
    """
    if registry is None:
        from casml.registry import builtin_registry

        registry = builtin_registry()
    return registry.make_backend(name, **params)
