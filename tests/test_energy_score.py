"""The energy score and coverage of successor distributions (casml.metrics, issue 11 part 1).

Hand-computed values on two and three candidates, an independent Monte-Carlo
estimate, the one-dimensional identity with the CRPS, the bias of the exact
score of ``K`` draws and the unbiased ``fair`` form, the batch forms against
the single ones, and the precise rule of the central region.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

import casml
from casml import metrics
from casml.metrics.scores import (
    BatchScore,
    coverage,
    coverage_batch,
    energy_score,
    energy_score_batch,
    heldout_scores,
)
from casml.testing.data import toy_trajectories


def _batch(groups: list[tuple[list, list]], d: int) -> casml.SuccessorsBatch:
    """A SuccessorsBatch of ``(candidates, probs)`` pairs (empty pairs: failed queries)."""
    states = [np.asarray(c, dtype=float).reshape(-1, d) for c, _ in groups]
    probs = [np.asarray(p, dtype=float) for _, p in groups]
    counts = [len(p) for p in probs]
    n = sum(counts)
    return casml.SuccessorsBatch(
        states=np.concatenate(states) if n else np.empty((0, d)),
        probs=np.concatenate(probs) if n else np.empty(0),
        log_likelihoods=np.zeros(n),
        cases=np.full(n, -1, dtype=np.intp),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.intp),
    )


# ----------------------------------------------------------------- energy score: by hand


def test_two_candidates_by_hand():
    # E|X - 0| = ½·0 + ½·2 = 1;  E|X - X'| = 2·(½·½·2) = 1;  ES = 1 - ½ = 0.5
    assert energy_score([[0.0], [2.0]], [0.5, 0.5], [0.0]) == pytest.approx(0.5, abs=1e-15)
    # at the midpoint: E|X - 1| = 1, so ES = 1 - 0.5 = 0.5 as well; at 3: 2 - 0.5
    assert energy_score([[0.0], [2.0]], [0.5, 0.5], [1.0]) == pytest.approx(0.5, abs=1e-15)
    assert energy_score([[0.0], [2.0]], [0.5, 0.5], [3.0]) == pytest.approx(1.5, abs=1e-15)


def test_three_weighted_candidates_in_two_dimensions_by_hand():
    cands = [[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]
    probs = [0.5, 0.25, 0.25]
    # E‖X - y‖ = .25·3 + .25·4 = 1.75
    # E‖X - X'‖ = 2 (.5·.25·3 + .5·.25·4 + .25·.25·5) = 2.375
    assert energy_score(cands, probs, [0.0, 0.0]) == pytest.approx(1.75 - 2.375 / 2, abs=1e-14)
    # y = (3, 4): distances 5, 4, 3
    first = 0.5 * 5 + 0.25 * 4 + 0.25 * 3
    assert energy_score(cands, probs, [3.0, 4.0]) == pytest.approx(first - 2.375 / 2, abs=1e-14)


def test_weights_are_normalised_and_zero_weights_ignored():
    a = energy_score([[0.0], [2.0], [50.0]], [1.0, 1.0, 0.0], [0.0])
    assert a == pytest.approx(0.5, abs=1e-15)


def test_a_point_mass_scores_its_distance_and_zero_at_the_truth():
    assert energy_score([[1.0, 2.0, 2.0]], [1.0], [0.0, 0.0, 0.0]) == pytest.approx(3.0)
    assert energy_score([[1.0, 2.0]], [1.0], [1.0, 2.0]) == 0.0
    assert energy_score([[1.0, 2.0]], [1.0], [4.0, 6.0], fair=True) == pytest.approx(5.0)


def test_fair_form_by_hand():
    # equal weights: the pairwise mean over i != j is |0 - 2| = 2, so ES = 1 - ½·2 = 0
    assert energy_score([[0.0], [2.0]], [0.5, 0.5], [0.0], fair=True) == pytest.approx(0.0)
    # three equal candidates 0, 1, 3 at y = 1: E|X - y| = (1 + 0 + 2)/3 = 1;
    # pairs i != j: (1 + 3 + 2)·2 / 6 = 2  ->  ES = 1 - 1 = 0 (exact form: 1 - (12/9)/2)
    cands = [[0.0], [1.0], [3.0]]
    assert energy_score(cands, [1 / 3] * 3, [1.0], fair=True) == pytest.approx(0.0, abs=1e-14)
    assert energy_score(cands, [1 / 3] * 3, [1.0]) == pytest.approx(1 - 6 / 9, abs=1e-14)


def test_one_dimension_is_the_crps():
    """ES in 1-D equals ∫ (F(x) − 1{x ≥ y})² dx, integrated numerically."""
    rng = np.random.default_rng(5)
    values = rng.normal(size=6)
    probs = rng.dirichlet(np.ones(6))
    y = 0.3
    grid = np.linspace(-8, 8, 400_001)
    cdf = (probs[None, :] * (values[None, :] <= grid[:, None])).sum(axis=1)
    integrand = (cdf - (grid >= y)) ** 2
    crps = float(np.sum((integrand[1:] + integrand[:-1]) / 2 * np.diff(grid)))
    assert energy_score(values[:, None], probs, [y]) == pytest.approx(crps, abs=1e-4)


# ----------------------------------------------------------------- energy score: Monte Carlo


def test_matches_an_independent_monte_carlo_estimate():
    """Sample X, X' from the discrete distribution; estimate both expectations from samples."""
    rng = np.random.default_rng(11)
    cands = rng.normal(scale=[1.0, 2.0, 0.5], size=(5, 3))
    probs = rng.dirichlet(np.ones(5))
    y = np.array([0.5, -1.0, 0.2])
    n = 400_000
    x = cands[rng.choice(5, size=n, p=probs)]
    x2 = cands[rng.choice(5, size=n, p=probs)]
    terms = np.linalg.norm(x - y, axis=1) - 0.5 * np.linalg.norm(x - x2, axis=1)
    estimate, stderr = terms.mean(), terms.std() / math.sqrt(n)
    exact = energy_score(cands, probs, y)
    assert abs(exact - estimate) < 5 * stderr, (exact, estimate, stderr)
    assert stderr < 0.01  # the check is sharp enough to mean something


