"""Retention of a batch of experiences at once, with the answers of one at a time.

The paper's retention rule is sequential: experience ``t`` is compared with
the case base as it stands after experiences ``0..t-1`` were each retained
or not.  :func:`retain_batch` gives exactly those decisions, and exactly the
reused pairs ``C_A`` of each experience, for a batch of experiences, with
vectorised work for all but the few sequential dependencies:

1. the case base as it stood before the batch answers every experience at
   once (one batch query of the neighbour index);
2. an earlier experience ``j`` of the batch can change the cases retrieved for
   a later one ``t`` only if it is nearer than the k-th case retrieved before
   the batch (k-nearest), or within the radius (radius retrieval); those
   pairs come from one distance matrix of the batch;
3. reuse's similarity, the predicted changes and the rule's two tests
   (``‖s_c - s‖ <= τ``, ``‖Δs_c - Δs‖ <= σ``) are computed once per pair;
4. a loop over the experiences that have such earlier neighbours merges, in
   order, the retained ones into their retrieved cases (ranked by
   (distance, index), as the index ranks them) and applies the rule.

It applies when the three strategies declare the forms it knows (tags, as
scikit-learn's estimator tags): retrieval's ``neighbourhood``, ``("knn", k)``
or ``("radius", r)``; reuse's ``pairwise`` (similarity and prediction of a
case depend on that case and the query only); retention's ``thresholds``,
``(τ, σ)``, or ``keeps_all``.  Otherwise the learner retains one experience
at a time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.learner.case_base import CaseBase, action_norms
from casml.learner.neighbors import sq_norms

__all__ = ["BatchRetained", "BatchRule", "batch_rule", "retain_batch"]

_EMPTY = np.empty(0, dtype=np.intp)

Predict = Callable[[CaseBase, NDArray, NDArray, NDArray], NDArray]
"""``predict(case_base, cases, actions, states)``: the changes the reused cases predict."""


@dataclass(frozen=True)
class BatchRule:
    """What :func:`retain_batch` needs of the strategies.

    Attributes
    ----------
    kind : {"knn", "radius"}
        Retrieval's neighbourhood.
    size : float
        ``k`` (k-nearest) or the radius, in the index's (scaled) units.
    tau, sigma : float or None
        The retention thresholds, state units; None keeps every experience.
    """

    kind: str
    size: float
    tau: float | None
    sigma: float | None

    @property
    def keeps_all(self) -> bool:
        """Whether every experience is retained."""
        return self.tau is None


@dataclass(frozen=True)
class BatchRetained:
    """The decisions of a batch and the reused pairs of its experiences.

    Attributes
    ----------
    retained : ndarray of bool, shape (m,)
        Whether each experience became a case (appended in order).
    pair_experience : ndarray of intp, shape (n_pairs,)
        The experience of each reused pair, ascending.
    pair_case : ndarray of intp, shape (n_pairs,)
        Its case row in the case base after the batch, in ``C_A``'s order.
    pair_error : ndarray of shape (n_pairs,)
        ``‖Δs_c - Δs‖`` of the pair, state units.
    """

    retained: NDArray
    pair_experience: NDArray
    pair_case: NDArray
    pair_error: NDArray


def batch_rule(retrieval: Any, reuse: Any, retention: Any) -> BatchRule | None:
    """The batch form of the three strategies, or None when one has none.

    Parameters
    ----------
    retrieval, reuse, retention : Strategy
        The model's strategies.

    Returns
    -------
    BatchRule or None
    """
    neighbourhood = getattr(retrieval, "neighbourhood", None)
    if neighbourhood is None or not getattr(reuse, "pairwise", False):
        return None
    kind, size = neighbourhood
    if getattr(retention, "keeps_all", False):
        return BatchRule(kind, size, None, None)
    thresholds = getattr(retention, "thresholds", None)
    if thresholds is None:
        return None
    tau, sigma = thresholds
    return BatchRule(kind, size, float(tau), float(sigma))


def retain_batch(
    case_base: CaseBase,
    rule: BatchRule,
    reuse: Any,
    predict: Predict,
    states: NDArray,
    actions: NDArray,
    deltas: NDArray,
    *,
    pairs: bool,
) -> BatchRetained:
    """Retain a batch of experiences in order, as one at a time would; append them.

    Parameters
    ----------
    case_base : CaseBase
        The cases before the batch; the retained experiences are appended.
    rule : BatchRule
        From :func:`batch_rule`.
    reuse : Strategy
        The reuse strategy (``similar``), pairwise.
    predict : callable
        ``predict(case_base, cases, actions, states)``, the learner's
        predicted changes of reused cases (one row per case).
    states : ndarray of shape (m, state_dim)
        The experiences' states ``s``, in order.
    actions : ndarray of shape (m, action_dim)
        Their actions.
    deltas : ndarray of shape (m, state_dim)
        Their changes ``Δs = s' - s``.
    pairs : bool
        Whether to return the reused pairs (for a revision strategy).

    Returns
    -------
    BatchRetained
        Empty pairs when ``pairs`` is False.
    """
    m = len(states)
    if rule.keeps_all and not pairs:
        case_base.extend(states, actions, deltas)
        return BatchRetained(np.ones(m, dtype=bool), _EMPTY, _EMPTY, np.empty(0))
    n0 = len(case_base)
    index = case_base.index
    knn = rule.kind == "knn"
    k = int(rule.size)
    d2 = _earlier_d2(index.scaled(states))
    norms = action_norms(actions)
    batch = CaseBase.from_arrays(
        states, actions, deltas, action_norms=norms, brute_force_threshold=m + 1
    )
    # k-nearest: the k-th distance among the earlier experiences bounds the search of the
    # case base, provided k of them within it are retained (checked below)
    member_kth = np.full(m, np.inf)
    if knn and m > k:
        member_kth = np.partition(d2, k - 1, axis=1)[:, k - 1]
    unbounded = member_kth == np.inf
    while True:
        found = _retain_once(
            case_base,
            batch,
            rule,
            reuse,
            predict,
            (states, actions, deltas),
            d2,
            (unbounded, member_kth),
        )
        retained = found.retained
        if not knn or n0 == 0:
            break
        inside = (d2 <= member_kth[:, None]) & retained[None, :]
        doubtful = ~unbounded & (inside.sum(axis=1) < k)
        if not doubtful.any():
            break
        unbounded = unbounded | doubtful  # search the whole case base for these
    case_base.extend(states[retained], actions[retained], deltas[retained], norms[retained])
    if not pairs:
        return BatchRetained(retained, _EMPTY, _EMPTY, np.empty(0))
    rows = n0 + np.cumsum(retained) - 1  # each retained experience's case row
    reused = found.reused
    cases = np.where(found.member < 0, found.case, rows[np.maximum(found.member, 0)])
    return BatchRetained(retained, found.pair_t[reused], cases[reused], found.error[reused])


@dataclass(frozen=True)
class _Found:
    """:func:`_retain_once`'s decisions, and every pair retrieval may return, ranked."""

    retained: NDArray
    pair_t: NDArray  # the experience of each pair, ascending
    case: NDArray  # its case index (an old case) ...
    member: NDArray  # ... or its batch experience (-1 for an old case)
    error: NDArray  # its prediction error
    reused: NDArray  # positions of the pairs of C_A


