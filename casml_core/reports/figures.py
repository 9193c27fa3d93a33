"""A run's figures as PNG files, or SVG and PDF on request (matplotlib, Agg, imported lazily).

Each function takes plain arrays in state units and writes one figure; the
runner gathers the arrays from the finished units.  Nothing here assumes a
3-D state: the dimensions are named by ``state_names`` (default ``x0`` ..
``x{d-1}``) and measured in ``state_units`` (default: none), and every
dimension gets its own panel.  A dimension in metres is drawn in millimetres
(Figure 6: centimetres, as in the paper); any other unit is drawn as given.

======  ==========================================  ===================================
figure  function                                    content
======  ==========================================  ===================================
4(a)    :func:`metrics_bar`                         the metrics: mean and an interval
4(b)    :func:`trajectory_comparison`               sampled vs approximated, per dimension
5(a)    :func:`metrics_vs_radius`                   the metrics vs the retrieval radius
5(b)    :func:`failures_cases_vs_radius`            failures and cases vs radius
6       :func:`deviation_plot`                      deviation from the start, per dimension
7       :func:`metrics_bar`                         the metrics of generalization
======  ==========================================  ===================================

Conventions shared by every function:

* **Intervals** (``interval``): every metric is a distance, so no interval
  goes below zero.  ``"percentile"`` (the default when per-unit values are
  given) spans the 5th to the 95th percentile of the per-unit values;
  ``"sem"`` is the mean ± the standard error of the mean; ``"std"`` (the only
  choice for a ``{"mean", "std"}`` summary) the mean ± the standard deviation,
  clipped at zero.  The figure says which one it draws.
* **Bands** (``band``): the shaded band of a trajectory figure is either the
  5th–95th percentile per step (``"percentile"``, default), which does not
  widen with the number of trajectories, or the per-step min–max over an
  *equal* number of trajectories of each set (``"minmax"``: the larger set is
  thinned to the smaller one's size, evenly over its order).  The caption
  says which.
* **3-D view**: only where three dimensions are positions, that is a
  ``position_dims`` triple given by the caller, or dimensions named ``x``,
  ``y`` and ``z``, all three in metres (:func:`casml.utils.spaces.spatial_dims`).
* **Time**: with ``step_seconds`` the step axis is in seconds (the Nao arm:
  0.02 s per step); without, in steps.
* **Files**: ``formats=("png",)`` lists what to write, each beside ``path``
  with its own suffix (``("png", "svg")`` writes ``a.png`` and ``a.svg``);
  every file is written atomically.  The return value is the file of the
  first format.
* **Titles**: ``policy`` adds the policy's name; ``n_units`` (the units the
  figure's approximated trajectories could have come from) turns the count
  of approximated trajectories into "k of n units complete".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.metrics.paper import METRICS
from casml.utils.spaces import spatial_dims

__all__ = [
    "BANDS",
    "FORMATS",
    "INTERVALS",
    "deviation_plot",
    "failures_cases_vs_radius",
    "metrics_bar",
    "metrics_vs_radius",
    "trajectory_comparison",
]

INTERVALS = ("percentile", "sem", "std")
"""What a whisker spans: 5th–95th percentile, mean ± SEM, mean ± std (clipped at 0)."""

BANDS = ("percentile", "minmax")
"""What a trajectory band spans: 5th–95th percentile per step, or min–max of equal numbers."""

FORMATS = ("png", "svg", "pdf")
"""The file formats a figure can be saved in."""

PERCENTILES = (5.0, 95.0)
_DISPLAY = {"m": ("mm", 1e3)}  # lengths are drawn in millimetres ...
_DEVIATION = {"m": ("cm", 1e2)}  # ... except Figure 6's deviations, in centimetres
_COLORS = {
    "sampled": "#1f77b4",
    "approximated": "#d62728",
    "cases": "#2ca02c",
    "bar": "#7f7f7f",
}
_INTERVAL_TEXT = {
    "percentile": "5th–95th percentile of the per-unit values",
    "sem": "mean ± standard error of the mean",
    "std": "mean ± standard deviation, clipped at 0",
}


# --------------------------------------------------------------------------- helpers
def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _choice(value: str, allowed: Sequence[str], name: str) -> str:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def _formats(formats: Sequence[str]) -> tuple[str, ...]:
    if isinstance(formats, str):
        formats = (formats,)
    out = tuple(dict.fromkeys(str(f).lower().lstrip(".") for f in formats))
    if not out:
        raise ValueError("formats must name at least one of 'png', 'svg', 'pdf'")
    for fmt in out:
        _choice(fmt, FORMATS, "formats entry")
    return out


def _save(fig: Any, path: Path, formats: Sequence[str] = ("png",)) -> Path:
    """Write ``fig`` once per format beside ``path``; return the first file.

    SVG and PDF files carry no date, and SVG ids a fixed salt, so one run
    writes byte-identical files twice.
    """
    import io

    import matplotlib

    from casml.utils.files import atomic_write_bytes

    path = Path(path)
    written: list[tuple[Path, bytes]] = []
    metadata = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}
    with matplotlib.rc_context({"svg.hashsalt": "casml"}):
        for fmt in _formats(formats):
            target = path if path.suffix.lower() == f".{fmt}" else path.with_suffix(f".{fmt}")
            buffer = io.BytesIO()
            fig.savefig(
                buffer, format=fmt, dpi=120, bbox_inches="tight", metadata=metadata.get(fmt)
            )
            written.append((target, buffer.getvalue()))
    _pyplot().close(fig)
    for target, data in written:
        atomic_write_bytes(target, data)
    return written[0][0]


def _with_policy(title: str, policy: str | None) -> str:
    return title if policy is None else f"{title}, policy {policy!r}"


def _names_units(
    d: int, state_names: Sequence[str] | None, state_units: Sequence[str | None] | None
) -> tuple[list[str], list[str | None]]:
    names = [f"x{k}" for k in range(d)] if state_names is None else [str(n) for n in state_names]
    units: list[str | None] = (
        [None] * d if state_units is None else [u or None for u in state_units]
    )
    for what, values in (("state_names", names), ("state_units", units)):
        if len(values) != d:
            raise ValueError(
                f"{what} must have one entry per state dimension ({d}), got {len(values)}"
            )
    return names, units


def _display(unit: str | None, table: Mapping[str, tuple[str, float]]) -> tuple[str | None, float]:
    if unit is None:
        return None, 1.0
    return table.get(unit, (unit, 1.0))


def _label(name: str, unit: str | None) -> str:
    return name if unit is None else f"{name} ({unit})"


def _common_unit(state_units: Sequence[str | None] | None) -> tuple[str, float]:
    """The unit of a distance over all state dimensions, as drawn, and its factor."""
    units = set(state_units or [None])
    if len(units) == 1 and None not in units:
        unit, factor = _display(units.pop(), _DISPLAY)
        return str(unit), factor
    if len(units) > 1:
        return "norm over mixed units", 1.0
    return "state units", 1.0


def _trajectories(
    value: ArrayLike, name: str, like: NDArray | None = None, like_name: str = "sampled"
) -> NDArray:
    array = np.asarray(value, dtype=float)
    if array.size == 0 and like is not None:
        return np.empty((0, *like.shape[1:]))
    if array.ndim != 3:
        raise ValueError(
            f"{name} must have shape (n_trajectories, n_steps + 1, state_dim), got {array.shape}"
        )
    if like is not None and array.shape[1:] != like.shape[1:]:
        raise ValueError(
            f"{name} trajectories have shape {array.shape[1:]} (n_steps + 1, state_dim), "
            f"the {like_name} ones {like.shape[1:]}"
        )
    return array


@dataclass(frozen=True)
class _Set:
    """One set of trajectories as drawn: its label, all of it, and the part its band spans."""

    label: str
    states: NDArray
    band: NDArray


def _bands(sets: list[tuple[str, NDArray]], band: str) -> tuple[list[_Set], str]:
    """The trajectories each band spans, and the caption that says so."""
    if band == "percentile":
        caption = "bands: 5th–95th percentile per step"
        return [_Set(label, s, s) for label, s in sets], caption
    sizes = [len(s) for _, s in sets if len(s)]
    m = min(sizes) if sizes else 0
    out, thinned = [], []
    for label, s in sets:
        if len(s) > m:
            keep = np.unique(np.linspace(0, len(s) - 1, m).round().astype(int))
            out.append(_Set(label, s, s[keep]))
            thinned.append(f"{label}: {m} of {len(s)}, evenly spaced")
        else:
            out.append(_Set(label, s, s))
    caption = f"bands: per-step min–max over {m} trajectories of each set"
    if thinned:
        caption += f" ({'; '.join(thinned)})"
    return out, caption


def _set_label(s: _Set, n_units: int | None) -> str:
    text = f"{s.label} (mean of {len(s.states)}"
    if s.label == "approximated" and n_units is not None:
        text += f"; {len(s.states)} of {n_units} units complete"
    return text + ")"


def _band_limits(arr: NDArray, band: str) -> tuple[NDArray, NDArray]:
    if band == "percentile":
        lo, hi = np.percentile(arr, PERCENTILES, axis=0)
        return lo, hi
    return arr.min(axis=0), arr.max(axis=0)


def _time(n: int, step_seconds: float | None) -> tuple[NDArray, str]:
    steps = np.arange(n, dtype=float)
    if step_seconds is None:
        return steps, "step"
    if not step_seconds > 0:
        raise ValueError(f"step_seconds must be positive, got {step_seconds!r}")
    return steps * step_seconds, "time (s)"


def _panel_grid(plt: Any, d: int, with_3d: bool) -> tuple[Any, list[Any], Any]:
    """A figure with one panel per dimension, and a 3-D view at the left if asked.

    The panels go four to a row.  A narrow empty column keeps the 3-D view's
    labels, which matplotlib draws outside its axes, off the first panel.
    """
    ncols = min(d, 4)
    nrows = math.ceil(d / ncols)
    extra = 2 if with_3d else 0
    height = 3.0 * nrows + 1.0
    fig = plt.figure(figsize=(3.6 * ncols + 4.6 * (extra > 0), height))
    ratios = (1.45, 0.12)[:extra] + (1.0,) * ncols
    grid = fig.add_gridspec(
        nrows,
        ncols + extra,
        width_ratios=ratios,
        wspace=0.45,
        hspace=0.55,
        top=1 - 0.85 / height,
        bottom=0.55 / height,
    )
    ax3 = fig.add_subplot(grid[:, 0], projection="3d") if with_3d else None
    panels: list[Any] = []
    for k in range(d):
        row, col = divmod(k, ncols)
        share = panels[0] if panels else None
        panels.append(fig.add_subplot(grid[row, col + extra], sharex=share))
    return fig, panels, ax3


def _finish(fig: Any, panels: list[Any], title: str, caption: str) -> None:
    """Title, one legend for every panel under it, and the caption below the panels."""
    handles, labels = panels[0].get_legend_handles_labels()
    height = fig.get_figheight()
    fig.suptitle(title, y=1 - 0.08 / height, va="top")
    if handles:
        fig.legend(
            handles,
            labels,
            loc="upper center",
            bbox_to_anchor=(0.5, 1 - 0.4 / height),
            ncol=len(handles),
            fontsize=8,
            frameon=False,
        )
    # below the panels: bbox_inches="tight" grows the saved figure to include it
    fig.text(0.5, 0.0, caption, ha="center", va="top", fontsize=8)


def _caption_below(ax: Any, text: str) -> None:
    """A caption under the x label of ``ax``, placed when drawn, so it never covers the label."""
    ax.annotate(
        text,
        xy=(0.5, 0.0),
        xycoords=ax.xaxis.label,
        xytext=(0, -6),
        textcoords="offset points",
        ha="center",
        va="top",
        fontsize=8,
        annotation_clip=False,
    )


def _draw_3d(
    ax3: Any, sets: list[_Set], dims: tuple[int, int, int], names: list[str], units: list
) -> None:
    from matplotlib.ticker import MaxNLocator

    for s in sets:
        if len(s.states):
            factors = np.array([_display(units[k], _DISPLAY)[1] for k in dims])
            mean = s.states.mean(axis=0)[:, dims] * factors
            ax3.plot(*mean.T, color=_COLORS[s.label])
    axes = (ax3.xaxis, ax3.yaxis, ax3.zaxis)
    setters = (ax3.set_xlabel, ax3.set_ylabel, ax3.set_zlabel)
    for axis, setter, k in zip(axes, setters, dims, strict=True):
        # few ticks, small, and the label well clear of them
        axis.set_major_locator(MaxNLocator(4))
        setter(_label(names[k], _display(units[k], _DISPLAY)[0]), labelpad=12, fontsize=9)
    ax3.tick_params(labelsize=7, pad=2)
    ax3.set_box_aspect(None, zoom=0.92)


# --------------------------------------------------------------------------- metrics
@dataclass(frozen=True)
class _Interval:
    """A metric as one bar: the mean, the interval's ends, how many values it has."""

    mean: float
    lo: float
    hi: float
    n: int | None
    total: int | None


