"""An incremental Euclidean neighbour index over a growing set of points.

The case base grows one case at a time, so the index must accept inserts
without being rebuilt each time.  Points are stored column-wise in an
augmented matrix ``[-2 pᵀ; |p|²]`` of shape (dim + 1, capacity), so the
expanded squared distance ``|p|² - 2 p·q`` of every point is one
matrix-vector product with ``[q, 1]`` (and of a block of queries one matrix
product).  Below ``brute_force_threshold`` points that vectorised scan is the
fastest radius search (``bench/bench_neighbors.py``: the scan wins up to
about 20,000 3-D points, k-nearest queries break even near 8,000).  From
there on, the index is *logarithmic* (Bentley and Saxe's logarithmic method):
the points ``0..n_indexed-1`` are covered by a few static
:class:`scipy.spatial.cKDTree` *blocks* of consecutive points, their sizes
falling from the oldest block to the newest, and the points added since, at
most ``min(brute_force_threshold, 1024)`` of them, wait in a *buffer* that
every query scans (:attr:`NeighborIndex.uses_tree`).  When the buffer is
full it becomes the newest block, and while the block before it is not
larger, the two are merged into one (a tree rebuilt over both): the sizes
behave like the digits of a binary counter, so there are at most
``log2(n / buffer) + 1`` blocks and each point is rebuilt into a tree
O(log n) times, an amortised O(log² n) per insert whatever n.  A query visits
every block and the buffer: O(log n) tree queries, never a scan of O(n)
points.  Batch queries use the blocks too: one vectorised
``query_ball_point`` or ``query`` call per block for all queries (k-nearest:
the oldest, largest block first, whose k-th distances then bound, and so
prune, the search of the others); the buffer
is scanned block by block, or, for a batch of 64 queries or more, served by a
KD-tree built over it and kept until the next insert (building it costs
about what 70 scans of it cost).  :meth:`NeighborIndex.extend` inserts many
points at once (what the learner's batch retention appends), with the
answers of :meth:`NeighborIndex.add` of each in turn.

Single k-nearest queries from 1,024 points keep a *ball* (:class:`_Ball`,
a Verlet list): the points within a radius of a recent query, a few hundred
of the thousands or millions, kept complete as points are added.
Consecutive queries along a trajectory are close, so the next query is
answered from the ball alone whenever the triangle inequality proves that no
point outside it can be among its k nearest; otherwise (a jump) the query
is answered by a scan of every point (below the threshold) or by the blocks
and the buffer (above), and a new ball is built around it (from that scan,
or by one ball query per block).  Queries that keep jumping back off from
building balls.

With a per-dimension :attr:`NeighborIndex.scale`, points and queries are
divided by it before anything is measured (retrieval's ``state_scale``); a
scaled coordinate beyond :data:`casml.learner.trajectory.MAX_MAGNITUDE` is
refused (squared distances would overflow), checked only when some scale is
below 1.

Every query is exact, whatever path serves it (scan, warm-started scan, ball,
blocks and buffer, single or batch), and all paths return the same answer:

- The *distance* of a point ``p`` to a query ``q`` is
  ``sqrt(sum_j (p_j - q_j) ** 2)``, the squares summed in dimension order
  (one private function computes it for every path, so its value for a pair
  does not depend on the path).
- Radius queries: the expanded form (or each block's tree, with a radius
  widened by a relative 1e-9), whose rounding is bounded, gives a superset, and only points
  inside the rounding band are re-checked with the distance above, so a point
  at exactly distance ``r`` is found.
- k-nearest queries: the expanded form (or each block's tree) selects the k
  nearest, then every point whose expanded squared distance is within the
  rounding band of the k-th one is added (in a tree, by a ball query of its
  k-th distance), so no point tied with the k-th is missed: the union over
  the blocks and the buffer holds the k nearest of all, ties included.  The candidates are
  then ranked by (distance, index): ties in distance go to the lower index.
  Where the expanded values of the k + 1 nearest candidates are farther
  apart than their rounding band, they already give that order (no two are
  tied), and no exact distance needs computing.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from casml.learner.trajectory import MAX_MAGNITUDE

__all__ = ["NeighborIndex", "sq_norms"]

_EMPTY = np.empty(0, dtype=np.intp)
# Upper bound on the number of float64 entries in one block of a batch distance matrix.
_BLOCK_ENTRIES = 1 << 21
# Entries of one block of the internal batch scans: small enough to stay in the cache.
_SCAN_ENTRIES = 1 << 16
# Relative rounding slack of the expanded squared distance.
_SLACK = 1e-9
# Absolute slack, for distances that round to zero.
_TINY = 1e-300
# Batch queries at least this many build a KD-tree over the buffer (kept until the next
# insert): building costs about 70 scans of it.
_TAIL_TREE_QUERIES = 64
# Below the brute-force threshold, a k-nearest batch of at least _TAIL_TREE_QUERIES queries
# over at least this many points is served by a KD-tree over all of them, built for the
# batch and kept until the next insert (the buffer's tree with no blocks): ranking the
# scan's candidates costs more than the build from a few hundred points on (bench/).
_BATCH_TREE_POINTS = 512
# A warm-started k-nearest scan (or a ball) ranks up to this many points directly; more
# are first cut down to those tied with the k-th by a partition (or go to the full scan).
_RANK_AT_MOST = 128
# k-nearest scans of at least this many points keep a ball of points around the last
# query (_Ball); its radius is the k-th distance and the last step, each times these.
_BALL_MIN_POINTS = 1024
_BALL_KTH = 3.0
_BALL_STEPS = 3.0
# Above the threshold, a step this many times the walk's last step is a jump: the ball
# around the query is then sized from the walk's step, not from the jump.
_JUMP = 8.0
# Above the threshold, balls are kept near this many points (their radius adapts), and
# their radius never shrinks below kth + this factor times its usual margin.
_BALL_POINTS = 1024
_BALL_MIN_REACH = 1.0 / 64.0
# A ball holding more than this fraction of the points is not worth keeping.
_BALL_MAX_FRACTION = 0.25
# At most this many full scans in a row build no ball after balls that served nothing.
_BALL_MAX_WAIT = 31
# Above the brute-force threshold, the buffer of unindexed points holds at most this many
# (and at most the threshold): it is scanned by every query the ball does not answer.
_BUFFER = 1024
# Points per leaf of the KD-trees: 32 builds faster and answers 256-query batches faster
# than scipy's 16, at 3-D and 11-D alike (measured in docs/performance.md).
_LEAF_SIZE = 32


class NeighborIndex:
    """Radius and k-nearest queries over a growing set of points.

    Parameters
    ----------
    dim : int
        Dimension of a point.
    brute_force_threshold : int, default=16384
        Below this many points, queries scan all points; from it on, KD-tree
        blocks of the logarithmic method serve them, with a buffer of at most
        ``min(brute_force_threshold, 1024)`` points scanned.
    capacity : int, default=256
        Points allocated up front.
    """

    def __init__(self, dim: int, brute_force_threshold: int = 16384, capacity: int = 256) -> None:
        self.dim = dim
        self._scale: NDArray | None = None  # per-dimension divisor of the coordinates
        self._shrinks = False  # some scale < 1: scaled coordinates can outgrow the inputs'
        self.brute_force_threshold = brute_force_threshold
        capacity = max(1, int(capacity))
        self._points = np.empty((capacity, dim))
        self._aug = np.empty((dim + 1, capacity))  # rows: -2 p_x, ..., -2 p_d, |p|^2
        self._n = 0
        # the logarithmic method: (first point, KD-tree) of consecutive blocks covering the
        # points 0..n_indexed-1, sizes not increasing; the buffer n_indexed..n-1 is scanned
        self._blocks: list[tuple[int, cKDTree]] = []
        self._n_indexed = 0
        # batch queries only: a tree over the buffer, valid while (n_indexed, n) is unchanged
        self._tail_tree: cKDTree | None = None
        self._tail_span = (0, 0)
        self._query = np.ones(dim + 1)  # [q, 1], reused by single queries
        # k-nearest warm start: the last scanned answer (point indices, never invalidated)
        self._last_knn: NDArray | None = None
        # k-nearest queries of the scan: the points near a recent query, kept up to date
        self._ball: _Ball | None = None
        self._last_query: list[float] | None = None
        self._last_kth = 0.0  # an upper bound of the last answer's k-th distance
        self._ball_wait = 0  # full scans without a ball after the next failed one
        self._ball_skip = 0  # full scans still to go without a ball
        self._walk = 0.0  # above the threshold: the last step between queries not a jump
        self._ball_reach = 1.0  # above the threshold: the ball's radius factor f

    # -- maintenance ---------------------------------------------------------
    def add(self, point: NDArray) -> None:
        """Insert one point in amortised O(log² n) time.

        Storage doubles when full.  From ``brute_force_threshold`` points
        on, the point joins the buffer; a full buffer becomes a KD-tree
        block, merged with the blocks before it that are not larger (the
        logarithmic method), so each point is built into a tree O(log n)
        times in all.

        Parameters
        ----------
        point : ndarray of shape (dim,)
            The point, finite (not checked: the case base validates it), in
            the original coordinates (divided by :attr:`scale` here).
        """
        if self._scale is not None:
            point = self._divide(point, "a case state")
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
        if self._ball is not None:
            self._ball.offer(n, point, self._aug[:, n])
        self._n = n = n + 1
        if n < self.brute_force_threshold:
            return
        if not self._blocks or n - self._n_indexed >= min(self.brute_force_threshold, _BUFFER):
            self._flush()

    def extend(self, points: NDArray) -> None:
        """Insert many points at once, as :meth:`add` of each in turn would.

        The same stored points, the same answers to every later query; the
        blocks may be cut differently (a buffer past its size becomes one
        block), which changes the speed of a query, never its answer.
        Vectorised: O(m) array work plus the merges of the logarithmic
        method, with no per-point Python work.

        Parameters
        ----------
        points : ndarray of shape (m, dim)
            The points, finite (not checked), in the original coordinates.
        """
        m = len(points)
        if m == 0:
            return
        if self._scale is not None:
            points = self._divide(points, "one of the case states")
        n = self._n
        if n + m > len(self._points):
            capacity = max(2 * len(self._points), n + m)
            grown = np.empty((capacity, self.dim))
            grown[:n] = self._points[:n]
            aug = np.empty((self.dim + 1, capacity))
            aug[:, :n] = self._aug[:, :n]
            self._points, self._aug = grown, aug
        self._points[n : n + m] = points
        self._aug[: self.dim, n : n + m] = points.T
        self._aug[: self.dim, n : n + m] *= -2.0
        self._aug[self.dim, n : n + m] = sq_norms(self._points[n : n + m])
        self._ball = None  # single k-nearest queries build a new one
        self._n = n = n + m
        if n >= self.brute_force_threshold and (
            not self._blocks or n - self._n_indexed >= min(self.brute_force_threshold, _BUFFER)
        ):
            self._flush()

    @property
    def points(self) -> NDArray:
        """The stored points, divided by :attr:`scale` if set, shape (n_points, dim), read-only."""
        view = self._points[: self._n]
        view.flags.writeable = False
        return view

    def scaled(self, x: NDArray) -> NDArray:
        """``x`` as queries see it: floats, divided by :attr:`scale` if set.

        Parameters
        ----------
        x : ndarray of shape (n, dim)
            Points in the original coordinates.

        Returns
        -------
        ndarray of shape (n, dim)
            What :attr:`points` holds for these points once added, bit for bit.
        """
        return self._scaled_queries(x)

    def scales_within_bounds(self, x: NDArray) -> bool:
        """Whether every point of ``x`` divided by :attr:`scale` stays within the bound.

        The check :meth:`add` and the queries make (and refuse, naming
        ``retrieval.state_scale``), asked in advance without raising.

        Parameters
        ----------
        x : ndarray of shape (n, dim)
            Points in the original coordinates, each within ``MAX_MAGNITUDE``.

        Returns
        -------
        bool
        """
        if not self._shrinks:
            return True
        return bool((np.abs(x / self._scale) <= MAX_MAGNITUDE).all())

    def _flush(self) -> None:
        """Turn the buffer into the newest block and merge it like a binary counter.

        While the block before the newest is not larger than it, the two are
        replaced by one tree over both (they hold consecutive points), so the
        block sizes fall from the oldest to the newest.
        """
        blocks, n = self._blocks, self._n
        lo = self._n_indexed
        while blocks and blocks[-1][1].n <= n - lo:
            lo = blocks.pop()[0]
        blocks.append((lo, _tree(self._points[lo:n])))
        self._n_indexed = n
        self._tail_tree = None

    def __len__(self) -> int:
        return self._n

    @property
    def scale(self) -> NDArray | None:
        """Per-dimension divisor of the coordinates, or None (read-only).

        With a scale, every point and every query ``x`` is stored and compared
        as ``x / scale`` (computed once per point, once per query), so
        distances and radii are in those scaled coordinates.

        Returns
        -------
        ndarray of shape (dim,) or None
            A read-only copy of the scale given to :meth:`set_scale`.
        """
        return self._scale

    def set_scale(self, scale: NDArray | None, points: NDArray) -> None:
        """Measure distances in ``x / scale`` from now on, re-indexing every point.

        O(n log n) work: the stored points are rebuilt from ``points`` (above
        the threshold, into one KD-tree block) and the warm starts are dropped.

        Parameters
        ----------
        scale : ndarray of shape (dim,) or None
            Positive, finite divisors, one per dimension; None measures in
            the original coordinates.
        points : ndarray of shape (n_points, dim)
            Every point added so far, in the original coordinates and in the
            order they were added.
        """
        if scale is not None:
            scale = np.array(scale, dtype=float)
            scale.flags.writeable = False
        n = self._n
        self._scale = scale
        self._shrinks = scale is not None and not bool((scale >= 1.0).all())
        scaled = np.asarray(points, dtype=float)[:n]
        if scale is not None:
            scaled = self._divide(scaled, "one of the case states")
        self._points[:n] = scaled
        self._aug[: self.dim, :n] = scaled.T
        self._aug[: self.dim, :n] *= -2.0
        self._aug[self.dim, :n] = sq_norms(scaled)
        self._blocks = []
        self._n_indexed = 0
        self._tail_tree = None
        self._tail_span = (0, 0)
        if n >= self.brute_force_threshold:
            self._flush()
        self._last_knn = None
        self._last_query = None
        self._ball = None
        self._ball_wait = self._ball_skip = 0
        self._walk = 0.0
        self._ball_reach = 1.0

    def rebuild(self, points: NDArray) -> None:
        """Replace every indexed point by ``points`` (O(n) work, one rebuild).

        What a batch of case deletions or replacements needs: the index then
        holds exactly ``points``, in order, with the current :attr:`scale`.

        Parameters
        ----------
        points : ndarray of shape (n_points, dim)
            The new points, in the original coordinates.
        """
        points = np.asarray(points, dtype=float)
        n = len(points)
        if n > len(self._points):
            self._points = np.empty((n, self.dim))
            self._aug = np.empty((self.dim + 1, n))
        self._n = n
        self.set_scale(self._scale, points)

    def _expanded(self, q: NDArray, lo: int = 0) -> NDArray:
        """``|p|² - 2 p·q`` for points ``lo..n-1``, shape (n - lo,)."""
        self._query[: self.dim] = q
        return self._query @ self._aug[:, lo : self._n]

    def _exact_within(self, cand: NDArray, q: NDArray, radius: float) -> NDArray:
        """The ``cand`` whose distance to ``q`` is at most ``radius``."""
        return cand[np.sqrt(sq_norms(self._points[cand] - q)) <= radius]

    @property
    def uses_tree(self) -> bool:
        """Whether a KD-tree currently serves the queries (read-only).

        True once the index holds ``brute_force_threshold`` points: KD-tree
        blocks then cover all but the last few points, which a scan covers.
        While False, every query scans all points, and the dense
        :meth:`within_mask` costs what :meth:`within_batch` costs; while True,
        :meth:`within_batch` and :meth:`nearest_batch` are the fast batch
        forms, as :meth:`within_mask` still scans every point.

        Returns
        -------
        bool
            True when KD-tree blocks are built.
        """
        return bool(self._blocks)

    # -- single queries --------------------------------------------------------
    def _within_scan(self, lo: int, q: NDArray, radius: float) -> NDArray:
        """Indices in ``[lo, n)`` within ``radius`` of ``q``, by a vectorised scan."""
        d2 = self._expanded(q, lo)
        qq = float(q @ q)
        r2 = radius * radius
        slack = _SLACK * (qq + r2) + _TINY
        cand = (d2 <= r2 - qq + slack).nonzero()[0]
        borderline = d2[cand] > r2 - qq - slack
        if borderline.any():
            exact = self._exact_within(cand[borderline] + lo, q, radius) - lo
            cand = np.union1d(cand[~borderline], exact)
        return cand + lo if lo else cand

    def within(self, q: NDArray, radius: float) -> NDArray:
        """Indices of points within Euclidean distance ``radius`` of ``q``, ascending.

        Parameters
        ----------
        q : ndarray of shape (dim,)
            The query point.
        radius : float
            Inclusive bound, in the points' units (metres for case states),
            divided by :attr:`scale` when there is one.

        Returns
        -------
        ndarray of intp, shape (n_found,)
            Point indices, ascending; empty when none is near.
        """
        if self._n == 0:
            return _EMPTY
        if self._scale is not None:
            q = self._divide(q, "the query")
        if not self._blocks:
            return self._within_scan(0, q, radius)
        parts = [self._exact_within(head, q, radius) for head in self._block_balls(q, radius)]
        parts.append(self._within_scan(self._n_indexed, q, radius))
        return np.concatenate(parts)

    def _block_balls(self, q: NDArray, radius: float) -> list[NDArray]:
        """Per block, ascending, its points within ``radius`` of ``q`` (and a few beyond).

        A superset: the radius is widened by the rounding slack, so every
        point at distance ``radius`` or less is found.
        """
        reach = radius * (1 + _SLACK) + _TINY
        found = []
        for lo, tree in self._blocks:
            inside = np.asarray(tree.query_ball_point(q, reach), dtype=np.intp)
            inside.sort()
            inside += lo
            found.append(inside)
        return found

    @staticmethod
    def _tied_with_kth(d2: NDArray, k: int, qq: float) -> NDArray:
        """Positions in ``d2`` (expanded, len >= k) not beyond the k-th smallest, to rounding."""
        part = d2.copy()
        part.partition(k - 1)
        return (d2 <= _kth_bound(float(part[k - 1]), qq)).nonzero()[0]

    def _scan_knn(self, q: NDArray, k: int, lo: int, qq: float) -> NDArray:
        """Points in ``[lo, n)`` that may be among their k nearest to ``q`` (a superset)."""
        if k >= self._n - lo:
            return np.arange(lo, self._n)
        return self._tied_with_kth(self._expanded(q, lo), k, qq) + lo

    def _blocks_knn(self, q: NDArray, k: int) -> NDArray:
        """Points of the blocks and the buffer that may be among the k nearest to ``q``.

        Each block's k nearest with every point tied with its k-th, and the
        buffer's (a scan): a superset of the k nearest of all, ties included.
        """
        parts = [self._tree_knn(tree, lo, q, k) for lo, tree in self._blocks]
        parts.append(self._scan_knn(q, k, self._n_indexed, float(q @ q)))
        return np.concatenate(parts)

    @staticmethod
    def _tree_knn(tree: cKDTree, lo: int, q: NDArray, k: int) -> NDArray:
        """Points of ``tree`` (from ``lo``) maybe among the k nearest to ``q``, ties included."""
        size = tree.n
        if k >= size:
            return np.arange(lo, lo + size)
        dist, idx = tree.query(q, k=k + 1)
        radius = float(dist[k - 1]) * (1 + 2 * _SLACK) + _TINY
        if dist[k] > radius:  # nothing tied with the k-th
            return np.asarray(idx[:k], dtype=np.intp) + lo
        ball = np.asarray(tree.query_ball_point(q, radius), dtype=np.intp)
        return np.union1d(np.asarray(idx[:k], dtype=np.intp), ball) + lo

    def _rank(self, q: NDArray, cand: NDArray, k: int) -> NDArray:
        """The first ``k`` distinct ``cand`` by (distance, index)."""
        return cand.take(self._order(q, cand, k))

    def _order(self, q: NDArray, cand: NDArray, k: int) -> NDArray:
        """Positions in ``cand`` (distinct) of its first ``k`` by (distance, index)."""
        d2 = sq_norms(self._points.take(cand, axis=0) - q)
        return np.lexsort((cand, d2))[:k]

    def _order_expanded(
        self, q: NDArray, cand: NDArray, d2: NDArray, k: int, qq: float
    ) -> tuple[NDArray, float]:
        """:meth:`_order` of ``cand`` (>= k distinct), from their expanded ``d2``.

        Where the ``k + 1`` smallest expanded values are farther apart than
        their rounding band, their order is the order of the exact distances
        (and no two are tied), so no exact distance is needed; otherwise the
        exact ranking decides.  Also returns the k-th one's expanded value.
        """
        order = d2.argsort()
        head = d2.take(order[: k + 1]).tolist()
        # at least _kth_bound_scalar's band for every value in head, one subtraction each
        band = _SLACK * (2.0 * qq + max(abs(head[0]), abs(head[-1]))) + _TINY
        nearer = head[0]
        for farther in head[1:]:
            if farther - nearer <= band:
                order = self._order(q, cand, k)
                return order, float(d2[order[-1]])
            nearer = farther
        return order[:k], head[k - 1]

    def nearest(self, q: NDArray, k: int) -> NDArray:
        """Indices of the ``k`` points nearest ``q`` (all points if fewer), nearest first.

        Ties in distance are broken by the lower index, in every path: all
        points tied with the k-th nearest are considered, and the candidates
        are ranked by (distance, index), the distance being computed the same
        way as in :meth:`nearest_batch`, so both return the same points.

        Consecutive queries along a trajectory are close.  A query is first
        answered from the ball of points around a recent one (see
        :class:`_Ball`) when that is provably exact.  Else, below the
        threshold, the scan starts from the previous answer: its k points
        are still there (points are only ever added), so the k-th distance
        of ``q`` is at most the largest of theirs, and only the few points
        inside that bound are ranked.  Above it, a new ball around ``q``
        of a radius beyond that bound, gathered by one ball query per block,
        holds the answer; after a jump (a step much longer than the walk's
        last ones), every block is asked for its k nearest instead.  The
        result is the same whatever the path.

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
        if self._scale is not None:
            q = self._divide(q, "the query")
        if k >= n:
            return self._rank(q, np.arange(n), k)
        query = q.tolist()
        qq = math.hypot(*query) ** 2  # |q|², a scale for the rounding bands only
        last_query, self._last_query = self._last_query, query
        step = 0.0 if last_query is None else math.dist(query, last_query)
        walk, self._walk = self._walk, step  # after a jump, doubled below
        last, bound = self._last_knn, None
        if last is not None and len(last) == k:
            # the last answer's k points are within (its k-th distance + step) of q
            bound = (self._last_kth + step) * (1 + _SLACK) + _TINY
            if self._ball is not None:
                result = self._ball.nearest(self, q, query, k, qq, bound)
                if result is not None:
                    self._last_knn = result
                    return result
        if self._blocks:
            jump = walk > 0.0 and step > _JUMP * walk
            if jump:
                self._walk = 2.0 * walk
            self._last_knn = result = self._nearest_blocks(q, query, k, qq, bound, step, jump)
            return result
        d2 = self._expanded(q)  # the full scan
        build = n >= _BALL_MIN_POINTS and self._may_build_ball()
        result = None
        if build and bound is not None:  # a new ball around q holds the answer: one pass
            ball = _Ball.around(self, d2, query, qq, _BALL_KTH * bound + _BALL_STEPS * step)
            if ball is not None:
                self._ball = ball
                result = ball.nearest(
                    self, q, query, k, qq, bound, d2.take(ball.index[: ball.size])
                )
        if result is None:
            if bound is not None and last is not None:
                # every point as near as the farthest of the last answer's points, ties included
                found = (d2 <= _kth_bound_scalar(max(d2.take(last).tolist()), qq)).nonzero()[0]
                if len(found) <= _RANK_AT_MOST:
                    result = found.take(self._order_expanded(q, found, d2.take(found), k, qq)[0])
                else:
                    found = found.take(self._tied_with_kth(d2.take(found), k, qq))
            else:
                found = self._tied_with_kth(d2, k, qq)
            if result is None:
                result = self._rank(q, found, k)
            self._last_kth = kth = _kth_distance(float(d2[result[-1]]), qq)
            if build and self._ball is None:
                radius = _BALL_KTH * kth + _BALL_STEPS * step
                self._ball = _Ball.around(self, d2, query, qq, radius)
        if build and self._ball is None:
            self._ball_failed()
        self._last_knn = result
        return result

    def _nearest_blocks(
        self,
        q: NDArray,
        query: list[float],
        k: int,
        qq: float,
        bound: float | None,
        step: float,
        jump: bool,
    ) -> NDArray:
        """:meth:`nearest` above the threshold, once the ball could not answer.

        ``bound`` is an upper bound of the k-th distance of ``q`` (None when
        unknown), ``step`` the distance from the previous query and ``jump``
        whether that step is a jump (then the ball is sized from the walk's
        step, ``_walk``, instead).
        """
        build = self._n >= _BALL_MIN_POINTS and self._may_build_ball()
        result = None
        if build and bound is not None and not jump:  # a new ball around q holds the answer
            self._ball = ball = self._ball_around(q, query, bound, step)
            if ball is not None:
                result = ball.nearest(self, q, query, k, qq, bound, ball.expanded(self, q))
        if result is None:
            result = self._rank(q, self._blocks_knn(q, k), k)
            kth = float(np.sqrt(sq_norms(self._points[result[-1:]] - q))[0])
            self._last_kth = kth = kth * (1 + _SLACK) + _TINY
            if build and self._ball is None:
                self._ball = self._ball_around(q, query, kth, self._walk)
        if build and self._ball is None:
            self._ball_failed()
        return result

    def _ball_around(self, q: NDArray, query: list[float], kth: float, step: float) -> _Ball | None:
        """A ball around ``q`` from the blocks and the buffer; None if not worth it.

        ``kth`` bounds the k-th distance of ``q`` and ``step`` is the walk's
        step.  The radius is ``kth + f (2 kth + 3 step)`` (``f = 1``: the
        scan's ``3 kth + 3 step``); after a ball of ``m`` points, more than
        ``_BALL_POINTS``, ``f`` is multiplied by ``_BALL_POINTS / m``, and it
        grows by ``2 ** min(1, 3 / dim)`` (up to 1) after one of less than a
        quarter of that, so that in dense data, or in many dimensions, a ball
        stays small.
        """
        f = self._ball_reach
        radius = kth + f * ((_BALL_KTH - 1.0) * kth + _BALL_STEPS * step)
        if radius <= 0.0:
            return None
        parts = self._block_balls(q, radius)
        parts.append(self._within_scan(self._n_indexed, q, radius))
        inside = np.concatenate(parts)
        if len(inside) > _BALL_POINTS:
            self._ball_reach = max(f * _BALL_POINTS / len(inside), _BALL_MIN_REACH)
        elif 4 * len(inside) < _BALL_POINTS:  # the count grows like the radius ** dim
            self._ball_reach = min(f * 2.0 ** min(1.0, 3.0 / self.dim), 1.0)
        if len(inside) > _BALL_MAX_FRACTION * self._n:
            return None
        return _Ball(query, radius, inside, self._aug.take(inside, axis=1))

    def _may_build_ball(self) -> bool:
        """Drop the ball that just missed; whether to build a new one.

        Queries that jump (random states, a new episode) miss every ball; after
        a ball that served no query (or would hold too many points), the next
        1, then 3, 7, ... (at most ``_BALL_MAX_WAIT``) full scans build none.
        """
        ball, self._ball = self._ball, None
        if ball is not None:
            self._ball_wait = 0 if ball.served else min(2 * self._ball_wait + 1, _BALL_MAX_WAIT)
            self._ball_skip = self._ball_wait
        if self._ball_skip > 0:
            self._ball_skip -= 1
            return False
        return True

    def _ball_failed(self) -> None:
        """No ball could be built (too many points inside): wait longer before the next."""
        if self._ball_skip == 0:
            self._ball_wait = min(2 * self._ball_wait + 1, _BALL_MAX_WAIT)
            self._ball_skip = self._ball_wait

    # -- batch queries -----------------------------------------------------------
    def _scaled_queries(self, queries: NDArray) -> NDArray:
        """Queries as floats, in the scaled coordinates."""
        queries = np.asarray(queries, dtype=float)
        return queries if self._scale is None else self._divide(queries, "one of the queries")

    def _divide(self, x: NDArray, what: str) -> NDArray:
        """``x / scale``, refused when a coordinate outgrows :data:`MAX_MAGNITUDE`.

        Parameters
        ----------
        x : ndarray of shape (..., dim)
            Coordinates, in the original units (each within ``MAX_MAGNITUDE``).
        what : str
            What they are, for the message.

        Returns
        -------
        ndarray of shape (..., dim)

        Raises
        ------
        ValueError
            Naming ``retrieval.state_scale`` and the magnitude reached.
        """
        scaled = x / self._scale
        if not self._shrinks:
            return scaled
        # one query: plain floats (0.6 us for 3-D where numpy's abs and all take 3.4 us)
        within = (
            max(map(abs, scaled.tolist())) <= MAX_MAGNITUDE
            if scaled.ndim == 1
            else bool((np.abs(scaled) <= MAX_MAGNITUDE).all())
        )
        if not within:
            with np.errstate(invalid="ignore"):
                reached = float(np.max(np.abs(scaled)))
            raise ValueError(
                f"retrieval.state_scale: {what} divided by the scale has a coordinate of "
                f"magnitude {reached:.3g}; casml accepts at most {MAX_MAGNITUDE:g} (squared "
                "distances would overflow): use larger scales"
            )
        return scaled

    @property
    def block_rows(self) -> int:
        """Queries per block, so that a block's distance matrix stays near 16 MB."""
        return max(1, _BLOCK_ENTRIES // max(self._n, 1))

    def _expanded_block(self, queries: NDArray, lo: int = 0) -> NDArray:
        """``|p|² - 2 p·q`` for a block of queries and points ``lo..n-1``.

        One matrix product of the queries ``[q, 1]`` with the augmented
        points; shape (n_block, n - lo).
        """
        augmented = np.ones((len(queries), self.dim + 1))
        augmented[:, : self.dim] = queries
        return augmented @ self._aug[:, lo : self._n]

    def _within_block(self, queries: NDArray, radius: float, lo: int) -> tuple[NDArray, NDArray]:
        """Exact (query, point) pairs within ``radius`` among points ``lo..n-1``.

        Point indices relative to ``lo``, sorted by query then point.
        """
        d2 = self._expanded_block(queries, lo)
        qq = sq_norms(queries)
        r2 = radius * radius
        slack = _SLACK * (qq + r2) + _TINY
        flat = np.flatnonzero(d2 <= ((r2 - qq) + slack)[:, None])
        qi, pi = np.divmod(flat, d2.shape[1])
        border = np.flatnonzero(d2.ravel()[flat] > ((r2 - qq) - slack)[qi])
        if len(border) == 0:
            return qi, pi
        bq, bp = qi[border], pi[border]
        outside = np.sqrt(sq_norms(self._points[bp + lo] - queries[bq])) > radius
        if not outside.any():
            return qi, pi
        keep = np.ones(len(qi), dtype=bool)
        keep[border[outside]] = False
        return qi[keep], pi[keep]

    def within_mask(self, queries: NDArray, radius: float) -> NDArray:
        """Exact boolean mask of the points within ``radius`` of each query.

        Meant for blocks of at most :attr:`block_rows` queries, as the mask is
        dense; it scans every point whether or not a tree exists
        (:attr:`uses_tree`), so above the threshold :meth:`within_batch` is
        the faster form.  Only entries in the rounding band of the expanded
        distance are re-checked exactly.

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
            The query points.
        radius : float
            Inclusive bound, in the points' units (divided by :attr:`scale` if set).

        Returns
        -------
        ndarray of bool, shape (n_queries, n_points)
            Entry ``[i, j]`` is True when point j lies within ``radius`` of query
            i, exactly as :meth:`within` finds it.
        """
        queries = self._scaled_queries(queries)
        mask = np.zeros((len(queries), self._n), dtype=bool)
        if self._n:
            qi, pi = self._scan_pairs(queries, radius, 0)
            mask[qi, pi] = True
        return mask

    def _scan_pairs(self, queries: NDArray, radius: float, lo: int) -> tuple[NDArray, NDArray]:
        """(query, point) pairs within ``radius`` among points ``lo..n-1``, blockwise."""
        rows = max(1, _SCAN_ENTRIES // max(self._n - lo, 1))
        qi_parts, pi_parts = [_EMPTY], [_EMPTY]
        for start in range(0, len(queries), rows):
            qi, pi = self._within_block(queries[start : start + rows], radius, lo)
            qi_parts.append(qi + start)
            pi_parts.append(pi + lo)
        return np.concatenate(qi_parts), np.concatenate(pi_parts)

    def within_batch(self, queries: NDArray, radius: float) -> tuple[NDArray, NDArray]:
        """All (query, point) pairs within ``radius``, sorted by query then point.

        With KD-tree blocks (:attr:`uses_tree`), one vectorised ball query per
        block serves all queries and a blocked scan (or, for 64 queries or
        more, a tree) covers the buffer; otherwise a blocked scan covers all
        points.  The pairs of
        query ``i`` are exactly ``within(queries[i], radius)``.

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
            The query points.
        radius : float
            Inclusive bound, in the points' units (divided by :attr:`scale` if set).

        Returns
        -------
        query_index, point_index : ndarray of intp, each of shape (n_pairs,)
            The pairs, as two flat arrays (a CSR-like layout without offsets).
        """
        queries = self._scaled_queries(queries)
        if self._n == 0 or len(queries) == 0:
            return _EMPTY, _EMPTY
        if not self._blocks:
            return self._scan_pairs(queries, radius, 0)
        parts = [self._tree_within_pairs(tree, lo, queries, radius) for lo, tree in self._blocks]
        if self._n > self._n_indexed:
            tail_tree = self._tail_tree_for(len(queries))
            if tail_tree is None:
                parts.append(self._scan_pairs(queries, radius, self._n_indexed))
            else:
                parts.append(self._tree_within_pairs(tail_tree, self._n_indexed, queries, radius))
        if len(parts) == 1:
            return parts[0]
        # each part holds consecutive points after the previous part's, sorted by (query,
        # point): a stable sort by query keeps (query, point) order
        qi = np.concatenate([part[0] for part in parts])
        pi = np.concatenate([part[1] for part in parts])
        order = np.argsort(qi, kind="stable")
        return qi[order], pi[order]

    def _tail_tree_for(self, n_queries: int) -> cKDTree | None:
        """A KD-tree over the buffer ``n_indexed..n-1`` for a large batch, or None to scan it."""
        span = (self._n_indexed, self._n)
        if self._tail_tree is None or self._tail_span != span:
            if n_queries < _TAIL_TREE_QUERIES:
                return None
            self._tail_tree = _tree(self._points[span[0] : span[1]])
            self._tail_span = span
        return self._tail_tree

    def _tree_within_pairs(
        self, tree: cKDTree, lo: int, queries: NDArray, radius: float
    ) -> tuple[NDArray, NDArray]:
        """Exact (query, point) pairs within ``radius`` among ``tree``'s points (from ``lo``)."""
        balls = tree.query_ball_point(queries, radius * (1 + _SLACK) + _TINY, return_sorted=True)
        qi, pi = _flatten(balls)
        pi += lo
        keep = np.sqrt(sq_norms(self._points[pi] - queries[qi])) <= radius
        return qi[keep], pi[keep]

    def _scan_knn_pairs(self, queries: NDArray, k: int, lo: int) -> tuple[NDArray, NDArray]:
        """Pairs that may be among each query's k nearest of points ``lo..n-1`` (ties included)."""
        m = self._n - lo
        n_queries = len(queries)
        if k >= m:
            return np.repeat(np.arange(n_queries), m), np.tile(np.arange(lo, self._n), n_queries)
        rows = max(1, _SCAN_ENTRIES // m)
        qi_parts, pi_parts = [_EMPTY], [_EMPTY]
        for start in range(0, n_queries, rows):
            qb = queries[start : start + rows]
            d2 = self._expanded_block(qb, lo)
            bound = _kth_bound(np.partition(d2, k - 1, axis=1)[:, k - 1], sq_norms(qb))
            qi, pi = np.divmod(np.flatnonzero(d2 <= bound[:, None]), m)
            qi_parts.append(qi + start)
            pi_parts.append(pi + lo)
        return np.concatenate(qi_parts), np.concatenate(pi_parts)

    def _tree_knn_pairs(
        self,
        tree: cKDTree,
        lo: int,
        size: int,
        queries: NDArray,
        k: int,
        bound: float = math.inf,
    ) -> tuple[NDArray, NDArray, NDArray | None]:
        """Pairs that may be among each query's k nearest of the ``size`` points of ``tree``.

        The tree holds points ``lo..lo+size-1``; ties with the k-th are included.
        Points farther than ``bound`` are left out (it must exceed the k-th
        distance of every query among all points, ties included: the tree
        search is pruned there).  Also returns the k-th distances found
        (an upper bound of each query's k-th distance; inf where fewer than
        k points are within ``bound``), or None when the tree has at most
        k points.
        """
        n_queries = len(queries)
        if k >= size:
            return (
                np.repeat(np.arange(n_queries), size),
                np.tile(np.arange(lo, lo + size), n_queries),
                None,
            )
        dist, idx = tree.query(queries, k=k + 1, distance_upper_bound=bound)
        qi = np.repeat(np.arange(n_queries), k)
        pi = np.asarray(idx[:, :k], dtype=np.intp).ravel()
        if bound < math.inf:  # points beyond the bound are reported as index `size`
            found = pi < size
            qi, pi = qi[found], pi[found]
        kth = dist[:, k - 1]
        radius = kth * (1 + 2 * _SLACK) + _TINY
        tied = np.flatnonzero((dist[:, k] <= radius) & (kth < math.inf))  # tied with the k-th
        if len(tied):
            ball_qi, ball_pi = _flatten(tree.query_ball_point(queries[tied], radius[tied]))
            qi = np.concatenate([qi, tied[ball_qi]])
            pi = np.concatenate([pi, ball_pi])
        return qi, pi + lo, kth

    def _rank_pairs(
        self, queries: NDArray, qi: NDArray, pi: NDArray, k: int
    ) -> tuple[NDArray, NDArray]:
        """Each query's first ``k`` distinct candidates by (distance, index), as pairs."""
        d2 = sq_norms(self._points[pi] - queries[qi])
        order = np.lexsort((pi, d2, qi))
        qi, pi = qi[order], pi[order]
        if len(qi) > 1:  # a candidate found twice is adjacent to itself
            new = np.ones(len(qi), dtype=bool)
            new[1:] = (qi[1:] != qi[:-1]) | (pi[1:] != pi[:-1])
            qi, pi = qi[new], pi[new]
        starts = np.searchsorted(qi, np.arange(len(queries)))
        keep = np.arange(len(qi)) - starts[qi] < k
        return qi[keep], pi[keep]

    def nearest_batch(
        self, queries: NDArray, k: int, within: float = math.inf
    ) -> tuple[NDArray, NDArray]:
        """The ``k`` nearest points of every query as pairs sorted by query, nearest first.

        With KD-tree blocks (:attr:`uses_tree`), one vectorised tree query per
        block (and one ball query for the queries with a tie at its k-th
        distance) serves all queries and a blocked scan (or, for 64 queries or
        more, a tree) covers the buffer; otherwise a blocked scan covers all points, except for a
        batch of at least 64 queries over at least 512 points, which a KD-tree
        over every point serves (built for it, kept until the next insert).

        Parameters
        ----------
        queries : ndarray of shape (n_queries, dim)
            The query points.
        k : int
            Number of neighbours per query, >= 1.
        within : float, default=inf
            A distance (scaled units) beyond which points need not be found,
            which prunes the tree searches: each query's pairs are then the
            first ``k`` by (distance, index) of a set of points that holds
            every one of its ``k`` nearest within ``within`` (so exactly its
            ``k`` nearest when they are all that near; maybe fewer than ``k``).

        Returns
        -------
        query_index, point_index : ndarray of intp, each of shape (n_pairs,)
            The pairs; without ``within`` (``n_queries * min(k, n_points)`` of
            them), the points of query ``i`` are exactly
            ``nearest(queries[i], k)``, ties in distance broken by the lower index.
        """
        queries = self._scaled_queries(queries)
        n = self._n
        if n == 0 or len(queries) == 0:
            return _EMPTY, _EMPTY
        if not self._blocks:
            whole = None
            if n >= _BATCH_TREE_POINTS:
                whole = self._tail_tree_for(len(queries))  # every point: no prefix tree
            if whole is None:
                qi, pi = self._scan_knn_pairs(queries, k, 0)
            else:
                qi, pi, _ = self._tree_knn_pairs(whole, 0, n, queries, k)
        else:
            # the oldest (largest) block first: its k-th distances (once every query has k
            # points in it) bound every query's, which prunes the search of the other blocks
            # (one bound for all: scipy takes a scalar), as `within` does
            bound = within * (1 + 4 * _SLACK) + _TINY
            parts = []
            for lo, tree in self._blocks:
                qi, pi, kth = self._tree_knn_pairs(tree, lo, tree.n, queries, k, bound)
                parts.append((qi, pi))
                if kth is not None:
                    bound = min(bound, float(kth.max()) * (1 + 4 * _SLACK) + _TINY)
            if n > self._n_indexed:
                tail_tree = self._tail_tree_for(len(queries))
                if tail_tree is None:
                    parts.append(self._scan_knn_pairs(queries, k, self._n_indexed))
                else:
                    qi, pi, _ = self._tree_knn_pairs(
                        tail_tree, self._n_indexed, n - self._n_indexed, queries, k, bound
                    )
                    parts.append((qi, pi))
            qi = np.concatenate([part[0] for part in parts])
            pi = np.concatenate([part[1] for part in parts])
        return self._rank_pairs(queries, qi, pi, min(k, n))


class _Ball:
    """The points within ``radius`` of a recent k-nearest query ``centre``, kept up to date.

    A Verlet list: consecutive queries along a trajectory are close, so most
    of them can be answered from the few points of the ball instead of a scan
    of every point.  For a query ``q`` at distance ``delta`` of the centre,
    every point outside the ball is farther from ``q`` than ``radius - delta``
    (triangle inequality); when the k-th nearest point of the ball is nearer
    than that, with the rounding slack, it is the k-th nearest of all points,
    ties included, and the answer is exact.  Otherwise :meth:`nearest` returns
    None and the caller scans every point, or asks the blocks (and builds a
    new ball).

    The ball holds every point within ``radius`` (and possibly a few beyond,
    within the rounding slack): built from a full scan, or from one ball
    query per block and the buffer's scan, it is offered every point added
    after (:meth:`offer`).
    """

    __slots__ = ("aug", "centre", "index", "radius", "served", "size")

    def __init__(self, centre: list[float], radius: float, index: NDArray, aug: NDArray) -> None:
        self.centre = centre
        self.radius = radius
        self.size = len(index)
        capacity = max(2 * self.size, 16)
        self.index = np.empty(capacity, dtype=np.intp)
        self.index[: self.size] = index
        self.aug = np.empty((len(aug), capacity))
        self.aug[:, : self.size] = aug
        self.served = 0  # queries answered

    @classmethod
    def around(
        cls, owner: NeighborIndex, d2: NDArray, centre: list[float], qq: float, radius: float
    ) -> _Ball | None:
        """The ball of ``radius`` around a query, from its full scan; None if not worth it.

        ``d2`` is that scan's expanded squared distances (of every point), and
        ``centre`` the query as a list.
        """
        r2 = radius * radius
        inside = (d2 <= r2 - qq + _SLACK * (qq + r2) + _TINY).nonzero()[0]
        if radius <= 0.0 or len(inside) > _BALL_MAX_FRACTION * len(d2):
            return None
        return cls(centre, radius, inside, owner._aug.take(inside, axis=1))

    def expanded(self, owner: NeighborIndex, q: NDArray) -> NDArray:
        """The expanded squared distances ``|p|² - 2 p·q`` of the ball's points, shape (size,)."""
        owner._query[: owner.dim] = q
        return owner._query @ self.aug[:, : self.size]

    def offer(self, i: int, point: NDArray, aug: NDArray) -> None:
        """Take point ``i`` (with its augmented column) if it lies within the radius."""
        if math.dist(point.tolist(), self.centre) > self.radius * (1 + _SLACK) + _TINY:
            return
        if self.size == len(self.index):
            index = np.empty(2 * self.size, dtype=np.intp)
            index[: self.size] = self.index
            grown = np.empty((len(self.aug), 2 * self.size))
            grown[:, : self.size] = self.aug
            self.index, self.aug = index, grown
        self.index[self.size] = i
        self.aug[:, self.size] = aug
        self.size += 1

    def nearest(
        self,
        owner: NeighborIndex,
        q: NDArray,
        query: list[float],
        k: int,
        qq: float,
        bound: float,
        scanned: NDArray | None = None,
    ) -> NDArray | None:
        """:meth:`NeighborIndex.nearest` from the ball's points, or None if it cannot tell.

        ``bound`` is an upper bound of the k-th distance of ``q`` (from the
        previous answer), ``query`` is ``q`` as a list.  ``scanned``, the
        expanded squared distances of the ball's points to ``q``, says that
        the ball was just built around ``q`` from its full scan (that query
        does not count as served).
        """
        size = self.size
        if size <= k:
            return None
        if scanned is None:
            owner._query[: owner.dim] = q
            d2 = owner._query @ self.aug[:, :size]
        else:
            d2 = scanned
        b2 = bound * bound
        found = (d2 <= b2 - qq + _SLACK * (qq + b2) + _TINY).nonzero()[0]
        if len(found) < k:
            return None
        cand, found_d2 = self.index.take(found), d2.take(found)
        if len(found_d2) > _RANK_AT_MOST:  # first cut down to the k-th and its ties
            tied = owner._tied_with_kth(found_d2, k, qq)
            cand, found_d2 = cand.take(tied), found_d2.take(tied)
        order, kth = owner._order_expanded(q, cand, found_d2, k, qq)
        kth = _kth_distance(kth, qq)
        # every point outside the ball is farther than `reach` from q
        reach = self.radius * (1 - _SLACK) - math.dist(query, self.centre) * (1 + _SLACK) - _TINY
        if kth >= reach * (1 - _SLACK):
            return None
        owner._last_kth = kth
        self.served += scanned is None
        return cand.take(order)


def _tree(points: NDArray) -> cKDTree:
    """A KD-tree over a copy of ``points`` (sliding-midpoint splits: half the build time).

    The copy keeps the tree valid whatever happens to the array it came from
    (the index grows and rescales its storage in place); the split rule
    changes the speed of a query, never its answer.
    """
    return cKDTree(points.copy(), leafsize=_LEAF_SIZE, balanced_tree=False)


def _kth_bound(kth: Any, qq: Any) -> Any:
    """Largest expanded squared distance ``|p|² - 2 p·q`` still tied with the k-th one.

    ``kth`` is the k-th smallest expanded value and ``qq`` is ``|q|²`` (floats,
    or arrays for a block of queries); the slack covers the rounding of the
    expanded form, so every point at the k-th distance is within the bound.
    """
    return kth + _SLACK * (qq + np.maximum(kth + qq, 0.0)) + _TINY


def _kth_bound_scalar(kth: float, qq: float) -> float:
    """:func:`_kth_bound` of Python floats, without numpy's per-call overhead."""
    return kth + _SLACK * (qq + max(kth + qq, 0.0)) + _TINY


def _kth_distance(kth: float, qq: float) -> float:
    """An upper bound of the distance whose expanded squared value is ``kth``."""
    return math.sqrt(max(_kth_bound_scalar(kth, qq) + qq, 0.0))


def sq_norms(diff: NDArray) -> NDArray:
    """Squared norms of the rows of ``diff``, summed in dimension order.

    Elementwise products and sums only (no BLAS, no pairwise reduction), so
    the value for a row does not depend on how many rows come with it: every
    query path ranks and re-checks with bit-identical distances.

    Parameters
    ----------
    diff : ndarray of shape (n, dim)
        Rows, e.g. differences of points.

    Returns
    -------
    ndarray of shape (n,)
        ``sum_j diff[:, j] ** 2``, summed for ``j = 0, 1, ...`` in turn.
    """
    squares = diff * diff
    if diff.shape[1] == 1:
        return squares[:, 0]
    out = squares[:, 0] + squares[:, 1]
    for j in range(2, diff.shape[1]):
        out += squares[:, j]
    return out


def _flatten(lists: NDArray) -> tuple[NDArray, NDArray]:
    """(row, item) pairs of an object array of index lists, in order."""
    counts = np.fromiter(map(len, lists), dtype=np.intp, count=len(lists))
    items = np.fromiter(
        itertools.chain.from_iterable(lists), dtype=np.intp, count=int(counts.sum())
    )
    return np.repeat(np.arange(len(lists)), counts), items
