"""An incremental Euclidean neighbour index over a growing set of points.

The case base grows one case at a time, so the index must accept inserts
without being rebuilt each time.  Below ``brute_force_threshold`` points a
vectorised brute-force scan is fastest (measured in ``bench/bench_learner.py``);
above it, a :class:`scipy.spatial.cKDTree` covers a frozen prefix of the points
and a brute-force scan covers the tail added since.  The tree is rebuilt only
when the tail outgrows ``max(brute_force_threshold, n_tree // 4)``, so rebuilds
are amortised O(log n) per insert.

Distances are compared exactly (``sqrt(sum((p - q) ** 2)) <= r``) on a
superset found with the cheaper expanded form ``|p|^2 - 2 p.q + |q|^2``, so a
point at exactly distance ``r`` is found whatever path is taken.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["NeighborIndex"]

_EMPTY = np.empty(0, dtype=np.intp)
# Upper bound on the number of float64 entries in one block of a batch distance matrix.
_BLOCK_ENTRIES = 1 << 21


class NeighborIndex:
    """Radius and k-nearest queries over ``points[:n]`` of a growing array.

    The index does not own the points: it reads them from the array passed to
    :meth:`sync` (the case base's state column), which may be reallocated as
    it grows.

    Parameters
    ----------
    dim : int
        Dimension of a point.
    brute_force_threshold : int, default=4096
        Below this many points, queries scan all points; above it, a KD-tree
        over a frozen prefix serves them.
    """

    def __init__(self, dim: int, brute_force_threshold: int = 4096) -> None:
        self.dim = dim
        self.brute_force_threshold = brute_force_threshold
        self._points = np.empty((0, dim))
        self._sq = np.empty(0)
        self._n = 0
        self._tree: cKDTree | None = None
        self._n_tree = 0

    # -- maintenance ---------------------------------------------------------
    def sync(self, points: NDArray, sq_norms: NDArray, n: int) -> None:
        """Point the index at ``points[:n]`` (with squared norms ``sq_norms[:n]``).

        Called by the case base after every insert; O(1) unless the KD-tree's
        tail has outgrown its bound, in which case the tree is rebuilt.
        """
        self._points = points
        self._sq = sq_norms
        self._n = n
        if n < self.brute_force_threshold:
            self._tree, self._n_tree = None, 0
            return
        tail = n - self._n_tree
        if self._tree is None or tail > max(self.brute_force_threshold, self._n_tree // 4):
            self._tree = cKDTree(points[:n].copy())
            self._n_tree = n

    def __len__(self) -> int:
        return self._n

    # -- single queries --------------------------------------------------------
    def _within_scan(self, lo: int, q: NDArray, radius: float) -> NDArray:
        """Indices in ``[lo, n)`` within ``radius`` of ``q`` by a vectorised scan.

        The expanded form ``|p|^2 - 2 p.q`` is compared with a bound widened by
        a rounding slack; only points inside the slack band are re-checked with
        the exact distance, so the result equals the exact predicate.
        """
        d2 = self._points[lo : self._n] @ q
        d2 *= -2.0
        d2 += self._sq[lo : self._n]
        qq = float(q @ q)
        r2 = radius * radius
        slack = 1e-9 * (qq + r2) + 1e-300
        cand = np.flatnonzero(d2 <= r2 - qq + slack)
        borderline = d2[cand] > r2 - qq - slack
        if borderline.any():
            diff = self._points[lo + cand[borderline]] - q
            exact = np.sqrt(np.einsum("ij,ij->i", diff, diff)) <= radius
            keep = ~borderline
            keep[borderline] = exact
            cand = cand[keep]
        return cand + lo if lo else cand

    def within(self, q: NDArray, radius: float) -> NDArray:
        """Indices of points within Euclidean distance ``radius`` of ``q``, ascending.

        Parameters
        ----------
        q : ndarray of shape (dim,)
        radius : float
            Inclusive bound, in the points' units.

        Returns
        -------
        ndarray of intp
        """
        if self._n == 0:
            return _EMPTY
        if self._tree is None:
            return self._within_scan(0, q, radius)
        head = np.asarray(
            self._tree.query_ball_point(q, radius * (1 + 1e-9) + 1e-300), dtype=np.intp
        )
        head.sort()
        diff = self._points[head] - q
        head = head[np.sqrt(np.einsum("ij,ij->i", diff, diff)) <= radius]
        return np.concatenate([head, self._within_scan(self._n_tree, q, radius)])

    def nearest(self, q: NDArray, k: int) -> NDArray:
        """Indices of the ``k`` points nearest ``q`` (all points if fewer), nearest first.

        Ties in distance are broken by the lower index.
        """
        n = self._n
        if n == 0:
            return _EMPTY
        if self._tree is None or k >= n:
            d2 = self._sq[:n] - 2.0 * (self._points[:n] @ q)
            cand = np.arange(n) if k >= n else np.argpartition(d2, k - 1)[:k]
        else:
            _, head = self._tree.query(q, k=min(k, self._n_tree))
            head = np.atleast_1d(np.asarray(head, dtype=np.intp))
            tail_pts = self._points[self._n_tree : n]
            d2 = self._sq[self._n_tree : n] - 2.0 * (tail_pts @ q)
            kt = min(k, n - self._n_tree)
            tail = np.argpartition(d2, kt - 1)[:kt] + self._n_tree if kt else _EMPTY
            cand = np.concatenate([head, tail])
        diff = self._points[cand] - q
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        order = np.lexsort((cand, dist))[:k]
        return cand[order]

    # -- batch queries -----------------------------------------------------------
    def within_batch(self, queries: NDArray, radius: float) -> tuple[NDArray, NDArray]:
        """All (query, point) pairs within ``radius``, sorted by query then point.

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
        radius : float

        Returns
        -------
        query_index, point_index : ndarray of intp, each of shape (n_pairs,)
        """
        n = self._n
        if n == 0 or len(queries) == 0:
            return _EMPTY, _EMPTY
        if self._tree is not None:
            return self._pairs_from_lists([self.within(q, radius) for q in queries])
        qi_parts, pi_parts = [], []
        pts, sq = self._points[:n], self._sq[:n]
        block = max(1, _BLOCK_ENTRIES // n)
        r2 = radius * radius
        for start in range(0, len(queries), block):
            qb = queries[start : start + block]
            qq = np.einsum("ij,ij->i", qb, qb)
            d2 = sq[None, :] - 2.0 * (qb @ pts.T)
            bound = (r2 - qq) + 1e-9 * (qq + r2) + 1e-300
            qi, pi = np.nonzero(d2 <= bound[:, None])
            diff = pts[pi] - qb[qi]
            keep = np.sqrt(np.einsum("ij,ij->i", diff, diff)) <= radius
            qi_parts.append(qi[keep] + start)
            pi_parts.append(pi[keep])
        return np.concatenate(qi_parts), np.concatenate(pi_parts)

    def nearest_batch(self, queries: NDArray, k: int) -> tuple[NDArray, NDArray]:
        """The ``k`` nearest points of every query as pairs sorted by query, nearest first."""
        n = self._n
        if n == 0 or len(queries) == 0:
            return _EMPTY, _EMPTY
        if self._tree is not None:
            return self._pairs_from_lists([self.nearest(q, k) for q in queries])
        pts, sq = self._points[:n], self._sq[:n]
        kk = min(k, n)
        block = max(1, _BLOCK_ENTRIES // n)
        qi_parts, pi_parts = [], []
        for start in range(0, len(queries), block):
            qb = queries[start : start + block]
            d2 = sq[None, :] - 2.0 * (qb @ pts.T)
            if kk < n:
                cand = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
            else:
                cand = np.broadcast_to(np.arange(n), (len(qb), n))
            diff = pts[cand] - qb[:, None, :]
            dist = np.sqrt(np.einsum("qkd,qkd->qk", diff, diff))
            # sort each row by (distance, index)
            order = np.lexsort((cand, dist), axis=-1)
            cand = np.take_along_axis(cand, order, axis=1)
            qi_parts.append(np.repeat(np.arange(start, start + len(qb)), kk))
            pi_parts.append(cand.ravel())
        return np.concatenate(qi_parts), np.concatenate(pi_parts)

    @staticmethod
    def _pairs_from_lists(lists: list[NDArray]) -> tuple[NDArray, NDArray]:
        counts = np.fromiter((len(x) for x in lists), dtype=np.intp, count=len(lists))
        qi = np.repeat(np.arange(len(lists)), counts)
        pi = np.concatenate(lists) if lists else _EMPTY
        return qi, pi.astype(np.intp, copy=False)
