"""The Nao arm backends: conformance, kinematics, control accuracy, noise, isolation."""

from __future__ import annotations

import inspect
import math
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest
from pydantic import Field

import casml
from casml.backends import (
    Backend,
    BaseParams,
    SpaceInfo,
    clip_norm,
    make_backend,
)
from casml.backends.arm_control import CartesianIK
from casml.backends.mujoco_nao import MujocoNaoBackend, MujocoNaoParams, mujoco_kinematics
from casml.backends.nao_model import EFFECTOR
from casml.backends.pybullet_nao import PybulletNaoBackend, PybulletNaoParams
from casml.errors import BackendUnavailable, RegistryConflict
from casml.policies.nao import scripted
from casml.registry import Registry, builtin_registry
from casml.sources.simulation import rollout, sample_trajectories
from casml.testing import check_backend

# the Nao arm's backends; other built-in backends (gymnasium) have their own tests
BACKENDS = [n for n in builtin_registry().names("backend") if n in ("mujoco", "pybullet")]
NOISE_FREE = {
    "servo_noise": 0.0,
    "sensor_noise": 0.0,
    "servo_drift": (0.0,) * 5,
    "start_perturbation": 0.0,
}
STEP_TOLERANCE = 0.75e-3  # m: |achieved - commanded| of a 4 mm step away from limits, from rest
DIRECTIONS = [
    (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (1, 1, 1), (-1, 1, -1),
]  # fmt: skip


def _params_model(name: str) -> type[BaseParams]:
    model = builtin_registry().get("backend", name).params_model()
    assert model is not None and issubclass(model, BaseParams)
    return model


def _make(name: str, **params: object) -> Backend:
    try:
        return make_backend(name, **params)
    except BackendUnavailable as exc:  # a simulator that is not installed
        pytest.skip(str(exc))


@pytest.fixture(params=BACKENDS, ids=BACKENDS)
def name(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def backend(name: str):
    with _make(name) as b:
        yield b


@pytest.fixture
def quiet(name: str):
    with _make(name, **NOISE_FREE) as b:
        yield b


# --------------------------------------------------------------------------- registry


@pytest.mark.slow
def test_registry_lists_builtins_without_importing_simulators() -> None:
    code = (
        "import sys, casml, casml.backends, casml.registry as r; "
        "assert {'mujoco', 'pybullet'} <= set(r.builtin_registry().names('backend')); "
        "assert not {'mujoco', 'pybullet', 'gymnasium'} & set(sys.modules), sys.modules.keys()"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_registry_errors() -> None:
    registry = Registry()
    registry.add("backend", "arm", "casml.backends.mujoco_nao:MujocoNaoBackend", plugin="first")
    with pytest.raises(RegistryConflict, match=r"'second'.*'first'"):
        registry.add("backend", "arm", "x.y:Z", plugin="second")
    with pytest.raises(ValueError, match="module:attribute"):
        registry.add("backend", "other", "no_colon")
    with pytest.raises(ValueError, match=r"unknown backend 'nope'.*'mujoco', 'pybullet'"):
        make_backend("nope")
    params = registry.get("backend", "arm").params_model()
    assert params is not None and params.model_fields["servo_noise"].description


def test_invalid_params_name_the_parameter() -> None:
    with pytest.raises(ValueError, match=r"backend\.servo_noise: .*greater than or equal to 0"):
        make_backend("mujoco", servo_noise=-1.0)
    with pytest.raises(ValueError, match=r"backend\.colour"):
        make_backend("mujoco", colour="red")
    with pytest.raises(ValueError, match="start_pose outside the joint limits"):
        make_backend("pybullet", start_pose=(0.0, 0.0, 0.0, 0.0, 0.0))  # elbow roll limit
    with pytest.raises(ValueError, match="physics_timestep must divide"):
        make_backend("mujoco", physics_timestep=0.0015)


def test_params_share_one_definition() -> None:
    mj, pb = (_params_model(n).model_fields for n in ("mujoco", "pybullet"))
    shared = {"max_step", "start_pose", "start_perturbation", "servo_drift", "servo_noise"}
    shared |= {"sensor_noise", "dls_damping", "settle_cycles", "physics_timestep"}
    assert shared <= set(mj) & set(pb)
    for field in shared - {"physics_timestep"}:
        assert mj[field].default == pb[field].default, field
    for fields in (mj, pb):
        assert all(f.description for f in fields.values())


def _float_fields(name: str) -> dict[str, object]:
    """Each float field of a backend's Params (or tuple of floats) with its default."""
    fields = _params_model(name).model_fields
    found: dict[str, object] = {}
    for field, info in fields.items():
        default = info.default
        if isinstance(default, float) or (
            isinstance(default, tuple) and all(isinstance(x, float) for x in default)
        ):
            found[field] = default
    return found


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_params_are_refused_naming_the_field(name, bad) -> None:
    """Every float field, and every float inside a tuple field, refuses NaN and ±inf."""
    fields = _float_fields(name)
    expected = {"max_step", "start_pose", "start_perturbation", "servo_drift", "servo_noise"}
    expected |= {"sensor_noise", "dls_damping", "physics_timestep", "max_joint_step"}
    expected |= {"servo_frequency"} if name == "mujoco" else {"position_gain", "velocity_gain"}
    assert set(fields) == expected  # a new float field is checked too, or this fails
    for field, default in fields.items():
        value = (bad, *default[1:]) if isinstance(default, tuple) else bad
        where = rf"{field}\.0" if isinstance(default, tuple) else field
        with pytest.raises(ValueError, match=rf"backend\.{where}: Input should be a finite"):
            make_backend(name, **{field: value})


@pytest.mark.parametrize(
    "drift", [(0.011, 0, 0, 0, 0), (0, 0, 0, 0, 1e300), (-1e-4, 0, 0, 0, 0)], ids=str
)
def test_servo_drift_is_bounded(name, drift) -> None:
    joint = next(i for i, d in enumerate(drift) if d)
    with pytest.raises(ValueError, match=rf"backend\.servo_drift\.{joint}: Input should be"):
        make_backend(name, servo_drift=drift)
    with _make(name, servo_drift=(0.01,) * 5) as b:  # the bound itself is fine
        rollout(b, scripted("wave")[:30], 0)


# The ranges in which the servos are stable (docs/backends.md, "Stable physics"):
# just outside each one is refused, its corners are checked below.
UNSTABLE_PARAMS = [
    ("mujoco", {"physics_timestep": 0.004}),
    ("mujoco", {"physics_timestep": 0.02}),  # MuJoCo diverged: 377.5 mm steps
    ("mujoco", {"physics_timestep": 5e-5}),
    ("mujoco", {"servo_frequency": 2000.0}),  # 13.4 mm steps
    ("mujoco", {"servo_frequency": 150.0}),
    ("pybullet", {"physics_timestep": 0.01}),
    ("pybullet", {"physics_timestep": 0.0002}),
    ("pybullet", {"position_gain": 0.15}),
    ("pybullet", {"velocity_gain": 0.0}),  # with position_gain=1: 168.7 mm steps
    ("pybullet", {"velocity_gain": 2.0}),  # 36.6 mm steps
]
STABLE_CORNERS = [
    ("mujoco", {"physics_timestep": dt, "servo_frequency": w})
    for dt in (1e-4, 0.0025)
    for w in (200.0, 500.0)
] + [
    ("pybullet", {"physics_timestep": dt, "position_gain": kp, "velocity_gain": kd})
    for dt in (0.00025, 0.005)
    for kp in (0.2, 1.0)
    for kd in (0.5, 1.25)
]


@pytest.mark.parametrize(("backend_name", "params"), UNSTABLE_PARAMS, ids=str)
def test_unstable_physics_params_are_refused(backend_name, params) -> None:
    (field,) = params
    with pytest.raises(ValueError, match=rf"backend\.{field}: Input should be"):
        make_backend(backend_name, **params)


@pytest.mark.parametrize(("backend_name", "params"), STABLE_CORNERS, ids=str)
def test_stable_range_corners(backend_name, params) -> None:
    """At each corner of the allowed physics box the arm neither rings nor lags.

    Measured: the largest step of ``wave`` ≤ 5.2 mm (cap 4 mm) and the 4 mm step
    error from rest ≤ 2.0 mm; outside the box they reach 6–400 mm.
    """
    with _make(backend_name, **params) as b:
        states = rollout(b, scripted("wave"), 0).states
        assert np.linalg.norm(np.diff(states, axis=0), axis=1).max() < 5.5e-3
    with _make(backend_name, **params, **NOISE_FREE) as quiet:
        for direction in DIRECTIONS:
            action = 0.004 * np.asarray(direction, dtype=float) / np.linalg.norm(direction)
            states = np.array([quiet.reset(seed=0)] + [quiet.step(action) for _ in range(5)])
            errors = np.linalg.norm(np.diff(states, axis=0) - action, axis=1)
            assert errors.max() < 2.1e-3, (direction, errors)


# --------------------------------------------------------------------------- divergence


class _LooseMujocoParams(MujocoNaoParams):
    """The MuJoCo parameters before the stable ranges: to provoke a divergence."""

    physics_timestep: float = Field(0.002, gt=0, le=0.02, description="Timestep, s.")
    servo_frequency: float = Field(350.0, gt=0, le=2000, description="Servo ω, rad/s.")


class _LooseMujoco(MujocoNaoBackend):
    Params = _LooseMujocoParams


class _LoosePybulletParams(PybulletNaoParams):
    """The PyBullet parameters before the stable ranges: to provoke a divergence."""

    position_gain: float = Field(0.5, gt=0, le=1, description="Position gain.")
    velocity_gain: float = Field(1.0, ge=0, le=2, description="Velocity gain.")


class _LoosePybullet(PybulletNaoBackend):
    Params = _LoosePybulletParams


@pytest.mark.parametrize(
    ("cls", "params", "named"),
    [
        (_LooseMujoco, {"physics_timestep": 0.02}, r"physics_timestep=0\.02, servo_frequency"),
        (_LoosePybullet, {"position_gain": 1.0, "velocity_gain": 0.0}, r"velocity_gain=0\.0"),
    ],
    ids=["mujoco-timestep", "pybullet-gains"],
)
def test_diverging_simulation_raises(cls, params, named, tmp_path, monkeypatch) -> None:
    """Unstable physics used to return 377.5 mm (MuJoCo) and 168.7 mm (PyBullet) steps."""
    monkeypatch.chdir(tmp_path)  # MuJoCo may write MUJOCO_LOG.TXT
    with cls(**params) as b:
        with pytest.raises(RuntimeError, match=rf"simulation diverged during step: .*{named}"):
            rollout(b, scripted("wave"), 0)
        with pytest.raises(RuntimeError, match="before reset"):  # the episode is void
            b.step([0.0, 0.0, 0.0])


@pytest.mark.parametrize(("field", "which"), [("qvel", "QVEL"), ("qfrc_applied", "QACC")])
def test_mujoco_auto_reset_raises(field, which, tmp_path, monkeypatch) -> None:
    """MuJoCo resets MjData on a huge qvel/qacc and carries on; the backend must not."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT
    with _make("mujoco") as b:
        b.reset(seed=0)
        getattr(b.mj_data, field)[:] = 1e12 if field == "qvel" else 1e15
        with pytest.raises(
            RuntimeError,
            match=r"MujocoNaoBackend: simulation diverged during step: MuJoCo found a NaN, inf "
            rf"or huge value in {which} at DOF 0 and reset its state; check physics_timestep",
        ):
            b.step([0.004, 0.0, 0.0])
        first = b.reset(seed=0)  # a new episode is clean
        assert np.array_equal(first, _make("mujoco").reset(seed=0))
        b.step([0.004, 0.0, 0.0])


def test_pybullet_non_finite_state_raises() -> None:
    p = pytest.importorskip("pybullet")
    with _make("pybullet") as b:
        b.reset(seed=0)
        p.resetJointState(b.body, b._joints[0], math.nan, 0.0, physicsClientId=b.client)
        with pytest.raises(RuntimeError, match="diverged during step: a non-finite end-effector"):
            b.step([0.004, 0.0, 0.0])
        settle = b._sim_reset

        def nan_reset(q):
            settle(q)
            p.resetJointState(b.body, b._joints[1], math.inf, 0.0, physicsClientId=b.client)

        b._sim_reset = nan_reset
        with pytest.raises(RuntimeError, match="diverged during settling at reset: a non-finite"):
            b.reset(seed=0)


@pytest.mark.parametrize(
    "params",
    [{"servo_noise": 0.1}, {"servo_drift": (0.01,) * 5}, {"settle_cycles": 0}],
    ids=["max-servo-noise", "max-drift", "no-settling"],
)
def test_divergence_check_accepts_legitimate_extremes(name, params) -> None:
    """Large but allowed noise moves the hand up to ~85 mm a cycle: not a divergence."""
    with _make(name, **params) as b:
        for seed in range(3):
            rollout(b, scripted("wave"), seed)
    with _make(name, max_step=0.05) as b:  # 50 mm steps, up to the velocity limits
        rollout(b, scripted("wave", max_step=0.05), 0)


def test_divergence_threshold() -> None:
    with _make("mujoco") as b:  # 10 × the cap plus twice the servo noise's 6σ reach
        assert 0.04 < b.max_effector_step < 0.06
    with _make("mujoco", servo_noise=0.0, servo_drift=(0.0,) * 5) as b:
        assert b.max_effector_step == pytest.approx(0.04)


# --------------------------------------------------------------------------- conformance


def test_check_backend(backend: Backend) -> None:
    check_backend(backend)


def test_nao_metadata(name: str) -> None:
    with _make(name, max_step=0.003) as arm:
        meta = arm.metadata
        assert isinstance(meta, SpaceInfo) and isinstance(arm, Backend)
        assert (meta.state_dim, meta.action_dim) == (arm.state_dim, arm.action_dim) == (3, 3)
        assert meta.state_names == ("x", "y", "z") and meta.state_units == ("m",) * 3
        assert meta.action_names == ("dx", "dy", "dz") and meta.action_units == ("m",) * 3
        assert meta.action_is_displacement
        assert meta.action_low == (-0.003,) * 3 and meta.action_high == (0.003,) * 3
        assert meta.state_low == (-math.inf,) * 3 and meta.state_high == (math.inf,) * 3
        assert arm.metadata is meta  # built once


def test_lazy_public_names() -> None:
    assert casml.make_backend is make_backend
    with _make("mujoco") as b:  # casml.rollout works as a function even once the module loaded
        trajectory = casml.rollout(b, scripted("circle")[:3], 0)
    assert np.array_equal(
        trajectory.states, rollout(_make("mujoco"), scripted("circle")[:3], 0).states
    )


# --------------------------------------------------------------------------- kinematics


def test_fk_at_zero_joints(quiet) -> None:
    zero = quiet.forward_kinematics(np.zeros(5))
    np.testing.assert_allclose(zero, (0.2187, 0.1130, 0.0877), atol=5e-5)
    np.testing.assert_allclose(
        quiet.forward_kinematics(np.zeros(5)), (0.2187, 0.1130, 0.08769), atol=1e-7
    )


def test_fk_mujoco_and_pybullet_agree_on_random_configurations() -> None:
    mj, pb = _make("mujoco"), _make("pybullet")
    try:
        model = mj.model
        rng = np.random.default_rng(11)
        q = rng.uniform(model.lower, model.upper, size=(300, 5))
        a = np.array([mj.forward_kinematics(x) for x in q])
        b = np.array([pb.forward_kinematics(x) for x in q])
        ref = np.array([model.forward(x) for x in q])
        assert np.abs(a - b).max() < 1e-6
        assert np.abs(a - ref).max() < 1e-6
        assert np.abs(a - ref).max() < 1e-12  # MuJoCo and numpy: the same chain in doubles
        # The Jacobians: MuJoCo's mj_jacSite (what its IK uses), PyBullet's (the
        # one whose frame is easy to get wrong) and numpy's (what PyBullet's IK uses)
        numpy_jac = np.array([model.forward_jacobian(x)[1] for x in q])
        mujoco_jac = np.array([mj.jacobian(x) for x in q])
        assert np.abs(mujoco_jac - numpy_jac).max() < 1e-12
        for x, jac in zip(q[:20], numpy_jac, strict=False):
            np.testing.assert_allclose(pb.jacobian(x), jac, atol=1e-6)
    finally:
        mj.close()
        pb.close()


def test_mujoco_jacobian_matches_finite_differences() -> None:
    with _make("mujoco") as mj:
        rng = np.random.default_rng(5)
        h = 1e-6
        for q in rng.uniform(mj.model.lower, mj.model.upper, size=(20, 5)):
            numeric = np.column_stack(
                [
                    (mj.forward_kinematics(q + h * e) - mj.forward_kinematics(q - h * e)) / (2 * h)
                    for e in np.eye(5)
                ]
            )
            np.testing.assert_allclose(mj.jacobian(q), numeric, atol=1e-8)


def test_one_ik_algorithm_with_either_kinematics() -> None:
    """The shared DLS IK gives the same command on MuJoCo's and on numpy's kinematics.

    Random commands across the workspace and 4 mm displacements in random
    directions, limits included (a fifth of the commands start at a limit).
    """
    mujoco = pytest.importorskip("mujoco")
    with _make("mujoco") as mj:
        model, m = mj.model, mj.mj_model
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, EFFECTOR)
        kinematics = mujoco_kinematics(mujoco, m, mujoco.MjData(m), site)
        native = CartesianIK(model, mj.params.dls_damping, kinematics)
        plain = CartesianIK(model, mj.params.dls_damping)  # default: the numpy chain
        rng = np.random.default_rng(8)
        q = rng.uniform(model.lower, model.upper, size=(400, 5))
        at_limit = rng.random(q.shape) < 0.05
        q[at_limit] = np.where(rng.random(q.shape) < 0.5, model.lower, model.upper)[at_limit]
        dx = rng.standard_normal((400, 3))
        dx *= 0.004 / np.linalg.norm(dx, axis=1, keepdims=True)
        a = np.array([native.solve(x.tolist(), d.tolist()) for x, d in zip(q, dx, strict=True)])
        b = np.array([plain.solve(x.tolist(), d.tolist()) for x, d in zip(q, dx, strict=True)])
    assert np.abs(a - b).max() < 1e-12
    assert np.all(a >= model.lower) and np.all(a <= model.upper)
    assert np.all(np.abs(a - q) <= model.velocity * 0.02 + 1e-15)
    # the sample exercises every branch: limits, velocity limits, stopping
    assert np.any((a == model.lower) | (a == model.upper), axis=1).sum() >= 40
    assert np.any(np.abs(a - q) > model.velocity * 0.02 * (1 - 1e-9), axis=1).sum() >= 10
    assert 0 < np.all(a == q, axis=1).sum() < 20


def test_returned_arrays_are_not_reused_buffers(backend) -> None:
    """The step writes into preallocated buffers; what it hands out must not alias them."""
    first = backend.reset(seed=0)
    kept = [first, backend.step(np.array([0.004, 0.0, 0.0]))]
    command, position = backend.joint_command, backend.effector_position()
    copies = [x.copy() for x in (*kept, command, position)]
    for _ in range(3):
        backend.step(np.array([0.0, 0.0, 0.004]))
    for x, copy in zip((*kept, command, position), copies, strict=True):
        assert np.array_equal(x, copy)
    assert not np.array_equal(backend.effector_position(), position)  # the arm did move


def test_reset_pose_is_the_start_pose(quiet) -> None:
    state = quiet.reset(seed=0)
    start = quiet.model.forward(np.asarray(quiet.params.start_pose))
    assert np.linalg.norm(state - start) < 1e-3  # gravity sag of the servos only


# --------------------------------------------------------------------------- control


@pytest.mark.parametrize("direction", DIRECTIONS, ids=str)
def test_four_mm_step_accuracy(quiet, direction) -> None:
    d = np.asarray(direction, dtype=float)
    action = 0.004 * d / np.linalg.norm(d)
    states = [quiet.reset(seed=0)]
    for _ in range(5):
        states.append(quiet.step(action))
    moves = np.diff(states, axis=0)
    errors = np.linalg.norm(moves - action, axis=1)
    assert errors.max() < STEP_TOLERANCE, errors
    cosines = moves @ action / (np.linalg.norm(moves, axis=1) * 0.004)
    assert cosines.min() > 0.99
    np.testing.assert_allclose(np.linalg.norm(moves, axis=1), 0.004, atol=STEP_TOLERANCE)


def test_larger_action_is_clipped_to_the_cap_on_its_norm(quiet) -> None:
    quiet.reset(seed=0)
    quiet.step([0.01, 0.01, 0.0])
    np.testing.assert_allclose(quiet.last_action, [0.004 / np.sqrt(2)] * 2 + [0.0])
    assert quiet.clip_action([0.001, 0.0, 0.0]).tolist() == [0.001, 0.0, 0.0]


@pytest.mark.parametrize("as_array", [True, False], ids=["ndarray", "list"])
def test_huge_and_tiny_actions_clip_without_overflow(quiet, as_array) -> None:
    """1e200 used to overflow the squared norm and be applied as [0, 0, 0]."""
    cases = [
        ([1e200, 0.0, 0.0], [0.004, 0.0, 0.0]),
        ([-1e200, 1e200, 0.0], [-0.004 / np.sqrt(2), 0.004 / np.sqrt(2), 0.0]),
        (
            [1.7e308, -1.7e308, 1.7e308],
            [0.004 / np.sqrt(3), -0.004 / np.sqrt(3), 0.004 / np.sqrt(3)],
        ),
        ([1e200, 1e-200, 0.0], [0.004, 0.0, 0.0]),
        ([1e-200, 0.0, 0.0], [1e-200, 0.0, 0.0]),  # within the cap: unchanged
        ([1e-200, -1e-200, 5e-324], [1e-200, -1e-200, 5e-324]),
    ]
    quiet.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "overflow encountered" either
        for action, expected in cases:
            given = np.array(action) if as_array else action
            np.testing.assert_allclose(quiet.clip_action(given), expected, rtol=1e-15, atol=0)
            quiet.step(given)
            np.testing.assert_allclose(quiet.last_action, expected, rtol=1e-15, atol=0)
    assert np.any(quiet.last_action)  # tiny, not flushed to zero


def test_clip_norm_is_overflow_and_underflow_safe() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(clip_norm(np.array([3e200, 4e200]), 5.0), [3.0, 4.0])
        np.testing.assert_allclose(clip_norm(np.array([3e-200, 4e-200]), 5e-201), [3e-201, 4e-201])
        small = np.array([3e-200, 4e-200])
        assert clip_norm(small, 5e-200) is small
        assert clip_norm(np.zeros(3), 1.0).tolist() == [0.0, 0.0, 0.0]
        normal = np.array([0.003, 0.004])
        assert clip_norm(normal, 0.005) is normal
        np.testing.assert_allclose(clip_norm(normal, 0.0025), [0.0015, 0.002])
    with _make("mujoco", max_step=1e-150) as b:  # a cap whose square underflows
        np.testing.assert_allclose(
            b.clip_action(np.array([3e-150, 4e-150, 0])), [6e-151, 8e-151, 0]
        )
        tiny = np.array([1e-160, 0.0, 0.0])
        assert b.clip_action(tiny) is tiny


@pytest.mark.parametrize("direction", DIRECTIONS[:6], ids=str)
def test_arm_stops_at_limits_instead_of_diverging(quiet, direction) -> None:
    """Pushing one way for 150 steps (0.6 m) ends at a joint limit or full reach, at rest."""
    action = 0.004 * np.asarray(direction, dtype=float)
    states = np.array([quiet.reset(seed=0)] + [quiet.step(action) for _ in range(150)])
    q = quiet.joint_command
    assert np.all(q >= quiet.model.lower) and np.all(q <= quiet.model.upper)
    measured = quiet.joint_positions()
    assert np.all(measured >= quiet.model.lower - 0.02)
    assert np.all(measured <= quiet.model.upper + 0.02)
    moves = np.diff(states, axis=0)
    along = moves @ action / 0.004
    sideways = np.linalg.norm(moves - np.outer(along, action / 0.004), axis=1)
    assert along.min() > -1e-3  # never (more than servo lag) backwards
    assert sideways.max() < 3e-3  # at most |dx|/2 sideways, plus servo lag
    assert np.linalg.norm(moves[-20:], axis=1).max() < 1e-4  # stopped
    assert np.linalg.norm(states[-1] - states[0]) < 0.25  # far less than 150 * 4 mm


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "bad",
    [np.array([np.nan, 0, 0]), np.array([0, np.inf, 0]), np.zeros(2), np.zeros(4),
     np.zeros((1, 3)), 0.001, "abc", [[0.0, 0.0, 0.0]]],
    ids=["nan", "inf", "short", "long", "2d", "scalar", "str", "nested"],
)  # fmt: skip
def test_bad_action_raises_and_leaves_state(backend, bad) -> None:
    backend.reset(seed=5)
    backend.step([0.001, 0.0, 0.0])
    command = backend.joint_command.copy()
    position = backend.effector_position()
    generator = backend.np_random.bit_generator.state
    with pytest.raises(ValueError, match="action"):
        backend.step(bad)
    assert np.array_equal(backend.joint_command, command)
    assert np.array_equal(backend.effector_position(), position)
    assert backend.np_random.bit_generator.state == generator


def test_step_before_reset_and_after_close(name) -> None:
    b = _make(name)
    with pytest.raises(RuntimeError, match="before reset"):
        b.step([0.0, 0.0, 0.0])
    b.close()
    b.close()
    with pytest.raises(RuntimeError, match="closed"):
        b.reset(seed=0)


CLOSED_CALLS = {
    "reset": lambda b: b.reset(seed=0),
    "step": lambda b: b.step([0.0, 0.0, 0.004]),
    "clip_action": lambda b: b.clip_action([0.0, 0.0, 0.004]),
    "joint_positions": lambda b: b.joint_positions(),
    "effector_position": lambda b: b.effector_position(),
    "joint_command": lambda b: b.joint_command,
    "forward_kinematics": lambda b: b.forward_kinematics(np.zeros(5)),
    "jacobian": lambda b: b.jacobian(np.zeros(5)),
    "kp": lambda b: b.kp,
    "kv": lambda b: b.kv,
    "snapshot": lambda b: b.snapshot(),
    "restore": lambda b: b.restore({}),
    "__enter__": lambda b: b.__enter__(),
}


def test_every_public_method_of_a_closed_backend_raises(name) -> None:
    """MuJoCo returned array(None) or worked on; PyBullet opened a new client, never freed."""
    b = _make(name)
    cls = type(b)
    public = {
        attr
        for attr in dir(cls)
        if not attr.startswith("_")
        and (inspect.isfunction(getattr(cls, attr)) or isinstance(getattr(cls, attr), property))
    }
    # close is idempotent; the generator, the metadata and what the parameters say (the
    # control, the joint bounds' margin) are not the simulator: readable
    readable = {"close", "np_random", "metadata", "control", "joint_bound_margin"}
    assert public - readable <= set(CLOSED_CALLS), public - set(CLOSED_CALLS)
    b.reset(seed=0)
    b.step([0.0, 0.0, 0.004])
    b.forward_kinematics(np.zeros(5))  # PyBullet: opens its kinematics client
    clients = [b.client, b._kin_client] if name == "pybullet" else []
    b.close()
    for method, call in CLOSED_CALLS.items():
        if method in public or method == "__enter__":
            with pytest.raises(
                RuntimeError, match=rf"^{cls.__name__}\.{method}: the backend is closed"
            ):
                call(b)
    b.close()  # idempotent
    if name == "pybullet":  # both clients released, and none opened after close
        import pybullet as p

        assert b._kin_client is None
        assert not any(p.isConnected(physicsClientId=c) for c in clients)


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_trajectory_across_instances(name) -> None:
    actions = scripted("circle")
    with _make(name) as a, _make(name) as b:
        first = rollout(a, actions, 42).states
        rollout(a, actions, 7)  # another episode in between
        again = rollout(a, actions, 42).states
        other = rollout(b, actions, 42).states
    assert np.array_equal(first, again)
    assert np.array_equal(first, other)


def test_two_seeds_differ_and_none_continues(backend) -> None:
    actions = scripted("circle")[:20]
    a = rollout(backend, actions, 1).states
    b = rollout(backend, actions, 2).states
    c = rollout(backend, actions, None).states
    assert np.abs(a - b).max() > 1e-4
    assert np.abs(c - b).max() > 1e-4


def test_two_pybullet_backends_do_not_interfere() -> None:
    actions = scripted("wave")[:40]
    alone = [rollout(_make("pybullet"), actions, s).states for s in (3, 4)]
    with _make("pybullet") as a, _make("pybullet") as b:
        assert a.client != b.client
        sa, sb = [a.reset(seed=3)], [b.reset(seed=4)]
        for action in actions:  # interleaved
            sa.append(a.step(action))
            sb.append(b.step(action))
    assert np.array_equal(np.array(sa), alone[0])
    assert np.array_equal(np.array(sb), alone[1])


def test_reset_reuse_many_episodes(backend) -> None:
    actions = scripted("lift")[:10]
    finals = [rollout(backend, actions, None).states[-1] for _ in range(30)]
    assert np.isfinite(finals).all()
    assert np.std(finals, axis=0).max() > 1e-5


# --------------------------------------------------------------------------- noise


def calibration_measures(backend: Backend, seed: int = 0) -> tuple[float, np.ndarray]:
    """Mean per-step deviation from the mean step and final std per axis, in mm."""
    trajectories = sample_trajectories(backend, scripted("lift"), 22, seed)
    states = np.stack([t.states for t in trajectories])
    steps = np.diff(states, axis=1)
    deviation = np.linalg.norm(steps - steps.mean(axis=0), axis=2).mean() * 1e3
    return deviation, states[:, -1].std(axis=0, ddof=1) * 1e3


def test_noise_calibration(backend) -> None:
    """Paper (22 Webots runs, 74 steps, 3.3 mm): 0.41 mm; final std 7.4 / 1.3 / 16.8 mm."""
    deviation, spread = calibration_measures(backend)
    assert 0.33 <= deviation <= 0.50
    assert 2.5 <= spread[0] <= 9.0
    assert 0.8 <= spread[1] <= 3.0
    assert 11.0 <= spread[2] <= 22.0
    assert np.linalg.norm(spread) == pytest.approx(np.linalg.norm([7.4, 1.3, 16.8]), rel=0.25)


def test_noise_free_backend_is_deterministic_across_seeds(quiet) -> None:
    actions = scripted("circle")[:15]
    a = rollout(quiet, actions, 1).states
    b = rollout(quiet, actions, 2).states
    assert np.array_equal(a, b)


@pytest.mark.parametrize(
    ("params", "path"),
    [
        ({"max_step": "0.004"}, "backend.max_step: expected a number, got '0.004'"),
        ({"settle_cycles": True}, "backend.settle_cycles: expected an integer, got True"),
    ],
)
def test_parameters_take_numbers_not_booleans_or_strings(params, path) -> None:
    with pytest.raises(ValueError, match=re.escape(path)):
        make_backend("mujoco", **params)
