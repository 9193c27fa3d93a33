"""Plugins: hook specifications, the plugin manager, and the built-in strategies."""

from __future__ import annotations

from casml.plugins.local_reuse import LocalLinearReuse
from casml.plugins.retention import CASMLRetention
from casml.plugins.retrieval import KNNRetrieval, RadiusRetrieval
from casml.plugins.reuse import CosineReuse
from casml.plugins.scorers import DeltaKDEScorer, JointHMMScorer, UniformScorer
from casml.plugins.scoring import HMMScorer

__all__ = [
    "BUILTIN_STRATEGIES",
    "CASMLRetention",
    "CosineReuse",
    "DeltaKDEScorer",
    "HMMScorer",
    "JointHMMScorer",
    "KNNRetrieval",
    "LocalLinearReuse",
    "RadiusRetrieval",
    "UniformScorer",
]

BUILTIN_STRATEGIES = (
    RadiusRetrieval,
    KNNRetrieval,
    CosineReuse,
    LocalLinearReuse,
    CASMLRetention,
    HMMScorer,
    UniformScorer,
    DeltaKDEScorer,
    JointHMMScorer,
)