def test_fair_score_of_draws_is_unbiased_for_the_gaussian_crps():
    """K draws of N(mu, sigma²): the fair score averages to the closed-form Gaussian CRPS; the
    exact score of the draws overshoots by E|X − X'| / (2K) = sigma / (K √π)."""
    rng = np.random.default_rng(3)
    mu, sigma, y, k, reps = 0.2, 1.5, 1.0, 8, 20_000
    z = (y - mu) / sigma
    crps = sigma * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z) - 1 / math.sqrt(math.pi))
    draws = rng.normal(mu, sigma, size=(reps, k))
    batch = _batch([(d[:, None], np.full(k, 1 / k)) for d in draws], 1)
    observed = np.full((reps, 1), y)
    fair = energy_score_batch(batch, observed, fair=True)
    exact = energy_score_batch(batch, observed)
    se = fair.values.std() / math.sqrt(reps)
    assert abs(fair.mean - crps) < 5 * se
    bias = sigma / (k * math.sqrt(math.pi))
    assert abs(exact.mean - crps - bias) < 5 * se
    assert bias > 10 * se  # the bias is measured, not lost in noise


def test_the_true_distribution_minimises_the_expected_score():
    """Propriety, exactly: E_{Y~P} ES(P, Y) < E_{Y~P} ES(Q, Y) for Q shifted, narrowed, widened."""
    rng = np.random.default_rng(8)
    cands = rng.normal(size=(6, 2))
    probs = rng.dirichlet(np.ones(6))

    def expected(q_cands, q_probs):
        return sum(p * energy_score(q_cands, q_probs, y) for y, p in zip(cands, probs, strict=True))

    best = expected(cands, probs)
    centre = probs @ cands
    for other in (cands + 0.3, centre + 0.5 * (cands - centre), centre + 2.0 * (cands - centre)):
        assert expected(other, probs) > best
    assert expected(cands, np.full(6, 1 / 6)) > best


# ----------------------------------------------------------------- energy score: batches


def test_batch_equals_the_single_scores_and_marks_failures():
    rng = np.random.default_rng(2)
    groups, observed = [], []
    for m in (3, 0, 1, 7, 0, 12):
        groups.append((rng.normal(size=(m, 3)), rng.dirichlet(np.ones(m)) if m else []))
        observed.append(rng.normal(size=3))
    batch = _batch(groups, 3)
    for fair in (False, True):
        result = energy_score_batch(batch, np.array(observed), fair=fair)
        assert isinstance(result, BatchScore)
        assert result.values.shape == (6,) and result.n_failed == 2
        assert np.isnan(result.values[[1, 4]]).all()
        singles = [
            energy_score(c, p, y, fair=fair)
            for (c, p), y in zip(groups, observed, strict=True)
            if len(p)
        ]
        np.testing.assert_allclose(result.values[[0, 2, 3, 5]], singles, rtol=1e-13)
        assert result.mean == pytest.approx(np.mean(singles), rel=1e-13)
        assert result.per_dimension is None


