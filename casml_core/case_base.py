"""The transition case base: columnar storage of ⟨s, a, Δs⟩ cases."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from casml.neighbors import NeighborIndex

__all__ = ["CaseBase"]


class CaseBase:
    """Cases ``⟨s, a, Δs⟩`` stored as three columns that grow by amortised doubling.

    Appending never copies more than O(1) amortised data per case; the
    neighbour index over the states is updated incrementally, not rebuilt.

    Parameters
    ----------
    state_dim : int
        Dimension of a state ``s`` (and of ``Δs``).
    action_dim : int
        Dimension of an action ``a``.
    capacity : int, default=256
        Rows allocated up front.
    brute_force_threshold : int, default=4096
        Passed to :class:`casml.neighbors.NeighborIndex`.

    Attributes
    ----------
    states : ndarray of shape (n_cases, state_dim)
        Read-only view of the case states ``s``.
    actions : ndarray of shape (n_cases, action_dim)
        Read-only view of the actions ``a``.
    deltas : ndarray of shape (n_cases, state_dim)
        Read-only view of the state changes ``Δs = s' - s``.
    action_norms : ndarray of shape (n_cases,)
        Read-only view of ``‖a‖``, kept for cosine reuse.
    action_units : ndarray of shape (n_cases, action_dim)
        Read-only view of ``a / ‖a‖`` (zero for a zero action).
    index : NeighborIndex
        Euclidean index over ``states``.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int = 256,
        brute_force_threshold: int = 4096,
    ) -> None:
        if state_dim < 1 or action_dim < 1:
            raise ValueError(
                f"state_dim and action_dim must be >= 1, got {state_dim} and {action_dim}"
            )
        self.state_dim = state_dim
        self.action_dim = action_dim
        capacity = max(1, int(capacity))
        self._states = np.empty((capacity, state_dim))
        self._actions = np.empty((capacity, action_dim))
        self._deltas = np.empty((capacity, state_dim))
        self._sq = np.empty(capacity)
        self._action_norms = np.empty(capacity)
        self._action_units = np.empty((capacity, action_dim))
        self._n = 0
        self.index = NeighborIndex(state_dim, brute_force_threshold)

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        return (
            f"CaseBase(n_cases={self._n}, state_dim={self.state_dim}, action_dim={self.action_dim})"
        )

    @staticmethod
    def _view(column: NDArray, n: int) -> NDArray:
        view = column[:n]
        view.flags.writeable = False
        return view

    @property
    def states(self) -> NDArray:
        """Case states, shape (n_cases, state_dim), read-only."""
        return self._view(self._states, self._n)

    @property
    def actions(self) -> NDArray:
        """Case actions, shape (n_cases, action_dim), read-only."""
        return self._view(self._actions, self._n)

    @property
    def deltas(self) -> NDArray:
        """Case state changes, shape (n_cases, state_dim), read-only."""
        return self._view(self._deltas, self._n)

    @property
    def action_norms(self) -> NDArray:
        """Euclidean norms of the case actions, shape (n_cases,), read-only."""
        return self._view(self._action_norms, self._n)

    @property
    def action_units(self) -> NDArray:
        """Case actions scaled to unit norm (zero rows stay zero), shape (n_cases, action_dim)."""
        return self._view(self._action_units, self._n)

    def _grow(self, needed: int) -> None:
        capacity = len(self._sq)
        if needed <= capacity:
            return
        new_capacity = max(needed, 2 * capacity)
        for name in ("_states", "_actions", "_deltas", "_sq", "_action_norms", "_action_units"):
            old = getattr(self, name)
            new = np.empty((new_capacity, *old.shape[1:]))
            new[: self._n] = old[: self._n]
            setattr(self, name, new)

    def append(self, state: NDArray, action: NDArray, delta: NDArray) -> int:
        """Add one case; return its index.

        The arguments are trusted to be finite float arrays of the right
        shapes (the learner validates its inputs before calling this).
        """
        i = self._n
        self._grow(i + 1)
        self._states[i] = state
        self._actions[i] = action
        self._deltas[i] = delta
        self._sq[i] = state @ state
        norm = np.sqrt(action @ action)
        self._action_norms[i] = norm
        self._action_units[i] = action / norm if norm > 0 else 0.0
        self._n = i + 1
        self.index.sync(self._states, self._sq, self._n)
        return i
