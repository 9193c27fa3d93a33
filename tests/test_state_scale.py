"""Retrieval's per-dimension ``state_scale``: distances measured in ``s / state_scale``."""

from __future__ import annotations

import numpy as np
import pytest

import casml
from casml.datasets import synthetic_benchmark
from casml.errors import ConfigError
from casml.learner.case_base import CaseBase
from casml.learner.neighbors import NeighborIndex
from casml.plugins.strategies import KNNRetrieval, RadiusRetrieval

KEEP_ALL = {"name": "casml", "tau": 0.0, "sigma": 0.0}
ANY_ACTION = {"name": "cosine", "rho": -1.0}

# A position (m) and a velocity (m/s), all dyadic, so that dividing by the scale
# (2**-6 m, 2**-1 m/s) is exact and the scaled distances below are exact too.
STATES = np.array([[0.0, 0.0], [2**-6, 0.0], [0.0, 2**-2], [2**-5, 2**-3]])
SCALE = [2**-6, 2**-1]
QUERY = np.array([0.0, 2**-3])
# scaled: cases (0, 0), (1, 0), (0, 0.5), (2, 0.25); query (0, 0.25)
# squared distances 0.0625, 1.0625, 0.0625, 4: cases 0 and 2 tie at distance 0.25.
# Unscaled, case 3 is the nearest (0.03125 m against 0.125 for cases 0 and 2).


def case_base(states, scale=None, threshold=16384):
    cb = CaseBase(states.shape[1], 2, capacity=1, brute_force_threshold=threshold)
    for s in states:
        cb.append(s, np.ones(2), np.zeros(states.shape[1]))
    retrieval = KNNRetrieval(state_scale=scale)
    cb.update_state_scale(retrieval, states, final=True)
    return cb


@pytest.mark.parametrize("threshold", [16384, 2])  # the scan; a KD-tree over a prefix
def test_neighbours_in_scaled_coordinates_by_hand(threshold):
    plain, scaled = case_base(STATES, threshold=threshold), case_base(STATES, SCALE, threshold)
    assert plain.state_scale is None
    np.testing.assert_array_equal(scaled.state_scale, SCALE)
    assert KNNRetrieval(k=1).retrieve(plain, QUERY).tolist() == [3]
    assert KNNRetrieval(k=1).retrieve(scaled, QUERY).tolist() == [0]  # tie with 2: lower index
    assert KNNRetrieval(k=3).retrieve(scaled, QUERY).tolist() == [0, 2, 1]
    # the radius is in scaled units, inclusive: exactly 0.25 finds the tied pair
    assert RadiusRetrieval(radius=0.25).retrieve(scaled, QUERY).tolist() == [0, 2]
    assert RadiusRetrieval(radius=np.nextafter(0.25, 0)).retrieve(scaled, QUERY).tolist() == []
    assert RadiusRetrieval(radius=0.25).retrieve(plain, QUERY).tolist() == [0, 1, 2, 3]
    # the stored states keep their own units
    np.testing.assert_array_equal(scaled.states, STATES)


def test_learner_retrieves_in_scaled_coordinates():
    actions = np.full((3, 2), 0.001)
    episode = casml.Trajectory(STATES, actions)
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 1, "state_scale": SCALE},
        reuse=ANY_ACTION,
        retention=KEEP_ALL,
    ).fit([episode])
    assert len(model.case_base) == 3
    assert model.successors(QUERY, actions[0]).cases.tolist() == [0]
    plain = casml.CASML.paper(
        retrieval={"name": "knn", "k": 1}, reuse=ANY_ACTION, retention=KEEP_ALL
    )
    assert plain.fit([episode]).successors(STATES[3], actions[0]).cases.tolist() == [1]


