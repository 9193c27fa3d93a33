"""The paper's four error metrics (§4), in state units (metres for the Nao arm).

Every metric compares one approximated trajectory with the trajectories the
simulator sampled under the same policy.  ``action``, ``delta`` and
``position`` compare against the per-step *mean* of the sampled trajectories;
``minmax`` against their per-step min/max box.

Notation: the approximated states are ``s_a,t`` for ``t = 0..T``, the mean
sampled states ``s_s,t``, the policy's actions ``a_t`` (``t = 0..T-1``), and
the effects ``Δs_t = s_{t+1} - s_t``.

The paper writes every average as ``1/(n-1) Σ_{t=0}^{n}`` over an ``n``-length
trajectory, which counts ``n + 1`` terms and uses an undefined ``Δs_0``.  Here
each is the plain mean over its terms: over the ``T`` steps for the
step-based metrics (``action``, ``delta``), over the ``T + 1`` states for the
state-based ones (``minmax``, ``position``).

**Any dimension.**  States may have any dimension.  The ``action`` metric
compares actions with state changes, so it means something only when an
action is a commanded state displacement (``metadata.action_is_displacement``,
true for the Nao arm); :func:`evaluate` leaves it out otherwise.

**Episodes of different lengths.**  The sampled trajectories may differ in
length (an environment that ends episodes early), and from the approximated
one.  The comparison runs over the steps both sides have: states
``t = 0..T`` with ``T = min(T_a, max_i T_i)``, the approximated
trajectory's ``T_a`` steps cut to the longest sampled one, or the other way
round.  At each state ``t`` the reference (mean, box) is taken over the
sampled trajectories that reach ``t``; at each step ``t`` the mean effect
``Δs_s,t`` over those that take step ``t`` (the mean of their effects, not
the difference of two means over different trajectories).  With equal
lengths this is the paper's formula, computed exactly as before.

**Successor distributions.**  None of the four scores the *distribution* a
model predicts.  :func:`energy_score` (a strictly proper scoring rule, in
state units) and :func:`coverage` (is the true next state inside the
central 90 % region, per dimension) do, for one query; their ``_batch``
forms take a :class:`casml.SuccessorsBatch`, and :func:`heldout_scores`
queries a fitted model at every transition of held-out trajectories and
returns ``energy_score``, ``coverage`` and ``heldout_predicted``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import Trajectory, as_finite_array

__all__ = [
    "COVERAGE_LEVEL",
    "FRACTION_METRICS",
    "METRICS",
    "STATE_METRICS",
    "SUCCESSOR_METRICS",
    "BatchScore",
    "action",
    "coverage",
    "coverage_batch",
    "delta",
    "energy_score",
    "energy_score_batch",
    "evaluate",
    "heldout_scores",
    "heldout_transitions",
    "metric_names",
    "minmax",
    "position",
]

METRICS = ("action", "minmax", "delta", "position")
"""The paper's four metrics, in :func:`evaluate`'s order."""

STATE_METRICS = ("minmax", "delta", "position")
"""The metrics of any state space; ``action`` needs displacement actions."""


def metric_names(action_is_displacement: bool) -> tuple[str, ...]:
    """The keys :func:`evaluate` returns.

    Parameters
    ----------
    action_is_displacement : bool
        Whether actions are commanded state displacements.

    Returns
    -------
    tuple of str
        :data:`METRICS` if so, else :data:`STATE_METRICS`.
    """
    return METRICS if action_is_displacement else STATE_METRICS


def _approximated(value: Trajectory | ArrayLike) -> NDArray:
    if isinstance(value, Trajectory):
        return value.states
    states = as_finite_array(value, "approximated", 2)
    if len(states) < 2:
        raise ValueError(
            "approximated must hold at least 2 states (one step), got shape "
            f"{states.shape}; expected (n_steps + 1, state_dim)"
        )
    return states


def _is_trajectories(value: object) -> TypeGuard[Sequence[Trajectory]]:
    """Whether ``value`` is a non-empty sequence of trajectories (not an array of states)."""
    return (
        isinstance(value, Sequence)
        and len(value) > 0
        and all(isinstance(v, Trajectory) for v in value)
    )


_SAMPLED_FORM = (
    "sampled must be a Trajectory, a sequence of Trajectory or of state arrays of shape "
    "(n_steps_i + 1, state_dim) (lengths may differ), or an array of shape "
    "(n_samples, n_steps + 1, state_dim)"
)


@dataclass(frozen=True, eq=False)
class _Reference:
    """The sampled trajectories, cut to the states the approximated one shares with them.

    ``samples`` has shape (n_samples, T + 1, state_dim); with ``counts`` None
    every sample has all T + 1 states, else shorter ones are NaN-padded and
    ``counts[t]`` is the number of samples that reach state ``t``.
    """

    approx: NDArray
    samples: NDArray
    counts: NDArray | None

    def mean(self) -> NDArray:
        if self.counts is None:
            return self.samples.mean(axis=0)
        return np.nansum(self.samples, axis=0) / self.counts[:, None]

    def mean_deltas(self) -> NDArray:
        if self.counts is None:
            return np.diff(self.mean(), axis=0)
        # a sample takes step t iff it reaches state t + 1; NaN effects are the others
        effects = np.diff(self.samples, axis=1)
        return np.nansum(effects, axis=0) / self.counts[1:, None]

    def box(self) -> tuple[NDArray, NDArray]:
        if self.counts is None:
            return self.samples.min(axis=0), self.samples.max(axis=0)
        return np.nanmin(self.samples, axis=0), np.nanmax(self.samples, axis=0)


def _sampled_arrays(value: Sequence[Trajectory] | ArrayLike) -> NDArray | list[NDArray]:
    """One 3-D array for equal lengths (the old path), else a list of 2-D state arrays."""
    if isinstance(value, Trajectory):
        value = [value]
    if _is_trajectories(value):
        arrays = [v.states for v in value]
    else:
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):
            array = None  # ragged
        if array is not None and array.dtype.kind == "O":
            array = None  # a sequence holding Trajectory objects and arrays
        if array is not None:
            if array.ndim == 2:
                array = array[None]
            return as_finite_array(array, "sampled", 3)
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise ValueError(_SAMPLED_FORM) from None
        arrays = []
        for i, item in enumerate(value):
            if isinstance(item, Trajectory):
                arrays.append(item.states)
                continue
            try:
                arrays.append(as_finite_array(item, f"sampled[{i}]", 2))
            except ValueError as exc:
                raise ValueError(f"{exc}; {_SAMPLED_FORM}") from None
    if len({a.shape for a in arrays}) == 1:
        return np.stack(arrays)
    return arrays


def _reference(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> _Reference:
    approx = _approximated(approximated)
    found = _sampled_arrays(sampled)
    if len(found) == 0:
        raise ValueError("sampled must hold at least one trajectory")
    dims = {a.shape[-1] for a in found}
    if dims != {approx.shape[1]}:
        raise ValueError(
            "sampled trajectories must have the approximated trajectory's state_dim "
            f"{approx.shape[1]}, got {sorted(dims)}"
        )
    longest = max(len(a) for a in found)
    n_states = min(len(approx), longest)  # T + 1: the states both sides have
    if n_states < 2:
        raise ValueError(
            "sampled trajectories must hold at least 2 states (one step) to compare with, "
            f"got {longest}"
        )
    if isinstance(found, np.ndarray):
        return _Reference(approx[:n_states], found[:, :n_states], None)
    samples = np.full((len(found), n_states, approx.shape[1]), np.nan)
    counts = np.zeros(n_states, dtype=np.int64)
    for i, states in enumerate(found):
        k = min(len(states), n_states)
        samples[i, :k] = states[:k]
        counts[:k] += 1
    return _Reference(approx[:n_states], samples, counts)


def _position(ref: _Reference) -> float:
    return float(np.linalg.norm(ref.mean() - ref.approx, axis=1).mean())


def _delta(ref: _Reference) -> float:
    diff = ref.mean_deltas() - np.diff(ref.approx, axis=0)
    return float(np.linalg.norm(diff, axis=1).mean())


def _minmax(ref: _Reference) -> float:
    approx = ref.approx
    lo, hi = ref.box()
    inside = ((lo <= approx) & (approx <= hi)).all(axis=1)
    err = np.minimum(np.linalg.norm(lo - approx, axis=1), np.linalg.norm(hi - approx, axis=1))
    return float(np.where(inside, 0.0, err).mean())


def _actions(
    approximated: Trajectory | ArrayLike, actions: ArrayLike | None, n_rows: int, dim: int
) -> NDArray:
    if actions is None:
        if not isinstance(approximated, Trajectory):
            raise ValueError("actions is required when approximated is not a Trajectory")
        actions = approximated.actions
    acts = as_finite_array(actions, "actions", 2)
    if acts.shape[1] != dim:
        raise ValueError(
            f"the action metric compares actions with state changes: actions must have the "
            f"state_dim {dim} (displacement actions), got shape {acts.shape}; for other "
            "actions use evaluate(..., action_is_displacement=False)"
        )
    if len(acts) != n_rows:
        raise ValueError(f"actions must have n_steps = {n_rows} rows, got {len(acts)}")
    return acts


def _action(ref: _Reference, acts: NDArray) -> float:
    acts = acts[: len(ref.approx) - 1]
    mean_deltas = ref.mean_deltas()
    dev_s = np.linalg.norm(acts - mean_deltas, axis=1).mean()
    dev_a = np.linalg.norm(acts - np.diff(ref.approx, axis=0), axis=1).mean()
    return float(abs(dev_s - dev_a))


def position(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> float:
    """Mean distance between the approximated and the mean sampled states.

    ``position = 1/(T+1) Σ_{t=0}^{T} ‖s_s,t − s_a,t‖₂``

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).

    Returns
    -------
    float
        In state units, over the states both sides have (module docstring).
    """
    return _position(_reference(approximated, sampled))


def delta(approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike) -> float:
    """Mean distance between the approximated and the mean sampled effects of each action.

    ``delta = 1/T Σ_{t=0}^{T-1} ‖Δs_s,t − Δs_a,t‖₂``

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    return _delta(_reference(approximated, sampled))


