"""A run's reports: summaries of unit records, the CSVs and ``results.json``.

Everything here reads unit records (JSON-able dicts) and writes files
atomically; what an experiment kind adds (its CSV columns, its figures)
comes from the kind (:class:`casml.experiments.ExperimentKind`).  Metrics are
whatever the records hold: the ``action`` metric, for instance, only exists
where actions are commanded state displacements.
"""

from __future__ import annotations

import csv
import io
import platform
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from casml.metrics.paper import METRICS
from casml.utils.files import atomic_write_json, atomic_write_text

__all__ = [
    "TIMINGS",
    "metric_names",
    "summarize",
    "timing_names",
    "versions",
    "write_csvs",
    "write_results",
]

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


def versions(backend: str) -> dict[str, str]:
    """Versions of Python and of the packages that determine a run's results.

    Parameters
    ----------
    backend : str
        The backend's name: its simulator's version is added for the built-ins.

    Returns
    -------
    dict of str to str
    """
    names = [
        "casml",
        "numpy",
        "scipy",
        "scikit-learn",
        "hmmlearn",
        "pydantic",
        "joblib",
        "rerun-sdk",
        "matplotlib",
    ]
    names += {"mujoco": ["mujoco"], "pybullet": ["pybullet"]}.get(backend, [])
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def _cell(value: Any) -> Any:
    return "" if value is None else value


def write_csvs(
    out: Path,
    kind: str,
    columns: Sequence[str],
    records: Sequence[Mapping[str, Any]],
    summary: Mapping[str, Any],
) -> list[Path]:
    """``<kind>.csv`` (one row per unit) and ``<kind>_groups.csv`` (one row per group).

    Parameters
    ----------
    out : pathlib.Path
        The run's folder.
    kind : str
        The experiment kind (the files' stem).
    columns : sequence of str
        Record keys of the per-unit CSV (the kind's :meth:`csv_columns`),
        followed by the metrics present and the timings.
    records : sequence of dict
        Unit records in plan order.
    summary : mapping
        :func:`summarize` of the records.

    Returns
    -------
    list of pathlib.Path
        The two files, written atomically.
    """
    names = list(summary["all"]["metrics"])
    phases = timing_names(records)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=[*columns, *names, *phases], lineterminator="\n")
    writer.writeheader()
    for r in records:
        row = {k: r.get(k) for k in columns}
        row.update({m: (r.get("metrics") or {}).get(m) for m in names})
        row.update({t: r.get("timings", {}).get(t) for t in phases})
        writer.writerow({k: _cell(v) for k, v in row.items()})
    units_csv = out / f"{kind}.csv"
    atomic_write_text(units_csv, buffer.getvalue())

    stats = [k for k in ("n_cases", "retained_fraction") if k in summary["all"]]
    group_columns = ["group", "radius", "n_units", "n_complete", "failures"]
    group_columns += [f"{k}_{s}" for k in stats for s in ("mean", "std")]
    group_columns += [f"{m}_{s}" for m in names for s in ("mean", "std")]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=group_columns, lineterminator="\n")
    writer.writeheader()
    for label, g in summary["groups"].items():
        row = {"group": label, **{k: g.get(k) for k in group_columns[1:5]}}
        for key in stats:
            row.update({f"{key}_{s}": g[key][s] for s in ("mean", "std")})
        for m in names:
            row.update({f"{m}_{s}": g["metrics"][m][s] for s in ("mean", "std")})
        writer.writerow({k: _cell(v) for k, v in row.items()})
    groups_csv = out / f"{kind}_groups.csv"
    atomic_write_text(groups_csv, buffer.getvalue())
    return [units_csv, groups_csv]


def write_results(
    path: Path,
    *,
    kind: str,
    resolved: Mapping[str, Any],
    digest: str,
    summary: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    timings: Mapping[str, float],
    n_computed: int,
    files: Mapping[str, Any],
) -> None:
    """Write ``results.json``: the summary, the resolved config, versions and file names.

    Parameters
    ----------
    path : pathlib.Path
        Where to write it (atomically).
    kind : str
        The experiment kind.
    resolved : mapping
        The resolved run config.
    digest : str
        The run's config hash.
    summary : mapping
        :func:`summarize` of the records.
    records : sequence of dict
        Unit records in plan order.
    timings : mapping
        Seconds of the run's phases.
    n_computed : int
        Units computed by this call (the rest were resumed).
    files : mapping
        Names of the files the run wrote, relative to its folder.
    """
    overall = summary["all"]
    backend = (resolved.get("backend") or {}).get("name")
    space = next((r["space"] for r in records if r.get("space")), None)
    names = (space or {}).get("state_names") or ()
    units = (space or {}).get("state_units") or ()
    if units and len(set(units)) == 1:
        described = units[0] or "dimensionless"
    elif units:  # mixed: say which dimension is in what
        pairs = zip(names, units, strict=True)
        described = ", ".join(f"{n} {u or 'dimensionless'}" for n, u in pairs)
    else:
        described = "as recorded"
    absent: dict[str, str] = {}
    for record in records:
        absent.update(record.get("metrics_absent") or {})
    document = {
        "experiment": kind,
        "backend": backend,
        "units": f"metrics in the state's units ({described}), counts (failures, cases), "
        "seconds (timings)",
        "metrics": overall["metrics"],
        "metrics_absent": absent,
        "failures": overall["failures"],
        "n_incomplete": overall["n_incomplete"],
        "n_cases": overall.get("n_cases"),
        "retained_fraction": overall.get("retained_fraction"),
        "n_units": overall["n_units"],
        "n_complete": overall["n_complete"],
        "groups": summary["groups"],
        "space": space,
        "timings": dict(timings),
        "n_computed": n_computed,
        "config_hash": digest,
        "seed_rule": "unit streams are np.random.SeedSequence(seed, spawn_key=(stream, ...)); "
        "see the experiment kind's module docstring (casml.experiments)",
        "config": dict(resolved),
        "versions": versions(backend or ""),
        "files": {**files, "units": [f"units/{r['unit']}.json" for r in records]},
    }
    atomic_write_json(path, document)
