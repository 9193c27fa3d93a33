"""The alternative scorers ``uniform``, ``delta_kde`` and ``hmm_joint`` against hand-computed
references, hmmlearn's own ``score``, their batch form, seeds and saved models."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

import casml
from casml.datasets import synthetic_benchmark
from casml.errors import ConfigError, NotFittedError
from casml.plugins.strategies.scorers import DeltaKDEScorer, JointHMMScorer, UniformScorer

SEED = 0
SCORINGS = {
    "uniform": {"name": "uniform"},
    "delta_kde": {"name": "delta_kde"},
    "hmm_joint": {"name": "hmm_joint", "n_states": 3},
}


@pytest.fixture(scope="module")
def data():
    return synthetic_benchmark(n_train=8, n_states=40, seed=3)


def model_with(scoring, train, random_state=SEED):
    return casml.CASML.paper(
        retrieval={"name": "radius", "radius": 0.01},
        scoring=scoring,
        random_state=random_state,
    ).fit(train)


def kde_with(bandwidth):
    scorer = DeltaKDEScorer()
    scorer.set_state({"fitted": True, "n_transitions": 1}, {"bandwidth": np.asarray(bandwidth)})
    return scorer


# uniform


def test_uniform_scores_zero_and_gives_equal_probabilities(data):
    train, held = data
    scorer = UniformScorer().fit(np.zeros((4, 3)), np.array([4]), np.random.default_rng(0))
    ll = scorer.log_likelihood(np.zeros((2, 3)), np.ones((5, 3)), np.array([0, 0, 1, 1, 1]))
    assert ll.tolist() == [0.0] * 5
    model = model_with(SCORINGS["uniform"], train)
    seen = 0
    for s, a in zip(held.states[:-1], held.actions, strict=True):
        succ = model.successors(s, a)
        if len(succ):
            assert succ.probs.tolist() == [1.0 / len(succ)] * len(succ)
            seen += len(succ) > 1
    assert seen > 5  # several queries had more than one candidate


# delta_kde


def test_delta_kde_three_candidates_by_hand():
    # s = (1, 1); Δs = (0, 0), (1, 0), (0, 4); bandwidths (1, 2): squared scaled distances
    # Δ1-Δ2: 1, Δ1-Δ3: 4, Δ2-Δ3: 1 + 4 = 5
    scorer = kde_with([1.0, 2.0])
    s = np.array([[1.0, 1.0]])
    candidates = s + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 4.0]])
    norm = 1.0 / (2 * math.pi * 1.0 * 2.0)
    expected = [
        math.log((1 + math.exp(-0.5) + math.exp(-2.0)) / 3 * norm),
        math.log((math.exp(-0.5) + 1 + math.exp(-2.5)) / 3 * norm),
        math.log((math.exp(-2.0) + math.exp(-2.5) + 1) / 3 * norm),
    ]
    np.testing.assert_allclose(scorer.log_likelihood(s, candidates), expected, rtol=1e-14)
    # a lone candidate: its own kernel only
    alone = scorer.log_likelihood(s, candidates[2:])
    np.testing.assert_allclose(alone, [math.log(norm)], rtol=1e-14)
    # the outlier is the least probable candidate
    assert np.argmin(scorer.log_likelihood(s, candidates)) == 2


def test_delta_kde_bandwidth_is_scotts_rule_within_episodes():
    # one axis: episodes [0, 1, 3] and [10, 12]: changes 1, 2 and 2 (not 10 - 3 = 7)
    states = np.array([[0.0], [1.0], [3.0], [10.0], [12.0]])
    lengths = np.array([3, 2])
    scorer = DeltaKDEScorer().fit(states, lengths, np.random.default_rng(0))
    changes = np.array([1.0, 2.0, 2.0])
    sd = math.sqrt(((changes - changes.mean()) ** 2).mean())
    assert scorer.bandwidth_.tolist() == pytest.approx([sd * 3 ** (-1 / 5)], rel=1e-14)
    assert scorer.n_transitions_ == 3
    twice = DeltaKDEScorer(bandwidth_factor=2.0).fit(states, lengths, np.random.default_rng(0))
    assert twice.bandwidth_.tolist() == pytest.approx([2 * sd * 3 ** (-1 / 5)], rel=1e-14)


def test_delta_kde_bandwidth_floor_for_an_axis_that_never_changes():
    states = np.array([[0.0, 5.0], [1.0, 5.0], [3.0, 5.0], [6.0, 5.0]])  # changes 1, 2, 3
    scorer = DeltaKDEScorer().fit(states, np.array([4]), np.random.default_rng(0))
    raw = math.sqrt(2 / 3) * 3 ** (-1 / 6)  # d = 2: n^(-1/(d + 4))
    np.testing.assert_allclose(scorer.bandwidth_, [raw, 1e-3 * raw / 2], rtol=1e-14)
    # nothing moves at all: the floor of a scale of 1
    still = DeltaKDEScorer().fit(np.ones((4, 2)), np.array([4]), np.random.default_rng(0))
    assert still.bandwidth_.tolist() == [1e-3, 1e-3]


def test_delta_kde_batch_in_any_order_and_any_block_size_equals_single_queries(monkeypatch):
    rng = np.random.default_rng(7)
    scorer = kde_with([0.3, 0.5, 0.2])
    states = rng.normal(size=(6, 3))
    query_index = rng.permutation(np.repeat(np.arange(6), [4, 1, 0, 7, 3, 5]))
    candidates = states[query_index] + rng.normal(scale=0.4, size=(len(query_index), 3))
    batch = scorer.log_likelihood(states, candidates, query_index)
    for q in range(6):
        rows = np.flatnonzero(query_index == q)
        single = scorer.log_likelihood(states[q : q + 1], candidates[rows])
        assert np.array_equal(batch[rows], single)
    # blocks smaller than one query's row; single queries then take the general path too
    monkeypatch.setattr(DeltaKDEScorer, "_PAIRS_PER_BLOCK", 5)
    assert np.array_equal(scorer.log_likelihood(states, candidates, query_index), batch)
    for q in (0, 3):
        rows = np.flatnonzero(query_index == q)
        assert np.array_equal(
            scorer.log_likelihood(states[q : q + 1], candidates[rows]), batch[rows]
        )


# hmm_joint


def test_hmm_joint_fits_the_within_episode_pairs(data):
    train, _ = data
    states = np.concatenate([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    scorer = JointHMMScorer(n_states=3).fit(states, lengths, np.random.default_rng(SEED))
    pairs = np.concatenate([np.hstack([t.states[:-1], np.diff(t.states, axis=0)]) for t in train])
    np.testing.assert_allclose(scorer.center_, pairs.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(scorer.scale_, pairs.std(axis=0), rtol=1e-12)
    z = (pairs - scorer.center_) / scorer.scale_
    occupancy = scorer.hmm_.predict_proba(z, lengths - 1).mean(axis=0)
    np.testing.assert_allclose(scorer.weights_, occupancy, rtol=1e-12)
    assert scorer.hmm_.n_features == 2 * states.shape[1]


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_hmm_joint_equals_hmmlearns_score_with_the_occupancy_as_start(data, covariance_type):
    train, held = data
    states = np.concatenate([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    scorer = JointHMMScorer(n_states=3, covariance_type=covariance_type, n_iter=2)
    scorer.fit(states, lengths, np.random.default_rng(SEED))
    reference = copy.deepcopy(scorer.hmm_)
    reference.startprob_ = scorer.weights_
    s = held.states[:-1]
    candidates = held.states[1:] + np.random.default_rng(1).normal(0, 0.001, s.shape)
    got = scorer.log_likelihood(s, candidates, np.arange(len(s)))
    log_jacobian = np.log(scorer.scale_).sum()
    for q in range(len(s)):
        z = (np.concatenate([s[q], candidates[q] - s[q]]) - scorer.center_) / scorer.scale_
        want = reference.score(z[None]) - log_jacobian
        assert got[q] == pytest.approx(want, rel=1e-10, abs=1e-9)


def test_hmm_joint_prefers_the_observed_change():
    # one state axis moving by +1 per step: a candidate s + 1 beats s - 1 and s + 3
    states = np.arange(30.0)[:, None] + np.random.default_rng(0).normal(0, 0.05, (30, 1))
    scorer = JointHMMScorer(n_states=2).fit(states, np.array([30]), np.random.default_rng(0))
    ll = scorer.log_likelihood(np.array([[10.0]]), np.array([[11.0], [9.0], [13.0]]))
    assert ll[0] > ll[1] and ll[0] > ll[2]


def test_hmm_joint_needs_a_transition():
    with pytest.raises(ValueError, match="two or more states"):
        JointHMMScorer().fit(np.zeros((2, 3)), np.array([1, 1]), np.random.default_rng(0))


# all three, inside the learner


@pytest.mark.parametrize("scoring", list(SCORINGS))
def test_batch_equals_single_queries_in_the_model(data, scoring):
    train, held = data
    model = model_with(SCORINGS[scoring], train)
    S, A = held.states[:-1], held.actions
    batch = model.successors_batch(S, A)
    n = 0
    for q in range(len(S)):
        single = model.successors(S[q], A[q])
        assert np.array_equal(batch[q].cases, single.cases)
        np.testing.assert_allclose(batch[q].log_likelihoods, single.log_likelihoods, rtol=1e-12)
        np.testing.assert_allclose(batch[q].probs, single.probs, rtol=0, atol=1e-12)
        n += len(single)
    assert n > 30


@pytest.mark.parametrize("scoring", list(SCORINGS))
def test_one_seed_gives_identical_models_and_a_saved_model_the_same_bits(data, scoring, tmp_path):
    train, held = data
    first = model_with(SCORINGS[scoring], train)
    second = model_with(SCORINGS[scoring], train)
    loaded = casml.load_model(first.save(tmp_path / "m.npz"))
    assert loaded.get_config() == first.get_config()
    S, A = held.states[:-1], held.actions
    want = first.successors_batch(S, A)
    for other in (second, loaded):
        got = other.successors_batch(S, A)
        assert np.array_equal(got.log_likelihoods, want.log_likelihoods)
        assert np.array_equal(got.probs, want.probs)
    for q in range(0, len(S), 7):
        assert np.array_equal(
            loaded.successors(S[q], A[q]).log_likelihoods,
            first.successors(S[q], A[q]).log_likelihoods,
        )


def test_saved_state_round_trips_and_bad_state_is_refused(data):
    train, _ = data
    states = np.concatenate([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    kde = DeltaKDEScorer().fit(states, lengths, np.random.default_rng(0))
    meta, arrays = kde.get_state()
    again = DeltaKDEScorer()
    again.set_state(meta, arrays)
    assert np.array_equal(again.bandwidth_, kde.bandwidth_)
    with pytest.raises(ValueError, match="'bandwidth': must be finite and > 0"):
        DeltaKDEScorer().set_state(meta, {"bandwidth": np.array([0.1, 0.0, 0.1])})
    with pytest.raises(ValueError, match="'bandwidth': expected float"):
        DeltaKDEScorer().set_state(meta, {})
    joint = JointHMMScorer(n_states=2).fit(states, lengths, np.random.default_rng(0))
    meta, arrays = joint.get_state()
    assert set(arrays) == {"startprob", "transmat", "means", "covars", "weights", "center", "scale"}
    restored = JointHMMScorer(n_states=2)
    restored.set_state(meta, arrays)
    for name in ("weights_", "center_", "scale_"):
        assert np.array_equal(getattr(restored, name), getattr(joint, name))
    with pytest.raises(ValueError, match="'scale': expected float of shape"):
        JointHMMScorer().set_state(meta, {**arrays, "scale": np.ones(3)})
    with pytest.raises(ValueError, match="'weights': must be >= 0 and sum to 1"):
        JointHMMScorer().set_state(meta, {**arrays, "weights": np.array([0.7, 0.7])})
    # the unfitted state restores an unfitted scorer
    restored.set_state({"fitted": False}, {})
    with pytest.raises(NotFittedError):
        restored.log_likelihood(states[:1], states[:2])


@pytest.mark.parametrize("cls", [DeltaKDEScorer, JointHMMScorer])
def test_unfitted_scorers_raise(cls):
    with pytest.raises(NotFittedError, match=f"this {cls.__name__} is not fitted yet"):
        cls().log_likelihood(np.zeros((1, 3)), np.zeros((2, 3)))


@pytest.mark.parametrize(
    ("cls", "params", "path"),
    [
        (UniformScorer, {"bandwidth": 1.0}, "scoring.bandwidth"),
        (DeltaKDEScorer, {"bandwidth_factor": 0.0}, "scoring.bandwidth_factor"),
        (DeltaKDEScorer, {"bandwidth_factor": float("inf")}, "scoring.bandwidth_factor"),
        (DeltaKDEScorer, {"bandwidth_factor": True}, "scoring.bandwidth_factor"),
        (JointHMMScorer, {"n_states": 0}, "scoring.n_states"),
        (JointHMMScorer, {"covariance_type": "round"}, "scoring.covariance_type"),
        (JointHMMScorer, {"n_iter": -1}, "scoring.n_iter"),
        (JointHMMScorer, {"regularization": 0.0}, "scoring.regularization"),
    ],
)
def test_bad_parameters_name_the_field(cls, params, path):
    with pytest.raises(ConfigError, match=path.replace(".", r"\.")) as info:
        cls(**params)
    assert [issue.path for issue in info.value.errors] == [path]


def test_scorers_are_chosen_by_name_in_a_config(data):
    train, _ = data
    for name, section in SCORINGS.items():
        model = casml.CASML.from_config({"scoring": section})
        model.fit(train[:2])
        assert model.scoring_.name == name


# docs/examples/compare_paired.py, which gives docs/comparison.md its paired numbers


def test_compare_paired_differences_by_hand(tmp_path, monkeypatch):
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / "examples" / "compare_paired.py"
    spec = importlib.util.spec_from_file_location("compare_paired", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "compare_paired", module)  # its dataclass looks itself up
    spec.loader.exec_module(module)
    header = "model,budget,instance,energy_score,coverage,minmax,delta,position,failures\n"
    lines = [
        "ref,5,0,0.010,0.8,1,1,1,0",
        "ref,5,1,0.020,0.8,1,1,1,2",
        "ref,5,2,0.030,0.8,1,1,1,1",
        "new,5,0,0.011,0.9,1,1,1,0",
        "new,5,1,0.018,0.9,1,1,1,0",
        "new,5,2,0.033,0.9,1,1,,1",  # an absent metric is left out
    ]
    (tmp_path / "compare.csv").write_text(header + "\n".join(lines) + "\n", encoding="utf-8")
    energies = {"ref": [[1.0, 2.0, np.nan]] * 3, "new": [[1.0, 2.5, 3.0]] * 3}
    for model, arrays in energies.items():
        folder = tmp_path / "units" / model / "b05"
        folder.mkdir(parents=True)
        for i, e in enumerate(arrays):
            np.savez(folder / f"i{i:02d}.npz", heldout_energy=np.array(e))
    (row,) = module.paired_differences(tmp_path, "ref", scale=1000.0)
    assert (row.model, row.budget) == ("new", 5)
    d = np.array([1.0, -2.0, 3.0])  # energy differences in thousandths
    mean, se, lower, n = row.stats["energy_score"]
    assert mean == pytest.approx(2 / 3) and n == 3 and lower == 1
    assert se == pytest.approx(d.std(ddof=1) / math.sqrt(3))
    assert row.stats["coverage"][:3] == pytest.approx((0.1, 0.0, 0))  # unitless: not scaled
    # failures 0, -2, 0: mean -2/3, sample variance (4 + 16 + 4) / 9 / 2 = 4/3, se 2/3
    assert row.stats["failures"] == pytest.approx((-2 / 3, 2 / 3, 1, 3))
    assert row.stats["position"][3] == 2
    assert "action" not in row.stats
    assert row.differ == pytest.approx(0.5)  # of the two transitions both predicted, one differs
    with pytest.raises(ValueError, match="reference 'old' is not a model of the run"):
        module.paired_differences(tmp_path, "old")
