"""
Your own robot from a CSV file
==============================

A robot casml has never seen: a differential-drive base whose state is its
position and heading ``(x, y, heading)`` and whose action is a forward
speed and a turn rate.  Its recorded runs are written as plain CSV text in
the layout of ``docs/datasets.md`` (one row per state, the last row of an
episode without action), read back with :func:`casml.datasets.load`, learned
and approximated.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import casml
from casml import datasets

rng = np.random.default_rng(0)
dt = 0.1  # seconds per step


def drive(state, action):
    """The robot's own dynamics (unknown to casml), with wheel slip."""
    x, y, heading = state
    v, omega = action * (1 + rng.normal(0, 0.03, 2))
    step = np.array([v * np.cos(heading), v * np.sin(heading), omega])
    return np.array([x, y, heading]) + step * dt


# %%
# Record 30 runs of 40 steps: a forward speed of 0.5 m/s and a slowly varying turn rate.
lines = [
    "# step_seconds: 0.1",
    "episode,step,state.x [m],state.y [m],state.heading [rad],action.v [m/s],action.omega [rad/s]",
]
turns = 0.6 * np.sin(np.linspace(0, 3, 40))
for episode in range(30):
    state = rng.normal(0, 0.02, 3)
    for step in range(41):
        action = np.array([0.5, turns[step]]) if step < 40 else None
        cells = [episode, step, *state, *(action if action is not None else ("", ""))]
        lines.append(",".join(str(c) for c in cells))
        if action is not None:
            state = drive(state, action)

folder = Path(tempfile.mkdtemp())
(folder / "base.csv").write_text("\n".join(lines) + "\n")

# %%
# Read it, hold out five runs, learn from the rest.
data = datasets.load(folder / "base.csv")
print(data, data.metadata.state_units, data.step_seconds)
train, test = data.split(5, seed=0)
model = casml.CASML.paper(
    retrieval={"name": "knn", "k": 8, "state_scale": "standardize"},
    reuse={"name": "cosine", "rho": 0.9},
).fit(train)
rng_model = np.random.default_rng(1)
approx = casml.approximate(model, test[0].actions, rng_model, initial_state=test[0].states[0])
error = np.linalg.norm(approx.states[:, :2] - test[0].states[:, :2], axis=1)
print(f"{len(model.case_base)} cases; final position error {error[-1] * 100:.1f} cm")

fig, ax = plt.subplots(figsize=(5, 4))
for run in test:
    ax.plot(run.states[:, 0], run.states[:, 1], color="0.7")
ax.plot(approx.states[:, 0], approx.states[:, 1], color="C1", label="sampled from the model")
ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="held-out runs (grey)")
ax.legend()
fig.tight_layout()
