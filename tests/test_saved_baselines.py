"""Saved baseline models and saved local-linear reuse (issue 11, part 4; issue 9's format).

A baseline saved with ``model.save`` and read back with :func:`casml.load_model`
answers every query bit for bit as the original, keeps learning alike, and
predicts from the saved weights without fitting anything again; the
``local_linear`` reuse keeps the Jacobians it fitted, whose values depend on
when each case was fitted.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import casml
from casml.errors import ModelFileError
from casml.learner.model_file import read_header
from casml.plugins.models.gp import GaussianProcess
from casml.plugins.models.knn_gaussian import KNNGaussian
from casml.plugins.models.mlp_ensemble import MLPEnsemble
from casml.testing.data import toy_trajectories

MODELS = {
    "knn_gaussian": lambda: KNNGaussian(k=5, n_candidates=8, random_state=0),
    "gp": lambda: GaussianProcess(n_candidates=8, max_train=40, random_state=0),
    "gp_shared_unseeded": lambda: GaussianProcess(
        n_candidates=4, max_train=40, shared_kernel=True, random_state=None
    ),
    "mlp_ensemble": lambda: MLPEnsemble(
        n_members=2, hidden_layer_sizes=(8,), max_iter=30, residual_samples=3, random_state=0
    ),
}


@pytest.fixture(autouse=True)
def _one_thread():
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def episodes():
    return toy_trajectories(n_episodes=4, n_steps=20)


def _queries(episodes):
    return (
        np.concatenate([t.states[:-1] for t in episodes]),
        np.concatenate([t.actions for t in episodes]),
    )


def _same_answers(a, b, S, A):
    x, y = a.successors_batch(S, A), b.successors_batch(S, A)
    for field in ("states", "probs", "log_likelihoods", "cases", "offsets"):
        assert np.array_equal(getattr(x, field), getattr(y, field)), field
    assert np.array_equal(a.initial_states, b.initial_states)
    if hasattr(a, "n_parameters_"):  # the baselines
        assert (a.n_cases_, a.n_parameters_) == (b.n_cases_, b.n_parameters_)


@pytest.mark.parametrize("name", list(MODELS))
def test_a_saved_baseline_answers_and_learns_bit_for_bit(name, episodes, tmp_path):
    model = MODELS[name]().fit(episodes[:3])
    S, A = _queries(episodes)
    # learned since the fit: the save refits first, as the next query would
    model.observe(episodes[3].states[0], episodes[3].actions[0], episodes[3].states[1])
    path = model.save(tmp_path / f"{name}.npz", info={"by": "test"})
    header = read_header(path)
    assert header["model"] == model.name and header["info"] == {"by": "test"}
    assert header["state"]["n_observations"] == 3 * 20 + 1
    loaded = casml.load_model(path)
    assert type(loaded) is type(model) and loaded.get_params() == model.get_params()
    _same_answers(model, loaded, S, A)
    # both keep learning the same way: the rest of the fourth episode, then a refit
    for t in range(1, 20):
        step = (episodes[3].states[t], episodes[3].actions[t], episodes[3].states[t + 1])
        model.observe(*step)
        loaded.observe(*step)
    _same_answers(model, loaded, S, A)


def test_a_loaded_model_predicts_from_the_saved_weights_without_refitting(episodes, tmp_path):
    model = GaussianProcess(n_candidates=4, max_train=60, n_restarts=2).fit(episodes)
    path = model.save(tmp_path / "gp.npz")
    loaded = casml.load_model(path)
    assert not hasattr(loaded, "regressors_")  # no scikit-learn fit ran: nothing to refit
    S, A = _queries(episodes)
    _same_answers(model, loaded, S, A)
    mean, std = model.predict_gaussian(S, A)
    mean2, std2 = loaded.predict_gaussian(S, A)
    assert np.array_equal(mean, mean2) and np.array_equal(std, std2)
    mlp = MLPEnsemble(n_members=2, hidden_layer_sizes=(8,), max_iter=30).fit(episodes)
    loaded_mlp = casml.load_model(mlp.save(tmp_path / "mlp.npz"))
    assert not hasattr(loaded_mlp, "members_")
    assert np.array_equal(mlp.predict_members(S, A), loaded_mlp.predict_members(S, A))


def test_a_damaged_baseline_file_is_refused_naming_the_field(episodes, tmp_path):
    model = KNNGaussian(k=3, n_candidates=4).fit(episodes)
    path = tmp_path / "k.npz"
    model.save(path)
    with np.load(path) as npz:
        members = dict(npz)
    members["deltas"] = members["deltas"][:-1]
    header = read_header(path)
    header["arrays"]["deltas"]["shape"][0] -= 1
    members["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **members)
    shape = r"shape \(79, 3\) disagrees with the header's state, which implies \(80, 3\)"
    with pytest.raises(ModelFileError, match=r"bad\.npz: deltas: " + shape):
        casml.load_model(bad)
    header = read_header(path)
    header["state"]["params"]["k"] = 0
    members = dict(np.load(path))
    members["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(bad, **members)
    with pytest.raises(ModelFileError, match=r"(?s)state\.params.*model\.k: Input should be"):
        casml.load_model(bad)


def test_local_linear_reuse_keeps_its_fitted_jacobians(tmp_path):
    rng = np.random.default_rng(3)
    episodes = []
    for _ in range(12):
        s = [rng.uniform(-1, 1, 2)]
        actions = rng.uniform(-1, 1, (15, 1))
        for a in actions:
            s.append(s[-1] + np.array([0.1 * a[0], 0.05 * a[0] * s[-1][0]]))
        episodes.append(casml.Trajectory(np.array(s), actions))
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 6},
        reuse={"name": "local_linear", "refresh": 0.5},
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
        random_state=0,
    ).fit(episodes[:8])
    S, A = _queries(episodes)
    model.successors_batch(S, A)  # the Jacobians of 8 episodes' cases
    for t in episodes[8:10]:  # learned after: their cases get Jacobians on the next query
        for k in range(len(t.actions)):
            model.observe(t.states[k], t.actions[k], t.states[k + 1])
    model.successors(S[0], A[0])
    path = model.save(tmp_path / "ll.npz")
    loaded = casml.load_model(path)
    reuse, reuse2 = model.reuse_, loaded.reuse_
    assert reuse2.n_refits_ == reuse.n_refits_
    # the last cases were fitted by extension, with the standardisation of the last full fit
    assert reuse._cache.n_full < reuse._cache.n_done == len(model.case_base)
    np.testing.assert_array_equal(
        reuse.jacobians(model.case_base), reuse2.jacobians(loaded.case_base)
    )
    _same_answers(model, loaded, S, A)
    # fitted from scratch on the loaded case base, the Jacobians would differ: the saved
    # ones were fitted in steps, the last with the standardisation of an earlier full fit
    from casml.plugins.strategies.local_reuse import LocalLinearReuse

    scratch = LocalLinearReuse(refresh=0.5).jacobians(loaded.case_base)
    assert not np.array_equal(scratch, reuse2.jacobians(loaded.case_base))
    for t in episodes[10:]:
        for k in range(len(t.actions)):
            model.observe(t.states[k], t.actions[k], t.states[k + 1])
            loaded.observe(t.states[k], t.actions[k], t.states[k + 1])
    _same_answers(model, loaded, S, A)
