"""What the MuJoCo and PyBullet Nao arms share: parameters, the step, the noise.

Two controls, chosen by the ``control`` parameter:

* ``"cartesian"`` (the default, the paper's): the state is the left end
  effector's position (x, y, z) in the torso frame, metres; an action is a
  Cartesian displacement (dx, dy, dz) of it in metres, at most ``max_step``
  long (Euclidean norm; a longer one is scaled down, direction kept).
* ``"joint"``: an action is an increment of the five joint angles
  (:data:`~.nao_model.ARM_JOINTS` order), rad, each clipped to
  ``±max_joint_step``; the state is the five measured joint angles (rad)
  followed by the end-effector position (m), 8 values.

One :meth:`~casml.backends.BaseBackend.step` is one 20 ms ALMotion cycle:

1. the action becomes the next joint command: under Cartesian control by
   damped-least-squares IK at the current command
   (:class:`~.arm_control.CartesianIK`: position limits, then velocity
   limits); under joint control by adding the increment to the command and
   clipping it to the joint limits (:func:`~.arm_control.joint_step`);
2. the servo targets are the command plus the servo error of
   :class:`~.noise.ArmNoise` (drift + white noise), clipped to the limits;
3. the simulator runs 20 ms of physics with gravity under position servos;
4. the state is the simulated end-effector position plus sensor noise
   (joint control: preceded by the simulated joint angles);
5. a diverged simulation raises ``RuntimeError`` (:meth:`NaoArmBackend._check_motion`:
   a NaN/inf or impossibly far-moved end effector; the MuJoCo backend also
   reads MuJoCo's instability warnings).

A simulator subclass implements only ``_sim_reset``, ``_sim_cycle``,
``_sim_effector``, ``_sim_joints``, ``forward_kinematics`` and, when it holds
resources, ``_close_sim``.  The IK uses the plain-float kinematics of
:class:`~.nao_model.ArmModel` unless the subclass hands it the simulator's own
(:meth:`NaoArmBackend._set_kinematics`, as the MuJoCo backend does).

The step allocates only what it returns: the joint command is a list of
floats (the IK works on floats), the servo targets and the noise live in
preallocated buffers.
"""

from __future__ import annotations

import copy
import math
from abc import abstractmethod
from collections.abc import Callable, Mapping
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, field_validator, model_validator

from .arm_control import CYCLE, CartesianIK, Kinematics, joint_step
from .base import BaseBackend, BaseParams, SpaceInfo
from .nao_model import ARM_JOINTS, ArmModel, arm_link_points, load_arm_model
from .noise import ArmNoise

__all__ = [
    "CONTROLS",
    "DEFAULT_MAX_JOINT_STEP",
    "JOINT_ACTION_NAMES",
    "JOINT_STATE_NAMES",
    "MAX_JOINT_STEP",
    "START_POSE",
    "NaoArmBackend",
    "NaoArmParams",
]

START_POSE = (0.8, 0.3, -1.2, -1.3, 0.0)
"""Default start pose (rad, ARM_JOINTS order): arm down-forward, elbow bent ~75°."""

DEFAULT_SERVO_DRIFT = (1.2e-3, 0.0, 0.0, 5.0e-4, 0.0)
"""Drift-rate stds (rad/cycle): mostly the shoulder pitch, which carries the arm's
weight, some elbow roll; calibrated with the 74-step ``lift`` motion (docs/backends.md)."""

Float5 = tuple[float, float, float, float, float]

MAX_SERVO_DRIFT = 0.01
"""Upper bound of each joint's drift-rate std, rad/cycle: 8× the calibrated shoulder
value.  At 0.01 the offset's std reaches 1 rad after 100 cycles, a quarter to two
thirds of a joint's range; more drives the servo targets into the joint limits
within one episode."""

DriftStd = Annotated[float, Field(ge=0, le=MAX_SERVO_DRIFT)]
DriftStd5 = tuple[DriftStd, DriftStd, DriftStd, DriftStd, DriftStd]

MIN_PHYSICS_TIMESTEP = 1e-4
"""Shortest physics timestep, s (200 physics steps per cycle); shorter ones only
cost time (from 0.5 ms down, the trajectories change by < 0.03 mm)."""

