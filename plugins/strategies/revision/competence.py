"""``competence``: competence-preserving deletion under a case budget (Smyth & Keane 1995)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.distances import Distance
from casml.learner.strategies import CaseEdit, Experiences, RevisionContext, Strategy
from casml.plugins.strategies.revision.common import _PAIR_BLOCK, _check_array, _row_norms

__all__ = ["CompetenceRevision"]


class CompetenceRevision(Strategy):
    """Competence-preserving case deletion under a case budget (Smyth & Keane 1995).

    **Problems.**  Every experience the learner sees is a problem; the
    strategy keeps a uniform reservoir sample of at most ``max_problems`` of
    them (Vitter's algorithm R, drawn from the revision's seeded
    generator), so its memory is bounded however long the model learns.

    **Competence.**  Case ``c`` *solves* problem ``p = ⟨s, a, Δs⟩`` when the
    learner's own retrieval and reuse return ``c`` for ``(s, a)`` and the
    change ``c`` predicts for ``a`` is within ``tolerance`` of ``Δs``.  The
    coverage set of ``c`` is the problems it solves, the reachability set of
    ``p`` the cases that solve it.  A case's relative coverage (Smyth &
    McKenna 2001) is ``RC(c) = Σ_{p ∈ coverage(c)} 1 / |reachability(p)|``:
    a problem only ``c`` solves counts 1 (``c`` is pivotal for it), one that
    ``k`` cases solve counts ``1/k`` to each (the cases are auxiliary to
    each other).

    **Deletion.**  The budget is ``max_cases``, or ``fraction`` of the
    experiences observed so far, or the smaller of the two.  When the case
    base exceeds it, cases are deleted down to ``low_water`` times the
    budget (hysteresis: the next revisions have nothing to do until the case
    base has grown again), lowest relative coverage first, ties to the
    older case (the innate bias towards the initially seen instances).
    Deletion runs in ``rounds`` rounds, each deleting half of what is still
    to go (the last one the rest) and then recomputing the reachability
    counts over the remaining cases, so that two cases that cover the same
    problems are not both deleted in one sweep.

    Cost per revision: one batched retrieval of the reservoir (the learner's
    ``successors_batch`` path, memory-bounded blocks) and O(n_pairs) bincount
    work per round; nothing at all while the case base is within budget.

    Parameters
    ----------
    params : CompetenceRevision.Params, optional
        The parameters as a ready model, positional only.
    **kwargs
        The fields of ``CompetenceRevision.Params``; an invalid value raises
        ``casml.ConfigError`` naming ``revision.<field>``.

        max_cases : int or None, default=None
            Absolute case budget (>= 1).
        fraction : float or None, default=0.33
            Budget as a fraction of the experiences observed, in (0, 1].
            At least one of ``max_cases`` and ``fraction`` must be set.
        low_water : float, default=0.9
            Fraction of the budget a deletion brings the case base down to, in (0, 1].
        tolerance : float or relative distance, default=0.001
            Largest prediction error of a case that solves a problem, >= 0:
            absolute in state units (metres for the Nao arm), or relative to
            the fitted state changes (:data:`casml.learner.distances.Distance`).
        max_problems : int, default=10000
            Size of the reservoir of problems (>= 1).
        rounds : int, default=4
            Deletion rounds per revision (1 to 64).

    See Also
    --------
    MergeRevision, ReplaceRevision
    """

    kind = "revision"
    name = "competence"
    distances = (("tolerance", "state_changes"),)

    class Params(strategies.Params):
        max_cases: int | None = Field(
            None, ge=1, description="Absolute case budget (>= 1); null: none."
        )
        fraction: float | None = Field(
            0.33,
            gt=0,
            le=1,
            allow_inf_nan=False,
            description="Case budget as a fraction of the experiences observed so far, in "
            "(0, 1]; null: none (then max_cases must be set).",
        )
        low_water: float = Field(
            0.9,
            gt=0,
            le=1,
            allow_inf_nan=False,
            description="Fraction of the budget a deletion brings the case base down to, "
            "in (0, 1] (hysteresis).",
        )
        tolerance: Distance = Field(
            0.001,
            description="Largest prediction error of a case that solves a problem (>= 0): a "
            "number is absolute, in state units (metres for the Nao arm); '0.2 sd' or "
            "{relative: ...} is relative to the observed state changes, resolved once by fit.",
        )
        max_problems: int = Field(
            10_000,
            ge=1,
            le=10_000_000,
            description="Experiences kept (a seeded reservoir sample) as the problems whose "
            "coverage is measured (1 to 10,000,000).",
        )
        rounds: int = Field(
            4,
            ge=1,
            le=64,
            description="Deletion rounds per revision, each recomputing the coverage (1 to 64).",
        )

        @model_validator(mode="after")
        def _a_budget(self) -> CompetenceRevision.Params:
            if self.max_cases is None and self.fraction is None:
                raise ValueError("set max_cases or fraction (or both): a budget is required")
            return self

    params: Params

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self._clear()

    def _clear(self) -> None:
        d = 0
        self.problem_states_ = np.empty((0, d))
        self.problem_actions_ = np.empty((0, d))
        self.problem_deltas_ = np.empty((0, d))
        self.n_seen_ = 0

    def budget(self, n_observations: int) -> int:
        """The case budget after ``n_observations`` experiences.

        Parameters
        ----------
        n_observations : int
            Experiences observed so far.

        Returns
        -------
        int
            ``min(max_cases, ceil(fraction * n_observations))`` over the
            parameters that are set, at least 1.
        """
        limits = []
        if self.params.max_cases is not None:
            limits.append(self.params.max_cases)
        if self.params.fraction is not None:
            limits.append(int(np.ceil(self.params.fraction * n_observations)))
        return max(1, min(limits))

    def _add_problems(self, batch: Experiences, rng: np.random.Generator) -> None:
        """Algorithm R over the batch, vectorised: the reservoir stays a uniform sample."""
        k = self.params.max_problems
        if self.n_seen_ == 0 or self.problem_states_.shape[1] != batch.states.shape[1]:
            self.problem_states_ = np.empty((0, batch.states.shape[1]))
            self.problem_actions_ = np.empty((0, batch.actions.shape[1]))
            self.problem_deltas_ = np.empty((0, batch.states.shape[1]))
        n = len(batch)
        have = len(self.problem_states_)
        room = min(k - have, n)
        parts = (batch.states, batch.actions, batch.deltas)
        if room > 0:  # the first k experiences fill the reservoir
            self.problem_states_ = np.concatenate([self.problem_states_, parts[0][:room]])
            self.problem_actions_ = np.concatenate([self.problem_actions_, parts[1][:room]])
            self.problem_deltas_ = np.concatenate([self.problem_deltas_, parts[2][:room]])
        rest = np.arange(max(room, 0), n)
        if len(rest):
            # experience number t (0-based) replaces slot j ~ U{0..t} when j < k
            t = self.n_seen_ + rest
            slots = rng.integers(0, t + 1)
            take = slots < k
            rows, slots = rest[take], slots[take]
            # a later experience overwrites an earlier one in the same slot: keep the last
            last = len(slots) - 1 - np.unique(slots[::-1], return_index=True)[1]
            rows, slots = rows[last], slots[last]
            self.problem_states_[slots] = parts[0][rows]
            self.problem_actions_[slots] = parts[1][rows]
            self.problem_deltas_[slots] = parts[2][rows]
        self.n_seen_ += n

    def solves(self, context: RevisionContext) -> tuple[NDArray, NDArray]:
        """The (problem, case) pairs of the reservoir where the case solves the problem.

        Parameters
        ----------
        context : casml.learner.strategies.RevisionContext
            The learner's batched retrieval, reuse and prediction.

        Returns
        -------
        problem, case : ndarray of intp, each of shape (n_pairs,)
            Rows of the reservoir and of the case base.
        """
        qi, ci = context.reused(self.problem_states_, self.problem_actions_)
        keep = np.zeros(len(qi), dtype=bool)
        for lo in range(0, len(qi), _PAIR_BLOCK):
            q, c = qi[lo : lo + _PAIR_BLOCK], ci[lo : lo + _PAIR_BLOCK]
            predicted = context.predict(c, self.problem_actions_[q], self.problem_states_[q])
            error = predicted - self.problem_deltas_[q]
            keep[lo : lo + _PAIR_BLOCK] = _row_norms(error) <= self.distance("tolerance")
        return qi[keep], ci[keep]

    @staticmethod
    def relative_coverage(
        problem: NDArray, case: NDArray, alive: NDArray, n_problems: int
    ) -> NDArray:
        """Relative coverage of every case over the cases still alive.

        Parameters
        ----------
        problem, case : ndarray of intp, shape (n_pairs,)
            The solves relation as pairs.
        alive : ndarray of bool, shape (n_cases,)
            The cases not deleted.
        n_problems : int
            Number of problems.

        Returns
        -------
        ndarray of shape (n_cases,)
            ``Σ_{p ∈ coverage(c)} 1/|reachability(p)|`` (zero for a deleted
            case or one that solves nothing).
        """
        live = alive[case]
        p, c = problem[live], case[live]
        reach = np.bincount(p, minlength=n_problems)
        weights = 1.0 / reach[p]
        return np.bincount(c, weights=weights, minlength=len(alive))

    def revise(
        self, case_base: CaseBase, experiences: Experiences, context: RevisionContext
    ) -> CaseEdit | None:
        """Add the batch to the problems, and delete cases if over budget.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases after retention of the batch.
        experiences : casml.learner.strategies.Experiences
            The batch.
        context : casml.learner.strategies.RevisionContext
            Retrieval, reuse and the seeded generator.

        Returns
        -------
        CaseEdit or None
            The deletions (``keep``); None within budget.
        """
        self._add_problems(experiences, context.rng)
        n = len(case_base)
        budget = self.budget(context.n_observations)
        if n <= budget:
            return None
        target = max(1, int(np.floor(self.params.low_water * budget)))
        problem, case = self.solves(context)
        alive = np.ones(n, dtype=bool)
        n_problems = len(self.problem_states_)
        rounds = self.params.rounds
        for r in range(rounds):
            excess = int(alive.sum()) - target
            if excess <= 0:
                break
            k = excess if r == rounds - 1 else (excess + 1) // 2
            rc = self.relative_coverage(problem, case, alive, n_problems)
            living = np.flatnonzero(alive)
            order = np.argsort(rc[living], kind="stable")  # ties: the older case first
            alive[living[order[:k]]] = False
        return CaseEdit(keep=alive)

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The reservoir of problems, for a saved model.

        Returns
        -------
        meta : dict
            ``{"n_seen": int}``, the experiences offered to the reservoir.
        arrays : dict of str to ndarray
            ``problem_states`` (n_problems, state_dim), ``problem_actions``
            (n_problems, action_dim), ``problem_deltas`` (n_problems, state_dim).
        """
        return {"n_seen": int(self.n_seen_)}, {
            "problem_states": self.problem_states_,
            "problem_actions": self.problem_actions_,
            "problem_deltas": self.problem_deltas_,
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
            For a missing or inconsistent value.
        """
        n_seen = meta.get("n_seen")
        if isinstance(n_seen, bool) or not isinstance(n_seen, int) or n_seen < 0:
            raise ValueError(f"n_seen must be an integer >= 0, got {n_seen!r}")
        states = np.asarray(arrays.get("problem_states", np.empty((0, 0))), dtype=float)
        if states.ndim != 2:
            raise ValueError(f"problem_states must be 2-D, got shape {states.shape}")
        m, d = states.shape
        if m > min(n_seen, self.params.max_problems):
            raise ValueError(
                f"{m} problems, more than n_seen {n_seen} or max_problems "
                f"{self.params.max_problems}"
            )
        actions = np.asarray(arrays.get("problem_actions"), dtype=float)
        if actions.ndim != 2 or len(actions) != m:
            raise ValueError(f"problem_actions must have {m} rows, got shape {actions.shape}")
        self.problem_states_ = _check_array("problem_states", states, (m, d))
        self.problem_actions_ = _check_array("problem_actions", actions, actions.shape)
        self.problem_deltas_ = _check_array("problem_deltas", arrays.get("problem_deltas"), (m, d))
        self.n_seen_ = n_seen
