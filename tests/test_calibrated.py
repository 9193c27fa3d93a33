"""A calibrated CASML (issue 17): local_regression reuse, Gaussian-mixture successors,
their scores, the radius retrieval's k-nearest fallback and the keep-all retention."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

import casml
from casml.learner.successors import SuccessorsBatch
from casml.metrics import coverage_batch, energy_score_batch

PLUS = {
    "retrieval": {"name": "knn", "k": 12, "state_scale": "standardize"},
    "reuse": {"name": "local_regression"},
    "retention": {"name": "all"},
    "scoring": "uniform",
}


def noisy_linear(
    n_episodes: int, seed: int, noise: float = 0.01, n_steps: int = 2
) -> list[casml.Trajectory]:
    """s' = s + 0.1 B a + 0.05 sin(s) + N(0, noise²): smooth dynamics with a known noise.

    Short episodes from uniform starts, so that training and held-out states
    share one distribution (leave-one-out residuals of long episodes, whose
    neighbours are their own previous and next steps, are optimistic: with
    40-step episodes the coverage measured 0.71, see docs/comparison.md).
    """
    rng = np.random.default_rng(seed)
    b = np.array([[1.0, 0.0], [0.5, 1.0], [0.0, -1.0]])
    episodes = []
    for _ in range(n_episodes):
        s = [rng.uniform(-1, 1, 3)]
        actions = rng.uniform(-1, 1, (n_steps, 2))
        for a in actions:
            step = 0.1 * b @ a + 0.05 * np.sin(s[-1]) + rng.normal(0, noise, 3)
            s.append(s[-1] + step)
        episodes.append(casml.Trajectory(np.array(s), actions))
    return episodes


def transitions(episodes: list[casml.Trajectory]) -> tuple[np.ndarray, ...]:
    return casml.metrics.heldout_transitions(episodes)


@pytest.fixture(scope="module")
def fitted() -> tuple[casml.CASML, list[casml.Trajectory]]:
    model = casml.CASML(**PLUS).fit(noisy_linear(400, seed=0))
    return model, noisy_linear(100, seed=1)


def test_local_regression_recovers_linear_dynamics_exactly() -> None:
    rng = np.random.default_rng(0)
    states, actions = rng.uniform(-1, 1, (300, 2)), rng.uniform(-1, 1, (300, 1))
    episodes = [
        casml.Trajectory(np.stack([s, s + 0.3 * a[0] - 0.2 * s]), a[None])
        for s, a in zip(states, actions, strict=True)
    ]
    model = casml.CASML(
        **{**PLUS, "reuse": {"name": "local_regression", "width": "none", "ridge": 0.0}}
    )
    model.fit(episodes)
    query, action = np.array([0.2, -0.4]), np.array([0.5])
    succ = model.successors(query, action)
    assert succ.scales is None
    np.testing.assert_allclose(
        succ.states, np.tile(query + 0.3 * 0.5 - 0.2 * query, (12, 1)), atol=1e-9
    )


def test_a_local_quadratic_recovers_quadratic_dynamics_exactly() -> None:
    rng = np.random.default_rng(1)
    states, actions = rng.uniform(-1, 1, (400, 2)), rng.uniform(-1, 1, (400, 1))

    def step(s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return s + 0.3 * a[0] - 0.2 * s**2 + 0.1 * s[::-1] * a[0]

    episodes = [
        casml.Trajectory(np.stack([s, step(s, a)]), a[None])
        for s, a in zip(states, actions, strict=True)
    ]
    reuse = {"name": "local_regression", "width": "none", "ridge": 0.0, "degree": 2}
    model = casml.CASML(**{**PLUS, "reuse": reuse}).fit(episodes)
    query, action = np.array([0.3, -0.5]), np.array([0.4])
    np.testing.assert_allclose(
        model.successors(query, action).states, np.tile(step(query, action), (12, 1)), atol=1e-9
    )
    auto = casml.CASML(**{**PLUS, "reuse": {"name": "local_regression", "width": "none"}})
    auto.fit(episodes).successors(query, action)
    assert auto.reuse_.selected_["degree"] == 2 and auto.reuse_.selected_["ridge"] == 1e-5


def test_long_episodes_leave_their_own_steps_out_of_the_width() -> None:
    # 40-step random walks: a case's nearest cases are its own episode's previous and next
    # steps, so leave-one-out residuals would be optimistic (coverage 0.71 measured so);
    # the episodes recovered from the data are left out instead
    model = casml.CASML(**PLUS).fit(noisy_linear(60, seed=0, n_steps=40))
    s, a, s_next = transitions(noisy_linear(30, seed=1, n_steps=40))
    assert 0.85 <= coverage_batch(model.successors_batch(s, a), s_next, 0.9).mean <= 0.95


def test_a_negative_ridge_is_refused_by_name() -> None:
    from casml.plugins.strategies.local_regression import LocalRegressionReuse

    with pytest.raises(casml.ConfigError, match=r"reuse\.ridge"):
        LocalRegressionReuse(ridge=-1.0)
    assert LocalRegressionReuse(ridge="auto").ridge == "auto"


def test_the_mixture_is_calibrated_and_beats_point_candidates(fitted) -> None:
    model, test = fitted
    s, a, s_next = transitions(test)
    batch = model.successors_batch(s, a)
    assert batch.scales is not None and batch.scales.shape == (len(batch.states), 3, 3)
    assert model.reuse_.selected_["width_scale"] > 0
    inside = coverage_batch(batch, s_next, 0.9).mean
    assert 0.85 <= inside <= 0.95
    points = SuccessorsBatch(
        batch.states, batch.probs, batch.log_likelihoods, batch.cases, batch.offsets
    )
    assert energy_score_batch(batch, s_next).mean < energy_score_batch(points, s_next).mean


def test_a_batch_query_equals_its_single_queries(fitted) -> None:
    model, test = fitted
    s, a, _ = transitions(test)
    batch = model.successors_batch(s[:25], a[:25])
    for q in range(25):
        one = model.successors(s[q], a[q])
        assert np.array_equal(one.states, batch[q].states)
        assert np.array_equal(one.scales, batch[q].scales)
        assert np.array_equal(one.probs, batch[q].probs)


def test_sampling_a_mixture_is_seeded_and_spreads(fitted) -> None:
    model, test = fitted
    s, a, _ = transitions(test)
    batch = model.successors_batch(s[:3], a[:3])
    first = batch.sample(np.random.default_rng(5))
    assert np.array_equal(first, batch.sample(np.random.default_rng(5)))
    assert not np.array_equal(first, batch.sample(np.random.default_rng(6)))
    candidates = batch[0].states
    draws = np.array([batch[0].sample(np.random.default_rng(i)) for i in range(200)])
    assert not any((draws == c).all(axis=1).any() for c in candidates)  # kernels, not atoms
    actions = np.tile(test[0].actions, (5, 1))  # 10 steps
    path = casml.approximate(model, actions, np.random.default_rng(0))
    assert path.states.shape == (11, 3) and np.isfinite(path.states).all()


def test_mixture_energy_score_matches_the_closed_form_crps() -> None:
    # one 1-D Gaussian per query: ES is the CRPS, σ (z (2Φ(z) − 1) + 2φ(z) − 1/√π)
    n, sigma = 4000, 0.5
    y = np.linspace(-1.0, 1.0, n)[:, None]
    batch = SuccessorsBatch(
        np.zeros((n, 1)),
        np.ones(n),
        np.zeros(n),
        np.zeros(n, dtype=np.intp),
        np.arange(n + 1),
        np.full((n, 1, 1), sigma),
    )
    z = y[:, 0] / sigma
    crps = sigma * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z) - 1 / math.sqrt(math.pi))
    score = energy_score_batch(batch, y)
    assert score.mean == pytest.approx(crps.mean(), rel=0.01)
    assert np.array_equal(score.values, energy_score_batch(batch, y).values)  # fixed seed


def test_mixture_coverage_uses_the_exact_quantiles() -> None:
    q95 = norm.ppf(0.95)
    y = np.array([[q95 - 1e-6], [q95 + 1e-6], [-q95 + 1e-6], [-q95 - 1e-6]])
    batch = SuccessorsBatch(
        np.zeros((4, 1)),
        np.ones(4),
        np.zeros(4),
        np.zeros(4, dtype=np.intp),
        np.arange(5),
        np.ones((4, 1, 1)),
    )
    assert coverage_batch(batch, y, 0.9).values[:, 0].tolist() == [1.0, 0.0, 1.0, 0.0]


def test_radius_fallback_answers_empty_queries_and_says_so() -> None:
    episodes = noisy_linear(3, seed=2, n_steps=40)
    base = {"name": "radius", "radius": 0.05}
    reuse = {"name": "local_linear", "adaptation": "none"}  # reuses every retrieved case
    strict = casml.CASML.paper(retrieval=base, reuse=reuse).fit(episodes)
    loose = casml.CASML.paper(retrieval={**base, "fallback_k": 3}, reuse=reuse).fit(episodes)
    far, near = np.full(3, 5.0), episodes[0].states[5]
    assert strict.successors(far, np.zeros(2)).empty
    assert not strict.successors(far, np.zeros(2)).fallback
    answer = loose.successors(far, np.ones(2))
    assert answer.fallback and 0 < len(answer) <= 3
    assert not loose.successors(near, episodes[0].actions[5]).fallback
    batch = loose.successors_batch(
        np.stack([far, near]), np.stack([np.ones(2), episodes[0].actions[5]])
    )
    assert batch.fallbacks.tolist() == [True, False]
    assert np.array_equal(batch[0].states, answer.states)
    assert strict.successors_batch(far[None], np.ones((1, 2))).fallbacks is None
    assert "fallback_k" not in strict.get_config()["retrieval"]


def test_keep_all_retention_keeps_every_experience() -> None:
    episodes = noisy_linear(2, seed=3)
    model = casml.CASML.paper(retention="all").fit(episodes)
    assert len(model.case_base) == sum(t.n_steps for t in episodes)


def test_a_saved_calibrated_model_predicts_the_same(fitted, tmp_path) -> None:
    model, test = fitted
    s, a, _ = transitions(test)
    loaded = casml.load_model(model.save(tmp_path / "plus.npz"))
    mine, theirs = model.successors_batch(s, a), loaded.successors_batch(s, a)
    assert np.array_equal(mine.states, theirs.states)
    assert np.array_equal(mine.scales, theirs.scales)
    assert loaded.reuse_.selected_ == model.reuse_.selected_


def test_fit_and_inspect_warn_when_the_model_predicts_little_of_its_data(tmp_path, capsys) -> None:
    from casml import datasets
    from casml.learner.diagnostics import self_prediction
    from casml.runs.cli import main

    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(10):  # states of a few units: the paper's 1 mm radius finds nothing
        states = [rng.uniform(-3, 3, 4)]
        actions = rng.uniform(-1, 1, (30, 2))
        for a in actions:
            states.append(states[-1] + 0.1 * np.r_[a, a] + 0.01 * rng.standard_normal(4))
        episodes.append(casml.Trajectory(np.array(states), actions))
    data = datasets.save(tmp_path / "robot.npz", episodes)
    paper = tmp_path / "paper.yaml"
    paper.write_text("model: {preset: paper}\n")
    assert (
        main(["fit", str(data), "--config", str(paper), "--out", str(tmp_path / "paper.npz")]) == 0
    )
    err = capsys.readouterr().err
    assert "predicts only 0.0% of its own cases" in err
    assert "model.retrieval.radius (now 0.001" in err and "model.reuse.rho (now 0.97)" in err
    assert main(["inspect", str(tmp_path / "paper.npz")]) == 0
    assert "predicts only 0.0%" in capsys.readouterr().err
    model_file = tmp_path / "default.npz"  # no --config: the default model, no tuning
    assert main(["fit", str(data), "--out", str(model_file)]) == 0
    assert "warning" not in capsys.readouterr().err
    assert self_prediction(casml.load_model(model_file)) == 1.0


@pytest.mark.slow
def test_the_own_robot_page_runs_as_written() -> None:
    """docs/own-robot.md, "Any robot, no tuning": the Hopper-v5 block runs and predicts."""
    pytest.importorskip("gymnasium")
    pytest.importorskip("mujoco")
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "own-robot.md").read_text(encoding="utf-8")
    start = text.index("## Any robot, no tuning")
    page = text[start : text.index("\n## ", start + 1)]
    code = page.split("```python\n")[1].split("```")[0]
    namespace: dict = {}
    exec(compile(code, "docs/own-robot.md", "exec"), namespace)
    assert namespace["predicted"] == 1.0
    assert namespace["rmse"] < 0.2
