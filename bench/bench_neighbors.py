"""Where the neighbour index should switch from a vectorised scan to a KD-tree.

``casml.learner.neighbors.NeighborIndex`` scans every point below
``brute_force_threshold`` (16,384 by default) and queries a KD-tree above it.
This script measures both paths on the same points, so the default can be
checked on a new machine: the median time of one radius query (about 30
neighbours) and of one 5-nearest query, for case bases of 1,000 to 262,144
points.  Points are uniform in a 0.3 m cube (an arm's workspace), queries are
other uniform points; one core, best of 5 medians.  A column times
5-nearest queries of the scan along a walk (steps of 3 mm, as a rollout's
states move), which the scan answers from its ball of nearby points; the
last one a ``nearest_batch`` of 256 walk states (what ``fit`` asks of the
case base for each 256 experiences), µs per query, best of 5.

Run ``taskset -c 0 python bench/bench_neighbors.py``; prints a markdown table.
"""

from __future__ import annotations

import time

import numpy as np

from casml.learner.neighbors import NeighborIndex

SIZES = (1_000, 4_096, 8_192, 16_384, 65_536, 262_144)
STEP = 0.003  # m, between consecutive queries of the walk
SIDE = 0.3  # m, edge of the cube the points fill
NEIGHBOURS = 30  # mean points inside the query radius
N_QUERIES = 300
REPEATS = 5


def build(points: np.ndarray, threshold: int) -> NeighborIndex:
    """An index holding ``points``, with the KD-tree above ``threshold`` points.

    Parameters
    ----------
    points : ndarray of shape (n_points, 3)
        The points, metres.
    threshold : int
        ``brute_force_threshold``; ``len(points) + 1`` keeps the scan.

    Returns
    -------
    NeighborIndex
        The filled index.
    """
    index = NeighborIndex(3, brute_force_threshold=threshold, capacity=len(points))
    for p in points:
        index.add(p)
    return index


def median_us(query, queries: np.ndarray) -> float:
    """Best-of-``REPEATS`` median time of ``query(q)`` over ``queries``, in µs.

    Parameters
    ----------
    query : callable
        One query, taking a point of shape (3,).
    queries : ndarray of shape (n_queries, 3)
        The query points.

    Returns
    -------
    float
        Microseconds.
    """
    best = np.inf
    for _ in range(REPEATS):
        times = np.empty(len(queries))
        for i, q in enumerate(queries):
            start = time.perf_counter()
            query(q)
            times[i] = time.perf_counter() - start
        best = min(best, float(np.median(times)))
    return best * 1e6


def batch_us(index: NeighborIndex, queries: np.ndarray) -> float:
    """Best-of-``REPEATS`` time of one ``nearest_batch(queries, 5)``, µs per query.

    Parameters
    ----------
    index : NeighborIndex
        The filled index.
    queries : ndarray of shape (n_queries, 3)
        The query points.

    Returns
    -------
    float
        Microseconds per query.
    """
    best = np.inf
    for _ in range(REPEATS):
        start = time.perf_counter()
        index.nearest_batch(queries, 5)
        best = min(best, time.perf_counter() - start)
    return best / len(queries) * 1e6


def main() -> None:
    """Print the scan-versus-tree table."""
    rng = np.random.default_rng(0)
    print("| points | radius (mm) | radius: scan (µs) | radius: tree (µs) "
          "| 5-nearest: scan (µs) | 5-nearest: tree (µs) "
          "| 5-nearest: scan, walk (µs) | 5-nearest: batch of 256, walk (µs each) |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in SIZES:
        points = rng.uniform(0.0, SIDE, size=(n, 3))
        queries = rng.uniform(0.05, SIDE - 0.05, size=(N_QUERIES, 3))
        steps = rng.normal(size=(N_QUERIES, 3))
        steps *= STEP / np.linalg.norm(steps, axis=1, keepdims=True)
        walk = np.clip(SIDE / 2 + np.cumsum(steps, axis=0), 0.0, SIDE)
        radius = (NEIGHBOURS * SIDE**3 / n / (4 / 3 * np.pi)) ** (1 / 3)
        scan, tree = build(points, n + 1), build(points, 1)
        row = [
            median_us(lambda q, i=scan, r=radius: i.within(q, r), queries),
            median_us(lambda q, i=tree, r=radius: i.within(q, r), queries),
            median_us(lambda q, i=scan: i.nearest(q, 5), queries),
            median_us(lambda q, i=tree: i.nearest(q, 5), queries),
            median_us(lambda q, i=scan: i.nearest(q, 5), walk),
            batch_us(tree if tree.uses_tree else scan, walk[:256]),
        ]
        cells = " | ".join(f"{t:.1f}" for t in row)
        print(f"| {n:,} | {radius * 1e3:.1f} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
