"""Control of the arm: damped-least-squares Cartesian IK with joint and speed limits,
and the joint-increment step of joint control (:func:`joint_step`).

One control cycle turns a Cartesian displacement of the end effector into the
next joint command::

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ dx          (damped least squares, J = ∂p/∂q, 3 × 5)

taken at the current *command* (not the measured angles, as ALMotion's
Cartesian control does without sensor feedback), so servo sag under gravity
is not re-added every cycle.  A joint whose step would cross a position limit
is stopped at the limit and the remaining joints are solved again for the
rest of the displacement; then the step is scaled down, direction kept, until
no joint exceeds its velocity limit over the cycle.

The algorithm is one for every backend; the forward kinematics and position
Jacobian it needs come from a :class:`Kinematics` callable the backend
supplies: MuJoCo's own C kinematics on a dedicated ``MjData``
(:func:`casml.backends.mujoco_nao.mujoco_kinematics`) or the plain-float
chain of :meth:`casml.backends.nao_model.ArmModel.kinematics` (PyBullet, and
the default).  ``tests/test_backends.py`` checks that they agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import add, le, sub, truediv
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from .nao_model import ArmModel

__all__ = ["CYCLE", "CartesianIK", "Kinematics", "dls_step", "joint_step"]

CYCLE = 0.02
"""Length of one control cycle in seconds (ALMotion runs at 50 Hz)."""


class Kinematics(Protocol):
    """End-effector position and position Jacobian at joint angles, on plain floats.

    What :class:`CartesianIK` calls twice per cycle.  It may reuse internal
    buffers, but the lists it returns must be new (the IK keeps them).
    """

    def __call__(self, q: list[float], /) -> tuple[list[float], list[list[float]]]:
        """Forward kinematics and Jacobian at ``q``.

        Parameters
        ----------
        q : list of float
            Joint angles in radians, root to tip.

        Returns
        -------
        position : list of 3 float
            End-effector position in the torso frame, metres.
        rows : list of 3 lists of n_joints float
            The rows of ``d position / d q``, metres per radian.
        """
        ...


def _dls(
    rows: list[list[float]], dx: list[float], lam2: float, idx: list[int] | None = None
) -> list[float]:
    """``Jᵀ (J Jᵀ + λ² I)⁻¹ dx`` over the columns ``idx`` (None: all) of a 3-row Jacobian.

    On plain floats: for a 3 × 5 Jacobian this is several times faster than
    numpy, whose per-call overhead exceeds the arithmetic.
    """
    r0, r1, r2 = rows
    columns = zip(r0, r1, r2, strict=True) if idx is None else [(r0[k], r1[k], r2[k]) for k in idx]
    a = b = c = d = e = f = 0.0
    for x, y, z in columns:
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
    if idx is None:
        return [x * y0 + y * y1 + z * y2 for x, y, z in zip(r0, r1, r2, strict=True)]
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
    return np.array(_dls(rows, np.asarray(dx, dtype=np.float64).tolist(), damping**2))


def joint_step(q: list[float], dq: NDArray, lower: NDArray, upper: NDArray) -> list[float]:
    """The next joint command of joint control: ``q + dq`` clipped to the joint limits.

    The increment is added to the accumulated command (not to the measured
    angles, which would re-add the gravity sag every cycle, as for the IK);
    a joint pushed past a limit stays at it, and an increment back moves it
    off at once (the clipped excess is not remembered).

    Parameters
    ----------
    q : list of float
        Current joint command in radians, within the limits.
    dq : ndarray of shape (n_joints,)
        Joint increments in radians, already capped.
    lower, upper : ndarray of shape (n_joints,)
        Joint position limits in radians.

    Returns
    -------
    list of float
        New joint command, within the position limits.
    """
    target = np.add(q, dq)
    np.maximum(target, lower, out=target)  # np.clip, without its Python wrapper
    np.minimum(target, upper, out=target)
    return target.tolist()


@dataclass
class CartesianIK:
    """One-cycle Cartesian-to-joint controller for a five-joint arm.

    Parameters
    ----------
    model : ArmModel
        Joint position and velocity limits.
    damping : float
        DLS damping λ in metres.
    kinematics : Kinematics or None
        Forward kinematics and Jacobian at a joint command; None uses the
        model's plain-float chain, :meth:`ArmModel.kinematics`.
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
    kinematics: Kinematics | None = None
    cycle: float = CYCLE
    max_halvings: int = 4
    min_progress: float = 0.25

    def __post_init__(self) -> None:
        self._kin: Kinematics = self.kinematics or self.model.kinematics
        self._lower = self.model.lower.tolist()
        self._upper = self.model.upper.tolist()
        self._max_step = (self.model.velocity * self.cycle).tolist()
        self._all = list(range(self.model.n_joints))
        self._lam2 = self.damping**2

    def _limited(self, q: list[float], rows: list[list[float]], dx: list[float]) -> list[float]:
        """DLS step from ``q``; joints that would cross a limit stop at it, the rest re-solve."""
        target = list(map(add, q, _dls(rows, dx, self._lam2)))
        lower, upper = self._lower, self._upper
        if all(map(le, lower, target)) and all(map(le, target, upper)):
            return target
        out = [k for k in self._all if not lower[k] <= target[k] <= upper[k]]
        for k in out:
            target[k] = min(max(target[k], lower[k]), upper[k])
        rest = [dx[i] - sum(rows[i][k] * (target[k] - q[k]) for k in out) for i in range(3)]
        free = [k for k in self._all if k not in out]
        if free:
            for k, dk in zip(free, _dls(rows, rest, self._lam2, free), strict=True):
                target[k] = min(max(q[k] + dk, lower[k]), upper[k])
        return target

    def solve(self, q: list[float], dx: list[float]) -> list[float]:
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
        q : list of float
            Current joint command in radians, within the limits
            (``ndarray.tolist()``: the step works on plain floats).
        dx : list of 3 float
            Desired end-effector displacement in metres, torso frame.

        Returns
        -------
        list of float
            New joint command, within position limits and at most one cycle
            of each joint's velocity limit away from ``q``.
        """
        kin = self._kin
        d0, d1, d2 = dx
        p0, rows = kin(q)
        budget = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        target = self._limited(q, rows, dx)
        p1, rows1 = kin(target)
        rest = [p0[0] + d0 - p1[0], p0[1] + d1 - p1[1], p0[2] + d2 - p1[2]]
        r0, r1, r2 = rest
        if math.sqrt(r0**2 + r1**2 + r2**2) <= 0.25 * budget:
            step = list(map(sub, self._limited(target, rows1, rest), q))
        else:
            step = self._blocked(q, dx, p0, p1, list(map(sub, target, q)))
        # velocity limits: scale the whole step down, direction kept
        ratio = max(map(truediv, map(abs, step), self._max_step))
        if ratio > 1.0:
            step = [s / ratio for s in step]
        return list(map(add, q, step))

    def track(
        self, q0: list[float], positions: NDArray, settle: int = 20, cycles: int = 3
    ) -> NDArray:
        """Joint commands that follow a path of end-effector positions, by :meth:`solve`.

        A pose for a recording of hand positions alone (Cartesian control's
        states do not fix the five joints): the first position is reached
        from ``q0`` in up to ``settle`` cycles, each later one from the
        previous command in up to ``cycles`` cycles, each stopping once the
        hand is within 1 µm.  So the pose is one the controller itself
        would command on the way; where a position is out of its reach (a
        joint limit, full extension) the hand stops short of it.

        Parameters
        ----------
        q0 : list of float
            The joint command to start from (the backend's start pose), rad.
        positions : ndarray of shape (n_steps + 1, 3)
            End-effector positions in the torso frame, metres.
        settle : int, default=20
            The most cycles spent reaching ``positions[0]``.
        cycles : int, default=3
            The most cycles spent reaching each later position.

        Returns
        -------
        ndarray of shape (n_steps + 1, n_joints)
            The joint command at each position, rad, within the limits.
        """
        kin = self._kin
        q = list(q0)
        out = np.empty((len(positions), len(q)))
        for t, goal in enumerate(np.asarray(positions, dtype=np.float64).tolist()):
            for _ in range(settle if t == 0 else cycles):
                p = kin(q)[0]
                dx = [goal[0] - p[0], goal[1] - p[1], goal[2] - p[2]]
                if math.sqrt(dx[0] ** 2 + dx[1] ** 2 + dx[2] ** 2) < 1e-6:
                    break
                q = self.solve(q, dx)
            out[t] = q
        return out

    def _blocked(
        self, q: list[float], dx: list[float], p0: list[float], p1: list[float], step: list[float]
    ) -> list[float]:
        """The step for a blocked goal (a limit, full reach), or zeros: see :meth:`solve`.

        Accepts only a displacement inside the ball whose diameter is ``dx``,
        which the exact projection of ``dx`` onto the reachable directions
        satisfies, so the arm never moves away from the goal nor more than
        ``|dx|/2`` sideways.
        """
        kin = self._kin
        budget = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
        half = [0.5 * v for v in dx]
        p = p1
        for _ in range(self.max_halvings + 1):
            moved = [p[i] - p0[i] - half[i] for i in range(3)]
            if math.sqrt(moved[0] ** 2 + moved[1] ** 2 + moved[2] ** 2) <= 0.5 * budget:
                break
            step = [0.5 * s for s in step]
            p = kin([qk + s for qk, s in zip(q, step, strict=True)])[0]
        else:
            return [0.0] * len(q)
        # Crawling along a limit with large joint motions for a sliver of
        # the commanded displacement is worse than stopping.
        progress = sum((p[i] - p0[i]) * dx[i] for i in range(3)) / budget if budget else 0.0
        if progress < self.min_progress * budget:
            return [0.0] * len(q)
        return step
