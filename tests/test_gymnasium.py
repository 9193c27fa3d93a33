"""Gymnasium both ways: any Gymnasium environment as a backend, a learned model as one.

Everything runs on the real packages (Gymnasium's Pendulum-v1 and its MuJoCo
Reacher-v5 and InvertedPendulum-v5); the only stand-ins are a toy backend
that ends its episodes (for the general episode-end mechanism) and a counting
proxy around a real model.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="the optional extra casml[gym] is not installed")

import casml  # noqa: E402
from casml.backends import BaseBackend, BaseParams  # noqa: E402
from casml.backends.gymnasium_env import KNOWN_SPACES, GymnasiumBackend, SpaceNames  # noqa: E402
from casml.envs import ModelEnv, ModelVectorEnv, data_bounds, spaces_from_metadata  # noqa: E402
from casml.errors import BackendUnavailable  # noqa: E402
from casml.policies.objects import FunctionPolicy, random_policy  # noqa: E402
from casml.sources.simulation import rollout, sample_trajectories  # noqa: E402
from casml.testing import check_backend  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
AutoresetMode = gym.vector.AutoresetMode


def _pendulum(**params: Any) -> GymnasiumBackend:
    return casml.make_backend("gymnasium", id="Pendulum-v1", **params)  # type: ignore[return-value]


@pytest.fixture(scope="module")
def pendulum_model() -> casml.CASML:
    """A CASML model of 20 Pendulum-v1 episodes of random torques (4,000 cases)."""
    with _pendulum() as backend:
        actions = random_policy(backend.metadata, 200, np.random.default_rng(0), smoothness=0.5)
        episodes = sample_trajectories(backend, actions, 20, seed=0)
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 10},
        reuse={"name": "cosine", "rho": 0.9},
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
    ).fit(episodes)
    model.successors(episodes[0].states[0], episodes[0].actions[0])  # fits the HMM now
    return model


def _line_model(n_steps: int = 12, step: float = 0.1) -> casml.CASML:
    """A deterministic model: one episode along a line, k = 1 (one candidate per query)."""
    actions = np.full((n_steps, 2), step)
    states = np.vstack([np.zeros(2), np.cumsum(actions, axis=0)])
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 1}, retention={"name": "casml", "tau": 0.0, "sigma": 0.0}
    )
    return model.fit([casml.Trajectory(states, actions)])


WIDE_ACTIONS = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
"""An action space wider than the line model's data (its default space is the one action seen)."""


def _forked_model() -> casml.CASML:
    """A stochastic model: from the origin, three cases with different effects (k = 3)."""
    states = np.zeros((3, 2))
    deltas = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    episodes = [
        casml.Trajectory(np.vstack([s, s + d]), np.array([[1.0, 1.0]]))
        for s, d in zip(states, deltas, strict=True)
    ]
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 3}, retention={"name": "casml", "tau": 0.0, "sigma": 0.0}
    )
    return model.fit(episodes)


# =========================================================================== the backend
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "Reacher-v5"])
def test_check_backend(env_id: str) -> None:
    check_backend(casml.make_backend("gymnasium", id=env_id))


def test_pendulum_metadata_names_the_documented_spaces() -> None:
    with _pendulum() as backend:
        meta = backend.metadata
        assert (backend.state_dim, backend.action_dim) == (3, 1)
        assert meta.state_names == ("cos_theta", "sin_theta", "theta_dot")
        assert meta.state_units == ("", "", "rad/s")
        assert meta.action_names == ("torque",) and meta.action_units == ("N m",)
        assert meta.state_low == (-1.0, -1.0, -8.0) and meta.state_high == (1.0, 1.0, 8.0)
        assert meta.action_low == (-2.0,) and meta.action_high == (2.0,)
        assert meta.action_is_displacement is False
        assert backend.step_seconds == pytest.approx(0.05)
        assert backend.max_episode_steps == 200