def _retain_once(
    case_base: CaseBase,
    batch: CaseBase,
    rule: BatchRule,
    reuse: Any,
    predict: Predict,
    experiences: tuple[NDArray, NDArray, NDArray],
    d2: NDArray,
    bounds: tuple[NDArray, NDArray],
) -> _Found:
    """The batch's decisions, with the k-nearest search of old cases bounded by ``bounds``.

    ``experiences`` is (states, actions, deltas), ``batch`` a case base of
    them all (for the pairs' terms), ``d2`` :func:`_earlier_d2` of their
    states, ``bounds`` (unbounded, member_kth): the queries to search in the
    whole case base, and the squared distances within which the others are
    searched.  Exact when each bounded query has k retained earlier
    experiences within its bound.
    """
    states, actions, deltas = experiences
    m, n0 = len(states), len(case_base)
    index = case_base.index
    knn = rule.kind == "knn"
    k = int(rule.size)
    # 1. the case base before the batch
    if n0 == 0:
        oq, oc = _EMPTY, _EMPTY
    elif knn:
        oq, oc = _old_knn(index, states, k, *bounds)
    else:
        oq, oc = index.within_batch(states, rule.size)
    # 2. earlier experiences of the batch that may be retrieved: pairs (t, j), j < t, nearer
    # than the k-th old case (k-nearest; a tie loses to the older case) or within the radius
    if knn:
        old_d2 = sq_norms(index.points[oc] - index.scaled(states)[oq])
        counts = np.bincount(oq, minlength=m)
        last = np.maximum(np.cumsum(counts) - 1, 0)
        reach = np.where(counts >= k, np.append(old_d2, np.inf)[last], np.inf)
        mt, mj = np.nonzero(d2 < reach[:, None])
    else:
        old_d2 = np.empty(0)
        mt, mj = np.nonzero(np.sqrt(d2) <= rule.size)
    # 3. per pair (the old ones, then the batch's): reuse's similarity, the rule's two tests
    terms_o = _pair_terms(case_base, reuse, predict, oc, oq, states, actions, deltas)
    terms_m = _pair_terms(batch, reuse, predict, mj, mt, states, actions, deltas)
    similar, error, gap = (np.concatenate([o, b]) for o, b in zip(terms_o, terms_m, strict=True))
    tau = math.inf if rule.tau is None else rule.tau
    sigma = math.inf if rule.sigma is None else rule.sigma
    near, fits = similar & (gap <= tau), similar & (error <= sigma)
    # every pair in retrieval's order: by experience, then (distance, index) or index
    pair_t = np.concatenate([oq, mt])
    keys = np.concatenate([oc, n0 + mj])  # a batch case's index grows with its position
    if knn:
        order = np.lexsort((keys, np.concatenate([old_d2, d2[mt, mj]]), pair_t))
    else:
        order = np.lexsort((keys, pair_t))
    pair_t, similar, near, fits = pair_t[order], similar[order], near[order], fits[order]
    member = np.concatenate([np.full(len(oc), -1), mj])[order]
    first = np.searchsorted(pair_t, np.arange(m))  # each experience's first pair
    # 4. the decisions: the unique fixed point of "decide every experience from the
    # earlier ones as decided", found by iterating from "all retained"
    retained = np.ones(m, dtype=bool)
    while True:
        picked = _retrieved(member, retained, pair_t, first, k if knn else None)
        if rule.keeps_all:
            break
        predicted = np.zeros(m, dtype=bool)
        predicted[pair_t[picked & near]] = True
        fitted = np.zeros(m, dtype=bool)
        fitted[pair_t[picked & fits]] = True
        decided = ~(predicted & fitted)
        if np.array_equal(decided, retained):
            break
        retained = decided
    return _Found(
        retained,
        pair_t,
        np.concatenate([oc, np.full(len(mj), -1)])[order],
        member,
        error[order],
        np.flatnonzero(picked & similar),
    )


