"""Built-in revision strategies: ``competence``, ``merge`` and ``replace``.

Case revision is the paper's first item of future work (§7): "a policy for
revising cases in the model's case base to account for the innate bias
towards the initially seen instances", so that "fewer cases will be required
to achieve good generalization".  The learner calls a revision strategy
after each learned batch of experiences (:class:`casml.learner.strategies.Revision`);
each strategy here works on the whole batch with vectorised numpy and edits
the case base once (:meth:`casml.learner.case_base.CaseBase.edit`, one rebuild of the
neighbour index).

``competence``
    Competence-preserving deletion under a case budget (Smyth & Keane 1995,
    "Remembering to forget"; the relative-coverage ordering of Smyth &
    McKenna 2001): the problems are the experiences seen (a seeded
    reservoir sample), a case *solves* a problem when the learner retrieves
    and reuses it for the problem and it predicts the problem's change
    within ``tolerance``; the cases that contribute least to covering the
    problems are deleted first.
``merge``
    Merging of near-duplicate cases (states within ``radius``, actions
    cosine-similar, changes within ``tolerance``) into their count-weighted
    mean, mutual nearest neighbours only (no chaining).
``replace``
    Replacement by prediction error: a case whose prediction error on the
    experiences it was reused for exceeds that of one of those experiences
    (as a predictor of the others) is replaced by that experience.

``docs/revision.md`` gives the definitions, costs and measurements.

References
----------
B. Smyth and M. T. Keane, "Remembering to forget: a competence-preserving
case deletion policy for case-based reasoning systems", IJCAI 1995,
pp. 377-382.

B. Smyth and E. McKenna, "Competence models and the maintenance problem",
Computational Intelligence 17(2), 2001, pp. 235-249.

J. Zhu and Q. Yang, "Remembering to add: competence-preserving case-addition
policies for case base maintenance", IJCAI 1999, pp. 234-241.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator
from scipy.spatial import cKDTree

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.strategies import CaseEdit, Experiences, RevisionContext, Strategy

__all__ = ["CompetenceRevision", "MergeRevision", "ReplaceRevision"]

# (problem, case) pairs formed at once while measuring competence
_PAIR_BLOCK = 1 << 20
_NO_ROWS = np.empty(0, dtype=np.intp)


def _row_norms(x: NDArray) -> NDArray:
    """Euclidean norm of each row, shape (n,)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def _check_array(name: str, value: Any, shape: tuple[int, ...]) -> NDArray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    return array.copy()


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
        tolerance : float, default=0.001
            Largest prediction error (state units, metres for the Nao arm)
            of a case that solves a problem, >= 0.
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
        tolerance: float = Field(
            0.001,
            ge=0,
            allow_inf_nan=False,
            description="Largest prediction error (state units: metres for the Nao arm) of a "
            "case that solves a problem (>= 0).",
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
            keep[lo : lo + _PAIR_BLOCK] = _row_norms(error) <= self.params.tolerance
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

        radius : float, default=0.001
            Largest distance between the states of near-duplicates (state
            units, metres for the Nao arm), >= 0.
        rho : float, default=0.97
            Smallest cosine between their actions, in [-1, 1].
        tolerance : float, default=0.002
            Largest distance between their changes (state units), >= 0.

    Attributes
    ----------
    stats_ : ndarray of shape (n_tracked, 1)
        Each case's count: how many original experiences it stands for.
    """

    kind = "revision"
    name = "merge"
    _columns = ("count",)

    class Params(strategies.Params):
        radius: float = Field(
            0.001,
            ge=0,
            allow_inf_nan=False,
            description="Largest distance between near-duplicate states (state units: metres "
            "for the Nao arm; >= 0).",
        )
        rho: float = Field(
            0.97,
            ge=-1,
            le=1,
            allow_inf_nan=False,
            description="Smallest cosine similarity of near-duplicate actions, in [-1, 1].",
        )
        tolerance: float = Field(
            0.002,
            ge=0,
            allow_inf_nan=False,
            description="Largest distance between near-duplicate state changes (state units; "
            ">= 0).",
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
        pairs = cKDTree(states).query_pairs(self.params.radius, output_type="ndarray")
        i, j = pairs[:, 0].astype(np.intp), pairs[:, 1].astype(np.intp)
        swap = i > j
        i[swap], j[swap] = j[swap], i[swap]
        distance = _row_norms(states[i] - states[j])
        ok = distance <= self.params.radius
        units, norms = case_base.action_units, case_base.action_norms
        cos = np.einsum("ij,ij->i", units[i], units[j])
        both_zero = (norms[i] == 0) & (norms[j] == 0)
        ok &= np.where(both_zero, True, (norms[i] > 0) & (norms[j] > 0) & (cos >= self.params.rho))
        deltas = case_base.deltas
        ok &= _row_norms(deltas[i] - deltas[j]) <= self.params.tolerance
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
