"""The four paper metrics on hand-computed examples."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import casml
from casml import metrics

# two sampled trajectories (2 steps, 2-D) and their per-step mean
SAMPLED = np.array(
    [
        [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
        [[0.0, 2.0], [1.0, 2.0], [4.0, 2.0]],
    ]
)
MEAN = np.array([[0.0, 1.0], [1.0, 1.0], [3.0, 1.0]])
APPROX = np.array([[0.0, 1.0], [1.0, 3.0], [3.0, 4.0]])
ACTIONS = np.array([[1.0, 0.0], [1.0, 0.0]])


def test_position():
    # distances to the mean: 0, 2, 3
    assert metrics.position(APPROX, SAMPLED) == pytest.approx(5 / 3)


def test_delta():
    # mean deltas (1, 0), (2, 0); approx deltas (1, 2), (2, 1): errors 2 and 1
    assert metrics.delta(APPROX, SAMPLED) == pytest.approx(1.5)


def test_action():
    # sampled: ‖a − Δs‖ = 0, 1 → 0.5 ; approximated: ‖(0, −2)‖ = 2, ‖(−1, −1)‖ = √2
    expected = abs(0.5 - (2 + np.sqrt(2)) / 2)
    assert metrics.action(APPROX, SAMPLED, ACTIONS) == pytest.approx(expected)
    trajectory = casml.Trajectory(APPROX, ACTIONS)
    assert metrics.action(trajectory, SAMPLED) == pytest.approx(expected)


def test_minmax():
    # box per step: t0 x∈[0,0] y∈[0,2] (inside), t1 x∈[1,1] y∈[0,2]: (1,3) is outside,
    # ‖lo − s‖ = ‖(0,−3)‖ = 3, ‖hi − s‖ = ‖(0,−1)‖ = 1 → 1;  t2 x∈[2,4] y∈[0,2]: (3,4)
    # outside, ‖(−1,−4)‖ = √17, ‖(1,−2)‖ = √5 → √5
    assert metrics.minmax(APPROX, SAMPLED) == pytest.approx((0 + 1 + np.sqrt(5)) / 3)


def test_a_sampled_trajectory_inside_its_own_box_scores_zero_minmax():
    assert metrics.minmax(SAMPLED[0], SAMPLED) == 0.0
    assert metrics.position(MEAN, SAMPLED) == 0.0


def test_evaluate_accepts_trajectories():
    sampled = [casml.Trajectory(s, ACTIONS) for s in SAMPLED]
    result = metrics.evaluate(casml.Trajectory(APPROX, ACTIONS), sampled)
    assert list(result) == list(metrics.METRICS)
    assert result["position"] == pytest.approx(5 / 3)


def test_metric_inputs_are_checked():
    with pytest.raises(ValueError, match="approximated trajectory's shape"):
        metrics.position(APPROX[:2], SAMPLED)
    with pytest.raises(ValueError, match="actions is required"):
        metrics.action(APPROX, SAMPLED)
    with pytest.raises(ValueError, match="actions must have n_steps = 2 rows"):
        metrics.action(APPROX, SAMPLED, ACTIONS[:1])
    with pytest.raises(ValueError, match="sampled must be finite"):
        metrics.delta(APPROX, np.full_like(SAMPLED, np.nan))
    for metric in (metrics.position, metrics.delta, metrics.minmax):
        with pytest.raises(ValueError, match=r"approximated must hold at least 2 states"):
            metric(APPROX[:1], SAMPLED[:, :1])
    ragged = [SAMPLED[0], SAMPLED[1][:2]]
    with pytest.raises(ValueError, match=r"sampled must be a sequence of Trajectory or an array"):
        metrics.position(APPROX, ragged)


@settings(max_examples=60, deadline=None)
@given(
    data=arrays(
        np.float64,
        st.tuples(st.integers(1, 5), st.integers(2, 12), st.just(3)),
        elements=st.floats(-1, 1, width=32),
    ),
    approx=arrays(np.float64, (12, 3), elements=st.floats(-1, 1, width=32)),
)
def test_metric_invariants(data, approx):
    approx = approx[: data.shape[1]]
    actions = np.diff(data[0], axis=0)
    result = metrics.evaluate(approx, data, actions)
    assert all(v >= 0 for v in result.values())
    # |mean‖a − Δs_s‖ − mean‖a − Δs_a‖| <= mean‖Δs_s − Δs_a‖ (triangle inequality)
    assert result["action"] <= result["delta"] + 1e-12
    # a state clipped into the per-step box costs nothing
    lo, hi = data.min(axis=0), data.max(axis=0)
    assert metrics.minmax(np.clip(approx, lo, hi), data) == 0.0
