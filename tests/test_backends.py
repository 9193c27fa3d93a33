"""The Nao arm backends: conformance, kinematics, control accuracy, noise, isolation."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import casml
from casml.backends import (
    Backend,
    BackendRegistry,
    check_backend,
    get_backend_registry,
    make_backend,
)
from casml.backends.arm_control import CartesianIK
from casml.backends.mujoco_nao import mujoco_kinematics
from casml.backends.nao_model import EFFECTOR
from casml.errors import BackendUnavailable
from casml.policies import scripted
from casml.rollout import rollout, sample_trajectories

BACKENDS = get_backend_registry().names()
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


def test_registry_lists_builtins_without_importing_simulators() -> None:
    code = (
        "import sys, casml, casml.backends as b; "
        "assert b.get_backend_registry().names() == ['mujoco', 'pybullet']; "
        "assert 'mujoco' not in sys.modules and 'pybullet' not in sys.modules, sys.modules.keys()"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_registry_errors() -> None:
    registry = BackendRegistry()
    registry.add("arm", "casml.backends.mujoco_nao:MujocoNaoBackend", plugin="first")
    with pytest.raises(ValueError, match=r"'second'.*'first'"):
        registry.add("arm", "x.y:Z", plugin="second")
    with pytest.raises(ValueError, match="module:Class"):
        registry.add("other", "no_colon")
    with pytest.raises(ValueError, match=r"unknown backend 'nope'.*'mujoco'.*'pybullet'"):
        make_backend("nope")
    assert registry.params_model("arm").model_fields["servo_noise"].description


def test_invalid_params_name_the_parameter() -> None:
    with pytest.raises(ValueError, match=r"backend\.servo_noise: .*greater than or equal to 0"):
        make_backend("mujoco", servo_noise=-1.0)
    with pytest.raises(ValueError, match=r"backend\.colour"):
        make_backend("mujoco", colour="red")
    with pytest.raises(ValueError, match="start_pose outside the joint limits"):
        make_backend("pybullet", start_pose=(0.0, 0.0, 0.0, 0.0, 0.0))  # elbow roll limit
    with pytest.raises(ValueError, match="physics_timestep must divide"):
        make_backend("mujoco", physics_timestep=0.003)


def test_params_share_one_definition() -> None:
    registry = get_backend_registry()
    mj, pb = (registry.params_model(n).model_fields for n in ("mujoco", "pybullet"))
    shared = {"max_step", "start_pose", "start_perturbation", "servo_drift", "servo_noise"}
    shared |= {"sensor_noise", "dls_damping", "settle_cycles", "physics_timestep"}
    assert shared <= set(mj) & set(pb)
    for field in shared - {"physics_timestep"}:
        assert mj[field].default == pb[field].default, field
    for fields in (mj, pb):
        assert all(f.description for f in fields.values())


# --------------------------------------------------------------------------- conformance


def test_check_backend(backend: Backend) -> None:
    check_backend(backend)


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
