"""Inputs the learner cannot use are refused at the entry points, naming the argument.

Coordinates beyond ~1e154 overflow squared distances (an ``IndexError`` in
ranking, scikit-learn's ``reg_covar`` error, an infinite metric); booleans and
numeric strings used to convert to floats silently (issue 12, item 9).
"""

from __future__ import annotations

import numpy as np
import pytest

import casml
from casml import metrics
from casml.backends import make_backend
from casml.errors import BackendUnavailable
from casml.learner.trajectory import MAX_MAGNITUDE

HUGE = 1e155


def _trajectory(scale: float = 1.0, n: int = 20) -> casml.Trajectory:
    rng = np.random.default_rng(0)
    actions = rng.normal(0.0, 0.01, (n, 3))
    states = np.vstack([np.zeros(3), np.cumsum(actions, axis=0)]) * scale
    return casml.Trajectory(states, actions)


@pytest.fixture(scope="module")
def model() -> casml.CASML:
    return casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}).fit([_trajectory()])


@pytest.mark.parametrize("which", ["states", "actions"])
@pytest.mark.parametrize("magnitude", [1e155, 1e200, -1e300])
def test_trajectory_refuses_overflowing_magnitudes(which: str, magnitude: float) -> None:
    good = _trajectory()
    arrays = {"states": good.states.copy(), "actions": good.actions.copy()}
    arrays[which][1, 2] = magnitude
    with pytest.raises(ValueError, match=rf"^{which} has a coordinate of magnitude"):
        casml.Trajectory(**arrays)


def test_trajectory_accepts_the_limit() -> None:
    states = np.array([[0.0, MAX_MAGNITUDE], [0.0, -MAX_MAGNITUDE]])
    assert casml.Trajectory(states, [[1.0]]).states[1, 1] == -MAX_MAGNITUDE


@pytest.mark.parametrize(
    ("value", "what"),
    [
        (np.ones((3, 2), dtype=bool), "booleans"),
        ([["0.1", "0.2"], ["0.3", "0.4"], ["0.5", "0.6"]], "text"),
        (np.ones((3, 2), dtype=object), "Python objects"),
        (np.ones((3, 2), dtype=complex), "complex"),
    ],
    ids=["bool", "str", "object", "complex"],
)
def test_trajectory_refuses_non_real_dtypes(value: object, what: str) -> None:
    with pytest.raises(ValueError, match=rf"^states must .*{what}"):
        casml.Trajectory(value, np.zeros((2, 1)))


def test_fit_refuses_huge_coordinates_before_scikit_learn() -> None:
    # Trajectory is the only way into fit; the message names the argument
    with pytest.raises(ValueError, match="states has a coordinate"):
        casml.CASML.paper().fit([_trajectory(scale=1e154 / 0.05)])


def test_observe_names_each_argument() -> None:
    m = casml.CASML.paper()
    for bad, name in [
        (([HUGE, 0, 0], [0, 0, 0], [0, 0, 0]), "state"),
        (([0, 0, 0], [HUGE, 0, 0], [0, 0, 0]), "action"),
        (([0, 0, 0], [0, 0, 0], [0, 0, HUGE]), "next_state"),
        (([True, False, True], [0, 0, 0], [0, 0, 0]), "state"),
        (([0, 0, 0], ["1", "0", "0"], [0, 0, 0]), "action"),
    ]:
        with pytest.raises(ValueError, match=rf"^{name} (has|must)"):
            m.observe(*bad)
    assert not hasattr(m, "case_base_")


@pytest.mark.parametrize(
    ("state", "action", "name"),
    [
        (np.array([HUGE, 0.0, 0.0]), np.zeros(3), "state"),
        (np.array([0.0, -1e200, 0.0]), np.zeros(3), "state"),
        (np.zeros(3), np.array([0.0, 0.0, HUGE]), "action"),
        ([True, False, False], np.zeros(3), "state"),
        (np.array(["0", "0", "0"]), np.zeros(3), "state"),
        (np.zeros(3), ["0.1", "0", "0"], "action"),
        (np.zeros(3), np.array([1, 0, 0], dtype=bool), "action"),
    ],
)
def test_successors_refuses(model: casml.CASML, state: object, action: object, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name} (has|must)"):
        model.successors(state, action)
    with pytest.raises(ValueError, match=rf"^{name}s (has|must)"):
        model.successors_batch([state], [action])