def test_index_scale_is_applied_to_points_added_before_and_after_it():
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, size=(60, 3))
    scale = np.array([0.5, 2.0, 0.125])
    early = NeighborIndex(3, capacity=1)
    for p in points[:30]:
        early.add(p)
    early.set_scale(scale, points[:30])
    for p in points[30:]:
        early.add(p)
    late = NeighborIndex(3, capacity=1)
    late.set_scale(scale, points[:0])
    for p in points:
        late.add(p)
    for q in rng.uniform(-1, 1, size=(20, 3)):
        np.testing.assert_array_equal(early.nearest(q, 4), late.nearest(q, 4))
        np.testing.assert_array_equal(early.within(q, 0.8), late.within(q, 0.8))
        d = np.sqrt((((points - q) / scale) ** 2).sum(axis=1))
        np.testing.assert_array_equal(early.within(q, 0.8), np.flatnonzero(d <= 0.8))


@pytest.fixture(scope="module")
def data():
    return synthetic_benchmark(n_train=8, n_states=30)


@pytest.mark.parametrize("retrieval", [{"name": "knn", "k": 4}, {"name": "radius", "radius": 0.3}])
def test_standardize_equals_the_explicit_scale_of_the_std(data, retrieval):
    train, held = data
    states = np.vstack([t.states for t in train])
    std = np.std(states, axis=0)
    # every case kept: retention's decisions cannot depend on the provisional scale
    standardized = casml.CASML.paper(
        retrieval={**retrieval, "state_scale": "standardize"}, retention=KEEP_ALL
    ).fit(train)
    explicit = casml.CASML.paper(
        retrieval={**retrieval, "state_scale": std.tolist()}, retention=KEEP_ALL
    )
    explicit.fit(train)
    # the first query fixes the scale: the std of every state fit saw
    for model in (standardized, explicit):
        model.successors(held.states[0], held.actions[0])
        np.testing.assert_array_equal(model.case_base.state_scale, std)
    for s, a in zip(held.states[:-1], held.actions, strict=True):
        one, other = standardized.successors(s, a), explicit.successors(s, a)
        np.testing.assert_array_equal(one.cases, other.cases)
        np.testing.assert_array_equal(one.probs, other.probs)


@pytest.mark.parametrize("retrieval", [{"name": "radius", "radius": 0.5}, {"name": "knn", "k": 3}])
def test_fit_fixes_the_standardized_scale_before_retention(data, retrieval):
    """Retention during fit already sees the final scale: the same cases as the explicit list."""
    train, _ = data
    std = np.std(np.vstack([t.states for t in train]), axis=0)
    retention = {"name": "casml", "tau": 0.5, "sigma": 0.002}
    standardized = casml.CASML.paper(
        retrieval={**retrieval, "state_scale": "standardize"}, retention=retention
    ).fit(train)
    explicit = casml.CASML.paper(
        retrieval={**retrieval, "state_scale": std.tolist()}, retention=retention
    ).fit(train)
    assert not standardized.case_base.state_scale_pending
    np.testing.assert_array_equal(standardized.case_base.state_scale, std)
    np.testing.assert_array_equal(standardized.case_base.states, explicit.case_base.states)


def test_standardize_gives_a_constant_dimension_scale_one():
    states = np.column_stack([np.linspace(0, 0.1, 11), np.full(11, 3.0)])
    model = casml.CASML.paper(retrieval={"name": "knn", "state_scale": "standardize"})
    model.fit([casml.Trajectory(states, np.full((10, 2), 0.01))])
    model.successors(states[0], np.full(2, 0.01))
    np.testing.assert_array_equal(model.case_base.state_scale, [np.std(states[:, 0]), 1.0])


