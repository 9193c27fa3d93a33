"""Joint control of the Nao arm (``control: joint``) on MuJoCo and PyBullet.

An action is five joint-angle increments (rad, each within ``±max_joint_step``),
the state the five measured joint angles (rad) and the hand position (m).
Cartesian control, the default, must stay bit for bit what it was: its stored
expectation below was computed before joint control existed.
"""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
import pytest

import casml
from casml.backends import make_backend
from casml.backends.nao_arm import (
    DEFAULT_MAX_JOINT_STEP,
    JOINT_ACTION_NAMES,
    JOINT_STATE_NAMES,
    MAX_JOINT_STEP,
    NaoArmBackend,
)
from casml.backends.nao_model import ARM_JOINTS, load_arm_model
from casml.errors import BackendUnavailable
from casml.policies.nao import scripted
from casml.policies.objects import random_policy
from casml.testing import check_backend

SIMULATORS = ("mujoco", "pybullet")
NOISE_FREE = {
    "servo_noise": 0.0,
    "sensor_noise": 0.0,
    "servo_drift": (0.0,) * 5,
    "start_perturbation": 0.0,
}
CAP = DEFAULT_MAX_JOINT_STEP  # 0.03 rad

# Measured (noise off, from the settled start pose, every joint alone, both signs, at
# the 0.03 rad default): the commanded joint moves 0.870-1.037 of the increment in the
# first cycle in MuJoCo (the shoulder pitch, effort-limited, lags most) and 0.969 in
# PyBullet; after four more cycles holding, 0.9965-1.0019 and 1.0000; the other joints
# move <= 0.0022 rad (MuJoCo) and < 1e-4 rad (PyBullet).
FIRST_CYCLE = (0.85, 1.06)
SETTLED = 0.005  # |moved / commanded - 1| after 5 cycles
CROSS_TALK = 0.004  # rad, the other joints
# MuJoCo against PyBullet, the same step from each one's start (measured max): joint
# response 0.0030 rad after one cycle, 0.0002 rad after five; the hand's 0.73 / 0.04 mm.
RESPONSE_AGREEMENT_1 = (0.005, 1.5e-3)  # (rad, m) after one cycle
RESPONSE_AGREEMENT_5 = (0.001, 0.2e-3)  # after five
# On random policies (uniform in the box, smoothness 0.9, 100 steps, 10 seeds) the two
# simulators' joint angles differ by <= 0.0125 rad and their hands by <= 2.0 mm (MuJoCo's
# servos sag and lag more: 0.0013 rad / 0.42 mm already at the start pose).
TRAJECTORY_AGREEMENT = (0.02, 3e-3)
BOX = ([-CAP] * 5, [CAP] * 5)  # the declared action bounds, for random_policy

# The arm from the reference YAML: each joint's distance to the hand along the links
# (ShoulderPitch and ShoulderRoll share an origin, so do ElbowYaw and ElbowRoll).
HAND = math.hypot(0.05775, 0.01231)  # wrist joint to the LArm effector
FOREARM = 0.05595 + HAND  # elbow to the effector
REACH = math.hypot(0.105, 0.015) + FOREARM  # shoulder to the effector
LEVERS = (REACH, REACH, FOREARM, FOREARM, HAND)


def _make(name: str, **params: Any) -> NaoArmBackend:
    try:
        return cast(NaoArmBackend, make_backend(name, **params))
    except BackendUnavailable as exc:  # a simulator that is not installed
        pytest.skip(str(exc))


