"""Synthetic data sets: a known-dynamics stand-in for a robot, for tests, demos and benchmarks."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from casml.learner.trajectory import Trajectory

__all__ = ["smooth_actions", "synthetic_benchmark"]


def smooth_actions(
    n_steps: int,
    random_state: np.random.RandomState,
    *,
    min_norm: float = 0.002,
    max_norm: float = 0.004,
    turn: float = 0.3,
) -> NDArray:
    """A 3-D action sequence whose direction turns slowly.

    The azimuth and elevation are each a running sum of ``uniform(-turn, turn)``
    draws (radians); the norms are ``uniform(min_norm, max_norm)`` (metres).
    A slowly turning direction mimics a smooth end-effector policy, so nearby
    cases have similar actions, as on the robot.

    Parameters
    ----------
    n_steps : int
        Number of actions.
    random_state : numpy.random.RandomState
        Source of the draws (a legacy ``RandomState`` so that the benchmark's
        draws are reproducible across NumPy versions).
    min_norm : float, default=0.002
        Smallest action norm, metres.
    max_norm : float, default=0.004
        Largest action norm, metres.
    turn : float, default=0.3
        Half-width of each step's azimuth and elevation increments, radians.

    Returns
    -------
    ndarray of shape (n_steps, 3)
        The actions, metres.
    """
    azimuth = np.cumsum(random_state.uniform(-turn, turn, n_steps))
    elevation = np.cumsum(random_state.uniform(-turn, turn, n_steps))
    norms = random_state.uniform(min_norm, max_norm, n_steps)
    direction = np.column_stack(
        [
            np.cos(azimuth) * np.cos(elevation),
            np.sin(azimuth) * np.cos(elevation),
            np.sin(elevation),
        ]
    )
    return norms[:, None] * direction


def synthetic_benchmark(
    n_train: int = 50,
    n_states: int = 100,
    *,
    noise: float = 0.0005,
    start: tuple[float, float, float] = (0.2, 0.1, 0.4),
    seed: int = 0,
) -> tuple[list[Trajectory], Trajectory]:
    """The synthetic benchmark of docs/performance.md: noisy integration of one smooth policy.

    Every trajectory starts at ``start`` plus ``N(0, noise)`` per axis and
    follows ``s_{t+1} = s_t + a_t + N(0, noise)`` (metres).  The draws come
    from ``numpy.random.RandomState(seed)`` in this order: the action
    sequence (azimuth increments, elevation increments, norms), then each
    trajectory's start noise and step noise.

    Parameters
    ----------
    n_train : int, default=50
        Training trajectories.
    n_states : int, default=100
        States per trajectory (``n_states - 1`` actions): 50 × 99 = 4,950
        experiences by default.
    noise : float, default=0.0005
        Standard deviation of the start and per-step noise, metres.
    start : tuple of float, default=(0.2, 0.1, 0.4)
        Nominal start state, metres.
    seed : int, default=0
        Seed of the ``numpy.random.RandomState`` every draw comes from.

    Returns
    -------
    train : list of Trajectory
        ``n_train`` trajectories.
    held_out : Trajectory
        One more trajectory of the same policy, for queries.
    """
    rs = np.random.RandomState(seed)
    actions = smooth_actions(n_states - 1, rs)
    trajectories = []
    for _ in range(n_train + 1):
        s0 = np.asarray(start, dtype=float) + rs.normal(0.0, noise, 3)
        steps = actions + rs.normal(0.0, noise, actions.shape)
        states = np.vstack([s0, s0 + np.cumsum(steps, axis=0)])
        trajectories.append(Trajectory(states, actions))
    return trajectories[:n_train], trajectories[n_train]
