"""Benchmark the control step of every benchmark config: each model and the oracle, one run.

Run ``python bench/bench_benchmarks.py`` (``--quick`` for fewer repeats;
``--config`` for some of ``configs/benchmarks/*.yaml``); prints one markdown
table per config.  Target (issue 18): a control step at the config's planner
settings <= 100 ms, measured beside the oracle's.

For each config: the exploration of its seed 0 (``explore_episodes``
random episodes, ``explore_smoothness``) is collected once; every model of
``experiment.models`` learns it (``fit``); then, interleaved round by round
so that the machine's load weighs on every variant alike, one control step
of the config's first planner (``planner.plan`` from a state of a fresh
episode, the oracle's ``sync`` included) is timed per variant.  Medians of
wall and CPU milliseconds, and each variant's ratio to the oracle's wall
time in the same run; the load average is printed beside them, since the
2-core machine is shared.  The target column judges the CPU time: a step is
single-threaded (BLAS limited to one thread, as in the experiment's
units), so on an idle core its wall time is its CPU time, while on
the loaded machine the wall time is mostly the neighbours'.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from casml.experiments.base import backend_from_section, build_model
from casml.experiments.compare import model_labels
from casml.learner.trajectory import Trajectory
from casml.planning.base import ModelDynamics
from casml.planning.oracle import make_oracle
from casml.policies.objects import random_policy
from casml.registry import builtin_registry

TARGET_MS = 100.0
ROOT = Path(__file__).resolve().parents[1]


def _build(registry: Any, kind: str, section: dict[str, Any]) -> Any:
    cls = registry.load(kind, str(section["name"]), kind)
    return cls(**{k: v for k, v in section.items() if k != "name"})


def explore(backend: Any, task: Any, exp: dict[str, Any]) -> list[Trajectory]:
    """The config's random exploration episodes (seeded 0, 1, ...).

    Parameters
    ----------
    backend : casml.backends.Backend
    task : casml.planning.Task
        Bound to the backend (its ``max_steps``).
    exp : dict
        The benchmark section.

    Returns
    -------
    list of Trajectory
    """
    out = []
    for e in range(int(exp.get("explore_episodes", 2))):
        states = [backend.reset(seed=e)]
        actions = random_policy(
            backend.metadata,
            task.max_steps,
            np.random.default_rng([2, e]),
            smoothness=float(exp.get("explore_smoothness", 0.0)),
        )
        applied = []
        for a in actions:
            states.append(backend.step(a))
            applied.append(backend.last_action)
            if getattr(backend, "done", False):
                break
        out.append(Trajectory(np.array(states), np.array(applied)))
    return out


def bench_config(path: Path, repeats: int) -> str:
    """Time one control step per variant of a benchmark config (see the module docstring).

    Parameters
    ----------
    path : pathlib.Path
        A benchmark config.
    repeats : int
        Timed control steps per variant (after one warm-up each).

    Returns
    -------
    str
        The markdown table.
    """
    config = yaml.safe_load(path.read_text(encoding="utf-8"))
    exp = config["experiment"]
    registry = builtin_registry()
    backend = backend_from_section(config["backend"], registry)
    task = _build(registry, "task", dict(exp.get("task") or {"name": "gym"}))
    task.bind(backend)
    data = explore(backend, task, exp)
    section = dict(exp["planners"][0]["planner"])
    planner = _build(registry, "planner", section)
    variants: dict[str, Any] = {}
    for label, model_section in zip(
        model_labels(exp["models"], exp.get("labels")), exp["models"], strict=True
    ):
        kwargs: dict[str, Any] = {"random_state": 0}
        if model_section.get("name", "casml") == "casml":
            kwargs["brute_force_threshold"] = int(exp.get("kd_tree_from", 256))
        model = build_model(model_section, registry, **kwargs)
        model.fit(data)
        variants[label] = ModelDynamics(model, backend.metadata)
    variants["oracle"] = make_oracle(
        backend, lambda: backend_from_section(config["backend"], registry)
    )
    state = backend.reset(seed=1000)
    task.reset(backend, np.random.default_rng(1000))
    for _ in range(3):  # a few steps in, off the reset state
        state = backend.step(np.zeros(backend.metadata.action_dim))
    times: dict[str, list[tuple[float, float]]] = {label: [] for label in variants}
    for round_ in range(repeats + 1):
        for label, dynamics in variants.items():
            rng = np.random.default_rng(round_)
            planner.reset()
            planner.prepare(dynamics, task, rng)
            w0, c0 = time.perf_counter(), time.process_time()
            dynamics.sync(backend)
            planner.plan(state, dynamics, task, rng)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            if round_:  # the first round warms up
                times[label].append((1000.0 * wall, 1000.0 * cpu))
    close = getattr(variants["oracle"], "close", None)
    if close is not None:
        close()
    backend.close()
    oracle_ms = float(np.median([w for w, _ in times["oracle"]]))
    shape = "x".join(
        str(section[k]) for k in ("n_candidates", "horizon", "iterations") if k in section
    )
    lines = [
        f"### {path.name}: {section['name']} {shape}, {sum(len(t) for t in data)} experiences",
        "",
        "| variant | control step, median wall ms | median CPU ms | wall / oracle's "
        "| CPU <= 100 ms |",
        "|---|---|---|---|---|",
    ]
    for label, rows in times.items():
        wall = float(np.median([w for w, _ in rows]))
        cpu = float(np.median([c for _, c in rows]))
        ok = "yes" if cpu <= TARGET_MS else "no"
        lines.append(f"| {label} | {wall:.1f} | {cpu:.1f} | {wall / oracle_ms:.2f} | {ok} |")
    lines.append("")
    lines.append(f"{repeats} steps each, interleaved; load average {os.getloadavg()[0]:.1f}")
    return "\n".join(lines)


def main() -> None:
    """Time every benchmark config's control steps; print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 repeats instead of 10")
    parser.add_argument(
        "--config",
        nargs="*",
        type=Path,
        default=sorted((ROOT / "configs" / "benchmarks").glob("*.yaml")),
        help="benchmark configs (default: configs/benchmarks/*.yaml)",
    )
    args = parser.parse_args()
    repeats = 3 if args.quick else 10
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):  # as the experiment's units run
        for path in args.config:
            print(bench_config(path, repeats), flush=True)
            print()


if __name__ == "__main__":
    main()
