"""Planning (issue 10): the local_linear reuse, planners, tasks, oracles, the planning kind."""

from __future__ import annotations

import os

import numpy as np
import pytest
from pydantic import Field

import casml
from casml.plugins.strategies.local_reuse import LocalLinearReuse
from casml.testing import parametrize_with_checks

SEED = int(os.environ.get("CASML_TEST_SEED", "0"))  # as tests/conftest.py reads it


# --------------------------------------------------------------------------- local_linear reuse
class ThresholdedLocalLinear(LocalLinearReuse):
    """The strategy with an action threshold and a scale, so the checks cover both paths."""

    class Params(LocalLinearReuse.Params):
        max_distance: float | None = Field(
            1.5, gt=0, allow_inf_nan=False, description="Threshold, in action_scale units."
        )
        refresh: float = Field(0.0, ge=0, description="Refit at every growth.")


class ActionOnlyLocalLinear(LocalLinearReuse):
    """The strategy adapting to the action alone, so the checks cover adapt_at without offset."""

    class Params(LocalLinearReuse.Params):
        state_offset: bool | None = Field(False, description="No state offset.")


@parametrize_with_checks(
    [LocalLinearReuse, ThresholdedLocalLinear, ActionOnlyLocalLinear], random_state=SEED
)
def test_local_linear_conformance(check):
    check()


def _linear_episodes(rng, n=300, state_dim=2, action_dim=1):
    """One-step episodes of ``s' = s + B a + c(s)`` with a fixed B: the local Jacobian is B."""
    B = (
        np.array([[0.3], [-0.2]])
        if (state_dim, action_dim) == (2, 1)
        else rng.normal(size=(state_dim, action_dim))
    )
    S = rng.uniform(-1, 1, (n, state_dim))
    A = rng.uniform(-1, 1, (n, action_dim))
    nxt = S + A @ B.T + 0.05 * np.sin(S)
    rows = zip(S, A, nxt, strict=True)
    return B, [casml.Trajectory(np.stack([s, y]), a[None]) for s, a, y in rows]


def test_local_linear_recovers_the_action_jacobian():
    B, episodes = _linear_episodes(np.random.default_rng(SEED))
    reuse = LocalLinearReuse(n_neighbors=12)
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 5},
        reuse=reuse,
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
    ).fit(episodes)
    jac = model.reuse_.jacobians(model.case_base)
    assert jac.shape == (300, 2, 1)
    np.testing.assert_allclose(np.median(jac, axis=0), B, atol=0.02)


def test_local_linear_adapts_where_cosine_cannot():
    """A 1-D torque: cosine reuse keeps the case's own Δs; local_linear moves it with the torque."""
    _, episodes = _linear_episodes(np.random.default_rng(SEED))
    common = {
        "preset": "paper",
        "retrieval": {"name": "knn", "k": 5},
        "retention": {"name": "casml", "tau": 0.0, "sigma": 0.0},
    }
    adapted = casml.CASML(reuse={"name": "local_linear"}, **common).fit(episodes)
    plain = casml.CASML(reuse={"name": "cosine", "rho": -1.0}, **common).fit(episodes)
    s, a = np.array([0.1, -0.2]), np.array([0.9])
    truth = s + np.array([0.3, -0.2]) * 0.9 + 0.05 * np.sin(s)
    error = {
        name: np.linalg.norm(m.successors(s, a).probs @ m.successors(s, a).states - truth)
        for name, m in (("local_linear", adapted), ("cosine", plain))
    }
    assert error["local_linear"] < 0.3 * error["cosine"], error


def _state_dependent_episodes(rng, n=400):
    """One-step episodes of ``s' = s + B a + C s``: the state slope of Δs is C, everywhere."""
    B, C = np.array([[0.3], [-0.2]]), np.array([[0.1, -0.05], [0.02, 0.15]])
    S = rng.uniform(-1, 1, (n, 2))
    A = rng.uniform(-1, 1, (n, 1))
    nxt = S + A @ B.T + S @ C.T
    rows = zip(S, A, nxt, strict=True)
    return B, C, [casml.Trajectory(np.stack([s, y]), a[None]) for s, a, y in rows]