def _interval(entry: Any, interval: str | None, metric: str) -> tuple[_Interval, str]:
    """Summarise one metric (a summary mapping or per-unit values) as a mean and an interval."""
    if isinstance(entry, Mapping):
        mean, std, n = entry.get("mean"), entry.get("std"), entry.get("n")
        kind = interval or "std"
        if kind == "percentile":
            raise ValueError(
                f"{metric}: a 5th–95th percentile interval needs per-unit values, "
                'got a summary {"mean", "std"}'
            )
        if mean is None or not np.isfinite(mean):
            return _Interval(math.nan, math.nan, math.nan, n, None), kind
        std = 0.0 if std is None else float(std)
        if kind == "sem":
            if not n:
                raise ValueError(f"{metric}: interval 'sem' needs the number of units, key 'n'")
            half = std / math.sqrt(n)
        else:
            half = std
        return _Interval(float(mean), max(mean - half, 0.0), mean + half, n, None), kind
    values = np.array([math.nan if v is None else v for v in np.ravel(entry)], dtype=float)
    finite = values[np.isfinite(values)]
    kind = interval or "percentile"
    n, total = len(finite), len(values)
    if not n:
        return _Interval(math.nan, math.nan, math.nan, 0, total), kind
    mean = float(finite.mean())
    if kind == "percentile":
        lo, hi = (float(v) for v in np.percentile(finite, PERCENTILES))
    else:
        if kind == "std":
            half = float(finite.std())  # ddof 0, as the run's summaries
        else:
            half = float(finite.std(ddof=1) / math.sqrt(n)) if n > 1 else 0.0
        lo, hi = mean - half, mean + half
    return _Interval(mean, max(lo, 0.0), max(hi, 0.0), n, total), kind