CONTROLS = ("cartesian", "joint")
"""The values of ``control``: Cartesian displacements (the paper's) or joint increments."""

Control = Literal["cartesian", "joint"]

MAX_JOINT_STEP = 0.14
"""Upper bound of ``max_joint_step``, rad: the slowest joints' velocity limit over one
cycle (LShoulderRoll and LElbowRoll, 7.19407 rad/s × 0.02 s = 0.1439 rad; the pitch and
yaw joints allow 0.165 rad, the wrist 0.49), so every increment the cap lets through is
within every joint's velocity limit."""

DEFAULT_MAX_JOINT_STEP = 0.03
"""Default cap on a joint increment, rad (1.5 rad/s), set by the effort limits, not the speeds.

The velocity limits allow 0.14 rad per cycle (:data:`MAX_JOINT_STEP`), but the shoulder
pitch (1.329 N·m; inertia 0.0026 kg·m² with the other joints free, 0.0060 held, at the
start pose) can move from rest and stop again within 20 ms by only 0.022–0.051 rad
(``τ T² / 4I``; 0.016–0.036 rad when lifting the arm).  Measured from rest, noise off:
MuJoCo moves 87–104 % of a 0.03 rad step in the first cycle and overshoots by ≤ 4 %,
against 59–104 % and 38 % at 0.05 rad; PyBullet's motors move 96–97 % either way.  A
0.03 rad shoulder step moves the hand ≤ 6.6 mm, the scale of Cartesian control's 4 mm."""

JOINT_STATE_NAMES = (*ARM_JOINTS, "x", "y", "z")
"""State names under joint control: the measured joint angles (rad), then the hand (m)."""

JOINT_ACTION_NAMES = tuple(f"d{name}" for name in ARM_JOINTS)
"""Action names under joint control: joint-angle increments, rad."""

DIVERGENCE_STEP_FACTOR = 10.0
"""A cycle that moves the noise-free end effector by more than this many times
``max_step`` (plus twice what the servo noise and drift can add) is a diverged
simulation; see :meth:`NaoArmBackend._divergence_threshold`."""

JOINT_DIVERGENCE_FACTOR = 2.0
"""Under joint control, the factor on the largest move a joint step at the cap can give
the end effector (Σ_j lever_j × ``max_joint_step``, 1.6× the worst move of the
kinematics over sampled poses and box corners); see :meth:`NaoArmBackend._divergence_threshold`."""


