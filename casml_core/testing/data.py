"""Small known data sets the checks learn from."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from casml.learner.trajectory import Trajectory

if TYPE_CHECKING:
    pass

__all__ = ["toy_trajectories"]


def toy_trajectories(
    state_dim: int = 3,
    action_dim: int = 3,
    *,
    n_episodes: int = 4,
    n_steps: int = 25,
    seed: int = 0,
    lengths: Sequence[int] | None = None,
) -> list[Trajectory]:
    """Small known-dynamics episodes of any dimensions, for conformance checks.

    One smooth action sequence for every episode (norms 0.2–0.4 mm, like the
    paper's one policy repeated); ``s_{t+1} = s_t + E a_t + ε``, with ``E``
    the rectangular identity (``state_dim × action_dim``) and ``ε`` 20 µm
    Gaussian noise; starts 0.1 mm apart.  In metres, dense enough for
    CASML's default 1 mm retrieval radius to find cases.

    Parameters
    ----------
    state_dim : int, default=3
        Length of a state vector.
    action_dim : int, default=3
        Length of an action vector.
    n_episodes : int, default=4
        Number of episodes.
    n_steps : int, default=25
        Steps of each episode (when ``lengths`` is None).
    seed : int, default=0
        Seed of every draw.
    lengths : sequence of int or None, default=None
        Steps of each episode, one per episode (episodes of different
        lengths); overrides ``n_episodes`` and ``n_steps``.

    Returns
    -------
    list of Trajectory
        The episodes.
    """
    rng = np.random.default_rng(seed)
    steps = [n_steps] * n_episodes if lengths is None else [int(k) for k in lengths]
    longest = max(steps)
    direction = np.cumsum(rng.uniform(-0.3, 0.3, (longest, action_dim)), axis=0)
    direction = np.cos(direction + rng.uniform(0, 2 * np.pi, action_dim))
    norms = rng.uniform(2e-4, 4e-4, longest)
    actions = norms[:, None] * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    effect = np.eye(state_dim, action_dim)
    start = np.linspace(0.1, 0.3, state_dim)
    episodes = []
    for k in steps:
        states = np.empty((k + 1, state_dim))
        states[0] = start + 1e-4 * rng.standard_normal(state_dim)
        noise = 2e-5 * rng.standard_normal((k, state_dim))
        for t in range(k):
            states[t + 1] = states[t] + effect @ actions[t] + noise[t]
        episodes.append(Trajectory(states, actions[:k]))
    return episodes
