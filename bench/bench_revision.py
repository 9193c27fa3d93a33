"""Benchmark of case revision: what each revision strategy adds to learning.

The synthetic benchmark data (``casml.datasets.synthetic_benchmark``: 50
trajectories of 100 states, 4,950 experiences, 0.5 mm noise per axis per
step), learned with the paper's Figure-4 strategies at radius 1 mm (the
setting that retains most cases) and at 5 mm, without revision and with each
built-in revision strategy at its defaults (``competence`` with ``fraction``
0.33, ``merge``, ``replace``).  For each it reports the cases retained, the
revisions run (one per episode) and the best time of ``--repeats`` fits of
the case base (the HMM is fitted lazily by the first query, so it is not
included).

Run ``python bench/bench_revision.py [--repeats N]``; it prints a markdown
table.  Pin it to one core for stable numbers: ``taskset -c 0 ...``.
"""

from __future__ import annotations

import argparse
import time

import casml
from casml.datasets import synthetic_benchmark

REVISIONS = (None, "competence", "merge", "replace")


def main() -> None:
    """Print the table: radius, revision, cases, revisions, best fit time."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="fits per setting (best kept)")
    args = parser.parse_args()
    train, _ = synthetic_benchmark(n_train=50, n_states=100, seed=0)
    casml.CASML.paper().fit(train[:2])  # imports and first calls out of the timings
    print("| radius (mm) | revision | cases | revisions | fit (s) |")
    print("|---|---|---|---|---|")
    for radius in (0.001, 0.005):
        for revision in REVISIONS:
            best = float("inf")
            for _ in range(args.repeats):
                model = casml.CASML.paper(
                    retrieval={"name": "radius", "radius": radius}, revision=revision
                )
                t0 = time.perf_counter()
                model.fit(train)
                best = min(best, time.perf_counter() - t0)
            print(
                f"| {1e3 * radius:g} | {revision or 'none'} | {len(model.case_base)} | "
                f"{model.n_revisions_} | {best:.3f} |"
            )


if __name__ == "__main__":
    main()
