"""Simulated robots behind one protocol: the Nao left arm in MuJoCo and PyBullet.

``import casml.backends`` loads neither simulator; ``make_backend`` imports a
backend's module when it is first built.

Examples
--------
>>> import casml
>>> with casml.make_backend("mujoco") as arm:
...     s0 = arm.reset(seed=0)
...     s1 = arm.step([0.0, 0.0, 0.004])
...     arm.metadata.action_names
('dx', 'dy', 'dz')
"""

from __future__ import annotations

from .base import Backend, BaseBackend, BaseParams, SpaceInfo, clip_norm
from .checks import check_backend
from .factory import make_backend

__all__ = [
    "Backend",
    "BaseBackend",
    "BaseParams",
    "SpaceInfo",
    "check_backend",
    "clip_norm",
    "make_backend",
]
