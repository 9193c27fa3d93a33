"""A benchmark's results: per-unit metrics, the curve against environment steps, the table.

Environment steps count every step a unit took in the environment,
exploration included; the oracle and the baselines do not explore, so
their curves start at their first planned episode.  Seed ``k`` of every
variant plays the same episodes (same start states), so the episode index
lines the variants up, and the table's episode-based columns compare like
with like.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from casml.experiments.base import OutputContext

__all__ = [
    "TABLE_COLUMNS",
    "benchmark_metrics",
    "curves_of",
    "steps_figure",
    "table_markdown",
    "write_table",
]

TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("threshold_reached", "seeds reaching the threshold", "{:.0%}"),
    ("steps_to_threshold", "env steps to threshold", "{:,.0f}"),
    ("final_return", "final return", "{:,.1f}"),
    ("return_after", "return after", "{:,.1f}"),
    ("success_rate", "success", "{:.0%}"),
    ("env_steps", "env steps", "{:,.0f}"),
    ("plan_ms", "ms per control step", "{:,.1f}"),
)
"""(metric, column title, format) of the table, in order; absent metrics are left out."""


def benchmark_metrics(
    episodes: Sequence[Mapping[str, Any]], exp: Mapping[str, Any]
) -> dict[str, float]:
    """The benchmark's metrics of one unit, from its episode records.

    Parameters
    ----------
    episodes : sequence of dict
        The unit's episodes in order (a planning record's ``episodes``: ``episode``,
        ``return``, ``steps``).
    exp : mapping
        The benchmark section: ``threshold``, ``final_episodes``, ``after_episode``.

    Returns
    -------
    dict of str to float
        ``env_steps`` (all of the unit's steps); ``threshold_reached`` (1.0 or 0.0);
        ``steps_to_threshold`` (environment steps taken when the first episode with
        a return >= threshold ended; only when one did); ``final_return`` (mean of
        the last ``final_episodes`` returns); ``return_after`` (mean return of the
        episodes with index >= ``after_episode``; only when there are any).
    """
    returns = np.array([float(e["return"]) for e in episodes])
    ends = np.cumsum([int(e["steps"]) for e in episodes])
    index = np.array([int(e["episode"]) for e in episodes])
    reached = np.flatnonzero(returns >= float(exp["threshold"]))
    out = {
        "env_steps": float(ends[-1]),
        "threshold_reached": float(len(reached) > 0),
        "final_return": float(returns[-int(exp["final_episodes"]) :].mean()),
    }
    if len(reached):
        out["steps_to_threshold"] = float(ends[reached[0]])
    after = index >= int(exp["after_episode"])
    if after.any():
        out["return_after"] = float(returns[after].mean())
    return out


def curves_of(context: OutputContext) -> dict[str, list[dict[str, NDArray]]]:
    """Each variant's episodes, seed by seed: where they ended (env steps) and their returns.

    Parameters
    ----------
    context : casml.experiments.OutputContext
        The run's units and records.

    Returns
    -------
    dict of str to list of dict
        Per group (variant), in plan order, one dict per seed: ``steps`` (the
        environment steps taken when each episode ended, shape (n_episodes,)),
        ``returns`` (n_episodes,) and ``planned`` (bool, (n_episodes,)).
    """
    curves: dict[str, list[dict[str, NDArray]]] = {}
    for record in context.records:
        episodes = record["episodes"]
        curves.setdefault(record["group"], []).append(
            {
                "steps": np.cumsum([int(e["steps"]) for e in episodes]),
                "returns": np.array([float(e["return"]) for e in episodes]),
                "planned": np.array([e["phase"] == "plan" for e in episodes]),
            }
        )
    return curves


def steps_figure(
    curves: Mapping[str, Sequence[Mapping[str, NDArray]]],
    path: Path,
    title: str,
    formats: Sequence[str],
) -> Path:
    """Return against environment steps, mean over the seeds, a band from lowest to highest.

    A variant's seeds may take different steps per episode (episodes end
    early), so the curve is drawn at the seeds' mean step count of each
    episode; exploration episodes are crosses.

    Parameters
    ----------
    curves : mapping
        :func:`curves_of`'s output.
    path : pathlib.Path
        The file to write, without suffix.
    title : str
        The task and robot.
    formats : sequence of str
        The formats to write.

    Returns
    -------
    pathlib.Path
        The figure written (its first format).
    """
    from casml.experiments.planning.figures import _pyplot, _save

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for label, runs in curves.items():
        n = min(len(r["returns"]) for r in runs)
        steps = np.stack([r["steps"][:n] for r in runs]).mean(axis=0)
        returns = np.stack([r["returns"][:n] for r in runs])
        planned = runs[0]["planned"][:n]
        style = "--" if label.endswith("/oracle") else (":" if "/" not in label else "-")
        mean = returns.mean(axis=0)
        name = f"{label} ({len(runs)} seeds)"
        (line,) = ax.plot(steps[planned], mean[planned], style, marker="o", ms=3, label=name)
        if len(runs) > 1:
            low, high = returns.min(axis=0)[planned], returns.max(axis=0)[planned]
            ax.fill_between(steps[planned], low, high, color=line.get_color(), alpha=0.15)
        if (~planned).any():
            ax.plot(steps[~planned], mean[~planned], "x", color=line.get_color())
    ax.set_xlabel("environment steps (x: random exploration)")
    ax.set_ylabel("episode return")
    ax.set_title(f"Return against environment steps: {title}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path, formats)


def table_markdown(summary: Mapping[str, Any], exp: Mapping[str, Any]) -> str:
    """The results table in Markdown: one row per variant, mean (± std) over its seeds.

    Parameters
    ----------
    summary : mapping
        :func:`casml.reports.summaries.summarize`'s output (``groups``).
    exp : mapping
        The benchmark section (its ``threshold``, ``final_episodes``, ``after_episode``).

    Returns
    -------
    str
        The table, with a line saying what the columns mean.
    """
    groups = summary["groups"]
    present = {m for g in groups.values() for m, s in g["metrics"].items() if s["mean"] is not None}
    columns = [c for c in TABLE_COLUMNS if c[0] in present]
    lines = [
        "| variant | seeds | " + " | ".join(title for _, title, _ in columns) + " |",
        "|---" * (len(columns) + 2) + "|",
    ]
    for label, group in groups.items():
        cells = []
        for metric, _, fmt in columns:
            stat = group["metrics"].get(metric) or {}
            mean, std = stat.get("mean"), stat.get("std")
            if mean is None or not math.isfinite(mean):
                cells.append("—")
                continue
            cell = fmt.format(mean)
            if std and metric not in ("threshold_reached", "env_steps") and "%" not in fmt:
                cell += " ± " + fmt.format(std)
            cells.append(cell)
        lines.append(f"| `{label}` | {group['n_complete']} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        f"Threshold {exp['threshold']:g}; final return: the last {exp['final_episodes']} "
        f"episodes; return after: episodes from index {exp['after_episode']} on; "
        "steps to threshold: mean over the seeds that reached it; ms per control step: "
        "the median planning time of a step, mean over the seeds."
    )
    return "\n".join(lines) + "\n"


def write_table(summary: Mapping[str, Any], exp: Mapping[str, Any], out: Path) -> Path:
    """Write ``benchmark_table.md`` (:func:`table_markdown`) into the run folder, atomically.

    Parameters
    ----------
    summary : mapping
        The run's summary (per group).
    exp : mapping
        The benchmark section.
    out : pathlib.Path
        The run folder.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    from casml.utils.files import atomic_write_text

    path = out / "benchmark_table.md"
    atomic_write_text(path, table_markdown(summary, exp))
    return path
