"""The vectorised HMM scorer against hmmlearn's own forward algorithm."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import casml
from casml.datasets import synthetic_benchmark
from casml.errors import ConvergenceWarning
from casml.learner.hmm import RegularizedGaussianHMM, TwoStepForward, fit_gaussian_hmm

COVARIANCE_TYPES = ["full", "diag", "spherical", "tied"]


@pytest.fixture(scope="module")
def data():
    return synthetic_benchmark(n_train=12, n_states=40)


@pytest.mark.parametrize("n_iter", [0, 3])
@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_scores_equal_hmmlearn_score(data, covariance_type, n_iter):
    train, held = data
    model = casml.CASML.paper(
        retrieval={"name": "radius", "radius": 0.01},
        scoring={
            "name": "hmm",
            "n_states": 3,
            "covariance_type": covariance_type,
            "n_iter": n_iter,
        },
    ).fit(train)
    checked = 0
    # every third held-out step (about 100 candidates): hmmlearn scores one at a time
    for s, a in zip(held.states[:-1:3], held.actions[::3], strict=True):
        succ = model.successors(s, a)
        reference = np.array([model.hmm.score(np.vstack([s, c])) for c in succ.states])
        np.testing.assert_allclose(succ.log_likelihoods, reference, rtol=0, atol=1e-9)
        if len(succ):
            shifted = np.exp(reference - reference.max())
            np.testing.assert_allclose(succ.probs, shifted / shifted.sum(), rtol=0, atol=1e-12)
            assert succ.probs.sum() == pytest.approx(1.0, abs=1e-12)
        checked += len(succ)
    assert checked > 50  # the comparison covered many candidates


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_batch_scores_equal_single_scores(data, covariance_type):
    train, held = data
    model = casml.CASML.paper(
        retrieval={"name": "radius", "radius": 0.01},
        scoring={"name": "hmm", "n_states": 2, "covariance_type": covariance_type},
    ).fit(train)
    S, A = held.states[:-1], held.actions
    batch = model.successors_batch(S, A)
    assert len(batch) == len(S)
    for q in range(len(S)):
        single = model.successors(S[q], A[q])
        np.testing.assert_array_equal(batch[q].cases, single.cases)
        np.testing.assert_allclose(batch[q].log_likelihoods, single.log_likelihoods, atol=1e-12)
        np.testing.assert_allclose(batch[q].probs, single.probs, atol=1e-12)


def test_forward_handles_zero_start_probability():
    hmm = RegularizedGaussianHMM(n_components=2, covariance_type="diag")
    hmm.n_features = 2
    hmm.startprob_ = np.array([1.0, 0.0])
    hmm.transmat_ = np.array([[0.5, 0.5], [0.0, 1.0]])
    hmm.means_ = np.array([[0.0, 0.0], [1.0, 1.0]])
    hmm.covars_ = np.array([[0.1, 0.2], [0.3, 0.1]])
    forward = TwoStepForward.from_hmm(hmm)
    s = np.array([0.1, -0.2])
    candidates = np.array([[0.2, 0.1], [0.9, 1.2], [5.0, -3.0]])
    expected = [hmm.score(np.vstack([s, c])) for c in candidates]
    np.testing.assert_allclose(forward.log_likelihood(s[None], candidates), expected, atol=1e-9)


def test_logsumexp_against_scipy_and_at_the_edges():
    from scipy.special import logsumexp

    from casml.learner.hmm import logsumexp as casml_logsumexp

    rng = np.random.default_rng(0)
    a = rng.normal(scale=400.0, size=(50, 10))  # exp() of these alone overflows or underflows
    a[3, :4] = -np.inf
    np.testing.assert_allclose(casml_logsumexp(a, axis=1), logsumexp(a, axis=1), rtol=1e-14)
    np.testing.assert_allclose(casml_logsumexp(a, axis=0), logsumexp(a, axis=0), rtol=1e-14)
    edges = np.array([[-np.inf, -np.inf], [0.0, -np.inf], [-1e300, -1e300]])
    expected = [-np.inf, 0.0, -1e300 + np.log(2.0)]
    np.testing.assert_array_equal(casml_logsumexp(edges, axis=1), expected)


def test_batch_scoring_in_blocks_equals_one_block(data, monkeypatch):
    train, held = data
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.01}).fit(train)
    S, A = held.states[:-1], held.actions
    whole = model.successors_batch(S, A)
    assert len(whole.log_likelihoods) > 3 * 7
    monkeypatch.setattr("casml.learner.hmm._SCORING_BLOCK", 7)
    blocked = model.successors_batch(S, A)
    np.testing.assert_array_equal(blocked.log_likelihoods, whole.log_likelihoods)
    np.testing.assert_array_equal(blocked.probs, whole.probs)


def test_gmm_initialisation_follows_posteriors(data):
    train, _ = data
    X = np.vstack([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    hmm = fit_gaussian_hmm(X, lengths, n_states=2, n_iter=0, random_state=0)
    from sklearn.mixture import GaussianMixture

    from casml.learner.hmm import variance_scale

    gmm = GaussianMixture(2, reg_covar=1e-6 * variance_scale(X), random_state=0).fit(X)
    post = gmm.predict_proba(X)
    starts = np.cumsum(lengths) - lengths
    np.testing.assert_allclose(hmm.startprob_, post[starts].mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(hmm.means_, gmm.means_, atol=1e-12)
    np.testing.assert_allclose(hmm.covars_, gmm.covariances_, atol=1e-15)
    # transition counts from consecutive posteriors within episodes, never across them
    counts = np.zeros((2, 2))
    for start, n in zip(starts, lengths, strict=True):
        counts += post[start : start + n - 1].T @ post[start + 1 : start + n]
    np.testing.assert_allclose(hmm.transmat_, counts / counts.sum(1, keepdims=True), atol=1e-12)


@pytest.mark.slow
def test_baum_welch_floor_keeps_covariances_positive_definite(data):
    train, _ = data
    X = np.vstack([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        hmm = fit_gaussian_hmm(X, lengths, n_states=10, n_iter=5, regularization=1e-4)
    floor = 1e-4 * np.var(X, axis=0).mean()
    eig = np.linalg.eigvalsh(hmm.covars_)
    assert eig.min() >= floor * (1 - 1e-9)
    assert np.isfinite(hmm.score(X, lengths))


def test_degenerate_data_reduces_states_with_a_warning():
    states = np.repeat(np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0]]), 5, axis=0)
    with pytest.warns(ConvergenceWarning, match="only 2 distinct states"):
        hmm = fit_gaussian_hmm(states, np.array([10]), n_states=4)
    assert hmm.n_components == 2


def test_failed_baum_welch_falls_back_to_the_mixture():
    # a straight line: every component is degenerate across the line
    line = np.linspace(0, 0.05, 30)[:, None] * np.array([[1.0, 1.0, 1.0]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        hmm = fit_gaussian_hmm(line, np.array([30]), n_states=3, n_iter=20, regularization=1e-12)
    assert np.isfinite(hmm.score(line)), "the fallback HMM must still score"
    assert all(issubclass(w.category, ConvergenceWarning | RuntimeWarning) for w in caught)


@pytest.mark.slow
def test_ten_full_states_on_benchmark_data_fit_where_plain_hmmlearn_fails():
    """hmmlearn's own Baum-Welch raises here; the data-scaled floor keeps the fit valid."""
    from hmmlearn.hmm import GaussianHMM

    # 10 trajectories × 50 states, a tenth of the default benchmark: plain hmmlearn fails
    # on it as well (for seeds 0-4 alike), in a quarter of the time
    train, _ = synthetic_benchmark(n_train=10, n_states=50)
    X = np.vstack([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    with pytest.raises(ValueError, match="positive-definite"):
        GaussianHMM(10, "full", n_iter=10, random_state=0).fit(X, lengths)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)  # no fallback was needed
        hmm = fit_gaussian_hmm(X, lengths, n_states=10, n_iter=10)
    initial = fit_gaussian_hmm(X, lengths, n_states=10, n_iter=0)
    assert hmm.score(X, lengths) > initial.score(X, lengths)  # Baum-Welch improved it


@pytest.mark.slow
@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
def test_states_far_from_the_origin_fit_and_score_like_hmmlearn(covariance_type):
    """1e5 m offsets with millimetre steps: the mixture is fitted on centred states."""
    rng = np.random.default_rng(0)
    steps = rng.normal(size=(3, 50, 3)) * 1e-3
    X = 1e5 + np.concatenate([np.vstack([np.zeros(3), np.cumsum(s, 0)]) for s in steps])
    lengths = np.array([51, 51, 51])
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        hmm = fit_gaussian_hmm(X, lengths, n_states=10, covariance_type=covariance_type)
    forward = TwoStepForward.from_hmm(hmm)
    candidates = X[1:6]
    expected = [hmm.score(np.vstack([X[0], c])) for c in candidates]
    # the projected form x P - μ P cancels ~1e9-sized terms here: ~1e-9 relative, not 1e-13
    np.testing.assert_allclose(forward.log_likelihood(X[:1], candidates), expected, rtol=1e-8)


@pytest.mark.parametrize("n_failures", [2, 3])
def test_a_failing_mixture_fit_is_retried_with_more_regularisation(data, monkeypatch, n_failures):
    from sklearn.mixture import GaussianMixture

    train, _ = data
    X = np.vstack([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    real_fit, regs = GaussianMixture.fit, []

    def fit_failing_twice(self, X, y=None):
        regs.append(self.reg_covar)
        if len(regs) <= n_failures:
            raise ValueError("Fitting the mixture model failed because some components have ...")
        return real_fit(self, X, y)

    monkeypatch.setattr(GaussianMixture, "fit", fit_failing_twice)
    with pytest.warns(ConvergenceWarning, match="initialisation of the HMM failed") as record:
        hmm = fit_gaussian_hmm(X, lengths, n_states=3)
    assert len(record) == n_failures
    np.testing.assert_allclose(regs[1:], [1e3 * regs[0], 1e6 * regs[0], 1e6 * regs[0]][:n_failures])
    # the last resort is a single hidden state
    assert hmm.n_components == (3 if n_failures < 3 else 1)
    assert hmm.covariance_type == "full" and np.isfinite(hmm.score(X[:10]))


# -- the single-query fast paths keep the bits of the general forms ------------------------------
def test_python_logaddexp_has_numpys_bits():
    from casml.learner.hmm import _logaddexp

    rng = np.random.default_rng(1)
    x = rng.normal(size=100_000) * 10.0 ** rng.integers(-3, 4, size=100_000)
    y = x + rng.normal(size=100_000) * 10.0 ** rng.integers(-6, 4, size=100_000)
    y[::97] = x[::97]
    edges = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e308, -1e308]
    x = np.concatenate([x, np.repeat(edges, len(edges))])
    y = np.concatenate([y, np.tile(edges, len(edges))])
    with np.errstate(invalid="ignore", over="ignore"):  # inf - inf, 1e308: numpy warns
        expected = np.logaddexp(x, y)
    got = np.array([_logaddexp(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
    np.testing.assert_array_equal(got.view(np.int64), expected.view(np.int64))


def reference_single_query(forward, state, candidates):
    """The single-query scores as first written: log_emission and reduce, unrolled nowhere."""
    emission = forward.log_emission(np.concatenate([state[None], candidates]))
    alpha = forward.log_startprob + emission[0]
    t = np.logaddexp.reduce(alpha[:, None] + forward.log_transmat, axis=0)
    emission = emission[1:]
    emission += t
    return np.logaddexp.reduce(emission, axis=1)


@pytest.mark.parametrize("n_states", [1, 2, 3])
@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_single_query_scores_are_bit_identical_to_the_general_form(data, n_states, covariance_type):
    train, _ = data
    X = np.vstack([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    hmm = fit_gaussian_hmm(
        X, lengths, n_states=n_states, covariance_type=covariance_type, random_state=0
    )
    forward = TwoStepForward.from_hmm(hmm)
    rng = np.random.default_rng(2)
    for m in range(1, 12):
        state = X[rng.integers(len(X))]
        candidates = state + rng.normal(scale=0.003, size=(m, X.shape[1]))
        got = forward.log_likelihood(state[None], candidates)
        expected = reference_single_query(forward, state, candidates)
        np.testing.assert_array_equal(got.view(np.int64), expected.view(np.int64))


def test_one_query_softmax_is_bit_identical_to_the_general_form():
    from casml.learner.successors import normalize_log_likelihoods

    rng = np.random.default_rng(3)
    for n in range(1, 12):
        for _ in range(200):
            ll = rng.normal(scale=rng.choice([1e-3, 1.0, 30.0]), size=n) + rng.normal(scale=50)
            if rng.random() < 0.2:
                ll[rng.integers(n)] = -np.inf
            if np.isfinite(ll.max()):  # the softmax as first written
                shifted = np.exp(ll - ll.max())
                expected = shifted / shifted.sum()
            else:
                expected = np.full(n, 1.0 / n)
            for offsets in (None, np.array([0, n])):
                got = normalize_log_likelihoods(ll, offsets)
                np.testing.assert_array_equal(got.view(np.int64), expected.view(np.int64))
        for edge in ([-np.inf] * n, [np.nan] + [0.0] * (n - 1), [0.0] * (n - 1) + [np.nan]):
            np.testing.assert_array_equal(
                normalize_log_likelihoods(np.array(edge)), np.full(n, 1 / n)
            )
