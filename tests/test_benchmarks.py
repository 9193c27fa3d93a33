"""The benchmark kind, the MuJoCo oracle of Gymnasium environments, the benchmark configs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

import casml

pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = sorted((ROOT / "configs" / "benchmarks").glob("*.yaml"))
MUJOCO_ENVS = ["InvertedPendulum-v5", "Reacher-v5"]


def _actions(backend, n, seed):
    meta = backend.metadata
    rng = np.random.default_rng(seed)
    return rng.uniform(meta.action_low, meta.action_high, size=(n, meta.action_dim))


# -- the MuJoCo oracle ------------------------------------------------------------------
@pytest.mark.parametrize("env_id", MUJOCO_ENVS)
def test_restore_then_step_is_bit_identical(env_id):
    from casml.planning import make_oracle
    from casml.planning.oracle import MujocoStateOracle

    with casml.make_backend("gymnasium", id=env_id) as backend:
        backend.reset(seed=3)
        for a in _actions(backend, 4, 0) * 0.1:  # a few steps in, off the reset state
            state = backend.step(a)
        oracle = make_oracle(backend)
        assert isinstance(oracle, MujocoStateOracle)
        oracle.sync(backend)
        actions = _actions(backend, 6, 1)[None] * 0.1
        rolled, ok = oracle.unroll(state, actions, np.random.default_rng(0), "mean")
        rolled_again, _ = oracle.unroll(state, actions, np.random.default_rng(0), "mean")
        stepped = [backend.step(a) for a in actions[0]]
        oracle.close()
    assert ok.all() and rolled.shape == (1, 7, len(state))
    np.testing.assert_array_equal(rolled[0, 0], state)
    np.testing.assert_array_equal(rolled[0, 1:], np.array(stepped))  # to the bit
    np.testing.assert_array_equal(rolled_again, rolled)  # a restore undoes the last unroll


def test_oracle_sequence_ends_where_the_pole_falls():
    from casml.planning import make_oracle

    with casml.make_backend("gymnasium", id="InvertedPendulum-v5") as backend:
        state = backend.reset(seed=0)
        oracle = make_oracle(backend)
        oracle.sync(backend)
        push = np.full((1, 40, 1), 3.0)  # full force one way: the pole falls
        rolled, _ = oracle.unroll(state, push, np.random.default_rng(0), "mean")
        oracle.close()
    fallen = np.flatnonzero(np.abs(rolled[0, 1:, 1]) > 0.2)
    assert 0 < fallen[0] < 39
    np.testing.assert_array_equal(rolled[0, fallen[0] + 2 :], rolled[0, fallen[0] + 1 : -1])


def test_oracle_needs_a_sync_first():
    from casml.planning.oracle import MujocoStateOracle

    with casml.make_backend("gymnasium", id="Reacher-v5") as backend:
        state = backend.reset(seed=0)
        oracle = MujocoStateOracle(backend)
        with pytest.raises(RuntimeError, match=r"sync\(backend\) must come before unroll"):
            oracle.unroll(state, np.zeros((1, 2, 2)), np.random.default_rng(0), "mean")
        oracle.close()


def test_classic_control_is_no_mujoco_env():
    from casml.planning.mujoco_snapshot import is_mujoco_env
    from casml.planning.oracle import MujocoStateOracle

    with casml.make_backend("gymnasium", id="MountainCarContinuous-v0") as backend:
        assert not is_mujoco_env(backend.env)
        with pytest.raises(ValueError, match="no MuJoCo environment"):
            MujocoStateOracle(backend)


# -- the rewards in numpy ------------------------------------------------------------------
@pytest.mark.parametrize("env_id", MUJOCO_ENVS)
def test_numpy_rewards_are_the_environments(env_id):
    from casml.planning.tasks import GYM_REWARDS

    numpy_reward = GYM_REWARDS[env_id]
    with casml.make_backend("gymnasium", id=env_id) as backend:
        state = backend.reset(seed=1)
        for a in _actions(backend, 60, 2):
            nxt = backend.step(a)
            applied = backend.last_action[None]
            reward = numpy_reward.reward(state[None], applied, nxt[None])[0]
            assert reward == pytest.approx(backend.last_reward, abs=1e-6)
            assert bool(numpy_reward.terminated(nxt[None])[0]) == backend.terminated
            if backend.done:
                break
            state = nxt


# -- the kind ------------------------------------------------------------------------------
def _tiny(path: Path, tmp_path: Path) -> dict:
    """A benchmark config shrunk to seconds: one seed, one short planned episode."""
    config = yaml.safe_load(path.read_text(encoding="utf-8"))
    exp = config["experiment"]
    exp.update(n_seeds=1, episodes=1, explore_episodes=2, record_plans=0)
    exp["task"]["max_steps"] = 6
    for entry in exp["planners"]:
        planner = entry["planner"]
        if "horizon" in planner:
            planner.update(horizon=3, n_candidates=8, iterations=1, n_elites=2)
    for model in exp["models"]:
        if model.get("name") == "mlp_ensemble":
            model.update(max_iter=20, hidden_layer_sizes=[8])
        if model.get("name") == "gp":
            model.update(max_train=20)
    config.update(
        executor={"backend": "sequential"},
        logging={"rerun": {"enabled": False}, "progress": False},
        figure_formats=["png"],
        output=str(tmp_path / "run"),
    )
    return config


@pytest.mark.slow
@pytest.mark.parametrize("path", BENCHMARKS, ids=[p.stem for p in BENCHMARKS])
def test_every_benchmark_config_runs_end_to_end(path, tmp_path):
    config = _tiny(path, tmp_path)
    casml.run(config, quiet=True)
    out = tmp_path / "run"
    results = json.loads((out / "results.json").read_text())
    exp = config["experiment"]
    labels = exp["labels"]
    groups = set(results["groups"])
    assert groups == {f"cem/{label}" for label in labels} | {"cem/oracle", "random"}
    for summary in results["groups"].values():
        metrics = summary["metrics"]
        assert {"final_return", "threshold_reached", "env_steps", "plan_ms"} <= set(metrics)
    assert results["groups"]["cem/oracle"]["metrics"]["env_steps"]["mean"] <= 6
    table = (out / "benchmark_table.md").read_text()
    assert all(f"`cem/{label}`" in table for label in labels)
    assert (out / "figures" / "benchmark_curve.png").exists()


def test_models_plan_the_same_episodes(tmp_path):
    from casml.experiments.benchmark import Benchmark
    from casml.experiments.planning import load_planning_unit
    from casml.registry import builtin_registry
    from casml.schemas.loading import validate_config

    config = _tiny(ROOT / "configs" / "benchmarks" / "pendulum.yaml", tmp_path)
    exp = config["experiment"]
    keep = [exp["labels"].index(label) for label in ("casml_plus", "knn_gaussian")]
    exp["models"] = [exp["models"][i] for i in keep]
    exp["labels"] = [exp["labels"][i] for i in keep]
    resolved = validate_config(config).model_dump(mode="json")
    kind, registry = Benchmark(), builtin_registry()
    units = {u.id: u for u in kind.plan(resolved, registry)}
    plus, knn = "cem/casml_plus/s00", "cem/knn_gaussian/s00"
    assert list(units) == [plus, knn, "cem/oracle/s00", "random/s00"]
    assert units[knn].sections["model"]["name"] == "knn_gaussian"
    runs = {u: load_planning_unit(kind.run_unit(units[u], registry).arrays) for u in units}
    first = {u: [s[0] for s in d["states"]] for u, d in runs.items()}
    np.testing.assert_array_equal(first[plus], first[knn])
    np.testing.assert_array_equal(first[plus][-1], first["cem/oracle/s00"][-1])
    np.testing.assert_array_equal(
        runs[plus]["actions"][0], runs[knn]["actions"][0]
    )  # same exploration


def test_benchmark_metrics():
    from casml.experiments.benchmark_results import benchmark_metrics

    episodes = [
        {"episode": 0, "return": -900.0, "steps": 200},
        {"episode": 1, "return": -300.0, "steps": 200},
        {"episode": 2, "return": -150.0, "steps": 200},
        {"episode": 3, "return": -100.0, "steps": 150},
    ]
    exp = {"threshold": -200.0, "final_episodes": 2, "after_episode": 2}
    assert benchmark_metrics(episodes, exp) == {
        "env_steps": 750.0,
        "threshold_reached": 1.0,
        "steps_to_threshold": 600.0,
        "final_return": -125.0,
        "return_after": -125.0,
    }
    never = benchmark_metrics(episodes, {**exp, "threshold": 0.0, "after_episode": 9})
    assert never["threshold_reached"] == 0.0
    assert "steps_to_threshold" not in never and "return_after" not in never


def _model(config: dict, label: str) -> dict:
    exp = config["experiment"]
    return exp["models"][exp["labels"].index(label)]


@pytest.mark.parametrize(
    ("change", "path", "message"),
    [
        (lambda c: c.update(model={"name": "gp"}), "model", "takes its models from"),
        (
            lambda c: _model(c, "knn_gaussian").update(name="knn_gauss"),
            "experiment.models.2.name",
            "did you mean 'knn_gaussian'?",
        ),
        (
            lambda c: _model(c, "knn_gaussian").update(k=0),
            "experiment.models.2.k",
            "greater than or equal to 1",
        ),
        (lambda c: c["experiment"]["labels"].pop(), "experiment.labels", "one label per model"),
        (
            lambda c: c["experiment"]["labels"].__setitem__(0, "oracle"),
            "experiment.labels",
            "not be 'oracle'",
        ),
        (lambda c: c["experiment"].pop("threshold"), "experiment.threshold", "required"),
    ],
)
def test_benchmark_config_errors_name_the_field(tmp_path, change, path, message):
    from casml.schemas.loading import validate_config

    config = _tiny(ROOT / "configs" / "benchmarks" / "pendulum.yaml", tmp_path)
    change(config)
    with pytest.raises(casml.ConfigError) as info:
        validate_config(config)
    problems = [(issue.path, issue.message) for issue in info.value.errors]
    assert any(p == path and message in m for p, m in problems), problems