def _metric_names(stats: Mapping[str, Any]) -> list[str]:
    """The metrics present: the paper's four in their order, then any others."""
    return [m for m in METRICS if m in stats] + [m for m in stats if m not in METRICS]


def _whiskers(ax: Any, x: NDArray, lo: NDArray, hi: NDArray, color: str, cap: float) -> None:
    ok = np.isfinite(lo) & np.isfinite(hi)
    ax.vlines(x[ok], lo[ok], hi[ok], color=color, linewidth=1.2)
    for end in (lo, hi):
        ax.hlines(end[ok], x[ok] - cap, x[ok] + cap, color=color, linewidth=1.2)


def _count(item: _Interval) -> str:
    if item.n is None:
        return ""
    if item.total is not None and item.total != item.n:
        return f"n = {item.n} of {item.total}"
    return f"n = {item.n}"


def metrics_bar(
    stats: Mapping[str, Mapping[str, float | None] | ArrayLike],
    path: Path,
    *,
    title: str,
    interval: str | None = None,
    state_units: Sequence[str | None] | None = None,
    policy: str | None = None,
    formats: Sequence[str] = ("png",),
) -> Path:
    """Bar chart of the metrics present, each a mean with an interval (Figures 4(a), 7).

    Parameters
    ----------
    stats : mapping
        Per metric, either its per-unit values (a sequence; None or NaN for a
        unit without one, e.g. an incomplete unit) or a summary ``{"mean": m,
        "std": s}`` (optionally ``"n"``, the number of units, for
        ``interval="sem"``), in state units.  Only the metrics present are
        drawn (``action`` is absent for robots whose actions are not state
        displacements); a None mean is drawn as "n/a".
    path : pathlib.Path
        The file to write (see ``formats``); written atomically.
    title : str
        The figure's title.
    interval : {"percentile", "sem", "std"}, optional
        What a whisker spans (see the module's docstring); default
        ``"percentile"`` for per-unit values, ``"std"`` for a summary.
        Never below zero.
    state_units : sequence of str or None, optional
        The state dimensions' units; when they are all one unit the metrics
        are in it (metres are drawn in millimetres), else in "state units".
    policy : str, optional
        The policy's name, added to the title.
    formats : sequence of {"png", "svg", "pdf"}, default=("png",)
        The formats to write, each beside ``path`` with its own suffix.

    Returns
    -------
    pathlib.Path
        The file of the first format, once every file is written.

    Raises
    ------
    ValueError
        For an unknown interval or format, a percentile interval of a summary,
        or ``"sem"`` of a summary without ``"n"``.
    """
    formats = _formats(formats)
    if interval is not None:
        _choice(interval, INTERVALS, "interval")
    plt = _pyplot()
    names = _metric_names(stats)
    items: list[_Interval] = []
    kinds: set[str] = set()
    for name in names:
        item, kind = _interval(stats[name], interval, name)
        items.append(item)
        kinds.add(kind)
    unit, factor = _common_unit(state_units)
    means = np.array([i.mean for i in items]) * factor
    lo = np.array([i.lo for i in items]) * factor
    hi = np.array([i.hi for i in items]) * factor
    x = np.arange(len(names), dtype=float)
    fig, ax = plt.subplots(figsize=(1.4 * max(len(names), 2) + 2.0, 4))
    ax.bar(x, np.nan_to_num(means), color=_COLORS["bar"], edgecolor="black", width=0.7)
    _whiskers(ax, x, lo, hi, "black", 0.12)
    for k, m in enumerate(means):
        text, at = ("n/a", 0.0) if not np.isfinite(m) else (f"{m:.3g}", m)
        ax.annotate(text, (k, at), textcoords="offset points", xytext=(14, 3), fontsize=8)
    ax.set_xticks(x, [f"{n}\n{_count(i)}".rstrip() for n, i in zip(names, items, strict=True)])
    ax.set_ylim(bottom=0)
    ax.set_ylabel(f"error ({unit})")
    ax.set_xlabel("metric")
    ax.set_title(_with_policy(title, policy))
    ax.grid(axis="y", alpha=0.3)
    what = "; ".join(_INTERVAL_TEXT[k] for k in INTERVALS if k in kinds)
    _caption_below(ax, f"bar: mean over the units with a value (n); whisker: {what}")
    return _save(fig, path, formats)


