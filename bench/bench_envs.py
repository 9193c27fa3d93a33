"""Benchmark casml.envs: ModelEnv.step and ModelVectorEnv on a CASML model of Pendulum-v1.

The model: 25 Pendulum-v1 episodes of 200 random torques (uniform in ±2 N m,
smoothness 0.5), every experience retained (tau = sigma = 0): 5,000 cases;
retrieval knn 10 in standard deviations (state_scale standardize), cosine
reuse (rho 0.9), the 2-state HMM.  Measured, in one process and under the
same load:

* ``ModelEnv.step``: median and 95th percentile of one step (random
  torques, 200-step episodes, resets excluded), beside the median of the
  model's own ``successors`` query at the same states (what the env adds
  is the difference).  Target: median <= 100 µs.
* ``ModelVectorEnv`` with 1,000 copies: steps per second (copies x steps /
  s, best of ``--repeats``), and a Python loop over 1,000 single
  ``ModelEnv`` objects doing the same work, measured in alternation with it;
  the ratio vector / loop.  Target: >= 50,000 steps/s.  The vector step's
  k-nearest batch is served by a KD-tree over every case, built once for the
  batches and kept until the next insert (:mod:`casml.learner.neighbors`); once more
  with that tree switched off (every batch scanned, as casml did before),
  alternating with the default in the same process, and once with the case
  base behind the index's own KD-tree (``brute_force_threshold=1000``).

Run ``taskset -c 0 python bench/bench_envs.py [--repeats N] [--json FILE]``;
it prints a markdown table.  Wall-clock times are best of the repeats; the
load average is printed too, because on a shared machine the wall clock
measures the neighbours as well.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

import casml
from casml.envs import ModelEnv, ModelVectorEnv
from casml.learner import neighbors
from casml.policies.objects import random_policy

STEP_TARGET_US = 100.0
VECTOR_TARGET = 50_000.0
N_COPIES = 1000
N_EPISODES, N_STEPS = 25, 200
MODEL = {
    "preset": "paper",  # the HMM scorer
    "retrieval": {"name": "knn", "k": 10, "state_scale": "standardize"},
    "reuse": {"name": "cosine", "rho": 0.9},
    "retention": {"name": "casml", "tau": 0.0, "sigma": 0.0},
}


def pin_one_core() -> str:
    """Pin the process to one CPU (Linux) and return a description.

    Returns
    -------
    str
        Which CPU, or ``"not pinned"``.
    """
    if hasattr(os, "sched_setaffinity"):
        cpu = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    return "not pinned"


def pendulum_model(**options: int) -> casml.CASML:
    """The CASML model of 5,000 Pendulum-v1 experiences (see the module docstring).

    Parameters
    ----------
    **options
        Other keyword arguments of ``casml.CASML`` (``brute_force_threshold``).

    Returns
    -------
    casml.CASML
        Fitted, its HMM fitted too.
    """
    with casml.make_backend("gymnasium", id="Pendulum-v1") as backend:
        rng = np.random.default_rng(0)
        actions = random_policy(backend.metadata, N_STEPS, rng, smoothness=0.5)
        episodes = casml.sample_trajectories(backend, actions, N_EPISODES, seed=0)
    model = casml.CASML(**MODEL, **options).fit(episodes)
    model.successors(episodes[0].states[0], episodes[0].actions[0])  # fits the HMM now
    return model


def bench_step(model: casml.CASML, n: int = 4000) -> dict[str, float]:
    """One ``ModelEnv.step`` at a time, and the model's ``successors`` at the same states.

    Parameters
    ----------
    model : casml.CASML
    n : int
        Steps timed.

    Returns
    -------
    dict
        ``step_median_us``, ``step_p95_us``, ``successors_median_us``.
    """
    env = ModelEnv(model, max_episode_steps=N_STEPS)
    torques = np.random.default_rng(1).uniform(-2.0, 2.0, (n, 1))
    env.reset(seed=0)
    steps, queries = np.empty(n), np.empty(n)
    clock = time.perf_counter
    for i in range(n):
        state, action = env.state, torques[i]
        start = clock()
        _, _, terminated, truncated, _ = env.step(action)
        middle = clock()
        model.successors(state, action)
        queries[i] = clock() - middle
        steps[i] = middle - start
        if terminated or truncated:
            env.reset()
    return {
        "step_median_us": float(np.median(steps)) * 1e6,
        "step_p95_us": float(np.percentile(steps, 95)) * 1e6,
        "successors_median_us": float(np.median(queries)) * 1e6,
    }


def bench_vector(model: casml.CASML, repeats: int) -> dict[str, float]:
    """Steps per second of 1,000 copies: the vector env, and a loop over single envs.

    Parameters
    ----------
    model : casml.CASML
    repeats : int
        Alternating measurements of each; the best of each is kept.

    Returns
    -------
    dict
        ``vector_steps_per_s``, ``loop_steps_per_s``, ``ratio`` (vector / loop),
        ``vector_step_ms`` (one step of all copies).
    """
    rng = np.random.default_rng(2)
    vector = ModelVectorEnv(model, N_COPIES, max_episode_steps=N_STEPS)
    vector.reset(seed=0)
    singles = [ModelEnv(model, max_episode_steps=N_STEPS) for _ in range(N_COPIES)]
    for i, env in enumerate(singles):
        env.reset(seed=i)
    vector_steps, loop_steps = 20, 2  # of all 1,000 copies each
    best_vector, best_loop = np.inf, np.inf
    for _ in range(repeats):
        actions = rng.uniform(-2.0, 2.0, (vector_steps, N_COPIES, 1))
        start = time.perf_counter()
        for a in actions:
            vector.step(a)
        best_vector = min(best_vector, (time.perf_counter() - start) / vector_steps)
        actions = rng.uniform(-2.0, 2.0, (loop_steps, N_COPIES, 1))
        start = time.perf_counter()
        for a in actions:
            for env, action in zip(singles, a, strict=True):
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    env.reset()
        best_loop = min(best_loop, (time.perf_counter() - start) / loop_steps)
    return {
        "vector_steps_per_s": N_COPIES / best_vector,
        "loop_steps_per_s": N_COPIES / best_loop,
        "ratio": best_loop / best_vector,
        "vector_step_ms": best_vector * 1e3,
    }


@contextlib.contextmanager
def batch_scan_only() -> Iterator[None]:
    """Serve k-nearest batches below the brute-force threshold by the scan (no batch tree)."""
    saved = neighbors._BATCH_TREE_POINTS
    neighbors._BATCH_TREE_POINTS = 1 << 62
    try:
        yield
    finally:
        neighbors._BATCH_TREE_POINTS = saved


def main() -> None:
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="measurements of each (best kept)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()
    pinned = pin_one_core()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    start_cpu = time.process_time()
    model = pendulum_model()
    print(f"Python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs, "
          f"{pinned}, best of {args.repeats}; model: {len(model.case_base):,} cases of "
          f"Pendulum-v1 (knn 10 standardized, cosine 0.9, HMM 2 states); "
          f"load average {load:.2f} at start\n")  # fmt: skip
    step = bench_step(model)
    vec = bench_vector(model, args.repeats)
    with batch_scan_only():
        scanned = bench_vector(pendulum_model(), args.repeats)
    vec = max(vec, bench_vector(model, args.repeats), key=lambda v: v["vector_steps_per_s"])
    # the same cases behind scipy's KD-tree instead of the vectorised scan (the
    # default below 16,384 cases): the batch query's k-nearest search is most of
    # a vector step
    tree = bench_vector(pendulum_model(brute_force_threshold=1000), args.repeats)
    ok = "ok" if step["step_median_us"] <= STEP_TARGET_US else "MISSED"
    vok = "ok" if vec["vector_steps_per_s"] >= VECTOR_TARGET else "MISSED"
    rows = [
        (
            "ModelEnv.step, median (p95)",
            f"{step['step_median_us']:.1f} µs ({step['step_p95_us']:.1f} µs)",
            f"<= {STEP_TARGET_US:.0f} µs ({ok})",
        ),
        ("model.successors alone, median", f"{step['successors_median_us']:.1f} µs", "—"),
        (
            f"ModelVectorEnv, {N_COPIES:,} copies",
            f"{vec['vector_steps_per_s']:,.0f} steps/s ({vec['vector_step_ms']:.1f} ms a step)",
            f">= {VECTOR_TARGET:,.0f} ({vok})",
        ),
        (f"loop over {N_COPIES:,} ModelEnv", f"{vec['loop_steps_per_s']:,.0f} steps/s", "—"),
        ("vector / loop", f"{vec['ratio']:.1f}x", "—"),
        (
            "ModelVectorEnv, every batch scanned (before)",
            f"{scanned['vector_steps_per_s']:,.0f} steps/s; the batch tree is "
            f"{vec['vector_steps_per_s'] / scanned['vector_steps_per_s']:.2f}x that",
            "—",
        ),
        (
            "ModelVectorEnv, KD-tree retrieval",
            f"{tree['vector_steps_per_s']:,.0f} steps/s (loop {tree['loop_steps_per_s']:,.0f}: "
            f"{tree['ratio']:.1f}x)",
            "—",
        ),
    ]
    print("| measure | value | target |")
    print("|---|---:|---:|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    cpu = time.process_time() - start_cpu
    if hasattr(os, "getloadavg"):
        print(f"\nload average {os.getloadavg()[0]:.2f} at the end; CPU time {cpu:.1f} s")
    if args.json is not None:
        numbers = {**step, **vec, "n_cases": len(model.case_base), "load_average": load}
        numbers["kd_tree"] = tree
        numbers["batch_scanned"] = scanned
        args.json.write_text(json.dumps(numbers, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
