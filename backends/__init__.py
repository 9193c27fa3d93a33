"""Simulated robots behind one protocol: the Nao left arm in MuJoCo and PyBullet.

``import casml.backends`` loads neither simulator; ``make_backend`` imports a
backend's module when it is first built.

Examples
--------
>>> import casml
>>> with casml.make_backend("mujoco") as arm:
...     s0 = arm.reset(seed=0)
...     s1 = arm.step([0.0, 0.0, 0.004])
"""

from __future__ import annotations

from .base import Backend, BaseBackend, BaseParams, clip_norm
from .checks import check_backend
from .registry import BackendRegistry, get_backend_registry, make_backend

__all__ = [
    "Backend",
    "BackendRegistry",
    "BaseBackend",
    "BaseParams",
    "check_backend",
    "clip_norm",
    "get_backend_registry",
    "make_backend",
]