def test_batch_accepts_a_models_successors():
    episodes = toy_trajectories()
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 5}).fit(episodes[:3])
    held = episodes[3]
    batch = model.successors_batch(held.states[:-1], held.actions)
    result = energy_score_batch(batch, held.states[1:])
    for q in (0, 7, 20):
        succ = batch[q]
        assert result.values[q] == pytest.approx(
            energy_score(succ.states, succ.probs, held.states[q + 1]), rel=1e-12
        )


def test_large_candidate_sets_are_scored_in_blocks(monkeypatch):
    """A query too large for one temporary is scored by blocks of rows, with the same value."""
    rng = np.random.default_rng(4)
    cands, probs, y = rng.normal(size=(40, 3)), rng.dirichlet(np.ones(40)), rng.normal(size=3)
    direct = (
        probs @ np.linalg.norm(cands - y, axis=1)
        - 0.5 * probs @ np.linalg.norm(cands[:, None] - cands[None], axis=2) @ probs
    )
    monkeypatch.setattr(metrics.scores, "_PAIR_BUDGET", 500)  # 40 · 40 · 3 = 4800 elements > 500
    small = _batch([(cands[:3], probs[:3]), (cands, probs), (cands[:2], probs[:2])], 3)
    result = energy_score_batch(small, np.stack([y, y, y]))
    assert result.values[1] == pytest.approx(direct, rel=1e-12)
    assert result.values[0] == pytest.approx(energy_score(cands[:3], probs[:3], y), rel=1e-12)


def test_an_empty_batch_and_an_all_failed_batch():
    empty = energy_score_batch(_batch([], 2), np.empty((0, 2)))
    assert empty.values.shape == (0,) and empty.n_failed == 0 and math.isnan(empty.mean)
    failed = energy_score_batch(_batch([([], []), ([], [])], 2), np.zeros((2, 2)))
    assert failed.n_failed == 2 and math.isnan(failed.mean)


# ----------------------------------------------------------------- coverage


def test_central_region_by_hand():
    values = [[1.0], [2.0], [3.0], [4.0]]
    probs = [0.04, 0.5, 0.42, 0.04]
    # P(X <= 1) = .04 < .05 <= P(X <= 2): lo = 2;  P(X >= 4) = .04 < .05 <= P(X >= 3): hi = 3
    for y, inside in ((2.0, True), (3.0, True), (2.5, True), (1.5, False), (3.5, False)):
        assert coverage(values, probs, [y]).tolist() == [inside], y
    # a wider level keeps the outer atoms out until alpha/2 <= .04
    assert coverage(values, probs, [1.0], level=0.92).tolist() == [True]
    assert coverage(values, probs, [1.0], level=0.9).tolist() == [False]


def test_a_cumulative_probability_equal_to_alpha_half_reaches_it():
    # P(X <= 0) = .05 = alpha/2 exactly: 0 is the lower end; likewise 2 the upper end
    assert coverage([[0.0], [1.0], [2.0]], [0.05, 0.9, 0.05], [0.0]).tolist() == [True]
    assert coverage([[0.0], [1.0], [2.0]], [0.05, 0.9, 0.05], [2.0]).tolist() == [True]
    # twenty equally likely values (1/20 = alpha/2, as a sum of rounded weights): [min, max]
    twenty = np.arange(20.0)[:, None]
    assert coverage(twenty, np.full(20, 1 / 20), [0.0]).tolist() == [True]
    assert coverage(twenty, np.full(20, 1 / 20), [19.0]).tolist() == [True]


def test_equal_weights_drop_the_extremes_only_beyond_twenty():
    k = 32  # 1/32 < .05 <= 2/32: the lowest and the highest value fall out
    values = np.arange(float(k))[:, None]
    probs = np.full(k, 1 / k)
    assert coverage(values, probs, [0.0]).tolist() == [False]
    assert coverage(values, probs, [1.0]).tolist() == [True]
    assert coverage(values, probs, [30.0]).tolist() == [True]
    assert coverage(values, probs, [31.0]).tolist() == [False]


def test_ties_are_one_atom_in_any_order():
    # P(X <= 1) = .03 + .03 = .06 >= .05: the tied value 1 is the lower end
    for values, probs in (
        ([1.0, 1.0, 5.0], [0.03, 0.03, 0.94]),
        ([5.0, 1.0, 1.0], [0.94, 0.03, 0.03]),
    ):
        cands = np.array(values)[:, None]
        assert coverage(cands, probs, [1.0]).tolist() == [True]
        assert coverage(cands, probs, [0.999]).tolist() == [False]
    # one atom below alpha/2 alone: .02 + .02 < .05 keeps it out
    assert coverage([[1.0], [1.0], [5.0]], [0.02, 0.02, 0.96], [1.0]).tolist() == [False]


