"""Candidate successor states with their probabilities, for one query or many."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from casml.errors import NoPrediction
from casml.utils.validation import check_generator

__all__ = ["Successors", "SuccessorsBatch", "normalize_log_likelihoods"]


def normalize_log_likelihoods(log_likelihoods: NDArray, offsets: NDArray | None = None) -> NDArray:
    """Softmax within each segment ``[offsets[q], offsets[q + 1])``, by log-sum-exp.

    Parameters
    ----------
    log_likelihoods : ndarray of shape (n_candidates,)
    offsets : ndarray of intp, shape (n_queries + 1,), optional
        Segment boundaries, non-decreasing, ``offsets[-1] == n_candidates``;
        None: one segment, the candidates of one query.

    Returns
    -------
    probs : ndarray of shape (n_candidates,)
        Non-negative, summing to 1 within every non-empty segment.  A segment
        whose scores are all ``-inf`` gets uniform probabilities.
    """
    n = len(log_likelihoods)
    if n == 0:
        return np.empty(0)
    if offsets is None or len(offsets) == 2:  # one query: the lean path of CASML.successors
        if n == 1:  # exp(0) / exp(0), or the uniform fallback: 1 either way
            return np.ones(1)
        if n >= 8:
            peak = log_likelihoods.max()
            if not math.isfinite(peak):
                return np.full(n, 1.0 / n)
            weights = np.exp(log_likelihoods - peak)
            weights /= weights.sum()
            return weights
        # Few candidates: the peak and the sum in Python floats, with numpy's bits (numpy
        # sums fewer than 8 values in order; a NaN makes the peak NaN, as np.max does).
        values = log_likelihoods.tolist()
        peak = max(values)
        if not math.isfinite(peak) or math.isnan(sum(values)):
            return np.full(n, 1.0 / n)
        weights = np.exp(log_likelihoods - peak)
        total = 0.0
        for weight in weights.tolist():
            total += weight
        weights /= total
        return weights
    counts = np.diff(offsets)
    owner = np.repeat(np.arange(len(counts)), counts)
    nonempty = counts > 0
    peak = np.full(len(counts), -np.inf)
    peak[nonempty] = np.maximum.reduceat(log_likelihoods, offsets[:-1][nonempty])
    all_inf = ~np.isfinite(peak)
    peak[all_inf] = 0.0
    shifted = log_likelihoods - peak[owner]
    shifted[all_inf[owner]] = 0.0  # every candidate impossible: fall back to uniform
    weights = np.exp(shifted)
    totals = np.bincount(owner, weights=weights, minlength=len(counts))
    return weights / totals[owner]


@dataclass(frozen=True, eq=False)
class Successors:
    """The successor distribution for one ``(state, action)`` query.

    Attributes
    ----------
    states : ndarray of shape (n_candidates, state_dim)
        Candidate next states ``s + Δs_c`` for the reused cases ``c``.
    probs : ndarray of shape (n_candidates,)
        Their probabilities, summing to 1 (empty when there is no candidate).
    log_likelihoods : ndarray of shape (n_candidates,)
        The scorer's log-likelihood of each ``⟨s, s + Δs_c⟩``.
    cases : ndarray of intp, shape (n_candidates,)
        Index of each candidate's case in the case base.
    scales : ndarray of shape (n_candidates, state_dim, state_dim) or None
        With a calibrated width, the Cholesky factor ``L_c`` of each
        candidate's Gaussian kernel: the distribution is the mixture
        ``Σ_c p_c N(states[c], L_c L_cᵀ)``; None: point candidates.
    fallback : bool
        True when retrieval found no case in its own sense (no case within
        the radius) and answered from its fallback (the nearest cases): a
        prediction failure of the paper's model that was not left empty.
    """

    states: NDArray
    probs: NDArray
    log_likelihoods: NDArray
    cases: NDArray
    scales: NDArray | None = None
    fallback: bool = False

    def __len__(self) -> int:
        return len(self.probs)

    @property
    def empty(self) -> bool:
        """True when there is no candidate (a prediction failure)."""
        return len(self.probs) == 0

    def sample(self, rng: np.random.Generator) -> NDArray:
        """Draw one successor state; one uniform draw from ``rng`` (and a normal vector).

        Exactly one uniform per call (then, for a mixture, one standard-normal
        vector of ``state_dim``) keeps a seeded rollout reproducible whatever
        the number of candidates.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the draw.

        Returns
        -------
        ndarray of shape (state_dim,)
            A copy of the drawn candidate, chosen with probability ``probs[c]``
            (plus ``L_c z`` for a mixture, ``z`` standard normal).

        Raises
        ------
        casml.NoPrediction
            When there is no candidate.
        ValueError
            If ``rng`` is not a numpy Generator.
        """
        check_generator(rng)
        if self.empty:
            raise NoPrediction("no candidate successor: no similar case for this state and action")
        cum = np.cumsum(self.probs)
        i = min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), len(cum) - 1)
        if self.scales is None:
            return self.states[i].copy()
        return np.asarray(
            self.states[i] + self.scales[i] @ rng.standard_normal(len(self.states[i]))
        )

    def mean(self) -> NDArray:
        """Expected next state ``Σ p_c (s + Δs_c)``, shape (state_dim,)."""
        if self.empty:
            raise NoPrediction("no candidate successor: the mean is undefined")
        return self.probs @ self.states


@dataclass(frozen=True, eq=False)
class SuccessorsBatch:
    """Successor distributions of many queries, stored flat (CSR-style).

    Candidates of query ``q`` are rows ``offsets[q]:offsets[q + 1]``.

    Attributes
    ----------
    states : ndarray of shape (n_candidates, state_dim)
    probs : ndarray of shape (n_candidates,)
    log_likelihoods : ndarray of shape (n_candidates,)
    cases : ndarray of intp, shape (n_candidates,)
    offsets : ndarray of intp, shape (n_queries + 1,)
    scales : ndarray of shape (n_candidates, state_dim, state_dim) or None
        The kernels' Cholesky factors of a mixture (see :class:`Successors`).
    fallbacks : ndarray of bool, shape (n_queries,), or None
        Which queries were answered by retrieval's fallback (see
        :attr:`Successors.fallback`); None: a retrieval without one.
    """

    states: NDArray
    probs: NDArray
    log_likelihoods: NDArray
    cases: NDArray
    offsets: NDArray
    scales: NDArray | None = None
    fallbacks: NDArray | None = None

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, q: int) -> Successors:
        if not -len(self) <= q < len(self):
            raise IndexError(f"query index {q} out of range for {len(self)} queries")
        q %= len(self)
        rows = slice(self.offsets[q], self.offsets[q + 1])
        return Successors(
            self.states[rows],
            self.probs[rows],
            self.log_likelihoods[rows],
            self.cases[rows],
            None if self.scales is None else self.scales[rows],
            False if self.fallbacks is None else bool(self.fallbacks[q]),
        )

    @property
    def counts(self) -> NDArray:
        """Number of candidates of each query, shape (n_queries,)."""
        return np.diff(self.offsets)

    @property
    def failed(self) -> NDArray:
        """Boolean mask of the queries with no candidate, shape (n_queries,)."""
        return self.counts == 0

    def sample(self, rng: np.random.Generator) -> NDArray:
        """Draw one successor per query; rows of failed queries are NaN.

        Draws ``n_queries`` uniforms from ``rng`` at once, failed queries
        included, so that a failure does not shift the other queries' draws;
        a mixture then draws ``(n_queries, state_dim)`` standard normals.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the draws.

        Returns
        -------
        ndarray of shape (n_queries, state_dim)
            Row q is query q's drawn successor, or NaN when it has no candidate.
        """
        n_queries = len(self)
        u = check_generator(rng).random(n_queries)
        d = self.states.shape[1]
        z = None if self.scales is None else rng.standard_normal((n_queries, d))
        out = np.full((n_queries, d), np.nan)
        ok = ~self.failed
        if not ok.any():
            return out
        cum = np.cumsum(self.probs)
        start, stop = self.offsets[:-1][ok], self.offsets[1:][ok]
        before = np.where(start > 0, cum[np.maximum(start - 1, 0)], 0.0)
        total = cum[stop - 1] - before
        pick = np.searchsorted(cum, before + u[ok] * total, side="right")
        pick = np.clip(pick, start, stop - 1)
        out[ok] = self.states[pick]
        if z is not None:
            assert self.scales is not None
            out[ok] += np.einsum("qed,qd->qe", self.scales[pick], z[ok])
        return out
