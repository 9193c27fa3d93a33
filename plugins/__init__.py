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


def get_strategy_registry() -> StrategyRegistry:
    """The process-wide registry of strategies: the built-ins and those of loaded plugins.

    It is :attr:`casml.plugins.manager.PluginManager.strategies` of
    :func:`casml.plugins.manager.get_plugin_manager`.
    """
    from casml.plugins.manager import get_plugin_manager

    return get_plugin_manager().strategies
