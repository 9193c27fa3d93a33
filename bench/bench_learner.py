"""Benchmark of the CASML learner on the synthetic benchmark data (``casml.datasets``).

50 trajectories of 100 states (4,950 experiences) of one smooth 3-D policy
with 0.5 mm noise per axis per step; queries along a 51st, held-out
trajectory.  For each setting and HMM size it reports the cases retained, the best
time to learn the case base and to fit the HMM (apart), the median and 95th
percentile of one ``successors`` query, ``successors_batch`` throughput, and
the peak memory (tracemalloc) of learning plus querying.

Run ``python bench/bench_learner.py [--repeats N] [--json FILE]``; it prints a
markdown table.  Pin it to one core for stable numbers: ``taskset -c 0 ...``.
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc
import warnings

import numpy as np

import casml
from casml.datasets import synthetic_benchmark

SETTINGS = {
    "paper-script (radius 25 mm, ρ .97, τ .005, σ .001)": {
        "retrieval": {"name": "radius", "radius": 0.025},
        "reuse": {"name": "cosine", "rho": 0.97},
        "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
    },
    "knn 5 (τ .005, σ .001)": {
        "retrieval": {"name": "knn", "k": 5},
        "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
    },
    "every case retained (knn 5, τ = σ = 1e-5)": {
        "retrieval": {"name": "knn", "k": 5},
        "retention": {"name": "casml", "tau": 1e-5, "sigma": 1e-5},
    },
    "library defaults (radius 1 mm)": {},
}


def measure(section: dict, n_states: int, repeats: int) -> dict[str, float]:
    """Time and measure one setting.

    Learn, fit and batch times are the best of ``repeats`` (as ``timeit``
    advises: on a shared machine noise only ever adds time); the query
    median and 95th percentile are taken over every single query of every
    pass.
    """
    train, held = synthetic_benchmark()
    config = {**section, "scoring": {"name": "hmm", "n_states": n_states}}
    learn, fit = [], []
    for _ in range(repeats):
        model = casml.CASML.from_config(config)
        t0 = time.perf_counter()
        model.fit(train)
        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.hmm  # noqa: B018  (the lazy HMM fit)
        t2 = time.perf_counter()
        learn.append(t1 - t0)
        fit.append(t2 - t1)
    S, A = held.states[:-1], held.actions
    per_query, n_candidates = [], []
    for _ in range(max(5, repeats * 4)):
        for s, a in zip(S, A, strict=True):
            t = time.perf_counter()
            succ = model.successors(s, a)
            per_query.append(time.perf_counter() - t)
            n_candidates.append(len(succ))
    SS, AA = np.tile(S, (100, 1)), np.tile(A, (100, 1))
    batch = []
    for _ in range(repeats):
        t = time.perf_counter()
        model.successors_batch(SS, AA)
        batch.append(time.perf_counter() - t)

    tracemalloc.start()
    model = casml.CASML.from_config(config).fit(train)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.hmm  # noqa: B018
    model.successors_batch(SS, AA)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {
        "cases": len(model.case_base),
        "candidates": float(np.mean(n_candidates)),
        "learn_case_base_s": float(np.min(learn)),
        "fit_hmm_s": float(np.min(fit)),
        "query_median_us": float(np.median(per_query) * 1e6),
        "query_p95_us": float(np.percentile(per_query, 95) * 1e6),
        "batch_queries_per_s": float(len(SS) / np.min(batch)),
        "peak_memory_mb": peak / 2**20,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="repeats per measurement")
    parser.add_argument("--json", help="also write the numbers to this JSON file")
    args = parser.parse_args()
    rows = []
    header = (
        "| setting | HMM states | cases | candidates/query | learn case base (s) | fit HMM (s) "
        "| learn total (s) | query median (µs) | query p95 (µs) | batch (queries/s) | peak MB |"
    )
    print(header)
    print("|---" * 11 + "|")
    for label, section in SETTINGS.items():
        for n_states in (2, 10):
            r = measure(section, n_states, args.repeats)
            rows.append({"setting": label, "n_states": n_states, **r})
            print(
                f"| {label} | {n_states} | {r['cases']} | {r['candidates']:.1f} "
                f"| {r['learn_case_base_s']:.3f} | {r['fit_hmm_s']:.3f} "
                f"| {r['learn_case_base_s'] + r['fit_hmm_s']:.3f} "
                f"| {r['query_median_us']:.1f} | {r['query_p95_us']:.1f} "
                f"| {r['batch_queries_per_s']:,.0f} | {r['peak_memory_mb']:.1f} |",
                flush=True,
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
