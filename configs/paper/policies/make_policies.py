"""Write the policies of the generalization experiment (paper Figures 6-7).

The paper trained on ten trajectories of ten distinct policies, all from one
start pose, then approximated an unseen policy.  Its policies were recorded
with a gamepad; these are the same kind of thing, made reproducible: each is
a variation of one arm motion (the hand rises, swings out to the side, comes
back and down, like ``casml.policies.scripted("lift")``) in which every
segment's stick direction is turned by a random angle (std 12 degrees), its
duration scaled by up to +-25 %, and a smoothly drifting stick tremor
(AR(1), std 0.12) added, so no two policies share a length or a path.

Run from the repository root to regenerate the CSV files next to this script::

    .venv/bin/python configs/paper/policies/make_policies.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from casml.policies.files import save_actions
from casml.policies.nao import NAO_ACTION_NAMES, sticks_to_actions

HERE = Path(__file__).resolve().parent
BASE = (  # (steps, stick vector): the "lift" motion
    (25, (0.3, 0.0, 0.78)),
    (12, (0.0, 0.8, 0.25)),
    (12, (0.0, -0.8, -0.25)),
    (25, (-0.3, 0.0, -0.78)),
)
N_TRAIN = 10
SEED = 2014  # the paper's year; any fixed seed
ANGLE_STD = 5.0  # degrees: std of the turn of each segment's direction
DURATION = 0.1  # relative: each segment lasts (1 +- DURATION) times its base length
TREMOR = 0.08  # stick units: stationary std of the tremor


def _rotate(v: np.ndarray, rng: np.random.Generator, std_deg: float) -> np.ndarray:
    """Turn ``v`` by a random angle (normal, std ``std_deg``) about a random axis."""
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(std_deg) * rng.standard_normal()
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
    return rot @ v


def variation(rng: np.random.Generator) -> np.ndarray:
    """One policy of the family, actions in metres, shape (n_steps, 3)."""
    parts = []
    for steps, stick in BASE:
        n = max(4, round(steps * rng.uniform(1 - DURATION, 1 + DURATION)))
        parts.append(np.tile(_rotate(np.asarray(stick), rng, ANGLE_STD), (n, 1)))
    sticks = np.vstack(parts)
    tremor = np.empty_like(sticks)
    tremor[0] = TREMOR * rng.standard_normal(3)
    for t in range(1, len(sticks)):
        tremor[t] = 0.9 * tremor[t - 1] + np.sqrt(1 - 0.9**2) * TREMOR * rng.standard_normal(3)
    return sticks_to_actions(np.clip(sticks + tremor, -1.0, 1.0))


def main() -> None:
    """Write ``train_00.csv`` ... ``train_09.csv`` and ``unseen.csv``."""
    rngs = np.random.SeedSequence(SEED).spawn(N_TRAIN + 1)
    for k in range(N_TRAIN):
        actions = variation(np.random.default_rng(rngs[k]))
        save_actions(HERE / f"train_{k:02d}.csv", actions, NAO_ACTION_NAMES)
    unseen = variation(np.random.default_rng(rngs[N_TRAIN]))
    save_actions(HERE / "unseen.csv", unseen, NAO_ACTION_NAMES)


if __name__ == "__main__":
    main()
