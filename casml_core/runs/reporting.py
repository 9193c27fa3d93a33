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

from casml.reports.summaries import timing_names
from casml.utils.files import atomic_write_json, atomic_write_text

__all__ = ["versions", "write_csvs", "write_results"]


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
