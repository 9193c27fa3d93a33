"""An incremental Euclidean neighbour index over a growing set of points.

The case base grows one case at a time, so the index must accept inserts
without being rebuilt each time.  Points are stored column-wise in an
augmented matrix ``[-2 pᵀ; |p|²]`` of shape (dim + 1, capacity), so the
expanded squared distance ``|p|² - 2 p·q`` of every point is one
matrix-vector product with ``[q, 1]`` (and of a block of queries one matrix
product).  Below ``brute_force_threshold`` points that vectorised scan is the
fastest radius search (``bench/bench_neighbors.py``: the scan wins up to
about 20,000 3-D points, k-nearest queries break even near 8,000); above it, a
:class:`scipy.spatial.cKDTree` covers a frozen prefix of the points and the
scan covers the tail added since.  The tree is rebuilt only when the tail
outgrows ``max(brute_force_threshold, n_tree // 4)``: amortised O(log n)
work per insert.

Radius queries are exact: the expanded form, whose rounding is bounded, gives
a superset, and only points inside the rounding band are re-checked with
``sqrt(sum((p - q) ** 2)) <= r``, so a point at exactly distance ``r`` is
found whatever path is taken.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["NeighborIndex"]

_EMPTY = np.empty(0, dtype=np.intp)
# Upper bound on the number of float64 entries in one block of a batch distance matrix.
_BLOCK_ENTRIES = 1 << 21
# Relative rounding slack of the expanded squared distance.
_SLACK = 1e-9


class NeighborIndex:
    """Radius and k-nearest queries over a growing set of points.

    Parameters
    ----------
    dim : int
        Dimension of a point.
    brute_force_threshold : int, default=16384
        Below this many points, queries scan all points; above it, a KD-tree
        over a frozen prefix serves them.
    capacity : int, default=256
        Points allocated up front.
    """

    def __init__(self, dim: int, brute_force_threshold: int = 16384, capacity: int = 256) -> None:
        self.dim = dim
        self.brute_force_threshold = brute_force_threshold
        capacity = max(1, int(capacity))
        self._points = np.empty((capacity, dim))
        self._aug = np.empty((dim + 1, capacity))  # rows: -2 p_x, ..., -2 p_d, |p|^2
        self._n = 0
        self._tree: cKDTree | None = None
        self._n_tree = 0
        self._query = np.ones(dim + 1)  # [q, 1], reused by single queries
        # k-nearest warm start: the last query, its k, and its k-th squared distance
        self._last_knn: tuple[NDArray, int, float] | None = None

    # -- maintenance ---------------------------------------------------------
    def add(self, point: NDArray) -> None:
        """Insert one point in amortised O(1) time.

        Storage doubles when full, and the KD-tree (above
        ``brute_force_threshold`` points) is rebuilt only when the points
        added since its last build outgrow a quarter of it.

        Parameters
        ----------
        point : ndarray of shape (dim,)
            The point, finite (not checked: the case base validates it).
        """
        n = self._n
        if n == len(self._points):
            points = np.empty((2 * n, self.dim))
            points[:n] = self._points
            aug = np.empty((self.dim + 1, 2 * n))
            aug[:, :n] = self._aug
            self._points, self._aug = points, aug
        self._points[n] = point
        self._aug[: self.dim, n] = point
        self._aug[: self.dim, n] *= -2.0
        self._aug[self.dim, n] = point @ point
        self._n = n = n + 1
        if n < self.brute_force_threshold:
            return
        tail = n - self._n_tree
        if self._tree is None or tail > max(self.brute_force_threshold, self._n_tree // 4):
            self._tree = cKDTree(self._points[:n].copy())
            self._n_tree = n

    def __len__(self) -> int:
        return self._n

    def _expanded(self, q: NDArray, lo: int = 0) -> NDArray:
        """``|p|² - 2 p·q`` for points ``lo..n-1``, shape (n - lo,)."""
        self._query[: self.dim] = q
        return self._query @ self._aug[:, lo : self._n]

    def _exact_within(self, cand: NDArray, q: NDArray, radius: float) -> NDArray:
        diff = self._points[cand] - q
        return cand[np.sqrt(np.einsum("ij,ij->i", diff, diff)) <= radius]

    # -- single queries --------------------------------------------------------
    def _within_scan(self, lo: int, q: NDArray, radius: float) -> NDArray:
        """Indices in ``[lo, n)`` within ``radius`` of ``q``, by a vectorised scan."""
        d2 = self._expanded(q, lo)
        qq = float(q @ q)
        r2 = radius * radius
        slack = _SLACK * (qq + r2) + 1e-300
        cand = np.nonzero(d2 <= r2 - qq + slack)[0]
        borderline = d2[cand] > r2 - qq - slack
        if borderline.any():
            exact = self._exact_within(cand[borderline], q, radius)
            cand = np.union1d(cand[~borderline], exact)
        return cand + lo if lo else cand

    def within(self, q: NDArray, radius: float) -> NDArray:
        """Indices of points within Euclidean distance ``radius`` of ``q``, ascending.

        Parameters
        ----------
        q : ndarray of shape (dim,)
            The query point.
        radius : float
            Inclusive bound, in the points' units (metres for case states).

        Returns
        -------
        ndarray of intp, shape (n_found,)
            Point indices, ascending; empty when none is near.
        """
        if self._n == 0:
            return _EMPTY
        if self._tree is None:
            return self._within_scan(0, q, radius)
        head = np.asarray(
            self._tree.query_ball_point(q, radius * (1 + _SLACK) + 1e-300), dtype=np.intp
        )
        head.sort()
        return np.concatenate(
            [self._exact_within(head, q, radius), self._within_scan(self._n_tree, q, radius)]
        )

    def nearest(self, q: NDArray, k: int) -> NDArray:
        """Indices of the ``k`` points nearest ``q`` (all points if fewer), nearest first.

        Ties in distance are broken by the lower index.  Ranks come from the
        expanded squared distance, whose rounding (~1e-16 of ``|p|²``) can
        only reorder points that are equally near to that precision.

        Consecutive queries along a trajectory are close, so the previous
        query's k-th distance bounds this one's by the triangle inequality
        (points are only ever added): the scan then partitions only the
        points inside that bound.  The result is the same as without it.

        Parameters
        ----------
        q : ndarray of shape (dim,)
            The query point.
        k : int
            Number of neighbours, >= 1.

        Returns
        -------
        ndarray of intp, shape (min(k, n_points),)
            Point indices, nearest first.
        """
        n = self._n
        if n == 0:
            return _EMPTY
        if k >= n:
            d2 = self._expanded(q)
            cand = np.arange(n)
            return cand[np.lexsort((cand, d2))]
        if self._tree is not None:
            _, head = self._tree.query(q, k=min(k, self._n_tree))
            head = np.atleast_1d(np.asarray(head, dtype=np.intp))
            d2_tail = self._expanded(q, self._n_tree)
            kt = min(k, n - self._n_tree)
            tail = np.argpartition(d2_tail, kt - 1)[:kt] + self._n_tree if kt else _EMPTY
            cand = np.concatenate([head, tail])
            self._query[: self.dim] = q
            d2 = self._query @ self._aug[:, cand]
            return cand[np.lexsort((cand, d2))[:k]]
        d2 = self._expanded(q)
        qq = float(q @ q)
        warm: NDArray | None = None
        if self._last_knn is not None and self._last_knn[1] == k:
            last_q, _, last_kth2 = self._last_knn
            bound = math.sqrt(last_kth2) + math.sqrt(float((q - last_q) @ (q - last_q)))
            bound2 = bound * bound
            inside = np.nonzero(d2 <= bound2 - qq + _SLACK * (qq + bound2) + 1e-300)[0]
            if len(inside) >= k:
                warm = inside[np.argpartition(d2[inside], k - 1)[:k]]
        cand = np.argpartition(d2, k - 1)[:k] if warm is None else warm
        result = cand[np.lexsort((cand, d2[cand]))]
        kth = self._points[result[-1]] - q
        self._last_knn = (q.copy(), k, float(kth @ kth) * (1 + _SLACK))
        return result

    # -- batch queries -----------------------------------------------------------
    @property
    def block_rows(self) -> int:
        """Queries per block, so that a block's distance matrix stays near 16 MB."""
        return max(1, _BLOCK_ENTRIES // max(self._n, 1))

    def _expanded_block(self, queries: NDArray) -> NDArray:
        """``|p|² - 2 p·q`` for a block of queries, shape (n_block, n)."""
        aug = self._aug[:, : self._n]
        d2 = queries @ aug[: self.dim]
        d2 += aug[self.dim]
        return d2

    def within_mask(self, queries: NDArray, radius: float) -> NDArray:
        """Exact boolean mask of the points within ``radius`` of each query.

        Meant for blocks of at most :attr:`block_rows` queries, as the mask is
        dense.  Only entries in the rounding band of the expanded distance are
        re-checked exactly.

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
            The query points.
        radius : float
            Inclusive bound, in the points' units.

        Returns
        -------
        ndarray of bool, shape (n_queries, n_points)
            Entry ``[i, j]`` is True when point j lies within ``radius`` of query i.
        """
        d2 = self._expanded_block(queries)
        qq = np.einsum("ij,ij->i", queries, queries)[:, None]
        r2 = radius * radius
        slack = _SLACK * (qq + r2) + 1e-300
        mask = d2 <= (r2 - qq) + slack
        band = mask & (d2 > (r2 - qq) - slack)
        if band.any():
            qi, pi = np.nonzero(band)
            diff = self._points[pi] - queries[qi]
            mask[qi, pi] = np.sqrt(np.einsum("ij,ij->i", diff, diff)) <= radius
        return mask

    def within_batch(self, queries: NDArray, radius: float) -> tuple[NDArray, NDArray]:
        """All (query, point) pairs within ``radius``, sorted by query then point.

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
            The query points.
        radius : float
            Inclusive bound, in the points' units.

        Returns
        -------
        query_index, point_index : ndarray of intp, each of shape (n_pairs,)
            The pairs, as two flat arrays (a CSR-like layout without offsets).
        """
        if self._n == 0 or len(queries) == 0:
            return _EMPTY, _EMPTY
        qi_parts, pi_parts = [], []
        for start in range(0, len(queries), self.block_rows):
            qb = queries[start : start + self.block_rows]
            qi, pi = np.nonzero(self.within_mask(qb, radius))
            qi_parts.append(qi + start)
            pi_parts.append(pi)
        return np.concatenate(qi_parts), np.concatenate(pi_parts)

    def nearest_batch(self, queries: NDArray, k: int) -> tuple[NDArray, NDArray]:
        """The ``k`` nearest points of every query as pairs sorted by query, nearest first.

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
            The query points.
        k : int
            Number of neighbours per query, >= 1.

        Returns
        -------
        query_index, point_index : ndarray of intp, each of shape (n_queries * min(k, n_points),)
            The pairs; ties in distance are broken by the lower index, as in
            :meth:`nearest`.
        """
        n = self._n
        if n == 0 or len(queries) == 0:
            return _EMPTY, _EMPTY
        if self._tree is not None:
            return self._pairs_from_lists([self.nearest(q, k) for q in queries])
        kk = min(k, n)
        qi_parts, pi_parts = [], []
        for start in range(0, len(queries), self.block_rows):
            qb = queries[start : start + self.block_rows]
            d2 = self._expanded_block(qb)
            if kk < n:
                cand = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
            else:
                cand = np.broadcast_to(np.arange(n), (len(qb), n))
            # sort each row by (squared distance, index), as nearest() does
            order = np.lexsort((cand, np.take_along_axis(d2, cand, axis=1)), axis=-1)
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
