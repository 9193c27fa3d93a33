"""Run casml's conformance suite on the plugin's strategy (``pytest tests``)."""

from casml_example_plugin import KernelDensityScorer

from casml.testing import parametrize_with_checks


@parametrize_with_checks([KernelDensityScorer])
def test_conformance(check):
    check()
