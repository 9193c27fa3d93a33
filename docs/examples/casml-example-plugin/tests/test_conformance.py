"""Run casml's conformance suite on the plugin's strategy (``pytest tests``)."""

from casml.testing import parametrize_with_checks

from casml_example_plugin import KernelDensityScorer


@parametrize_with_checks([KernelDensityScorer])
def test_conformance(check):
    check()