def test_mujoco_metadata_and_generic_names(monkeypatch: pytest.MonkeyPatch) -> None:
    with casml.make_backend("gymnasium", id="Reacher-v5") as reacher:
        meta = reacher.metadata
        assert meta.state_dim == 10 and meta.action_names == ("torque0", "torque1")
        assert meta.state_names[-2:] == ("tip_to_target_x", "tip_to_target_y")
        assert meta.state_low == (-np.inf,) * 10 and meta.action_high == (1.0, 1.0)
        assert reacher.step_seconds == pytest.approx(0.02)
    with casml.make_backend("gymnasium", id="InvertedDoublePendulum-v5") as other:  # no table
        assert other.metadata.state_names == tuple(f"obs{i}" for i in range(9))
        assert other.metadata.action_names == ("act0",) and other.metadata.state_units == ("",) * 9
    # a table entry whose dimensions do not fit (kwargs that change the spaces) is not used
    two = SpaceNames(("a", "b"), ("", ""), ("u",), ("",))
    monkeypatch.setitem(KNOWN_SPACES, "Pendulum-v1", two)
    with _pendulum() as backend:
        assert backend.metadata.state_names == ("obs0", "obs1", "obs2")


def test_reset_is_gymnasiums_reset_and_none_continues() -> None:
    reference = gym.make("Pendulum-v1")
    with _pendulum() as backend:
        for seed in (0, 7, 2**40):
            expected, _ = reference.reset(seed=seed)
            np.testing.assert_array_equal(backend.reset(seed=seed), expected.astype(np.float64))
            obs, *_ = reference.step(np.array([0.5], dtype=np.float32))
            np.testing.assert_array_equal(backend.step([0.5]), obs.astype(np.float64))
        first = backend.reset(seed=3)
        again = backend.reset(seed=None)  # continues the generator: another start
        assert not np.array_equal(first, again)
        np.testing.assert_array_equal(backend.reset(seed=3), first)
    reference.close()


def test_actions_are_clipped_to_the_space_and_rounded_to_its_dtype() -> None:
    reference = gym.make("Pendulum-v1")
    with _pendulum() as backend:
        backend.reset(seed=0)
        reference.reset(seed=0)
        state = backend.step([5.0])
        np.testing.assert_array_equal(backend.last_action, [2.0])
        obs, *_ = reference.step(np.array([2.0], dtype=np.float32))
        np.testing.assert_array_equal(state, obs.astype(np.float64))
        np.testing.assert_array_equal(backend.clip_action([-7.0]), [-2.0])
        backend.step([0.1])  # the applied action is the float32 the environment receives
        assert backend.last_action[0] == float(np.float32(0.1)) != 0.1
        trajectory = rollout(backend, np.array([[3.0], [-3.0], [1.0]]), seed=0)
        np.testing.assert_array_equal(trajectory.actions, [[2.0], [-2.0], [1.0]])
        with pytest.raises(ValueError, match="finite"):
            backend.step([np.nan])


def test_a_truncated_episode_ends_the_trajectory() -> None:
    with _pendulum(max_episode_steps=5) as backend:
        trajectory = rollout(backend, np.full((10, 1), 1.0), seed=0)
        assert trajectory.n_steps == 5 and trajectory.states.shape == (6, 3)
        assert backend.done and backend.truncated and not backend.terminated
        with pytest.raises(RuntimeError, match="the episode has ended"):
            backend.step([0.0])
        backend.reset(seed=1)
        assert not backend.done and backend.last_reward is None
        backend.step([0.0])
        assert isinstance(backend.last_reward, float)


def test_a_terminated_episode_ends_the_trajectory_and_lengths_differ() -> None:
    # a gentle constant push topples the pole (InvertedPendulum-v5 terminates at
    # |angle| > 0.2) after 13-16 steps, depending on the random start
    with casml.make_backend("gymnasium", id="InvertedPendulum-v5") as backend:
        episodes = sample_trajectories(backend, np.full((200, 1), 0.05), 4, seed=0)
        lengths = [e.n_steps for e in episodes]
        assert max(lengths) < 200 and len(set(lengths)) > 1, lengths
        assert backend.terminated and not backend.truncated
        assert abs(episodes[-1].states[-1, 1]) > 0.2 >= np.abs(episodes[-1].states[:-1, 1]).max()
        policy = FunctionPolicy(lambda s, t, rng: np.array([0.05]), action_dim=1, n_steps=200)
        open_loop = rollout(backend, np.full((200, 1), 0.05), seed=0)
        assert rollout(backend, policy, seed=0).n_steps == open_loop.n_steps < 200  # closed loop
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 5}).fit(
        episodes
    )  # ragged episodes fit
    assert model.initial_states.shape == (4, 4)