def metrics_vs_radius(
    radii: Sequence[float],
    stats: Sequence[Mapping[str, Mapping[str, float | None] | ArrayLike]],
    path: Path,
    *,
    title: str,
    interval: str | None = None,
    state_units: Sequence[str | None] | None = None,
    policy: str | None = None,
    formats: Sequence[str] = ("png",),
) -> Path:
    """The metrics present (mean and interval) as functions of the retrieval radius (Figure 5(a)).

    Parameters
    ----------
    radii : sequence of float
        Radii, in state units.
    stats : sequence of mapping
        Per radius, per metric, per-unit values or a ``{"mean", "std"}``
        summary, as :func:`metrics_bar` takes them.  The metrics drawn are
        those of the first radius.
    path : pathlib.Path
        The file to write (see ``formats``); written atomically.
    title : str
        The figure's title.
    interval : {"percentile", "sem", "std"}, optional
        What an error bar spans, as in :func:`metrics_bar`; never below zero.
    state_units : sequence of str or None, optional
        The state dimensions' units, for the radius and the metrics (metres
        are drawn in millimetres).
    policy : str, optional
        The policy's name, added to the title.
    formats : sequence of {"png", "svg", "pdf"}, default=("png",)
        The formats to write, each beside ``path`` with its own suffix.

    Returns
    -------
    pathlib.Path
        The file of the first format, once every file is written.
    """
    formats = _formats(formats)
    if interval is not None:
        _choice(interval, INTERVALS, "interval")
    plt = _pyplot()
    unit, factor = _common_unit(state_units)
    r = np.asarray(radii, dtype=float) * factor
    names = _metric_names(stats[0]) if len(stats) else []
    fig, ax = plt.subplots(figsize=(6.5, 4))
    kinds: set[str] = set()
    counts: set[str] = set()
    spread = 0.012 * (np.ptp(r) if len(r) > 1 else 1.0)  # bars side by side, not on top
    for j, name in enumerate(names):
        pairs = [_interval(g.get(name, {"mean": None}), interval, name) for g in stats]
        kinds.update(kind for _, kind in pairs)
        counts.update(_count(p) for p, _ in pairs)
        mean = np.array([p.mean for p, _ in pairs]) * factor
        lo = np.array([p.lo for p, _ in pairs]) * factor
        hi = np.array([p.hi for p, _ in pairs]) * factor
        (line,) = ax.plot(r, mean, marker="o", label=name)  # markers on the true radii
        x = r + (j - (len(names) - 1) / 2) * spread
        _whiskers(ax, x, lo, hi, line.get_color(), spread * 0.4)
    radius_unit = "state units" if unit.startswith("norm") else unit
    ax.set_xlabel(f"retrieval radius ({radius_unit})")
    ax.set_ylabel(f"error ({unit})")
    ax.set_ylim(bottom=0)
    ax.set_title(_with_policy(title, policy))
    ax.grid(alpha=0.3)
    if names:
        ax.legend()
    what = "; ".join(_INTERVAL_TEXT[k] for k in INTERVALS if k in kinds)
    counts.discard("")
    n = f" ({', '.join(sorted(counts))} per radius)" if counts else ""
    _caption_below(ax, f"marker: mean over the units{n}, at its radius; bar: {what}, set beside it")
    return _save(fig, path, formats)