def test_one_candidate_region_is_the_point_and_dimensions_are_separate():
    assert coverage([[1.0, 2.0]], [1.0], [1.0, 2.5]).tolist() == [True, False]


def test_the_region_is_symmetric_under_reflection():
    rng = np.random.default_rng(9)
    cands = np.round(rng.normal(size=(15, 2)), 1)  # rounded: ties
    probs = rng.dirichlet(np.ones(15))
    for y in rng.normal(size=(50, 2)).round(1):
        assert (coverage(cands, probs, y) == coverage(-cands, probs, -y)).all()


def test_calibrated_samples_cover_about_the_level():
    rng = np.random.default_rng(6)
    k, n = 400, 2000
    draws = rng.normal(size=(n, k, 2))
    batch = _batch([(d, np.full(k, 1 / k)) for d in draws], 2)
    result = coverage_batch(batch, rng.normal(size=(n, 2)))
    # the region is [x_(20), x_(381)] of the 400 sorted draws (362 of them); a new draw falls
    # between two order statistics r < s with probability (s - r) / (k + 1) = 361 / 401
    assert result.per_dimension.shape == (2,)
    assert abs(result.mean - 361 / 401) < 4 * math.sqrt(0.9 * 0.1 / (2 * n))
    narrow = coverage_batch(batch, 3 * rng.normal(size=(n, 2)))
    assert narrow.mean < 0.5  # a too narrow distribution is caught


def test_coverage_batch_matches_single_and_marks_failures():
    rng = np.random.default_rng(1)
    groups = [
        (rng.normal(size=(m, 3)), rng.dirichlet(np.ones(m)) if m else []) for m in (5, 0, 1, 30)
    ]
    observed = rng.normal(scale=0.5, size=(4, 3))
    result = coverage_batch(_batch(groups, 3), observed, level=0.8)
    assert result.values.shape == (4, 3) and result.n_failed == 1
    assert np.isnan(result.values[1]).all()
    for q in (0, 2, 3):
        assert (result.values[q] == coverage(*groups[q], observed[q], level=0.8)).all()
    ok = result.values[[0, 2, 3]]
    np.testing.assert_allclose(result.per_dimension, ok.mean(axis=0))
    assert result.mean == pytest.approx(ok.mean())


# ----------------------------------------------------------------- held-out scores, errors


def test_heldout_scores_of_a_fitted_model():
    episodes = toy_trajectories(n_episodes=5)
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 5}).fit(episodes[:4])
    scores = heldout_scores(model, episodes[4:])
    assert list(scores) == list(metrics.SUCCESSOR_METRICS)
    held = episodes[4]
    batch = model.successors_batch(held.states[:-1], held.actions)
    assert scores["energy_score"] == pytest.approx(energy_score_batch(batch, held.states[1:]).mean)
    assert scores["coverage"] == pytest.approx(coverage_batch(batch, held.states[1:]).mean)
    assert scores["heldout_predicted"] == 1.0


def test_heldout_scores_without_predictions_have_the_fraction_only():
    episodes = toy_trajectories(n_episodes=2)
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 1e-9}).fit(episodes[:1])
    far = casml.Trajectory(episodes[1].states + 1.0, episodes[1].actions)
    assert heldout_scores(model, [far]) == {"heldout_predicted": 0.0}


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: energy_score([[0.0, 1.0]], [1.0], [0.0]), "observed|candidates"),
        (lambda: energy_score([[0.0], [1.0]], [1.0], [0.0]), "probabilities"),
        (lambda: energy_score([[0.0], [1.0]], [1.5, -0.5], [0.0]), "non-negative"),
        (lambda: energy_score([[0.0], [1.0]], [0.0, 0.0], [0.0]), "positive sum"),
        (lambda: energy_score([[np.nan]], [1.0], [0.0]), "candidates"),
        (lambda: energy_score([[0.0]], [1.0], [0.0], fair=1), "fair"),
        (lambda: coverage([[0.0]], [1.0], [0.0], level=1.0), "level"),
        (lambda: coverage([[0.0]], [1.0], [0.0], level=0), "level"),
        (lambda: energy_score_batch(object(), np.zeros((1, 1))), "SuccessorsBatch"),
        (lambda: energy_score_batch(_batch([([[0.0]], [1.0])], 1), np.zeros((2, 1))), "one row"),
    ],
)
def test_bad_inputs_are_refused(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_no_candidate_is_no_prediction():
    with pytest.raises(casml.NoPrediction):
        energy_score(np.empty((0, 2)), [], [0.0, 0.0])
    with pytest.raises(casml.NoPrediction):
        coverage(np.empty((0, 2)), [], [0.0, 0.0])
