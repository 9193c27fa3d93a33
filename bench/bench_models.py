"""Benchmark saved models: ``model.save`` and ``casml.load_model`` of a 5,000-case model.

The model: the synthetic benchmark of docs/performance.md, 50 episodes of
100 steps, every experience retained (tau = sigma = 0): 5,000 cases; the
paper's radius retrieval (radius 0.01) with the 2-state HMM, and once more
k-nearest retrieval in standard deviations (``state_scale: standardize``)
with a 10-state HMM.  Measured in one process, alternating, best and median
of ``--repeats``:

* a fresh fit: ``CASML(...).fit(episodes)`` and the first query (which fits
  the HMM), what loading replaces;
* ``model.save(path)`` (the state gathered, ``numpy.savez``, written
  atomically with an fsync);
* ``casml.load_model(path)`` in a warm process (casml imported, one load
  done before).  Target: <= 50 ms on 2 cores;
* the ratio load / fresh fit;
* ``casml.load_model`` in a new process (``python -c``; median of 3),
  after the imports any use of a model needs (the learner, scikit-learn,
  hmmlearn, scipy), timed apart.

Every loaded model is checked to answer ``successors_batch`` bit for bit as
the saved one.  Run ``python bench/bench_models.py [--repeats N] [--json
FILE]``; it prints a markdown table and the load average (a shared machine's
wall clock measures its neighbours too).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import casml
from casml import datasets

LOAD_TARGET_MS = 50.0
N_EPISODES, N_STEPS = 50, 100
RETAIN_ALL = {"name": "casml", "tau": 0.0, "sigma": 0.0}
MODELS = {
    "radius, HMM 2 states": {
        "reuse": {"name": "cosine", "rho": 0.97},
        "retrieval": {"name": "radius", "radius": 0.01},
        "retention": RETAIN_ALL,
        "scoring": {"name": "hmm", "n_states": 2},
    },
    "knn standardized, HMM 10 states": {
        "reuse": {"name": "cosine", "rho": 0.97},
        "retrieval": {"name": "knn", "k": 10, "state_scale": "standardize"},
        "retention": RETAIN_ALL,
        "scoring": {"name": "hmm", "n_states": 10},
    },
}


def fresh_fit(config: dict[str, Any], episodes: list[casml.Trajectory]) -> casml.CASML:
    """Fit a model and its HMM (the first query fits it), as a unit does.

    Parameters
    ----------
    config : dict
        The strategies.
    episodes : list of casml.Trajectory

    Returns
    -------
    casml.CASML
    """
    model = casml.CASML(**config).fit(episodes)
    model.successors(episodes[0].states[0], episodes[0].actions[0])
    return model


def timed(function: Any) -> tuple[float, Any]:
    start = time.perf_counter()
    value = function()
    return time.perf_counter() - start, value


def bench_one(
    config: dict[str, Any], episodes: list[casml.Trajectory], folder: Path, repeats: int
) -> dict[str, Any]:
    """Fit, save and load one model ``repeats`` times, alternating.

    Parameters
    ----------
    config : dict
        The strategies.
    episodes : list of casml.Trajectory
    folder : pathlib.Path
        Where the files go.
    repeats : int

    Returns
    -------
    dict
        Seconds (best and median) of ``fit``, ``save``, ``load``; ``n_cases``,
        ``file_bytes``, ``path``.
    """
    S = np.concatenate([e.states[:-1] for e in episodes])
    A = np.concatenate([e.actions for e in episodes])
    path = folder / "model.npz"
    times: dict[str, list[float]] = {"fit": [], "save": [], "load": []}
    model = fresh_fit(config, episodes)
    expected = model.successors_batch(S, A)
    model.save(path)
    casml.load_model(path)  # warm: the imports of the first load are not a load
    for _ in range(repeats):
        t, model = timed(lambda: fresh_fit(config, episodes))
        times["fit"].append(t)
        t, _ = timed(lambda m=model: m.save(path))
        times["save"].append(t)
        t, loaded = timed(lambda: casml.load_model(path))
        times["load"].append(t)
        got = loaded.successors_batch(S, A)
        for name in ("states", "probs", "cases", "offsets"):
            assert np.array_equal(getattr(got, name), getattr(expected, name)), name
    out: dict[str, Any] = {"n_cases": len(model.case_base), "file_bytes": path.stat().st_size}
    for name, values in times.items():
        out[f"{name}_best_s"] = min(values)
        out[f"{name}_median_s"] = statistics.median(values)
    out["load_over_fit"] = out["load_median_s"] / out["fit_median_s"]
    out["path"] = str(path)
    return out


def new_process_load(path: str, runs: int = 3) -> dict[str, float]:
    """Seconds of ``casml.load_model(path)`` in a new interpreter, and of its imports.

    Parameters
    ----------
    path : str
        A saved model.
    runs : int
        Processes started; the median is kept.

    Returns
    -------
    dict
        ``process_imports_s`` (importing the learner, its strategies, the
        schemas and scikit-learn, hmmlearn and scipy with them: what any use
        of a model needs), ``process_load_s`` (the load after them) and
        ``process_total_s`` (the interpreter's whole run).
    """
    code = (
        "import time; t0 = time.perf_counter(); "
        "import casml.learner.model, casml.learner.model_file, casml.plugins, casml.schemas.run; "
        f"t1 = time.perf_counter(); casml.load_model({path!r}); "
        "print(t1 - t0, time.perf_counter() - t1)"
    )
    imports, loads, totals = [], [], []
    for _ in range(runs):
        start = time.perf_counter()
        result = subprocess.run(
            [sys.executable, "-c", code], check=True, capture_output=True, text=True
        )
        totals.append(time.perf_counter() - start)
        first, second = result.stdout.split()
        imports.append(float(first))
        loads.append(float(second))
    return {
        "process_imports_s": statistics.median(imports),
        "process_load_s": statistics.median(loads),
        "process_total_s": statistics.median(totals),
    }


def main() -> None:
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="measurements of each")
    parser.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = parser.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    episodes, _ = datasets.synthetic_benchmark(n_train=N_EPISODES, n_states=N_STEPS + 1, seed=0)
    print(
        f"Python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs, "
        f"{args.repeats} repeats (best / median); {N_EPISODES} synthetic episodes of "
        f"{N_STEPS} steps; load average {load:.2f} at start\n"
    )
    results: dict[str, Any] = {}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, config in MODELS.items():
            folder = Path(tmp) / str(len(results))
            folder.mkdir()
            r = bench_one(config, episodes, folder, args.repeats)
            r.update(new_process_load(r["path"]))
            results[label] = r
            ok = "ok" if r["load_median_s"] * 1e3 <= LOAD_TARGET_MS else "MISSED"

            def ms(name: str, r: dict[str, Any] = r) -> str:
                return f"{r[name + '_best_s'] * 1e3:.1f} / {r[name + '_median_s'] * 1e3:.1f} ms"

            rows += [
                (f"{label}: fresh fit ({r['n_cases']:,} cases)", ms("fit"), "—"),
                (f"{label}: save ({r['file_bytes'] / 1e3:,.0f} kB)", ms("save"), "—"),
                (f"{label}: load", ms("load"), f"<= {LOAD_TARGET_MS:.0f} ms ({ok})"),
                (f"{label}: load / fresh fit", f"{r['load_over_fit']:.3f}", "—"),
                (
                    f"{label}: load in a new process",
                    f"{r['process_load_s'] * 1e3:.0f} ms after {r['process_imports_s']:.2f} s of "
                    f"imports (process {r['process_total_s']:.2f} s)",
                    "—",
                ),
            ]
    print("| measure | value | target |")
    print("|---|---:|---:|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    if hasattr(os, "getloadavg"):
        print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    if args.json is not None:
        numbers = {k: {n: v for n, v in r.items() if n != "path"} for k, r in results.items()}
        numbers["load_average"] = load  # type: ignore[assignment]
        args.json.write_text(json.dumps(numbers, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
