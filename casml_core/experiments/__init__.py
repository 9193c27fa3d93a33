"""Experiment kinds: each owns its config section, its plan of work units, and its outputs.

The built-in kinds are the paper's three experiments:

``approximation`` (Figure 4)
    :class:`~casml.experiments.approximation.Approximation`
``radius_sweep`` (Figure 5)
    :class:`~casml.experiments.radius_sweep.RadiusSweep`
``generalization`` (Figures 6–7)
    :class:`~casml.experiments.generalization.Generalization`

A plugin adds a kind with ``registry.add("experiment", "pkg.module:MyKind")``
(a subclass of :class:`ExperimentKind`); see ``docs/plugins.md``.
"""

from __future__ import annotations

import warnings
from typing import Any

from casml.experiments.base import (
    ExperimentKind,
    OutputContext,
    UnitOutcome,
    WorkUnit,
    backend_from_section,
    build_model,
    int_seed,
    unit_seed,
)
from casml.experiments.paper import PaperExperiment, load_unit_arrays, resolve_policy, space_of

__all__ = [
    "ExperimentKind",
    "OutputContext",
    "PaperExperiment",
    "UnitOutcome",
    "WorkUnit",
    "backend_from_section",
    "build_model",
    "int_seed",
    "load_unit_arrays",
    "resolve_policy",
    "space_of",
    "unit_seed",
]


def __getattr__(name: str) -> Any:
    # casml 0.1 called backend_from_section make_backend, beside casml.make_backend(name)
    if name == "make_backend":
        warnings.warn(
            "casml.experiments.make_backend(section, registry) is "
            "casml.experiments.backend_from_section in casml 0.2",
            DeprecationWarning,
            stacklevel=2,
        )
        return backend_from_section
    raise AttributeError(f"module 'casml.experiments' has no attribute {name!r}")
