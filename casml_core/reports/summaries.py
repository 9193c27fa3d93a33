"""Summaries of finished units: per group and overall, the mean, standard deviation and
count of each metric and timing, what every experiment kind reports.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from casml.metrics.paper import METRICS

__all__ = ["TIMINGS", "metric_names", "summarize", "timing_names"]

TIMINGS = ("sample_s", "learn_s", "approximate_s", "total_s")
"""Phases of the paper's units, in this order first in the CSV; a kind's own phases follow."""


def timing_names(records: Sequence[Mapping[str, Any]]) -> list[str]:
    """The timing phases the records hold: :data:`TIMINGS` first, then the others, sorted.

    Parameters
    ----------
    records : sequence of dict
        Unit records with a ``timings`` dict (seconds).

    Returns
    -------
    list of str
    """
    present = {t for r in records for t in r.get("timings", {})}
    return [t for t in TIMINGS if t in present] + sorted(present - set(TIMINGS))


def metric_names(records: Sequence[Mapping[str, Any]]) -> list[str]:
    """The metrics the records hold: the paper's four in their order, then any other, sorted.

    Parameters
    ----------
    records : sequence of dict
        Unit records; ``metrics`` is a dict, or None for an incomplete unit.

    Returns
    -------
    list of str
    """
    present: set[str] = set()
    for record in records:
        present.update(record.get("metrics") or {})
    return [m for m in METRICS if m in present] + sorted(present - set(METRICS))


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not len(values):
        return {"mean": None, "std": None}
    a = np.asarray(values, dtype=float)
    return {"mean": float(np.mean(a)), "std": float(np.std(a))}


def _summary(records: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    complete = [r for r in records if r["complete"]]
    summary: dict[str, Any] = {
        "n_units": len(records),
        "n_complete": len(complete),
        "n_incomplete": len(records) - len(complete),
        "failures": int(sum(r.get("failures", 0) for r in records)),
        "failures_per_unit": _stats([r.get("failures", 0) for r in records]),
    }
    for key in ("n_cases", "retained_fraction"):
        if all(key in r for r in records):
            summary[key] = _stats([r[key] for r in records])
    summary["metrics"] = {
        m: _stats([r["metrics"][m] for r in complete if m in r["metrics"]]) for m in names
    }
    return summary


def summarize(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Aggregate unit records: over the whole run and per group.

    Parameters
    ----------
    records : sequence of dict
        Unit records in plan order.

    Returns
    -------
    dict
        ``{"all": summary, "groups": {label: summary}}``; a summary holds
        ``n_units``, ``n_complete``, ``n_incomplete``, ``failures`` (total
        incomplete attempts), ``failures_per_unit``, ``n_cases`` and
        ``retained_fraction`` (where every record has them) and ``metrics``
        (those the records hold, :func:`metric_names`), each statistic
        ``{"mean", "std"}`` over the units (metrics: over the complete units;
        std is ``numpy.std``, ddof 0), in the state's units.
    """
    names = metric_names(records)
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for record in records:
        groups.setdefault(record["group"], []).append(record)
    out = {}
    for label, members in groups.items():
        out[label] = {"radius": members[0].get("radius"), **_summary(members, names)}
    return {"all": _summary(records, names), "groups": out}