def failures_cases_vs_radius(
    radii: Sequence[float],
    failures: Sequence[float],
    cases_mean: Sequence[float] | None,
    cases_std: Sequence[float] | None,
    path: Path,
    *,
    title: str,
    cases_values: Sequence[ArrayLike] | None = None,
    state_units: Sequence[str | None] | None = None,
    policy: str | None = None,
    formats: Sequence[str] = ("png",),
) -> Path:
    """Approximation failures and retained cases as functions of the radius (Figure 5(b)).

    Parameters
    ----------
    radii : sequence of float
        Radii, in state units.
    failures : sequence of float
        Total number of incomplete approximation attempts at each radius.
    cases_mean, cases_std : sequence of float or None
        Mean and standard deviation over model instances of the number of
        cases retained, drawn as mean ± std clipped at zero; None when
        ``cases_values`` is given.
    path : pathlib.Path
        The file to write (see ``formats``); written atomically.
    title : str
        The figure's title.
    cases_values : sequence of array-like, optional
        Per radius, the number of cases of each model instance; then the
        error bars span their 5th–95th percentile and the markers are means.
    state_units : sequence of str or None, optional
        The state dimensions' units, for the radius (metres are drawn in
        millimetres).
    policy : str, optional
        The policy's name, added to the title.
    formats : sequence of {"png", "svg", "pdf"}, default=("png",)
        The formats to write, each beside ``path`` with its own suffix.

    Returns
    -------
    pathlib.Path
        The file of the first format, once every file is written.

    Raises
    ------
    ValueError
        If neither ``cases_values`` nor both of ``cases_mean`` and
        ``cases_std`` are given.
    """
    formats = _formats(formats)
    if cases_values is not None:
        pairs = [_interval(v, "percentile", "cases")[0] for v in cases_values]
        what = _INTERVAL_TEXT["percentile"]
    elif cases_mean is not None and cases_std is not None:
        pairs = [
            _interval({"mean": m, "std": s}, "std", "cases")[0]
            for m, s in zip(cases_mean, cases_std, strict=True)
        ]
        what = _INTERVAL_TEXT["std"]
    else:
        raise ValueError("failures_cases_vs_radius needs cases_values or cases_mean and cases_std")
    plt = _pyplot()
    unit, factor = _common_unit(state_units)
    r = np.asarray(radii, dtype=float) * factor
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(r, failures, marker="s", color=_COLORS["approximated"], label="approximation failures")
    radius_unit = "state units" if unit.startswith("norm") else unit
    ax.set_xlabel(f"retrieval radius ({radius_unit})")
    ax.set_ylabel("approximation failures (attempts, all instances)", color=_COLORS["approximated"])
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    twin = ax.twinx()
    mean = np.array([p.mean for p in pairs])
    twin.plot(r, mean, marker="o", color=_COLORS["cases"], label="cases retained")
    cap = 0.015 * (np.ptp(r) if len(r) > 1 else 1.0)
    lo = np.array([p.lo for p in pairs])
    hi = np.array([p.hi for p in pairs])
    _whiskers(twin, r, lo, hi, _COLORS["cases"], cap)
    twin.set_ylim(bottom=0)
    twin.set_ylabel("cases retained (per model)", color=_COLORS["cases"])
    lines = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize=8)
    ax.set_title(_with_policy(title, policy))
    counts = sorted({_count(p) for p in pairs} - {""})
    n = f" ({', '.join(counts)} instances per radius)" if counts else ""
    _caption_below(ax, f"failures: total over the instances{n}; cases: mean, bar: {what}")
    return _save(fig, path, formats)


