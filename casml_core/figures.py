"""The paper's figures as PNG files (matplotlib, Agg backend, imported lazily).

Each function takes plain arrays (metres) and writes one PNG; the runner
gathers the arrays from the finished units.  Lengths are drawn in
millimetres, except Figure 6, which the paper draws in centimetres.

======  ==========================================  ============================
figure  function                                    content
======  ==========================================  ============================
4(a)    :func:`metrics_bar`                         the four metrics, mean ± std
4(b)    :func:`trajectory_comparison`               sampled vs approximated path
5(a)    :func:`metrics_vs_radius`                   the four metrics vs radius
5(b)    :func:`failures_cases_vs_radius`            failures and cases vs radius
6       :func:`deviation_plot`                      x/y/z deviation of a policy
7       :func:`metrics_bar`                         the metrics of generalization
======  ==========================================  ============================
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.metrics import METRICS

__all__ = [
    "deviation_plot",
    "failures_cases_vs_radius",
    "metrics_bar",
    "metrics_vs_radius",
    "trajectory_comparison",
]

MM = 1e3
CM = 1e2
AXES = ("x", "y", "z")
_COLORS = {"sampled": "#1f77b4", "approximated": "#d62728", "cases": "#2ca02c"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    import io

    from casml.storage import atomic_write_bytes

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def metrics_bar(stats: Mapping[str, Mapping[str, float | None]], path: Path, *, title: str) -> Path:
    """Bar chart of the four metrics, mean ± standard deviation (Figures 4(a), 7).

    Parameters
    ----------
    stats : mapping
        ``{metric: {"mean": m, "std": s}}`` in metres; a None mean is drawn
        as a missing bar.
    path : pathlib.Path
        The PNG to write; written atomically, so a crash never leaves half a file.
    title : str
        The figure's title.

    Returns
    -------
    pathlib.Path
        ``path``, once written.
    """
    plt = _pyplot()
    names = [m for m in METRICS if m in stats]
    means = np.array([np.nan if stats[m]["mean"] is None else stats[m]["mean"] for m in names])
    stds = np.array([np.nan if stats[m]["std"] is None else stats[m]["std"] for m in names])
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.bar(names, means * MM, yerr=stds * MM, capsize=5, color="#7f7f7f", edgecolor="black")
    for i, m in enumerate(means):
        if np.isfinite(m):
            ax.annotate(
                f"{m * MM:.3f}", (i, m * MM), textcoords="offset points", xytext=(8, 3), fontsize=8
            )
    ax.set_ylabel("error (mm)")
    ax.set_xlabel("metric")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def trajectory_comparison(
    sampled: ArrayLike, approximated: ArrayLike, path: Path, *, title: str
) -> Path:
    """Sampled vs approximated trajectory: 3-D path and x/y/z over steps (Figure 4(b)).

    Parameters
    ----------
    sampled : array-like of shape (n_sampled, n_steps + 1, state_dim)
        The simulator's trajectories (all instances), m.
    approximated : array-like of shape (n_approximated, n_steps + 1, state_dim)
        The complete approximated trajectories, one per model instance, m.
    path : pathlib.Path
        The PNG to write; written atomically, so a crash never leaves half a file.
    title : str
        The figure's title.

    Returns
    -------
    pathlib.Path
        Means are solid lines; the shaded bands span the per-step min–max.
    """
    plt = _pyplot()
    s = np.asarray(sampled, dtype=float) * MM
    a = np.asarray(approximated, dtype=float) * MM
    fig = plt.figure(figsize=(15, 4.2))
    grid = fig.add_gridspec(1, 4, width_ratios=(1.25, 1, 1, 1), wspace=0.5)
    ax3 = fig.add_subplot(grid[0], projection="3d")
    steps = np.arange(s.shape[1])
    for arr, label in ((s, "sampled"), (a, "approximated")):
        if len(arr):
            mean = arr.mean(axis=0)
            ax3.plot(*mean.T, color=_COLORS[label], label=f"{label} (mean of {len(arr)})")
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)", labelpad=-2)
    ax3.tick_params(labelsize=7)
    ax3.legend(fontsize=7, loc="upper left")
    for k, axis in enumerate(AXES):
        ax = fig.add_subplot(grid[k + 1])
        for arr, label in ((s, "sampled"), (a, "approximated")):
            if not len(arr):
                continue
            ax.fill_between(
                steps,
                arr[:, :, k].min(axis=0),
                arr[:, :, k].max(axis=0),
                color=_COLORS[label],
                alpha=0.2,
                linewidth=0,
            )
            ax.plot(steps, arr[:, :, k].mean(axis=0), color=_COLORS[label], label=label)
        ax.set_xlabel("step")
        ax.set_ylabel(f"{axis} (mm)")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def metrics_vs_radius(
    radii: Sequence[float],
    stats: Sequence[Mapping[str, Mapping[str, float | None]]],
    path: Path,
    *,
    title: str,
) -> Path:
    """The four metrics (mean ± std) as functions of the retrieval radius (Figure 5(a)).

    Parameters
    ----------
    radii : sequence of float
        Radii, m.
    stats : sequence of mapping
        Per radius, ``{metric: {"mean": m, "std": s}}`` in metres.
    path : pathlib.Path
        The PNG to write; written atomically, so a crash never leaves half a file.
    title : str
        The figure's title.

    Returns
    -------
    pathlib.Path
        ``path``, once written.
    """
    plt = _pyplot()
    r = np.asarray(radii, dtype=float) * MM
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in METRICS:
        mean = np.array([np.nan if g[name]["mean"] is None else g[name]["mean"] for g in stats])
        std = np.array([np.nan if g[name]["std"] is None else g[name]["std"] for g in stats])
        ax.errorbar(r, mean * MM, yerr=std * MM, marker="o", capsize=3, label=name)
    ax.set_xlabel("retrieval radius (mm)")
    ax.set_ylabel("error (mm)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def failures_cases_vs_radius(
    radii: Sequence[float],
    failures: Sequence[float],
    cases_mean: Sequence[float],
    cases_std: Sequence[float],
    path: Path,
    *,
    title: str,
) -> Path:
    """Approximation failures and retained cases as functions of the radius (Figure 5(b)).

    Parameters
    ----------
    radii : sequence of float
        Radii, m.
    failures : sequence of float
        Total number of incomplete approximation attempts at each radius.
    cases_mean, cases_std : sequence of float
        Mean and standard deviation over model instances of the number of
        cases retained.
    path : pathlib.Path
        The PNG to write; written atomically, so a crash never leaves half a file.
    title : str
        The figure's title.

    Returns
    -------
    pathlib.Path
        ``path``, once written.
    """
    plt = _pyplot()
    r = np.asarray(radii, dtype=float) * MM
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(r, failures, marker="s", color=_COLORS["approximated"], label="approximation failures")
    ax.set_xlabel("retrieval radius (mm)")
    ax.set_ylabel("approximation failures (attempts, all instances)", color=_COLORS["approximated"])
    ax.grid(alpha=0.3)
    twin = ax.twinx()
    twin.errorbar(
        r,
        cases_mean,
        yerr=cases_std,
        marker="o",
        capsize=3,
        color=_COLORS["cases"],
        label="cases retained",
    )
    twin.set_ylabel("cases retained (per model)", color=_COLORS["cases"])
    lines = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def deviation_plot(
    reference: ArrayLike, approximated: ArrayLike, path: Path, *, title: str
) -> Path:
    """Deviation from the start position along x, y and z over the steps, in cm (Figure 6).

    Parameters
    ----------
    reference : array-like of shape (n_reference, n_steps + 1, state_dim)
        Simulator samples of the policy, m.
    approximated : array-like of shape (n_approximated, n_steps + 1, state_dim)
        Complete approximated trajectories, m.
    path : pathlib.Path
        The PNG to write; written atomically, so a crash never leaves half a file.
    title : str
        The figure's title.

    Returns
    -------
    pathlib.Path
        Solid lines are means over the trajectories, shaded bands the
        per-step min–max; each trajectory's deviation is taken from its own
        first state.
    """
    plt = _pyplot()
    ref = np.asarray(reference, dtype=float)
    app = np.asarray(approximated, dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharex=True)
    steps = np.arange(ref.shape[1])
    for arr, label in ((ref, "sampled"), (app, "approximated")):
        if not len(arr):
            continue
        dev: NDArray = (arr - arr[:, :1]) * CM
        for k, ax in enumerate(axes):
            ax.fill_between(
                steps,
                dev[:, :, k].min(axis=0),
                dev[:, :, k].max(axis=0),
                color=_COLORS[label],
                alpha=0.2,
                linewidth=0,
            )
            ax.plot(
                steps,
                dev[:, :, k].mean(axis=0),
                color=_COLORS[label],
                label=f"{label} (mean of {len(arr)})",
            )
    for k, ax in enumerate(axes):
        ax.set_xlabel("step")
        ax.set_ylabel(f"{AXES[k]} deviation (cm)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
