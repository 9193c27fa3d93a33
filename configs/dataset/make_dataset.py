"""Record the example data set ``nao_arm.npz`` from the MuJoCo Nao arm.

Four scripted action sequences of the arm (``casml.policies.scripted``:
``reach_forward``, ``lift``, ``wave``, ``circle``; 68 to 120 steps of at most
4 mm), each run eight times from the arm's noisy start pose with
:func:`casml.sample_trajectories` (one seed per sequence).  The 32 episodes
are saved with the arm's metadata (``x, y, z`` in m, actions ``dx, dy, dz``
displacements in m, 0.02 s per step) and, as ``action_sequence_id``, the
sequence each run follows (0 to 3, in the order above): the data set holds
several runs of each sequence, the paper's setting.

Run from the repository root to regenerate it (the file is the same, byte for
byte, for the same MuJoCo version)::

    .venv/bin/python configs/dataset/make_dataset.py
"""

from __future__ import annotations

from pathlib import Path

import casml
from casml.datasets import save
from casml.policies.nao import scripted

HERE = Path(__file__).resolve().parent
SEQUENCES = ("reach_forward", "lift", "wave", "circle")
RUNS = 8
SEED = 7  # any fixed seed; sequence k uses SEED + k


def main() -> Path:
    """Record the runs and write ``nao_arm.npz`` beside this script.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    backend = casml.make_backend("mujoco")
    try:
        episodes, groups = [], []
        for k, name in enumerate(SEQUENCES):
            runs = casml.sample_trajectories(backend, scripted(name), RUNS, SEED + k)
            episodes += runs
            groups += [k] * len(runs)
        return save(
            HERE / "nao_arm.npz",
            episodes,
            backend.metadata,
            groups=groups,
            step_seconds=backend.step_seconds,
        )
    finally:
        backend.close()


if __name__ == "__main__":
    path = main()
    print(f"wrote {path} ({path.stat().st_size:,} bytes)")
