"""Benchmark planning: one CEM control step on CASML (Pendulum-v1), and the pieces of it.

Run ``python bench/bench_planning.py`` (``--quick`` for fewer repeats); prints a
markdown table.  ``--against REV`` instead times the CEM step of this tree's
planner and of ``casml_core/planning/mpc.py`` at git revision ``REV``,
interleaved (a change's cost on a loaded machine).  Target (issue 10): a CEM
control step of 300 candidates × horizon 15 × 3 iterations on CASML median
<= 100 ms on this 2-core machine.

The model is the one ``configs/planning/pendulum.yaml`` learns: knn retrieval
(k = 5, θ̇ / 8) with a KD-tree from 256 cases, local_linear reuse, every
experience retained, a 2-state HMM scorer; it holds 3,000 cases (the
experiment's whole budget: 15 random episodes of 200 steps).  A control
step is 45 ``successors_batch`` calls of 300 queries each; the table also
gives one such call, the oracle's step (Pendulum's equations), value
iteration's build, solve and greedy step on the same model, and the CEM step
of ``configs/planning/nao_reach_joint.yaml`` on the MuJoCo and the PyBullet
Nao oracles (snapshots restored per candidate).  The wall clock
of a shared machine measures the neighbours too: the CPU time and the load
average are printed beside it.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import casml
from casml.planning import (
    CEMPlanner,
    GymTask,
    ModelDynamics,
    PendulumDynamics,
    ValueIterationPlanner,
)
from casml.policies.objects import random_policy

TARGET_MS = 100.0
MODEL = {
    "retrieval": {"name": "knn", "k": 5, "state_scale": [1.0, 1.0, 8.0]},
    "reuse": {"name": "local_linear", "n_neighbors": 12},
    "retention": {"name": "casml", "tau": 1e-9, "sigma": 1e-9},
    "scoring": {"name": "hmm", "n_states": 2},
}


def timed(func: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall and CPU milliseconds of ``repeats`` calls (after one warm-up).

    Parameters
    ----------
    func : callable
    repeats : int

    Returns
    -------
    (float, float)
    """
    func()
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        func()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return 1000.0 * float(np.median(walls)), 1000.0 * float(np.median(cpus))