def test_standardize_in_an_observe_stream_is_fixed_at_the_first_query(data):
    train, _ = data
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 3, "state_scale": "standardize"})
    first = train[0]
    for t in range(len(first.actions)):
        model.observe(first.states[t], first.actions[t], first.states[t + 1])
        # while learning, a provisional estimate from the states observed so far
        assert model.case_base.state_scale is not None or len(model.case_base) < 2
    model.successors(first.states[0], first.actions[0])
    fixed = model.case_base.state_scale.copy()
    np.testing.assert_array_equal(fixed, np.std(first.states, axis=0))
    second = train[1]
    for t in range(len(second.actions)):
        model.observe(second.states[t], second.actions[t], second.states[t + 1])
    model.successors(second.states[0], second.actions[0])
    np.testing.assert_array_equal(model.case_base.state_scale, fixed)
    refit = casml.CASML.paper(retrieval={"name": "knn", "k": 3, "state_scale": "standardize"})
    refit.fit(train[:2]).successors(first.states[0], first.actions[0])
    both = np.std(np.vstack([first.states, second.states]), axis=0)
    np.testing.assert_array_equal(refit.case_base.state_scale, both)


@pytest.mark.parametrize("threshold", [16384, 64])  # 64: batches served by the KD-tree
@pytest.mark.parametrize(
    "retrieval",
    [
        {"name": "knn", "k": 5, "state_scale": [0.01, 0.02, 0.005]},
        {"name": "radius", "radius": 1.5, "state_scale": "standardize"},
        {"name": "radius", "radius": 0.6, "state_scale": [0.01, 0.02, 0.005]},
    ],
)
def test_batch_equals_single_queries_with_a_scale(data, retrieval, threshold):
    train, held = data
    model = casml.CASML.paper(
        retrieval=retrieval, retention=KEEP_ALL, brute_force_threshold=threshold
    ).fit(train)
    assert model.case_base.index.uses_tree == (threshold < len(model.case_base))
    S, A = held.states[:-1], held.actions
    batch = model.successors_batch(S, A)  # the first query: fixes a standardized scale
    found = 0
    for q in range(len(S)):
        single = model.successors(S[q], A[q])
        np.testing.assert_array_equal(batch[q].cases, single.cases)
        np.testing.assert_allclose(batch[q].probs, single.probs, atol=1e-12)
        found += len(single)
    assert found > len(S)


def test_a_wrong_length_names_the_parameter_and_both_lengths(data):
    train, _ = data
    model = casml.CASML.paper(retrieval={"name": "knn", "state_scale": [1.0, 2.0]})
    with pytest.raises(ConfigError, match=r"retrieval\.state_scale.*3 scales.*state_dim=3.*got 2"):
        model.fit(train)
    assert not hasattr(model, "case_base_")  # rejected before anything was learned
    with pytest.raises(ConfigError, match=r"retrieval\.state_scale"):
        RadiusRetrieval(state_scale=[1.0] * 4).validate_dimensions(3, 3)


@pytest.mark.parametrize(
    "value", ["std", [], [1.0, 0.0, 1.0], [1.0, -2.0, 1.0], [True, 1.0, 1.0], ["1", 1, 1], 5.0]
)
def test_bad_scales_are_config_errors(value):
    with pytest.raises(ConfigError, match=r"retrieval\.state_scale") as info:
        KNNRetrieval(state_scale=value)
    assert [issue.path for issue in info.value.errors] == ["retrieval.state_scale"]


def test_configs_round_trip_and_leave_out_the_default():
    assert KNNRetrieval().get_config() == {"name": "knn", "k": 5}  # as before the option
    assert KNNRetrieval(k=2, state_scale="standardize").get_config() == {
        "name": "knn",
        "k": 2,
        "state_scale": "standardize",
    }
    scaled = RadiusRetrieval(radius=0.5, state_scale=np.array([1, 2.5]))
    assert scaled.get_config()["state_scale"] == (1.0, 2.5)
    assert scaled.params.model_dump(mode="json")["state_scale"] == [1.0, 2.5]
    assert (
        RadiusRetrieval(**{k: v for k, v in scaled.get_config().items() if k != "name"}) == scaled
    )
    model = casml.CASML.from_config({"retrieval": scaled.get_config()})
    assert model.get_config()["retrieval"] == scaled.get_config()
