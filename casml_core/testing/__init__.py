"""Conformance suites for every kind of contribution, as library code.

Plugin authors run them on their own classes, the way scikit-learn's
``estimator_checks`` are run on third-party estimators::

    from casml.testing import parametrize_with_checks
    from my_plugin import GaussianKernelScorer

    @parametrize_with_checks([GaussianKernelScorer])
    def test_conformance(check):
        check()

Each ``check_*`` yields named :class:`Check` objects (or, for a backend and a
task, runs its checks); calling one raises ``AssertionError`` saying which
rule is broken.  Which checks run is decided by what the object declares
(``tags``), as scikit-learn's estimator tags decide:

==========================  =========================================  ==============
check                       for                                        module
==========================  =========================================  ==============
:func:`check_strategy`      a retrieval, reuse, retention, revision    ``strategies``
                            or scoring strategy class
:func:`check_learner`       CASML-like learners (scikit-learn's rules  ``learner``
                            plus :func:`check_model`)
:func:`check_model`         any :class:`casml.TransitionModel`         ``models``
:func:`check_policy`        any :class:`casml.Policy`                  ``policies``
:func:`check_source`        any :class:`casml.TrajectorySource`        ``sources``
:func:`check_backend`       any :class:`casml.backends.Backend`        ``backends``
:func:`check_metadata`      a :class:`casml.SpaceInfo`                 ``metadata``
:func:`check_planner`,      planners and tasks                         ``planning``
:func:`check_task`
==========================  =========================================  ==============

No part of casml imports this package: it sits on top of every layer.
"""

from __future__ import annotations

from casml.testing.backends import check_backend
from casml.testing.base import Check
from casml.testing.data import toy_trajectories
from casml.testing.learner import check_learner, parametrize_with_checks
from casml.testing.metadata import check_metadata, check_states_in_bounds
from casml.testing.models import check_model
from casml.testing.planning import check_planner, check_task
from casml.testing.policies import check_policy
from casml.testing.sources import check_source
from casml.testing.strategies import PROTOCOLS, check_strategy
from casml.testing.tags import ModelTags, StrategyTags, model_tags, strategy_tags

__all__ = [
    "PROTOCOLS",
    "Check",
    "ModelTags",
    "StrategyTags",
    "check_backend",
    "check_learner",
    "check_metadata",
    "check_model",
    "check_planner",
    "check_policy",
    "check_source",
    "check_states_in_bounds",
    "check_strategy",
    "check_task",
    "model_tags",
    "parametrize_with_checks",
    "strategy_tags",
    "toy_trajectories",
]
