"""Run casml's conformance suites on the plugin's contributions (``pytest tests``)."""

import numpy as np
import pytest
from casml_example_plugin import KernelDensityScorer
from casml_example_plugin.arm import TwoLinkArm
from casml_example_plugin.linear import LinearGaussian

import casml
from casml.testing import check_backend, parametrize_with_checks
from casml.testing.models import check_model

TORQUES = np.array([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0], [0.0, -0.5], [0.3, 0.3]])  # N m


@parametrize_with_checks([KernelDensityScorer])
def test_scorer_conformance(check):
    check()


def test_backend_conformance():
    check_backend(TwoLinkArm(), actions=TORQUES)


ARM_DATA = casml.sample_trajectories(TwoLinkArm(), TORQUES.repeat(4, axis=0), 4, 0)


@pytest.mark.parametrize(
    "check",
    [
        *check_model(LinearGaussian(n_candidates=8, random_state=0)),
        *check_model(LinearGaussian(n_candidates=8, random_state=0), ARM_DATA),
    ],
    ids=lambda c: c.id,
)
def test_model_conformance(check):
    check()