def _old_knn(
    index: Any, states: NDArray, k: int, unbounded: NDArray, member_kth: NDArray
) -> tuple[NDArray, NDArray]:
    """The old cases' candidates of each query: its k nearest, or those within its bound.

    The queries ``unbounded`` get their k nearest; the others the first k of
    a set holding every one of their k nearest within ``sqrt(member_kth)``
    (``NeighborIndex.nearest_batch`` with ``within``: one search per group
    of bounds within a factor of 2, bounded by the group's largest).  Pairs
    sorted by query, each query's ranked.
    """
    qi_parts, ci_parts = [_EMPTY], [_EMPTY]
    free, bounded = np.flatnonzero(unbounded), np.flatnonzero(~unbounded)
    if len(free):
        qi, ci = index.nearest_batch(states[free], k)
        qi_parts.append(free[qi])
        ci_parts.append(ci)
    # one search per group of bounds within a factor of 2 (in distance) of each other
    group = np.frexp(member_kth[bounded])[1] // 2
    for g in np.unique(group).tolist():
        queries = bounded[group == g]
        within = math.sqrt(float(member_kth[queries].max()))
        qi, ci = index.nearest_batch(states[queries], k, within=within)
        qi_parts.append(queries[qi])
        ci_parts.append(ci)
    qi, ci = np.concatenate(qi_parts), np.concatenate(ci_parts)
    order = np.argsort(qi, kind="stable")
    return qi[order], ci[order]


def _earlier_d2(queries: NDArray) -> NDArray:
    """``d2[t, j]``: the squared distance of queries j < t (inf for j >= t), shape (m, m).

    Summed in dimension order, as :func:`casml.learner.neighbors.sq_norms`
    sums it: the index's value for the pair, bit for bit.
    """
    m = len(queries)
    d2 = np.zeros((m, m))
    for j in range(queries.shape[1]):
        diff = queries[None, :, j] - queries[:, None, j]
        d2 += diff * diff
    d2[np.triu_indices(m)] = np.inf
    return d2


def _retrieved(
    member: NDArray, retained: NDArray, pair_t: NDArray, first: NDArray, k: int | None
) -> NDArray:
    """Which pairs retrieval returns, given which experiences of the batch are retained.

    ``member`` is the batch experience of each pair (-1 for a case from
    before the batch), ``pair_t`` its query experience (ascending, ranked
    within it), ``first`` the first pair of each experience, ``k`` the
    number retrieved (None: every pair within the radius).
    """
    present = (member < 0) | retained[np.maximum(member, 0)]
    if k is None:
        return present
    count = np.cumsum(present)
    before = np.concatenate([[0], count])[first]  # present pairs of earlier experiences
    return present & (count - before[pair_t] <= k)


def _pair_terms(
    case_base: CaseBase,
    reuse: Any,
    predict: Predict,
    cases: NDArray,
    experiences: NDArray,
    states: NDArray,
    actions: NDArray,
    deltas: NDArray,
) -> tuple[NDArray, NDArray, NDArray]:
    """Per (case, experience) pair: similar, ``‖Δs_c - Δs‖`` and ``‖s_c - s‖``."""
    if len(cases) == 0:
        return np.zeros(0, dtype=bool), np.empty(0), np.empty(0)
    a = actions[experiences]
    s = states[experiences]
    similar = np.asarray(reuse.similar(case_base, cases, a), dtype=bool)
    # the norms as the one-at-a-time rule computes them (einsum, whose value for a row does
    # not depend on the other rows: tests/test_retention_batch.py)
    error = predict(case_base, cases, a, s) - deltas[experiences]
    gap = case_base.take("states", cases) - s
    return (
        similar,
        np.sqrt(np.einsum("ij,ij->i", error, error)),
        np.sqrt(np.einsum("ij,ij->i", gap, gap)),
    )
