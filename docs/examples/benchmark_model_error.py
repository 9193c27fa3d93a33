"""One-step error of a benchmark unit's model along each of its episodes, learned before it.

For the unit's episode ``e`` the model of the config (``experiment.models[i]``)
is fitted on the unit's episodes ``0 .. e-1`` (as the run had learned them
when it planned episode ``e``) and asked for the successors of every
executed ``(s, a)`` of episode ``e``; the error is the absolute difference of
the successors' mean from the executed next state, in one state dimension:

    python docs/examples/benchmark_model_error.py CONFIG RUN UNIT MODEL_INDEX DIM

e.g. ``configs/benchmarks/pendulum.yaml results/benchmarks/pendulum
cem/casml_plus/s00 0 2`` (θ̇ of Pendulum-v1).  Prints, per episode, the
median, mean and largest error and the largest ``|state[DIM]|`` it visited.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import yaml

from casml.experiments.base import build_model
from casml.experiments.planning import load_planning_unit
from casml.learner.trajectory import Trajectory
from casml.registry import builtin_registry


def main(config: Path, run: Path, unit: str, index: int, dim: int) -> None:
    """Print the per-episode one-step errors (see the module docstring).

    Parameters
    ----------
    config : pathlib.Path
        The benchmark config.
    run : pathlib.Path
        Its run folder.
    unit : str
        A model unit's id (``cem/casml_plus/s00``).
    index : int
        The model's index in ``experiment.models``.
    dim : int
        The state dimension to compare.
    """
    exp = yaml.safe_load(config.read_text(encoding="utf-8"))["experiment"]
    section = exp["models"][index]
    registry = builtin_registry()
    data = load_planning_unit(dict(np.load(run / "units" / f"{unit}.npz")))
    states, actions = data["states"], data["actions"]
    print("episode | median | mean | max error | max |state|")
    for e in range(1, len(states)):
        model = build_model(section, registry, random_state=0)
        model.fit([Trajectory(states[i], actions[i]) for i in range(e)])
        batch = model.successors_batch(states[e][:-1], actions[e])
        mean = np.array([batch[q].mean() for q in range(len(batch))])
        error = np.abs(mean[:, dim] - states[e][1:, dim])
        top = np.abs(states[e][:, dim]).max()
        print(f"{e} | {np.median(error):.4f} | {error.mean():.4f} | {error.max():.3f} | {top:.2f}")


if __name__ == "__main__":
    config_path, run_path, unit_id, model_index, state_dim = sys.argv[1:6]
    main(Path(config_path), Path(run_path), unit_id, int(model_index), int(state_dim))
