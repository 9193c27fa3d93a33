"""The CASML learner's built-in strategies: one module per concept.

``retrieval`` (radius, knn), ``reuse`` (cosine), ``local_reuse``
(local_linear), ``local_regression`` (local_regression), ``auto_reuse``
(auto: one of them chosen from the action type at fit), ``retention``
(casml, all), ``revision`` (competence, merge,
replace), ``hmm_scoring`` (the paper's HMM scorer) and ``scorers`` (uniform,
delta_kde, hmm_joint).  Each registers through :data:`casml.plugins.table.BUILTINS`.
"""

from __future__ import annotations

from casml.plugins.strategies.auto_reuse import AutoReuse
from casml.plugins.strategies.hmm_scoring import HMMScorer
from casml.plugins.strategies.local_regression import LocalRegressionReuse
from casml.plugins.strategies.local_reuse import LocalLinearReuse
from casml.plugins.strategies.retention import CASMLRetention, KeepAllRetention
from casml.plugins.strategies.retrieval import KNNRetrieval, RadiusRetrieval
from casml.plugins.strategies.reuse import CosineReuse
from casml.plugins.strategies.revision import (
    CompetenceRevision,
    MergeRevision,
    ReplaceRevision,
)
from casml.plugins.strategies.scorers import DeltaKDEScorer, JointHMMScorer, UniformScorer
from casml.plugins.table import BUILTINS
from casml.registry import load_target

__all__ = [
    "BUILTIN_REVISIONS",
    "BUILTIN_STRATEGIES",
    "AutoReuse",
    "CASMLRetention",
    "CompetenceRevision",
    "CosineReuse",
    "DeltaKDEScorer",
    "HMMScorer",
    "JointHMMScorer",
    "KNNRetrieval",
    "KeepAllRetention",
    "LocalLinearReuse",
    "LocalRegressionReuse",
    "MergeRevision",
    "RadiusRetrieval",
    "ReplaceRevision",
    "UniformScorer",
]

BUILTIN_STRATEGIES = tuple(
    load_target(target)
    for kind, _, target in BUILTINS
    if kind in ("retrieval", "reuse", "retention", "scoring")
)
"""The built-in retrieval, reuse, retention and scoring strategy classes, in table order."""

BUILTIN_REVISIONS = tuple(load_target(target) for kind, _, target in BUILTINS if kind == "revision")
"""The built-in revision strategy classes (an optional fifth strategy kind)."""
