"""rollout and sample_trajectories on the real MuJoCo backend."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

import casml
from casml.errors import BackendUnavailable
from casml.policies import scripted
from casml.rollout import episode_seeds, rollout, sample_trajectories


@pytest.fixture(scope="module")
def arm():
    try:
        backend = casml.make_backend("mujoco")
    except BackendUnavailable as exc:
        pytest.skip(str(exc))
    yield backend
    backend.close()


def test_rollout_shapes_and_clipped_actions(arm) -> None:
    actions = scripted("circle")[:30].copy()
    actions[3] = [0.01, 0.0, 0.0]  # over the cap
    trajectory = rollout(arm, actions, seed=0)
    assert isinstance(trajectory, casml.Trajectory)
    assert trajectory.states.shape == (31, 3)
    assert trajectory.actions.shape == (30, 3)
    np.testing.assert_allclose(trajectory.actions[3], [0.004, 0.0, 0.0])
    np.testing.assert_array_equal(np.delete(trajectory.actions, 3, 0), np.delete(actions, 3, 0))


def test_rollout_repeats_bit_for_bit(arm) -> None:
    actions = scripted("wave")
    a = rollout(arm, actions, seed=3)
    b = rollout(arm, actions, seed=3)
    assert np.array_equal(a.states, b.states)


def test_rollout_validates_actions(arm) -> None:
    with pytest.raises(ValueError, match="actions"):
        rollout(arm, np.zeros((5, 2)), seed=0)
    with pytest.raises(ValueError, match="finite"):
        rollout(arm, np.full((5, 3), np.nan), seed=0)
    with pytest.raises(ValueError, match="at least one step"):
        rollout(arm, np.zeros((0, 3)), seed=0)


def test_sample_trajectories_validates_before_any_episode(arm) -> None:
    arm.reset(seed=4)
    arm.step([0.001, 0.0, 0.0])
    before = arm.effector_position()
    for bad, match in ((np.zeros((0, 3)), "at least one step"), (np.zeros((4, 2)), "actions")):
        with pytest.raises(ValueError, match=match):
            sample_trajectories(arm, bad, 3, seed=0)
    assert np.array_equal(arm.effector_position(), before)  # never reset
    assert sample_trajectories(arm, scripted("lift"), 0, seed=0) == []


def test_rollout_module_is_a_plain_module() -> None:
    """casml.rollout is the function; the submodule is an ordinary, non-callable module."""
    module = sys.modules["casml.rollout"]
    assert type(module) is types.ModuleType
    assert not callable(module)
    assert casml.rollout is module.rollout is rollout


def test_episode_seeds_rule() -> None:
    seeds = episode_seeds(5, 4)
    expected = [int(c.generate_state(1, np.uint64)[0]) for c in np.random.SeedSequence(5).spawn(4)]
    assert seeds == expected
    assert episode_seeds(5, 2) == seeds[:2]  # prefix-stable
    assert len(set(seeds)) == 4
    with pytest.raises(ValueError, match="seed"):
        episode_seeds(-1, 2)


def test_sample_trajectories_deterministic_and_distinct(arm) -> None:
    actions = scripted("lift")
    first = sample_trajectories(arm, actions, 5, seed=9)
    again = sample_trajectories(arm, actions, 5, seed=9)
    assert len(first) == 5
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a.states, b.states)
    finals = np.array([t.states[-1] for t in first])
    assert np.std(finals, axis=0).max() > 1e-4  # the episodes differ
    single = rollout(arm, actions, episode_seeds(9, 5)[2])
    assert np.array_equal(single.states, first[2].states)
