"""NeighborIndex: exact ties, exact radii and batch == single, in the scan and KD-tree regimes."""

from __future__ import annotations

import itertools
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from casml.learner import neighbors
from casml.learner.neighbors import NeighborIndex

# 16384: the scan only; 8 and 32: a KD-tree over a prefix plus a scanned tail
THRESHOLDS = (16384, 8, 32)


def build(points, threshold=16384):
    index = NeighborIndex(np.shape(points)[1], brute_force_threshold=threshold, capacity=1)
    for p in np.asarray(points, dtype=float):
        index.add(p)
    return index


def reference_nearest(points, q, k):
    """The k nearest by exact squared distance (integer data), ties to the lower index."""
    d2 = ((np.asarray(points, float) - q) ** 2).sum(axis=1)
    return np.lexsort((np.arange(len(points)), d2))[:k]


def reference_within(points, q, radius):
    return np.flatnonzero(np.sqrt(((np.asarray(points, float) - q) ** 2).sum(axis=1)) <= radius)


def batch_rows(qi, pi, n_queries):
    return [pi[qi == i] for i in range(n_queries)]


grid_points = st.integers(2, 3).flatmap(
    lambda dim: st.tuples(
        arrays(np.int64, st.tuples(st.integers(1, 120), st.just(dim)), elements=st.integers(-3, 3)),
        arrays(np.int64, st.tuples(st.integers(1, 80), st.just(dim)), elements=st.integers(-4, 4)),
    )
)


# -- the tie rule ------------------------------------------------------------------------
def test_forty_points_at_distance_one_keep_the_lowest_indices():
    # 40 points at distance exactly 1 of the origin; k = 3 must give [0, 1, 2]
    ring = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]] * 10)
    for threshold in THRESHOLDS:
        index = build(ring, threshold)
        np.testing.assert_array_equal(index.nearest(np.zeros(2), 3), [0, 1, 2])
        qi, pi = index.nearest_batch(np.zeros((70, 2)), 3)  # 70: the tail's tree, too
        np.testing.assert_array_equal(pi, np.tile([0, 1, 2], 70))
        np.testing.assert_array_equal(qi, np.repeat(np.arange(70), 3))


@settings(max_examples=150, deadline=None)
@given(data=grid_points, k=st.integers(1, 12))
def test_knn_ties_on_integer_grids_match_brute_force(data, k):
    """Every path (scan, warm start, tree + tail, batch) breaks ties by the lower index."""
    points, queries = data
    queries = queries.astype(float)
    for threshold in THRESHOLDS:
        index = build(points, threshold)
        expected = [reference_nearest(points, q, k) for q in queries]
        # singles in sequence: consecutive queries exercise the scan's warm start
        for q, exp in zip(queries, expected, strict=True):
            np.testing.assert_array_equal(index.nearest(q, k), exp)
        qi, pi = index.nearest_batch(queries, k)
        for got, exp in zip(batch_rows(qi, pi, len(queries)), expected, strict=True):
            np.testing.assert_array_equal(got, exp)


def test_knn_ties_with_many_queries_use_the_tail_tree():
    """A batch of >= 64 queries serves the tail with its own KD-tree: same ties."""
    rng = np.random.default_rng(0)
    points = rng.integers(-4, 5, size=(900, 3))
    queries = rng.integers(-5, 6, size=(200, 3)).astype(float)
    index = build(points, threshold=256)
    assert index.uses_tree and len(index) > index._n_indexed  # a tree and a tail
    for k in (1, 3, 7, 40):
        qi, pi = index.nearest_batch(queries, k)
        assert index._tail_tree is not None
        for q, got in zip(queries, batch_rows(qi, pi, len(queries)), strict=True):
            np.testing.assert_array_equal(got, reference_nearest(points, q, k))
            np.testing.assert_array_equal(index.nearest(q, k), got)


def test_warm_start_does_not_change_ties():
    """A walk of nearby queries along a grid line of ties."""
    points = np.array([[x, y] for x in range(-5, 6) for y in (-1, 1)] * 2, dtype=float)
    index = build(points)
    for x in np.linspace(-5, 5, 41):
        q = np.array([x, 0.0])
        for k in (2, 4):
            np.testing.assert_array_equal(index.nearest(q, k), reference_nearest(points, q, k))