def nao_oracle_row(simulator: str, repeats: int) -> tuple[str, float, float, None]:
    """One CEM step (100 × 8 × 3, nao_reach_joint.yaml's) on the Nao oracle of a simulator.

    The oracle restores a snapshot of the episode into a second backend for
    each of the 300 candidate sequences and steps it 8 times: 2,400 control
    cycles of the simulator per plan.

    Parameters
    ----------
    simulator : {"mujoco", "pybullet"}
    repeats : int

    Returns
    -------
    tuple
        A row of the table.
    """
    from casml.planning import ReachTask, make_oracle

    def factory() -> Any:
        return casml.make_backend(simulator, control="joint")

    with factory() as backend:
        state = backend.reset(seed=3)
        task = ReachTask(min_distance=0.05, max_distance=0.15, target_spread=0.6)
        task.bind(backend)
        rng = np.random.default_rng(0)
        task.reset(backend, rng)
        oracle = make_oracle(backend, factory)
        cem = CEMPlanner(
            n_candidates=100, horizon=8, iterations=3, n_elites=10, failure_penalty=1.0
        )

        def step() -> None:
            cem.reset()
            oracle.sync(backend)
            cem.plan(state, oracle, task, rng)

        try:
            wall, cpu = timed(step, max(3, repeats // 4))
        finally:
            oracle.close()
    return (f"CEM control step, Nao {simulator} oracle, joint (100 × 8 × 3)", wall, cpu, None)


def against(rev: str, model: casml.CASML, env: Any, repeats: int) -> None:
    """CEM steps of this tree's ``mpc.py`` and of ``rev``'s, interleaved, on one model.

    The old module is read with ``git show rev:casml_core/planning/mpc.py``
    and imported beside the current one (the rest of the package is this
    tree's), so only the planner's own code differs; the two must return the
    same action at every repeat.  Prints both medians of CPU time and their
    ratio: robust to a loaded machine, which slows both alike.

    Parameters
    ----------
    rev : str
        A git revision of this repository.
    model : casml.CASML
        The fitted model to plan on.
    env : casml.backends.Backend
        Its Pendulum backend.
    repeats : int
        Steps of each.
    """
    import importlib.util
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    source = subprocess.run(
        ["git", "show", f"{rev}:casml_core/planning/mpc.py"],
        check=True,
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parent,
    ).stdout
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "mpc_against.py"
        path.write_text(source)
        spec = importlib.util.spec_from_file_location("mpc_against", path)
        assert spec is not None and spec.loader is not None
        old = importlib.util.module_from_spec(spec)
        sys.modules["mpc_against"] = old  # pydantic resolves the Params' annotations there
        spec.loader.exec_module(old)
    task = GymTask()
    task.bind(env)
    dynamics = ModelDynamics(model, env.metadata)
    state = env.reset(seed=7)
    kwargs = {"n_candidates": 300, "horizon": 15, "iterations": 3, "n_elites": 30}
    planners = {rev: old.CEMPlanner(**kwargs), "this tree": CEMPlanner(**kwargs)}
    cpu: dict[str, list[float]] = {name: [] for name in planners}
    for r in range(-1, repeats):  # -1: a warm-up, not counted
        actions = []
        for name, planner in planners.items():
            planner.reset()
            start = time.process_time()
            actions.append(planner.plan(state, dynamics, task, np.random.default_rng(r + 1)).action)
            if r >= 0:
                cpu[name].append(time.process_time() - start)
        assert np.array_equal(actions[0], actions[1]), "the two planners chose different actions"
    medians = {name: 1000.0 * float(np.median(v)) for name, v in cpu.items()}
    print(f"CEM control step (300 × 15 × 3), median CPU ms of {repeats}, interleaved:")
    for name, ms in medians.items():
        print(f"  {name}: {ms:.2f}")
    print(f"  ratio this tree / {rev}: {medians['this tree'] / medians[rev]:.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument(
        "--against",
        metavar="REV",
        help="only compare the CEM step with casml_core/planning/mpc.py of git revision REV",
    )
    args = parser.parse_args()
    repeats = 5 if args.quick else 21
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1), casml.make_backend("gymnasium", id="Pendulum-v1") as env:
        space = env.metadata
        episodes = casml.sample_trajectories(
            env, random_policy(space, 200, np.random.default_rng(0)), 15, seed=100
        )
        model = casml.CASML(**MODEL, brute_force_threshold=256, random_state=0).fit(episodes)
        if args.against:
            against(args.against, model, env, 2 * repeats)
            return
        task = GymTask()
        task.bind(env)
        dynamics = ModelDynamics(model, space)
        state = env.reset(seed=7)
        rng = np.random.default_rng(0)
        cem = CEMPlanner(n_candidates=300, horizon=15, iterations=3, n_elites=30)
        queries = np.repeat(state[None], 300, axis=0) + rng.normal(0, 0.05, (300, 3))
        torques = rng.uniform(-2, 2, (300, 1))
        oracle = PendulumDynamics.from_env(env.env, space)

        def cem_step() -> None:
            cem.reset()  # every step from the box's middle: no warm start helps the timing
            cem.plan(state, dynamics, task, rng)

        rows = [
            ("CEM control step, CASML (300 × 15 × 3)", *timed(cem_step, repeats), TARGET_MS),
            (
                "successors_batch, 300 queries",
                *timed(lambda: model.successors_batch(queries, torques), 5 * repeats),
                None,
            ),
            (
                "CEM control step, oracle (300 × 15 × 3)",
                *timed(lambda: cem.plan(state, oracle, task, rng), repeats),
                None,
            ),
        ]
        vi = ValueIterationPlanner(actions="grid", grid_levels=9, max_states=3000)
        rows.append(
            ("value iteration: build + solve (3,000 × 9)", *timed(
                lambda: (setattr(vi, "_key", None), vi.prepare(dynamics, task, rng)), 3
            ), None)
        )  # fmt: skip
        rows.append(
            ("value iteration: greedy step", *timed(
                lambda: vi.plan(state, dynamics, task, rng), 5 * repeats
            ), None)
        )  # fmt: skip
    rows += [nao_oracle_row(simulator, repeats) for simulator in ("mujoco", "pybullet")]
    machine = platform.processor() or platform.machine()
    load = os.getloadavg()[0]
    n_cases = len(model.case_base)
    print(f"{n_cases} cases; {machine}, {os.cpu_count()} CPUs, load average {load:.2f}")
    print()
    print("| what | median wall ms | median CPU ms | target ms |")
    print("|---|---|---|---|")
    for name, wall, cpu, target in rows:
        mark = "" if target is None else f"≤ {target:g} ({'met' if wall <= target else 'missed'})"
        print(f"| {name} | {wall:.1f} | {cpu:.1f} | {mark} |")


if __name__ == "__main__":
    main()
