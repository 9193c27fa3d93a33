"""``merge``: near-duplicate cases merged into their count-weighted mean, mutual nearest only."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial import cKDTree

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.distances import Distance
from casml.learner.strategies import CaseEdit, Experiences, RevisionContext, Strategy
from casml.plugins.strategies.revision.common import _check_array, _row_norms

__all__ = ["MergeRevision"]


class _PerCaseState(Strategy):
    """Base of the strategies that keep one row of statistics per case."""

    _columns: tuple[str, ...] = ()

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self.stats_ = np.empty((0, len(self._columns)))

    def _initial(self, n: int) -> NDArray:
        """The statistics of ``n`` new cases, shape (n, n_columns)."""
        raise NotImplementedError(f"{type(self).__name__}._initial is not implemented")

    def _grown(self, n_cases: int) -> NDArray:
        """The statistics with a row for every case (new cases appended by retention)."""
        have = len(self.stats_)
        if have > n_cases:
            raise ValueError(
                f"the {self.name!r} revision holds statistics of {have} cases but the case base "
                f"has {n_cases}: its cases were deleted by something else"
            )
        if have < n_cases:
            self.stats_ = np.concatenate([self.stats_, self._initial(n_cases - have)])
        return self.stats_

    def forget(self, keep: NDArray) -> None:
        """Drop the statistics of the cases another revision step deleted.

        Parameters
        ----------
        keep : ndarray of bool, shape (n_cases,)
            The rows kept by that step's edit (cases not tracked yet are
            past the end of the statistics and need nothing).
        """
        self.stats_ = self.stats_[keep[: len(self.stats_)]]

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The per-case statistics, for a saved model.

        Returns
        -------
        meta : dict
            ``{"columns": [...]}``, the statistics' names.
        arrays : dict of str to ndarray
            ``stats`` of shape (n_tracked, n_columns): one row per case the
            strategy has seen (cases retained since the last revision have none yet).
        """
        return {"columns": list(self._columns)}, {"stats": self.stats_}

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore what :meth:`get_state` gave.

        Parameters
        ----------
        meta : dict
            :meth:`get_state`'s first value.
        arrays : dict of str to ndarray
            Its second value.

        Raises
        ------
        ValueError
            For other columns or an array of the wrong shape.
        """
        if meta.get("columns") != list(self._columns):
            raise ValueError(f"columns must be {list(self._columns)}, got {meta.get('columns')!r}")
        stats = np.asarray(arrays.get("stats"), dtype=float)
        if stats.ndim != 2 or stats.shape[1] != len(self._columns):
            raise ValueError(f"stats must have shape (n, {len(self._columns)}), got {stats.shape}")
        self.stats_ = _check_array("stats", stats, stats.shape)


class MergeRevision(_PerCaseState):
    """Merge near-duplicate cases into their count-weighted mean.

    Two cases are near-duplicates when their states are within ``radius``
    (Euclidean, state units), their actions have ``cos >= rho`` (zero
    actions as in cosine reuse) and their changes are within ``tolerance``.
    Each revision pairs every case with its nearest near-duplicate and
    merges the *mutual* pairs only (each is the other's nearest), so no
    chain of merges drifts a case far from the cases it stands for; a later
    revision may merge the result again.  The merged case is the
    count-weighted mean of the two states, actions and changes, kept in the
    older case's row, with the counts added (every case starts with count
    1).

    Note that the paper's retention (``casml``) keeps a case only when no
    reused case within the retrieval radius predicts it within ``sigma``,
    and that relation is symmetric: in a case base it built, no two cases
    are near-duplicates for ``radius <= retrieval radius``, the same
    ``rho`` and ``tolerance <= sigma``.  Merging acts only with looser
    thresholds than retention's.

    Cost per revision: a KD-tree over the case states and its pairs within
    ``radius`` (O(n_cases log n_cases + n_pairs)), vectorised tests of the
    pairs, one edit.

    Parameters
    ----------
    params : MergeRevision.Params, optional
        The parameters as a ready model, positional only.
    **kwargs
        The fields of ``MergeRevision.Params``; an invalid value raises
        ``casml.ConfigError`` naming ``revision.<field>``.

        radius : float or relative distance, default=0.001
            Largest distance between the states of near-duplicates, >= 0:
            absolute in state units (metres for the Nao arm), or relative to
            the fitted states (:data:`casml.learner.distances.Distance`).
        rho : float, default=0.97
            Smallest cosine between their actions, in [-1, 1].
        tolerance : float or relative distance, default=0.002
            Largest distance between their changes, >= 0: absolute in state
            units, or relative to the fitted state changes.

    Attributes
    ----------
    stats_ : ndarray of shape (n_tracked, 1)
        Each case's count: how many original experiences it stands for.
    """

    kind = "revision"
    name = "merge"
    _columns = ("count",)
    distances = (("radius", "states"), ("tolerance", "state_changes"))

    class Params(strategies.Params):
        radius: Distance = Field(
            0.001,
            description="Largest distance between near-duplicate states (>= 0): a number is "
            "absolute, in state units (metres for the Nao arm); '1 nn' or {relative: ...} is "
            "relative to the observed states, resolved once by fit.",
        )
        rho: float = Field(
            0.97,
            ge=-1,
            le=1,
            allow_inf_nan=False,
            description="Smallest cosine similarity of near-duplicate actions, in [-1, 1].",
        )
        tolerance: Distance = Field(
            0.002,
            description="Largest distance between near-duplicate state changes (>= 0): a "
            "number is absolute, in state units; '0.2 sd' or {relative: ...} is relative to "
            "the observed state changes, resolved once by fit.",
        )

    params: Params

    def _initial(self, n: int) -> NDArray:
        return np.ones((n, 1))

    def near_duplicates(self, case_base: CaseBase) -> tuple[NDArray, NDArray, NDArray]:
        """Every near-duplicate pair ``i < j`` and its state distance.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.

        Returns
        -------
        i, j : ndarray of intp, each of shape (n_pairs,)
            The pairs, ``i < j``.
        distance : ndarray of shape (n_pairs,)
            ``‖s_i - s_j‖``.
        """
        states = case_base.states
        if len(states) < 2:
            return np.empty(0, np.intp), np.empty(0, np.intp), np.empty(0)
        pairs = cKDTree(states).query_pairs(self.distance("radius"), output_type="ndarray")
        i, j = pairs[:, 0].astype(np.intp), pairs[:, 1].astype(np.intp)
        swap = i > j
        i[swap], j[swap] = j[swap], i[swap]
        distance = _row_norms(states[i] - states[j])
        ok = distance <= self.distance("radius")
        units, norms = case_base.action_units, case_base.action_norms
        cos = np.einsum("ij,ij->i", units[i], units[j])
        both_zero = (norms[i] == 0) & (norms[j] == 0)
        ok &= np.where(both_zero, True, (norms[i] > 0) & (norms[j] > 0) & (cos >= self.params.rho))
        deltas = case_base.deltas
        ok &= _row_norms(deltas[i] - deltas[j]) <= self.distance("tolerance")
        return i[ok], j[ok], distance[ok]

    def revise(
        self, case_base: CaseBase, experiences: Experiences, context: RevisionContext
    ) -> CaseEdit | None:
        """Merge the mutual-nearest near-duplicate pairs.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases after retention of the batch.
        experiences : casml.learner.strategies.Experiences
            The batch (unused: merging looks at the cases only).
        context : casml.learner.strategies.RevisionContext
            Unused.

        Returns
        -------
        CaseEdit or None
            The merged rows (``rows`` with their means) and the deleted
            partners (``keep``); None when nothing merges.
        """
        n = len(case_base)
        counts = self._grown(n)[:, 0]
        i, j, distance = self.near_duplicates(case_base)
        if len(i) == 0:
            return None
        # each case's nearest near-duplicate (ties: the lower partner)
        ends = np.concatenate([i, j])
        partners = np.concatenate([j, i])
        dist2 = np.concatenate([distance, distance])
        order = np.lexsort((partners, dist2, ends))
        ends, partners = ends[order], partners[order]
        first = np.ones(len(ends), dtype=bool)
        first[1:] = ends[1:] != ends[:-1]
        nearest = np.full(n, -1, dtype=np.intp)
        nearest[ends[first]] = partners[first]
        a = np.flatnonzero((nearest >= 0) & (nearest > np.arange(n)))
        b = nearest[a]
        mutual = nearest[b] == a
        a, b = a[mutual], b[mutual]
        if len(a) == 0:
            return None
        wa, wb = counts[a][:, None], counts[b][:, None]
        total = wa + wb

        def mean(column: NDArray) -> NDArray:
            return (wa * column[a] + wb * column[b]) / total

        keep = np.ones(n, dtype=bool)
        keep[b] = False
        edit = CaseEdit(
            keep=keep,
            rows=a,
            states=mean(case_base.states),
            actions=mean(case_base.actions),
            deltas=mean(case_base.deltas),
        )
        counts = counts.copy()
        counts[a] = total[:, 0]
        self.stats_ = counts[keep][:, None]
        return edit