def action(
    approximated: Trajectory | ArrayLike,
    sampled: Sequence[Trajectory] | ArrayLike,
    actions: ArrayLike | None = None,
) -> float:
    """How differently the simulator and the model deviate from the intended actions.

    ``action = | 1/T Σ_t ‖a_t − Δs_s,t‖₂  −  1/T Σ_t ‖a_t − Δs_a,t‖₂ |``

    The paper typesets ``|X| − |Y|``; both terms are means of norms, so that
    is ``X − Y``, which can be negative.  As an error, casml reports its
    magnitude.  Defined only when actions are commanded state changes, of
    the state's dimension (the Nao arm's Cartesian displacements;
    ``metadata.action_is_displacement``).

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).
    actions : array-like of shape (n_steps, state_dim), optional
        The intended actions, one per approximated step; by default
        ``approximated.actions``.

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.

    Raises
    ------
    ValueError
        For actions of another dimension than the state's (not displacements)
        or another number than the approximated steps.
    """
    approx = _approximated(approximated)
    acts = _actions(approximated, actions, len(approx) - 1, approx.shape[1])
    return _action(_reference(approximated, sampled), acts)


def minmax(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> float:
    """Mean distance of the approximated states outside the sampled per-step box.

    With ``lo_t``/``hi_t`` the per-axis minimum/maximum of the sampled states
    at step ``t``::

        e_t = 0                                   if lo_t <= s_a,t <= hi_t (every axis)
        e_t = min(‖lo_t − s_a,t‖₂, ‖hi_t − s_a,t‖₂)   otherwise
        minmax = 1/(T+1) Σ_{t=0}^{T} e_t

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    return _minmax(_reference(approximated, sampled))


def evaluate(
    approximated: Trajectory | ArrayLike,
    sampled: Sequence[Trajectory] | ArrayLike,
    actions: ArrayLike | None = None,
    *,
    action_is_displacement: bool = True,
) -> dict[str, float]:
    """Compute the metrics of one approximated trajectory at once.

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).
    actions : array-like of shape (n_steps, action_dim), optional
        The intended actions, for :func:`action`; by default
        ``approximated.actions``.  Not used without displacement actions.
    action_is_displacement : bool, default=True
        Whether an action is a commanded state displacement: pass the
        source's ``metadata.action_is_displacement``.  True (the default,
        the paper's Nao arm and casml's behaviour before metadata existed)
        computes all four metrics and needs actions of the state's
        dimension; False leaves the ``action`` metric out of the result.

    Returns
    -------
    dict of str to float
        ``{"action": ..., "minmax": ..., "delta": ..., "position": ...}`` in
        the order of :data:`METRICS`, state units; without the ``"action"``
        key when ``action_is_displacement`` is False
        (:func:`metric_names`).

    Raises
    ------
    ValueError
        For invalid trajectories, or displacement actions that do not match
        the states (naming ``action_is_displacement``).

    See Also
    --------
    action, minmax, delta, position : The metrics, one at a time.
    """
    if not isinstance(action_is_displacement, bool | np.bool_):
        raise ValueError(
            f"action_is_displacement must be True or False, got {action_is_displacement!r}"
        )
    ref = _reference(approximated, sampled)
    result: dict[str, float] = {}
    if action_is_displacement:
        approx = _approximated(approximated)
        acts = _actions(approximated, actions, len(approx) - 1, approx.shape[1])
        result["action"] = _action(ref, acts)
    result["minmax"] = _minmax(ref)
    result["delta"] = _delta(ref)
    result["position"] = _position(ref)
    return result


# --------------------------------------------------------------------------- distributions
#
# The paper's four metrics score one sampled trajectory.  The functions below score the
# one-step successor *distribution* a model predicts, at held-out transitions.

SUCCESSOR_METRICS = ("energy_score", "coverage", "heldout_predicted")
"""The keys :func:`heldout_scores` returns (the first two only where something was predicted)."""

FRACTION_METRICS = ("coverage", "heldout_predicted")
"""Metrics that are fractions in [0, 1], not state units: a summary must not rescale them."""

COVERAGE_LEVEL = 0.9
"""The default probability of the central region :func:`coverage` checks."""

_PAIR_BUDGET = 1 << 21
"""Elements of the largest temporary array of the pairwise term (16 MiB of float64)."""

_QUANTILE_TOL = 1e-10
"""Cumulative probabilities within this of ``α/2`` count as reaching it (rounding of sums)."""


@dataclass(frozen=True, eq=False)
class BatchScore:
    """A score of many successor distributions: its mean and the value of each.

    Attributes
    ----------
    mean : float
        Mean over the queries that have candidates (for :func:`coverage_batch`,
        over those queries and every dimension); NaN when none has.
    values : ndarray
        Per query: shape (n_queries,) for :func:`energy_score_batch`, (n_queries,
        state_dim) of 1.0 (inside) and 0.0 (outside) for :func:`coverage_batch`;
        NaN rows for the queries without candidates.
    n_failed : int
        Queries without candidates (prediction failures), left out of ``mean``.
    per_dimension : ndarray of shape (state_dim,) or None
        :func:`coverage_batch`: the fraction inside, per dimension, over the
        queries with candidates (NaN when none has); None for the energy score.
    """

    mean: float
    values: NDArray
    n_failed: int
    per_dimension: NDArray | None = None


def _flat_distributions(
    states: ArrayLike, probs: ArrayLike, offsets: ArrayLike, observed: ArrayLike
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Validated candidates, per-query normalised weights, offsets and observed states."""
    offsets = np.asarray(offsets)
    if offsets.ndim != 1 or len(offsets) < 1 or offsets.dtype.kind not in "iu":
        raise ValueError(f"offsets must be a 1-D integer array, got {offsets!r}")
    offsets = offsets.astype(np.intp)
    counts = np.diff(offsets)
    if offsets[0] != 0 or (counts < 0).any():
        raise ValueError("offsets must start at 0 and never decrease")
    observed = as_finite_array(observed, "observed", 2)
    d = observed.shape[1]
    n_rows = int(offsets[-1])
    cands = np.asarray(states)  # dtypes checked by as_finite_array
    weights = np.asarray(probs).reshape(-1)
    if n_rows == 0 and cands.size == 0 and weights.size == 0:
        cands, weights = np.empty((0, d)), np.empty(0)
    else:
        cands = as_finite_array(cands, "candidates", 2, d)
        weights = as_finite_array(weights, "probs", 1)
    if len(cands) != n_rows or len(weights) != n_rows:
        raise ValueError(
            f"offsets end at {n_rows} candidates, but there are {len(cands)} candidate states "
            f"and {len(weights)} probabilities"
        )
    if len(observed) != len(counts):
        raise ValueError(
            f"observed must have one row per query: {len(counts)} queries, got {len(observed)}"
        )
    if (weights < 0).any():
        raise ValueError("probs must be non-negative")
    owner = np.repeat(np.arange(len(counts)), counts)
    totals = np.bincount(owner, weights=weights, minlength=len(counts))
    if ((totals <= 0) & (counts > 0)).any():
        raise ValueError("the probabilities of a query's candidates must have a positive sum")
    safe = np.where(totals > 0, totals, 1.0)
    return cands, weights / safe[owner], offsets, observed


