"""Data sets: recorded episodes from files or Minari, and the synthetic benchmark.

* :func:`load` / :func:`save`: episodes in an ``.npz`` or CSV file (the
  layouts of ``docs/datasets.md``), or a local Minari dataset
  (``load("minari:<dataset_id>")``, or its folder), as a :class:`Dataset`
  (:mod:`casml.datasets.loading`, :mod:`casml.datasets.minari`);
* :class:`DatasetSource`: a data set as a :class:`casml.TrajectorySource`
  (registered as the source ``dataset``);
* :func:`synthetic_benchmark`, :func:`smooth_actions`: a known-dynamics
  stand-in for a robot, for tests, demos and benchmarks
  (:mod:`casml.datasets.synthetic`).

Examples
--------
>>> import numpy as np, casml
>>> from casml import datasets
>>> episodes, _ = datasets.synthetic_benchmark(n_train=3, n_states=10)
>>> data = datasets.Dataset(episodes, casml.SpaceInfo(3, 3, state_units=("m",) * 3))
>>> train, test = data.split(1, seed=0)
>>> len(train), len(test)
(2, 1)
"""

from __future__ import annotations

from casml.datasets.dataset import Dataset, DatasetError
from casml.datasets.fields import FORMAT_VERSION
from casml.datasets.loading import load, save
from casml.datasets.source import DatasetSource
from casml.datasets.synthetic import smooth_actions, synthetic_benchmark

__all__ = [
    "FORMAT_VERSION",
    "Dataset",
    "DatasetError",
    "DatasetSource",
    "load",
    "save",
    "smooth_actions",
    "synthetic_benchmark",
]
