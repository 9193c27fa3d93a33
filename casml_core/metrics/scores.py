"""Proper scores of a successor distribution against what happened: the energy
score, the coverage of a central region, and the held-out transitions they are
computed on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import Trajectory, as_finite_array

__all__ = [
    "COVERAGE_LEVEL",
    "FRACTION_METRICS",
    "SUCCESSOR_METRICS",
    "BatchScore",
    "coverage",
    "coverage_batch",
    "energy_score",
    "energy_score_batch",
    "heldout_scores",
    "heldout_transitions",
]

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
    scales = getattr(successors, "scales", None)
    if scales is not None:  # a Gaussian mixture: the sampled estimator of casml.learner.mixture
        values = _mixture_values(cands, weights, scales, offsets, y, None)
    else:
        values = _energy(cands, weights, offsets, y, fair)
    return BatchScore(_nanmean(values), values, int((np.diff(offsets) == 0).sum()))


def _mixture_values(
    cands: NDArray,
    weights: NDArray,
    scales: NDArray,
    offsets: NDArray,
    y: NDArray,
    level: float | None,
) -> NDArray:
    """A mixture's energy scores (``level`` None) or inside flags; NaN for failed queries."""
    from casml.learner.mixture import mixture_energy, mixture_inside

    counts = np.diff(offsets)
    ok = counts > 0
    shape = (len(counts),) if level is None else (len(counts), y.shape[1])
    out = np.full(shape, np.nan)
    if ok.any():
        sub = np.concatenate([[0], np.cumsum(counts[ok])])
        rows = np.concatenate([np.arange(offsets[q], offsets[q + 1]) for q in np.flatnonzero(ok)])
        args = (cands[rows], weights[rows], np.asarray(scales)[rows], sub, y[ok])
        out[ok] = mixture_energy(*args) if level is None else mixture_inside(*args, level)
    return out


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
    scales = getattr(successors, "scales", None)
    if scales is not None:  # a Gaussian mixture: exact marginal quantiles (casml.learner.mixture)
        values = _mixture_values(cands, weights, scales, offsets, y, level)
    else:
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
