"""
A plugin
========

A plugin contributes named parts to casml: strategies of the learner,
backends, models, experiment kinds.  Here it is a *scorer*: instead of the
Gaussian HMM's likelihood, it weighs CASML's candidate successors by a
Gaussian kernel density of the observed states.  The class declares its
parameters (a pydantic model, validated like every config section), the
plugin registers it through the ``casml_register`` hook, casml's conformance
checks test it, and a model uses it by name.  An installed plugin is found
through the entry point group ``casml``; ``docs/plugins.md`` and
``docs/examples/casml-example-plugin/`` show the package around it.
"""

import numpy as np
from pydantic import Field
from scipy.special import logsumexp

import casml
from casml.datasets import synthetic_benchmark
from casml.hooks.manager import PluginManager
from casml.learner.strategies import Params, Strategy
from casml.testing import check_strategy


class KernelDensityScorer(Strategy):
    """Score a candidate by the Gaussian kernel density of the observed states at it."""

    kind = "scoring"
    name = "kde"

    class Params(Params):
        bandwidth: float = Field(
            0.002, gt=0, allow_inf_nan=False, description="Kernel standard deviation, metres."
        )

    def fit(self, states, lengths, rng):
        self.points_ = np.asarray(states, dtype=float)
        return self

    def log_likelihood(self, states, candidates, query_index=None):
        diff = np.atleast_2d(candidates)[:, None, :] - self.points_[None, :, :]
        return logsumexp(-np.einsum("ijk,ijk->ij", diff, diff) / (2 * self.params.bandwidth**2), 1)


class Plugin:
    """The plugin object: one hook implementation."""

    @casml.hookimpl
    def casml_register(self, registry):
        registry.add_scoring(KernelDensityScorer)


# %%
# The conformance checks (``casml.testing``): each is one callable; a failure raises.
checks = list(check_strategy(KernelDensityScorer))
for check in checks:
    check()
print(f"{len(checks)} checks passed")

# %%
# A plugin manager that knows the plugin (and no installed one), then a model using it.
manager = PluginManager(load_entrypoints=False)
manager.register(Plugin(), "kde-example")
train, held_out = synthetic_benchmark(n_train=20, n_states=50)
for scoring in ({"name": "hmm"}, {"name": "kde", "bandwidth": 0.003}):
    model = casml.CASML.paper(
        retrieval={"name": "radius", "radius": 0.025}, scoring=scoring, registry=manager.registry
    ).fit(train)
    scores = casml.metrics.heldout_scores(model, [held_out])
    print(f"{scoring['name']:>4}: energy score {scores['energy_score'] * 1000:.3f} mm")
