"""Paired differences between the models of a finished ``compare`` run and a reference model.

Every model of a ``compare`` instance learns from the same trajectories and
is scored on the same held-out ones, so differences between two models are
best read instance by instance.  For each model and budget this prints, over
the instances, the mean and standard error (ddof 1) of ``model − reference``
for the energy score, coverage, the paper's metrics and the failed attempts,
how many instances are lower than the reference, and the fraction of
held-out transitions whose energy score differs at all (0 where both models
gave the same candidates the same weights, e.g. a single candidate).

Used for docs/comparison.md, "Scorers compared"::

    python docs/examples/compare_paired.py results/compare/scorers_nao --scale 1000
    python docs/examples/compare_paired.py results/compare/scorers_pendulum
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

COLUMNS = ("energy_score", "coverage", "action", "minmax", "delta", "position", "failures")
UNITLESS = ("coverage", "failures")


@dataclass
class Paired:
    """The paired differences of one model and budget against the reference.

    Attributes
    ----------
    model : str
        The model's label.
    budget : int
        Training trajectories.
    stats : dict of str to (float, float, int, int)
        Per column of ``COLUMNS`` present: mean and standard error of
        ``model − reference`` over the instances, how many are lower, how many.
    differ : float
        Mean over instances of the fraction of held-out transitions (both
        predicted) whose energy score differs.
    """

    model: str
    budget: int
    stats: dict[str, tuple[float, float, int, int]] = field(default_factory=dict)
    differ: float = math.nan


def _value(text: str) -> float:
    try:
        return float(text)
    except ValueError:  # an empty cell: the metric is absent (e.g. action on Pendulum)
        return math.nan


def paired_differences(folder: str | Path, reference: str, scale: float = 1.0) -> list[Paired]:
    """Per model and budget, the paired differences against ``reference``.

    Parameters
    ----------
    folder : str or Path
        A finished ``compare`` run: its ``compare.csv`` and ``units/``.
    reference : str
        The label of the reference model.
    scale : float, default=1.0
        Multiplies the columns in state units (1000: metres to millimetres);
        coverage and failures are left as they are.

    Returns
    -------
    list of Paired
        One per (model, budget) other than the reference, in the run's order.

    Raises
    ------
    ValueError
        When ``reference`` is not a model of the run.
    """
    folder = Path(folder)
    with open(folder / "compare.csv", encoding="utf-8", newline="") as stream:
        rows = list(csv.DictReader(stream))
    models = list(dict.fromkeys(r["model"] for r in rows))
    if reference not in models:
        raise ValueError(f"reference {reference!r} is not a model of the run; models: {models}")
    budgets = sorted({int(r["budget"]) for r in rows})
    table = {(r["model"], int(r["budget"]), int(r["instance"])): r for r in rows}
    out: list[Paired] = []
    for budget in budgets:
        for model in models:
            if model == reference:
                continue
            instances = sorted(
                i
                for (m, b, i) in table
                if m == model and b == budget and (reference, b, i) in table
            )
            row = Paired(model, budget)
            for column in COLUMNS:
                if column not in rows[0]:
                    continue
                factor = 1.0 if column in UNITLESS else scale
                d = np.array(
                    [
                        _value(table[model, budget, i][column])
                        - _value(table[reference, budget, i][column])
                        for i in instances
                    ]
                )
                d = factor * d[np.isfinite(d)]
                if len(d):
                    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.nan
                    row.stats[column] = (float(d.mean()), se, int((d < 0).sum()), len(d))
            differ = []
            for i in instances:
                a = _heldout(folder, model, budget, i)
                r = _heldout(folder, reference, budget, i)
                both = np.isfinite(a) & np.isfinite(r)
                if both.any():
                    differ.append(float(np.mean(a[both] != r[both])))
            row.differ = float(np.mean(differ)) if differ else math.nan
            out.append(row)
    return out


def _heldout(folder: Path, model: str, budget: int, instance: int) -> np.ndarray:
    path = folder / "units" / model / f"b{budget:02d}" / f"i{instance:02d}.npz"
    with np.load(path) as arrays:
        return np.asarray(arrays["heldout_energy"], dtype=float)


def main(argv: list[str] | None = None) -> int:
    """Print the paired differences of a run as a markdown table.

    Parameters
    ----------
    argv : list of str, optional
        ``FOLDER [--reference LABEL] [--scale S]``.

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder")
    parser.add_argument("--reference", default="uniform")
    parser.add_argument("--scale", type=float, default=1.0)
    args = parser.parse_args(argv)
    rows = paired_differences(args.folder, args.reference, args.scale)
    present = [c for c in COLUMNS if any(c in r.stats for r in rows)]
    print(f"paired differences against {args.reference!r}: mean ± standard error (lower/n)")
    print()
    print("| model | budget | " + " | ".join(present) + " | ES differs |")
    print("|---" * (len(present) + 3) + "|")
    for r in rows:
        cells = []
        for c in present:
            if c in r.stats:
                mean, se, lower, n = r.stats[c]
                cells.append(f"{mean:+.3g} ± {se:.2g} ({lower}/{n})")
            else:
                cells.append("")
        print(f"| {r.model} | {r.budget} | " + " | ".join(cells) + f" | {r.differ:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
