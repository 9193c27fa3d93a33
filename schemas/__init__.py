"""Pydantic models of a run config, YAML loading and JSON Schema export.

``RunConfig`` and ``ModelConfig`` are built on first access from the
built-in registry (:func:`casml.registry.builtin_registry`: no plugin is
loaded); :func:`build_run_config` builds them for a plugin manager's
registry, with the experiment kinds, models, strategies and backends of its
plugins and their parameters.

Examples
--------
>>> import casml
>>> from casml.schemas import RunConfig
>>> config = RunConfig.model_validate({
...     "experiment": {"kind": "approximation", "n_instances": 2},
...     "policies": {"policy": {"kind": "random", "n_steps": 10, "seed": 0}},
...     "model": {"retrieval": {"name": "radius", "radius": 0.002}},
... })
>>> config.model.retrieval.radius
0.002
"""

from __future__ import annotations

from typing import Any

from casml.learner.distances import Distance
from casml.schemas.run import (
    RunConfigBase,
    backend_section,
    build_model_config,
    build_run_config,
    strategy_section,
)
from casml.schemas.sections import (
    ExecutorConfig,
    FilePolicy,
    LoggingConfig,
    PoliciesConfig,
    PolicySpec,
    RandomPolicy,
    RerunConfig,
    ScriptedPolicy,
    Section,
)

__all__ = [
    "Distance",
    "ExecutorConfig",
    "FilePolicy",
    "LoggingConfig",
    "ModelConfig",
    "PoliciesConfig",
    "PolicySpec",
    "RandomPolicy",
    "RerunConfig",
    "RunConfig",
    "RunConfigBase",
    "ScriptedPolicy",
    "Section",
    "backend_section",
    "build_model_config",
    "build_run_config",
    "json_schema",
    "load_config",
    "strategy_section",
]

_LAZY = {
    "load_config": "casml.schemas.loading",
    "parse_overrides": "casml.schemas.loading",
    "json_schema": "casml.schemas.export",
}


def __getattr__(name: str) -> Any:
    # RunConfig, ModelConfig and the strategy/backend sections depend on the
    # registered plugins: build them on first use (and keep pickle working).
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    if name.startswith("__"):
        raise AttributeError(name)
    from casml.schemas.run import generated_class

    return generated_class(name)


def __dir__() -> list[str]:
    return sorted(set(__all__) | set(globals()))