# -- the ball of a k-nearest walk (scan regime) ---------------------------------------------------
def walk(points, queries, ks, add_every=0, rng=None):
    """k-nearest queries one after another against the brute-force answer.

    Every ``add_every`` queries a point is added (as when learning): a new
    point may fall into the ball.  Returns the index and how many queries
    its ball answered.
    """
    points = [np.asarray(p, dtype=float) for p in points]
    index = build(np.array(points), 16384)
    served = 0
    for i, (q, k) in enumerate(zip(queries, ks, strict=True)):
        ball = index._ball
        before = 0 if ball is None else ball.served
        np.testing.assert_array_equal(index.nearest(q, k), reference_nearest(points, q, k))
        if ball is not None and index._ball is ball and ball.served > before:
            served += 1
        if add_every and i % add_every == add_every - 1:
            new = rng.integers(-6, 7, size=len(q)).astype(float) if rng is not None else q.copy()
            points.append(new)
            index.add(new)
    return index, served


@pytest.mark.parametrize("k", [1, 4, 9])
def test_ball_answers_a_walk_on_a_grid_of_ties_exactly(k):
    """Integer points (many equal distances) and queries stepping along lines."""
    rng = np.random.default_rng(6)
    points = rng.integers(-6, 7, size=(3000, 3))
    steps = rng.choice([-0.5, 0.0, 0.5], size=(300, 3))
    queries = np.clip(np.cumsum(steps, axis=0), -5, 5)  # on the grid's planes: ties
    index, served = walk(points, queries, [k] * len(queries))
    assert len(index) >= neighbors._BALL_MIN_POINTS
    assert served > len(queries) // 2  # the ball, not the scan, answered most of them


def test_ball_with_points_added_between_queries_and_k_changing():
    """As when learning: a point added after every query, and a k that changes."""
    rng = np.random.default_rng(7)
    points = rng.integers(-6, 7, size=(1100, 2))
    queries = np.round(np.cumsum(rng.uniform(-0.3, 0.3, size=(400, 2)), axis=0), 1)
    ks = [3] * 150 + [5] * 100 + [1] * 150
    for rng_added in (None, np.random.default_rng(8)):  # the query itself, or a random point
        _, served = walk(points, queries, ks, add_every=1, rng=rng_added)
        assert served > 100


@settings(max_examples=60, deadline=None)
@given(data=grid_points, k=st.integers(1, 12), jumps=st.booleans())
def test_ball_on_small_grids_matches_brute_force(data, k, jumps):
    """The ball's proof of exactness, on small integer grids (the ball enabled for any size)."""
    points, queries = data
    queries = queries.astype(float)
    if not jumps:  # a walk: each query half a step from the last
        queries = np.cumsum(np.sign(queries) * 0.5, axis=0)
    with (
        mock.patch.object(neighbors, "_BALL_MIN_POINTS", 1),
        mock.patch.object(neighbors, "_BALL_MAX_FRACTION", 1.0),
    ):
        walk(points, queries, [k] * len(queries))


def test_ball_survives_the_switch_to_blocks_and_is_dropped_after_rescaling():
    rng = np.random.default_rng(9)
    index = NeighborIndex(3, brute_force_threshold=1500)
    points = rng.uniform(0, 1, size=(1400, 3))
    for p in points:
        index.add(p)
    q = np.full(3, 0.5)
    index.nearest(q, 3)
    assert index._ball is not None
    index.set_scale(np.array([1.0, 2.0, 4.0]), points)
    assert index._ball is None
    scaled = points / [1.0, 2.0, 4.0]
    for p in rng.uniform(0, 1, size=(200, 3)):
        points = np.vstack([points, p])
        scaled = points / [1.0, 2.0, 4.0]
        index.add(p)
        np.testing.assert_array_equal(
            index.nearest(q, 3), reference_nearest(scaled, q / [1, 2, 4], 3)
        )
    assert index.uses_tree and index._ball is not None  # kept complete across the switch
    assert index._ball.served > 100


def test_random_queries_back_off_from_building_balls():
    """Queries that jump miss every ball: after a few, most full scans build none."""
    rng = np.random.default_rng(10)
    points = rng.uniform(0, 1, size=(3000, 3))
    index = build(points)
    built = 0
    for q in rng.uniform(0, 1, size=(200, 3)):
        before = index._ball
        np.testing.assert_array_equal(index.nearest(q, 5), reference_nearest(points, q, 5))
        built += index._ball is not None and index._ball is not before
    assert built < 40


