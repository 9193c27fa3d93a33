"""Every state a model observed, episode after episode.

The learner keeps them for two reasons: the scorer (the paper's HMM) is
fitted to the observed state sequences, and the first state of each episode
is ``D``, the initial states ``sample_initial`` draws from.  The states grow
in one array by amortised doubling, never one ``vstack`` per state.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["ObservedEpisodes"]


class ObservedEpisodes:
    """The observed states of a model, as consecutive episodes.

    Parameters
    ----------
    state_dim : int
        The dimension of a state.
    capacity : int, default=256
        Rows allocated before the first doubling.

    Attributes
    ----------
    states : ndarray of shape (n_observed, state_dim)
        Every observed state, episode after episode (a read-only view).
    lengths : ndarray of shape (n_episodes,)
        The number of states of each episode (each >= 1).
    """

    def __init__(self, state_dim: int, capacity: int = 256) -> None:
        self._states = np.empty((max(capacity, 1), state_dim))
        self._n = 0
        self._lengths: list[int] = []

    @classmethod
    def from_arrays(cls, states: NDArray, lengths: NDArray) -> ObservedEpisodes:
        """Episodes from their concatenated states and their lengths (a saved model's).

        Parameters
        ----------
        states : ndarray of shape (n_observed, state_dim)
        lengths : ndarray of shape (n_episodes,)
            Positive integers summing to ``n_observed``.

        Returns
        -------
        ObservedEpisodes

        Raises
        ------
        ValueError
            If the lengths do not split ``states`` into non-empty episodes.
        """
        lengths = np.asarray(lengths)
        if lengths.ndim != 1 or (lengths < 1).any() or int(lengths.sum()) != len(states):
            raise ValueError(
                f"lengths must be positive and sum to the {len(states)} states, got {lengths}"
            )
        episodes = cls(states.shape[1], capacity=max(len(states), 256))
        episodes._states[: len(states)] = states
        episodes._n = len(states)
        episodes._lengths = [int(x) for x in lengths]
        return episodes

    def __len__(self) -> int:
        return self._n

    @property
    def states(self) -> NDArray:
        """Every observed state, shape (n_observed, state_dim), read-only."""
        view = self._states[: self._n]
        view.flags.writeable = False
        return view

    @property
    def lengths(self) -> NDArray:
        """The number of states of each episode, shape (n_episodes,)."""
        return np.asarray(self._lengths, dtype=np.int64)

    @property
    def n_episodes(self) -> int:
        """The number of episodes started."""
        return len(self._lengths)

    @property
    def last(self) -> NDArray | None:
        """The last observed state (what a continuing experience starts from), or None."""
        return self._states[self._n - 1].copy() if self._n else None

    def initial_states(self) -> NDArray:
        """``D``: the first state of each episode, shape (n_episodes, state_dim)."""
        lengths = self.lengths
        firsts = self._states[np.cumsum(lengths) - lengths]
        firsts.flags.writeable = False
        return firsts

    def start(self, state: NDArray) -> None:
        """Begin an episode at a state.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            Its first state (copied).
        """
        self._append(state[None])
        self._lengths.append(1)

    def extend(self, states: NDArray) -> None:
        """Continue the last episode with more states.

        Parameters
        ----------
        states : ndarray of shape (n_states, state_dim)
            The next states, in order (copied).
        """
        self._append(states)
        self._lengths[-1] += len(states)

    def _append(self, states: NDArray) -> None:
        n = self._n + len(states)
        if n > len(self._states):
            grown = np.empty((max(n, 2 * len(self._states)), self._states.shape[1]))
            grown[: self._n] = self._states[: self._n]
            self._states = grown
        self._states[self._n : n] = states
        self._n = n