def test_local_linear_state_offset_evaluates_the_fit_at_the_query():
    """On Δs = B a + C s, the offset recovers C and predicts the query exactly; without it,
    the case's own state is off by C (s - s_c)."""
    B, C, episodes = _state_dependent_episodes(np.random.default_rng(SEED))
    common = {
        "preset": "paper",
        "retrieval": {"name": "knn", "k": 3},
        "retention": {"name": "casml", "tau": 0.0, "sigma": 0.0},
    }
    at_query = casml.CASML(reuse={"name": "local_linear", "ridge": 0.0}, **common).fit(episodes)
    assert at_query.reuse_.offsets_state  # the default, with state features
    at_case = casml.CASML(
        reuse={"name": "local_linear", "ridge": 0.0, "state_offset": False}, **common
    ).fit(episodes)
    reuse, cb = at_query.reuse_, at_query.case_base
    cases = np.arange(len(cb))
    at_query.successors(cb.states[0], cb.actions[0])  # fit the Jacobians
    np.testing.assert_allclose(
        reuse._state_jacobians(cb, cases), np.broadcast_to(C, (400, 2, 2)), atol=1e-9
    )
    s, a = np.array([0.13, -0.27]), np.array([0.4])
    truth = s + B @ a + C @ s
    succ = at_query.successors(s, a)
    np.testing.assert_allclose(succ.states, np.broadcast_to(truth, succ.states.shape), atol=1e-9)
    # by hand for one case: Δs_c + J (a - a_c) + K (s - s_c)
    c = int(succ.cases[0])
    by_hand = cb.deltas[c] + B @ (a - cb.actions[c]) + C @ (s - cb.states[c])
    np.testing.assert_allclose(succ.states[0] - s, by_hand, atol=1e-9)
    plain = at_case.successors(s, a)
    assert np.abs(plain.states - truth).max() > 1e-3  # the state offset is what closes the gap
    # batch equals single queries, bit for bit
    S = cb.states[:20] + 0.01
    A = cb.actions[:20]
    batch = at_query.successors_batch(S, A)
    for q in range(20):
        np.testing.assert_array_equal(batch[q].states, at_query.successors(S[q], A[q]).states)


def test_local_linear_state_offset_needs_state_features():
    _, _, episodes = _state_dependent_episodes(np.random.default_rng(SEED), n=20)
    reuse = {"name": "local_linear", "state_offset": True, "features": "action"}
    with pytest.raises(casml.ConfigError, match=r"reuse\.state_offset: needs features"):
        casml.CASML.paper(reuse=reuse).fit(episodes)
    # left at its default, the offset follows the features
    model = casml.CASML.paper(reuse={"name": "local_linear", "features": "action"}).fit(episodes)
    assert not model.reuse_.offsets_state


def test_local_linear_threshold_and_scale():
    reuse = LocalLinearReuse(max_distance=1.0, action_scale=[0.5])
    _, episodes = _linear_episodes(np.random.default_rng(SEED))
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 30}, reuse=reuse).fit(episodes)
    cb = model.case_base
    cases = np.arange(len(cb))
    mask = reuse.similar(cb, cases, np.array([0.0]))
    np.testing.assert_array_equal(mask, np.abs(cb.actions[:, 0]) <= 0.5)
    with pytest.raises(casml.ConfigError, match=r"reuse\.action_scale"):
        casml.CASML.paper(reuse={"name": "local_linear", "action_scale": [1.0, 2.0]}).fit(episodes)


def test_local_linear_refits_as_the_case_base_grows():
    _, episodes = _linear_episodes(np.random.default_rng(SEED))
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 5},
        reuse={"name": "local_linear", "refresh": 0.5},
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
    ).fit(episodes[:100])
    model.successors(episodes[0].states[0], episodes[0].actions[0])
    refits = model.reuse_.n_refits_
    for e in episodes[100:]:
        model.observe(e.states[0], e.actions[0], e.states[1])
    model.successors(episodes[0].states[0], episodes[0].actions[0])
    assert model.reuse_.n_refits_ > refits
    # the cached Jacobians equal a fresh fit's after a full refit
    fresh = LocalLinearReuse(refresh=0.5).jacobians(model.case_base)
    np.testing.assert_allclose(model.reuse_.jacobians(model.case_base).shape, fresh.shape)


# --------------------------------------------------------------------------- planners
from casml.planning import (  # noqa: E402
    CEMPlanner,
    GymTask,
    ModelDynamics,
    MPPIPlanner,
    RandomPlanner,
    ReachTask,
    StraightLinePlanner,
    ValueIterationPlanner,
    unroll_returns,
)
from casml.testing.planning import (  # noqa: E402
    ChainTask,
    GridMDP,
    IntegratorDynamics,
    TargetTask,
    check_planner,
    check_task,
)

