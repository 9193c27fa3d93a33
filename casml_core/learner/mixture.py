"""Scores and draws of Gaussian-mixture successor distributions.

A successor distribution whose candidates carry kernels (``scales``, the
Cholesky factors ``L_j`` of each candidate's covariance) is the mixture
``Σ_j p_j N(x_j, L_j L_jᵀ)``.  Its energy score has no closed form in more
than one dimension, so it is estimated from draws: ``n_draws`` i.i.d. draws
per query from a generator seeded with a fixed seed, scored by the unbiased
("fair") estimator

    ES ≈ (1/M) Σ_m ‖X_m − y‖ − 1/(2 M (M − 1)) Σ_{m ≠ l} ‖X_m − X_l‖,

so one distribution always gets one score.  Coverage is exact: the
marginal of a mixture along a dimension is a one-dimensional Gaussian
mixture, whose central region's ends are found by bisection on its
distribution function to 60 halvings.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

__all__ = ["ENERGY_DRAWS", "ENERGY_SEED", "mixture_draws", "mixture_energy", "mixture_inside"]

ENERGY_DRAWS = 64
"""Draws per query of the sampled energy-score estimator."""

ENERGY_SEED = 0
"""Seed of the estimator's generator: one distribution, one score."""

_BISECTIONS = 60
_BLOCK = 256  # queries per block of draws (bounds the (block, M, M) pairwise temporary)


def mixture_draws(
    centres: NDArray,
    probs: NDArray,
    scales: NDArray,
    offsets: NDArray,
    n_draws: int,
    rng: np.random.Generator,
) -> NDArray:
    """``n_draws`` draws from every query's mixture.

    Parameters
    ----------
    centres : ndarray of shape (n_candidates, state_dim)
        Candidate centres, query q's rows ``offsets[q]:offsets[q + 1]``.
    probs : ndarray of shape (n_candidates,)
        Their probabilities, summing to 1 per query.
    scales : ndarray of shape (n_candidates, state_dim, state_dim)
        Each candidate's Cholesky factor.
    offsets : ndarray of intp, shape (n_queries + 1,)
        Query boundaries; every query has a candidate.
    n_draws : int
        Draws per query.
    rng : numpy.random.Generator
        Source of the draws: ``n_queries * n_draws`` uniforms, then as many
        standard-normal vectors.

    Returns
    -------
    ndarray of shape (n_queries, n_draws, state_dim)
    """
    n_queries = len(offsets) - 1
    d = centres.shape[1]
    u = rng.random((n_queries, n_draws))
    z = rng.standard_normal((n_queries, n_draws, d))
    cum = np.cumsum(probs)
    start, stop = offsets[:-1], offsets[1:]
    before = np.where(start > 0, cum[np.maximum(start - 1, 0)], 0.0)
    total = cum[stop - 1] - before
    pick = np.searchsorted(cum, before[:, None] + u * total[:, None], side="right")
    pick = np.clip(pick, start[:, None], (stop - 1)[:, None])
    return np.asarray(centres[pick] + np.einsum("qmed,qmd->qme", scales[pick], z))


def mixture_energy(
    centres: NDArray,
    probs: NDArray,
    scales: NDArray,
    offsets: NDArray,
    observed: NDArray,
    n_draws: int = ENERGY_DRAWS,
    rng: np.random.Generator | None = None,
) -> NDArray:
    """Sampled energy score of every query's mixture at its observed next state.

    Parameters
    ----------
    centres, probs, scales, offsets
        As in :func:`mixture_draws`; every query has a candidate.
    observed : ndarray of shape (n_queries, state_dim)
        The true next states.
    n_draws : int, default=ENERGY_DRAWS
        Draws per query (>= 2).
    rng : numpy.random.Generator or None, default=None
        None: a generator seeded with :data:`ENERGY_SEED`.

    Returns
    -------
    ndarray of shape (n_queries,)
        The fair estimate of each query's score, in state units.
    """
    if rng is None:
        rng = np.random.default_rng(ENERGY_SEED)
    draws = mixture_draws(centres, probs, scales, offsets, n_draws, rng)
    out = np.empty(len(observed))
    m = n_draws
    for start in range(0, len(observed), _BLOCK):
        x = draws[start : start + _BLOCK]
        y = observed[start : start + _BLOCK]
        gap = x - y[:, None, :]
        first = np.sqrt(np.einsum("qmd,qmd->qm", gap, gap)).mean(axis=1)
        diff = x[:, :, None, :] - x[:, None, :, :]
        pair = np.sqrt(np.einsum("qmld,qmld->qml", diff, diff)).sum(axis=(1, 2))
        out[start : start + _BLOCK] = first - pair / (2.0 * m * (m - 1))
    return out


def mixture_inside(
    centres: NDArray,
    probs: NDArray,
    scales: NDArray,
    offsets: NDArray,
    observed: NDArray,
    level: float,
) -> NDArray:
    """1.0 where the observed value lies in the mixture's central region, per dimension.

    Along dimension k the marginal is ``Σ_j p_j N(x_jk, Σ_j,kk)``; its ends
    are the ``α/2`` and ``1 − α/2`` quantiles (``α = 1 − level``).

    Parameters
    ----------
    centres, probs, scales, offsets
        As in :func:`mixture_draws`; every query has a candidate.
    observed : ndarray of shape (n_queries, state_dim)
        The true next states.
    level : float
        Probability of the central region, strictly between 0 and 1.

    Returns
    -------
    ndarray of shape (n_queries, state_dim)
        1.0 inside, 0.0 outside.
    """
    counts = np.diff(offsets)
    owner = np.repeat(np.arange(len(counts)), counts)
    sd = np.sqrt(np.einsum("nde,nde->nd", scales, scales))  # row norms of L: the marginal sds
    sd = np.maximum(sd, 1e-300)
    lo_all = centres - 10.0 * sd
    hi_all = centres + 10.0 * sd
    out = np.empty(observed.shape)
    alpha = 0.5 * (1.0 - level)
    for k in range(observed.shape[1]):
        ends = []
        for target in (alpha, 1.0 - alpha):
            lo = np.full(len(counts), np.inf)
            hi = np.full(len(counts), -np.inf)
            np.minimum.at(lo, owner, lo_all[:, k])
            np.maximum.at(hi, owner, hi_all[:, k])
            for _ in range(_BISECTIONS):
                mid = 0.5 * (lo + hi)
                cdf = np.bincount(
                    owner,
                    weights=probs * ndtr((mid[owner] - centres[:, k]) / sd[:, k]),
                    minlength=len(counts),
                )
                below = cdf < target
                lo = np.where(below, mid, lo)
                hi = np.where(below, hi, mid)
            ends.append(0.5 * (lo + hi))
        out[:, k] = ((ends[0] <= observed[:, k]) & (observed[:, k] <= ends[1])).astype(float)
    return out