# --------------------------------------------------------------------------- trajectories
def trajectory_comparison(
    sampled: ArrayLike,
    approximated: ArrayLike,
    path: Path,
    *,
    title: str,
    state_names: Sequence[str] | None = None,
    state_units: Sequence[str | None] | None = None,
    position_dims: Sequence[int] | None = None,
    step_seconds: float | None = None,
    band: str = "percentile",
    policy: str | None = None,
    n_units: int | None = None,
    formats: Sequence[str] = ("png",),
) -> Path:
    """Sampled vs approximated trajectories: every dimension over the steps (Figure 4(b)).

    One panel per state dimension (four to a row), with a 3-D view of the
    mean paths at the left when three dimensions are positions.

    Parameters
    ----------
    sampled : array-like of shape (n_sampled, n_steps + 1, state_dim)
        The simulator's trajectories (all instances), state units.
    approximated : array-like of shape (n_approximated, n_steps + 1, state_dim)
        The complete approximated trajectories, one per complete unit; may be
        empty.
    path : pathlib.Path
        The file to write (see ``formats``); written atomically.
    title : str
        The figure's title.
    state_names : sequence of str, optional
        One name per dimension; default ``x0`` .. ``x{d-1}``.
    state_units : sequence of str or None, optional
        One unit per dimension; default none.  Metres are drawn in mm.
    position_dims : sequence of 3 int, optional
        The dimensions of the 3-D view; default: ``x``, ``y``, ``z`` in
        metres if the names have them, else no 3-D view (:func:`casml.utils.spaces.spatial_dims`).
    step_seconds : float, optional
        Seconds per step: the step axis is then in seconds.
    band : {"percentile", "minmax"}, default="percentile"
        What the shaded bands span (see the module's docstring).
    policy : str, optional
        The policy's name, added to the title.
    n_units : int, optional
        The number of units, so the legend says "k of n units complete".
    formats : sequence of {"png", "svg", "pdf"}, default=("png",)
        The formats to write, each beside ``path`` with its own suffix.

    Returns
    -------
    pathlib.Path
        The file of the first format.  Solid lines are per-step means; the
        caption says what the bands span.
    """
    formats = _formats(formats)
    _choice(band, BANDS, "band")
    s = _trajectories(sampled, "sampled")
    a = _trajectories(approximated, "approximated", like=s)
    d = s.shape[2]
    names, units = _names_units(d, state_names, state_units)
    dims = spatial_dims(names, units, position_dims)
    sets, caption = _bands([("sampled", s), ("approximated", a)], band)
    plt = _pyplot()
    fig, panels, ax3 = _panel_grid(plt, d, dims is not None)
    if ax3 is not None and dims is not None:
        _draw_3d(ax3, sets, dims, names, units)
    t, t_label = _time(s.shape[1], step_seconds)
    for k, ax in enumerate(panels):
        unit, factor = _display(units[k], _DISPLAY)
        for item in sets:
            if not len(item.states):
                continue
            lo, hi = _band_limits(item.band[:, :, k] * factor, band)
            color = _COLORS[item.label]
            ax.fill_between(t, lo, hi, color=color, alpha=0.2, linewidth=0)
            mean = item.states[:, :, k].mean(axis=0) * factor
            ax.plot(t, mean, color=color, label=_set_label(item, n_units))
        ax.set_xlabel(t_label)
        ax.set_ylabel(_label(names[k], unit))
        ax.grid(alpha=0.3)
    if step_seconds is not None:
        caption += f"; 1 step = {step_seconds:g} s"
    if dims is not None:
        caption += "; 3-D view: the mean paths"
    _finish(fig, panels, _with_policy(title, policy), "lines: per-step mean; " + caption)
    return _save(fig, path, formats)


