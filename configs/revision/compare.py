"""Compare two radius_sweep runs per radius: without and with case revision.

Usage::

    python configs/revision/compare.py RUN_WITHOUT RUN_WITH

Each argument is a run folder (its ``results.json``).  Prints, per radius,
the mean cases per model, position, minmax and held-out energy score (mm),
the held-out fraction predicted and the failed attempts of both runs, and
the change in cases (%).  ``docs/revision.md`` shows the output.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _groups(folder: str) -> dict:
    return json.loads((Path(folder) / "results.json").read_text())["groups"]


def main(without: str, with_: str) -> None:
    """Print the comparison table (markdown) of two runs."""
    a, b = _groups(without), _groups(with_)
    print(
        "| radius (mm) | cases | with | change | position (mm) | with | minmax (mm) | with "
        "| energy score (mm) | with | predicted | with | failures | with |"
    )
    print("|" + "---|" * 15)
    for label, ga in a.items():
        gb = b[label]
        ma, mb = ga["metrics"], gb["metrics"]
        ca, cb = ga["n_cases"]["mean"], gb["n_cases"]["mean"]
        row = [
            f"{1e3 * ga['radius']:g}",
            f"{ca:.0f}",
            f"{cb:.0f}",
            f"{100 * (cb - ca) / ca:+.0f} %",
        ]
        for name, scale, digits in (
            ("position", 1e3, 2),
            ("minmax", 1e3, 2),
            ("energy_score", 1e3, 4),
            ("heldout_predicted", 1, 3),
        ):
            row += [
                f"{scale * ma[name]['mean']:.{digits}f}",
                f"{scale * mb[name]['mean']:.{digits}f}",
            ]
        row += [str(ga["failures"]), str(gb["failures"])]
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:3])