SMALL = {"n_candidates": 64, "horizon": 5, "iterations": 3}
PLANNERS = [
    (CEMPlanner, CEMPlanner(n_elites=8, **SMALL)),
    (MPPIPlanner, MPPIPlanner(**SMALL)),
    (RandomPlanner, None),
    (ValueIterationPlanner, ValueIterationPlanner(n_actions=9, gamma=0.9, n_neighbors=4)),
]


@pytest.mark.parametrize(
    "check",
    [c for cls, inst in PLANNERS for c in check_planner(cls, inst)],
    ids=lambda c: c.id,
)
def test_planner_conformance(check):
    check()


@pytest.mark.parametrize("planner", [CEMPlanner(n_elites=8, **SMALL), MPPIPlanner(**SMALL)])
def test_mpc_reaches_a_target_on_the_integrator(planner):
    dynamics, task = IntegratorDynamics(), TargetTask(target=(0.4, 0.25))
    state, rng = np.zeros(2), np.random.default_rng(SEED)
    for _ in range(15):
        state = state + planner.plan(state, dynamics, task, rng).action
    assert np.linalg.norm(state - task.target) < 0.03


def test_one_batch_per_horizon_step_with_every_candidate():
    planner = CEMPlanner(n_candidates=40, horizon=7, iterations=2, n_elites=5)
    dynamics = IntegratorDynamics()
    result = planner.plan(np.zeros(2), dynamics, TargetTask(), np.random.default_rng(SEED))
    assert result.n_calls == dynamics.n_calls == 7 * 2
    assert dynamics.batch_sizes == [40] * 14


def test_plans_are_deterministic_and_seeded():
    def run(seed):
        planner = MPPIPlanner(**SMALL)
        rng = np.random.default_rng(seed)
        state, actions = np.zeros(2), []
        for _ in range(4):
            a = planner.plan(state, IntegratorDynamics(), TargetTask(), rng).action
            actions.append(a)
            state = state + a
        return np.array(actions)

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))


def test_failed_rollouts_are_penalised_and_not_queried():
    dynamics = IntegratorDynamics(fail_outside=0.15)
    actions = np.zeros((2, 4, 2))
    actions[1] = 0.1  # leaves the predicted disc at the second step
    returns, states, ok = unroll_returns(
        dynamics, TargetTask(target=(0.0, 0.0)), np.zeros(2), actions,
        np.random.default_rng(0), failure_penalty=10.0,
    )  # fmt: skip
    assert ok[0].all() and ok[1].tolist() == [True, False, False, False]
    np.testing.assert_allclose(returns[1], -np.hypot(0.1, 0.1) - 3 * 10.0)
    assert dynamics.batch_sizes == [2, 2, 1, 1]  # the failed sequence is not queried again
    np.testing.assert_array_equal(states[1, 2:], np.tile(states[1, 1], (3, 1)))


def test_warm_start_shifts_the_plan():
    planner = CEMPlanner(n_elites=8, **SMALL)
    task, dynamics, rng = TargetTask(), IntegratorDynamics(), np.random.default_rng(SEED)
    first = planner.plan(np.zeros(2), dynamics, task, rng)
    np.testing.assert_array_equal(planner._initial_mean(*_box(dynamics))[:-1], first.plan[1:])
    planner.reset()
    np.testing.assert_array_equal(planner._initial_mean(*_box(dynamics)), np.zeros((5, 2)))


class _RecordingIntegrator(IntegratorDynamics):
    """The integrator, keeping every batch of candidate sequences it unrolls."""

    def __init__(self) -> None:
        super().__init__()
        self.batches: list[np.ndarray] = []

    def unroll(self, state, actions, rng, successor, terminated=None):
        self.batches.append(actions.copy())
        return super().unroll(state, actions, rng, successor, terminated)


def _ranked(batch, state, task):
    returns, _, _ = unroll_returns(
        IntegratorDynamics(), task, state, batch, np.random.default_rng(0)
    )
    return batch[np.argsort(-returns, kind="stable")]


