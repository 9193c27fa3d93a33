"""Planning with a learned model (or the simulator): planners, tasks, oracles.

The paper's future work (§7): a model learner "in combination with a value
iteration planner".  Built-in planners (kind ``planner``): ``cem`` and
``mppi`` (sampling MPC), ``value_iteration`` (the case base as a
sample-based MDP), and the baselines ``random`` and ``straight_line``;
tasks (kind ``task``): ``reach`` (the Nao arm) and ``gym`` (a Gymnasium
environment's own reward).  See ``docs/planning.md``.
"""

from __future__ import annotations

import warnings
from typing import Any

from casml.planning.base import (
    Dynamics,
    MarkovDynamics,
    ModelDynamics,
    Planner,
    PlannerParams,
    PlannerPolicy,
    PlanResult,
    unroll_returns,
)
from casml.planning.mpc import CEMPlanner, MPPIPlanner, RandomPlanner, StraightLinePlanner
from casml.planning.oracle import PendulumDynamics, make_oracle
from casml.planning.tasks import GymTask, ReachTask, Task, TaskParams
from casml.planning.value_iteration import ValueIterationPlanner

__all__ = [
    "CEMPlanner",
    "Dynamics",
    "GymTask",
    "MPPIPlanner",
    "MarkovDynamics",
    "ModelDynamics",
    "PendulumDynamics",
    "PlanResult",
    "Planner",
    "PlannerParams",
    "PlannerPolicy",
    "RandomPlanner",
    "ReachTask",
    "StraightLinePlanner",
    "Task",
    "TaskParams",
    "ValueIterationPlanner",
    "make_oracle",
    "unroll_returns",
]


def __getattr__(name: str) -> Any:
    # casml 0.1's names
    if name == "rollout_returns":
        warnings.warn(
            "casml.planning.rollout_returns is casml.planning.unroll_returns in casml 0.2",
            DeprecationWarning,
            stacklevel=2,
        )
        return unroll_returns
    raise AttributeError(f"module 'casml.planning' has no attribute {name!r}")
