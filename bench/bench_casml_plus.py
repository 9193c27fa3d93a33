"""Benchmark casml_plus (issue 17) against the paper's CASML and the baselines, in one run.

Data: the MuJoCo Nao arm (Cartesian control) and the Figure-4 policy
``lift`` (74 steps), 50 training trajectories (seed 0) and 14 held-out ones
(seed 1), of which the first 1,000 transitions are the query.  For each
model, alternating, ``--repeats`` times (median and best kept):

* **fit**: ``model.fit(train)`` and one query (the lazy parts fit there:
  the paper's HMM, casml_plus's leave-one-out choices and width);
* **query**: one ``successors_batch`` of the 1,000 transitions;
* **query of 100**: ten ``successors_batch`` calls of 100 of them each (a
  planner's batch: CEM asks for 100-1,000 successors at a time), per call.

Targets of issue 17: casml_plus fits in <= 1 s at 50 trajectories and
answers the 1,000 queries in <= 1/5 of the GP's time; the ratios are of
times measured in this one run.  Every model runs with BLAS limited to one
thread, as in the experiments' units, so a fit's or a query's CPU time
(also printed) is its wall time on an idle core: the targets judge it,
since on the shared machine the wall clock is mostly the neighbours'.
Run ``python bench/bench_casml_plus.py [--repeats N] [--json FILE]``; it
prints a markdown table and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

import casml
from casml.metrics import heldout_transitions
from casml.policies import scripted

N_TRAIN, N_TEST, N_QUERIES, N_SMALL = 50, 14, 1000, 100
FIT_TARGET_S = 1.0
QUERY_TARGET = 0.2  # of the GP's query time

MODELS: dict[str, dict[str, Any]] = {
    # the two presets (casml.learner.presets): casml.CASML() and casml.CASML.paper()
    "casml_plus": {"preset": "default"},
    "casml (paper, Figure 4)": {"preset": "paper"},
    "knn_gaussian": {"name": "knn_gaussian", "k": 10, "n_candidates": 32},
    "gp": {"name": "gp", "max_train": 300, "n_candidates": 32},
}


def build(config: dict[str, Any]) -> Any:
    """A fresh, unfitted model of one section (``name`` absent: CASML).

    Parameters
    ----------
    config : dict
        A model section.

    Returns
    -------
    casml.TransitionModel
    """
    from casml.registry import builtin_registry

    name = config.get("name", "casml")
    if name == "casml":
        return casml.CASML(**config)
    cls = builtin_registry().load("model", name, "model")
    return cls(**{k: v for k, v in config.items() if k != "name"})


def bench_one(
    config: dict[str, Any],
    train: list[casml.Trajectory],
    states: np.ndarray,
    actions: np.ndarray,
    repeats: int,
) -> dict[str, float]:
    """Fit and query one model ``repeats`` times.

    Parameters
    ----------
    config : dict
        The model section.
    train : list of casml.Trajectory
        The training episodes.
    states, actions : ndarray of shape (N_QUERIES, 3)
        The queries.
    repeats : int

    Returns
    -------
    dict
        ``fit_best_s``, ``fit_median_s``, ``query_best_s``, ``query_median_s``,
        ``fit_cpu_median_s``, ``query_cpu_median_s``, ``small_median_s``
        (one call of ``N_SMALL`` queries).
    """
    fits, cpus, queries, query_cpus, small = [], [], [], [], []
    for _ in range(repeats):
        model = build(config)
        start, cpu = time.perf_counter(), time.process_time()
        model.fit(train)
        model.successors(train[0].states[0], train[0].actions[0])
        fits.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
        start, cpu = time.perf_counter(), time.process_time()
        model.successors_batch(states, actions)
        queries.append(time.perf_counter() - start)
        query_cpus.append(time.process_time() - cpu)
        for first in range(0, len(states), N_SMALL):
            start = time.perf_counter()
            model.successors_batch(
                states[first : first + N_SMALL], actions[first : first + N_SMALL]
            )
            small.append(time.perf_counter() - start)
    return {
        "fit_best_s": min(fits),
        "fit_median_s": statistics.median(fits),
        "fit_cpu_median_s": statistics.median(cpus),
        "query_best_s": min(queries),
        "query_median_s": statistics.median(queries),
        "query_cpu_median_s": statistics.median(query_cpus),
        "small_median_s": statistics.median(small),
    }


def main() -> None:
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    backend = casml.make_backend("mujoco")
    try:
        policy = scripted("lift")
        train = casml.sample_trajectories(backend, policy, N_TRAIN, 0)
        test = casml.sample_trajectories(backend, policy, N_TEST, 1)
    finally:
        backend.close()
    s, a, _ = heldout_transitions(test)
    s, a = s[:N_QUERIES], a[:N_QUERIES]
    print(
        f"Python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs, "
        f"{args.repeats} repeats (best / median); Nao arm (MuJoCo), policy lift, {N_TRAIN} "
        f"training trajectories, {len(s)} queries; load average {load:.2f} at start\n"
    )
    with threadpool_limits(limits=1):
        results = {label: bench_one(c, train, s, a, args.repeats) for label, c in MODELS.items()}
    gp_query = results["gp"]["query_median_s"]
    gp_cpu = results["gp"]["query_cpu_median_s"]
    print(
        "| model | fit (s) best / median | fit CPU (s) | query of 1,000 (ms) best / median "
        "| query CPU (ms) | query / GP's, wall / CPU | query of 100 (ms) |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, r in results.items():
        r["query_over_gp"] = r["query_median_s"] / gp_query
        r["query_cpu_over_gp"] = r["query_cpu_median_s"] / gp_cpu
        print(
            f"| {label} | {r['fit_best_s']:.3f} / {r['fit_median_s']:.3f} | "
            f"{r['fit_cpu_median_s']:.3f} | "
            f"{r['query_best_s'] * 1e3:.1f} / {r['query_median_s'] * 1e3:.1f} | "
            f"{r['query_cpu_median_s'] * 1e3:.1f} | "
            f"{r['query_over_gp']:.3f} / {r['query_cpu_over_gp']:.3f} | "
            f"{r['small_median_s'] * 1e3:.2f} |"
        )
    plus = results["casml_plus"]
    fit_ok = "ok" if plus["fit_cpu_median_s"] <= FIT_TARGET_S else "MISSED"
    query_ok = "ok" if plus["query_cpu_over_gp"] <= QUERY_TARGET else "MISSED"
    print(
        f"\ncasml_plus: fit {plus['fit_median_s']:.3f} s, CPU {plus['fit_cpu_median_s']:.3f} s "
        f"(target <= {FIT_TARGET_S} s of CPU: {fit_ok}); query {plus['query_over_gp']:.3f} of "
        f"the GP's wall time, {plus['query_cpu_over_gp']:.3f} of its CPU time (target <= "
        f"{QUERY_TARGET} of the CPU time: {query_ok})"
    )
    if args.json:
        args.json.write_text(json.dumps({"load_average": load, "results": results}, indent=2))


if __name__ == "__main__":
    main()