# -- radius queries --------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(data=grid_points, radius=st.sampled_from([1.0, 2.0, 3.0, np.sqrt(2.0), np.sqrt(5.0)]))
def test_radius_on_integer_grids_finds_points_at_exactly_the_radius(data, radius):
    points, queries = data
    queries = queries.astype(float)
    for threshold in THRESHOLDS:
        index = build(points, threshold)
        expected = [reference_within(points, q, radius) for q in queries]
        for q, exp in zip(queries, expected, strict=True):
            np.testing.assert_array_equal(index.within(q, radius), exp)
        qi, pi = index.within_batch(queries, radius)
        assert np.all(np.diff(qi) >= 0)
        for got, exp in zip(batch_rows(qi, pi, len(queries)), expected, strict=True):
            np.testing.assert_array_equal(got, exp)
        mask = index.within_mask(queries, radius)
        for row, exp in zip(mask, expected, strict=True):
            np.testing.assert_array_equal(np.flatnonzero(row), exp)


@pytest.mark.parametrize("n_queries", [5, 100])  # 100: the tail's own KD-tree
def test_exact_radius_points_are_found_in_the_tree_and_in_the_tail(n_queries):
    """Points at exactly r = 5 mm, in the tree's prefix and in the scanned tail."""
    rng = np.random.default_rng(1)
    r = 0.005
    far = rng.uniform(1.0, 2.0, size=(300, 3))
    on_sphere = np.array([[r, 0, 0], [0, -r, 0], [0, 0, r], [-r, 0, 0]])
    just_out = np.array([[np.nextafter(r, 1), 0.0, 0.0], [0.0, 0.0, -np.nextafter(r, 1)]])
    points = np.vstack([on_sphere, just_out, far, on_sphere, just_out])
    index = build(points, threshold=64)
    assert index.uses_tree
    expected = np.flatnonzero(np.sqrt((points**2).sum(axis=1)) <= r)
    np.testing.assert_array_equal(expected, [0, 1, 2, 3, 306, 307, 308, 309])
    assert index._n_indexed <= 306  # the second sphere is in the scanned tail
    np.testing.assert_array_equal(index.within(np.zeros(3), r), expected)
    qi, pi = index.within_batch(np.zeros((n_queries, 3)), r)
    np.testing.assert_array_equal(pi, np.tile(expected, n_queries))
    np.testing.assert_array_equal(qi, np.repeat(np.arange(n_queries), len(expected)))


def test_tail_borderline_points_are_checked_at_their_own_index():
    """The tail scan re-checks a borderline point at its index, not its offset in the tail."""
    r = 0.5
    head = np.full((64, 2), 10.0)
    head[3] = [0.0, 0.0]  # at the query
    far = [10.0, 10.0]
    # tail offsets 2 (exactly at r, head[2] is far) and 3 (just beyond r, head[3] is near)
    tail = np.array([far, far, [r, 0.0], [np.nextafter(r, 1), 0.0]])
    points = np.vstack([head, tail])
    index = build(points, threshold=64)
    assert index._n_indexed == 64
    q = np.zeros(2)
    np.testing.assert_array_equal(index.within(q, r), [3, 66])
    np.testing.assert_array_equal(index.within_batch(q[None], r)[1], [3, 66])


# -- batch == single, above and below the threshold ---------------------------------------------
@pytest.mark.parametrize("threshold", [16384, 64])
@pytest.mark.parametrize("n_queries", [10, 300])
def test_batch_equals_a_loop_of_single_queries(threshold, n_queries):
    rng = np.random.default_rng(2)
    index = NeighborIndex(3, brute_force_threshold=threshold)
    queries = rng.uniform(0, 0.3, size=(n_queries, 3))
    for size in (50, 900, 3000):  # grows: the tree is rebuilt, the tail's tree goes stale
        while len(index) < size:
            index.add(rng.uniform(0, 0.3, size=3))
        assert index.uses_tree == (size >= threshold)
        for radius in (0.01, 0.04):
            qi, pi = index.within_batch(queries, radius)
            singles = [index.within(q, radius) for q in queries]
            for got, exp in zip(batch_rows(qi, pi, n_queries), singles, strict=True):
                np.testing.assert_array_equal(got, exp)
        for k in (1, 5, 60):
            qi, pi = index.nearest_batch(queries, k)
            np.testing.assert_array_equal(qi, np.repeat(np.arange(n_queries), min(k, size)))
            for q, got in zip(queries, batch_rows(qi, pi, n_queries), strict=True):
                np.testing.assert_array_equal(got, index.nearest(q, k))