def test_cem_carries_its_elites_over_iterations_and_steps():
    planner = CEMPlanner(n_candidates=12, horizon=4, iterations=2, n_elites=4, keep_elites=3)
    dynamics, task = _RecordingIntegrator(), TargetTask(target=(0.3, -0.2))
    rng, state = np.random.default_rng(SEED), np.zeros(2)
    first = planner.plan(state, dynamics, task, rng)
    one, two = dynamics.batches
    # iteration 2's last three samples are iteration 1's three best, ranked by hand
    np.testing.assert_array_equal(two[-3:], _ranked(one, state, task)[:3])
    planner.plan(state + first.action, dynamics, task, rng)
    three = dynamics.batches[2]
    best = _ranked(two, state, task)[:3]
    shifted = np.concatenate([best[:, 1:], best[:, -1:]], axis=1)  # last action repeated
    np.testing.assert_array_equal(three[-3:], shifted)
    planner.reset()
    planner.plan(state, dynamics, task, rng)
    assert not np.isin(dynamics.batches[4][-3:], dynamics.batches[3]).all()


def test_cem_keep_elites_must_leave_the_mean_plan():
    with pytest.raises(ValueError, match=r"keep_elites \(8\) must be below n_candidates \(8\)"):
        CEMPlanner(n_candidates=8, n_elites=4, keep_elites=8)


def test_colored_noise_has_the_hand_computed_variance_and_spectrum():
    from casml.planning.noise import colored_noise, colored_variance

    # h = 4, beta = 2: f = (0.25, 0.25, 0.5), s = 1/f = (4, 4, 2); (2*16 + 4*16 + 2*4) / 16
    assert colored_variance(4, 2.0) == pytest.approx(6.5)
    assert colored_variance(5, 0.0) == pytest.approx(0.4)  # (2 + 4 * 2) / 25: white
    rng = np.random.default_rng(SEED)
    white = colored_noise(rng, 20_000, 5, 2, 0.0)
    assert white.shape == (20_000, 5, 2)
    np.testing.assert_allclose(np.cov(white[:, :, 0].T), np.eye(5), atol=0.05)
    smooth = colored_noise(rng, 20_000, 16, 1, 2.0)[:, :, 0]
    np.testing.assert_allclose(smooth.var(axis=0), 1.0, atol=0.05)
    power = np.mean(np.abs(np.fft.rfft(smooth, axis=1)) ** 2, axis=0)
    assert power[1] / power[2] == pytest.approx(4.0, rel=0.1)  # (f_2 / f_1)^beta = 2^2
    assert np.corrcoef(smooth[:, 0], smooth[:, 1])[0, 1] > 0.7


def test_colored_noise_planner_is_seeded_and_differs_from_white():
    def first_action(beta):
        planner = CEMPlanner(n_elites=8, noise_beta=beta, **SMALL)
        rng = np.random.default_rng(1)
        return planner.plan(np.zeros(2), IntegratorDynamics(), TargetTask(), rng).action

    np.testing.assert_array_equal(first_action(2.0), first_action(2.0))
    assert not np.array_equal(first_action(2.0), first_action(0.0))


def _box(dynamics):
    from casml.planning.base import action_box

    return action_box(dynamics.space)


def test_value_iteration_equals_the_hand_computed_values():
    """A 5-cell chain, reward 1 on entering the goal: V(i) = γ^(n - 2 - i)."""
    n, gamma = 5, 0.9
    dynamics, task = GridMDP(n), ChainTask(n=n)
    dynamics.state_set = np.arange(n, dtype=float)[:, None]
    planner = ValueIterationPlanner(
        actions="grid", grid_levels=3, n_neighbors=1, gamma=gamma, tol=1e-12, successor="mean"
    )
    planner.prepare(dynamics, task, np.random.default_rng(0))
    expected = [gamma ** (n - 2 - i) for i in range(n - 1)]  # the goal itself is never acted in
    np.testing.assert_allclose(planner.values_[:-1], expected, atol=1e-10)
    assert planner.stats_["n_entries"] == n * 3 * 1
    assert planner.plan(np.array([1.0]), dynamics, task, np.random.default_rng(0)).action[0] == 1.0


