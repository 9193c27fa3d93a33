"""Compare two radius_sweep runs per radius: without and with case revision.

Usage::

    python configs/revision/compare.py RUN_WITHOUT RUN_WITH

Each argument is a run folder (its ``radius_sweep.csv``, one row per unit).
Prints a markdown table, per radius: the mean cases per model of both runs
and the change; the held-out energy score (mm, every unit: it needs no
complete approximation) and fraction of held-out transitions predicted; the
failed attempts and, in brackets, the units without any complete
approximation (which have no position or minmax); and the position and
minmax errors (mm) *paired*: means over the instances whose approximation is
complete in both runs (their number in the last column), so that a run whose
hard instances fail is not credited with the easy ones' errors.
``docs/revision.md`` shows the output.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path


def _units(folder: str) -> dict[str, dict[int, dict[str, str]]]:
    rows: dict[str, dict[int, dict[str, str]]] = defaultdict(dict)
    with (Path(folder) / "radius_sweep.csv").open() as f:
        for row in csv.DictReader(f):
            rows[row["group"]][int(row["instance"])] = row
    return rows


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def main(without: str, with_: str) -> None:
    """Print the comparison table (markdown) of two runs."""
    a, b = _units(without), _units(with_)
    print(
        "| radius (mm) | cases | with | change | energy score (mm) | with | predicted | with "
        "| failures (incomplete) | with | position (mm), paired | with | minmax (mm), paired "
        "| with | paired units |"
    )
    print("|" + "---|" * 15)
    for group, ua in a.items():
        if group not in b:  # a run of some of the radii: compare those
            continue
        ub = b[group]
        both = sorted(set(ua) & set(ub))

        def mean(units: dict[int, dict[str, str]], key: str, only: list[int] | None = None):
            keys = units if only is None else only
            return _mean([float(units[i][key]) for i in keys if units[i][key] != ""])

        def failures(units: dict[int, dict[str, str]]) -> str:
            total = sum(int(u["failures"]) for u in units.values())
            incomplete = sum(u["complete"] != "True" for u in units.values())
            return f"{total} ({incomplete})"

        paired = [i for i in both if ua[i]["complete"] == "True" and ub[i]["complete"] == "True"]
        ca, cb = mean(ua, "n_cases"), mean(ub, "n_cases")
        row = [
            f"{1e3 * float(next(iter(ua.values()))['radius']):g}",
            f"{ca:.0f}",
            f"{cb:.0f}",
            f"{100 * (cb - ca) / ca:+.0f} %",
            f"{1e3 * mean(ua, 'energy_score'):.4f}",
            f"{1e3 * mean(ub, 'energy_score'):.4f}",
            f"{mean(ua, 'heldout_predicted'):.3f}",
            f"{mean(ub, 'heldout_predicted'):.3f}",
            failures(ua),
            failures(ub),
            f"{1e3 * mean(ua, 'position', paired):.2f}",
            f"{1e3 * mean(ub, 'position', paired):.2f}",
            f"{1e3 * mean(ua, 'minmax', paired):.2f}",
            f"{1e3 * mean(ub, 'minmax', paired):.2f}",
            str(len(paired)),
        ]
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:3])
