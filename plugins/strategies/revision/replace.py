"""``replace``: a case replaced by an experience that predicts the others better."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.strategies import CaseEdit, Experiences, RevisionContext, Strategy
from casml.plugins.strategies.revision.common import _NO_ROWS, _check_array

__all__ = ["ReplaceRevision"]


class ReplaceRevision(Strategy):
    """Replace a case by a new experience that predicts better than the case.

    Each case keeps a memory of the last ``memory`` experiences it was
    reused for (retention's ``C_A`` pairs, across batches): their changes
    ``Δs_e'`` and the case's prediction error on each, ``‖Δŝ_c(e') -
    Δs_e'‖`` (``Δŝ_c`` is the case's own ``Δs_c`` unless reuse adapts it).
    After a batch, for each pair of a batch experience ``e`` and a case
    ``c`` reused for it, with ``M_c`` the case's memory without ``e``:

    * the case's error: ``err_c = mean_{e' ∈ M_c} ‖Δŝ_c(e') - Δs_e'‖``;
    * the experience's error, had it been the case: ``err_e = mean_{e' ∈
      M_c} ‖Δs_e - Δs_e'‖``.

    When ``M_c`` holds at least ``min_uses`` experiences and ``err_e < (1 -
    margin) · err_c``, the case is replaced by the batch experience with the
    smallest ``err_e``: its state, action and change become the
    experience's, and its memory errors are recomputed for the new change.
    So a case kept only because it was seen first, and whose change is
    untypical of the experiences it is reused for, gives way to a more
    typical later experience (the paper's "innate bias towards the initially
    seen instances").  An experience replaces at most one case (the lowest
    row that chose it); a replacing experience that retention had also kept
    as a case is deleted there, as a duplicate.  The case count never grows.

    Cost per revision: O(n_pairs · memory · state_dim) vectorised work for
    the batch's pairs and one edit; memory O(n_cases · memory · state_dim).

    Parameters
    ----------
    params : ReplaceRevision.Params, optional
        The parameters as a ready model, positional only.
    **kwargs
        The fields of ``ReplaceRevision.Params``; an invalid value raises
        ``casml.ConfigError`` naming ``revision.<field>``.

        memory : int, default=8
            Experiences remembered per case (1 to 1,024).
        min_uses : int, default=3
            Remembered experiences (besides the candidate) a case needs
            before it may be replaced (1 to ``memory``).
        margin : float, default=0.0
            Relative improvement required, in [0, 1).

    Attributes
    ----------
    seen_ : ndarray of int, shape (n_tracked,)
        Experiences each case was reused for since it became what it is.
    memory_deltas_ : ndarray of shape (n_tracked, memory, state_dim)
        The changes of the last ones (slot ``i`` holds use ``i mod memory``).
    memory_errors_ : ndarray of shape (n_tracked, memory)
        The case's prediction error on each of them (state units).
    """

    kind = "revision"
    name = "replace"

    class Params(strategies.Params):
        memory: int = Field(
            8,
            ge=1,
            le=1024,
            description="Experiences remembered per case, across batches (1 to 1,024).",
        )
        min_uses: int = Field(
            3,
            ge=1,
            le=1024,
            description="Remembered experiences besides the candidate a case needs before it "
            "may be replaced (1 to memory).",
        )
        margin: float = Field(
            0.0,
            ge=0,
            lt=1,
            allow_inf_nan=False,
            description="Relative improvement of the prediction error a replacement needs, "
            "in [0, 1).",
        )

        @model_validator(mode="after")
        def _uses_fit_memory(self) -> ReplaceRevision.Params:
            if self.min_uses > self.memory:
                raise ValueError(
                    f"min_uses ({self.min_uses}) must be at most memory ({self.memory})"
                )
            return self

    params: Params

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self.seen_ = np.zeros(0, dtype=np.int64)
        self.memory_deltas_ = np.zeros((0, self.params.memory, 0))
        self.memory_errors_ = np.zeros((0, self.params.memory))

    def _grow(self, n_cases: int, state_dim: int) -> None:
        """A memory row for every case (cases retained since the last revision start empty)."""
        have = len(self.seen_)
        if have > n_cases:
            raise ValueError(
                f"the 'replace' revision remembers {have} cases but the case base has "
                f"{n_cases}: its cases were deleted by something else"
            )
        k = self.params.memory
        if self.memory_deltas_.shape[2] != state_dim:
            self.memory_deltas_ = np.zeros((have, k, state_dim))
        extra = n_cases - have
        if extra:
            self.seen_ = np.concatenate([self.seen_, np.zeros(extra, dtype=np.int64)])
            self.memory_deltas_ = np.concatenate(
                [self.memory_deltas_, np.zeros((extra, k, state_dim))]
            )
            self.memory_errors_ = np.concatenate([self.memory_errors_, np.zeros((extra, k))])

    def _remember(self, pc: NDArray, deltas: NDArray, errors: NDArray) -> None:
        """Write the pairs into the cases' ring buffers, in pair order."""
        if len(pc) == 0:
            return
        order = np.argsort(pc, kind="stable")
        pc, deltas, errors = pc[order], deltas[order], errors[order]
        starts = np.flatnonzero(np.r_[True, pc[1:] != pc[:-1]])
        sizes = np.diff(np.r_[starts, len(pc)])
        rank = np.arange(len(pc)) - np.repeat(starts, sizes)
        use = self.seen_[pc] + rank
        k = self.params.memory
        recent = rank >= sizes[np.repeat(np.arange(len(starts)), sizes)] - k  # last k per case
        slot = use % k
        self.memory_deltas_[pc[recent], slot[recent]] = deltas[recent]
        self.memory_errors_[pc[recent], slot[recent]] = errors[recent]
        self.seen_ += np.bincount(pc, minlength=len(self.seen_))

    def revise(
        self, case_base: CaseBase, experiences: Experiences, context: RevisionContext
    ) -> CaseEdit | None:
        """Score the batch's experiences against the cases they reused, replace the beaten.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases after retention of the batch.
        experiences : casml.learner.strategies.Experiences
            The batch, with the (experience, case, error) pairs of retention.
        context : casml.learner.strategies.RevisionContext
            Unused.

        Returns
        -------
        CaseEdit or None
            The replaced rows with the experiences' values, and the deleted
            duplicates; None when nothing is replaced.
        """
        n = len(case_base)
        self._grow(n, case_base.state_dim)
        pe, pc = experiences.pair_experience, experiences.pair_case
        if len(pc) == 0:
            return None
        k = self.params.memory
        deltas = experiences.deltas
        # the memory before this batch: the candidate is never compared with itself
        filled = np.minimum(self.seen_[pc], k)  # remembered experiences of each pair's case
        valid = np.arange(k)[None, :] < filled[:, None]  # (n_pairs, k)
        gap = np.sqrt(
            np.einsum(
                "pkd,pkd->pk",
                self.memory_deltas_[pc] - deltas[pe][:, None, :],
                self.memory_deltas_[pc] - deltas[pe][:, None, :],
            )
        )
        count = valid.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            err_e = np.where(valid, gap, 0.0).sum(axis=1) / count
            err_c = np.where(valid, self.memory_errors_[pc], 0.0).sum(axis=1) / count
        better = (count >= self.params.min_uses) & (err_e < (1.0 - self.params.margin) * err_c)
        cand = np.flatnonzero(better)
        rows = exp = _NO_ROWS
        if len(cand):
            # per case, the candidate with the smallest err_e (ties: the earlier experience)
            order = cand[np.lexsort((pe[cand], err_e[cand], pc[cand]))]
            firsts = order[np.r_[True, pc[order][1:] != pc[order][:-1]]]
            # an experience replaces at most one case: the lowest row that chose it
            firsts = firsts[np.argsort(pc[firsts], kind="stable")]
            _, unique = np.unique(pe[firsts], return_index=True)
            firsts = np.sort(firsts[unique])
            rows, exp = pc[firsts], pe[firsts]
        # remember this batch (the replaced cases restart from the recomputed errors)
        self._remember(pc, deltas[pe], experiences.pair_error)
        if len(rows) == 0:
            return None
        new = deltas[exp]
        diff = self.memory_deltas_[rows] - new[:, None, :]
        self.memory_errors_[rows] = np.sqrt(np.einsum("rkd,rkd->rk", diff, diff))
        dup = experiences.retained[exp]
        dup = dup[(dup >= 0) & ~np.isin(dup, rows)]
        keep = np.ones(n, dtype=bool)
        keep[dup] = False
        self.seen_ = self.seen_[keep]
        self.memory_deltas_ = self.memory_deltas_[keep]
        self.memory_errors_ = self.memory_errors_[keep]
        return CaseEdit(
            keep=keep,
            rows=rows,
            states=experiences.states[exp],
            actions=experiences.actions[exp],
            deltas=new,
        )

    def forget(self, keep: NDArray) -> None:
        """Drop the memories of the cases another revision step deleted.

        Parameters
        ----------
        keep : ndarray of bool, shape (n_cases,)
            The rows kept by that step's edit (cases not tracked yet are
            past the end of the memories and need nothing).
        """
        tracked = keep[: len(self.seen_)]
        self.seen_ = self.seen_[tracked]
        self.memory_deltas_ = self.memory_deltas_[tracked]
        self.memory_errors_ = self.memory_errors_[tracked]

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The per-case memories, for a saved model.

        Returns
        -------
        meta : dict
            Empty.
        arrays : dict of str to ndarray
            ``seen`` (n_tracked,), ``memory_deltas`` (n_tracked, memory,
            state_dim), ``memory_errors`` (n_tracked, memory).
        """
        return {}, {
            "seen": self.seen_,
            "memory_deltas": self.memory_deltas_,
            "memory_errors": self.memory_errors_,
        }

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
            For a missing array or one of the wrong shape.
        """
        seen = np.asarray(arrays.get("seen", np.zeros(0)))
        if seen.ndim != 1 or seen.dtype.kind not in "iu" or (seen < 0).any():
            raise ValueError(
                f"seen must be a 1-D array of counts >= 0, got {seen.dtype} {seen.shape}"
            )
        n, k = len(seen), self.params.memory
        deltas = np.asarray(arrays.get("memory_deltas", np.zeros((0, k, 0))), dtype=float)
        if deltas.ndim != 3 or deltas.shape[:2] != (n, k):
            raise ValueError(
                f"memory_deltas must have shape ({n}, {k}, state_dim), got {deltas.shape}"
            )
        self.memory_deltas_ = _check_array("memory_deltas", deltas, deltas.shape)
        self.memory_errors_ = _check_array("memory_errors", arrays.get("memory_errors"), (n, k))
        self.seen_ = seen.astype(np.int64)
