"""The CASML runner: one command per experiment, parallel and resumable.

``casml.run(config)`` asks the registry for the config's experiment kind,
lets it plan the work units, skips those already finished in the output
folder (:mod:`casml.runs.storage`), fans the others out (:mod:`casml.runs.executor`),
stores each finished unit atomically, tells the observer plugins about it
(the kind's ``replay``), and finally writes ``results.json``, a CSV of the
units, a CSV of the groups (:mod:`casml.runs.reporting`), the kind's figures and
(through the built-in Rerun sink) a Rerun recording.

A run owns its plugin manager: the one given, or one built for the run
(entry points loaded, as the ``casml`` command does).  Nothing process-wide
is swapped, so two runs in two threads with different managers do not meet.

Examples
--------
>>> import casml                                             # doctest: +SKIP
>>> result = casml.run("configs/paper/fig4.yaml")            # doctest: +SKIP
>>> result.metrics["position"]["mean"]                       # metres  # doctest: +SKIP
"""

from __future__ import annotations

import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from casml.errors import CasmlError
from casml.experiments.base import ExperimentKind, OutputContext, WorkUnit
from casml.reports.summaries import summarize
from casml.runs.executor import PluginSpec, execute, uses_processes
from casml.runs.plan_size import _check_planned_size, backend_class
from casml.runs.reporting import write_csvs, write_results
from casml.runs.storage import UnitStore
from casml.utils.hashing import config_hash

__all__ = ["NotARunFolder", "RunResult", "replot", "run", "summarize"]

RERUN_PLUGIN_NAME = "casml-rerun"


@dataclass
class RunResult:
    """What a run produced.

    Attributes
    ----------
    kind : str
        The experiment kind.
    output_dir : pathlib.Path
        The output folder.
    metrics : dict
        ``{metric: {"mean": m, "std": s}}`` over every complete unit of the
        run, in the state's units (metres for the Nao arm; the population
        standard deviation, ``numpy.std``); None values when no unit
        completed.  Only the metrics the kind computed (no ``action`` metric
        where actions are not state displacements).
    groups : dict
        Per group (``"all"``, or ``"r0.001"`` … in a radius sweep) the same
        summary: ``metrics``, ``failures``, ``n_cases``, ``n_units``,
        ``n_complete``, ``radius``, ...
    failures : int
        Incomplete approximation attempts, summed over all units.
    n_incomplete : int
        Units with no complete attempt.
    n_cases : dict or None
        ``{"mean": m, "std": s}`` of the number of retained cases per model.
    n_units, n_computed : int
        Units of the run, and units computed by this call (the rest were
        resumed from the output folder).
    results_json : pathlib.Path
    csvs : list of pathlib.Path
    figures : list of pathlib.Path
    recording : pathlib.Path or None
        The Rerun recording, when enabled.
    timings : dict
        Seconds: ``wall_s`` of this call, ``units_s`` (sum over computed
        units), ``unit_mean_s`` and the means of each unit phase.
    space : dict or None
        The robot's dimensions, names and units as the units recorded them.
    """

    kind: str
    output_dir: Path
    metrics: dict[str, dict[str, float | None]]
    groups: dict[str, dict[str, Any]]
    failures: int
    n_incomplete: int
    n_cases: dict[str, float | None] | None
    n_units: int
    n_computed: int
    results_json: Path
    csvs: list[Path] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    recording: Path | None = None
    timings: dict[str, float] = field(default_factory=dict)
    space: dict[str, Any] | None = None


# --------------------------------------------------------------------------- config
def _load_config(config: Any, plugin_manager: Any) -> Any:
    if isinstance(config, str | Path):
        from casml.schemas.loading import load_config

        return load_config(config, plugin_manager=plugin_manager)
    if isinstance(config, Mapping):
        from casml.schemas.loading import validate_config

        return validate_config(dict(config), plugin_manager=plugin_manager)
    if hasattr(config, "model_dump"):
        return config
    raise TypeError(
        f"config must be a RunConfig, a mapping or a path to a YAML file, got {type(config)!r}"
    )


def _in_process_plugins(pm: Any, resolved: Mapping[str, Any]) -> list[str]:
    """Plugins registered only in this process whose contributions the run uses.

    Worker processes load plugins from their entry points; a plugin given to
    ``PluginManager.register`` exists in this process only.
    """
    registry = pm.registry
    wanted: list[tuple[str, Any]] = [("experiment", resolved["experiment"]["kind"])]
    model = resolved.get("model") or {}
    wanted.append(("model", model.get("name", "casml")))
    for kind, section in model.items():
        if isinstance(section, Mapping) and kind in registry.kinds:
            wanted.append((kind, section.get("name")))
    backend = resolved.get("backend") or {}
    if "name" in backend:
        wanted.append(("backend", backend["name"]))
    owners = {registry.owner(k, n) for k, n in wanted if (k, n) in registry}
    return sorted(o for o in owners if pm.origin(o) == "registered")


