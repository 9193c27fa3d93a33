"""Hook specifications of casml plugins (pluggy project ``"casml"``).

A plugin is a module or an object with functions named like the hooks below,
each decorated with :data:`hookimpl` (also exported as ``casml.hookimpl``)::

    import casml

    @casml.hookimpl
    def casml_register(registry):
        registry.add_scoring(MyScorer)

    @casml.hookimpl
    def casml_unit_finished(unit, record):
        print(unit, record["metrics"])

An implementation may accept fewer arguments than its specification lists;
pluggy passes only the ones it names, so new arguments never break a plugin.
Third-party plugins are found through the entry point group ``casml``; see
``docs/plugins.md``.  ``docs/hooks.md`` is generated from this module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pluggy

# casml.schemas.RunConfig is generated at run time from the registered strategies
# and backends (a module __getattr__), so it has no static type; its static base,
# RunConfigBase, is what a type checker can know of it.  The alias keeps the
# annotation (and the generated docs/hooks.md) reading "RunConfig".
if TYPE_CHECKING:
    from pathlib import Path

    import numpy as np

    from casml.learner.successors import SuccessorsBatch
    from casml.registry import Registration
    from casml.schemas import RunConfigBase as RunConfig

__all__ = ["PROJECT_NAME", "hookimpl", "hookspec"]

PROJECT_NAME = "casml"
"""The pluggy project name and the entry point group of third-party plugins."""

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
"""Marker of casml's hook specifications."""

hookimpl = pluggy.HookimplMarker(PROJECT_NAME)
"""Marker of hook implementations: decorate each hook function of a plugin."""


# -------------------------------------------------------------------------------------------------
# Registration phase: once per plugin manager, right after the plugin is registered
# -------------------------------------------------------------------------------------------------


@hookspec
def casml_register(registry: Registration) -> None:
    """Called once per plugin manager, when the plugin registers: add contributions.

    Parameters
    ----------
    registry : casml.registry.Registration
        ``registry.add(kind, target, name=None, params=None)`` contributes
        ``target`` (a class, or a lazy ``"module:Class"`` string) as ``name``
        of one kind of :data:`casml.registry.KINDS`: a strategy
        (``retrieval``, ``reuse``, ``retention``, ``revision``, ``scoring``:
        a :class:`casml.learner.strategies.Strategy` subclass with a ``name`` and a
        pydantic ``Params`` model), a ``backend``, a ``model``, an
        ``experiment`` kind, a ``planner``, a ``task`` or a ``source``.
        ``add_<kind>(target, name=None)`` is the same with the kind filled in,
        ``add_strategy(cls)`` reads ``cls.kind``, and ``add_backend(name,
        entry_point, params_model=None)`` keeps the backend's name first.  A
        name another plugin already registered fails at once, naming both
        plugins; nothing a failing plugin added is kept.
    """


# -------------------------------------------------------------------------------------------------
# Run phase: observers, called by the runner in the main process, in this order
# -------------------------------------------------------------------------------------------------


@hookspec
def casml_run_start(config: RunConfig, output_dir: Path, units: list[str]) -> None:
    """Called once at the start of a run, after the config is validated and before any work.

    Parameters
    ----------
    config : casml.schemas.RunConfig
        The validated run configuration.
    output_dir : pathlib.Path
        The folder the run writes its results to (it exists).
    units : list of str
        The names of the run's work units (model instances, radii or policies),
        in the order their results are reported.
    """


@hookspec
def casml_trajectory(
    unit: str,
    role: str,
    index: int,
    states: np.ndarray,
    actions: np.ndarray,
    candidates: SuccessorsBatch | None,
) -> None:
    """Called for each trajectory a unit samples from the simulator or approximates with a model.

    Parameters
    ----------
    unit : str
        The work unit the trajectory belongs to.
    role : {"sampled", "approximated", "reference"}
        ``"sampled"``: a simulator rollout the model learns from;
        ``"approximated"``: a model's rollout of the policy;
        ``"reference"``: simulator rollouts of an unseen policy, the ground
        truth of a generalization experiment.
    index : int
        The trajectory's index among those of its unit and role.
    states : ndarray of shape (n_steps + 1, state_dim)
        The states, in metres for the Nao arm.
    actions : ndarray of shape (n_steps, action_dim)
        The actions, in metres.
    candidates : casml.SuccessorsBatch or None
        For an approximated trajectory, the model's candidate successors: row
        ``t`` of the batch holds the candidates at step ``t``; None otherwise.
    """


@hookspec
def casml_plans(
    unit: str,
    episode: int,
    states: np.ndarray,
    candidates: np.ndarray,
    returns: np.ndarray,
    best: np.ndarray,
) -> None:
    """Called for each planned episode whose plans were kept, after its trajectory.

    The ``planning`` experiment keeps, for its last ``record_plans``
    episodes, what the planner saw at every control step: the candidate
    rollouts of its last iteration (sampling MPC).

    Parameters
    ----------
    unit : str
        The work unit the episode belongs to.
    episode : int
        The episode's index in its unit (exploration episodes counted).
    states : ndarray of shape (n_steps + 1, state_dim)
        The executed states (the simulator's), in the state's units.
    candidates : ndarray of shape (n_steps, n_shown, horizon + 1, state_dim)
        At control step ``t``, the ``n_shown`` candidate rollouts from
        ``states[t]`` with the highest predicted returns (NaN rows pad a step
        that showed fewer), as the planner's dynamics predicted them.
    returns : ndarray of shape (n_steps, n_shown)
        Their predicted returns, in the task's reward units (NaN for padding).
    best : ndarray of int, shape (n_steps,)
        The index in ``candidates[t]`` of step ``t``'s best rollout.
    """


@hookspec
def casml_prediction_failure(unit: str, attempt: int, step: int, state: np.ndarray) -> None:
    """Called when an approximation meets a state and action with no candidate successor.

    Parameters
    ----------
    unit : str
        The work unit whose model failed.
    attempt : int
        The 0-based attempt at approximating the policy (the runner retries).
    step : int
        The 0-based index of the action that had no prediction.
    state : ndarray of shape (state_dim,)
        The state at which the prediction failed.
    """


@hookspec
def casml_unit_finished(unit: str, record: dict[str, Any]) -> None:
    """Called when a work unit has finished, with its results.

    Parameters
    ----------
    unit : str
        The finished work unit.
    record : dict
        The unit's results as a JSON-able dict: metrics (metres), ``n_cases``,
        ``failures``, timings (seconds) and whatever else the experiment records.
    """


@hookspec
def casml_run_end(result: Any) -> None:
    """Called once when a run has finished and written its results.

    Parameters
    ----------
    result : casml.RunResult
        Metrics, failure counts, case counts and the paths of the files written.
    """