class NaoArmParams(BaseParams):
    """Parameters every Nao arm backend has, with the same meaning in each.

    The noise defaults are calibrated to the paper's Webots data; see
    ``docs/backends.md``.
    """

    control: Control = Field(
        "cartesian",
        description="What an action commands: 'cartesian', a displacement (dx, dy, dz) of the "
        "end effector, m, with the hand position (x, y, z) as the state (the paper's); "
        "'joint', increments of the five joint angles, rad, with the five measured joint "
        "angles (rad) and the hand position (m) as the state.",
    )  # fmt: skip
    max_step: float = Field(
        0.004, gt=0, le=0.05,
        description="Cap on the Euclidean norm of one action (end-effector displacement), m; "
        "Cartesian control only.",
    )  # fmt: skip
    max_joint_step: float = Field(
        DEFAULT_MAX_JOINT_STEP, gt=0, le=MAX_JOINT_STEP,
        description="Cap on each joint's increment in one action, rad (a larger one is "
        "clipped to it, joint by joint); joint control only. At most 0.14 rad, the "
        "slowest joints' velocity limit (7.19 rad/s) over the 20 ms cycle. The default "
        "0.03 rad is what the shoulder pitch's effort limit (1.329 N m) can start and stop "
        "within one cycle: larger steps from rest lag (59% of a 0.05 rad step in the "
        "first cycle in MuJoCo) and overshoot (38%).",
    )  # fmt: skip
    start_pose: Float5 = Field(
        START_POSE,
        description="Joint angles at reset before perturbation, rad, in the order "
        + ", ".join(ARM_JOINTS) + ".",
    )  # fmt: skip
    start_perturbation: float = Field(
        0.002, ge=0, le=0.2,
        description="Std of the Gaussian perturbation added to each start joint angle per "
        "episode, rad.",
    )  # fmt: skip
    servo_drift: DriftStd5 = Field(
        DEFAULT_SERVO_DRIFT,
        description="Per-joint std of the per-episode servo drift rate, rad per 20 ms cycle "
        "(the servo offset grows by a rate drawn at reset, every cycle); each in "
        f"[0, {MAX_SERVO_DRIFT}]: at {MAX_SERVO_DRIFT} the offset's std reaches 1 rad "
        "in 100 cycles.",
    )  # fmt: skip
    servo_noise: float = Field(
        6.5e-4, ge=0, le=0.1,
        description="Std of the white noise added to each servo target every cycle, rad.",
    )  # fmt: skip
    sensor_noise: float = Field(
        1.0e-4, ge=0, le=0.01,
        description="Std of the noise on each axis of the reported end-effector position, m.",
    )  # fmt: skip
    dls_damping: float = Field(
        0.005, gt=0, le=0.1,
        description="Damping λ of the damped-least-squares IK, m; Cartesian control only.",
    )  # fmt: skip
    physics_timestep: float = Field(
        0.002, ge=MIN_PHYSICS_TIMESTEP, le=CYCLE,
        description="Physics timestep, s; must divide the 0.02 s control cycle (each "
        "simulator narrows the range to where its servos are stable).",
    )  # fmt: skip
    settle_cycles: int = Field(
        3, ge=0, le=100,
        description="Cycles simulated at reset, servos holding the start pose, so the "
        "arm has sagged under gravity before the first state is read; cycles.",
    )  # fmt: skip

    @model_validator(mode="after")
    def _check(self) -> NaoArmParams:
        model = load_arm_model()
        pose = np.asarray(self.start_pose)
        bad = [
            f"{name}={angle} not in [{j.lower}, {j.upper}]"
            for name, angle, j in zip(ARM_JOINTS, pose, model.joints, strict=True)
            if not j.lower <= angle <= j.upper
        ]
        if bad:
            raise ValueError("start_pose outside the joint limits: " + "; ".join(bad))
        return self

    @field_validator("physics_timestep")
    @classmethod
    def _divides_cycle(cls, timestep: float) -> float:  # a field's own check: reported there
        n = CYCLE / timestep
        if abs(n - round(n)) > 1e-9 * n:
            raise ValueError(f"physics_timestep must divide the {CYCLE} s cycle")  # + "(got ...)"
        return timestep

    @property
    def substeps(self) -> int:
        """Physics steps per 20 ms control cycle."""
        return round(CYCLE / self.physics_timestep)


