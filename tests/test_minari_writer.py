"""Minari out: casml episodes saved as a local Minari dataset that minari.load_dataset opens."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import casml
from casml import datasets
from casml.datasets.minari_writer import save_minari

minari = pytest.importorskip("minari")

META = casml.SpaceInfo(
    3, 3, state_low=(-1.0, -1.0, -1.0), state_high=(1.0, 1.0, 1.0), action_high=(0.01,) * 3
)


def _model_sampled(n: int) -> list[casml.Trajectory]:
    """Trajectories a learned model samples along the benchmark's action sequence."""
    train, _ = datasets.synthetic_benchmark(n_train=10, n_states=20, seed=0)
    model = casml.CASML.paper(
        retrieval={"name": "knn", "k": 8}, reuse={"name": "cosine", "rho": 0.5}, random_state=0
    ).fit(train)
    rng = np.random.default_rng(1)
    return [casml.approximate(model, train[0].actions, rng) for _ in range(n)]


def test_minari_load_dataset_opens_what_casml_wrote(tmp_path: Path, monkeypatch) -> None:
    episodes = _model_sampled(3)
    episodes[1] = casml.Trajectory(episodes[1].states[:8], episodes[1].actions[:7])
    where = datasets.save("minari:casml/synthetic/model-v0", episodes, META, minari_root=tmp_path)
    assert where == tmp_path / "casml/synthetic/model-v0"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["casml"]  # no staging folder left
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = minari.load_dataset("casml/synthetic/model-v0")
    assert dataset.total_episodes == 3 and dataset.total_steps == sum(e.n_steps for e in episodes)
    np.testing.assert_array_equal(dataset.observation_space.high, [1.0, 1.0, 1.0])
    for read, written in zip(dataset.iterate_episodes(), episodes, strict=True):
        assert np.array_equal(read.observations, written.states)
        assert np.array_equal(read.actions, written.actions)
        assert not read.terminations.any() and read.truncations[-1] and not read.rewards.any()
    back = datasets.load("minari:casml/synthetic/model-v0")
    assert back.metadata.state_high == META.state_high and len(back) == 3


def test_sampled_episodes_with_an_environment_id(tmp_path: Path) -> None:
    episodes, _ = datasets.synthetic_benchmark(n_train=2, n_states=6)
    save_minari("demo/bench-v0", episodes, minari_root=tmp_path, env="Pendulum-v1")
    dataset = minari.MinariDataset(tmp_path / "demo/bench-v0" / "data")
    assert dataset.spec.env_spec.id == "Pendulum-v1" and dataset.total_episodes == 2
    with pytest.raises(ValueError, match="already exists"):
        save_minari("minari:demo/bench-v0", episodes, minari_root=tmp_path)
    with pytest.raises(ValueError, match="empty Minari dataset id"):
        save_minari("minari:", episodes, minari_root=tmp_path)
    with pytest.raises(TypeError, match="options"):
        datasets.save(tmp_path / "x.npz", episodes, minari_root=tmp_path)
