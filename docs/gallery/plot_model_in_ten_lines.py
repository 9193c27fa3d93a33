"""
A model in ten lines
====================

Learn CASML from 50 noisy trajectories of the synthetic benchmark, ask it
for the successors of one state and action, and sample a whole trajectory.
"""

import numpy as np

import casml
from casml.datasets import synthetic_benchmark

train, held_out = synthetic_benchmark()  # 50 noisy 3-D trajectories + 1 held out
model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.025}).fit(train)
succ = model.successors(held_out.states[10], held_out.actions[10])
print(succ.states.shape, succ.probs.sum())
approx = casml.approximate(model, held_out.actions, np.random.default_rng(0))
print(casml.metrics.evaluate(approx, train))
