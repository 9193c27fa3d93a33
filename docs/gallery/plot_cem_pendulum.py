"""
Planning with CEM on Pendulum
=============================

Learn Pendulum-v1's dynamics from a few random episodes, then swing it up by
model-predictive control: the cross-entropy method plans through the
learned model at every step.  A random policy is the baseline.  The settings
are small so that the example runs in seconds; ``configs/planning/pendulum.yaml``
is the full experiment (``docs/planning.md``).
"""

import matplotlib.pyplot as plt
import numpy as np

import casml
from casml.planning import CEMPlanner, GymTask, ModelDynamics
from casml.policies import random_policy

with casml.make_backend("gymnasium", id="Pendulum-v1") as pendulum:
    # Explore: 8 episodes of 100 smooth random torques.
    torques = random_policy(pendulum.metadata, 100, np.random.default_rng(0), smoothness=0.5)
    episodes = casml.sample_trajectories(pendulum, torques, 8, seed=0)
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 5, "state_scale": [1.0, 1.0, 8.0]},
        reuse={"name": "local_linear", "n_neighbors": 12},
        retention={"name": "casml", "tau": 1e-9, "sigma": 1e-9},
    ).fit(episodes)

    # Plan: one CEM plan per control step, through the model.
    task = GymTask()
    task.bind(pendulum)
    dynamics = ModelDynamics(model, pendulum.metadata)
    planner = CEMPlanner(n_candidates=100, horizon=15, iterations=2, n_elites=10)
    rng = np.random.default_rng(1)
    angles, returns = {}, {}
    for name in ("CEM on CASML", "random"):
        state, total, theta = pendulum.reset(seed=3), 0.0, []
        planner.reset()
        for _ in range(80):
            if name == "random":
                action = rng.uniform(-2.0, 2.0, 1)
            else:
                action = planner.plan(state, dynamics, task, rng).action
            state = pendulum.step(action)
            total += pendulum.last_reward
            theta.append(np.arctan2(state[1], state[0]))
        angles[name], returns[name] = np.abs(theta), total

for name, total in returns.items():
    print(f"{name:>12}: return {total:8.1f} over 80 steps")

fig, ax = plt.subplots(figsize=(6, 3))
for name, theta in angles.items():
    ax.plot(np.arange(1, 81) * pendulum.step_seconds, theta, label=name)
ax.set(xlabel="time [s]", ylabel="|θ| [rad] (0: upright)")
ax.legend()
fig.tight_layout()
