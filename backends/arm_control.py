"""Cartesian control of the arm: damped-least-squares IK with joint and speed limits.

One control cycle turns a Cartesian displacement of the end effector into the
next joint command::

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ dx          (damped least squares, J = ∂p/∂q, 3 × 5)

taken at the current *command* (not the measured angles, as ALMotion's
Cartesian control does without sensor feedback), so servo sag under gravity
is not re-added every cycle.  A joint whose step would cross a position limit
is stopped at the limit and the remaining joints are solved again for the
rest of the displacement; then the step is scaled down, direction kept, until
no joint exceeds its velocity limit over the cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .nao_model import ArmModel

__all__ = ["CYCLE", "CartesianIK", "dls_step"]

CYCLE = 0.02
"""Length of one control cycle in seconds (ALMotion runs at 50 Hz)."""


def _dls(rows: list[list[float]], dx: list[float], lam2: float, idx: list[int]) -> list[float]:
    """``Jᵀ (J Jᵀ + λ² I)⁻¹ dx`` over the columns ``idx`` of a 3-row Jacobian, on floats."""
    r0, r1, r2 = rows
    a = b = c = d = e = f = 0.0
    for k in idx:
        x, y, z = r0[k], r1[k], r2[k]
        a += x * x
        b += x * y
        c += x * z
        d += y * y
        e += y * z
        f += z * z
    a += lam2
    d += lam2
    f += lam2
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    u, v, w = dx
    y0 = (c00 * u + c01 * v + c02 * w) / det
    y1 = (c01 * u + c11 * v + c12 * w) / det
    y2 = (c02 * u + c12 * v + c22 * w) / det
    return [r0[k] * y0 + r1[k] * y1 + r2[k] * y2 for k in idx]


def dls_step(jacobian: NDArray, dx: NDArray, damping: float) -> NDArray:
    """Damped-least-squares joint step for a Cartesian displacement.

    Parameters
    ----------
    jacobian : ndarray of shape (3, n_joints)
        Position Jacobian in metres per radian.
    dx : ndarray of shape (3,)
        Desired displacement in metres.
    damping : float
        λ in metres; regularises the step near singular poses.

    Returns
    -------
    ndarray of shape (n_joints,)
        Joint step ``Jᵀ (J Jᵀ + λ² I)⁻¹ dx`` in radians.
    """
    rows = np.asarray(jacobian, dtype=np.float64).tolist()
    idx = list(range(len(rows[0])))
    return np.array(_dls(rows, np.asarray(dx, dtype=np.float64).tolist(), damping**2, idx))


@dataclass
class CartesianIK:
    """One-cycle Cartesian-to-joint controller for a five-joint arm.

    Parameters
    ----------
    model : ArmModel
        Kinematics and limits.
    damping : float
        DLS damping λ in metres.
    cycle : float
        Control period in seconds; velocity limits bound a step to
        ``velocity * cycle`` radians per joint.
    max_halvings : int
        How often a step that would end farther from the goal than not
        moving is halved before it is dropped.
    min_progress : float
        A blocked step that moves the end effector along ``dx`` by less than
        this fraction of ``|dx|`` is dropped: the arm stops at the limit.
    """

    model: ArmModel
    damping: float
    cycle: float = CYCLE
    max_halvings: int = 4
    min_progress: float = 0.25

    def __post_init__(self) -> None:
        self._lower = self.model.lower.tolist()
        self._upper = self.model.upper.tolist()
        self._max_step = (self.model.velocity * self.cycle).tolist()
        self._all = list(range(self.model.n_joints))
        self._lam2 = self.damping**2

    def _limited(self, q: list[float], rows: list[list[float]], dx: list[float]) -> list[float]:
        """DLS step from ``q``; joints that would cross a limit stop at it, the rest re-solve."""
        lower, upper = self._lower, self._upper
        target = [qk + dk for qk, dk in zip(q, _dls(rows, dx, self._lam2, self._all), strict=True)]
        out = [k for k in self._all if not lower[k] <= target[k] <= upper[k]]
        if not out:
            return target
        for k in out:
            target[k] = min(max(target[k], lower[k]), upper[k])
        rest = [dx[i] - sum(rows[i][k] * (target[k] - q[k]) for k in out) for i in range(3)]
        free = [k for k in self._all if k not in out]
        if free:
            for k, dk in zip(free, _dls(rows, rest, self._lam2, free), strict=True):
                target[k] = min(max(q[k] + dk, lower[k]), upper[k])
        return target

    def solve(self, q: NDArray, dx: NDArray) -> NDArray:
        """The next joint command for a displacement from the command ``q``.

        One limited DLS step; if it lands within ``|dx|/4`` of the goal
        ``p(q) + dx`` (the normal case), one Newton refinement removes its
        linearisation error.  Otherwise the goal is blocked (a joint limit,
        full extension) and the step is halved until the displacement it
        produces lies in the ball of diameter ``dx`` (no motion away from
        the goal, at most ``|dx|/2`` sideways); it is dropped after
        ``max_halvings``, or when it would advance less than
        ``min_progress · |dx|`` along ``dx``: the arm stops at the limit
        instead of wandering.

        Parameters
        ----------
        q : ndarray of shape (n_joints,)
            Current joint command in radians, within the limits.
        dx : ndarray of shape (3,)
            Desired end-effector displacement in metres, torso frame.

        Returns
        -------
        ndarray of shape (n_joints,)
            New joint command, within position limits and at most one cycle
            of each joint's velocity limit away from ``q``.
        """
        kin = self.model.kinematics
        ql = q.tolist()
        d = dx.tolist()
        p0, rows = kin(ql)
        goal = [p0[0] + d[0], p0[1] + d[1], p0[2] + d[2]]
        budget = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        target = self._limited(ql, rows, d)
        p1, rows1 = kin(target)
        rest = [goal[0] - p1[0], goal[1] - p1[1], goal[2] - p1[2]]
        if math.sqrt(rest[0] ** 2 + rest[1] ** 2 + rest[2] ** 2) <= 0.25 * budget:
            target = self._limited(target, rows1, rest)
            step = [t - qk for t, qk in zip(target, ql, strict=True)]
        else:
            # Blocked (a limit, full reach): accept only a displacement inside
            # the ball whose diameter is dx, which the exact projection of dx
            # onto the reachable directions satisfies, so the arm never moves
            # away from the goal nor more than |dx|/2 sideways.
            half = [0.5 * v for v in d]
            step = [t - qk for t, qk in zip(target, ql, strict=True)]
            p = p1
            for _ in range(self.max_halvings + 1):
                moved = [p[i] - p0[i] - half[i] for i in range(3)]
                if math.sqrt(moved[0] ** 2 + moved[1] ** 2 + moved[2] ** 2) <= 0.5 * budget:
                    break
                step = [0.5 * s for s in step]
                p = kin([qk + s for qk, s in zip(ql, step, strict=True)])[0]
            else:
                step = [0.0] * len(ql)
            # Crawling along a limit with large joint motions for a sliver of
            # the commanded displacement is worse than stopping.
            progress = sum((p[i] - p0[i]) * d[i] for i in range(3)) / budget if budget else 0.0
            if progress < self.min_progress * budget:
                step = [0.0] * len(ql)
        ratio = max(abs(s) / m for s, m in zip(step, self._max_step, strict=True))
        if ratio > 1.0:
            step = [s / ratio for s in step]
        return np.array([qk + s for qk, s in zip(ql, step, strict=True)])
