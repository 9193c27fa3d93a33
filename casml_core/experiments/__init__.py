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

from casml.experiments.base import (
    ExperimentKind,
    OutputContext,
    UnitOutcome,
    WorkUnit,
    build_model,
    int_seed,
    make_backend,
    unit_seed,
)
from casml.experiments.paper import PaperExperiment, load_unit_arrays, resolve_policy, space_of

__all__ = [
    "ExperimentKind",
    "OutputContext",
    "PaperExperiment",
    "UnitOutcome",
    "WorkUnit",
    "build_model",
    "int_seed",
    "load_unit_arrays",
    "make_backend",
    "resolve_policy",
    "space_of",
    "unit_seed",
]
