"""Learning and querying against the number of experiences, 10³ to 10⁶, at 3-D and 11-D.

The data: episodes of 100 steps of a smooth random walk, as an arm or a
Hopper-v5 body moves (``episodes``): 3-D actions of at most 4 mm; with 3-D
states the state changes are the actions, with 11-D states a fixed random
linear map of them; 0.5 mm of noise per axis per step.  Every episode starts
at a uniform point of a 0.5 m box (``--starts box``, the default), or, as
Gymnasium's MuJoCo environments reset (Hopper-v5: the initial state plus
uniform noise of 5e-3), at the box's centre plus uniform noise of 5 mm per
axis (``--starts reset``).  The model: CASML with 5-nearest retrieval
and every experience retained (cosine reuse, ``tau = sigma = 1e-5``), so the
case base grows to N cases.  For every N and dimension, in a fresh process:

* ``fit``: ``CASML(...).fit(episodes)`` (the case base only: the HMM is
  fitted lazily by the first query), wall clock and the process's CPU time;
* ``hmm``: the first ``successors_batch`` call of 10 queries (the HMM fit);
* ``batch``: ``successors_batch`` of 10,000 queries (100 held-out episodes),
  best of 3;
* ``sklearn``: scikit-learn's ``KNeighborsRegressor(5)`` on the same
  experiences (``[s, a]`` to ``Δs``), fit plus predict of the same 10,000
  queries, best of 3 (wall clock, and the CPU time of that best run);
* ``observe``: then ``model.observe`` of the 10,000 held-out experiences one
  at a time, µs per experience (flat in N when learning online is);
* peak memory: the process's peak resident set (``ru_maxrss``) after the
  casml part, and before the fit (the data and the imports), so the
  difference is what learning and querying added.

Every process runs one BLAS thread (``OPENBLAS_NUM_THREADS=1``, as the
experiment kinds run their units and the test suite runs): casml's matrix
products are small, and a second thread only spins against the first,
which costs CPU time and, on a loaded machine, wall time.  It prints a
markdown table (with the load average: on a shared machine the
wall clock measures the neighbours too, the CPU time less so), writes
``--json`` and draws the log-log figure ``--figure``
(``docs/figures/scaling.png``, shown in docs/performance.md).

Run ``python bench/bench_scaling.py [--sizes 1000 10000 ...] [--dims 3 11]``;
the default sizes, 10³ to 10⁶ at 3-D, took about 10 minutes on the shared development VM at a
load of 15 (11-D: about as long again to 3 × 10⁵, and its 10⁶ alone as long again).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SIZES = (1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000)
DIMS = (3, 11)
STEPS = 100  # experiences per episode
N_QUERIES = 10_000
MODEL = {
    "preset": "paper",  # cosine reuse and the HMM scorer
    "retrieval": {"name": "knn", "k": 5},
    "retention": {"name": "casml", "tau": 1e-5, "sigma": 1e-5},
}


def episodes(
    n_episodes: int, state_dim: int, rng: np.random.Generator, starts: str = "box"
) -> list[Any]:
    """Smooth random walks of ``STEPS`` steps, 3-D actions, ``state_dim``-D states.

    Parameters
    ----------
    n_episodes : int
        Episodes to draw.
    state_dim : int
        Dimension of a state (3, or 11 for a Hopper-v5-sized state).
    rng : numpy.random.Generator
        The only source of randomness; the map of 11-D states is drawn first.
    starts : {"box", "reset"}, default="box"
        Where episodes start: uniform in the box, or near its centre.

    Returns
    -------
    list of casml.Trajectory
        ``n_episodes`` episodes of ``STEPS`` actions, metres.
    """
    import casml

    if state_dim == 3:
        lift = np.eye(3)
    else:
        lift = rng.normal(size=(state_dim, 3))
        lift /= np.linalg.norm(lift, axis=0)
    out = []
    for _ in range(n_episodes):
        heading = rng.normal(size=3)
        turns = rng.normal(scale=0.3, size=(STEPS, 3)) + heading / np.linalg.norm(heading)
        directions = np.cumsum(turns, axis=0)
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        actions = 0.004 * directions * rng.uniform(0.5, 1.0, size=(STEPS, 1))
        changes = actions @ lift.T + rng.normal(scale=0.0005, size=(STEPS, state_dim))
        if starts == "box":
            start = rng.uniform(0.0, 0.5, size=state_dim)
        else:
            start = 0.25 + rng.uniform(-0.005, 0.005, size=state_dim)
        states = np.vstack([start, start + np.cumsum(changes, axis=0)])
        out.append(casml.Trajectory(states, actions))
    return out


def _peak_rss_mb() -> float:
    """The process's peak resident set so far, MB (Linux: ``ru_maxrss`` in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _best(run: Any, repeats: int = 3) -> tuple[float, float]:
    """Best wall time of ``repeats`` calls of ``run()`` and that call's CPU time, seconds."""
    best, cpu = np.inf, np.inf
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        run()
        wall = time.perf_counter() - start
        if wall < best:
            best, cpu = wall, time.process_time() - start_cpu
    return float(best), float(cpu)