def test_errors_name_the_parameter_and_the_spaces() -> None:
    with pytest.raises(ValueError, match=r"backend\.id: 'CartPole-v1' .*Box observ.*Discrete"):
        casml.make_backend("gymnasium", id="CartPole-v1")
    with pytest.raises(ValueError, match=r"backend\.id: .*Pendulm.*Did you mean"):
        casml.make_backend("gymnasium", id="Pendulm-v1")
    with pytest.raises(ValueError, match=r"backend\.kwargs: .*colour"):
        casml.make_backend("gymnasium", id="Pendulum-v1", kwargs={"colour": "red"})
    with pytest.raises(ValueError, match=r"backend\.max_episode_steps"):
        casml.make_backend("gymnasium", id="Pendulum-v1", max_episode_steps=0)
    with pytest.raises(ValueError, match=r"backend\.id: Field required"):
        casml.make_backend("gymnasium")


def test_without_gymnasium_the_extra_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # import gymnasium raises ImportError
    with pytest.raises(BackendUnavailable, match=r"pip install 'casml\[gym\]'"):
        casml.make_backend("gymnasium", id="Pendulum-v1")


@pytest.mark.parametrize("command", ["validate", "run", "fit"])
def test_without_gymnasium_validate_run_and_fit_name_the_extra(
    command: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Issue 19: not "a uniform policy needs the backend's action bounds", and not "valid"."""
    from casml.experiments import paper
    from casml.runs.cli import main

    monkeypatch.setitem(sys.modules, "gymnasium", None)
    monkeypatch.setattr(paper, "_SPACES", type(paper._SPACES)())  # no space cached before
    config = str(REPO / "configs" / "gym" / "pendulum.yaml")
    args = {
        "validate": ["validate", config],
        "run": ["run", config, "--out", str(tmp_path / "run"), "-q"],
        "fit": ["fit", config, "--out", str(tmp_path / "model.npz")],
    }[command]
    code = main(args)
    err = capsys.readouterr().err
    assert code != 0
    assert "pip install 'casml[gym]'" in err and "uniform policy" not in err
    if command == "validate":
        assert "backend.name" in err


@pytest.mark.slow
def test_configs_validate_without_importing_gymnasium() -> None:
    import subprocess

    code = (
        "import sys, casml; "
        "casml.load_config(sys.argv[1]); "
        "assert 'casml.backends.gymnasium_env' in sys.modules; "  # its Params, for the schema
        "assert 'gymnasium' not in sys.modules, 'the schema imported gymnasium'"
    )
    config = str(REPO / "configs" / "paper" / "fig4.yaml")
    subprocess.run([sys.executable, "-c", code, config], check=True)


# =========================================================================== episode ends
class _Ends(BaseBackend):
    """A 1-D counter whose simulator ends the episode after ``length`` steps."""

    class Params(BaseParams):
        length: int = 3

    state_dim = 1
    action_dim = 1

    def _reset_sim(self, rng: np.random.Generator) -> np.ndarray:
        self._t = 0
        return np.zeros(1)

    def _apply_action(self, action: np.ndarray) -> np.ndarray:
        self._t += 1
        self.done = self._t >= self.params.length  # type: ignore[attr-defined]
        return np.array([float(self._t)])


def test_the_episode_end_mechanism_is_general() -> None:
    backend = _Ends(length=3)
    assert backend.done is False
    open_loop = rollout(backend, np.ones((5, 1)), seed=0)
    np.testing.assert_array_equal(open_loop.states[:, 0], [0, 1, 2, 3])
    assert open_loop.n_steps == 3 and backend.done
    with pytest.raises(RuntimeError, match=r"_Ends\.step: the episode has ended"):
        backend.step([1.0])
    policy = FunctionPolicy(lambda s, t, rng: np.ones(1), action_dim=1, n_steps=5)
    assert [t.n_steps for t in sample_trajectories(backend, policy, 2, seed=0)] == [3, 3]
    assert rollout(backend, np.ones((2, 1)), seed=0).n_steps == 2  # the policy ends first
    assert backend.done is False
    with casml.make_backend("mujoco") as arm:  # the Nao arms never end an episode
        arm.reset(seed=0)
        arm.step([0.0, 0.0, 0.001])
        assert arm.done is False


# =========================================================================== the config
def test_pendulum_config_runs_end_to_end(tmp_path: Path) -> None:
    config = casml.load_config(
        REPO / "configs" / "gym" / "pendulum.yaml",
        {
            "experiment.n_instances": 2,
            "experiment.n_train": 5,
            "executor.backend": "sequential",
            "backend.max_episode_steps": 30,
            "policies.policy.n_steps": 30,
        },
    )
    result = casml.run(config, output_dir=tmp_path / "out", quiet=True)
    assert result.n_units == 2 and set(result.metrics) == {"minmax", "delta", "position"}
    assert all(np.isfinite(v["mean"]) for v in result.metrics.values())


def test_gym_configs_validate() -> None:
    for name in ("pendulum", "reacher"):
        config = casml.load_config(REPO / "configs" / "gym" / f"{name}.yaml")
        assert config.backend.name == "gymnasium"


# =========================================================================== ModelEnv
def test_model_env_passes_check_env(pendulum_model: casml.CASML) -> None:
    from gymnasium.utils.env_checker import check_env

    env = ModelEnv(pendulum_model, max_episode_steps=50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any complaint of the checker fails the test, but
        warnings.filterwarnings("ignore", message=".*recommend using a symmetric and normalized")
        check_env(env, skip_render_check=True)


def test_model_env_spaces_from_the_data(pendulum_model: casml.CASML) -> None:
    env = ModelEnv(pendulum_model)
    s_low, s_high, a_low, a_high = data_bounds(pendulum_model)
    margin = 0.1 * (s_high - s_low)
    np.testing.assert_allclose(env.observation_space.low, s_low - margin)
    np.testing.assert_allclose(env.observation_space.high, s_high + margin)
    np.testing.assert_array_equal(env.action_space.low, a_low)
    assert np.all(pendulum_model.initial_states >= s_low)
    assert -2.0 <= a_low[0] < -1.5 and 1.5 < a_high[0] <= 2.0
    with _pendulum() as backend:
        observation, action = spaces_from_metadata(backend.metadata)
    assert observation.shape == (3,) and action.high.tolist() == [2.0]
    given = ModelEnv(pendulum_model, observation_space=observation, action_space=action)
    assert given.observation_space is observation
    with pytest.raises(ValueError, match=r"observation_space must be .*shape \(3,\)"):
        ModelEnv(pendulum_model, observation_space=action)
    with pytest.raises(ValueError, match=r"fitted casml\.TransitionModel"):
        ModelEnv(casml.CASML.paper())


def test_model_env_steps_through_the_model(pendulum_model: casml.CASML) -> None:
    def reward(s, a, s2):
        return -(s2[..., 2] ** 2) - 0.001 * a[..., 0] ** 2

    env = ModelEnv(pendulum_model, reward_fn=reward, max_episode_steps=4)
    obs, info = env.reset(seed=5)
    assert info == {} and any(np.array_equal(obs, s) for s in pendulum_model.initial_states)
    generator = np.random.default_rng(0)
    generator.bit_generator.state = env.np_random.bit_generator.state
    successors = pendulum_model.successors(obs, [0.7])
    expected = successors.sample(generator)  # the draw Successors.sample makes
    obs2, r, terminated, truncated, info = env.step(np.array([0.7]))
    np.testing.assert_array_equal(obs2, expected)
    assert r == pytest.approx(reward(obs, np.array([0.7]), obs2))
    assert info == {
        "no_prediction": False,
        "out_of_bounds": False,
        "n_candidates": len(successors.probs),
    }
    obs2[:] = 99.0  # the caller's copy
    assert not np.array_equal(env.state, obs2)
    env.step(np.array([9.0]))  # clipped to the action space
    for _ in range(2):
        *_, terminated, truncated, _ = env.step(np.array([0.5]))
    assert truncated and not terminated and env.elapsed_steps == 4
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(np.array([0.5]))
    start = np.array([1.0, 0.0, 0.0])
    np.testing.assert_array_equal(env.reset(options={"state": start})[0], start)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    ends = ModelEnv(pendulum_model, termination_fn=lambda s, a, s2: True)
    ends.reset(seed=0)
    assert ends.step(np.array([0.5]))[2:4] == (True, False)


def test_model_env_seeds_reproduce_episodes(pendulum_model: casml.CASML) -> None:
    def episode(seed: int) -> np.ndarray:
        env = ModelEnv(pendulum_model, max_episode_steps=30)
        states = [env.reset(seed=seed)[0]]
        for t in range(30):
            obs, _, terminated, truncated, _ = env.step(np.array([np.sin(t / 3)]))
            states.append(obs)
            if terminated or truncated:
                break
        return np.array(states)

    np.testing.assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))


def test_no_prediction_truncates_with_the_reason() -> None:
    model = _line_model()  # every case has a positive action: a negative one has no match
    env = ModelEnv(model, action_space=WIDE_ACTIONS)
    obs, _ = env.reset(seed=0)
    obs2, reward, terminated, truncated, info = env.step(np.array([-0.1, -0.1]))
    assert (reward, terminated, truncated) == (0.0, False, True)
    assert info == {"no_prediction": True, "out_of_bounds": False, "n_candidates": 0}
    np.testing.assert_array_equal(obs2, obs)


def test_leaving_the_observation_space_truncates() -> None:
    model = _line_model()
    box = gym.spaces.Box(-1.0, 0.25, shape=(2,), dtype=np.float64)
    env = ModelEnv(model, observation_space=box)
    env.reset(seed=0)
    outcomes = [env.step(np.array([0.1, 0.1])) for _ in range(3)]
    obs, _, _, truncated, info = outcomes[-1]
    assert truncated and info["out_of_bounds"] and not outcomes[1][3]
    np.testing.assert_array_equal(obs, [0.25, 0.25])  # clipped into the space


# =========================================================================== the vector env
class _Counting:
    """A real model behind a proxy that counts its queries."""

    def __init__(self, model: casml.CASML) -> None:
        self._model = model
        self.batch_calls = 0
        self.single_calls = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._model, name)

    def successors(self, state: Any, action: Any) -> Any:
        self.single_calls += 1
        return self._model.successors(state, action)

    def successors_batch(self, states: Any, actions: Any) -> Any:
        self.batch_calls += 1
        return self._model.successors_batch(states, actions)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_sync_vector_env_for_a_deterministic_model(mode: Any) -> None:
    model = _line_model()
    n = 3
    reward = lambda s, a, s2: s2[..., 0] - s[..., 0]  # noqa: E731
    kwargs: dict[str, Any] = {"max_episode_steps": 4, "action_space": WIDE_ACTIONS}
    ours = ModelVectorEnv(model, n, reward, autoreset_mode=mode, **kwargs)
    theirs = gym.vector.SyncVectorEnv(
        [lambda: ModelEnv(model, reward, **kwargs)] * n, autoreset_mode=mode
    )
    np.testing.assert_array_equal(ours.reset(seed=0)[0], theirs.reset(seed=0)[0])
    actions = np.full((n, 2), 0.1)
    actions[1] = -0.1  # copy 1 has no prediction: truncated, then reset
    seen_no_prediction = False
    for _ in range(7):
        got, want = ours.step(actions), theirs.step(actions)
        seen_no_prediction |= bool(got[4].get("no_prediction", np.zeros(n)).any())
        for mine, other in zip(got[:4], want[:4], strict=True):
            np.testing.assert_array_equal(mine, other)
        assert got[4].keys() == want[4].keys()
        for key in got[4]:
            if key == "final_obs":
                for a, b in zip(got[4][key], want[4][key], strict=True):
                    assert (a is None and b is None) or np.array_equal(a, b)
            elif key == "final_info":
                assert got[4][key].keys() == want[4][key].keys()
                for k in got[4][key]:
                    np.testing.assert_array_equal(got[4][key][k], want[4][key][k])
            else:
                np.testing.assert_array_equal(got[4][key], want[4][key], err_msg=key)
    assert ours.metadata["autoreset_mode"] is mode
    assert seen_no_prediction or mode is AutoresetMode.SAME_STEP  # (there in final_info)


def test_vector_env_draws_from_the_same_distribution() -> None:
    model = _forked_model()
    start = np.zeros(2)
    probs = model.successors(start, [1.0, 1.0]).probs
    n = 6000
    venv = ModelVectorEnv(model, n)
    venv.reset(seed=0)
    venv.states[:] = start
    vector = venv.step(np.ones((n, 2)))[0]
    env = ModelEnv(model)
    single = []
    env.reset(seed=1)
    for _ in range(n):
        env.reset(options={"state": start})
        single.append(env.step(np.ones(2))[0])
    targets = model.successors(start, [1.0, 1.0]).states
    for draws in (vector, np.array(single)):
        freq = [(np.abs(draws - t).sum(axis=1) == 0).mean() for t in targets]
        np.testing.assert_allclose(freq, probs, atol=0.02)  # ~3.5 standard errors


def test_vector_env_starts_are_uniform_over_the_initial_states(
    pendulum_model: casml.CASML,
) -> None:
    n = 6000
    starts = ModelVectorEnv(pendulum_model, n).reset(seed=2)[0]
    initial = pendulum_model.initial_states
    counts = [(starts == s).all(axis=1).mean() for s in initial]
    assert sum(counts) == 1.0
    np.testing.assert_allclose(counts, 1 / len(initial), atol=0.01)  # ~3.5 standard errors


def test_vector_env_makes_one_batch_query_per_step(pendulum_model: casml.CASML) -> None:
    counting = _Counting(pendulum_model)
    n = 64
    venv = ModelVectorEnv(counting, n, max_episode_steps=5)  # type: ignore[arg-type]
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (n, 3) and obs in venv.observation_space
    rng = np.random.default_rng(0)
    queried = 0  # steps where some copy stepped (every 6th resets all five-step episodes)
    for _ in range(12):
        obs, rewards, _, truncations, infos = venv.step(rng.uniform(-2, 2, (n, 1)))
        assert obs.shape == (n, 3) and rewards.shape == (n,) and truncations.dtype == bool
        queried += bool(infos.get("_n_candidates", np.zeros(1)).any())
    assert queried >= 10 and (counting.batch_calls, counting.single_calls) == (queried, 0)
    a, b = ModelVectorEnv(pendulum_model, 8), ModelVectorEnv(pendulum_model, 8)
    np.testing.assert_array_equal(a.reset(seed=3)[0], b.reset(seed=3)[0])
    actions = np.full((8, 1), 0.5)
    np.testing.assert_array_equal(a.step(actions)[0], b.step(actions)[0])


def test_vector_env_disabled_autoreset_and_errors() -> None:
    model = _line_model()
    venv = ModelVectorEnv(model, 2, max_episode_steps=2, autoreset_mode="Disabled")
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 2)))
    venv.reset(seed=0)
    venv.step(np.full((2, 2), 0.1))
    *_, truncations, _ = venv.step(np.full((2, 2), 0.1))
    assert truncations.all()
    with pytest.raises(RuntimeError, match=r"copies \[0, 1\] ended .*reset_mask"):
        venv.step(np.full((2, 2), 0.1))
    obs, _ = venv.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs[0], [0.0, 0.0])
    np.testing.assert_allclose(obs[1], [0.2, 0.2])
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"copies \[1\]"):
        venv.step(np.array([[0.1, 0.1], [np.nan, 0.1]]))
    with pytest.raises(ValueError, match="num_envs"):
        ModelVectorEnv(model, 0)


# =========================================================================== examples
def test_the_examples_run() -> None:
    import doctest

    import casml.backends.gymnasium_env as backend_module
    import casml.envs as envs_module

    assert casml.envs is envs_module and casml.envs.ModelEnv is ModelEnv  # lazy attribute
    for module in (backend_module, envs_module):
        result = doctest.testmod(module, raise_on_error=False)
        assert result.attempted > 0 and result.failed == 0, module.__name__