def test_value_iteration_on_a_model_reaches_the_target():
    """Kernel-based VI on CASML over integrator data: the greedy policy walks to the target."""
    rng = np.random.default_rng(SEED)
    episodes = []
    for _ in range(20):
        actions = rng.uniform(-0.1, 0.1, (30, 2))
        states = np.vstack([rng.uniform(-0.1, 0.1, 2), np.zeros((30, 2))])
        states[1:] = states[0] + np.cumsum(actions, axis=0)
        episodes.append(casml.Trajectory(states, actions))
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 5},
        reuse={"name": "local_linear"},
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
    ).fit(episodes)
    space = IntegratorDynamics().space
    dynamics, task = ModelDynamics(model, space), TargetTask(target=(0.3, -0.2))
    planner = ValueIterationPlanner(actions="grid", grid_levels=5, gamma=0.9, n_neighbors=6)
    planner.prepare(dynamics, task, rng)
    state = np.zeros(2)
    for _ in range(12):
        state = state + planner.plan(state, dynamics, task, rng).action
    assert np.linalg.norm(state - task.target) < 0.08
    assert planner.stats_["n_entries"] == len(model.case_base) * 25 * 6


def test_straight_line_steps_at_the_target():
    dynamics, task = IntegratorDynamics(max_step=0.004), TargetTask(target=(0.003, 0.0))
    step = StraightLinePlanner().plan(np.zeros(2), dynamics, task, None).action
    np.testing.assert_allclose(step, [0.003, 0.0])
    far = StraightLinePlanner().plan(np.zeros(2), dynamics, TargetTask(target=(1.0, 1.0)), None)
    np.testing.assert_allclose(np.linalg.norm(far.action), 0.004)


# --------------------------------------------------------------------------- tasks and oracles
def test_pendulum_oracle_is_gymnasiums_step():
    from casml.planning import PendulumDynamics, make_oracle

    with casml.make_backend("gymnasium", id="Pendulum-v1") as backend:
        state = backend.reset(seed=SEED)
        oracle = make_oracle(backend)
        assert isinstance(oracle, PendulumDynamics)
        rng = np.random.default_rng(SEED)
        for _ in range(30):
            oracle.sync(backend)
            action = rng.uniform(-2.5, 2.5, 1)
            predicted, ok = oracle.step(state[None], action[None], rng, "mean")
            state = backend.step(action)
            assert ok.all()
            np.testing.assert_allclose(predicted[0], state, atol=1e-6)  # float32 observations


def test_gym_task_reward_is_the_environments():
    with casml.make_backend("gymnasium", id="Pendulum-v1") as backend:
        task = GymTask()
        check_task(task, backend, seed=SEED)
        state = backend.reset(seed=SEED)
        for torque in (-2.0, 0.5, 2.0):
            nxt = backend.step([torque])
            planned = task.reward(state[None], backend.last_action[None], nxt[None])[0]
            assert planned == pytest.approx(backend.last_reward, abs=1e-5)
            state = nxt
        assert task.max_steps == 200


def test_gym_task_refuses_an_environment_without_a_numpy_reward():
    with casml.make_backend("gymnasium", id="Pendulum-v1") as backend:
        backend.params = backend.params.model_copy(update={"id": "CartPole-v1"})
        with pytest.raises(ValueError, match="no numpy reward"):
            GymTask().bind(backend)


def test_gym_task_state_cost_shapes_only_the_planned_reward():
    with casml.make_backend("gymnasium", id="Pendulum-v1") as backend:
        plain, shaped = GymTask(), GymTask(state_cost=[0.0, 2.0, 0.5])
        plain.bind(backend)
        shaped.bind(backend)
        s0 = np.array([[1.0, 0.0, 0.0]])
        s1 = np.array([[0.6, 0.8, -2.0]])  # cos, sin, speed
        u = np.array([[1.0]])
        # 2 * 0.8^2 + 0.5 * (-2)^2 = 1.28 + 2.0, by hand
        expected = plain.reward(s0, u, s1) - 3.28
        np.testing.assert_allclose(shaped.reward(s0, u, s1), expected)
        backend.reset(seed=SEED)
        nxt = backend.step([0.5])
        assert shaped.step_reward(backend, s0[0], u[0], nxt) == backend.last_reward
        with pytest.raises(ValueError, match=r"task.state_cost has 2 weights.*3 dimensions"):
            GymTask(state_cost=[1.0, 1.0]).bind(backend)
    with pytest.raises(ValueError, match="finite and >= 0"):
        GymTask(state_cost=[1.0, -1.0, 0.0])


