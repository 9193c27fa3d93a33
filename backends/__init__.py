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

import warnings
from typing import Any

from .base import Backend, BaseBackend, BaseParams, SpaceInfo, clip_norm
from .factory import make_backend

__all__ = [
    "Backend",
    "BaseBackend",
    "BaseParams",
    "SpaceInfo",
    "clip_norm",
    "make_backend",
]


def __getattr__(name: str) -> Any:
    # casml 0.1 exported the backend checks here; they live with every other check now
    if name == "check_backend":
        warnings.warn(
            "casml.backends.check_backend moved to casml.testing.check_backend in casml 0.2",
            DeprecationWarning,
            stacklevel=2,
        )
        from casml.testing.backends import check_backend

        return check_backend
    raise AttributeError(f"module 'casml.backends' has no attribute {name!r}")