def deviation_plot(
    reference: ArrayLike,
    approximated: ArrayLike,
    path: Path,
    *,
    title: str,
    state_names: Sequence[str] | None = None,
    state_units: Sequence[str | None] | None = None,
    step_seconds: float | None = None,
    band: str = "percentile",
    policy: str | None = None,
    n_units: int | None = None,
    formats: Sequence[str] = ("png",),
) -> Path:
    """Deviation from the start state along every dimension over the steps (Figure 6).

    Parameters
    ----------
    reference : array-like of shape (n_reference, n_steps + 1, state_dim)
        Simulator samples of the policy, state units.
    approximated : array-like of shape (n_approximated, n_steps + 1, state_dim)
        Complete approximated trajectories; may be empty.
    path : pathlib.Path
        The file to write (see ``formats``); written atomically.
    title : str
        The figure's title.
    state_names : sequence of str, optional
        One name per dimension; default ``x0`` .. ``x{d-1}``.
    state_units : sequence of str or None, optional
        One unit per dimension; default none.  Metres are drawn in cm, as in
        the paper's Figure 6.
    step_seconds : float, optional
        Seconds per step: the step axis is then in seconds.
    band : {"percentile", "minmax"}, default="percentile"
        What the shaded bands span (see the module's docstring).
    policy : str, optional
        The policy's name, added to the title.
    n_units : int, optional
        The number of units, so the legend says "k of n units complete".
    formats : sequence of {"png", "svg", "pdf"}, default=("png",)
        The formats to write, each beside ``path`` with its own suffix.

    Returns
    -------
    pathlib.Path
        The file of the first format.  Solid lines are means over the
        trajectories, each trajectory's deviation taken from its own first
        state; the caption says what the bands span.
    """
    formats = _formats(formats)
    _choice(band, BANDS, "band")
    ref = _trajectories(reference, "reference")
    app = _trajectories(approximated, "approximated", like=ref, like_name="reference")
    d = ref.shape[2]
    names, units = _names_units(d, state_names, state_units)
    sets, caption = _bands(
        [("sampled", ref - ref[:, :1]), ("approximated", app - app[:, :1])], band
    )
    plt = _pyplot()
    fig, panels, _ = _panel_grid(plt, d, False)
    t, t_label = _time(ref.shape[1], step_seconds)
    for k, ax in enumerate(panels):
        unit, factor = _display(units[k], _DEVIATION)
        for item in sets:
            if not len(item.states):
                continue
            lo, hi = _band_limits(item.band[:, :, k] * factor, band)
            color = _COLORS[item.label]
            ax.fill_between(t, lo, hi, color=color, alpha=0.2, linewidth=0)
            mean = item.states[:, :, k].mean(axis=0) * factor
            ax.plot(t, mean, color=color, label=_set_label(item, n_units))
        ax.set_xlabel(t_label)
        ax.set_ylabel(_label(f"{names[k]} deviation", unit))
        ax.grid(alpha=0.3)
    if step_seconds is not None:
        caption += f"; 1 step = {step_seconds:g} s"
    _finish(fig, panels, _with_policy(title, policy), "lines: per-step mean deviation; " + caption)
    return _save(fig, path, formats)
