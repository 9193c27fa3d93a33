"""``two_link_arm``: a planar shoulder-elbow arm driven by joint torques, simulated in numpy.

The arm moves in a plane, like a robotic manipulandum or a human arm on a
table: a shoulder joint at the origin, an upper arm of length ``l1``, an
elbow, a forearm of length ``l2`` ending at the hand.  Both links are uniform
rods.  An action is a pair of joint torques (N m), held for one control step
of ``step_seconds``; the rigid-body equations

    M(q) q̈ + c(q, q̇) + g(q) + b q̇ = τ + ε,     ε ~ N(0, torque_noise² I) per step

are integrated with semi-implicit Euler steps of ``physics_timestep``.  A
joint that reaches its limit stops there (an inelastic end stop).

The state has 7 dimensions in three units: the joint angles ``q_shoulder``,
``q_elbow`` (rad), their velocities ``dq_shoulder``, ``dq_elbow`` (rad/s),
the hand position ``hand_x``, ``hand_y`` (m) and the ``reach``, the hand's
distance from the shoulder (m).  Actions are torques, not state
displacements (``action_is_displacement = False``).

Use it in a run config::

    backend: {name: two_link_arm, torque_noise: 0.05}
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from casml.backends import BaseBackend, BaseParams
from casml.learner.protocols import SpaceInfo

__all__ = ["JOINT_HIGH", "JOINT_LOW", "TwoLinkArm", "TwoLinkArmParams"]

JOINT_LOW = (-0.6, 0.0)
"""Lower joint limits (shoulder, elbow), rad: the elbow does not hyperextend."""

JOINT_HIGH = (2.4, 2.6)
"""Upper joint limits (shoulder, elbow), rad."""


class TwoLinkArmParams(BaseParams):
    """Parameters of the two-link arm: geometry, masses, timing, noise.

    The defaults are an adult's arm: a 0.30 m, 1.9 kg upper arm and a
    0.35 m, 1.5 kg forearm with hand.
    """

    l1: float = Field(0.30, gt=0, le=5, description="Upper arm length, m (> 0).")
    l2: float = Field(0.35, gt=0, le=5, description="Forearm length, elbow to hand, m (> 0).")
    m1: float = Field(1.9, gt=0, le=1000, description="Upper arm mass, kg (> 0).")
    m2: float = Field(1.5, gt=0, le=1000, description="Forearm mass, kg (> 0).")
    damping: float = Field(
        0.2, ge=0, le=100, description="Viscous friction of each joint, N m s/rad (>= 0)."
    )
    gravity: float = Field(
        0.0,
        ge=0,
        le=20,
        description="Gravity along -y in the arm's plane, m/s^2: 0 for a horizontal plane "
        "(the default), 9.81 for a vertical one.",
    )
    max_torque: float = Field(
        4.0,
        gt=0,
        le=1000,
        description="Cap on the Euclidean norm of a torque command, N m; a larger one is "
        "scaled down to it, keeping its direction.",
    )
    torque_noise: float = Field(
        0.05, ge=0, le=100, description="Std of the torque noise added to each joint per step, N m."
    )
    start_pose: tuple[float, float] = Field(
        (0.5, 1.5), description="Joint angles (shoulder, elbow) at reset, rad."
    )
    start_noise: float = Field(
        0.02, ge=0, le=1, description="Std of the Gaussian added to each start angle, rad."
    )
    step_seconds: float = Field(
        0.02, gt=0, le=1, description="Duration of one action (control step), s."
    )
    physics_timestep: float = Field(
        0.002,
        gt=0,
        le=0.02,
        description="Integration step, s; must divide step_seconds (at most 0.02 s).",
    )

    @model_validator(mode="after")
    def _check(self) -> TwoLinkArmParams:
        bad = [
            f"{joint}={angle} not in [{lo}, {hi}]"
            for joint, angle, lo, hi in zip(
                ("shoulder", "elbow"), self.start_pose, JOINT_LOW, JOINT_HIGH, strict=True
            )
            if not lo <= angle <= hi
        ]
        if bad:
            raise ValueError("start_pose outside the joint limits: " + "; ".join(bad))
        n = self.step_seconds / self.physics_timestep
        if abs(n - round(n)) > 1e-9 * n:
            raise ValueError(
                f"physics_timestep must divide step_seconds ({self.step_seconds} s), got "
                f"{self.physics_timestep}"
            )
        return self


class TwoLinkArm(BaseBackend):
    """A planar two-link arm under joint-torque control (7-D state, 2-D action).

    Parameters
    ----------
    **params
        Fields of :class:`TwoLinkArmParams`.

    Attributes
    ----------
    metadata : casml.learner.protocols.SpaceInfo
        State ``q_shoulder, q_elbow`` (rad), ``dq_shoulder, dq_elbow``
        (rad/s), ``hand_x, hand_y, reach`` (m), bounded by the joint limits
        and the arm's length; action ``tau_shoulder, tau_elbow`` (N m) in
        ``±max_torque``; not displacements.
    action_cap : float
        ``max_torque``: ``step`` scales a longer torque vector down to it.
    step_seconds : float
        Duration of one action, s (run records and figures read it).

    Examples
    --------
    >>> import numpy as np
    >>> arm = TwoLinkArm(torque_noise=0.0, start_noise=0.0)
    >>> s0 = arm.reset(seed=0)
    >>> s0.shape, arm.metadata.action_names
    ((7,), ('tau_shoulder', 'tau_elbow'))
    >>> s1 = arm.step(np.array([0.5, 0.0]))
    >>> bool(s1[2] > 0)   # the shoulder starts turning
    True
    """

    Params: ClassVar[type[BaseParams]] = TwoLinkArmParams
    params: TwoLinkArmParams
    state_dim = 7
    action_dim = 2
    state_names: ClassVar[tuple[str, ...]] = (
        "q_shoulder",
        "q_elbow",
        "dq_shoulder",
        "dq_elbow",
        "hand_x",
        "hand_y",
        "reach",
    )
    state_units: ClassVar[tuple[str, ...]] = ("rad", "rad", "rad/s", "rad/s", "m", "m", "m")
    action_names: ClassVar[tuple[str, ...]] = ("tau_shoulder", "tau_elbow")
    action_units: ClassVar[tuple[str, ...]] = ("N m", "N m")
    action_is_displacement: ClassVar[bool] = False

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        p = self.params
        self.action_cap = p.max_torque
        lc1, lc2 = p.l1 / 2, p.l2 / 2
        i1, i2 = p.m1 * p.l1**2 / 12, p.m2 * p.l2**2 / 12
        # M(q) = [[alpha + 2 beta cos q2, delta + beta cos q2], [delta + beta cos q2, delta]]
        self._alpha = i1 + i2 + p.m1 * lc1**2 + p.m2 * (p.l1**2 + lc2**2)
        self._beta = p.m2 * p.l1 * lc2
        self._delta = i2 + p.m2 * lc2**2
        self._g1 = (p.m1 * lc1 + p.m2 * p.l1) * p.gravity
        self._g2 = p.m2 * lc2 * p.gravity
        self._substeps = round(p.step_seconds / p.physics_timestep)
        self._low = np.array(JOINT_LOW)
        self._high = np.array(JOINT_HIGH)
        self._q = np.zeros(2)
        self._dq = np.zeros(2)

    @property
    def step_seconds(self) -> float:
        """Duration of one action, s (``params.step_seconds``); figures put time on the axis."""
        return self.params.step_seconds

    def _space_info(self) -> SpaceInfo:
        """The declared spaces, with state bounds from the joint limits and link lengths."""
        reach = self.params.l1 + self.params.l2
        inf = math.inf
        return dataclasses.replace(
            super()._space_info(),
            state_low=(*JOINT_LOW, -inf, -inf, -reach, -reach, 0.0),
            state_high=(*JOINT_HIGH, inf, inf, reach, reach, reach),
        )

    # ------------------------------------------------------------------ physics
    def _state(self) -> NDArray:
        q1, q2 = self._q
        l1, l2 = self.params.l1, self.params.l2
        x = l1 * math.cos(q1) + l2 * math.cos(q1 + q2)
        y = l1 * math.sin(q1) + l2 * math.sin(q1 + q2)
        return np.array([q1, q2, self._dq[0], self._dq[1], x, y, math.hypot(x, y)])

    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        jitter = self.params.start_noise * rng.standard_normal(2)
        self._q = np.clip(np.asarray(self.params.start_pose) + jitter, self._low, self._high)
        self._dq = np.zeros(2)
        return self._state()

    def _apply_action(self, action: NDArray) -> NDArray:
        noise = self.params.torque_noise * self.np_random.standard_normal(2)
        tau1, tau2 = float(action[0] + noise[0]), float(action[1] + noise[1])
        dt, b = self.params.physics_timestep, self.params.damping
        alpha, beta, delta, g1, g2 = self._alpha, self._beta, self._delta, self._g1, self._g2
        (lo1, lo2), (hi1, hi2) = JOINT_LOW, JOINT_HIGH
        q1, q2 = float(self._q[0]), float(self._q[1])
        dq1, dq2 = float(self._dq[0]), float(self._dq[1])
        cos, sin = math.cos, math.sin
        for _ in range(self._substeps):  # plain floats: 2x2 numpy arrays cost more than the maths
            c2, h = cos(q2), beta * sin(q2)
            m11, m12 = alpha + 2 * beta * c2, delta + beta * c2
            weight = g2 * cos(q1 + q2)
            r1 = tau1 + h * dq2 * (2 * dq1 + dq2) - g1 * cos(q1) - weight - b * dq1
            r2 = tau2 - h * dq1 * dq1 - weight - b * dq2
            det = m11 * delta - m12 * m12  # > 0: M(q) is positive definite for every q2
            dq1 += dt * (delta * r1 - m12 * r2) / det
            dq2 += dt * (m11 * r2 - m12 * r1) / det
            q1 += dt * dq1
            q2 += dt * dq2
            # inelastic end stops: a joint at its limit keeps no velocity into it
            if q1 < lo1 or q1 > hi1:
                q1 = min(max(q1, lo1), hi1)
                dq1 = 0.0
            if q2 < lo2 or q2 > hi2:
                q2 = min(max(q2, lo2), hi2)
                dq2 = 0.0
        self._q = np.array([q1, q2])
        self._dq = np.array([dq1, dq2])
        state = self._state()
        if not np.isfinite(state).all():
            raise RuntimeError(
                "two_link_arm: the simulation diverged (non-finite state); reduce "
                "physics_timestep or max_torque, then reset"
            )
        return state
