"""The run's figures from synthetic arrays: valid files, every dimension, honest intervals."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.figure
import matplotlib.image
import numpy as np
import pytest

from casml.metrics.paper import METRICS
from casml.reports import figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NAO = {"state_names": ("x", "y", "z"), "state_units": ("m", "m", "m")}


def check_png(path: Path) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert path.stat().st_size > 10_000  # axes, lines and text, not an empty canvas
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not list(path.parent.glob(".*.casml-tmp-*"))


@pytest.fixture
def trajectories(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    steps = np.cumsum(rng.normal(0.002, 0.0005, size=(12, 31, 3)), axis=1)
    return steps[:8], steps[8:] + 0.001


def walks(rng: np.random.Generator, n: int, d: int, n_steps: int = 30) -> np.ndarray:
    return 0.1 + np.cumsum(rng.normal(0.001, 0.002, size=(n, n_steps + 1, d)), axis=1)


def stats(scale: float) -> dict[str, Any]:
    return {m: {"mean": scale * (i + 1), "std": scale / 3} for i, m in enumerate(METRICS)}


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[matplotlib.figure.Figure]:
    """Every figure as it is saved (the functions close their figures afterwards)."""
    seen: list[matplotlib.figure.Figure] = []
    original = matplotlib.figure.Figure.savefig

    def spy(self: matplotlib.figure.Figure, *args: Any, **kwargs: Any) -> Any:
        out = original(self, *args, **kwargs)
        if self not in seen:
            seen.append(self)
        return out

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return seen


def texts(fig: matplotlib.figure.Figure) -> list[str]:
    """Every string the figure shows: titles, labels, tick labels, legends, captions."""
    return [t.get_text() for t in fig.findobj(matplotlib.text.Text) if t.get_text()]


def labels(fig: matplotlib.figure.Figure) -> list[str]:
    return [label for ax in fig.axes for label in (ax.get_xlabel(), ax.get_ylabel())]


def is_3d(ax: Any) -> bool:
    return ax.name == "3d"


# --------------------------------------------------------------------------- metrics
def test_metrics_bar(tmp_path: Path) -> None:
    path = figures.metrics_bar(stats(1e-3), tmp_path / "sub" / "a.png", title="t")
    check_png(path)


def test_metrics_bar_with_a_missing_metric(tmp_path: Path) -> None:
    values = stats(1e-3)
    values["delta"] = {"mean": None, "std": None}
    check_png(figures.metrics_bar(values, tmp_path / "a.png", title="t"))


def test_absent_action_metric_is_not_drawn(tmp_path: Path, drawn: list) -> None:
    values = stats(1e-3)
    del values["action"]  # a robot whose actions are not displacements
    check_png(figures.metrics_bar(values, tmp_path / "a.png", title="t"))
    (ax,) = drawn[0].axes
    ticks = [t.get_text().split("\n")[0] for t in ax.get_xticklabels()]
    assert ticks == ["minmax", "delta", "position"]


def whisker_ends(ax: Any) -> np.ndarray:
    """The y of every whisker segment end drawn on ``ax``."""
    ends = [seg[:, 1] for c in ax.collections for seg in c.get_segments()]
    return np.concatenate(ends)


@pytest.mark.parametrize("interval", ["percentile", "sem", "std"])
def test_intervals_never_go_below_zero(
    tmp_path: Path, drawn: list, rng: np.random.Generator, interval: str
) -> None:
    # skewed distances: many near 0, a few large, so mean - std < 0
    values = {m: list(np.abs(rng.standard_cauchy(40)) * 1e-4) for m in METRICS}
    figures.metrics_bar(values, tmp_path / "a.png", title="t", interval=interval)
    (ax,) = drawn[0].axes
    ends = whisker_ends(ax)
    assert len(ends) and ends.min() >= 0
    assert ax.get_ylim()[0] == 0
    caption = figures._INTERVAL_TEXT[interval]
    assert any(caption in t for t in texts(drawn[0]))


def test_a_summary_interval_is_clipped_at_zero(tmp_path: Path, drawn: list) -> None:
    values = {"position": {"mean": 1e-3, "std": 5e-3}}
    figures.metrics_bar(values, tmp_path / "a.png", title="t", state_units=("m",) * 3)
    (ax,) = drawn[0].axes
    assert whisker_ends(ax).min() == 0
    assert ax.get_ylabel() == "error (mm)"
    assert any("clipped at 0" in t for t in texts(drawn[0]))


def test_percentile_whiskers_are_the_per_unit_percentiles(tmp_path: Path, drawn: list) -> None:
    values = np.linspace(0.0, 1e-3, 101)
    figures.metrics_bar(
        {"position": [*values, None]}, tmp_path / "a.png", title="t", state_units=["m"]
    )
    (ax,) = drawn[0].axes
    np.testing.assert_allclose(sorted(set(whisker_ends(ax))), [0.05, 0.95])  # mm
    (tick,) = ax.get_xticklabels()
    assert tick.get_text() == "position\nn = 101 of 102"  # the None unit is counted, not drawn


def test_interval_arguments_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="interval must be one of"):
        figures.metrics_bar(stats(1e-3), tmp_path / "a.png", title="t", interval="iqr")
    with pytest.raises(ValueError, match="percentile interval needs per-unit values"):
        figures.metrics_bar(stats(1e-3), tmp_path / "a.png", title="t", interval="percentile")
    with pytest.raises(ValueError, match="key 'n'"):
        figures.metrics_bar(stats(1e-3), tmp_path / "a.png", title="t", interval="sem")
    assert not list(tmp_path.iterdir())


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


def test_radius_figures_from_per_unit_values(
    tmp_path: Path, drawn: list, rng: np.random.Generator
) -> None:
    radii = [0.001, 0.005, 0.01]
    per_radius = [{m: list(rng.exponential(r, 20)) for m in METRICS[1:]} for r in radii]
    figures.metrics_vs_radius(
        radii, per_radius, tmp_path / "d.png", title="t", state_units=("m",) * 3, policy="reach"
    )
    (ax,) = drawn[0].axes
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(METRICS[1:])
    assert whisker_ends(ax).min() >= 0
    assert ax.get_xlabel() == "retrieval radius (mm)" and "'reach'" in ax.get_title()
    cases = [rng.integers(0, 50, 10) for _ in radii]
    figures.failures_cases_vs_radius(
        radii, [3, 1, 0], None, None, tmp_path / "e.png", title="t", cases_values=cases
    )
    assert min(whisker_ends(drawn[1].axes[1])) >= 0
    with pytest.raises(ValueError, match="cases_values or cases_mean"):
        figures.failures_cases_vs_radius(
            radii, [3, 1, 0], None, None, tmp_path / "f.png", title="t"
        )


# --------------------------------------------------------------------------- trajectories
@pytest.mark.parametrize("d", [1, 3, 7])
@pytest.mark.parametrize("plot", [figures.trajectory_comparison, figures.deviation_plot])
def test_every_dimension_has_a_panel(
    tmp_path: Path, drawn: list, rng: np.random.Generator, d: int, plot: Callable
) -> None:
    sampled, approximated = walks(rng, 9, d), walks(rng, 2, d)
    check_png(plot(sampled, approximated, tmp_path / "f.png", title="t"))
    (fig,) = drawn
    panels = [ax for ax in fig.axes if not is_3d(ax)]
    assert len(panels) == d and not any(is_3d(ax) for ax in fig.axes)  # x0.. have no position
    names = [ax.get_ylabel().split()[0] for ax in panels]
    assert names == [f"x{k}" for k in range(d)]
    assert all("(" not in ax.get_ylabel() for ax in panels)  # no unit by default
    assert {ax.get_xlabel() for ax in panels} == {"step"}


def test_seven_named_dimensions_with_units(tmp_path: Path, drawn: list, rng) -> None:
    names = ["q0", "q1", "q2", "q3", "q4", "gripper", "load"]
    units = ["rad"] * 5 + ["m", None]
    figures.trajectory_comparison(
        walks(rng, 6, 7),
        walks(rng, 3, 7),
        tmp_path / "f.png",
        title="t",
        state_names=names,
        state_units=units,
        step_seconds=0.05,
    )
    (fig,) = drawn
    assert [ax.get_ylabel() for ax in fig.axes] == [
        *(f"q{k} (rad)" for k in range(5)),
        "gripper (mm)",
        "load",
    ]
    assert {ax.get_xlabel() for ax in fig.axes} == {"time (s)"}
    np.testing.assert_allclose(fig.axes[0].lines[0].get_xdata()[-1], 30 * 0.05)
    assert any("1 step = 0.05 s" in t for t in texts(fig))


def test_three_d_view_only_for_three_position_dimensions(tmp_path: Path, drawn: list, rng) -> None:
    s, a = walks(rng, 5, 3), walks(rng, 2, 3)
    figures.trajectory_comparison(s, a, tmp_path / "a.png", title="t", **NAO)
    figures.trajectory_comparison(  # named x, y, z but not in metres
        s, a, tmp_path / "b.png", title="t", state_names="xyz", state_units=["rad"] * 3
    )
    s7 = walks(rng, 5, 7)
    figures.trajectory_comparison(  # the caller says which three are positions
        s7, s7[:2], tmp_path / "c.png", title="t", position_dims=(4, 5, 6)
    )
    assert [sum(is_3d(ax) for ax in fig.axes) for fig in drawn] == [1, 0, 1]
    (ax3,) = [ax for ax in drawn[0].axes if is_3d(ax)]
    assert (ax3.get_xlabel(), ax3.get_ylabel(), ax3.get_zlabel()) == ("x (mm)", "y (mm)", "z (mm)")
    (ax3,) = [ax for ax in drawn[2].axes if is_3d(ax)]
    assert (ax3.get_xlabel(), ax3.get_ylabel(), ax3.get_zlabel()) == ("x4", "x5", "x6")
    with pytest.raises(ValueError, match="three distinct indices"):
        figures.trajectory_comparison(s, a, tmp_path / "d.png", title="t", position_dims=(0, 1, 1))


def test_three_d_labels_clear_their_ticks(
    tmp_path: Path, drawn: list, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figures.trajectory_comparison(
        walks(rng, 5, 3), walks(rng, 2, 3), tmp_path / "a.png", title="t", **NAO
    )
    (fig,) = drawn
    # mplot3d places tick labels while drawing: take every text's extent as it is drawn
    extents: dict[int, Any] = {}
    draw = matplotlib.text.Text.draw

    def record(self: matplotlib.text.Text, renderer: Any) -> None:
        draw(self, renderer)
        if self.get_visible() and self.get_text():
            extents[id(self)] = self.get_window_extent(renderer)

    monkeypatch.setattr(matplotlib.text.Text, "draw", record)
    canvas = FigureCanvasAgg(fig)  # the saved figure is closed: draw it again
    canvas.draw()
    renderer = canvas.get_renderer()
    (ax3,) = [ax for ax in fig.axes if is_3d(ax)]
    panels = [ax.get_tightbbox(renderer) for ax in fig.axes if ax is not ax3]
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        label = extents[id(axis.label)]
        ticks = [extents[id(t.label1)] for t in axis.majorTicks if id(t.label1) in extents]
        assert len(ticks) >= 2, axis.label.get_text()
        assert not any(label.overlaps(t) for t in ticks), axis.label.get_text()
        assert not any(label.overlaps(b) for b in panels)  # nor the first panel


def test_legend_counts_what_is_plotted(tmp_path: Path, drawn: list, rng) -> None:
    figures.trajectory_comparison(
        walks(rng, 6, 3),
        walks(rng, 2, 3),
        tmp_path / "a.png",
        title="Fig",
        policy="reach",
        n_units=3,
        **NAO,
    )
    shown = texts(drawn[0])
    assert "approximated (mean of 2; 2 of 3 units complete)" in shown
    assert "sampled (mean of 6)" in shown
    assert "Fig, policy 'reach'" in shown


def test_empty_approximation(tmp_path: Path, trajectories: tuple) -> None:
    sampled, _ = trajectories
    empty = np.empty((0, *sampled.shape[1:]))
    check_png(figures.trajectory_comparison(sampled, empty, tmp_path / "c.png", title="t"))
    check_png(figures.deviation_plot(sampled, np.empty(0), tmp_path / "d.png", title="t"))


def test_bands_compare_like_with_like(tmp_path: Path, drawn: list, rng) -> None:
    sampled, approximated = walks(rng, 40, 1), walks(rng, 4, 1)
    figures.trajectory_comparison(
        sampled, approximated, tmp_path / "a.png", title="t", band="minmax"
    )
    (fig,) = drawn
    caption = next(t for t in texts(fig) if t.startswith("lines:"))
    assert "min–max over 4 trajectories of each set (sampled: 4 of 40, evenly spaced)" in caption
    band = fig.axes[0].collections[0].get_paths()[0].vertices[:, 1]
    keep = np.linspace(0, 39, 4).round().astype(int)
    assert band.max() == pytest.approx(sampled[keep, :, 0].max())  # of the 4 kept, not all 40
    figures.trajectory_comparison(sampled, approximated, tmp_path / "b.png", title="t")
    assert any("5th–95th percentile per step" in t for t in texts(drawn[1]))
    with pytest.raises(ValueError, match="band must be one of"):
        figures.trajectory_comparison(
            sampled, approximated, tmp_path / "c.png", title="t", band="range"
        )


def test_names_must_match_the_dimensions(tmp_path: Path, trajectories: tuple) -> None:
    with pytest.raises(ValueError, match=r"state_names must have one entry per state dimension"):
        figures.trajectory_comparison(
            *trajectories, tmp_path / "a.png", title="t", state_names=["x", "y"]
        )


def test_shapes_must_agree(tmp_path: Path, trajectories: tuple) -> None:
    sampled, approximated = trajectories
    with pytest.raises(ValueError, match=r"approximated trajectories have shape \(21, 3\)"):
        figures.trajectory_comparison(sampled, approximated[:, :21], tmp_path / "a.png", title="t")
    with pytest.raises(ValueError, match="reference must have shape"):
        figures.deviation_plot(sampled[0], approximated, tmp_path / "b.png", title="t")


def test_deviation_plot_in_cm(tmp_path: Path, trajectories: tuple) -> None:
    sampled, approximated = trajectories
    check_png(figures.deviation_plot(sampled, approximated, tmp_path / "f.png", title="t"))


def test_axes_carry_units(tmp_path: Path, trajectories: tuple, drawn: list) -> None:
    figures.metrics_bar(stats(1e-3), tmp_path / "a.png", title="t", state_units=NAO["state_units"])
    figures.deviation_plot(*trajectories, tmp_path / "f.png", title="t", **NAO)
    figures.trajectory_comparison(*trajectories, tmp_path / "b.png", title="t", **NAO)
    found = {label for fig in drawn for label in labels(fig)}
    assert "error (mm)" in found
    assert {"x deviation (cm)", "y deviation (cm)", "z deviation (cm)"} <= found
    assert {"x (mm)", "y (mm)", "z (mm)"} <= found


# --------------------------------------------------------------------------- files
def test_svg_and_pdf_beside_the_png(tmp_path: Path, trajectories: tuple) -> None:
    path = figures.trajectory_comparison(
        *trajectories, tmp_path / "b.png", title="t", formats=("png", "svg", "pdf")
    )
    assert path == tmp_path / "b.png"
    check_png(path)
    svg = (tmp_path / "b.svg").read_bytes()
    assert svg.startswith(b"<?xml") and b"<svg" in svg
    assert (tmp_path / "b.pdf").read_bytes().startswith(b"%PDF")
    only = figures.metrics_bar(stats(1e-3), tmp_path / "a.png", title="t", formats=("svg",))
    assert only == tmp_path / "a.svg" and not (tmp_path / "a.png").exists()


def test_vector_files_are_reproducible(tmp_path: Path, trajectories: tuple) -> None:
    for name in ("one", "two"):
        figures.deviation_plot(
            *trajectories, tmp_path / name / "f.png", title="t", formats=("svg", "pdf")
        )
    for suffix in ("svg", "pdf"):
        assert (tmp_path / "one" / f"f.{suffix}").read_bytes() == (
            tmp_path / "two" / f"f.{suffix}"
        ).read_bytes()


def test_unknown_format_is_refused_before_writing(tmp_path: Path, trajectories: tuple) -> None:
    with pytest.raises(ValueError, match="formats entry must be one of"):
        figures.deviation_plot(*trajectories, tmp_path / "f.png", title="t", formats=("jpg",))
    assert not list(tmp_path.iterdir())
