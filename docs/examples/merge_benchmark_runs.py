"""The benchmark table and curve of units gathered from several run folders of one task.

A benchmark run is resumable unit by unit, but on a shared machine it may be
stopped before its last variant (the oracle and random come last in plan
order), or a variant may be run on its own (``--set experiment.planners=...``
with only the oracle) into another folder.  Units of one task played the
same episodes whatever folder they are in (episodes are seeded by seed and
episode index, never by variant), so their records can be tabled together:

    python docs/examples/merge_benchmark_runs.py OUT RUN [RUN ...]

writes ``OUT/benchmark_table.md`` and ``OUT/benchmark_curve.png`` with
:mod:`casml.experiments.benchmark_results` from every finished unit of the
RUN folders (the first folder's config gives the threshold and the columns;
a unit found twice is taken from the first folder that has it).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from casml.experiments.base import OutputContext
from casml.experiments.benchmark_results import curves_of, steps_figure, write_table
from casml.reports.summaries import summarize


def records_of(run: Path) -> list[dict]:
    """The finished unit records of a run folder, in plan order.

    Parameters
    ----------
    run : pathlib.Path
        A benchmark run folder.

    Returns
    -------
    list of dict
    """
    found = (json.loads(p.read_text()) for p in (run / "units").rglob("*.json"))
    return sorted((r for r in found if "episodes" in r), key=lambda r: r["index"])


def main(out: Path, runs: list[Path]) -> None:
    """Merge the runs' units; write the table and the curve into ``out``.

    Parameters
    ----------
    out : pathlib.Path
        Where to write.
    runs : list of pathlib.Path
        Run folders of one task.
    """
    config = json.loads((runs[0] / "run.json").read_text())["config"]
    records: dict[str, dict] = {}
    for run in runs:
        for record in records_of(run):
            records.setdefault(record["unit"], record)
    ordered = list(records.values())
    out.mkdir(parents=True, exist_ok=True)
    context = OutputContext(out, config, [], ordered, summarize(ordered), None)
    title = f"{config['experiment']['task']['name']} on {config['backend'].get('id', 'Nao')}"
    steps_figure(curves_of(context), out / "benchmark_curve", title, ("png",))
    print(write_table(context.summary, config["experiment"], out).read_text())


if __name__ == "__main__":
    main(Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]])
