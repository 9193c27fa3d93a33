"""Plugins: hook specifications, the plugin manager, and the built-in strategies."""

from __future__ import annotations

from casml.plugins.registry import StrategyRegistry
from casml.plugins.retention import CASMLRetention
from casml.plugins.retrieval import KNNRetrieval, RadiusRetrieval
from casml.plugins.reuse import CosineReuse
from casml.plugins.scoring import HMMScorer

__all__ = [
    "BUILTIN_STRATEGIES",
    "CASMLRetention",
    "CosineReuse",
    "HMMScorer",
    "KNNRetrieval",
    "RadiusRetrieval",
    "StrategyRegistry",
    "get_strategy_registry",
]

BUILTIN_STRATEGIES = (RadiusRetrieval, KNNRetrieval, CosineReuse, CASMLRetention, HMMScorer)

_registry: StrategyRegistry | None = None


def get_strategy_registry() -> StrategyRegistry:
    """The process-wide registry of strategies: the built-ins (and loaded plugins)."""
    global _registry
    if _registry is None:
        registry = StrategyRegistry()
        for cls in BUILTIN_STRATEGIES:
            registry.add(cls, plugin="casml")
        _registry = registry
    return _registry