def test_successors_of_valid_input_unchanged(model: casml.CASML) -> None:
    s = np.array([0.001, 0.0, 0.0])
    a = np.array([0.01, 0.0, 0.0])
    fast = model.successors(s, a)
    slow = model.successors(s.tolist(), a.tolist())
    np.testing.assert_array_equal(fast.states, slow.states)
    np.testing.assert_array_equal(fast.probs, slow.probs)
    # integers are real numbers
    ints = model.successors(np.zeros(3, dtype=int), np.zeros(3, dtype=np.int32))
    np.testing.assert_array_equal(ints.states, model.successors(np.zeros(3), np.zeros(3)).states)


def test_evaluate_refuses_huge_inputs_instead_of_returning_inf() -> None:
    good = _trajectory()
    with pytest.raises(ValueError, match="approximated has a coordinate"):
        metrics.evaluate(good.states * 1e200, [good])
    with pytest.raises(ValueError, match="sampled has a coordinate"):
        metrics.evaluate(good, [good.states * 1e200])
    with pytest.raises(ValueError, match=r"sampled must be .* got booleans"):
        metrics.evaluate(good, [good.states > 0])
    with pytest.raises(ValueError, match="candidates has a coordinate"):
        metrics.energy_score([[1e200], [0.0]], [0.5, 0.5], [0.0])
    with pytest.raises(ValueError, match=r"candidates must be .* got text"):
        metrics.energy_score([["1"], ["0"]], [0.5, 0.5], [0.0])


@pytest.fixture
def backend():
    for name in ("mujoco", "pybullet"):
        try:
            b = make_backend(name)
        except BackendUnavailable:
            continue
        with b:
            yield b
        return
    pytest.skip("no simulator installed")


@pytest.mark.parametrize(
    "bad",
    [[True, False, False], np.array([1, 0, 0], dtype=bool), ["0.001", "0", "0"]],
    ids=["bool-list", "bool-array", "str"],
)
def test_step_refuses_non_real_dtypes(backend, bad) -> None:
    """A huge action is clipped (tests/test_backends.py); a boolean or a string is refused."""
    backend.reset(seed=5)
    command = backend.joint_command.copy()
    with pytest.raises(ValueError, match=r"^action must be a numeric array of real numbers"):
        backend.step(bad)
    assert np.array_equal(backend.joint_command, command)


# ------------------------------------------------------------- item 8: batch memory on the tree


@pytest.fixture(scope="module")
def wide_tree_model() -> tuple[casml.CASML, np.ndarray, np.ndarray]:
    """1,000 cases behind a KD-tree, a radius that retrieves every case for every query."""
    rng = np.random.default_rng(3)
    actions = rng.normal(size=(1000, 3))
    states = np.vstack([np.zeros(3), np.cumsum(0.001 * actions, axis=0)])
    model = casml.CASML.paper(
        retrieval={"name": "radius", "radius": 10.0},
        retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
        brute_force_threshold=64,
    ).fit([casml.Trajectory(states, actions)])
    assert model.case_base.index.uses_tree and len(model.case_base) == 1000
    return model, states[rng.integers(0, 1000, 1000)], rng.normal(size=(1000, 3))


def test_batch_on_a_tree_is_blocked_with_bounded_memory(wide_tree_model, monkeypatch) -> None:
    """A million retrieved pairs, few reused: the pairs never exist all at once."""
    import tracemalloc

    import casml.learner.model

    model, S, A = wide_tree_model
    monkeypatch.setattr(casml.learner.model, "_BATCH_PAIRS", 1 << 16)
    tracemalloc.start()
    try:
        batch = model.successors_batch(S, A)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert 0 < len(batch.cases) < 100_000  # reuse keeps a few percent of the 1e6 pairs
    assert peak < 20e6, f"peak {peak / 1e6:.0f} MB"  # unblocked: ~115 MB


@pytest.mark.parametrize("pairs", [1, 1500, 40_000])
def test_blocked_batch_is_bit_identical(wide_tree_model, monkeypatch, pairs: int) -> None:
    import casml.learner.model

    model, S, A = wide_tree_model
    S, A = S[:300], A[:300]
    whole = model.successors_batch(S, A)  # one block: 300 queries x 1000 cases < 2**20
    monkeypatch.setattr(casml.learner.model, "_BATCH_PAIRS", pairs)
    blocked = model.successors_batch(S, A)
    for field in ("states", "probs", "log_likelihoods", "cases", "offsets"):
        np.testing.assert_array_equal(getattr(blocked, field), getattr(whole, field))
