"""A run on a dask.distributed LocalCluster gives the loky run's results, bit for bit."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from casml.runs.runner import run

distributed = pytest.importorskip("distributed")


def config(seed: int, executor: dict[str, Any]) -> dict[str, Any]:
    return {
        "experiment": {
            "kind": "radius_sweep",
            "radii": [0.001, 0.003],
            "n_instances": 2,
            "n_train": 6,
            "max_attempts": 3,
        },
        "backend": {"name": "mujoco"},
        "policies": {"policy": {"kind": "random", "n_steps": 15, "seed": 2}},
        "model": {"retrieval": {"name": "radius", "radius": 0.001}},
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "executor": executor,
        "seed": seed,
    }


@pytest.mark.slow
def test_dask_cluster_equals_loky(tmp_path: Path, seed: int) -> None:
    loky = run(config(seed, {"backend": "loky", "n_jobs": 2}), output_dir=tmp_path / "loky")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        executor = {"backend": "dask", "scheduler_address": cluster.scheduler_address}
        dask = run(config(seed, executor), output_dir=tmp_path / "dask")
    assert dask.n_computed == 4
    assert dask.groups == loky.groups
    assert dask.metrics == loky.metrics


def test_dask_needs_a_scheduler_address(seed: int) -> None:
    from casml.errors import ConfigError

    with pytest.raises(ConfigError, match="scheduler_address"):
        run(config(seed, {"backend": "dask"}), output_dir="unused")
