"""The built-in plugin: casml's own strategies and the MuJoCo and PyBullet backends.

The plugin manager registers this module explicitly under the name
``"casml"`` (it is not an entry point), before any third-party plugin.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from casml.plugins.hookspecs import hookimpl

if TYPE_CHECKING:
    from casml.plugins.manager import Registration

__all__ = ["casml_register"]


@hookimpl
def casml_register(registry: Registration) -> None:
    """Add the built-in strategies and backends (their modules are imported lazily).

    The strategies are those of ``casml.plugins.BUILTIN_STRATEGIES``; the
    backends (``"mujoco"``, ``"pybullet"``) are added as ``"module:Class"``
    strings, so neither simulator is imported until a backend is built.  See
    :func:`casml.plugins.hookspecs.casml_register`.

    Parameters
    ----------
    registry : casml.plugins.manager.Registration
        The plugin manager's registration object for this plugin
        (``"casml"``); its ``add_strategy`` and ``add_backend`` check each
        name at once.
    """
    from casml.backends.registry import BUILTIN_BACKENDS
    from casml.plugins import BUILTIN_STRATEGIES

    for cls in BUILTIN_STRATEGIES:
        registry.add_strategy(cls)
    for name, entry_point in BUILTIN_BACKENDS:
        registry.add_backend(name, entry_point)
