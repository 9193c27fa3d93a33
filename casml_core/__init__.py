"""casml: learn a robot's dynamics from a handful of trajectories (CASML).

Every public name (the learner, config loading, the runner, backends,
plugins) resolves lazily, on first use, so ``import casml`` loads neither a
simulator nor the Rerun SDK, nor even numpy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from casml._compat import install_moved_modules

if TYPE_CHECKING:  # the lazily bound functions, for type checkers
    from casml.learner.approximate import approximate, approximate_many  # noqa: F401
    from casml.sources.simulation import rollout, sample_trajectories  # noqa: F401

__version__ = "0.1.0"

# public name -> "module:attribute" (relative to the casml package)
_LAZY = {
    "approximate": "learner.approximate:approximate",
    "approximate_many": "learner.approximate:approximate_many",
    "rollout": "sources.simulation:rollout",
    "sample_trajectories": "sources.simulation:sample_trajectories",
    "Trajectory": "learner.trajectory:Trajectory",
    "Successors": "learner.successors:Successors",
    "SuccessorsBatch": "learner.successors:SuccessorsBatch",
    "CaseBase": "learner.case_base:CaseBase",
    "CASML": "learner.model:CASML",
    "load_model": "learner.model_file:load_model",
    "metrics": "metrics",
    "datasets": "datasets",
    "envs": "envs",
    "policies": "policies",
    "errors": "errors",
    "CasmlError": "errors:CasmlError",
    "ConfigError": "errors:ConfigError",
    "NoPrediction": "errors:NoPrediction",
    "NotFittedError": "errors:NotFittedError",
    "PluginLoadError": "errors:PluginLoadError",
    "BackendUnavailable": "errors:BackendUnavailable",
    "ConvergenceWarning": "errors:ConvergenceWarning",
    "hookimpl": "hooks.specs:hookimpl",
    "load_config": "schemas.loading:load_config",
    "run": "runs.runner:run",
    "RunResult": "runs.runner:RunResult",
    "make_backend": "backends:make_backend",
    "SpaceInfo": "learner.protocols:SpaceInfo",
    "TransitionModel": "learner.protocols:TransitionModel",
    "Policy": "learner.protocols:Policy",
    "TrajectorySource": "learner.protocols:TrajectorySource",
    "BackendSource": "sources.simulation:BackendSource",
    "protocols": "learner.protocols",
}

__all__ = ["__version__", *sorted(_LAZY)]


def __getattr__(name: str) -> Any:
    try:
        target = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'casml' has no attribute {name!r}") from None
    module_name, _, attribute = target.partition(":")
    module = importlib.import_module(f"casml.{module_name}")
    value = getattr(module, attribute) if attribute else module
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__


install_moved_modules()