@pytest.fixture(params=SIMULATORS)
def name(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def arm(name: str):
    with _make(name, control="joint") as b:
        yield b


@pytest.fixture
def quiet(name: str):
    with _make(name, control="joint", **NOISE_FREE) as b:
        yield b


@pytest.fixture(scope="module")
def both_quiet():
    arms = {n: _make(n, control="joint", **NOISE_FREE) for n in SIMULATORS}
    yield arms
    for b in arms.values():
        b.close()


# --------------------------------------------------------------------------- parameters


def test_control_defaults_to_cartesian(name: str) -> None:
    with _make(name) as b:
        assert b.control == "cartesian" and b.params.control == "cartesian"
        assert (b.state_dim, b.action_dim, b.action_cap) == (3, 3, 0.004)


def test_bad_control_and_cap_are_refused_naming_the_field(name: str) -> None:
    with pytest.raises(ValueError, match=r"backend\.control: Input should be 'cartesian' or"):
        make_backend(name, control="joints")
    for bad in (0.0, -0.01, MAX_JOINT_STEP + 1e-3):
        with pytest.raises(ValueError, match=r"backend\.max_joint_step: Input should be"):
            make_backend(name, control="joint", max_joint_step=bad)
    with _make(name, control="joint", max_joint_step=MAX_JOINT_STEP) as b:
        assert b.params.max_joint_step == MAX_JOINT_STEP


def test_cap_bound_is_the_slowest_joints_velocity_limit_over_a_cycle() -> None:
    per_cycle = load_arm_model().velocity * 0.02  # rad/s x 20 ms
    assert MAX_JOINT_STEP <= per_cycle.min() < MAX_JOINT_STEP + 0.005
    assert DEFAULT_MAX_JOINT_STEP < MAX_JOINT_STEP


# --------------------------------------------------------------------------- spaces


def test_joint_metadata(arm) -> None:
    meta = arm.metadata
    model = arm.model
    assert (arm.state_dim, arm.action_dim) == (meta.state_dim, meta.action_dim) == (8, 5)
    assert meta.state_names == JOINT_STATE_NAMES == (*ARM_JOINTS, "x", "y", "z")
    assert meta.state_units == ("rad",) * 5 + ("m",) * 3
    assert meta.action_names == JOINT_ACTION_NAMES == tuple("d" + j for j in ARM_JOINTS)
    assert meta.action_units == ("rad",) * 5
    assert meta.action_is_displacement is False
    np.testing.assert_array_equal(meta.action_low, [-CAP] * 5)
    np.testing.assert_array_equal(meta.action_high, [CAP] * 5)
    low, high = meta.state_bounds
    margin = arm.joint_bound_margin()
    assert margin == pytest.approx(CAP + 6 * 1.2e-3 + 6 * math.sqrt(2) * 6.5e-4)
    np.testing.assert_allclose(low[:5], model.lower - margin)
    np.testing.assert_allclose(high[:5], model.upper + margin)
    # the hand: a box around the shoulder, half-width the reach (+ 10 sensor_noise)
    np.testing.assert_allclose((high[5:] + low[5:]) / 2, [0.0, 0.098, 0.100])
    np.testing.assert_allclose((high[5:] - low[5:]) / 2, REACH + 10 * 1e-4)
    assert arm.action_cap is None


def test_cartesian_metadata_is_unchanged(name: str) -> None:
    with _make(name, control="cartesian") as b:
        meta = b.metadata
        assert meta.state_names == ("x", "y", "z") and meta.action_names == ("dx", "dy", "dz")
        assert meta.action_is_displacement is True
        assert all(math.isinf(v) for v in (*meta.state_low, *meta.state_high))
        np.testing.assert_array_equal(meta.action_high, [0.004] * 3)


@pytest.mark.parametrize("control", ["cartesian", "joint"])
def test_check_backend(name: str, control: str) -> None:
    check_backend(_make(name, control=control))  # closes it


def test_check_backend_with_steps_at_the_cap(name: str) -> None:
    with _make(name, control="joint") as b:
        actions = random_policy(b.metadata, 40, np.random.default_rng(0), smoothness=0.0)
        actions = np.sign(actions) * CAP  # every joint at its cap, every step
        check_backend(b, actions=actions)


# --------------------------------------------------------------------------- cap, limits


def test_each_joint_is_clipped_to_the_cap_on_its_own(arm) -> None:
    action = np.array([1.0, -1.0, 0.01, 1e300, -1e300])
    expected = [CAP, -CAP, 0.01, CAP, -CAP]
    np.testing.assert_array_equal(arm.clip_action(action), expected)
    arm.reset(seed=0)
    arm.step(action)
    np.testing.assert_array_equal(arm.last_action, expected)
    assert action[0] == 1.0  # the caller's array is untouched
    inside = np.array([0.01, -0.02, CAP, -CAP, 0.0])
    arm.step(inside)
    np.testing.assert_array_equal(arm.last_action, inside)
    assert arm.last_action is not inside


def test_increments_accumulate_in_the_command(quiet) -> None:
    quiet.reset(seed=0)
    start = quiet.joint_command
    steps = random_policy(quiet.metadata, 10, np.random.default_rng(1))
    for a in steps:
        quiet.step(a)
    np.testing.assert_allclose(quiet.joint_command, start + steps.sum(axis=0), atol=1e-12)


@pytest.mark.parametrize("joint", range(5), ids=ARM_JOINTS)
@pytest.mark.parametrize("sign", [1, -1], ids=["up", "down"])
def test_command_stops_at_a_limit_and_leaves_it_at_once(quiet, joint: int, sign: int) -> None:
    model = quiet.model
    limit = (model.upper if sign > 0 else model.lower)[joint]
    quiet.reset(seed=0)
    push = np.zeros(5)
    push[joint] = sign * CAP
    n = math.ceil(abs(limit - quiet.joint_command[joint]) / CAP) + 5
    for _ in range(n):
        state = quiet.step(push)
    assert quiet.joint_command[joint] == limit  # clipped, not beyond
    assert not np.delete(quiet.joint_command - quiet.params.start_pose, joint).any()
    margin = quiet.joint_bound_margin()
    assert abs(state[joint] - limit) < margin  # the joint is at the limit, sagged at most
    quiet.step(-push)  # the clipped excess is not remembered
    assert quiet.joint_command[joint] == pytest.approx(limit - sign * CAP)


def test_states_stay_in_the_declared_bounds_when_driven_into_every_limit(name: str) -> None:
    """Worst measured overshoot past a limit: 0.006 rad (MuJoCo), < 1e-4 (PyBullet)."""
    for params in ({}, {"max_joint_step": MAX_JOINT_STEP}):
        with _make(name, control="joint", **params) as b:
            cap = b.params.max_joint_step
            low, high = b.metadata.state_bounds
            for joint in range(5):
                actions = np.zeros((80, 5))
                actions[:40, joint], actions[40:, joint] = cap, -cap
                actions[:, (joint + 1) % 5] = -cap
                states = casml.rollout(b, actions, seed=joint).states
                assert (states >= low).all() and (states <= high).all()


# --------------------------------------------------------------------------- step response


@pytest.mark.parametrize("joint", range(5), ids=ARM_JOINTS)
@pytest.mark.parametrize("sign", [1, -1], ids=["up", "down"])
def test_a_joint_step_moves_the_measured_angle_by_the_increment(
    quiet, joint: int, sign: int
) -> None:
    s0 = quiet.reset(seed=0)
    step = np.zeros(5)
    step[joint] = sign * CAP
    states = [quiet.step(step)] + [quiet.step(np.zeros(5)) for _ in range(4)]
    moved = (np.array(states)[:, joint] - s0[joint]) / (sign * CAP)
    assert FIRST_CYCLE[0] <= moved[0] <= FIRST_CYCLE[1]
    assert abs(moved[-1] - 1.0) <= SETTLED
    others = np.delete(np.array(states)[:, :5] - s0[:5], joint, axis=1)
    assert np.abs(others).max() <= CROSS_TALK


def test_the_hand_is_the_forward_kinematics_of_the_joint_angles(quiet) -> None:
    quiet.reset(seed=0)
    actions = random_policy(quiet.metadata, 30, np.random.default_rng(2), smoothness=0.9)
    states = casml.rollout(quiet, actions, seed=0).states
    model = load_arm_model()
    for s in states:
        np.testing.assert_allclose(s[5:], quiet.forward_kinematics(s[:5]), atol=1e-12)
        np.testing.assert_allclose(s[5:], model.forward(s[:5]), atol=1e-9)


def test_mujoco_and_pybullet_agree_on_a_joint_step(both_quiet) -> None:
    mj, pb = both_quiet["mujoco"], both_quiet["pybullet"]
    for joint in range(5):
        for sign in (1, -1):
            step = np.zeros(5)
            step[joint] = sign * CAP
            response = []
            for b in (mj, pb):
                s0 = b.reset(seed=0)
                states = [b.step(step)] + [b.step(np.zeros(5)) for _ in range(4)]
                response.append(np.array(states) - s0)
            diff = response[0] - response[1]
            for t, (tol_q, tol_p) in ((0, RESPONSE_AGREEMENT_1), (4, RESPONSE_AGREEMENT_5)):
                assert np.abs(diff[t, :5]).max() <= tol_q, (joint, sign, t)
                assert np.linalg.norm(diff[t, 5:]) <= tol_p, (joint, sign, t)


def test_mujoco_and_pybullet_agree_along_random_policies(both_quiet) -> None:
    mj, pb = both_quiet["mujoco"], both_quiet["pybullet"]
    for k in range(3):
        actions = random_policy(mj.metadata, 100, np.random.default_rng(k), smoothness=0.9)
        a, b = (casml.rollout(x, actions, seed=0).states for x in (mj, pb))
        assert np.abs(a[:, :5] - b[:, :5]).max() <= TRAJECTORY_AGREEMENT[0]
        assert np.linalg.norm(a[:, 5:] - b[:, 5:], axis=1).max() <= TRAJECTORY_AGREEMENT[1]
        # and on the forward kinematics of the same angles (both < 1e-7 m apart)
        np.testing.assert_allclose(
            mj.forward_kinematics(a[-1, :5]), pb.forward_kinematics(a[-1, :5]), atol=1e-6
        )


# --------------------------------------------------------------------------- noise, seeds


def test_one_seed_one_trajectory_two_seeds_differ(name: str, seed: int) -> None:
    actions = random_policy(BOX, 30, np.random.default_rng(seed))
    runs = []
    for _ in range(2):
        with _make(name, control="joint") as b:
            runs.append(casml.rollout(b, actions, seed=seed).states)
    np.testing.assert_array_equal(runs[0], runs[1])
    with _make(name, control="joint") as b:
        other = casml.rollout(b, actions, seed=seed + 1).states
        assert np.abs(other - runs[0]).max() > 1e-4
        cont = casml.rollout(b, actions, seed=None).states  # None continues the generator
        assert np.abs(cont - other).max() > 1e-4


def test_noise_draws_follow_the_cartesian_rules(name: str) -> None:
    """The same draws, in the same order: after an episode both generators are in one state."""
    cart, joint = _make(name), _make(name, control="joint")
    with cart, joint:
        cart.reset(seed=3)
        joint.reset(seed=3)
        np.testing.assert_array_equal(cart.joint_command, joint.joint_command)  # one start pose
        for _ in range(7):
            cart.step(np.zeros(3))
            joint.step(np.zeros(5))
        assert cart.np_random.bit_generator.state == joint.np_random.bit_generator.state
        # and holding still, the arm does the same in both: the same servo noise and drift
        np.testing.assert_array_equal(joint.effector_position(), cart.effector_position())


def test_noise_free_joint_backend_is_deterministic_across_seeds(quiet) -> None:
    actions = random_policy(quiet.metadata, 20, np.random.default_rng(0))
    a = casml.rollout(quiet, actions, seed=0).states
    b = casml.rollout(quiet, actions, seed=1).states
    np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- divergence


def test_joint_divergence_threshold_and_message(arm) -> None:
    servo = sum(6 * d + 6 * math.sqrt(2) * 6.5e-4 for d in (1.2e-3, 0, 0, 5e-4, 0))
    expected = 2.0 * CAP * sum(LEVERS) + 2.0 * REACH * servo
    assert arm.max_effector_step == pytest.approx(expected, rel=1e-12)
    assert arm.max_effector_step == pytest.approx(0.0606, abs=1e-4)  # 61 mm
    arm.reset(seed=0)
    arm.max_effector_step = 1e-5  # any step is then a "jump"
    with pytest.raises(RuntimeError, match="max_joint_step and the servo noise allow"):
        arm.step(np.full(5, CAP))
    with pytest.raises(RuntimeError, match="called before reset"):  # the episode is void
        arm.step(np.zeros(5))


# --------------------------------------------------------------------------- Cartesian

# Computed with the code before joint control (commit d4ec1f4, working tree of
# 2026-12-16): casml.rollout(make_backend(name), scripted("lift"), seed=7), default
# parameters (noise on); every float printed with repr, so equal means bit for bit.
CARTESIAN_EXPECTED = {
    "mujoco": {
        "sum": 31.80254151725213,
        0: [0.16759187627912006, 0.10342880352988126, 0.06738053306917192],
        1: [0.1684831636181538, 0.10300776283171093, 0.07056782839464826],
        37: [0.19441482959249348, 0.14203532330626656, 0.16675951907112632],
        74: [0.16865795825765958, 0.10269701507176043, 0.08360912007257501],
        "joints": [
            0.7149004433283875, 0.2985106793982236, -1.2025816057346475,
            -1.3193732651059136, -0.001343273261773676,
        ],
    },
    "pybullet": {
        "sum": 31.828828333463623,
        0: [0.16758907250095512, 0.1035506133462399, 0.06778039668574878],
        1: [0.16849906906742007, 0.10329549847125695, 0.07097922750387312],
        37: [0.19429645420519992, 0.1416067529339057, 0.16714237351691083],
        74: [0.1685813063307163, 0.10282625558924006, 0.08428724904494292],
        "joints": [
            0.7128076594665154, 0.29860216421215685, -1.2048292099507178,
            -1.321691224845393, -0.0007431684637213045,
        ],
    },
}  # fmt: skip


@pytest.mark.parametrize("control", [None, "cartesian"], ids=["default", "explicit"])
def test_cartesian_rollout_is_bit_for_bit_what_it_was(name: str, control: str | None) -> None:
    params = {} if control is None else {"control": control}
    expected = CARTESIAN_EXPECTED[name]
    with _make(name, **params) as b:
        states = casml.rollout(b, scripted("lift"), seed=7).states
        assert states.shape == (75, 3)
        assert float(states.sum()) == expected["sum"]
        for t in (0, 1, 37, 74):
            assert states[t].tolist() == expected[t], t
        assert b.joint_positions().tolist() == expected["joints"]


# --------------------------------------------------------------------------- Rerun's arm


def test_nao_arm_links_match_the_simulators_bodies(both_quiet) -> None:
    """``casml.backends.nao_model.arm_link_points`` on the joint part of the state."""
    pytest.importorskip("rerun")
    import mujoco

    from casml.backends.nao_model import arm_link_points as nao_arm_links

    mj = both_quiet["mujoco"]
    actions = random_policy(mj.metadata, 20, np.random.default_rng(4), smoothness=0.9)
    states = casml.rollout(mj, actions, seed=0).states
    links = nao_arm_links(states[:, :5])  # (n_steps + 1, 7, 3)
    np.testing.assert_allclose(links[:, -1], states[:, 5:], atol=1e-12)  # the hand
    m, d = mj.mj_model, mujoco.MjData(mj.mj_model)
    bodies = ["torso", "LShoulder", "LBicep", "LElbow", "LForeArm", "l_wrist"]
    for q, points in zip(states[:, :5], links, strict=True):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        expected = [d.xpos[m.body(b).id] for b in bodies]
        np.testing.assert_allclose(points[:-1], expected, atol=1e-12)
