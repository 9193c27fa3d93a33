"""Retrieval, reuse and retention rules on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from casml.case_base import CaseBase
from casml.errors import ConfigError
from casml.neighbors import NeighborIndex
from casml.plugins import CASMLRetention, CosineReuse, KNNRetrieval, RadiusRetrieval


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
    index_sizes = []
    cb = CaseBase(3, 3, brute_force_threshold=64)
    rng = np.random.default_rng(0)
    for s in rng.random((2000, 3)):
        cb.append(s, s, s)
        index_sizes.append(cb.index._n_tree)
    rebuilds = len(set(index_sizes)) - 1  # 0 means "no tree yet"
    assert 2 < rebuilds < 25  # amortised: the tree grows geometrically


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
    ],
)
def test_bad_parameters_name_the_parameter(cls, params, path):
    with pytest.raises(ConfigError, match=path.replace(".", r"\.")) as info:
        cls(**params)
    assert isinstance(info.value, ValueError)
    assert [issue.path for issue in info.value.errors] == [path]


def test_strategies_are_value_objects():
    assert RadiusRetrieval(radius=0.002) == RadiusRetrieval(radius=0.002)
    assert RadiusRetrieval(radius=0.002) != RadiusRetrieval(radius=0.003)
    assert RadiusRetrieval(radius=0.002).get_config() == {"name": "radius", "radius": 0.002}
    assert repr(CosineReuse(rho=0.5)) == "CosineReuse(rho=0.5, adaptation='none')"
    with pytest.raises(Exception, match="frozen"):
        RadiusRetrieval().params.radius = 2.0  # type: ignore[misc]