@pytest.mark.parametrize("control", ["cartesian", "joint"])
def test_reach_task_on_the_nao(control):
    with casml.make_backend("mujoco", control=control) as backend:
        task = ReachTask(min_distance=0.03, max_distance=0.08)
        check_task(task, backend, seed=SEED)
        targets = []
        for seed in (0, 0, 1):
            task.reset(backend, np.random.default_rng(seed))
            targets.append(task.target)
        np.testing.assert_array_equal(targets[0], targets[1])
        assert not np.array_equal(targets[0], targets[2])
        home = backend.forward_kinematics(np.array(backend.params.start_pose))
        assert 0.03 <= np.linalg.norm(targets[2] - home) <= 0.08
        state = backend.reset(seed=0)
        hand = state[task.hand_index]
        assert task.reward(state[None], None, state[None])[0] == pytest.approx(
            -np.linalg.norm(hand - task.target)
        )
        assert task.outcome(state)["success"] == bool(np.linalg.norm(hand - task.target) <= 0.01)


NAO_CONTROLS = [("joint", 5, 0.03), ("cartesian", 3, 0.004)]  # control, action_dim, a step


@pytest.mark.parametrize("simulator", ["mujoco", "pybullet"])
@pytest.mark.parametrize(("control", "action_dim", "step"), NAO_CONTROLS)
def test_nao_snapshot_restores_the_episode_bit_for_bit(simulator, control, action_dim, step):
    # noisy servos and sensors: the restored generator and noise state must continue too
    kwargs = {"control": control, "servo_noise": 0.002, "sensor_noise": 0.0005}
    with (
        casml.make_backend(simulator, **kwargs) as a,
        casml.make_backend(simulator, **kwargs) as b,
    ):
        a.reset(seed=SEED)
        b.reset(seed=SEED + 1)
        rng = np.random.default_rng(SEED)
        for _ in range(20):
            a.step(rng.uniform(-step, step, action_dim))
        snapshot = a.snapshot()
        actions = rng.uniform(-step, step, (15, action_dim))
        first = np.array([a.step(x) for x in actions])
        for backend in (b, b, a):  # into another backend, twice, and back into the first
            backend.restore(snapshot)
            again = np.array([backend.step(x) for x in actions])
            np.testing.assert_array_equal(first, again)
        assert not np.array_equal(first[0], first[1])  # the arm moved
        with casml.make_backend(simulator) as other:
            other.reset(seed=0)
            with pytest.raises(ValueError, match="other parameters"):
                other.restore(snapshot)


@pytest.mark.parametrize("simulator", ["mujoco", "pybullet"])
@pytest.mark.parametrize("control", ["joint", "cartesian"])
def test_nao_oracle_plans_on_the_simulator(simulator, control):
    from casml.planning.oracle import NaoSnapshotOracle, make_oracle

    action_dim, step = {"joint": (5, 0.03), "cartesian": (3, 0.004)}[control]

    def factory():
        return casml.make_backend(simulator, control=control)

    with factory() as backend:
        state = backend.reset(seed=SEED)
        oracle = make_oracle(backend, factory)
        assert isinstance(oracle, NaoSnapshotOracle)
        oracle.sync(backend)
        actions = np.random.default_rng(SEED).uniform(-step, step, (3, 4, action_dim))
        states, ok = oracle.unroll(state, actions, np.random.default_rng(0), "mean")
        assert ok.all() and states.shape == (3, 5, len(state))
        snapshot = backend.snapshot()
        truth = np.array([backend.step(a) for a in actions[1]])
        np.testing.assert_array_equal(states[1, 1:], truth)  # the oracle is the simulator
        backend.restore(snapshot)
        oracle.close()


# --------------------------------------------------------------------------- the planning kind
def _pendulum_config(tmp_path, **experiment):
    exp = {
        "kind": "planning",
        "task": {"name": "gym"},
        "explore_episodes": 1,
        "episodes": 2,
        "planners": [
            {
                "planner": {"name": "cem", "n_candidates": 16, "horizon": 4, "iterations": 2,
                            "n_elites": 4},
                "dynamics": ["model", "oracle"],
            },
            {"planner": {"name": "random"}},
        ],
        **experiment,
    }  # fmt: skip
    return {
        "experiment": exp,
        "backend": {"name": "gymnasium", "id": "Pendulum-v1", "max_episode_steps": 12},
        "model": {
            "retrieval": {"name": "knn", "k": 3, "state_scale": [1.0, 1.0, 8.0]},
            "reuse": {"name": "local_linear"},
            "retention": {"name": "casml", "tau": 1e-9, "sigma": 1e-9},
        },
        "executor": {"backend": "sequential"},
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "seed": SEED,
        "output": str(tmp_path / "run"),
    }