def _executor_for(pm: Any, resolved: Mapping[str, Any], n_units: int) -> Mapping[str, Any]:
    """The executor section, made sequential if a plugin the run needs exists in-process only."""
    executor = resolved["executor"]
    if not uses_processes(executor, n_units):
        return executor
    local = _in_process_plugins(pm, resolved)
    if not local:
        return executor
    names = ", ".join(repr(n) for n in local)
    warnings.warn(
        f"the run uses plugin(s) {names}, registered in this process only (not installed as "
        f"an entry point), which worker processes cannot load; running the {n_units} units "
        f"one after another here instead of with executor.backend {executor['backend']!r}. "
        "Install the plugin with an entry point in the group 'casml' to run it in parallel, "
        "or set executor.backend: sequential to silence this warning.",
        UserWarning,
        stacklevel=4,
    )
    return {**executor, "backend": "sequential"}


# --------------------------------------------------------------------------- run
def _progress(total: int, initial: int, kind: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    tty = getattr(sys.stderr, "isatty", lambda: False)()
    if enabled and not tty and "tqdm.notebook" not in sys.modules:
        # a log file, a pipe, CI: a plain line per tenth of the units, no carriage returns
        class Lines:
            def __init__(self) -> None:
                self.done, self.tenth, self.postfix = initial, -1, ""
                self.start = time.perf_counter()

            def __enter__(self) -> Lines:
                self.update(0)
                return self

            def __exit__(self, *exc: object) -> None:
                return None

            def set_postfix(self, **values: object) -> None:
                self.postfix = "".join(f", {key} {value}" for key, value in values.items())

            def update(self, n: int = 1) -> None:
                self.done += n
                if 10 * self.done // max(total, 1) != self.tenth:
                    self.tenth = 10 * self.done // max(total, 1)
                    percent = 100 * self.done // max(total, 1)
                    seconds = time.perf_counter() - self.start
                    line = f"{kind}: {self.done}/{total} units ({percent}%){self.postfix}"
                    print(f"{line} [{seconds:.0f} s]", file=sys.stderr, flush=True)

        return Lines()
    return tqdm(
        total=total,
        initial=initial,
        desc=kind,
        unit="unit",
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
    )


def run(
    config: Any,
    *,
    output_dir: str | Path | None = None,
    quiet: bool = False,
    plugin_manager: Any = None,
    overwrite: bool = False,
) -> RunResult:
    """Run an experiment end to end, resuming whatever the output folder already holds.

    Parameters
    ----------
    config : casml.schemas.RunConfig, mapping, str or pathlib.Path
        The run config, or a YAML file (read with ``casml.load_config``).
    output_dir : str or pathlib.Path, optional
        Overrides ``config.output``.
    quiet : bool, default=False
        No progress bar.
    plugin_manager : casml.hooks.manager.PluginManager, optional
        The plugins of the run: their registry validates the config and
        builds the experiment kind, the model, its strategies and the
        backend; their hooks observe the run.  Default: a manager built for
        this run, with the installed entry points (``CASML_DISABLE_PLUGINS``
        applies).
    overwrite : bool, default=False
        Write into an existing output folder that is neither empty nor a
        casml run folder (one with casml's ``run.json``), replacing files of
        casml's names there (``results.json``, the CSVs, ``figures/``...).
        Without it such a folder is refused.  It does not let a run resume a
        folder of a different config.

    Returns
    -------
    RunResult

    Raises
    ------
    casml.ConfigError
        For an invalid config, or a plan of more than
        :data:`~casml.runs.plan_size.PLANNED_BYTES_LIMIT` bytes of trajectories
        (:func:`~casml.runs.plan_size.planned_bytes`).
    casml.CasmlError
        When another run holds the output folder (the message names its
        process), the folder holds units of a different config, is not a
        casml run folder (and ``overwrite`` is False), or the executor is
        misconfigured.
    KeyboardInterrupt
        On SIGINT, and on SIGTERM while the run works (when it runs in the
        main thread): the units finished so far are kept, the workers are
        stopped and the folder's lock is released; ``casml run`` exits 130.

    Warns
    -----
    UserWarning
        When the config uses a contribution of a plugin registered with
        ``plugin_manager.register`` (not installed as an entry point) and the
        executor would use other processes: worker processes cannot see such
        a plugin, so the units run one after another in this process.

    Notes
    -----
    Worker processes (``executor.backend`` ``loky`` or ``dask``) build their
    own plugin manager from the entry points, loading them only if
    ``plugin_manager`` did and blocking the same names.

    The output folder holds ``run.json`` (config hash), ``units/`` (one
    ``.json`` + ``.npz`` per finished unit, with content hashes),
    ``results.json``, ``<kind>.csv`` (one row per unit),
    ``<kind>_groups.csv`` (one row per group), ``figures/`` and
    ``recording.rrd`` (:mod:`casml.runs.storage`).  Running the same command again
    computes only the units that are missing; a unit whose files fail their
    checks is recomputed, with a warning on the ``casml`` logger naming the
    file.  The run holds an exclusive lock on the folder from start to end.
    """
    spec = PluginSpec()
    if plugin_manager is None:
        plugin_manager = spec.build()
    return _run(config, output_dir, quiet, plugin_manager, overwrite)


def _run(
    config: Any, output_dir: str | Path | None, quiet: bool, pm: Any, overwrite: bool = False
) -> RunResult:
    t_start = time.perf_counter()
    cfg = _load_config(config, pm)
    resolved = cfg.model_dump(mode="json")
    kind_name = resolved["experiment"]["kind"]
    kind: ExperimentKind = pm.registry.load("experiment", kind_name, "experiment.kind")()
    if output_dir is not None:
        from casml.errors import ConfigError, ConfigIssue
        from casml.schemas.run import output_problem

        problem = output_problem(output_dir)
        if problem is not None:
            raise ConfigError([ConfigIssue("output_dir", problem[1])], source="casml.run")
    out = Path(output_dir if output_dir is not None else resolved["output"])
    _check_planned_size(resolved, None, (), pm.registry)
    units = kind.plan(resolved, pm.registry)
    kind.check_units(units, pm.registry)
    hashed = kind.hashed_arrays(units)
    _check_planned_size(resolved, units, hashed, pm.registry)
    relevant = {k: resolved[k] for k in kind.result_keys() if k in resolved}
    digest = config_hash(relevant, hashed)
    store = UnitStore(out, digest, relevant)
    store.open(overwrite=overwrite)  # the folder's lock, held until the run ends
    try:
        with _sigterm_as_interrupt():
            return _run_locked(cfg, resolved, kind, units, store, quiet, pm, t_start)
    finally:
        store.close()


def _run_locked(
    cfg: Any,
    resolved: dict[str, Any],
    kind: ExperimentKind,
    units: list[WorkUnit],
    store: UnitStore,
    quiet: bool,
    pm: Any,
    t_start: float,
) -> RunResult:
    kind_name = resolved["experiment"]["kind"]
    out, digest = store.root, store.config_hash
    rerun_cfg = resolved["logging"]["rerun"]
    recording = None
    registered = None
    if rerun_cfg["enabled"]:
        from casml.plugins.sinks.rerun import RerunSink

        recording = _inside_output(out, rerun_cfg["path"])
        space = kind.space(resolved, pm.registry)
        sink = RerunSink(
            recording,
            connect=rerun_cfg.get("connect"),
            metadata=space,
            arm_links=_arm_links(resolved, pm.registry, space),
            max_trajectories=rerun_cfg.get("max_trajectories"),
            rollouts=rerun_cfg.get("rollouts", "band"),
        )
        registered = pm.register(sink, RERUN_PLUGIN_NAME)
    try:
        ids = [u.id for u in units]
        pm.run_start(config=cfg, output_dir=out, units=ids)
        records: dict[str, dict[str, Any]] = {}
        for unit in units:
            found = store.load(unit.id)  # checked; a damaged unit is discarded, with a warning
            if found is not None:
                records[unit.id], arrays = found
                kind.replay(unit.id, records[unit.id], arrays, pm)
        todo = [u for u in units if u.id not in records]
        if records:  # the command prints it as "casml: resuming ..."
            from casml.runs.storage import logger  # the "casml" logger

            logger.info("resuming %s: %d of %d units already done", out, len(records), len(units))
        executor = _executor_for(pm, resolved, len(todo))
        show = bool(resolved["logging"].get("progress", True)) and not quiet
        failures = sum(r.get("failures", 0) for r in records.values())
        computed: list[dict[str, Any]] = []
        plugins = PluginSpec(load_entrypoints=pm.load_entrypoints, blocked=tuple(pm.blocked))
        with _progress(len(units), len(records), kind_name, show) as bar:
            bar.set_postfix(failures=failures)
            for outcome in execute(todo, executor, pm.registry, plugins):
                record = outcome.record
                store.write(record["unit"], record, outcome.arrays)
                record = {**record, "config_hash": digest}
                records[record["unit"]] = record
                computed.append(record)
                kind.replay(record["unit"], record, outcome.arrays, pm)
                failures += record.get("failures", 0)
                bar.set_postfix(failures=failures)
                bar.update()
        ordered = [records[i] for i in ids]
        summary = kind.summarize(ordered)
        t_units = time.perf_counter()
        csvs = write_csvs(out, kind_name, kind.csv_columns(), ordered, summary)
        formats = tuple(resolved.get("figure_formats", ("png",)))
        context = OutputContext(
            out, resolved, list(units), ordered, summary, store.load_arrays, formats
        )
        figs = kind.figures(context) if formats else []  # figure_formats: [] draws none
        timings = _timings(computed, t_units - t_start, time.perf_counter() - t_units)
        result = RunResult(
            kind=kind_name,
            output_dir=out,
            metrics=summary["all"]["metrics"],
            groups=summary["groups"],
            failures=summary["all"]["failures"],
            n_incomplete=summary["all"]["n_incomplete"],
            n_cases=summary["all"].get("n_cases"),
            n_units=len(units),
            n_computed=len(computed),
            results_json=out / "results.json",
            csvs=csvs,
            figures=figs,
            recording=recording,
            timings=timings,
            space=next((r["space"] for r in ordered if r.get("space")), None),
        )
        write_results(
            result.results_json,
            kind=kind_name,
            resolved=resolved,
            digest=digest,
            summary=summary,
            records=ordered,
            timings={**timings, "wall_s": timings["units_wall_s"] + timings["outputs_s"]},
            n_computed=len(computed),
            files=_files(result),
        )
        result.timings["wall_s"] = time.perf_counter() - t_start
        pm.run_end(result=result)
    finally:
        if registered is not None:
            sink.close(publish=False)  # a no-op after run_end; else drops the unfinished file
            pm.unregister(registered)
    return result


def _inside_output(out: Path, relative: str) -> Path:
    """``out / relative``, refused when a link inside ``out`` leads it outside.

    The config's path is relative and has no ``..`` (checked by the schema),
    but a folder of it may be a symbolic link that an earlier run, or anyone
    who could write into the output folder, left there.

    Parameters
    ----------
    out : pathlib.Path
        The run's output folder.
    relative : str
        ``logging.rerun.path``.

    Returns
    -------
    pathlib.Path
        The recording's path, ``out / relative``.

    Raises
    ------
    casml.ConfigError
        Naming ``logging.rerun.path`` and where the link leads.
    """
    from casml.errors import ConfigError, ConfigIssue

    path = out / relative
    folder = path.parent.resolve()
    if not folder.is_relative_to(out.resolve()):
        raise ConfigError(
            [
                ConfigIssue(
                    "logging.rerun.path",
                    f"{path.parent} leads to {folder}, outside the output folder {out} (through "
                    "a symbolic link); the recording is written inside the output folder only",
                )
            ],
            source="casml.run",
        )
    return path


# --------------------------------------------------------------------------- signals
@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt in the main thread, as SIGINT does.

    ``timeout``, SLURM and container runtimes stop a job with SIGTERM, whose
    default action ends the process at once: no clean-up, loky workers left
    behind.  Raised as KeyboardInterrupt, it unwinds the run like Ctrl-C (the
    executor stops its workers, the recording's temporary file is dropped,
    the folder's lock is released; finished units stay).  The previous
    handler is restored on exit.  Python delivers signals to the main thread
    only, so from another thread nothing is installed.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        # None: a handler not installed from Python; the default is the best restore
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _arm_links(resolved: Mapping[str, Any], registry: Any, space: Any) -> Any:
    """The robot's links for the recording, from the backend's own kinematics, or None.

    A backend class with ``link_points_for(space)`` (the Nao arm's) says
    whether its states fix a pose; other runs record no links.
    """
    link_points_for = getattr(backend_class(resolved, registry), "link_points_for", None)
    return link_points_for(space) if callable(link_points_for) else None


def _files(result: RunResult) -> dict[str, Any]:
    out = result.output_dir
    return {
        "units_csv": result.csvs[0].name,
        "groups_csv": result.csvs[1].name,
        "figures": [p.relative_to(out).as_posix() for p in result.figures],
        "recording": None if result.recording is None else result.recording.name,
    }


def _timings(computed: Sequence[Mapping[str, Any]], units_s: float, outputs_s: float) -> dict:
    out: dict[str, float] = {"units_wall_s": units_s, "outputs_s": outputs_s}
    out["units_s"] = float(sum(r["timings"].get("total_s", 0.0) for r in computed))
    phases = sorted({p for r in computed for p in r["timings"]})
    for phase in phases or ("total_s",):
        values = [r["timings"][phase] for r in computed if phase in r["timings"]]
        out[f"unit_mean_{phase}"] = float(np.mean(values)) if values else 0.0
    return out


def plan(config: Any, plugin_manager: Any = None) -> list[WorkUnit]:
    """The work units a config would run, without running them.

    Parameters
    ----------
    config : casml.schemas.RunConfig, mapping, str or pathlib.Path
    plugin_manager : casml.hooks.manager.PluginManager, optional
        Default: one built for the call.

    Returns
    -------
    list of casml.experiments.WorkUnit
    """
    pm = plugin_manager if plugin_manager is not None else PluginSpec().build()
    resolved = _load_config(config, pm).model_dump(mode="json")
    kind = pm.registry.load("experiment", resolved["experiment"]["kind"], "experiment.kind")()
    return kind.plan(resolved, pm.registry)


class NotARunFolder(CasmlError, ValueError):
    """A folder :func:`replot` cannot redraw: not a finished casml run (the message names it)."""


def replot(
    run_dir: str | Path,
    *,
    formats: Sequence[str] | None = None,
    plugin_manager: Any = None,
) -> list[Path]:
    """Redraw a finished run's figures from its folder, without recomputing anything.

    The resolved config and its hash come from ``results.json``; the units
    are planned again from that config by the experiment kind, their records
    read (and checked) from ``units/*.json`` and their arrays from
    ``units/*.npz``; the kind's figures are then drawn as at the end of the
    run, into ``run_dir/figures``.  The folder's lock is held meanwhile, so a
    run cannot write into it at the same time.

    Parameters
    ----------
    run_dir : str or pathlib.Path
        The output folder of a finished ``casml run``.
    formats : sequence of str, optional
        File formats of the figures: ``"png"``, ``"svg"``, ``"pdf"``;
        default: the run's own ``figure_formats`` (``png`` for a run
        written before that key existed).
    plugin_manager : casml.hooks.manager.PluginManager, optional
        Where the experiment kind is looked up (a plugin's kind needs its
        plugin).  Default: one built for the call.

    Returns
    -------
    list of pathlib.Path
        The figure files the kind reports (one per figure, the first format).

    Raises
    ------
    NotARunFolder
        Naming ``run_dir``: no readable ``results.json`` of casml, an
        unknown experiment kind, or a unit of the plan missing or damaged.
    """
    import json

    out = Path(run_dir)
    document: Any = None
    try:
        document = json.loads((out / "results.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        problem = "no results.json (run the experiment to the end first: casml run)"
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"results.json is not readable JSON ({exc})"
    else:
        problem = "results.json was not written by casml run (no config and config_hash)"
    if not (
        isinstance(document, dict)
        and isinstance(document.get("config"), dict)
        and isinstance(document.get("config_hash"), str)
        and isinstance((document["config"].get("experiment") or {}).get("kind"), str)
    ):
        raise NotARunFolder(f"{out} is not a finished casml run folder: {problem}")
    resolved: dict[str, Any] = document["config"]
    pm = plugin_manager if plugin_manager is not None else PluginSpec().build()
    kind_name = resolved["experiment"]["kind"]
    try:
        kind: ExperimentKind = pm.registry.load("experiment", kind_name, "experiment.kind")()
        units = kind.plan(resolved, pm.registry)
    except CasmlError as exc:
        raise NotARunFolder(f"{out}: cannot plan its experiment {kind_name!r}: {exc}") from exc
    store = UnitStore(out, document["config_hash"], {})
    with store.lock:
        records = []
        for unit in units:
            record = store.load_record(unit.id)
            if record is None:
                raise NotARunFolder(
                    f"{out} is not a finished casml run folder: unit {unit.id!r} is missing or "
                    f"damaged (units/{unit.id}.json); run the config again to complete it"
                )
            records.append(record)
        summary = kind.summarize(records)
        if formats is None:
            # the run's own formats; png for a run that drew none or predates the key
            formats = resolved.get("figure_formats") or ("png",)
        context = OutputContext(
            out, resolved, list(units), records, summary, store.load_arrays, tuple(formats)
        )
        return list(kind.figures(context))
