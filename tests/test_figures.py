"""The paper's figures from synthetic arrays: valid PNGs with labelled axes."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from casml import figures
from casml.metrics import METRICS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def check_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not list(path.parent.glob(".*.casml-tmp-*"))


@pytest.fixture
def trajectories(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    steps = np.cumsum(rng.normal(0.002, 0.0005, size=(12, 31, 3)), axis=1)
    return steps[:8], steps[8:] + 0.001


def stats(scale: float) -> dict[str, dict[str, float | None]]:
    return {m: {"mean": scale * (i + 1), "std": scale / 3} for i, m in enumerate(METRICS)}


def test_metrics_bar(tmp_path: Path) -> None:
    path = figures.metrics_bar(stats(1e-3), tmp_path / "sub" / "a.png", title="t")
    check_png(path)


def test_metrics_bar_with_a_missing_metric(tmp_path: Path) -> None:
    values = stats(1e-3)
    values["delta"] = {"mean": None, "std": None}
    check_png(figures.metrics_bar(values, tmp_path / "a.png", title="t"))


def test_trajectory_comparison(tmp_path: Path, trajectories: tuple) -> None:
    sampled, approximated = trajectories
    check_png(figures.trajectory_comparison(sampled, approximated, tmp_path / "b.png", title="t"))
    empty = np.empty((0, *sampled.shape[1:]))
    check_png(figures.trajectory_comparison(sampled, empty, tmp_path / "c.png", title="t"))


def test_radius_figures(tmp_path: Path) -> None:
    radii = [0.001, 0.005, 0.01]
    check_png(
        figures.metrics_vs_radius(
            radii, [stats(s) for s in (1e-3, 2e-3, 3e-3)], tmp_path / "d.png", title="t"
        )
    )
    check_png(
        figures.failures_cases_vs_radius(
            radii, [30, 5, 1], [900, 400, 200], [20, 10, 5], tmp_path / "e.png", title="t"
        )
    )


def test_deviation_plot_in_cm(tmp_path: Path, trajectories: tuple) -> None:
    sampled, approximated = trajectories
    check_png(figures.deviation_plot(sampled, approximated, tmp_path / "f.png", title="t"))


def test_axes_carry_units(tmp_path: Path, trajectories: tuple, monkeypatch) -> None:
    import matplotlib.figure

    labels: list[str] = []
    original = matplotlib.figure.Figure.savefig

    def spy(self, *args, **kwargs):  # record every axis label before saving
        for ax in self.axes:
            labels.extend([ax.get_xlabel(), ax.get_ylabel()])
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    figures.metrics_bar(stats(1e-3), tmp_path / "a.png", title="t")
    figures.deviation_plot(*trajectories, tmp_path / "f.png", title="t")
    assert "error (mm)" in labels
    assert {"x deviation (cm)", "y deviation (cm)", "z deviation (cm)"} <= set(labels)
