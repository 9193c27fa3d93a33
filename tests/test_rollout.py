"""rollout and sample_trajectories on the real MuJoCo backend."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

import casml
from casml.errors import BackendUnavailable
from casml.policies.nao import scripted
from casml.sources.simulation import episode_seeds, policy_rng, rollout, sample_trajectories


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
    module = sys.modules["casml.sources.simulation"]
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


# --------------------------------------------------------------------------- policies


def test_an_action_sequence_runs_as_its_array_bit_for_bit(arm) -> None:
    actions = scripted("lift")
    sequence = casml.policies.ActionSequence(actions)
    assert np.array_equal(rollout(arm, sequence, 2).states, rollout(arm, actions, 2).states)
    by_array = sample_trajectories(arm, actions, 3, seed=1)
    by_policy = sample_trajectories(arm, sequence, 3, seed=1)
    for a, b in zip(by_array, by_policy, strict=True):
        assert np.array_equal(a.states, b.states) and np.array_equal(a.actions, b.actions)


def test_a_closed_loop_policy_sees_each_state_and_is_seeded(arm) -> None:
    target = arm.reset(seed=0) + np.array([0.0, 0.02, 0.02])
    seen = []

    def towards(state, t, rng):
        seen.append(state.copy())
        assert not state.flags.writeable  # the record cannot be edited through it
        return 0.3 * (target - state) + 1e-4 * rng.standard_normal(3)

    policy = casml.policies.FunctionPolicy(towards, 3)
    with pytest.raises(ValueError, match=r"has no n_steps.*pass n_steps"):
        rollout(arm, policy, 0)
    first = rollout(arm, policy, 0, n_steps=40)
    assert first.n_steps == 40 and len(seen) == 40
    np.testing.assert_array_equal(np.array(seen), first.states[:-1])
    assert np.linalg.norm(first.states[-1] - target) < 0.004  # it steers there
    assert np.abs(first.actions).max() <= 0.004 + 1e-12  # the applied (clipped) actions
    again = rollout(arm, policy, 0, n_steps=40)
    assert np.array_equal(first.states, again.states)  # one seed, policy draws included
    episodes = sample_trajectories(arm, policy, 2, seed=5, n_steps=10)
    single = rollout(arm, policy, episode_seeds(5, 2)[1], n_steps=10)
    assert np.array_equal(episodes[1].states, single.states)
    # policy_rng: independent of the backend's stream, one per seed
    assert policy_rng(3).random() == policy_rng(3).random() != policy_rng(4).random()


def test_policy_dimension_and_length_are_checked(arm) -> None:
    two = casml.policies.FunctionPolicy(lambda s, t, rng: np.zeros(2), 2, n_steps=3)
    with pytest.raises(ValueError, match="action_dim 2 differs from the backend's 3"):
        rollout(arm, two, 0)
    three = casml.policies.FunctionPolicy(lambda s, t, rng: np.zeros(3), 3, n_steps=3)
    with pytest.raises(ValueError, match="n_steps=4 contradicts the policy's n_steps=3"):
        rollout(arm, three, 0, n_steps=4)
    bad = casml.policies.FunctionPolicy(lambda s, t, rng: np.full(3, np.nan), 3, n_steps=3)
    with pytest.raises(ValueError, match="at step 0: action must be finite"):
        rollout(arm, bad, 0)


def test_backend_source_samples_like_sample_trajectories() -> None:
    import functools

    factory = functools.partial(casml.make_backend, "mujoco")
    try:
        source = casml.BackendSource(factory, scripted("circle")[:20])
        meta = source.metadata
    except BackendUnavailable as exc:
        pytest.skip(str(exc))
    assert isinstance(source, casml.TrajectorySource)
    assert meta.action_names == ("dx", "dy", "dz") and meta.action_is_displacement
    episodes = source.sample(3, seed=4)
    with casml.make_backend("mujoco") as other:
        expected = sample_trajectories(other, scripted("circle")[:20], 3, seed=4)
    for a, b in zip(episodes, expected, strict=True):
        assert np.array_equal(a.states, b.states)
    backend = source.backend
    source.close()
    source.close()
    with pytest.raises(RuntimeError, match="closed"):
        backend.reset(seed=0)
    with pytest.raises(RuntimeError, match="the source is closed"):
        source.sample(1, seed=0)