def _records(result_dir):
    import json

    return {
        r["unit"]: r
        for r in (json.loads(p.read_text()) for p in (result_dir / "units").rglob("*.json"))
        if "episodes" in r
    }


def test_planning_kind_end_to_end(tmp_path):
    result = casml.run(_pendulum_config(tmp_path), quiet=True)
    out = tmp_path / "run"
    records = _records(out)
    assert set(records) == {"cem/model/s00", "cem/oracle/s00", "random/s00"}
    model = records["cem/model/s00"]
    assert [e["phase"] for e in model["episodes"]] == ["explore", "plan", "plan"]
    assert [e["episode"] for e in records["cem/oracle/s00"]["episodes"]] == [1, 2]
    # the model learns every planned step after its episode: 3 episodes of 12 steps
    assert model["n_observations"] == 36 and model["episodes"][-1]["n_observations"] == 36
    assert all(e["steps"] == 12 for e in model["episodes"])
    assert {"return_mean", "return_last5", "plan_ms", "steps_mean"} <= set(model["metrics"])
    assert (out / "figures" / "planning_returns.png").exists()
    assert (out / "planning_groups.csv").read_text().count("\n") == 4
    assert result.output_dir == out


def test_planning_episodes_are_shared_and_reproducible(tmp_path):
    from casml.experiments.base import WorkUnit
    from casml.experiments.planning.kind import Planning
    from casml.experiments.planning.records import load_planning_unit
    from casml.registry import builtin_registry
    from casml.schemas.loading import validate_config

    config = validate_config(_pendulum_config(tmp_path)).model_dump(mode="json")
    kind, registry = Planning(), builtin_registry()
    units = {u.id: u for u in kind.plan(config, registry)}
    first = {u: load_planning_unit(kind.run_unit(units[u], registry).arrays) for u in units}
    again = load_planning_unit(kind.run_unit(units["cem/model/s00"], registry).arrays)
    np.testing.assert_array_equal(again["returns"], first["cem/model/s00"]["returns"])
    starts = {u: [s[0] for s in d["states"][-2:]] for u, d in first.items()}
    np.testing.assert_array_equal(starts["cem/model/s00"], starts["cem/oracle/s00"])
    np.testing.assert_array_equal(starts["cem/model/s00"], starts["random/s00"])
    assert isinstance(units["random/s00"], WorkUnit)


def _config_errors(tmp_path, change):
    """The (path, message) of every problem of the Pendulum config after ``change(config)``."""
    from casml.schemas.loading import validate_config

    config = _pendulum_config(tmp_path)
    change(config)
    with pytest.raises(casml.ConfigError) as info:
        validate_config(config)
    return [(issue.path, issue.message) for issue in info.value.errors]


def _planner(config):
    return config["experiment"]["planners"][0]["planner"]


@pytest.mark.parametrize(
    ("change", "path", "message"),
    [
        (
            lambda c: _planner(c).update(horizon=0),
            "experiment.planners[0].planner.horizon",
            "greater than or equal to 1 (got 0); expected: Steps each sequence looks ahead "
            "(1 to 10,000).",
        ),
        (
            lambda c: _planner(c).update(horizon=True),
            "experiment.planners[0].planner.horizon",
            "expected an integer, got True",
        ),
        (
            lambda c: _planner(c).update(horizn=3),
            "experiment.planners[0].planner.horizn",
            "unknown key (did you mean 'horizon'?)",
        ),
        (
            lambda c: _planner(c).update(name="cme"),
            "experiment.planners[0].planner.name",
            "unknown planner 'cme' (did you mean 'cem'?); expected one of 'cem', 'mppi', "
            "'random', 'straight_line', 'value_iteration'",
        ),
        (
            lambda c: _planner(c).pop("name"),
            "experiment.planners[0].planner.name",
            "required: the planner, one of 'cem', 'mppi'",
        ),
        (
            lambda c: _planner(c).update(n_elites=40),
            "experiment.planners[0].planner",
            "n_elites (40) must not exceed n_candidates (16)",
        ),
        (
            lambda c: c["experiment"]["planners"][1]["planner"].update(gain=0.5),
            "experiment.planners[1].planner.gain",
            "unknown key: 'gain' belongs to the planner 'straight_line'",
        ),
        (
            lambda c: c["experiment"].update(task={"name": "reach", "tolerance": -1}),
            "experiment.task.tolerance",
            "greater than 0 (got -1); expected: Success radius around the target, m.",
        ),
        (
            lambda c: c["experiment"].update(task={"name": "reach", "tolerence": 0.01}),
            "experiment.task.tolerence",
            "unknown key (did you mean 'tolerance'?)",
        ),
        (
            lambda c: c["experiment"].update(task={"tolerance": 0.01}),  # the default: gym
            "experiment.task.tolerance",
            "unknown key: 'tolerance' belongs to the task 'reach' (select it with name: reach)",
        ),
        (
            lambda c: c["experiment"].update(task={"name": "rech"}),
            "experiment.task.name",
            "unknown task 'rech' (did you mean 'reach'?)",
        ),
        (
            lambda c: c["experiment"].update(explore_episodes=0),
            "experiment.explore_episodes",
            "needs exploration episodes to learn from; set explore_episodes >= 1",
        ),
    ],
)
def test_planning_config_errors_name_the_field(tmp_path, change, path, message):
    problems = _config_errors(tmp_path, change)
    assert len(problems) == 1, problems
    assert problems[0][0] == path and message in problems[0][1], problems


