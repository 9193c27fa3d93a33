"""Benchmark the Nao arm backends on one core: time per step and 50 x 100-step rollouts.

Run ``taskset -c 0 python bench/bench_backends.py``; prints a markdown table.
Targets: 50 rollouts of 100 steps in <= 0.5 s on MuJoCo and <= 2 s on
PyBullet.  Wall-clock times are best of ``REPEATS``; the CPU time of the same
run and the load average are printed too, because on a shared machine the
wall clock measures the neighbours as well (CPU time much below wall time, or
a load average above the core count, means the run was not alone).
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

import casml
from casml.policies.nao import scripted

TARGETS = {"mujoco": 0.5, "pybullet": 2.0}
REPEATS = 5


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


def bench(name: str, actions: np.ndarray) -> dict[str, float]:
    """Best-of-``REPEATS`` timings of one backend.

    Parameters
    ----------
    name : str
        Registered backend name.
    actions : ndarray of shape (n_steps, 3)
        The policy.

    Returns
    -------
    dict
        ``step_us``: µs per ``step`` (20 episodes of stepping, resets
        excluded); ``rollouts_s`` and ``rollouts_cpu_s``: wall and CPU seconds
        of ``sample_trajectories(backend, actions, 50, seed=0)``.
    """
    with casml.make_backend(name) as backend:
        casml.sample_trajectories(backend, actions, 2, seed=0)  # warm up
        steps, rollouts, cpu = [], [], []
        for _ in range(REPEATS):
            elapsed = 0.0
            backend.reset(seed=1)
            for _ in range(20):
                start = time.perf_counter()
                for action in actions:
                    backend.step(action)
                elapsed += time.perf_counter() - start
                backend.reset()
            steps.append(elapsed / (20 * len(actions)))
            start, start_cpu = time.perf_counter(), time.process_time()
            casml.sample_trajectories(backend, actions, 50, seed=0)
            rollouts.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
    best = int(np.argmin(rollouts))
    return {"step_us": min(steps) * 1e6, "rollouts_s": rollouts[best], "rollouts_cpu_s": cpu[best]}


def main() -> None:
    """Print the benchmark table."""
    pinned = pin_one_core()
    actions = np.vstack([scripted("wave"), scripted("reach_forward")])[:100]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"Python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs, "
          f"{pinned}, best of {REPEATS}; policy: 100 steps (wave, then reach_forward); "
          f"load average {load:.2f} at start\n")  # fmt: skip
    print("| backend | µs/step | steps/s | 50 rollouts x 100 steps (CPU) | target |")
    print("|---|---:|---:|---:|---:|")
    for name in ("mujoco", "pybullet"):
        r = bench(name, actions)
        ok = "ok" if r["rollouts_s"] <= TARGETS[name] else "MISSED"
        print(f"| {name} | {r['step_us']:.1f} | {1e6 / r['step_us']:,.0f} | "
              f"{r['rollouts_s']:.3f} s ({r['rollouts_cpu_s']:.3f} s) | "
              f"<= {TARGETS[name]} s ({ok}) |")  # fmt: skip
    if hasattr(os, "getloadavg"):
        print(f"\nload average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
