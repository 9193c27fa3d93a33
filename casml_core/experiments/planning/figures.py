"""The ``planning`` experiment's figures: returns per episode and reach success."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    pass


# --------------------------------------------------------------------------- figures
def _title(config: Mapping[str, Any]) -> str:
    backend = config.get("backend") or {}
    task = (config.get("experiment") or {}).get("task") or {}
    robot = backend.get("id") or backend.get("name", "")
    control = backend.get("control")
    if control:
        robot = f"{robot}, {control} control"
    return f"{task.get('name', '')} on {robot}"


def _save(fig: Any, path: Path, formats: Sequence[str]) -> Path:
    import io

    import matplotlib.pyplot as plt

    from casml.utils.files import atomic_write_bytes

    first: Path | None = None
    for fmt in formats:
        target = path.with_suffix(f".{fmt}")
        buffer = io.BytesIO()
        metadata = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}.get(fmt)
        fig.savefig(buffer, format=fmt, dpi=120, bbox_inches="tight", metadata=metadata)
        atomic_write_bytes(target, buffer.getvalue())
        first = first or target
    plt.close(fig)
    assert first is not None
    return first


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _returns_figure(
    curves: Mapping[str, list[dict[str, Any]]], path: Path, title: str, formats: Sequence[str]
) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for label, runs in curves.items():
        episodes = runs[0]["episode"]
        returns = np.stack([r["returns"] for r in runs])
        planned = runs[0]["planned"]
        mean = returns.mean(axis=0)
        style = "--" if label.endswith("/oracle") else (":" if "/" not in label else "-")
        (line,) = ax.plot(episodes[planned], mean[planned], style, marker="o", ms=3, label=label)
        if len(runs) > 1:
            ax.fill_between(
                episodes[planned],
                returns.min(axis=0)[planned],
                returns.max(axis=0)[planned],
                color=line.get_color(),
                alpha=0.15,
            )
        if (~planned).any():
            ax.plot(
                episodes[~planned],
                mean[~planned],
                "x",
                color=line.get_color(),
                alpha=0.6,
            )
    ax.set_xlabel("episode (x: random exploration)")
    ax.set_ylabel("return")
    ax.set_title(f"Return per episode: {title}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path, formats)


def _success_figure(
    curves: Mapping[str, list[dict[str, Any]]], path: Path, title: str, formats: Sequence[str]
) -> Path:
    plt = _pyplot()
    labels = list(curves)
    rates, distances = [], []
    for label in labels:
        success = np.concatenate([r["success"][r["planned"]] for r in curves[label]])
        distance = np.concatenate([r["final_distance"][r["planned"]] for r in curves[label]])
        rates.append(float(np.nanmean(success)) if np.isfinite(success).any() else 0.0)
        distances.append(
            float(np.nanmean(distance)) * 1000.0 if np.isfinite(distance).any() else 0.0
        )
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 4))
    x = np.arange(len(labels))
    left.bar(x, rates, color="tab:green")
    left.set_ylim(0, 1)
    left.set_ylabel("success rate (planned episodes)")
    right.bar(x, distances, color="tab:blue")
    right.set_ylabel("mean final distance, mm")
    for ax in (left, right):
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Success and final distance: {title}")
    return _save(fig, path, formats)