def _chunks(counts: NDArray, cost: Any) -> Any:
    """Queries with candidates, sorted by count, in chunks whose padded size fits the budget.

    Yields ``(queries, width)``: the queries of one chunk and the largest
    count among them.  ``cost(width)`` is the work of one padded query.
    """
    order = np.argsort(counts, kind="stable")
    order = order[counts[order] > 0]
    i = 0
    while i < len(order):
        sizes = counts[order[i:]]
        total = np.arange(1, len(sizes) + 1) * np.array([cost(int(m)) for m in sizes])
        j = max(1, int(np.searchsorted(total, _PAIR_BUDGET, side="right")))
        yield order[i : i + j], int(sizes[j - 1])
        i += j


def _padded(offsets: NDArray, queries: NDArray, width: int) -> tuple[NDArray, NDArray]:
    """Row indices (n_chunk, width) of the queries' candidates, padding masked out."""
    counts = np.diff(offsets)[queries]
    local = np.arange(width)
    mask = local[None, :] < counts[:, None]
    rows = np.where(mask, offsets[queries][:, None] + local[None, :], 0)
    return rows, mask


def _pair_term(cands: NDArray, weights: NDArray, offsets: NDArray) -> NDArray:
    """``Σ_i Σ_j p_i p_j ‖x_i − x_j‖`` per query, exactly, in memory-bounded chunks."""
    counts = np.diff(offsets)
    out = np.zeros(len(counts))
    d = cands.shape[1]
    for queries, width in _chunks(counts, lambda m: m * m * d):
        if width * width * d > _PAIR_BUDGET:  # one large query: blocks of rows
            (q,) = queries
            x = cands[offsets[q] : offsets[q + 1]]
            w = weights[offsets[q] : offsets[q + 1]]
            block = max(1, _PAIR_BUDGET // (width * d))
            total = 0.0
            for start in range(0, width, block):
                part = x[start : start + block, None, :] - x[None, :, :]
                total += float(w[start : start + block] @ np.sqrt((part * part).sum(-1)) @ w)
            out[q] = total
            continue
        rows, mask = _padded(offsets, queries, width)
        x = cands[rows]
        w = np.where(mask, weights[rows], 0.0)
        diff = x[:, :, None, :] - x[:, None, :, :]
        dist = np.sqrt((diff * diff).sum(-1))
        out[queries] = np.einsum("qi,qij,qj->q", w, dist, w)
    return out


def _energy(
    cands: NDArray, weights: NDArray, offsets: NDArray, observed: NDArray, fair: bool
) -> NDArray:
    counts = np.diff(offsets)
    owner = np.repeat(np.arange(len(counts)), counts)
    to_observed = np.linalg.norm(cands - observed[owner], axis=1)
    first = np.bincount(owner, weights=weights * to_observed, minlength=len(counts))
    spread = _pair_term(cands, weights, offsets)
    if fair:
        # Σ_{i≠j} p_i p_j = 1 − Σ p_i²; a single candidate has no spread to estimate
        pairs = 1.0 - np.bincount(owner, weights=weights * weights, minlength=len(counts))
        spread = np.where(pairs > 1e-12, spread / np.where(pairs > 1e-12, pairs, 1.0), 0.0)
    values = first - 0.5 * spread
    values[counts == 0] = np.nan
    return values


def _check_fair(fair: object) -> bool:
    if not isinstance(fair, bool | np.bool_):
        raise ValueError(f"fair must be True or False, got {fair!r}")
    return bool(fair)


def energy_score(
    candidates: ArrayLike, probs: ArrayLike, observed: ArrayLike, *, fair: bool = False
) -> float:
    """The energy score of a discrete successor distribution at the observed next state.

    For a predicted distribution ``P`` and the observed next state ``y``
    (Gneiting & Raftery 2007, eq. 22, with β = 1)::

        ES(P, y) = E‖X − y‖₂ − ½ E‖X − X'‖₂,    X, X' ~ P independent

    a strictly proper scoring rule, in state units, lower is better, 0 only
    for a point mass at ``y``; in one dimension it is the CRPS.  The first
    term rewards distributions near ``y``, the second their spread, so
    neither a confident wrong prediction nor an overly wide one scores well.

    **Estimator.**  ``P`` is the candidate set, candidate ``x_i`` with
    probability ``p_i`` (normalised to sum to 1), and both expectations are
    computed exactly over it (no sampling)::

        ES = Σ_i p_i ‖x_i − y‖ − ½ Σ_i Σ_j p_i p_j ‖x_i − x_j‖

    This is the score of the distribution a model samples its successors
    from (CASML's weighted candidates, or a sampling model's ``K`` equally
    weighted draws), in O(m² · state_dim) for ``m`` candidates.  When the
    candidates are ``K`` draws from some continuous distribution ``Q``
    (pass ``probs = 1/K``), the exact score of the draws estimates ``ES(Q,
    y)`` with a bias of ``+E‖X − X'‖ / (2K)`` (the draws' pairwise term
    counts the ``K`` zero distances ``i = j``); ``fair=True`` removes it:
    the pairwise sum runs over ``i ≠ j`` and is divided by
    ``Σ_{i≠j} p_i p_j = 1 − Σ p_i²`` (for equal weights ``1/(K(K − 1))``,
    the "fair" ensemble score, Ferro 2014), an unbiased estimate of
    ``ES(Q, y)`` from i.i.d. draws.  With one candidate both are
    ``‖x − y‖``.

    Parameters
    ----------
    candidates : array-like of shape (n_candidates, state_dim)
        The candidate next states, ``Successors.states``.
    probs : array-like of shape (n_candidates,)
        Their probabilities (non-negative, with a positive sum; normalised).
    observed : array-like of shape (state_dim,)
        The true next state.
    fair : bool, default=False
        False: the exact score of the discrete distribution; True: the
        unbiased estimate of the score of the distribution the candidates
        were drawn from (see above).

    Returns
    -------
    float
        In state units (metres for the Nao arm); lower is better.

    Raises
    ------
    casml.NoPrediction
        When there is no candidate (the score of no distribution is undefined).
    ValueError
        For shapes that do not match, non-finite values or negative probabilities.

    See Also
    --------
    energy_score_batch : The same for many queries, in the flat layout of
        :class:`casml.SuccessorsBatch`.

    Examples
    --------
    >>> energy_score([[0.0], [2.0]], [0.5, 0.5], [0.0])  # 1 - ½ · ½ · 2
    0.5
    """
    fair = _check_fair(fair)
    y = as_finite_array(observed, "observed", 1)
    cands = np.asarray(candidates)  # dtype checked below
    if cands.size == 0:
        from casml.errors import NoPrediction

        raise NoPrediction("no candidate successor: the energy score is undefined")
    cands = as_finite_array(cands, "candidates", 2, len(y))
    args = _flat_distributions(cands, probs, np.array([0, len(cands)]), y[None])
    return float(_energy(*args, fair)[0])


def _batch_arrays(successors: Any, observed: ArrayLike) -> tuple[NDArray, ...]:
    for attribute in ("states", "probs", "offsets"):
        if not hasattr(successors, attribute):
            raise ValueError(
                "successors must be a casml.SuccessorsBatch (or have states, probs and "
                f"offsets), got {type(successors).__name__}"
            )
    return _flat_distributions(successors.states, successors.probs, successors.offsets, observed)


def _nanmean(values: NDArray) -> float:
    ok = ~np.isnan(values)
    return float(values[ok].mean()) if ok.any() else float("nan")


def energy_score_batch(successors: Any, observed: ArrayLike, *, fair: bool = False) -> BatchScore:
    """The energy score of many successor distributions at their observed next states.

    Query ``q``'s distribution is rows ``offsets[q]:offsets[q + 1]`` of the
    flat candidate arrays (:class:`casml.SuccessorsBatch`); its score is
    :func:`energy_score` of them at ``observed[q]``.  Vectorised: the
    pairwise term is computed for chunks of queries of similar size at
    once, in temporaries of at most 16 MiB.

    Parameters
    ----------
    successors : casml.SuccessorsBatch
        The model's distributions (``states``, ``probs``, ``offsets``), e.g.
        ``model.successors_batch(states, actions)``.
    observed : array-like of shape (n_queries, state_dim)
        The true next states, one per query.
    fair : bool, default=False
        As in :func:`energy_score`.

    Returns
    -------
    BatchScore
        ``values`` (n_queries,), NaN for queries without candidates;
        ``mean`` over the others, ``n_failed`` how many had none.

    See Also
    --------
    energy_score : One query, with the formula and the estimator.
    heldout_scores : Query a model at held-out transitions and score them.
    """
    fair = _check_fair(fair)
    cands, weights, offsets, y = _batch_arrays(successors, observed)
    values = _energy(cands, weights, offsets, y, fair)
    return BatchScore(_nanmean(values), values, int((np.diff(offsets) == 0).sum()))


def _check_level(level: object) -> float:
    if (
        isinstance(level, bool)
        or not isinstance(level, int | float | np.floating | np.integer)
        or not 0.0 < float(level) < 1.0
    ):
        raise ValueError(f"level must be a probability strictly between 0 and 1, got {level!r}")
    return float(level)


def _inside(
    cands: NDArray, weights: NDArray, offsets: NDArray, observed: NDArray, level: float
) -> NDArray:
    """1.0 where ``observed`` lies in the central region, per query and dimension; NaN rows
    for queries without candidates."""
    counts = np.diff(offsets)
    d = observed.shape[1]
    out = np.full((len(counts), d), np.nan)
    half = 0.5 * (1.0 - level) - _QUANTILE_TOL
    for queries, width in _chunks(counts, lambda m: m * d):
        rows, mask = _padded(offsets, queries, width)
        w = np.where(mask, weights[rows], 0.0)
        for k in range(d):
            values = np.where(mask, cands[rows, k], np.inf)  # padding sorts last, weight 0
            order = np.argsort(values, axis=1, kind="stable")
            v = np.take_along_axis(values, order, axis=1)
            p = np.take_along_axis(w, order, axis=1)
            below = np.cumsum(p, axis=1)  # P(X <= v_j)
            above = below[:, -1:] - below + p  # P(X >= v_j)
            lo = (below < half).sum(axis=1)  # first j with P(X <= v_j) >= α/2
            hi = (above >= half).sum(axis=1) - 1  # last j with P(X >= v_j) >= α/2
            q_lo = np.take_along_axis(v, lo[:, None], axis=1)[:, 0]
            q_hi = np.take_along_axis(v, hi[:, None], axis=1)[:, 0]
            y = observed[queries, k]
            out[queries, k] = ((q_lo <= y) & (y <= q_hi)).astype(float)
    return out


def coverage(
    candidates: ArrayLike, probs: ArrayLike, observed: ArrayLike, level: float = COVERAGE_LEVEL
) -> NDArray:
    """Whether the observed next state lies in the distribution's central region, per dimension.

    For each state dimension ``k`` separately, the central ``level`` region
    of the candidates' marginal distribution ``F_k(x) = Σ_{i: x_ik ≤ x} p_i``
    is the closed interval ``[lo_k, hi_k]``, with ``α = 1 − level``:

    * ``lo_k``: the smallest candidate value ``x`` with ``P(X_k ≤ x) ≥ α/2``
      (the lower ``α/2`` quantile, ``inf{x : F_k(x) ≥ α/2}``);
    * ``hi_k``: the largest candidate value ``x`` with ``P(X_k ≥ x) ≥ α/2``
      (the same rule from the top, so the region is symmetric under a
      reflection of the axis).

    Both ends are candidate values, never interpolated, so a discrete
    distribution needs no smoothing choice: ties are one atom whose
    probabilities add (candidates with equal values may be listed in any
    order), and a cumulative probability within 1e-10 of ``α/2`` counts as
    reaching it (rounding in the sums of ``K`` weights ``1/K``).  Less than
    ``α/2`` of the probability lies strictly below ``lo_k`` and less than
    ``α/2`` strictly above ``hi_k``, so the region holds at least ``level``
    of it.  Examples: ``K`` equally likely candidates give ``[min, max]``
    while ``1/K ≥ α/2`` (``K ≤ 20`` at level 0.9); ``K = 32`` drop the
    lowest and the highest value; one candidate gives the point itself.

    A calibrated model's regions hold the true next state at least
    ``level`` of the time (per dimension); a much smaller fraction means
    the predicted spread is too narrow, a fraction near 1 with a large
    :func:`energy_score` that it is too wide.

    Parameters
    ----------
    candidates : array-like of shape (n_candidates, state_dim)
        The candidate next states, ``Successors.states``.
    probs : array-like of shape (n_candidates,)
        Their probabilities (non-negative, with a positive sum; normalised).
    observed : array-like of shape (state_dim,)
        The true next state.
    level : float, default=0.9
        Probability of the central region, strictly between 0 and 1.

    Returns
    -------
    ndarray of bool, shape (state_dim,)
        True where ``lo_k ≤ observed[k] ≤ hi_k``.

    Raises
    ------
    casml.NoPrediction
        When there is no candidate.
    ValueError
        For shapes that do not match, non-finite values, negative
        probabilities or a level outside (0, 1).

    See Also
    --------
    coverage_batch : The fraction inside over many held-out transitions.

    Examples
    --------
    >>> coverage([[0.0, 0.0], [1.0, 1.0]], [0.5, 0.5], [0.5, 2.0])
    array([ True, False])
    """
    level = _check_level(level)
    y = as_finite_array(observed, "observed", 1)
    cands = np.asarray(candidates)  # dtype checked below
    if cands.size == 0:
        from casml.errors import NoPrediction

        raise NoPrediction("no candidate successor: the central region is undefined")
    cands = as_finite_array(cands, "candidates", 2, len(y))
    args = _flat_distributions(cands, probs, np.array([0, len(cands)]), y[None])
    return _inside(*args, level)[0] == 1.0


def coverage_batch(
    successors: Any, observed: ArrayLike, level: float = COVERAGE_LEVEL
) -> BatchScore:
    """The fraction of observed next states inside the predicted central regions.

    :func:`coverage` for every query of a :class:`casml.SuccessorsBatch`
    (rows ``offsets[q]:offsets[q + 1]``), vectorised over queries.

    Parameters
    ----------
    successors : casml.SuccessorsBatch
        The model's distributions (``states``, ``probs``, ``offsets``).
    observed : array-like of shape (n_queries, state_dim)
        The true next states, one per query.
    level : float, default=0.9
        Probability of each central region, strictly between 0 and 1.

    Returns
    -------
    BatchScore
        ``values`` (n_queries, state_dim): 1.0 inside, 0.0 outside, NaN rows
        for queries without candidates; ``per_dimension``: the fraction
        inside per dimension; ``mean``: over queries with candidates and
        dimensions; ``n_failed``.
    """
    level = _check_level(level)
    cands, weights, offsets, y = _batch_arrays(successors, observed)
    values = _inside(cands, weights, offsets, y, level)
    ok = ~np.isnan(values[:, 0]) if len(values) else np.zeros(0, dtype=bool)
    per_dimension = values[ok].mean(axis=0) if ok.any() else np.full(y.shape[1], np.nan)
    return BatchScore(
        float(per_dimension.mean()), values, int((~ok).sum()), per_dimension=per_dimension
    )


def heldout_transitions(trajectories: Sequence[Trajectory]) -> tuple[NDArray, NDArray, NDArray]:
    """Every transition ``⟨s, a, s'⟩`` of some trajectories, stacked.

    Parameters
    ----------
    trajectories : sequence of Trajectory
        Episodes of one state and action dimension (lengths may differ).

    Returns
    -------
    states : ndarray of shape (n_transitions, state_dim)
    actions : ndarray of shape (n_transitions, action_dim)
    next_states : ndarray of shape (n_transitions, state_dim)
    """
    episodes = list(trajectories)
    if not episodes or not all(isinstance(t, Trajectory) for t in episodes):
        raise ValueError("trajectories must be a non-empty sequence of casml.Trajectory")
    return (
        np.concatenate([t.states[:-1] for t in episodes]),
        np.concatenate([t.actions for t in episodes]),
        np.concatenate([t.states[1:] for t in episodes]),
    )


def heldout_scores(
    model: Any,
    trajectories: Sequence[Trajectory],
    *,
    level: float = COVERAGE_LEVEL,
    fair: bool = False,
) -> dict[str, float]:
    """Energy score and coverage of a fitted model's successors at held-out transitions.

    Asks ``model.successors_batch`` once for every transition ``⟨s, a, s'⟩``
    of ``trajectories`` (which the model must not have learned from) and
    scores each distribution at its ``s'``: :func:`energy_score_batch` and
    :func:`coverage_batch`.  A transition without candidates (a prediction
    failure) has no score; ``heldout_predicted`` says how many had one, so
    a model that predicts only the easy transitions is not mistaken for a
    good one.

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model.
    trajectories : sequence of Trajectory
        Held-out episodes, in the model's state and action dimensions.
    level : float, default=0.9
        Probability of the central regions of :func:`coverage`.
    fair : bool, default=False
        As in :func:`energy_score`.

    Returns
    -------
    dict of str to float
        ``energy_score`` (mean, state units, lower is better) and
        ``coverage`` (mean fraction inside, over transitions and
        dimensions), both over the predicted transitions and absent when
        none was predicted; ``heldout_predicted``: the fraction of
        transitions with candidates (:data:`SUCCESSOR_METRICS`).
    """
    states, actions, next_states = heldout_transitions(trajectories)
    batch = model.successors_batch(states, actions)
    energy = energy_score_batch(batch, next_states, fair=fair)
    inside = coverage_batch(batch, next_states, level)
    out: dict[str, float] = {}
    if energy.n_failed < len(states):
        out["energy_score"] = energy.mean
        out["coverage"] = inside.mean
    out["heldout_predicted"] = float(1.0 - energy.n_failed / len(states))
    return out