def measure(n: int, state_dim: int, starts: str = "box", seed: int = 0) -> dict[str, Any]:
    """Every figure of one size and dimension (run in a fresh process by :func:`main`).

    Parameters
    ----------
    n : int
        Experiences to learn (a multiple of ``STEPS``).
    state_dim : int
        State dimension.
    starts : {"box", "reset"}, default="box"
        Where episodes start (:func:`episodes`).
    seed : int, default=0
        Seed of the data's generator.

    Returns
    -------
    dict
        Times in seconds, memory in MB, and the number of cases retained.
    """
    import warnings

    from sklearn.neighbors import KNeighborsRegressor

    import casml

    rng = np.random.default_rng(seed)
    train = episodes(n // STEPS, state_dim, rng, starts)
    held_out = episodes(N_QUERIES // STEPS, state_dim, rng, starts)
    S = np.concatenate([e.states[:-1] for e in held_out])
    A = np.concatenate([e.actions for e in held_out])
    rss_data = _peak_rss_mb()

    model = casml.CASML(**MODEL)
    wall, cpu = time.perf_counter(), time.process_time()
    model.fit(train)
    fit_s, fit_cpu_s = time.perf_counter() - wall, time.process_time() - cpu
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a degenerate HMM component's fallback warning
        start = time.perf_counter()
        model.successors_batch(S[:10], A[:10])
        hmm_s = time.perf_counter() - start
        batch_s = _best(lambda: model.successors_batch(S, A))[0]
    rss_peak = _peak_rss_mb()
    n_cases = len(model.case_base)

    X = np.concatenate([np.hstack([e.states[:-1], e.actions]) for e in train])
    y = np.concatenate([np.diff(e.states, axis=0) for e in train])
    queries = np.hstack([S, A])
    sklearn_s, sklearn_cpu_s = _best(lambda: KNeighborsRegressor(5).fit(X, y).predict(queries))
    cpu = time.process_time()
    for episode in held_out:
        for t in range(STEPS):
            model.observe(episode.states[t], episode.actions[t], episode.states[t + 1])
    observe_us = (time.process_time() - cpu) / N_QUERIES * 1e6
    return {
        "n": n,
        "state_dim": state_dim,
        "starts": starts,
        "n_cases": n_cases,
        "fit_s": fit_s,
        "fit_cpu_s": fit_cpu_s,
        "hmm_s": hmm_s,
        "batch_s": batch_s,
        "sklearn_fit_predict_s": sklearn_s,
        "sklearn_cpu_s": sklearn_cpu_s,
        "observe_cpu_us": observe_us,
        "rss_data_mb": rss_data,
        "rss_peak_mb": rss_peak,
    }


def draw(rows: list[dict[str, Any]], path: Path) -> None:
    """The log-log figure of fit and batch times against N, with scikit-learn's.

    Parameters
    ----------
    rows : list of dict
        :func:`measure`'s results.
    path : pathlib.Path
        The PNG to write (atomically).
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from casml.utils.files import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(7.0, 4.6), dpi=120)
    for dim, colour in zip(DIMS, ("tab:blue", "tab:red"), strict=True):
        mine = sorted((r for r in rows if r["state_dim"] == dim), key=lambda r: r["n"])
        if not mine:
            continue
        n = np.array([r["n"] for r in mine])
        ax.loglog(n, [r["fit_s"] for r in mine], "o-", color=colour, label=f"casml fit, {dim}-D")
        cpu = [r["fit_cpu_s"] for r in mine]
        ax.loglog(n, cpu, "o-", color=colour, lw=0.8, mfc="none", label=f"casml fit CPU, {dim}-D")
        ax.loglog(
            n,
            [r["batch_s"] for r in mine],
            "s--",
            color=colour,
            label=f"casml 10k queries, {dim}-D",
        )
        ax.loglog(
            n,
            [r["sklearn_fit_predict_s"] for r in mine],
            "^:",
            color=colour,
            alpha=0.7,
            label=f"sklearn KNN(5) fit+predict 10k, {dim}-D",
        )
    every = sorted({r["n"] for r in rows})
    if every:
        first = min((r for r in rows if r["n"] == every[0]), key=lambda r: r["fit_s"])
        line = first["fit_s"] * np.array(every) / every[0]
        ax.loglog(every, line, color="grey", lw=0.8, label="∝ N (linear)")
    ax.set_xlabel("experiences N")
    ax.set_ylabel("seconds (wall clock; open circles: CPU)")
    starts = ", ".join(sorted({r["starts"] for r in rows}))
    ax.set_title(f"CASML learning and querying against N (knn 5, all retained; {starts} starts)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def main() -> int:
    """Measure every size and dimension in turn, print the table, write JSON and figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--dims", type=int, nargs="+", default=list(DIMS))
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "scaling.png")
    parser.add_argument("--starts", choices=("box", "reset"), default="box")
    parser.add_argument("--one", type=int, nargs=2, metavar=("N", "DIM"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one[0], args.one[1], args.starts)))
        return 0
    rows = []
    print(
        "| state dim | N | cases | fit (s) | fit CPU (s) | CPU µs / experience | HMM fit (s) "
        "| 10k queries (s) | sklearn fit+predict (s) | sklearn CPU (s) | fit / sklearn (CPU) "
        "| observe CPU µs / experience | peak RSS (MB) | data RSS (MB) | load |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    for dim in args.dims:
        for n in args.sizes:
            out = subprocess.run(
                [sys.executable, __file__, "--one", str(n), str(dim), "--starts", args.starts],
                check=True,
                capture_output=True,
                text=True,
                env=env,
            ).stdout
            row = json.loads(out.strip().splitlines()[-1])
            row["load"] = os.getloadavg()[0]
            rows.append(row)
            print(
                f"| {dim} | {n:,} | {row['n_cases']:,} | {row['fit_s']:.2f} "
                f"| {row['fit_cpu_s']:.2f} | {row['fit_cpu_s'] / n * 1e6:.1f} | {row['hmm_s']:.2f} "
                f"| {row['batch_s']:.3f} | {row['sklearn_fit_predict_s']:.3f} "
                f"| {row['sklearn_cpu_s']:.3f} | {row['fit_cpu_s'] / row['sklearn_cpu_s']:.1f} "
                f"| {row['observe_cpu_us']:.0f} | {row['rss_peak_mb']:.0f} "
                f"| {row['rss_data_mb']:.0f} | {row['load']:.1f} |",
                flush=True,
            )
    for dim in args.dims:
        mine = {r["n"]: r for r in rows if r["state_dim"] == dim}
        if 100_000 in mine and 1_000_000 in mine:
            big, small = mine[1_000_000], mine[100_000]
            print(
                f"\n{dim}-D: fit(10^6) / fit(10^5) = {big['fit_s'] / small['fit_s']:.2f} wall, "
                f"{big['fit_cpu_s'] / small['fit_cpu_s']:.2f} CPU"
            )
    if args.json is not None:
        from casml.utils.files import atomic_write_json

        atomic_write_json(args.json, rows)
    draw(rows, args.figure)
    print(f"\nfigure: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
