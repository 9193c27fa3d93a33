"""Batch retention gives the one-at-a-time rule's answers, ties included.

``CASML.fit`` retains its experiences a batch at a time
(:mod:`casml.learner.retention_batch`) when the strategies declare the forms
it knows; ``CASML.observe`` retains one at a time.  Both must give the same
case base to the bit, the same reused pairs for a revision, and so the same
revisions, on data with ties (integer grids) and without.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import casml
from casml.learner.case_base import CaseBase, action_norms
from casml.learner.model import _RETAIN_BATCH, CASML
from casml.learner.neighbors import NeighborIndex
from casml.learner.retention_batch import batch_rule


def _episodes(
    rng: np.random.Generator, sizes: list[int], dim: int, grid: bool, zero_every: int = 0
) -> list:
    out = []
    for steps in sizes:
        if grid:  # many equal distances, equal and opposite actions: ties everywhere
            states = rng.integers(0, 3, size=(steps + 1, dim)).astype(float)
            actions = rng.integers(-1, 2, size=(steps, 2)).astype(float)
        else:
            states = np.cumsum(rng.normal(scale=0.01, size=(steps + 1, dim)), axis=0)
            actions = rng.normal(size=(steps, 2))
        if zero_every:
            actions[::zero_every] = 0.0  # zero actions: the cosine's zero rule
        out.append(casml.Trajectory(states, actions))
    return out


def _one_at_a_time(model: CASML, episodes: list) -> CASML:
    for episode in episodes:
        for t in range(len(episode.actions)):
            model.observe(
                episode.states[t], episode.actions[t], episode.states[t + 1], new_episode=t == 0
            )
    return model.revise()


def _assert_same(batch: CASML, single: CASML) -> None:
    a, b = batch.case_base, single.case_base
    assert len(a) == len(b)
    for column in ("states", "actions", "deltas", "action_norms", "action_units"):
        np.testing.assert_array_equal(getattr(a, column), getattr(b, column), err_msg=column)
    assert batch.n_observations_ == single.n_observations_
    assert batch.n_revisions_ == single.n_revisions_


COSINE = {"name": "cosine", "rho": 0.97}

MODELS = st.fixed_dictionaries(
    {
        "retrieval": st.one_of(
            st.builds(lambda k: {"name": "knn", "k": k}, st.integers(1, 7)),
            st.builds(lambda r: {"name": "radius", "radius": r}, st.sampled_from([0.02, 1.0, 1.5])),
        ),
        "reuse": st.builds(
            lambda rho, adaptation: {"name": "cosine", "rho": rho, "adaptation": adaptation},
            st.sampled_from([-1.0, 0.0, 0.9, 1.0]),
            st.sampled_from(["none", "action_offset"]),
        ),
        "retention": st.one_of(
            st.builds(
                lambda tau, sigma: {"name": "casml", "tau": tau, "sigma": sigma},
                st.sampled_from([0.0, 0.01, 1.0, 2.0]),
                st.sampled_from([0.0, 0.01, 1.0]),
            ),
            st.just({"name": "all"}),
        ),
        "revision": st.sampled_from([None, {"name": "merge"}, {"name": "replace"}]),
        "brute_force_threshold": st.sampled_from([4, 16384]),
    }
)


@settings(max_examples=40, deadline=None)
@given(
    config=MODELS,
    seed=st.integers(0, 2**32 - 1),
    sizes=st.lists(st.integers(1, 300), min_size=1, max_size=4),
    grid=st.booleans(),
)
def test_fit_retains_as_observe_does(config: dict, seed: int, sizes: list, grid: bool) -> None:
    dim = 2  # action_offset needs action_dim == state_dim
    episodes = _episodes(np.random.default_rng(seed), sizes, dim, grid)
    config = {key: value for key, value in config.items() if value is not None}
    batch = CASML(**config).fit(episodes)
    assert batch._batch_rule() is not None  # the batch path ran
    _assert_same(batch, _one_at_a_time(CASML(**config), episodes))


@pytest.mark.parametrize("dim", [1, 3, 11])
@pytest.mark.parametrize("retention", [(0.0, 0.0), (0.05, 0.05), (10.0, 10.0)])
def test_long_stream_against_one_at_a_time(dim: int, retention: tuple) -> None:
    """Several batches over a case base with KD-tree blocks, at 1-, 3- and 11-D."""
    rng = np.random.default_rng(dim)
    episodes = _episodes(rng, [400, 700, 300], dim, grid=False, zero_every=17)
    tau, sigma = retention
    config = {
        "retrieval": {"name": "knn", "k": 5},
        "reuse": COSINE,
        "retention": {"name": "casml", "tau": tau, "sigma": sigma},
        "brute_force_threshold": 64,
    }
    batch = CASML(**config).fit(episodes)
    assert batch.case_base.index.uses_tree
    _assert_same(batch, _one_at_a_time(CASML(**config), episodes))


def test_pairs_match_the_pending_batch_of_one_at_a_time() -> None:
    """The reused pairs handed to a revision, in C_A's order, with their errors."""
    rng = np.random.default_rng(7)
    episodes = _episodes(rng, [2 * _RETAIN_BATCH + 9], 2, grid=True)
    config = {
        "retrieval": {"name": "knn", "k": 3},
        "reuse": COSINE,
        "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
        "revision": {"name": "replace"},
    }
    batch, single = CASML(**config), CASML(**config)
    states, actions = episodes[0].states, episodes[0].actions
    for model in (batch, single):
        model._initialize(2, 2)
        model._update_state_scale(final=True, states=states)
    batch._retain_all(states[:-1], actions, np.diff(states, axis=0))
    for t in range(len(actions)):
        single._retain(states[t], actions[t], states[t + 1] - states[t])
    assert batch._pending is not None and single._pending is not None
    a, b = batch._pending.take(), single._pending.take()
    for name in ("retained", "pair_experience", "pair_case", "pair_error", "states", "deltas"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert len(a.pair_case) > 100 and (a.retained < 0).sum() > 10  # reused; rejected


def test_batch_rule_only_for_the_forms_it_knows() -> None:
    model = CASML(
        retrieval={"name": "radius", "radius": 0.1, "fallback_k": 3},
        reuse=COSINE,
        retention={"name": "casml", "tau": 0.005, "sigma": 0.001},
    )
    model._initialize(3, 3)
    assert model._batch_rule() is None  # a fallback may ask the k nearest instead
    model = CASML(
        retrieval={"name": "knn", "k": 5},
        reuse=COSINE,
        retention={"name": "casml", "tau": 0.5, "sigma": 0.25},
    )
    model._initialize(3, 3)
    rule = batch_rule(model.retrieval_, model.reuse_, model.retention_)
    assert rule is not None and (rule.kind, rule.size, rule.tau, rule.sigma) == (
        "knn",
        5.0,
        0.5,
        0.25,
    )


def test_extend_is_append_in_turn() -> None:
    rng = np.random.default_rng(3)
    states, actions, deltas = rng.normal(size=(3, 3000, 4))
    actions[::5] = 0.0
    one, many = CaseBase(4, 4, brute_force_threshold=500), CaseBase(4, 4, brute_force_threshold=500)
    for s, a, d in zip(states, actions, deltas, strict=True):
        one.append(s, a, d)
    for start in (0, 7, 700, 2100):  # across the threshold and the buffer
        stop = {0: 7, 7: 700, 700: 2100, 2100: 3000}[start]
        many.extend(states[start:stop], actions[start:stop], deltas[start:stop])
    for column in ("states", "actions", "deltas", "action_norms", "action_units"):
        np.testing.assert_array_equal(getattr(one, column), getattr(many, column))
    queries = rng.normal(size=(50, 4))
    for q in queries:
        np.testing.assert_array_equal(one.index.nearest(q, 6), many.index.nearest(q, 6))
    np.testing.assert_array_equal(
        np.concatenate(one.index.within_batch(queries, 1.0)),
        np.concatenate(many.index.within_batch(queries, 1.0)),
    )


def test_action_norms_are_appends() -> None:
    """One kernel for ``a @ a`` alone and for a stack (einsum would round differently)."""
    rng = np.random.default_rng(4)
    for dim in (1, 2, 3, 7, 11):
        actions = rng.normal(size=(5000, dim)) * 10.0 ** rng.integers(-3, 4, size=(5000, 1))
        expected = np.array([np.sqrt(row @ row) for row in actions])
        np.testing.assert_array_equal(action_norms(actions), expected)


def test_row_norms_do_not_depend_on_the_other_rows() -> None:
    """The rule's einsum norms, as batch retention computes them for many pairs at once."""
    rng = np.random.default_rng(5)
    for dim in (2, 3, 11):
        rows = rng.normal(size=(3000, dim))
        every = np.einsum("ij,ij->i", rows, rows)
        alone = [np.einsum("ij,ij->i", rows[i : i + 1], rows[i : i + 1])[0] for i in range(300)]
        np.testing.assert_array_equal(every[:300], alone)


@pytest.mark.parametrize("dim", [2, 3, 11])
def test_nearest_batch_within_keeps_the_near_neighbours(dim: int) -> None:
    rng = np.random.default_rng(dim)
    index = NeighborIndex(dim, brute_force_threshold=256)
    points = rng.integers(0, 4, size=(5000, dim)).astype(float)  # ties
    index.extend(points)
    queries = rng.integers(0, 4, size=(300, dim)).astype(float) + 0.5 * (dim == 11)
    k, within = 4, 1.5
    qi, pi = index.nearest_batch(queries, k)
    bq, bp = index.nearest_batch(queries, k, within=within)
    for q in range(len(queries)):
        full, bounded = pi[qi == q], bp[bq == q]
        near = full[np.sqrt(((points[full] - queries[q]) ** 2).sum(axis=1)) <= within]
        assert bounded[: len(near)].tolist() == near.tolist()