def test_a_large_knn_batch_below_the_threshold_is_served_by_a_tree_over_every_point():
    """Ties on an integer grid: the batch tree gives every query what its single scan gives,
    and a point added after the batch is seen by the next one (the tree is not reused)."""
    grid = np.stack(np.meshgrid(*[np.arange(10.0)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    index = build(grid)  # 1,000 points, far below the threshold: no prefix tree
    assert not index.uses_tree
    queries = grid[::10] + np.array([0.5, 0.0, 0.0])  # halfway between two grid points
    qi, pi = index.nearest_batch(queries, 7)
    assert index._tail_tree is not None and index._tail_span == (0, 1000)
    for q, got in zip(queries, batch_rows(qi, pi, len(queries)), strict=True):
        np.testing.assert_array_equal(got, index.nearest(q, 7))
    index.add(queries[0])  # now the nearest point of query 0, at distance 0
    qi, pi = index.nearest_batch(queries, 7)
    assert batch_rows(qi, pi, len(queries))[0][0] == 1000
    assert index._tail_span == (0, 1001)
    small = index.nearest_batch(queries[:10], 7)  # a small batch scans (or reuses the tree)
    np.testing.assert_array_equal(small[1], pi[: len(small[1])])


def test_uses_tree_is_a_read_only_flag():
    index = NeighborIndex(2, brute_force_threshold=4)
    assert index.uses_tree is False
    for i in range(3):
        index.add(np.array([i, 0.0]))
    assert index.uses_tree is False
    index.add(np.array([3.0, 0.0]))
    assert index.uses_tree is True
    with pytest.raises(AttributeError):
        index.uses_tree = False  # type: ignore[misc]


def test_empty_batches():
    index = build(np.zeros((3, 2)))
    for qi, pi in (
        index.within_batch(np.zeros((0, 2)), 1.0),
        index.nearest_batch(np.zeros((0, 2)), 2),
    ):
        assert len(qi) == len(pi) == 0
    assert index.within_mask(np.zeros((0, 2)), 1.0).shape == (0, 3)
    empty = NeighborIndex(2)
    assert empty.within_mask(np.zeros((2, 2)), 1.0).shape == (2, 0)
    assert len(empty.nearest_batch(np.zeros((2, 2)), 3)[0]) == 0


# -- the logarithmic method: blocks merged like a binary counter, a bounded buffer -------------
def check_blocks(index):
    """The blocks cover 0..n_indexed-1 in order, sizes not increasing; the buffer is bounded."""
    cap = min(index.brute_force_threshold, neighbors._BUFFER)
    starts = [lo for lo, _ in index._blocks]
    sizes = [tree.n for _, tree in index._blocks]
    assert starts == [sum(sizes[:i]) for i in range(len(sizes))]
    assert sum(sizes) == index._n_indexed <= len(index)
    assert all(a >= b for a, b in itertools.pairwise(sizes))
    if sizes:
        assert len(index) - index._n_indexed < cap
    else:  # below the threshold: every point is scanned
        assert len(index) < index.brute_force_threshold
    assert len(sizes) <= np.log2(max(len(index), cap) / cap) + 2
    for lo, tree in index._blocks:  # each tree holds its own points, in order
        np.testing.assert_array_equal(tree.data, index._points[lo : lo + tree.n])


def test_blocks_grow_like_a_binary_counter():
    index = NeighborIndex(2, brute_force_threshold=4, capacity=1)
    rng = np.random.default_rng(11)
    seen = set()
    for _ in range(300):
        index.add(rng.uniform(size=2))
        check_blocks(index)
        seen.add(tuple(tree.n for _, tree in index._blocks))
    # with a buffer of 4 the sizes after the first block of 4 are its binary digits
    assert (4, 4) not in seen and (8, 4) in seen and (8, 4, 4) not in seen
    assert len(index._blocks) <= 7


# A sequence of operations on one index: ("add", point), ("knn", query, k), ("radius", query, r)
# on integer grids, so that many distances tie; the dimensions include 1 and 11.
def operations(dim):
    point = arrays(np.int64, st.just(dim), elements=st.integers(-3, 3))
    return st.lists(
        st.one_of(
            st.tuples(st.just("add"), point),
            st.tuples(st.just("add"), point),
            st.tuples(st.just("knn"), point, st.integers(1, 9)),
            st.tuples(st.just("radius"), point, st.sampled_from([0.0, 1.0, 2.0, np.sqrt(3.0)])),
        ),
        min_size=1,
        max_size=300,
    )


interleaved = st.sampled_from([1, 2, 3, 11]).flatmap(
    lambda dim: st.tuples(st.just(dim), operations(dim), st.sampled_from([2, 4, 8]))
)


@settings(max_examples=120, deadline=None)
@given(case=interleaved, ball=st.booleans())
def test_interleaved_inserts_and_queries_match_brute_force(case, ball):
    """Every answer, single and batch, after every insert, is the brute-force scan's, ties included.

    Small thresholds put the index in its logarithmic regime from a few points
    on (buffers of 2 to 8 points, many merges); ``ball`` lets the k-nearest
    ball serve from the first points on, built from the blocks.
    """
    dim, ops, threshold = case
    index = NeighborIndex(dim, brute_force_threshold=threshold, capacity=1)
    points: list[np.ndarray] = []
    queries = []
    with (
        mock.patch.object(neighbors, "_BALL_MIN_POINTS", 1 if ball else 10**9),
        mock.patch.object(neighbors, "_BALL_MAX_FRACTION", 1.0),
    ):
        for op in ops:
            if op[0] == "add":
                points.append(op[1].astype(float))
                index.add(points[-1])
                check_blocks(index)
                continue
            q = op[1].astype(float)
            queries.append(q)
            if op[0] == "knn":
                expected = reference_nearest(points, q, op[2]) if points else []
                np.testing.assert_array_equal(index.nearest(q, op[2]), expected)
            else:
                expected = reference_within(points, q, op[2]) if points else []
                np.testing.assert_array_equal(index.within(q, op[2]), expected)
    if not points or not queries:
        return
    for n_queries in (len(queries), 70):  # 70: the buffer's own KD-tree
        batch = np.array((queries * 70)[:n_queries])
        for k in (1, 4):
            qi, pi = index.nearest_batch(batch, k)
            for q, got in zip(batch, batch_rows(qi, pi, len(batch)), strict=True):
                np.testing.assert_array_equal(got, reference_nearest(points, q, k))
        qi, pi = index.within_batch(batch, 1.0)
        for q, got in zip(batch, batch_rows(qi, pi, len(batch)), strict=True):
            np.testing.assert_array_equal(got, reference_within(points, q, 1.0))


@pytest.mark.parametrize("dim", [3, 11])
def test_a_long_walk_with_inserts_above_the_threshold_matches_brute_force(dim):
    """As when learning: a query then an insert, along episodes that jump between starts.

    Real-valued points (few exact ties, the ball's bounds at work); the
    blocks and the ball's adaptive radius go through many merges and rebuilds.
    """
    rng = np.random.default_rng(12 + dim)
    index = NeighborIndex(dim, brute_force_threshold=64, capacity=1)
    points = np.empty((0, dim))
    served = 0
    for _ in range(30):
        state = rng.uniform(0.0, 0.5, size=dim)
        for _ in range(60):
            ball = index._ball
            before = 0 if ball is None else ball.served
            for k in (5,):
                got = index.nearest(state, k)
                if len(points):
                    d = np.sqrt(((points - state) ** 2).sum(axis=1))
                    np.testing.assert_array_equal(got, np.lexsort((np.arange(len(d)), d))[:k])
            served += ball is not None and index._ball is ball and ball.served > before
            points = np.vstack([points, state])
            index.add(state)
            state = state + rng.normal(scale=0.004, size=dim)
    check_blocks(index)
    assert served > 600  # the ball answered most of the walk's queries
    np.testing.assert_array_equal(
        index.within(state, 0.01),
        np.flatnonzero(np.sqrt(((points - state) ** 2).sum(axis=1)) <= 0.01),
    )


def test_rescaling_rebuilds_the_blocks_into_one():
    rng = np.random.default_rng(13)
    points = rng.uniform(size=(200, 3))
    index = build(points, threshold=8)
    assert len(index._blocks) > 1
    scale = np.array([1.0, 0.5, 2.0])
    index.set_scale(scale, points)
    assert [(lo, tree.n) for lo, tree in index._blocks] == [(0, 200)]
    check_blocks(index)
    q = np.array([0.5, 0.5, 0.5])
    np.testing.assert_array_equal(
        index.nearest(q, 6), reference_nearest(points / scale, q / scale, 6)
    )
