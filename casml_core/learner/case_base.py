"""The transition case base: columnar storage of ⟨s, a, Δs⟩ cases."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from casml.learner.neighbors import NeighborIndex

__all__ = ["CaseBase", "action_norms"]

# CaseBase.take gathers whole rows for up to this many cases (less overhead), and
# only the column's values for more (less memory: a batch gathers millions).
_GATHER_ROWS_UP_TO = 64


class CaseBase:
    """Cases ``⟨s, a, Δs⟩`` in columns that grow by amortised doubling.

    Each case is one row ``[s | Δs | a]`` of a preallocated array.
    Appending copies O(1) amortised data per case, and
    the neighbour index over the states is updated incrementally, never
    rebuilt per insert.

    Parameters
    ----------
    state_dim : int
        Dimension of a state ``s`` (and of ``Δs``).
    action_dim : int
        Dimension of an action ``a``.
    capacity : int, default=256
        Rows allocated up front.
    brute_force_threshold : int, default=16384
        Passed to :class:`casml.learner.neighbors.NeighborIndex`.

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
        Euclidean index over ``states`` (over ``states / state_scale`` when
        retrieval sets a scale).
    state_scale : ndarray of shape (state_dim,) or None
        Read-only: the per-dimension divisor of states in retrieval's
        distances (:meth:`update_state_scale`).
    state_scale_pending : bool
        Whether the scale may still change; False once it is fixed.
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int = 256,
        brute_force_threshold: int = 16384,
    ) -> None:
        if state_dim < 1 or action_dim < 1:
            raise ValueError(
                f"state_dim and action_dim must be >= 1, got {state_dim} and {action_dim}"
            )
        self.state_dim = state_dim
        self.action_dim = action_dim
        capacity = max(1, int(capacity))
        self._rows = np.empty((capacity, 2 * state_dim + action_dim))
        self._action_norms = np.empty(capacity)
        self._action_units = np.empty((capacity, action_dim))
        self._n = 0
        d = state_dim
        self._row_columns = {
            "states": slice(0, d),
            "deltas": slice(d, 2 * d),
            "actions": slice(2 * d, None),
        }
        self._readonly: dict[str, NDArray] = {}
        self._make_readonly_views()
        self.index = NeighborIndex(state_dim, brute_force_threshold, capacity)
        # retrieval's per-dimension state scale: settled (fixed for good) or not yet
        self.state_scale_pending = True
        self._scale_count = 0  # observed states behind the current provisional scale

    @classmethod
    def from_arrays(
        cls,
        states: NDArray,
        actions: NDArray,
        deltas: NDArray,
        *,
        action_norms: NDArray | None = None,
        state_scale: NDArray | None = None,
        state_scale_pending: bool = False,
        scale_count: int = 0,
        brute_force_threshold: int = 16384,
    ) -> CaseBase:
        """A case base holding given cases, built in O(n_cases) vectorised work.

        Equal to appending the cases one by one with :meth:`append` (same
        rows, same unit actions), then setting the scale: what a saved model
        restores.  Every query path is exact, so where the neighbour index's
        KD-tree starts does not change an answer.

        Parameters
        ----------
        states, deltas : ndarray of shape (n_cases, state_dim)
        actions : ndarray of shape (n_cases, action_dim)
        action_norms : ndarray of shape (n_cases,), optional
            ``‖a‖`` of each case as it was computed when learned (so cosine
            reuse is bit for bit the same on any machine); default: computed
            here, vectorised (it may differ from :meth:`append`'s in the last bit).
        state_scale : ndarray of shape (state_dim,), optional
            Retrieval's per-dimension divisor of states (:attr:`state_scale`).
        state_scale_pending : bool, default=False
            Whether the scale may still change (:attr:`state_scale_pending`).
        scale_count : int, default=0
            The number of observed states behind a provisional scale
            (:attr:`scale_count`).
        brute_force_threshold : int, default=16384
            As for the constructor.

        Returns
        -------
        CaseBase
        """
        n, d = states.shape
        cb = cls(
            d, actions.shape[1], capacity=max(n, 256), brute_force_threshold=brute_force_threshold
        )
        rows = cb._rows
        rows[:n, :d] = states
        rows[:n, d : 2 * d] = deltas
        rows[:n, 2 * d :] = actions
        if action_norms is None:
            action_norms = np.sqrt(np.einsum("ij,ij->i", actions, actions))
        cb._action_norms[:n] = action_norms
        units = cb._action_units[:n]
        units[:] = 0.0
        np.divide(actions, action_norms[:, None], out=units, where=action_norms[:, None] > 0)
        cb._n = n
        cb.index.rebuild(cb.states)
        if state_scale is not None:
            cb.index.set_scale(state_scale, cb.states)
        cb.state_scale_pending = bool(state_scale_pending)
        cb._scale_count = int(scale_count)
        return cb

    @property
    def scale_count(self) -> int:
        """The number of observed states behind the current provisional state scale."""
        return self._scale_count

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        return (
            f"CaseBase(n_cases={self._n}, state_dim={self.state_dim}, action_dim={self.action_dim})"
        )

    def _make_readonly_views(self) -> None:
        """Read-only views of every column over the whole capacity (remade on growth).

        The public properties slice these to ``n_cases`` rows: a slice of a
        read-only view is read-only, so no per-insert cache has to be rebuilt.
        """
        views = {
            **{name: self._rows[:, columns] for name, columns in self._row_columns.items()},
            "action_norms": self._action_norms[:],
            "action_units": self._action_units[:],
        }
        for view in views.values():
            view.flags.writeable = False
        self._readonly = views

    def _view(self, name: str) -> NDArray:
        """A read-only view of the first ``n_cases`` rows of a column."""
        return self._readonly[name][: self._n]

    @property
    def states(self) -> NDArray:
        """Case states, shape (n_cases, state_dim), read-only."""
        return self._view("states")

    @property
    def deltas(self) -> NDArray:
        """Case state changes, shape (n_cases, state_dim), read-only."""
        return self._view("deltas")

    @property
    def actions(self) -> NDArray:
        """Case actions, shape (n_cases, action_dim), read-only."""
        return self._view("actions")

    @property
    def action_norms(self) -> NDArray:
        """Euclidean norms of the case actions, shape (n_cases,), read-only."""
        return self._view("action_norms")

    @property
    def action_units(self) -> NDArray:
        """Case actions scaled to unit norm (zero rows stay zero), shape (n_cases, action_dim)."""
        return self._view("action_units")

    @property
    def state_scale(self) -> NDArray | None:
        """The per-dimension divisor of states in retrieval's distances, or None (read-only).

        Set through :meth:`update_state_scale` from the retrieval strategy's
        ``state_scale``; ``index`` measures distances in ``s / state_scale``.
        """
        return self.index.scale

    def update_state_scale(
        self, retrieval: object, observed: NDArray, *, final: bool = False
    ) -> None:
        """Bring the index's state scale up to date with a retrieval strategy.

        The learner calls this while :attr:`state_scale_pending` is True,
        before each retrieval, with every state it has observed; it costs
        nothing afterwards.  A strategy without ``state_scale_for`` (or with
        no ``state_scale``) leaves distances unscaled; a fixed scale (a list)
        is applied once.  A scale estimated from the data (``"standardize"``)
        is re-estimated while learning each time the number of observed
        states has doubled, and ``final=True`` (the first query) estimates it
        one last time from every state observed and fixes it for good.
        Every change re-indexes the cases (O(n_cases)).

        Parameters
        ----------
        retrieval : Strategy
            The retrieval strategy; its optional ``state_scale_for(states)``
            returns the scale (or None) and its ``state_scale_needs_data``
            says whether that depends on the states.
        observed : ndarray of shape (n_observations, state_dim)
            Every state observed so far, episodes concatenated.
        final : bool, default=False
            Fix the scale for good (the learner's first query).
        """
        scale_for = getattr(retrieval, "state_scale_for", None)
        needs_data = bool(getattr(retrieval, "state_scale_needs_data", False))
        if scale_for is None or not needs_data:
            scale = None if scale_for is None else scale_for(observed)
            final = True
        elif final or len(observed) >= 2 * self._scale_count:
            scale = scale_for(observed)
            self._scale_count = len(observed)
        else:
            return
        current = self.index.scale
        if not (scale is None and current is None) and (
            scale is None or current is None or not np.array_equal(scale, current)
        ):
            self.index.set_scale(scale, self.states)
        self.state_scale_pending = not final

    def take(self, column: str, cases: NDArray) -> NDArray:
        """The rows ``cases`` of one column, gathered into a new array.

        For a few cases, faster than fancy indexing the read-only views
        (``deltas[cases]``), which are strided: one gather of the underlying
        contiguous rows.  For many (a batch's candidates), the strided view
        is indexed, so that only the column's values are copied.

        Parameters
        ----------
        column : {"states", "deltas", "actions", "action_norms", "action_units"}
            The column, as the attribute of the same name.
        cases : ndarray of intp, shape (n,)
            Case indices, each in ``[0, n_cases)`` (not checked).

        Returns
        -------
        ndarray of shape (n, ...)
            ``getattr(self, column)[cases]``, writable, owned by the caller.
        """
        columns = self._row_columns.get(column)
        if columns is not None:
            if len(cases) > _GATHER_ROWS_UP_TO:
                return self._rows[: self._n, columns][cases]
            return self._rows.take(cases, axis=0)[:, columns]
        if column == "action_units":
            return self._action_units.take(cases, axis=0)
        if column == "action_norms":
            return self._action_norms.take(cases)
        raise ValueError(f"unknown column {column!r}")

    def append(self, state: NDArray, action: NDArray, delta: NDArray) -> int:
        """Add one case; return its index.

        The arguments are trusted to be finite float arrays of the right
        shapes (the learner validates its inputs before calling this), so the
        per-experience cost stays O(1) amortised.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The case's state ``s``.
        action : ndarray of shape (action_dim,)
            The action ``a`` taken in ``s``.
        delta : ndarray of shape (state_dim,)
            The state change ``Δs = s' - s`` it caused.

        Returns
        -------
        int
            The new case's row index, ``len(self) - 1``.
        """
        i = self._n
        if i == len(self._rows):
            for name in ("_rows", "_action_norms", "_action_units"):
                old = getattr(self, name)
                new = np.empty((2 * i, *old.shape[1:]))
                new[:i] = old
                setattr(self, name, new)
            self._make_readonly_views()
        d = self.state_dim
        row = self._rows[i]
        row[:d] = state
        row[d : 2 * d] = delta
        row[2 * d :] = action
        norm = np.sqrt(action @ action)
        self._action_norms[i] = norm
        self._action_units[i] = action / norm if norm > 0 else 0.0
        self._n = i + 1
        self.index.add(state)
        return i

    def extend(
        self,
        states: NDArray,
        actions: NDArray,
        deltas: NDArray,
        norms: NDArray | None = None,
    ) -> None:
        """Add many cases at once, as :meth:`append` of each in turn would.

        The same rows, bit for bit (each ``‖a‖`` is computed as
        :meth:`append` computes it), and one vectorised insert into the
        neighbour index (:meth:`NeighborIndex.extend
        <casml.learner.neighbors.NeighborIndex.extend>`).

        Parameters
        ----------
        states : ndarray of shape (m, state_dim)
            The cases' states ``s``, trusted finite (as the next two).
        actions : ndarray of shape (m, action_dim)
            Their actions ``a``.
        deltas : ndarray of shape (m, state_dim)
            Their state changes ``Δs``.
        norms : ndarray of shape (m,), optional
            ``action_norms(actions)`` if already computed.
        """
        m = len(states)
        if m == 0:
            return
        n = self._n
        if n + m > len(self._rows):
            capacity = max(2 * len(self._rows), n + m)
            for name in ("_rows", "_action_norms", "_action_units"):
                old = getattr(self, name)
                new = np.empty((capacity, *old.shape[1:]))
                new[:n] = old[:n]
                setattr(self, name, new)
            self._make_readonly_views()
        d = self.state_dim
        rows = self._rows[n : n + m]
        rows[:, :d] = states
        rows[:, d : 2 * d] = deltas
        rows[:, 2 * d :] = actions
        column = self._action_norms[n : n + m]
        column[:] = action_norms(actions) if norms is None else norms
        units = self._action_units[n : n + m]
        units[:] = 0.0
        np.divide(actions, column[:, None], out=units, where=column[:, None] > 0)
        self._n = n + m
        self.index.extend(states)

    def edit(
        self,
        keep: NDArray | None = None,
        rows: NDArray | None = None,
        states: NDArray | None = None,
        actions: NDArray | None = None,
        deltas: NDArray | None = None,
    ) -> None:
        """Replace some cases in place, delete others, then rebuild the index once.

        The batch operation of case revision: O(n_cases) vectorised work per
        call, whatever the number of rows changed, so a revision strategy
        acting on a batch never rebuilds the neighbour index per case.  The
        rows ``rows`` are overwritten first, then the rows where ``keep`` is
        False are deleted (indices refer to the case base before the call);
        the remaining cases keep their relative order.  Everything is
        checked before anything changes.

        Parameters
        ----------
        keep : ndarray of bool, shape (n_cases,), optional
            Rows to keep; None keeps every row.
        rows : ndarray of intp, shape (n_replaced,), optional
            Distinct rows in ``[0, n_cases)`` to overwrite.
        states : ndarray of shape (n_replaced, state_dim), optional
            Their new states; required with ``rows``, as are the next two.
        actions : ndarray of shape (n_replaced, action_dim), optional
            Their new actions.
        deltas : ndarray of shape (n_replaced, state_dim), optional
            Their new state changes.

        Raises
        ------
        ValueError
            For a mask or rows of the wrong shape or range, repeated rows,
            or replacement values of the wrong shape or not finite.
        """
        n, d = self._n, self.state_dim
        if keep is not None:
            keep = np.asarray(keep)
            if keep.dtype != np.bool_ or keep.shape != (n,):
                raise ValueError(
                    f"keep must be a boolean mask of shape ({n},), got {keep.dtype} {keep.shape}"
                )
        replaced = np.asarray(rows if rows is not None else [], dtype=np.intp).reshape(-1)
        if len(replaced):
            if replaced.min() < 0 or replaced.max() >= n:
                raise ValueError(f"rows must lie in [0, {n}), got {replaced.tolist()}")
            if len(np.unique(replaced)) != len(replaced):
                raise ValueError(f"rows must be distinct, got {replaced.tolist()}")
            values = {}
            for name, value, width in (
                ("states", states, d),
                ("actions", actions, self.action_dim),
                ("deltas", deltas, d),
            ):
                if value is None:
                    raise ValueError(f"{name} is required with rows")
                value = np.asarray(value, dtype=float)
                if value.shape != (len(replaced), width):
                    raise ValueError(
                        f"{name} must have shape ({len(replaced)}, {width}), got {value.shape}"
                    )
                if not np.isfinite(value).all():
                    raise ValueError(f"{name} must be finite")
                values[name] = value
            new_rows = np.concatenate(
                [values["states"], values["deltas"], values["actions"]], axis=1
            )
            self._rows[replaced] = new_rows
            norms = np.sqrt(np.einsum("ij,ij->i", values["actions"], values["actions"]))
            self._action_norms[replaced] = norms
            units = np.zeros_like(values["actions"])
            np.divide(values["actions"], norms[:, None], out=units, where=norms[:, None] > 0)
            self._action_units[replaced] = units
        elif keep is None or keep.all():
            return
        if keep is not None and not keep.all():
            m = int(keep.sum())
            self._rows[:m] = self._rows[:n][keep]
            self._action_norms[:m] = self._action_norms[:n][keep]
            self._action_units[:m] = self._action_units[:n][keep]
            self._n = m
        self.index.rebuild(self.states)

    def delete(self, mask: NDArray) -> None:
        """Delete the cases where ``mask`` is True (one index rebuild).

        Parameters
        ----------
        mask : ndarray of bool, shape (n_cases,)
            True for the rows to delete; the others keep their order.
        """
        self.edit(keep=~np.asarray(mask, dtype=bool))

    def replace(self, rows: NDArray, states: NDArray, actions: NDArray, deltas: NDArray) -> None:
        """Overwrite cases in place (one index rebuild); see :meth:`edit`.

        Parameters
        ----------
        rows : ndarray of intp, shape (n_replaced,)
            Distinct rows to overwrite.
        states : ndarray of shape (n_replaced, state_dim)
            Their new states.
        actions : ndarray of shape (n_replaced, action_dim)
            Their new actions.
        deltas : ndarray of shape (n_replaced, state_dim)
            Their new state changes.
        """
        self.edit(rows=rows, states=states, actions=actions, deltas=deltas)


def action_norms(actions: NDArray) -> NDArray:
    """``‖a‖`` of each row, computed as :meth:`CaseBase.append` computes one.

    ``sqrt(a @ a)`` for every row at once: a stack of (1, action_dim) by
    (action_dim, 1) products, which numpy computes row by row with the same
    dot-product kernel as ``a @ a`` (einsum's sums round differently), so a
    case's cached norm does not depend on whether it was appended alone or
    with others.

    Parameters
    ----------
    actions : ndarray of shape (m, action_dim)

    Returns
    -------
    ndarray of shape (m,)
    """
    return np.sqrt(np.matmul(actions[:, None, :], actions[:, :, None])[:, 0, 0])