class NaoArmBackend(BaseBackend):
    """The Nao's left arm under Cartesian or joint control; base of the simulator backends.

    Parameters
    ----------
    **params
        Fields of :class:`NaoArmParams` (or the subclass's ``Params``);
        ``control`` chooses the spaces.

    Attributes
    ----------
    state_dim, action_dim : int
        3 and 3 under Cartesian control; 8 and 5 under joint control (the
        class attributes are the Cartesian ones).
    metadata : SpaceInfo
        Cartesian control: state ``x, y, z`` and action ``dx, dy, dz``, all
        in m; an action is a state displacement; action bounds ``±max_step``
        per axis (the box around the cap's ball), state bounds none (±inf).
        Joint control: state ``LShoulderPitch, ..., LWristYaw, x, y, z`` in
        rad and m, bounded by the joint limits widened by
        :meth:`joint_bound_margin` and by the box around the arm's reach from
        the shoulder (plus ten ``sensor_noise``); action ``dLShoulderPitch, ..., dLWristYaw`` in
        rad, bounded by ``±max_joint_step``; not a state displacement (it
        moves only the joint part of the state, and only through the servos).
    action_cap : float or None
        ``max_step`` under Cartesian control; None under joint control, whose
        cap is per joint (``max_joint_step``, applied by :meth:`clip_action`).
    model : ArmModel
        Kinematics, limits and inertias of the arm.
    max_effector_step : float
        Divergence threshold, m: a cycle that moves the noise-free end effector
        farther (or to a NaN/inf) raises ``RuntimeError`` "simulation diverged"
        and voids the episode (``step`` then needs ``reset``).
    """

    Params: ClassVar[type[BaseParams]] = NaoArmParams
    state_dim = 3
    action_dim = 3
    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "z")
    state_units: ClassVar[tuple[str, ...]] = ("m", "m", "m")
    action_names: ClassVar[tuple[str, ...]] = ("dx", "dy", "dz")
    action_units: ClassVar[tuple[str, ...]] = ("m", "m", "m")
    action_is_displacement: ClassVar[bool] = True
    step_seconds: ClassVar[float] = 0.02
    """One step is one 20 ms ALMotion cycle (the figures' time axis)."""
    params: NaoArmParams
    _stability_params: ClassVar[tuple[str, ...]] = ("physics_timestep",)
    """The parameters a diverged simulation's message names, with their values."""

    @classmethod
    def link_points_for(
        cls, space: Mapping[str, Any] | None
    ) -> Callable[[NDArray], NDArray] | None:
        """The arm's links for a recording of these states, or None for other states.

        Joint control's states begin with the five joint angles, which fix the
        arm's pose (:func:`casml.backends.nao_model.arm_link_points`).
        Cartesian control's states are the hand position alone, which leaves
        two of the five joints free: their pose is the one the backend's own
        IK commands when it follows the hand from the default start pose
        (:meth:`casml.backends.arm_control.CartesianIK.track`, at the default
        ``dls_damping``), a pose the controller would take, not the
        simulator's recorded one.

        Parameters
        ----------
        space : mapping or None
            The run's space (``state_names``, ...), as :meth:`SpaceInfo.to_dict` gives it.

        Returns
        -------
        callable or None
            ``states (n_steps + 1, state_dim) -> (n_steps + 1, 7, 3)`` link points in metres.
        """
        names = tuple((space or {}).get("state_names") or ())
        n = len(ARM_JOINTS)
        if names[:n] == ARM_JOINTS:
            return lambda states: arm_link_points(np.asarray(states)[:, :n])
        if names != cls.state_names:
            return None
        model = load_arm_model()
        ik = CartesianIK(model, NaoArmParams().dls_damping)
        start = list(START_POSE)
        return lambda states: arm_link_points(ik.track(start, np.asarray(states)), model)

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self._joint_control = self.params.control == "joint"
        if self._joint_control:
            self.state_dim = len(JOINT_STATE_NAMES)
            self.action_dim = len(JOINT_ACTION_NAMES)
            self.action_cap = None
        else:
            self.action_cap = self.params.max_step
        self.model: ArmModel = load_arm_model()
        self._set_kinematics(self.model.kinematics)
        self._noise = ArmNoise(
            np.asarray(self.params.servo_drift), self.params.servo_noise, self.params.sensor_noise
        )
        self._lower = self.model.lower
        self._upper = self.model.upper
        self._command: list[float] = list(self.params.start_pose)
        self._target = np.zeros(self.model.n_joints)
        self.max_effector_step = self._divergence_threshold()
        self._position: list[float] = list(self.model.zero_pose_effector)

    def _divergence_threshold(self) -> float:
        """Largest plausible move of the noise-free end effector in one cycle, m.

        Cartesian control: ``DIVERGENCE_STEP_FACTOR`` (10) × ``max_step``;
        joint control: ``JOINT_DIVERGENCE_FACTOR`` (2) × Σ_j lever_j ×
        ``max_joint_step``, lever_j being joint j's distance to the effector
        along the links (what a step at the cap can move the hand at most).
        Plus, for both, twice (servo overshoot) what the servo noise and
        drift can add: the arm's lever (shoulder to effector along the links,
        a bound on every joint's distance to the effector) times each joint's
        per-cycle change of servo target at 6σ, a drift rate of 6
        ``servo_drift_j`` and a white-noise difference of 6√2 ``servo_noise``.
        57 mm for the Cartesian defaults (a real 4 mm step moves the hand
        ≤ 5 mm), 61 mm for the joint defaults (measured: ≤ 14 mm a step,
        every joint at its cap); a diverged simulation moves it hundreds of mm.
        """
        p = self.params
        lever = sum(math.hypot(*j.origin) for j in self.model.joints[1:])
        lever += math.hypot(*self.model.effector_origin)
        servo = sum(6.0 * d + 6.0 * math.sqrt(2.0) * p.servo_noise for d in p.servo_drift)
        if self._joint_control:
            commanded = JOINT_DIVERGENCE_FACTOR * p.max_joint_step * sum(self._levers())
        else:
            commanded = DIVERGENCE_STEP_FACTOR * p.max_step
        return commanded + 2.0 * lever * servo

    def _levers(self) -> list[float]:
        """Each joint's distance to the end effector along the links, m (root to tip)."""
        joints = self.model.joints
        tip = math.hypot(*self.model.effector_origin)
        return [
            sum(math.hypot(*j.origin) for j in joints[k + 1 :]) + tip for k in range(len(joints))
        ]

    def _space_info(self) -> SpaceInfo:
        """The spaces of ``control``: the class attributes (Cartesian) or the joint spaces.

        Returns
        -------
        SpaceInfo
            See the class's ``metadata`` attribute.
        """
        if not self._joint_control:
            return super()._space_info()
        n = self.model.n_joints
        reach = self._levers()[0] + 10.0 * self.params.sensor_noise
        shoulder = self.model.joints[0].origin
        cap = self.params.max_joint_step
        margin = self.joint_bound_margin()
        return SpaceInfo(
            state_dim=self.state_dim,
            action_dim=self.action_dim,
            state_names=JOINT_STATE_NAMES,
            state_units=("rad",) * n + ("m",) * 3,
            action_names=JOINT_ACTION_NAMES,
            action_units=("rad",) * n,
            state_low=(*(self._lower - margin), *(c - reach for c in shoulder)),
            state_high=(*(self._upper + margin), *(c + reach for c in shoulder)),
            action_low=(-cap,) * n,
            action_high=(cap,) * n,
            action_is_displacement=False,
        )

    def joint_bound_margin(self) -> float:
        """How far past a joint limit the declared joint-angle state bounds reach, rad.

        The servo targets never leave the limits, but the simulated joint does:
        a servo that meets a limit at speed overshoots it (MuJoCo's limits are
        soft constraints) and gravity sags a joint held there.  The margin is
        one cycle of the fastest servo-target motion, at 6σ:
        ``max_joint_step + 6 max_j servo_drift_j + 6√2 servo_noise`` (0.043
        rad for the defaults).  Measured worst overshoot (every joint driven
        into both limits and back, and random policies): 0.006 rad (MuJoCo)
        and < 1e-4 rad (PyBullet) for the defaults, 0.063 / 0.005 rad at
        ``max_joint_step`` 0.14, 0.16 / 0.017 rad at the largest servo noise
        and drift (margins 0.043, 0.15 and 0.93 rad).

        Returns
        -------
        float
            The margin, rad.
        """
        p = self.params
        return p.max_joint_step + 6.0 * max(p.servo_drift) + 6.0 * math.sqrt(2.0) * p.servo_noise

    def _clip_action(self, action: ArrayLike) -> NDArray:
        """Validate ``action``; cap its norm (Cartesian) or each joint's increment (joint).

        Under joint control every component is clipped to ``±max_joint_step``
        on its own, as a servo's speed limit would (the direction may turn);
        an action within the cap is returned as it came.
        """
        applied = super()._clip_action(action)
        if self._joint_control:
            cap = self.params.max_joint_step
            if not -cap <= applied.min() <= applied.max() <= cap:
                return np.clip(applied, -cap, cap)
        return applied

    def _set_kinematics(self, kinematics: Kinematics) -> None:
        """Make the IK use ``kinematics`` for forward kinematics and the Jacobian.

        A subclass calls it from ``__init__`` once its simulator exists, to
        replace the default plain-float chain with the simulator's own.

        Parameters
        ----------
        kinematics : Kinematics
            ``q -> (position, jacobian rows)`` on plain floats.
        """
        self._kinematics_fn = kinematics
        self._ik = CartesianIK(self.model, self.params.dls_damping, kinematics)

    @property
    def control(self) -> str:
        """``"cartesian"`` or ``"joint"``: what an action commands (the ``control`` parameter)."""
        return self.params.control

    @property
    def joint_command(self) -> NDArray:
        """The current joint command (before servo noise), ndarray of shape (5,), rad.

        Under joint control, the sum of the episode's increments from the
        start pose, clipped to the joint limits after each one.
        """
        self._check_open("joint_command")
        return np.array(self._command)

    # ------------------------------------------------------------------ template
    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        perturb = self.params.start_perturbation * rng.standard_normal(self.model.n_joints)
        q0 = np.clip(np.asarray(self.params.start_pose) + perturb, self._lower, self._upper)
        self._noise.reset(rng)
        self._command = q0.tolist()
        # the settling moves the arm from q0 by its gravity sag only
        self._position = self._kinematics_fn(self._command)[0]
        self._sim_reset(q0)
        effector = self._sim_effector()
        self._check_motion(effector.tolist(), "settling at reset")
        if self._joint_control:
            return self._joint_state(effector)
        return effector + self._noise.sensor

    def _joint_state(self, effector: NDArray) -> NDArray:
        """The joint-control state: measured joint angles, then the sensed hand position."""
        state = np.empty(self.state_dim)
        state[: self.model.n_joints] = self._sim_joints()
        np.add(effector, self._noise.sensor, out=state[self.model.n_joints :])
        return state

    def _apply_action(self, action: NDArray) -> NDArray:
        if self._joint_control:
            command = self._command = joint_step(self._command, action, self._lower, self._upper)
        else:
            command = self._command = self._ik.solve(self._command, action.tolist())
        noise = self._noise
        target = self._target
        # _np_random, not the np_random property: step() runs only after reset() made it
        np.add(command, noise.cycle(self._np_random), out=target)  # type: ignore[arg-type]
        np.maximum(target, self._lower, out=target)  # np.clip, without its Python wrapper
        np.minimum(target, self._upper, out=target)
        self._sim_cycle(target)
        effector = self._sim_effector()
        # divergence check, ~0.3 µs: a NaN or inf fails the comparison
        position = effector.tolist()
        if not math.dist(position, self._position) <= self.max_effector_step:
            self._check_motion(position, "step")
        self._position = position
        if self._joint_control:
            return self._joint_state(effector)
        return effector + noise.sensor

    def _check_motion(self, position: list[float], where: str) -> None:
        """Raise the divergence error if ``position`` is non-finite or jumped too far."""
        jump = math.dist(position, self._position)
        if jump <= self.max_effector_step:
            self._position = position
            return
        allowed = (
            f"{JOINT_DIVERGENCE_FACTOR:g} × the hand's largest move for max_joint_step"
            if self._joint_control
            else f"{DIVERGENCE_STEP_FACTOR:g} × max_step"
        )
        what = (
            f"a non-finite end-effector position {position}"
            if not all(map(math.isfinite, position))
            else f"an end-effector jump of {jump * 1e3:.1f} mm in one 20 ms cycle, more than "
            f"the {self.max_effector_step * 1e3:.1f} mm that {allowed} and the servo noise allow"
        )
        self._diverged(where, what)

    def _diverged(self, where: str, what: str) -> None:
        """Void the episode and raise the divergence ``RuntimeError``.

        Parameters
        ----------
        where : str
            ``"step"`` or ``"settling at reset"``.
        what : str
            What was detected.
        """
        self._needs_reset = True  # the episode is void: step() refuses until reset()
        settings = ", ".join(
            f"{name}={getattr(self.params, name)!r}" for name in self._stability_params
        )
        raise RuntimeError(
            f"{type(self).__name__}: simulation diverged during {where}: {what}; check "
            f"physics_timestep / gains ({settings}); call reset() to start a new episode"
        )

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> dict[str, Any]:
        """The episode's whole state: simulation, joint command, servo noise, random generator.

        What a planner on the simulator itself needs (the planning oracle,
        :mod:`casml.planning.oracle`): :meth:`restore` puts it back, in this
        backend or in another one built with the same parameters, so that
        the next steps are the ones this backend would take.

        Returns
        -------
        dict
            Opaque, in memory (not a file format).

        Raises
        ------
        RuntimeError
            Before :meth:`reset` or after :meth:`close`.
        NotImplementedError
            For a simulator without ``_sim_snapshot``.
        """
        self._check_open("snapshot")
        if self._needs_reset:
            raise RuntimeError(f"{type(self).__name__}.snapshot called before reset()")
        noise = self._noise
        return {
            "params": self.params,
            "sim": self._sim_snapshot(),
            "command": list(self._command),
            "target": self._target.copy(),
            "position": list(self._position),
            "noise": (noise.rate.copy(), noise.offset.copy(), noise._draw.copy()),
            "rng": copy.deepcopy(self.np_random.bit_generator.state),
            "last_action": None if self.last_action is None else self.last_action.copy(),
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Continue from a :meth:`snapshot` (of this backend or one with the same parameters).

        Parameters
        ----------
        snapshot : dict
            From :meth:`snapshot`.

        Raises
        ------
        ValueError
            For a snapshot of a backend with other parameters.
        """
        self._check_open("restore")
        if snapshot["params"] != self.params:
            raise ValueError(
                f"{type(self).__name__}.restore: the snapshot is of a backend with other parameters"
            )
        if self._np_random is None:
            self._np_random = np.random.default_rng()
        self._sim_restore(snapshot["sim"])
        self._command = list(snapshot["command"])
        self._target[:] = snapshot["target"]
        self._position = list(snapshot["position"])
        rate, offset, draw = snapshot["noise"]
        self._noise.rate = rate.copy()
        self._noise.offset[:] = offset
        self._noise._draw[:] = draw
        self._np_random.bit_generator.state = copy.deepcopy(snapshot["rng"])
        last = snapshot["last_action"]
        self.last_action = None if last is None else last.copy()
        self._needs_reset = False
        self._done = False

    def _sim_snapshot(self) -> Any:
        """The simulator's state, for :meth:`snapshot`; overridden where it can be copied."""
        raise NotImplementedError(f"{type(self).__name__} cannot snapshot its simulation")

    def _sim_restore(self, state: Any) -> None:
        """Put back what :meth:`_sim_snapshot` returned."""
        raise NotImplementedError(f"{type(self).__name__} cannot restore its simulation")

    # ------------------------------------------------------------------ extras
    def joint_positions(self) -> NDArray:
        """Measured joint angles, ndarray of shape (5,), rad."""
        self._check_open("joint_positions")
        return self._sim_joints()

    def effector_position(self) -> NDArray:
        """Noise-free end-effector position in the torso frame, ndarray of shape (3,), m."""
        self._check_open("effector_position")
        return np.array(self._sim_effector())

    @abstractmethod
    def forward_kinematics(self, q: NDArray) -> NDArray:
        """End-effector position at joint angles ``q`` by the simulator's own kinematics.

        Leaves the episode's state as it was.

        Parameters
        ----------
        q : ndarray of shape (5,)
            Joint angles, rad.

        Returns
        -------
        ndarray of shape (3,)
            Position in the torso frame, m.
        """

    # ------------------------------------------------------------------ simulator hooks
    @abstractmethod
    def _sim_reset(self, q: NDArray) -> None:
        """Place the arm at rest at ``q``, servos holding ``q``, and let it settle."""

    @abstractmethod
    def _sim_cycle(self, target: NDArray) -> None:
        """Hold the servo targets ``target`` (rad) for one 20 ms cycle of physics.

        ``target`` is a buffer the next cycle overwrites: copy it to keep it.
        """

    @abstractmethod
    def _sim_effector(self) -> NDArray:
        """Current end-effector position, torso frame, m, ndarray of shape (3,).

        May be a view into the simulator's state; callers copy it.
        """

    @abstractmethod
    def _sim_joints(self) -> NDArray:
        """Current joint angles, rad, ndarray of shape (5,)."""
