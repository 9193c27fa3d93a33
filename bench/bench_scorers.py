"""Benchmark the scoring strategies: fit, one query's scores, and a batch's per query.

The data: the synthetic benchmark of docs/performance.md, 50 episodes of 100
states (3-D; 5,000 observed states, 4,950 changes).  Each scorer is fitted
on all of them (what the learner's lazy refit does), then scores
``--candidates`` candidate successors per query (default 10, what k-nearest
retrieval with k = 10 gives), the candidates being the query state plus the
changes of random observed transitions, perturbed by 0.5 mm:

* fit: ``scorer.fit(states, lengths, rng)``, best of ``--repeats``;
* single: ``log_likelihood(s[None], candidates)`` of one query, the
  learner's ``successors`` path; the median over 2,000 calls;
* batch: ``log_likelihood(S, candidates, query_index)`` of 1,000 queries at
  once (``successors_batch``), per query; best of ``--repeats``.

Scorers: ``hmm`` with 2 and 10 states (the paper's), ``uniform``,
``delta_kde`` and ``hmm_joint`` with 10 states.  Run ``python
bench/bench_scorers.py [--repeats N] [--candidates M] [--json FILE]``; it
prints a markdown table and the load average (a shared machine's wall clock
measures its neighbours too).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from typing import Any

import numpy as np

import casml
from casml import datasets
from casml.plugins.strategies import DeltaKDEScorer, HMMScorer, JointHMMScorer, UniformScorer

N_EPISODES, N_STEPS, N_QUERIES, N_SINGLE = 50, 100, 1000, 2000
SCORERS: dict[str, tuple[type, dict[str, Any]]] = {
    "hmm, 2 states": (HMMScorer, {"n_states": 2}),
    "hmm, 10 states": (HMMScorer, {"n_states": 10}),
    "uniform": (UniformScorer, {}),
    "delta_kde": (DeltaKDEScorer, {}),
    "hmm_joint, 10 states": (JointHMMScorer, {"n_states": 10}),
}


def workload(
    n_candidates: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The observed states, their lengths, query states, candidates and query_index.

    Parameters
    ----------
    n_candidates : int
        Candidates per query.

    Returns
    -------
    states : ndarray of shape (5000, 3)
    lengths : ndarray of shape (50,)
    queries : ndarray of shape (1000, 3)
    candidates : ndarray of shape (1000 * n_candidates, 3)
    query_index : ndarray of shape (1000 * n_candidates,)
    """
    train, _ = datasets.synthetic_benchmark(n_train=N_EPISODES, n_states=N_STEPS, seed=0)
    states = np.concatenate([t.states for t in train])
    lengths = np.array([len(t.states) for t in train])
    deltas = np.concatenate([np.diff(t.states, axis=0) for t in train])
    rng = np.random.default_rng(0)
    queries = states[rng.integers(len(states), size=N_QUERIES)]
    query_index = np.repeat(np.arange(N_QUERIES), n_candidates)
    picks = deltas[rng.integers(len(deltas), size=len(query_index))]
    candidates = queries[query_index] + picks + rng.normal(0, 5e-4, picks.shape)
    return states, lengths, queries, candidates, query_index


def measure(cls: type, params: dict[str, Any], repeats: int, n_candidates: int) -> dict[str, float]:
    """Fit and scoring times of one scorer, in seconds and microseconds.

    Parameters
    ----------
    cls : type
        The scorer's class.
    params : dict
        Its parameters.
    repeats : int
        Repeats of the fit and of the batch (best of them).
    n_candidates : int
        Candidates per query.

    Returns
    -------
    dict
        ``fit_s``, ``single_us`` (median per call), ``batch_us_per_query``.
    """
    states, lengths, queries, candidates, query_index = workload(n_candidates)
    fits = []
    for _ in range(repeats):
        scorer = cls(**params)
        start = time.perf_counter()
        scorer.fit(states, lengths, np.random.default_rng(0))
        fits.append(time.perf_counter() - start)
    single = []
    for q in range(N_SINGLE):
        s = queries[q % N_QUERIES][None]
        c = candidates[(q % N_QUERIES) * n_candidates : (q % N_QUERIES + 1) * n_candidates]
        start = time.perf_counter()
        scorer.log_likelihood(s, c)
        single.append(time.perf_counter() - start)
    batch = []
    for _ in range(repeats):
        start = time.perf_counter()
        scorer.log_likelihood(queries, candidates, query_index)
        batch.append(time.perf_counter() - start)
    return {
        "fit_s": min(fits),
        "single_us": 1e6 * statistics.median(single),
        "batch_us_per_query": 1e6 * min(batch) / N_QUERIES,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its table.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (``--repeats``, ``--candidates``, ``--json``).

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--candidates", type=int, default=10)
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args(argv)
    results = {
        label: measure(cls, params, args.repeats, args.candidates)
        for label, (cls, params) in SCORERS.items()
    }
    print(
        f"scorers: fit on {N_EPISODES} x {N_STEPS} states (3-D); {args.candidates} candidates "
        f"per query; casml {casml.__version__}, numpy {np.__version__}, "
        f"Python {platform.python_version()}, {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    print()
    print("| scorer | fit (ms) | one query (µs) | batch of 1,000 (µs per query) |")
    print("|---|---|---|---|")
    for label, r in results.items():
        print(
            f"| {label} | {1e3 * r['fit_s']:.1f} | {r['single_us']:.1f} | "
            f"{r['batch_us_per_query']:.2f} |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump(results, out, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
