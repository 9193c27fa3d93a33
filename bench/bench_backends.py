"""Benchmark the Nao arm backends on one core: steps per second and 50 x 100-step rollouts.

Run ``python bench/bench_backends.py``; prints a markdown table.  Targets:
50 rollouts of 100 steps in <= 0.5 s on MuJoCo and <= 2 s on PyBullet.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

import casml
from casml.policies import scripted

TARGETS = {"mujoco": 0.5, "pybullet": 2.0}
REPEATS = 3


def pin_one_core() -> str:
    """Pin the process to one CPU (Linux) and return a description."""
    if hasattr(os, "sched_setaffinity"):
        cpu = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    return "not pinned"


def bench(name: str, actions: np.ndarray) -> dict[str, float]:
    """Best-of-``REPEATS`` timings of one backend."""
    with casml.make_backend(name) as backend:
        casml.sample_trajectories(backend, actions, 2, seed=0)  # warm up
        steps = []
        rollouts = []
        for _ in range(REPEATS):
            backend.reset(seed=1)
            start = time.perf_counter()
            for _ in range(20):
                for action in actions:
                    backend.step(action)
                backend.reset()
            steps.append(20 * len(actions) / (time.perf_counter() - start))
            start = time.perf_counter()
            casml.sample_trajectories(backend, actions, 50, seed=0)
            rollouts.append(time.perf_counter() - start)
    return {"steps_per_s": max(steps), "rollouts_s": min(rollouts)}


def main() -> None:
    """Print the benchmark table."""
    pinned = pin_one_core()
    actions = np.vstack([scripted("wave"), scripted("reach_forward")])[:100]
    print(f"Python {platform.python_version()}, {platform.machine()}, {pinned}, "
          f"best of {REPEATS}; policy: 100 steps (wave, then reach_forward)\n")  # fmt: skip
    print("| backend | steps/s | 50 rollouts x 100 steps | target |")
    print("|---|---:|---:|---:|")
    for name in ("mujoco", "pybullet"):
        r = bench(name, actions)
        ok = "ok" if r["rollouts_s"] <= TARGETS[name] else "MISSED"
        print(f"| {name} | {r['steps_per_s']:,.0f} | {r['rollouts_s']:.3f} s | "
              f"<= {TARGETS[name]} s ({ok}) |")  # fmt: skip


if __name__ == "__main__":
    main()
