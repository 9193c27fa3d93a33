"""The ``planning`` experiment: learn a model, plan with it in the loop, measure the episodes.

The model-based RL loop of the paper's future work (§7), in the simulator:

1. **explore**: ``explore_episodes`` episodes of uniform random actions in
   the action box (``explore_smoothness`` correlates consecutive steps),
   learned by the model (``model.fit``);
2. **plan**: ``episodes`` episodes in which the planner chooses every action
   by looking ahead through the model (:class:`casml.planning.ModelDynamics`),
   the simulator executes it, and the new experiences are learned
   (``model.observe``: after each episode with ``observe: episode``, the
   default, or after each step with ``observe: step``; a CASML model refits
   its HMM scorer on the next query after new experiences, about 0.3 s, so
   learning step by step costs that at every step).

The same episodes (the same start states and reach targets: they are seeded
by episode, not by planner) are run by every variant of
``experiment.planners``: each entry's planner on the model (``on: [model]``),
on the simulator itself (``oracle``: :func:`casml.planning.make_oracle`), or
both; the baselines (``random``, ``straight_line``) ignore the dynamics.  An
oracle variant runs only the planned episodes (its dynamics need no data),
except value iteration on an oracle, which explores too, to sample the
states of its MDP.

Units ``<variant>/s<seed>`` (``cem/model/s00``), grouped by variant; seed
``k`` of every variant plays the same episodes.  Per episode the record
holds its return (the task's: Gymnasium's own reward, or ``-distance`` for
reaching), steps, success and final distance (reach), the model's size
(cases, experiences) and the planning time per step; the unit's
``metrics``: ``return_mean`` (planned episodes), ``return_last5`` (the last
five episodes), ``success_rate``, ``final_distance`` (m), ``steps_mean``,
``plan_ms`` (median per step).

Seeding rule
------------
Episode ``e`` (counted over exploration and planning) of seed ``k``:

* ``(0, k, e)``: the backend's ``reset`` seed (start state, noise);
* ``(1, k, e)``: the task's draws (the reach target);
* ``(2, k, e)``: the exploration actions;
* ``(3, k, e)``: the planner's generator;
* ``(4, k)``: the model's ``random_state``.
"""

from __future__ import annotations

from casml.experiments.planning.kind import Planning
from casml.experiments.planning.records import load_planning_unit
from casml.experiments.planning.section import (
    LAST_EPISODES,
    PlannerEntry,
    PlanningSection,
    planning_section,
)

__all__ = [
    "LAST_EPISODES",
    "PlannerEntry",
    "Planning",
    "PlanningSection",
    "load_planning_unit",
    "planning_section",
]
