"""Retrieval, reuse and retention rules on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from casml.errors import ConfigError
from casml.learner.case_base import CaseBase
from casml.learner.neighbors import NeighborIndex
from casml.plugins.strategies import (
    CASMLRetention,
    CosineReuse,
    HMMScorer,
    KNNRetrieval,
    RadiusRetrieval,
)
from casml.plugins.strategies import reuse as reuse_module


def make_case_base(states, actions=None, deltas=None, threshold=16384):
    states = np.asarray(states, dtype=float)
    n, d = states.shape
    actions = np.ones((n, d)) if actions is None else np.asarray(actions, dtype=float)
    deltas = np.zeros((n, d)) if deltas is None else np.asarray(deltas, dtype=float)
    cb = CaseBase(d, actions.shape[1], capacity=1, brute_force_threshold=threshold)
    for s, a, ds in zip(states, actions, deltas, strict=True):
        cb.append(s, a, ds)
    return cb


# -- retrieval --------------------------------------------------------------------
def test_radius_is_inclusive_at_exactly_the_radius():
    cb = make_case_base([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.0051, 0.0, 0.0]])
    found = RadiusRetrieval(radius=0.005).retrieve(cb, np.zeros(3))
    np.testing.assert_array_equal(found, [0, 1])


def test_knn_returns_nearest_first_and_breaks_ties_by_index():
    cb = make_case_base([[3.0, 0], [1.0, 0], [-1.0, 0], [2.0, 0]])
    np.testing.assert_array_equal(KNNRetrieval(k=3).retrieve(cb, np.zeros(2)), [1, 2, 3])
    np.testing.assert_array_equal(KNNRetrieval(k=10).retrieve(cb, np.zeros(2)), [1, 2, 3, 0])


def test_empty_case_base_retrieves_nothing():
    cb = CaseBase(3, 3)
    assert len(RadiusRetrieval().retrieve(cb, np.zeros(3))) == 0
    assert len(KNNRetrieval().retrieve(cb, np.zeros(3))) == 0


@settings(max_examples=40, deadline=None)
@given(
    points=arrays(
        np.float64, st.tuples(st.integers(1, 60), st.just(3)), elements=st.floats(-1, 1, width=32)
    ),
    query=arrays(np.float64, (4, 3), elements=st.floats(-1, 1, width=32)),
    radius=st.floats(1e-3, 1.5),
    k=st.integers(1, 8),
)
def test_index_paths_agree_with_brute_force(points, query, radius, k):
    """Scan, KD-tree + tail, and batch queries all equal the exact definition."""
    for threshold in (16384, 8):  # 8: the KD-tree path with a brute-force tail
        cb = make_case_base(points, threshold=threshold)
        index: NeighborIndex = cb.index
        qi, ci = index.within_batch(query, radius)
        ki, kc = index.nearest_batch(query, k)
        for q in range(len(query)):
            dist = np.sqrt(((points - query[q]) ** 2).sum(axis=1))
            expected = np.flatnonzero(dist <= radius)
            np.testing.assert_array_equal(index.within(query[q], radius), expected)
            np.testing.assert_array_equal(ci[qi == q], expected)
            order = np.lexsort((np.arange(len(points)), dist))[:k]
            np.testing.assert_allclose(dist[index.nearest(query[q], k)], dist[order])
            np.testing.assert_allclose(dist[kc[ki == q]], dist[order])


def test_kdtree_is_not_rebuilt_per_insert():
    """The logarithmic method: a flush per buffer of 64, each case rebuilt O(log n) times."""
    cb = CaseBase(3, 3, brute_force_threshold=64)
    rng = np.random.default_rng(0)
    flushes, built, indexed = 0, 0, 0
    for s in rng.random((2000, 3)):
        cb.append(s, s, s)
        if cb.index._n_indexed != indexed:  # a flush builds exactly the newest block
            indexed = cb.index._n_indexed
            flushes += 1
            built += cb.index._blocks[-1][1].n
    assert flushes == 1 + (2000 - 64) // 64  # one new tree per full buffer, never per insert
    assert built <= 2000 * (np.log2(2000 / 64) + 2)  # every case rebuilt O(log n) times


# -- reuse ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("case_action", "query", "rho", "similar"),
    [
        ([1.0, 0.0], [2.0, 0.0], 0.97, True),
        ([1.0, 0.0], [0.0, 1.0], 0.0, True),  # cos = 0 >= rho = 0
        ([1.0, 0.0], [0.0, 1.0], 0.01, False),
        ([1.0, 0.0], [-1.0, 0.0], -1.0, True),
        ([1.0, 0.0], [-1.0, 0.0], -0.99, False),
        ([0.0, 0.0], [0.0, 0.0], 0.97, True),  # two zero vectors are similar
        ([0.0, 0.0], [0.0, 0.0], 1.0, True),
        ([0.0, 0.0], [1.0, 0.0], -1.0, False),  # zero against non-zero: never
        ([1.0, 0.0], [0.0, 0.0], -1.0, False),
        ([3.0, 4.0], [4.0, 3.0], 0.96, True),  # cos = 24/25 = 0.96 exactly
        ([3.0, 4.0], [4.0, 3.0], 0.9601, False),
    ],
)
def test_cosine_rules(case_action, query, rho, similar):
    cb = make_case_base([[0.0, 0.0]], actions=[case_action])
    reuse = CosineReuse(rho=rho)
    assert reuse.similar(cb, np.array([0]), np.array(query)).tolist() == [similar]
    # the batch (one query per case) form agrees with the single-query form
    assert reuse.similar(cb, np.array([0]), np.array([query])).tolist() == [similar]


def _zero_the_tiny(actions):
    """Zero the rows whose squared norm would underflow (|a| < 1e-100): not actions."""
    actions = actions.copy()
    actions[np.abs(actions).max(axis=1) < 1e-100] = 0.0
    return actions


finite_actions = st.integers(1, 6).flatmap(
    lambda dim: arrays(
        np.float64,
        st.tuples(st.integers(1, 30), st.just(dim)),
        elements=st.floats(-1e3, 1e3, allow_subnormal=False),
    ).map(_zero_the_tiny)
)


def cosine_case_base(actions):
    n = len(actions)
    return make_case_base(np.zeros((n, 1)), actions=actions, deltas=np.zeros((n, 1)))


def all_paths(reuse, cb, queries):
    """The (n_queries, n_cases) judgement by each path: single query, one per case, mask."""
    n = len(cb)
    single = np.array([reuse.similar(cb, np.arange(n), q) for q in queries])
    qi, ci = np.repeat(np.arange(len(queries)), n), np.tile(np.arange(n), len(queries))
    per_row = reuse.similar(cb, ci, queries[qi]).reshape(len(queries), n)
    return single, per_row, reuse.similar_mask(cb, queries)


@settings(max_examples=60, deadline=None)
@given(actions=finite_actions, scale=st.floats(1e-3, 1e3))
def test_an_action_has_cosine_one_with_itself_and_minus_one_with_its_opposite(actions, scale):
    """rho = 1 accepts an identical (or positively scaled) action; an opposite one is at -1."""
    cb = cosine_case_base(actions)
    nonzero = cb.action_norms > 0
    units, _ = reuse_module._unit_actions(actions)
    cos_same = reuse_module._cosine(cb.action_units.T, units.T)
    cos_opposite = reuse_module._cosine(cb.action_units.T, -units.T)
    np.testing.assert_array_equal(cos_same[nonzero], 1.0)
    np.testing.assert_array_equal(cos_opposite[nonzero], -1.0)
    for queries in (actions, actions * scale):
        for path in all_paths(CosineReuse(rho=1.0), cb, queries):
            assert path.diagonal().all()  # itself; a zero action is similar to a zero one
    for path in all_paths(CosineReuse(rho=-1.0), cb, -actions):
        assert path.diagonal().all()  # cos = -1 >= rho; zero against zero
    just_above = float(np.nextafter(-1.0, 0.0))
    for path in all_paths(CosineReuse(rho=just_above), cb, -actions):
        np.testing.assert_array_equal(path.diagonal(), ~nonzero)  # cos = -1 < rho


@settings(max_examples=60, deadline=None)
@given(
    actions=finite_actions,
    data=st.data(),
)
def test_cosine_paths_agree_bit_for_bit(actions, data):
    """single == per-row == mask, also for rho set to one of the cosines, exactly computed."""
    n, d = actions.shape
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    actions = actions.copy()
    actions[rng.random(n) < 0.2] = 0.0  # some zero actions
    cb = cosine_case_base(actions)
    queries = rng.normal(size=(8, d)) * 10.0 ** rng.uniform(-3, 3, size=(8, 1))
    queries[0] = 0.0
    queries[1] = actions[0]
    queries[2] = -actions[-1]
    queries[3] = actions[n // 2] + 1e-12  # nearly identical
    units, query_nonzero = reuse_module._unit_actions(queries)
    cos = reuse_module._cosine(cb.action_units.T[:, None, :], units.T[:, :, None])
    assert np.all(np.abs(cos) <= 1.0)
    case_nonzero = cb.action_norms > 0
    both = query_nonzero[:, None] & case_nonzero[None, :]
    rhos = [-1.0, 0.0, 0.97, 1.0, data.draw(st.floats(-1, 1))]
    rhos += [float(c) for c in rng.choice(cos[both], size=min(3, both.sum()), replace=False)]
    for rho in rhos:
        expected = np.where(both, cos >= rho, ~query_nonzero[:, None] & ~case_nonzero[None, :])
        for path in all_paths(CosineReuse(rho=rho), cb, queries):
            np.testing.assert_array_equal(path, expected)


@pytest.mark.parametrize("margin", [None, 4.0])  # 4: every entry of the mask takes the exact path
def test_similar_mask_decides_borderline_pairs_exactly(monkeypatch, margin):
    rng = np.random.default_rng(5)
    actions = rng.normal(size=(300, 3))
    actions[::7] = 0.0
    cb = cosine_case_base(actions)
    queries = np.vstack([actions[:40], -actions[40:60], rng.normal(size=(40, 3)), np.zeros((2, 3))])
    if margin is not None:
        monkeypatch.setattr(reuse_module, "_blas_margin", lambda dim: margin)
    units, _ = reuse_module._unit_actions(queries)
    cos = reuse_module._cosine(cb.action_units.T[:, None, :], units.T[:, :, None])
    for rho in [1.0, -1.0, 0.0, *rng.choice(cos[np.abs(cos) < 1], size=5)]:
        single, per_row, mask = all_paths(CosineReuse(rho=float(rho)), cb, queries)
        np.testing.assert_array_equal(mask, per_row)
        np.testing.assert_array_equal(mask, single)


def test_one_unit_vector_per_action():
    """The single-query unit vector is the batch one, bit for bit."""
    rng = np.random.default_rng(3)
    actions = rng.normal(size=(200, 4)) * 10.0 ** rng.uniform(-5, 5, size=(200, 1))
    units, _ = reuse_module._unit_actions(actions)
    for a, u in zip(actions, units, strict=True):
        assert reuse_module._unit_action(a) == u.tolist()
        assert reuse_module._unit_actions(a[None])[0][0].tolist() == u.tolist()
    assert reuse_module._unit_action(np.zeros(4)) is None


# -- retrieve_batch == a loop of retrieve -------------------------------------------------------
@pytest.mark.parametrize("threshold", [16384, 64])  # 64: the KD-tree serves the batch
@pytest.mark.parametrize("n_queries", [7, 150])
def test_retrieve_batch_equals_a_loop_of_retrieve(threshold, n_queries):
    rng = np.random.default_rng(4)
    states = np.round(rng.uniform(0, 0.05, size=(1500, 3)), 3)  # a 1 mm grid: many ties
    cb = make_case_base(states, threshold=threshold)
    assert cb.index.uses_tree == (threshold < len(states))
    queries = np.round(rng.uniform(0, 0.05, size=(n_queries, 3)), 3)
    for strategy in (
        RadiusRetrieval(radius=0.002),
        RadiusRetrieval(radius=0.005),
        KNNRetrieval(k=7),
    ):
        qi, ci = strategy.retrieve_batch(cb, queries)
        assert np.all(np.diff(qi) >= 0)
        for q in range(n_queries):
            np.testing.assert_array_equal(ci[qi == q], strategy.retrieve(cb, queries[q]))
    mask = RadiusRetrieval(radius=0.002).retrieve_mask(cb, queries)
    for q in range(n_queries):
        np.testing.assert_array_equal(
            np.flatnonzero(mask[q]), RadiusRetrieval(radius=0.002).retrieve(cb, queries[q])
        )


# -- retention -----------------------------------------------------------------------
def retain(cb, reused, state, delta, tau=0.005, sigma=0.001):
    reused = np.asarray(reused, dtype=np.intp)
    return CASMLRetention(tau=tau, sigma=sigma).should_retain(
        cb, reused, np.asarray(state, float), np.asarray(delta, float), cb.deltas[reused]
    )


def test_retention_conditions():
    cb = make_case_base([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]], deltas=[[0.001, 0, 0], [0.002, 0, 0]])
    # empty C_A (empty case base or nothing similar): retained
    assert retain(CaseBase(3, 3), [], [0, 0, 0], [0, 0, 0])
    assert retain(cb, [], [0, 0, 0], [0.001, 0, 0])
    # nearest reused state too far (> tau): retained even with the same delta
    assert retain(cb, [1], [0.0, 0.0, 0.0], [0.002, 0, 0])
    # near and predicted: not retained
    assert not retain(cb, [0, 1], [0.001, 0.0, 0.0], [0.0015, 0, 0])
    # near but no delta within sigma: retained
    assert retain(cb, [0], [0.0, 0.0, 0.0], [0.0025, 0, 0])
    # the predicting case need not be the nearest one
    assert not retain(cb, [0, 1], [0.004, 0.0, 0.0], [0.0028, 0, 0])


def test_retention_judges_the_predicted_change_not_the_stored_one():
    cb = make_case_base([[0.0, 0.0, 0.0]], deltas=[[0.003, 0.0, 0.0]])
    state, delta = np.zeros(3), np.array([0.001, 0.0, 0.0])
    retention = CASMLRetention(tau=0.005, sigma=0.001)
    assert retention.should_retain(cb, np.array([0]), state, delta, cb.deltas[[0]])
    assert not retention.should_retain(cb, np.array([0]), state, delta, delta[None])


def test_action_offset_adaptation():
    cb = make_case_base(
        [[0.0, 0.0, 0.0]], actions=[[0.004, 0.0, 0.0]], deltas=[[0.003, 0.0, 0.001]]
    )
    query = np.array([0.0, 0.004, 0.0])
    plain = CosineReuse(rho=0.0).adapt(cb, np.array([0]), query)
    adapted = CosineReuse(rho=0.0, adaptation="action_offset").adapt(cb, np.array([0]), query)
    np.testing.assert_array_equal(plain, [[0.003, 0.0, 0.001]])
    # the case fell 1 mm short in x and rose 1 mm in z: so does the new command
    np.testing.assert_allclose(adapted, [[-0.001, 0.004, 0.001]], atol=1e-15)
    with pytest.raises(ConfigError, match=r"reuse\.adaptation.*action_dim == state_dim"):
        CosineReuse(adaptation="action_offset").validate_dimensions(3, 2)


def test_retention_ties_at_exactly_tau_and_sigma_are_not_retained():
    cb = make_case_base([[0.0, 0.0, 0.0]], deltas=[[0.0, 0.0, 0.0]])
    assert not retain(cb, [0], [0.005, 0.0, 0.0], [0.001, 0.0, 0.0])  # d = tau, e = sigma
    assert retain(cb, [0], [np.nextafter(0.005, 1), 0.0, 0.0], [0.001, 0.0, 0.0])
    assert retain(cb, [0], [0.005, 0.0, 0.0], [np.nextafter(0.001, 1), 0.0, 0.0])
    assert not retain(cb, [0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], tau=0.0, sigma=0.0)


# -- parameter validation -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("cls", "params", "path"),
    [
        (RadiusRetrieval, {"radius": 0.0}, "retrieval.radius"),
        (RadiusRetrieval, {"radius": -0.001}, "retrieval.radius"),
        (RadiusRetrieval, {"radius": float("nan")}, "retrieval.radius"),
        (KNNRetrieval, {"k": 0}, "retrieval.k"),
        (KNNRetrieval, {"k": -3}, "retrieval.k"),
        (CosineReuse, {"rho": 1.01}, "reuse.rho"),
        (CosineReuse, {"rho": -1.5}, "reuse.rho"),
        (CASMLRetention, {"tau": -1e-9}, "retention.tau"),
        (CASMLRetention, {"sigma": -0.1}, "retention.sigma"),
        (RadiusRetrieval, {"radius": 0.001, "radias": 1}, "retrieval.radias"),
        (RadiusRetrieval, {"radius": True}, "retrieval.radius"),  # not one metre
        (RadiusRetrieval, {"radius": "0.01"}, "retrieval.radius"),
        (KNNRetrieval, {"k": np.True_}, "retrieval.k"),
        (HMMScorer, {"n_states": True}, "scoring.n_states"),
    ],
)
def test_bad_parameters_name_the_parameter(cls, params, path):
    with pytest.raises(ConfigError, match=path.replace(".", r"\.")) as info:
        cls(**params)
    assert isinstance(info.value, ValueError)
    assert [issue.path for issue in info.value.errors] == [path]


def test_numeric_parameters_take_numpy_and_python_numbers():
    assert RadiusRetrieval(radius=1).params.radius == 1.0
    assert KNNRetrieval(k=np.int64(3)).params.k == 3
    assert RadiusRetrieval(radius=np.float64(0.01)).params.radius == 0.01
    message = r"retrieval\.radius: expected a number, got False \(a boolean"
    with pytest.raises(ConfigError, match=message):
        RadiusRetrieval(radius=False)


def test_strategies_are_value_objects():
    assert RadiusRetrieval(radius=0.002) == RadiusRetrieval(radius=0.002)
    assert RadiusRetrieval(radius=0.002) != RadiusRetrieval(radius=0.003)
    assert RadiusRetrieval(radius=0.002).get_config() == {"name": "radius", "radius": 0.002}
    assert repr(CosineReuse(rho=0.5)) == "CosineReuse(rho=0.5, adaptation='none')"
    with pytest.raises(Exception, match="frozen"):
        RadiusRetrieval().params.radius = 2.0  # type: ignore[misc]
