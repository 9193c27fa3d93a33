"""Run a policy (a fixed action sequence) on a backend: one episode or many.

Simulator-agnostic: any object following :class:`casml.backends.Backend`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .trajectory import Trajectory, as_finite_array

if TYPE_CHECKING:
    from casml.backends import Backend

__all__ = ["episode_seeds", "rollout", "sample_trajectories"]


def rollout(backend: Backend, actions: ArrayLike, seed: int | None) -> Trajectory:
    """Reset the backend and apply every action once: one sampled trajectory.

    Parameters
    ----------
    backend : Backend
        The simulated robot.
    actions : array-like of shape (n_steps, action_dim)
        The policy.
    seed : int or None
        Passed to ``backend.reset``; None continues the backend's generator.

    Returns
    -------
    Trajectory
        ``states`` of shape (n_steps + 1, state_dim) and the actions as the
        backend applied them (after clipping to its cap, when the backend
        reports them through ``last_action``, as every
        :class:`~casml.backends.BaseBackend` does).

    Raises
    ------
    ValueError
        If ``actions`` is not a finite (n_steps >= 1, action_dim) array.
    """
    return _run(backend, _check_actions(backend, actions), seed)


def _check_actions(backend: Backend, actions: ArrayLike) -> NDArray:
    """``actions`` as a finite float64 (n_steps >= 1, action_dim) array, or ValueError."""
    actions = as_finite_array(actions, "actions", 2, backend.action_dim)
    if actions.shape[0] < 1:
        raise ValueError("actions must hold at least one step, got shape (0, action_dim)")
    return actions


def _run(backend: Backend, actions: NDArray, seed: int | None) -> Trajectory:
    """:func:`rollout` for actions :func:`_check_actions` has accepted."""
    n_steps = actions.shape[0]
    states = np.empty((n_steps + 1, backend.state_dim))
    states[0] = backend.reset(seed=seed)
    step = backend.step
    if not hasattr(backend, "last_action"):
        for t in range(n_steps):
            states[t + 1] = step(actions[t])
        return Trajectory(states, actions.copy())
    applied = np.empty_like(actions)
    for t in range(n_steps):
        states[t + 1] = step(actions[t])
        applied[t] = backend.last_action
    return Trajectory(states, applied)


def episode_seeds(seed: int, n: int) -> list[int]:
    """The per-episode seeds :func:`sample_trajectories` uses.

    Episode ``i`` gets ``SeedSequence(seed).spawn(n)[i].generate_state(1, uint64)[0]``:
    independent streams, and the first ``k`` seeds are the same for every
    ``n >= k`` (asking for more episodes keeps the earlier ones).

    Parameters
    ----------
    seed : int
        Root seed, >= 0.
    n : int
        Number of episodes.

    Returns
    -------
    list of int
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    children = np.random.SeedSequence(int(seed)).spawn(int(n))
    return [int(child.generate_state(1, np.uint64)[0]) for child in children]


def sample_trajectories(
    backend: Backend, actions: ArrayLike, n: int, seed: int
) -> list[Trajectory]:
    """Sample ``n`` episodes of one policy, each from its own seed.

    Parameters
    ----------
    backend : Backend
        The simulated robot; reused for every episode.
    actions : array-like of shape (n_steps, action_dim)
        The policy.
    n : int
        Number of episodes.
    seed : int
        Root seed; episode ``i`` is reset with ``episode_seeds(seed, n)[i]``.

    Returns
    -------
    list of Trajectory
        One per episode, in order.

    Raises
    ------
    ValueError
        If ``actions`` is not a finite (n_steps >= 1, action_dim) array
        (checked once, before the first episode), or for a negative seed or n.
    """
    actions = _check_actions(backend, actions)  # once, not once per episode
    return [_run(backend, actions, s) for s in episode_seeds(seed, n)]
