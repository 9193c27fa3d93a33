"""One planning unit: explore, then plan episode after episode, learning as it goes."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.experiments.base import (
    UnitOutcome,
    WorkUnit,
    backend_from_section,
    build_model,
    int_seed,
    unit_seed,
)
from casml.experiments.planning.records import _stats
from casml.experiments.planning.section import (
    LAST_EPISODES,
    STREAM_EXPLORE,
    STREAM_MODEL,
    STREAM_PLAN,
    STREAM_RESET,
    STREAM_TASK,
    _build,
)

if TYPE_CHECKING:
    from casml.registry import Registry
from casml.experiments.planning.records import _plan_arrays


# --------------------------------------------------------------------------- one unit
class _UnitRun:
    """The state of one unit's run (the backend, the model, the episodes so far)."""

    def __init__(self, unit: WorkUnit, registry: Registry) -> None:
        self.unit, self.registry = unit, registry
        self.exp = unit.sections["experiment"]
        self.k = int(unit.data["seed_index"])
        self.on = unit.data["on"]
        self.episodes: list[dict[str, Any]] = []
        self.trajectories: list[tuple[NDArray, NDArray]] = []
        self.plan_ms: list[float] = []
        self.targets: list[NDArray] = []
        self.plans: list[tuple[int, list[Any]]] = []
        self.n_planned_end = int(self.exp["explore_episodes"]) + int(self.exp["episodes"])

    def _rng(self, stream: int, e: int) -> np.random.Generator:
        return np.random.default_rng(unit_seed(self.unit.seed, stream, self.k, e))

    def run(self) -> UnitOutcome:
        from casml.planning.base import ModelDynamics
        from casml.planning.oracle import make_oracle

        t0 = time.perf_counter()
        unit, registry, exp = self.unit, self.registry, self.exp
        backend = backend_from_section(unit.sections["backend"], registry)
        dynamics: Any = None
        try:
            task = _build(registry, "task", exp["task"], "experiment.task")
            task.bind(backend)
            planner = _build(
                registry,
                "planner",
                unit.data["planner"],
                f"experiment.planners[{unit.data['entry']}].planner",
            )
            space = backend.metadata
            n_explore = int(exp["explore_episodes"])
            explore = self.on == "model" or (self.on == "oracle" and type(planner).needs_markov)
            model = None
            t_explore = t_learn = 0.0
            if explore:
                explored = [self._explore(backend, task, e) for e in range(n_explore)]
                t_explore = time.perf_counter() - t0
            if self.on == "model":
                from casml.learner.trajectory import Trajectory

                random_state = int_seed(unit_seed(unit.seed, STREAM_MODEL, self.k))
                kwargs: dict[str, Any] = {"random_state": random_state}
                section = unit.sections["model"]
                if section.get("name", "casml") == "casml" and exp.get("kd_tree_from") is not None:
                    kwargs["brute_force_threshold"] = int(exp["kd_tree_from"])
                model = build_model(section, registry, **kwargs)
                model.fit([Trajectory(s, a) for s, a in explored])
                dynamics = ModelDynamics(model, space)
                t_learn = time.perf_counter() - t0 - t_explore
            elif self.on == "oracle":
                dynamics = make_oracle(
                    backend, lambda: backend_from_section(unit.sections["backend"], registry)
                )
                if type(planner).needs_markov and not hasattr(dynamics, "step"):
                    raise ValueError(
                        f"{unit.data['label']}: {planner.name} needs a Markov oracle (a state "
                        f"that is the whole simulator state); {type(dynamics).__name__} is not"
                    )
                if explore:
                    self._feed_oracle(dynamics, explored)
            else:
                from casml.planning.base import MarkovDynamics

                dynamics = MarkovDynamics(space)
            t_plan0 = time.perf_counter()
            for e in range(n_explore, n_explore + int(exp["episodes"])):
                self._planned(backend, task, planner, dynamics, model, e)
                if self.on == "oracle" and explore:
                    self._feed_oracle(dynamics, self.trajectories[-1:])
            t_plan = time.perf_counter() - t_plan0
        finally:
            backend.close()
            close = getattr(dynamics, "close", None)
            if close is not None:
                close()
        return self._outcome(
            model,
            space,
            {
                "explore_s": t_explore,
                "learn_s": t_learn,
                "plan_s": t_plan,
                "total_s": time.perf_counter() - t0,
            },
        )

    def _feed_oracle(self, dynamics: Any, trajectories: Sequence[tuple[NDArray, NDArray]]) -> None:
        states = [s for s, _ in trajectories]
        actions = [a for _, a in trajectories]
        if getattr(dynamics, "state_set", None) is not None:
            states.insert(0, dynamics.state_set)
            actions.insert(0, dynamics.action_set)
        dynamics.state_set = np.concatenate(states)
        dynamics.action_set = np.concatenate(actions)
        dynamics.version = len(dynamics.state_set)

    # -- episodes --------------------------------------------------------------------
    def _start(self, backend: Any, task: Any, e: int) -> NDArray:
        state = backend.reset(seed=int_seed(unit_seed(self.unit.seed, STREAM_RESET, self.k, e)))
        task.reset(backend, self._rng(STREAM_TASK, e))
        target = getattr(task, "target", None)
        if target is not None:
            self.targets.append(np.asarray(target, dtype=float).copy())
        return state

    def _explore(self, backend: Any, task: Any, e: int) -> tuple[NDArray, NDArray]:
        from casml.policies.objects import random_policy

        state = self._start(backend, task, e)
        n = task.max_steps
        actions = random_policy(
            backend.metadata,
            n,
            self._rng(STREAM_EXPLORE, e),
            smoothness=float(self.exp["explore_smoothness"]),
        )
        states, applied, total = [state], [], 0.0
        for t in range(n):
            nxt = backend.step(actions[t])
            a = backend.last_action
            total += task.step_reward(backend, state, a, nxt)
            states.append(nxt)
            applied.append(a)
            state = nxt
            if task.step_done(backend, nxt) or getattr(backend, "done", False):
                break
        self._record(e, "explore", np.array(states), np.array(applied), total, task, None, [], [])
        return self.trajectories[-1]

    def _planned(
        self, backend: Any, task: Any, planner: Any, dynamics: Any, model: Any, e: int
    ) -> None:
        state = self._start(backend, task, e)
        rng = self._rng(STREAM_PLAN, e)
        planner.reset()
        planner.prepare(dynamics, task, rng)
        policy = planner.policy(dynamics, task, backend if self.on == "oracle" else None)
        policy.reset()
        states, applied, total = [state], [], 0.0
        failed: list[float] = []
        learn_steps = self.exp.get("learn", True) and model is not None
        step_wise = learn_steps and self.exp.get("observe", "episode") == "step"
        first_recorded = self.n_planned_end - int(self.exp.get("record_plans", 1))
        plans: list[Any] | None = [] if e >= first_recorded else None
        for t in range(task.max_steps):
            action = policy.act(state, t, rng)
            nxt = backend.step(action)
            a = backend.last_action
            total += task.step_reward(backend, state, a, nxt)
            if policy.last is not None and "failed_fraction" in policy.last.extras:
                failed.append(float(policy.last.extras["failed_fraction"]))
            if plans is not None and policy.last is not None:
                plans.append(policy.last)
            if step_wise:
                model.observe(state, a, nxt, new_episode=t == 0)
            states.append(nxt)
            applied.append(a)
            state = nxt
            if task.step_done(backend, nxt) or getattr(backend, "done", False):
                break
        S, A = np.array(states), np.array(applied)
        if learn_steps and not step_wise:
            for t in range(len(A)):
                model.observe(S[t], A[t], S[t + 1], new_episode=t == 0)
        extras = dict(getattr(planner, "stats_", {}) or {})
        self._record(e, "plan", S, A, total, task, model, policy.plan_seconds, failed, extras)
        if plans and all(p.candidates is not None for p in plans):
            self.plans.append((e, plans))

    def _record(
        self,
        e: int,
        phase: str,
        states: NDArray,
        actions: NDArray,
        total: float,
        task: Any,
        model: Any,
        plan_seconds: Sequence[float],
        failed: Sequence[float],
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        outcome = task.outcome(states[-1])
        ms = [1000.0 * s for s in plan_seconds]
        self.plan_ms.extend(ms)
        self.trajectories.append((states, actions.reshape(len(actions), -1)))
        case_base = getattr(model, "case_base_", None)
        record = {
            "episode": e,
            "phase": phase,
            "return": float(total),
            "steps": len(actions),
            "success": outcome.get("success"),
            "final_distance": outcome.get("final_distance"),
            "n_cases": None if case_base is None else len(case_base),
            "n_observations": getattr(model, "n_observations_", None),
            "plan_ms_mean": float(np.mean(ms)) if ms else None,
            "plan_ms_median": float(np.median(ms)) if ms else None,
            "failed_fraction": float(np.mean(failed)) if failed else None,
        }
        if extras:
            record["planner"] = {
                k: (float(v) if isinstance(v, float | np.floating) else v)
                for k, v in extras.items()
            }
        self.episodes.append(record)

    # -- the outcome -----------------------------------------------------------------
    def _outcome(self, model: Any, space: Any, timings: dict[str, float]) -> UnitOutcome:
        unit = self.unit
        planned = [r for r in self.episodes if r["phase"] == "plan"]
        metrics: dict[str, float] = {}
        returns = [r["return"] for r in planned]
        metrics["return_mean"] = float(np.mean(returns))
        metrics["return_last5"] = float(
            np.mean([r["return"] for r in self.episodes][-LAST_EPISODES:])
        )
        metrics["steps_mean"] = float(np.mean([r["steps"] for r in planned]))
        success = [r["success"] for r in planned if r["success"] is not None]
        if success:
            metrics["success_rate"] = float(np.mean(success))
        distance = _stats([r["final_distance"] for r in planned])
        if distance is not None:
            metrics["final_distance"] = distance
        if self.plan_ms:
            metrics["plan_ms"] = float(np.median(self.plan_ms))
        lengths = np.array([len(a) for _, a in self.trajectories], dtype=np.int64)
        nan = float("nan")
        arrays: dict[str, NDArray] = {
            "episode": np.array([r["episode"] for r in self.episodes], dtype=np.int64),
            "planned": np.array([r["phase"] == "plan" for r in self.episodes], dtype=np.int8),
            "returns": np.array([r["return"] for r in self.episodes]),
            "success": np.array(
                [nan if r["success"] is None else float(r["success"]) for r in self.episodes]
            ),
            "final_distance": np.array(
                [nan if r["final_distance"] is None else r["final_distance"] for r in self.episodes]
            ),
            "lengths": lengths,
            "states": np.concatenate([s for s, _ in self.trajectories]),
            "actions": np.concatenate([a for _, a in self.trajectories]),
            "plan_ms": np.array(self.plan_ms),
        }
        if self.targets:
            arrays["targets"] = np.array(self.targets)
        if self.plans:
            arrays.update(_plan_arrays(self.plans))
        case_base = getattr(model, "case_base_", None)
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "variant": unit.data["label"],
            "on": self.on,
            "seed_index": self.k,
            "planner": dict(unit.data["planner"]),
            "complete": True,
            "failures": 0,
            "n_episodes": len(self.episodes),
            "n_cases": 0 if case_base is None else len(case_base),  # 0: no model
            "n_observations": int(getattr(model, "n_observations_", 0)),
            "episodes": self.episodes,
            "metrics": metrics,
            "space": {
                "state_names": list(space.state_names),
                "action_names": list(space.action_names),
            },
            "seed": {
                "run_seed": unit.seed,
                "reset": [STREAM_RESET, self.k, "e"],
                "task": [STREAM_TASK, self.k, "e"],
                "explore": [STREAM_EXPLORE, self.k, "e"],
                "plan": [STREAM_PLAN, self.k, "e"],
                "model": [STREAM_MODEL, self.k],
            },
            "timings": timings,
        }
        return UnitOutcome(record, arrays)
