"""
Comparing models
================

CASML against the k-nearest-neighbour Gaussian baseline on the synthetic
benchmark's held-out trajectory: the energy score of each model's successor
distribution at every held-out transition (lower is better, metres), its
coverage (the fraction of true next states inside the central 90 %), and
how many transitions it predicted at all.  Every model registered as a
``model`` (``casml``, ``knn_gaussian``, ``gp``, ``mlp_ensemble``, or a
plugin's) fits and answers the same way; ``docs/comparison.md`` is the full
comparison (the ``compare`` experiment kind).
"""

import matplotlib.pyplot as plt

import casml
from casml.datasets import synthetic_benchmark
from casml.registry import builtin_registry

train, held_out = synthetic_benchmark(n_train=30, n_states=60)
registry = builtin_registry()
models = {
    "CASML, radius 25 mm": casml.CASML.paper(retrieval={"name": "radius", "radius": 0.025}),
    "CASML, 10 nearest": casml.CASML.paper(retrieval={"name": "knn", "k": 10}),
    "k-NN Gaussian": registry.load("model", "knn_gaussian")(),
}
scores = {}
for name, model in models.items():
    scores[name] = casml.metrics.heldout_scores(model.fit(train), [held_out])
    print(f"{name:>20}: " + ", ".join(f"{k} {v:.4g}" for k, v in scores[name].items()))

fig, axes = plt.subplots(1, 3, figsize=(9, 3))
for ax, metric in zip(axes, ("energy_score", "coverage", "heldout_predicted"), strict=True):
    ax.barh(list(scores), [s.get(metric, float("nan")) for s in scores.values()])
    ax.set_title(metric)
for ax in axes[1:]:
    ax.set_yticklabels([])
fig.tight_layout()