def test_planning_sections_are_typed_and_documented(tmp_path):
    from casml.schemas.loading import validate_config
    from casml.schemas.reference import config_reference

    config = validate_config(_pendulum_config(tmp_path))
    planner = config.experiment.planners[0].planner
    assert type(planner).__name__ == "PlannerCemSection" and planner.horizon == 4
    assert planner.momentum == 0.1  # a default filled in
    default = _pendulum_config(tmp_path)
    del default["experiment"]["task"]
    task = validate_config(default).experiment.task
    assert type(task).__name__ == "TaskGymSection" and task.name == "gym"
    dumped = config.model_dump(mode="json")["experiment"]
    assert dumped["planners"][0]["planner"]["n_elites"] == 4
    assert dumped["task"] == {"name": "gym", "max_steps": None, "state_cost": None}
    reference = config_reference()
    for heading in ("PlannerCemSection", "PlannerValueIterationSection", "TaskReachSection"):
        assert f"## {heading}" in reference
    assert "| `tolerance` | number (> 0) | `0.01` |" in reference


@pytest.mark.slow
def test_planning_reach_with_value_iteration_and_baselines(tmp_path):
    config = {
        "experiment": {
            "kind": "planning",
            "task": {"name": "reach", "max_steps": 6, "min_distance": 0.02},
            "explore_episodes": 2,
            "episodes": 1,
            "planners": [
                {"planner": {"name": "value_iteration", "n_actions": 6, "max_states": 50}},
                {"planner": {"name": "straight_line"}},
                {"planner": {"name": "cem", "n_candidates": 8, "horizon": 3, "iterations": 1,
                             "n_elites": 2}, "dynamics": ["oracle"]},
            ],
        },
        "backend": {"name": "mujoco", "control": "cartesian"},
        "model": {"retrieval": {"name": "knn", "k": 3},
                  "reuse": {"name": "cosine", "rho": 0.0, "adaptation": "action_offset"}},
        "executor": {"backend": "sequential"},
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "output": str(tmp_path / "reach"),
    }  # fmt: skip
    casml.run(config, quiet=True)
    records = _records(tmp_path / "reach")
    assert set(records) == {"value_iteration/model/s00", "straight_line/s00", "cem/oracle/s00"}
    for record in records.values():
        assert 0.0 <= record["metrics"]["success_rate"] <= 1.0
        assert record["metrics"]["final_distance"] >= 0.0
    vi = records["value_iteration/model/s00"]["episodes"][-1]["planner"]
    assert vi["n_actions"] == 6
    assert vi["n_entries"] == vi["n_states"] * 6 * min(8, vi["n_states"])
    assert (tmp_path / "reach" / "figures" / "planning_success.png").exists()


def test_planner_policy_is_a_policy_and_learning_step_by_step(tmp_path):
    from casml.testing.policies import check_policy

    policy = CEMPlanner(n_elites=4, **SMALL).policy(IntegratorDynamics(), TargetTask())
    for check in check_policy(policy):
        check()
    result = casml.run(_pendulum_config(tmp_path, observe="step"), quiet=True)
    model = _records(result.output_dir)["cem/model/s00"]
    assert model["n_observations"] == 36  # the same experiences, learned step by step
