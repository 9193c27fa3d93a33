"""The built-in contributions: one table of lazy ``"module:Class"`` entries.

Every strategy, transition model, backend, experiment kind, planner, task and
trajectory source that casml ships is one row here, the way Gymnasium lists
its built-in environments as ``entry_point`` strings: reading the table
imports none of them (nor pluggy, nor a simulator).  Both ways of filling a
registry use it: :func:`casml.registry.builtin_registry` (a bare
``casml.CASML()``, no plugin manager) and the plugin manager's built-in
plugin (:mod:`casml.hooks.manager`), so the two always agree.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from casml.registry import Registration

__all__ = ["BUILTINS", "register_builtins"]

_STRATEGIES = "casml.plugins.strategies"
_MODELS = "casml.plugins.models"

BUILTINS: tuple[tuple[str, str, str], ...] = (
    # learner strategies
    ("retrieval", "radius", f"{_STRATEGIES}.retrieval:RadiusRetrieval"),
    ("retrieval", "knn", f"{_STRATEGIES}.retrieval:KNNRetrieval"),
    ("reuse", "cosine", f"{_STRATEGIES}.reuse:CosineReuse"),
    ("reuse", "local_linear", f"{_STRATEGIES}.local_reuse:LocalLinearReuse"),
    ("reuse", "local_regression", f"{_STRATEGIES}.local_regression:LocalRegressionReuse"),
    ("reuse", "auto", f"{_STRATEGIES}.auto_reuse:AutoReuse"),
    ("retention", "casml", f"{_STRATEGIES}.retention:CASMLRetention"),
    ("retention", "all", f"{_STRATEGIES}.retention:KeepAllRetention"),
    ("revision", "competence", f"{_STRATEGIES}.revision:CompetenceRevision"),
    ("revision", "merge", f"{_STRATEGIES}.revision:MergeRevision"),
    ("revision", "replace", f"{_STRATEGIES}.revision:ReplaceRevision"),
    ("scoring", "hmm", f"{_STRATEGIES}.hmm_scoring:HMMScorer"),
    ("scoring", "uniform", f"{_STRATEGIES}.scorers:UniformScorer"),
    ("scoring", "delta_kde", f"{_STRATEGIES}.scorers:DeltaKDEScorer"),
    ("scoring", "hmm_joint", f"{_STRATEGIES}.scorers:JointHMMScorer"),
    # transition models
    ("model", "casml", "casml.learner.model:CASML"),
    ("model", "knn_gaussian", f"{_MODELS}.knn_gaussian:KNNGaussian"),
    ("model", "gp", f"{_MODELS}.gp:GaussianProcess"),
    ("model", "mlp_ensemble", f"{_MODELS}.mlp_ensemble:MLPEnsemble"),
    # simulated robots and environments (the simulator is imported when one is built)
    ("backend", "mujoco", "casml.backends.mujoco_nao:MujocoNaoBackend"),
    ("backend", "pybullet", "casml.backends.pybullet_nao:PybulletNaoBackend"),
    # any Gymnasium environment with Box spaces (the optional extra casml[gym])
    ("backend", "gymnasium", "casml.backends.gymnasium_env:GymnasiumBackend"),
    # experiment kinds
    ("experiment", "approximation", "casml.experiments.approximation:Approximation"),
    ("experiment", "radius_sweep", "casml.experiments.radius_sweep:RadiusSweep"),
    ("experiment", "generalization", "casml.experiments.generalization:Generalization"),
    ("experiment", "compare", "casml.experiments.compare:Compare"),
    ("experiment", "dataset", "casml.experiments.dataset:DatasetExperiment"),
    ("experiment", "planning", "casml.experiments.planning:Planning"),
    ("experiment", "benchmark", "casml.experiments.benchmark:Benchmark"),
    # planners and tasks
    ("planner", "cem", "casml.planning.mpc:CEMPlanner"),
    ("planner", "mppi", "casml.planning.mpc:MPPIPlanner"),
    ("planner", "value_iteration", "casml.planning.value_iteration:ValueIterationPlanner"),
    ("planner", "random", "casml.planning.mpc:RandomPlanner"),
    ("planner", "straight_line", "casml.planning.mpc:StraightLinePlanner"),
    ("task", "reach", "casml.planning.tasks:ReachTask"),
    ("task", "gym", "casml.planning.tasks:GymTask"),
    # recorded episodes (.npz, CSV files, local Minari datasets) as a trajectory source
    ("source", "dataset", "casml.datasets.source:DatasetSource"),
)
"""(kind, name, ``"module:Class"``) of every built-in contribution."""


def register_builtins(registry: Registration) -> None:
    """Add every row of :data:`BUILTINS` through one plugin's registration.

    Parameters
    ----------
    registry : casml.registry.Registration
        The built-in plugin's (``"casml"``) way to contribute; each ``add``
        checks its name at once.
    """
    for kind, name, target in BUILTINS:
        registry.add(kind, target, name)
