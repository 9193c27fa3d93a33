"""The CASML runner: one command per paper experiment, parallel and resumable.

``casml.run(config)`` plans the run's work units (:mod:`casml.experiments`),
skips those already finished in the output folder, fans the others out with
joblib (loky processes by default, a Dask cluster with ``executor.backend:
dask``), stores each finished unit atomically (:mod:`casml.storage`), tells
the observer plugins about it, and finally writes ``results.json``, a CSV of
the units, a CSV of the groups, the paper's figures and (through the built-in
Rerun sink) a Rerun recording.

Examples
--------
>>> import casml                                             # doctest: +SKIP
>>> result = casml.run("configs/paper/fig4.yaml")            # doctest: +SKIP
>>> result.metrics["position"]["mean"]                       # metres  # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import platform
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import CasmlError
from casml.experiments import UnitOutcome, WorkUnit, plan_units, resolve_policy, run_unit
from casml.metrics import METRICS
from casml.storage import UnitStore, atomic_write_json, atomic_write_text, config_hash

__all__ = ["RESULT_KEYS", "RunResult", "load_unit_arrays", "run", "summarize"]

RESULT_KEYS = ("experiment", "backend", "policies", "model", "seed")
"""Config sections that determine a run's results (and its config hash)."""

RERUN_PLUGIN_NAME = "casml-rerun"

_CSV_COLUMNS = (
    "unit",
    "group",
    "radius",
    "instance",
    "complete",
    "attempts",
    "failures",
    "n_cases",
    "n_observations",
    "retained_fraction",
    *METRICS,
    "sample_s",
    "learn_s",
    "approximate_s",
    "total_s",
)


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
        run, metres (the population standard deviation, ``numpy.std``); None
        values when no unit completed.
    groups : dict
        Per group (``"all"``, or ``"r0.001"`` … in a radius sweep) the same
        summary: ``metrics``, ``failures``, ``n_cases``, ``n_units``,
        ``n_complete``, ``radius``, ...
    failures : int
        Incomplete approximation attempts, summed over all units.
    n_incomplete : int
        Units with no complete attempt.
    n_cases : dict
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
    """

    kind: str
    output_dir: Path
    metrics: dict[str, dict[str, float | None]]
    groups: dict[str, dict[str, Any]]
    failures: int
    n_incomplete: int
    n_cases: dict[str, float | None]
    n_units: int
    n_computed: int
    results_json: Path
    csvs: list[Path] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    recording: Path | None = None
    timings: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- config
def _load_config(config: Any, plugin_manager: Any = None) -> Any:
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


def _policies(resolved: Mapping[str, Any]) -> tuple[NDArray, list[NDArray]]:
    section = resolved["policies"]
    policy = resolve_policy(section["policy"])
    train = [resolve_policy(spec) for spec in section.get("train") or []]
    return policy, train


# --------------------------------------------------------------------------- execution
PluginSpec = tuple[bool, tuple[str, ...]]
"""``(load_entrypoints, blocked)``: how a worker process builds its plugin manager."""

_WORKER_MANAGERS: dict[PluginSpec, Any] = {}


def _run_unit_with_plugins(unit: WorkUnit, plugins: PluginSpec) -> UnitOutcome:
    """:func:`run_unit` in a worker process, with the plugins the parent run chose.

    A worker builds its strategies and backends from its process-wide plugin
    manager; this one loads the entry points only if the parent's manager did
    and blocks the same names, so ``PluginManager(load_entrypoints=False)`` (or
    a blocked broken plugin) holds in the workers too.
    """
    from casml.plugins.manager import PluginManager, set_plugin_manager

    manager = _WORKER_MANAGERS.get(plugins)
    if manager is None:
        load_entrypoints, blocked = plugins
        manager = PluginManager(load_entrypoints=load_entrypoints, blocked=blocked)
        _WORKER_MANAGERS[plugins] = manager
    previous = set_plugin_manager(manager)
    try:
        return run_unit(unit)
    finally:
        set_plugin_manager(previous)


def _uses_processes(executor: Mapping[str, Any], n_units: int) -> bool:
    """Whether :func:`_execute` would run ``n_units`` units in other processes."""
    backend = executor.get("backend", "loky")
    n_jobs = int(executor.get("n_jobs", 2))
    if n_units == 0 or backend == "sequential":
        return False
    return not (backend == "loky" and (n_jobs == 1 or n_units == 1))


def _in_process_plugins(pm: Any, resolved: Mapping[str, Any]) -> list[str]:
    """The plugins registered only in this process whose strategies or backend the run uses.

    Worker processes load plugins from their entry points; a plugin given to
    ``PluginManager.register`` exists in this process only.
    """
    origins = {info.name: info.origin for info in pm.list_plugins()}
    owners = []
    model = resolved.get("model") or {}
    for kind, section in model.items():
        name = section.get("name") if isinstance(section, Mapping) else None
        if name is not None and name in pm.strategies.names(kind):
            owners.append(pm.strategies.owner(kind, name))
    backend = (resolved.get("backend") or {}).get("name")
    if backend is not None and backend in pm.backends.names():
        owners.append(pm.backends.spec(backend).plugin)
    return sorted({o for o in owners if origins.get(o) == "registered"})


def _execute(
    units: Sequence[WorkUnit], executor: Mapping[str, Any], plugins: PluginSpec = (True, ())
) -> Iterator[UnitOutcome]:
    """Run units, yielding their outcomes as they finish (in completion order).

    ``plugins`` says how worker processes build their plugin manager.
    """
    if not units:
        return
    backend = executor.get("backend", "loky")
    n_jobs = int(executor.get("n_jobs", 2))
    if not _uses_processes(executor, len(units)):
        for unit in units:
            yield run_unit(unit)
        return
    from joblib import Parallel, delayed, parallel_config

    tasks = (delayed(_run_unit_with_plugins)(unit, plugins) for unit in units)
    if backend == "loky":
        parallel = Parallel(
            n_jobs=min(n_jobs, len(units)),
            backend="loky",
            return_as="generator_unordered",
            batch_size=1,
            pre_dispatch="2*n_jobs",
        )
        yield from parallel(tasks)
    elif backend == "dask":
        address = executor.get("scheduler_address")
        if not address:
            raise CasmlError("executor.backend 'dask' needs executor.scheduler_address")
        try:
            from distributed import Client
        except ImportError as exc:
            raise CasmlError(
                "executor.backend 'dask' needs dask.distributed: pip install 'casml[dask]'"
            ) from exc
        with Client(address, set_as_default=False) as client:
            n_workers = max(1, sum(client.nthreads().values()))
            with parallel_config(backend="dask", client=client):
                parallel = Parallel(
                    n_jobs=n_workers,
                    return_as="generator_unordered",
                    batch_size=1,
                    pre_dispatch="2*n_jobs",
                )
                yield from parallel(tasks)
    else:
        raise CasmlError(f"unknown executor.backend {backend!r}; expected loky, dask or sequential")


def _split(flat: NDArray, lengths: NDArray) -> list[NDArray]:
    return np.split(flat, np.cumsum(lengths)[:-1]) if len(lengths) else []


def load_unit_arrays(arrays: Mapping[str, NDArray]) -> dict[str, Any]:
    """Unpack a unit's stored arrays into trajectories.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        A unit's arrays (:class:`casml.experiments.UnitOutcome`).

    Returns
    -------
    dict
        ``sampled``: list of (states (n_steps_k + 1, state_dim), actions
        (n_steps_k, action_dim)); ``reference``: ndarray of shape
        (n_reference, n_steps + 1, state_dim) (the sampled states when the
        reference is the training set); ``approximated``: ndarray of shape
        (n_steps + 1, state_dim) or None; ``candidates``:
        :class:`casml.SuccessorsBatch` or None; ``failures``: list of (step,
        state); ``actions``.
    """
    from casml.successors import SuccessorsBatch

    train = _split(arrays["train_actions"], arrays["train_lengths"])
    states = _split(arrays["sampled_states"], arrays["sampled_lengths"])
    sampled = [(s, train[int(p)]) for s, p in zip(states, arrays["sampled_policy"], strict=True)]
    reference = np.asarray(arrays["reference"]) if "reference" in arrays else np.stack(states)
    approx = arrays["approximated"]
    candidates = None
    if len(approx) and "cand_offsets" in arrays:
        candidates = SuccessorsBatch(
            arrays["cand_states"],
            arrays["cand_probs"],
            arrays["cand_log_likelihoods"],
            arrays["cand_cases"].astype(np.intp),
            arrays["cand_offsets"].astype(np.intp),
        )
    return {
        "actions": arrays["actions"],
        "sampled": sampled,
        "reference": reference,
        "reference_is_sampled": "reference" not in arrays,
        "approximated": approx if len(approx) else None,
        "candidates": candidates,
        "failures": list(zip(arrays["failure_steps"], arrays["failure_states"], strict=True)),
    }


def _notify(pm: Any, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray]) -> None:
    """Replay one finished unit through the observer hooks."""
    data = load_unit_arrays(arrays)
    for k, (states, actions) in enumerate(data["sampled"]):
        pm.trajectory(
            unit=unit, role="sampled", index=k, states=states, actions=actions, candidates=None
        )
    if not data["reference_is_sampled"]:
        for k, states in enumerate(data["reference"]):
            pm.trajectory(
                unit=unit,
                role="reference",
                index=k,
                states=states,
                actions=data["actions"],
                candidates=None,
            )
    for attempt, (step, state) in enumerate(data["failures"]):
        pm.prediction_failure(unit=unit, attempt=attempt, step=int(step), state=state)
    if data["approximated"] is not None:
        pm.trajectory(
            unit=unit,
            role="approximated",
            index=0,
            states=data["approximated"],
            actions=data["actions"],
            candidates=data["candidates"],
        )
    pm.unit_finished(unit=unit, record=dict(record))


# --------------------------------------------------------------------------- summaries
def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not len(values):
        return {"mean": None, "std": None}
    a = np.asarray(values, dtype=float)
    return {"mean": float(np.mean(a)), "std": float(np.std(a))}


def _summary(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    complete = [r for r in records if r["complete"]]
    return {
        "n_units": len(records),
        "n_complete": len(complete),
        "n_incomplete": len(records) - len(complete),
        "failures": int(sum(r["failures"] for r in records)),
        "failures_per_unit": _stats([r["failures"] for r in records]),
        "n_cases": _stats([r["n_cases"] for r in records]),
        "retained_fraction": _stats([r["retained_fraction"] for r in records]),
        "metrics": {m: _stats([r["metrics"][m] for r in complete]) for m in METRICS},
    }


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
        incomplete attempts), ``failures_per_unit``, ``n_cases``,
        ``retained_fraction`` and ``metrics``, each statistic ``{"mean",
        "std"}`` over the units (metrics: over the complete units; std is
        ``numpy.std``, ddof 0), metres.
    """
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for record in records:
        groups.setdefault(record["group"], []).append(record)
    out = {}
    for label, members in groups.items():
        out[label] = {"radius": members[0].get("radius"), **_summary(members)}
    return {"all": _summary(records), "groups": out}


def _versions(backend: str) -> dict[str, str]:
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


def _write_csvs(out: Path, kind: str, records: Sequence[Mapping[str, Any]], summary: dict) -> list:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=_CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for r in records:
        row = {k: r.get(k) for k in _CSV_COLUMNS if k in r}
        row.update({m: (r["metrics"] or {}).get(m) for m in METRICS})
        row.update(r["timings"])
        row["radius"] = "" if r.get("radius") is None else r["radius"]
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    units_csv = out / f"{kind}.csv"
    atomic_write_text(units_csv, buffer.getvalue())

    buffer = io.StringIO()
    columns = [
        "group",
        "radius",
        "n_units",
        "n_complete",
        "failures",
        "n_cases_mean",
        "n_cases_std",
        "retained_fraction_mean",
    ]
    columns += [f"{m}_{s}" for m in METRICS for s in ("mean", "std")]
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for label, g in summary["groups"].items():
        row = {
            "group": label,
            "radius": g["radius"],
            "n_units": g["n_units"],
            "n_complete": g["n_complete"],
            "failures": g["failures"],
            "n_cases_mean": g["n_cases"]["mean"],
            "n_cases_std": g["n_cases"]["std"],
            "retained_fraction_mean": g["retained_fraction"]["mean"],
        }
        for m in METRICS:
            row[f"{m}_mean"] = g["metrics"][m]["mean"]
            row[f"{m}_std"] = g["metrics"][m]["std"]
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    groups_csv = out / f"{kind}_groups.csv"
    atomic_write_text(groups_csv, buffer.getvalue())
    return [units_csv, groups_csv]


def _figures(
    out: Path,
    kind: str,
    backend: str,
    store: UnitStore,
    units: Sequence[WorkUnit],
    records: Sequence[Mapping[str, Any]],
    summary: dict,
) -> list[Path]:
    from casml import figures

    fig_dir = out / "figures"
    tag = f"{backend}, {len(units)} units"
    paths: list[Path] = []
    if kind in ("approximation", "generalization"):
        references: list[NDArray] = []
        approximations: list[NDArray] = []
        for unit, record in zip(units, records, strict=True):
            data = load_unit_arrays(store.load_arrays(unit.id))
            if kind == "approximation" or not references:
                references.extend(data["reference"])
            if record["complete"]:
                approximations.append(data["approximated"])
        ref = np.stack(references)
        app = np.stack(approximations) if approximations else np.empty((0, *ref.shape[1:]))
        metrics = summary["all"]["metrics"]
        if kind == "approximation":
            paths.append(
                figures.metrics_bar(
                    metrics, fig_dir / "fig4a_metrics.png", title=f"Approximation error ({tag})"
                )
            )
            paths.append(
                figures.trajectory_comparison(
                    ref,
                    app,
                    fig_dir / "fig4b_trajectory.png",
                    title=f"Sampled vs approximated trajectory ({tag})",
                )
            )
        else:
            paths.append(
                figures.deviation_plot(
                    ref,
                    app,
                    fig_dir / "fig6_deviation.png",
                    title=f"Unseen policy: simulator vs model ({tag})",
                )
            )
            paths.append(
                figures.metrics_bar(
                    metrics, fig_dir / "fig7_metrics.png", title=f"Generalization error ({tag})"
                )
            )
    elif kind == "radius_sweep":
        groups = list(summary["groups"].values())
        radii = [g["radius"] for g in groups]
        paths.append(
            figures.metrics_vs_radius(
                radii,
                [g["metrics"] for g in groups],
                fig_dir / "fig5a_metrics_vs_radius.png",
                title=f"Accuracy vs radius ({tag})",
            )
        )
        paths.append(
            figures.failures_cases_vs_radius(
                radii,
                [g["failures"] for g in groups],
                [g["n_cases"]["mean"] for g in groups],
                [g["n_cases"]["std"] for g in groups],
                fig_dir / "fig5b_failures_cases.png",
                title=f"Failures and cases vs radius ({tag})",
            )
        )
    return paths


# --------------------------------------------------------------------------- run
def _progress(total: int, initial: int, kind: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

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
    plugin_manager : casml.plugins.manager.PluginManager, optional
        The plugins of the run: they validate the config, build the model's
        strategies and the backend, and observe the run.  It is the
        process-wide manager (:func:`casml.plugins.manager.set_plugin_manager`)
        while the run lasts, and the previous one is restored afterwards.
        Default: the process-wide one.

    Returns
    -------
    RunResult

    Raises
    ------
    casml.ConfigError
        For an invalid config.
    casml.CasmlError
        When the output folder holds units of a different config, or the
        executor is misconfigured.

    Warns
    -----
    UserWarning
        When the config uses a strategy or backend of a plugin registered
        with ``plugin_manager.register`` (not installed as an entry point)
        and the executor would use other processes: worker processes cannot
        see such a plugin, so the units run one after another in this process.

    Notes
    -----
    Worker processes (``executor.backend`` ``loky`` or ``dask``) build their
    own plugin manager from the entry points, loading them only if
    ``plugin_manager`` did and blocking the same names.

    The output folder holds ``run.json`` (config hash), ``units/`` (one
    ``.json`` + ``.npz`` per finished unit), ``results.json``,
    ``<kind>.csv`` (one row per unit), ``<kind>_groups.csv`` (one row per
    group), ``figures/*.png`` and ``recording.rrd``.  Running the same
    command again computes only the units that are missing.
    """
    from casml.plugins.manager import get_plugin_manager, set_plugin_manager

    if plugin_manager is None:
        return _run(config, output_dir, quiet, get_plugin_manager())
    # the model's strategies and the backend come from the process-wide registries,
    # so the manager given is that one for as long as the run lasts
    previous = set_plugin_manager(plugin_manager)
    try:
        return _run(config, output_dir, quiet, plugin_manager)
    finally:
        set_plugin_manager(previous)


def _run(config: Any, output_dir: str | Path | None, quiet: bool, pm: Any) -> RunResult:
    """:func:`run` with ``pm`` the process-wide plugin manager."""
    t_start = time.perf_counter()
    cfg = _load_config(config, pm)
    resolved = cfg.model_dump(mode="json")
    kind = resolved["experiment"]["kind"]
    if output_dir is not None:
        from casml.errors import ConfigError, ConfigIssue
        from casml.schemas.run import output_problem

        problem = output_problem(output_dir)
        if problem is not None:
            raise ConfigError([ConfigIssue("output_dir", problem[1])], source="casml.run")
    out = Path(output_dir if output_dir is not None else resolved["output"])
    policy, train = _policies(resolved)
    units = plan_units(resolved, policy, train)
    _check_model_sections(units)
    relevant = {k: resolved[k] for k in RESULT_KEYS}
    digest = config_hash(relevant, [policy, *train])
    store = UnitStore(out, digest, relevant)
    store.open()

    rerun_cfg = resolved["logging"]["rerun"]
    recording = None
    registered = None
    if rerun_cfg["enabled"]:
        from casml.plugins.rerun_sink import RerunSink

        recording = out / rerun_cfg["path"]
        sink = RerunSink(recording, connect=rerun_cfg.get("connect"))
        registered = pm.register(sink, RERUN_PLUGIN_NAME)
    try:
        ids = [u.id for u in units]
        pm.run_start(config=cfg, output_dir=out, units=ids)
        records: dict[str, dict[str, Any]] = {}
        for unit in units:
            record = store.load_record(unit.id)
            if record is not None:
                records[unit.id] = record
                _notify(pm, unit.id, record, store.load_arrays(unit.id))
        todo = [u for u in units if u.id not in records]
        executor = _executor_for(pm, resolved, len(todo))
        show = bool(resolved["logging"].get("progress", True)) and not quiet
        failures = sum(r["failures"] for r in records.values())
        computed: list[dict[str, Any]] = []
        with _progress(len(units), len(records), kind, show) as bar:
            bar.set_postfix(failures=failures)
            plugins = (pm.load_entrypoints, pm.blocked)
            for outcome in _execute(todo, executor, plugins):
                record = outcome.record
                store.write(record["unit"], record, outcome.arrays)
                record = {**record, "config_hash": digest}
                records[record["unit"]] = record
                computed.append(record)
                _notify(pm, record["unit"], record, outcome.arrays)
                failures += record["failures"]
                bar.set_postfix(failures=failures)
                bar.update()
        ordered = [records[i] for i in ids]
        summary = summarize(ordered)
        t_units = time.perf_counter()
        csvs = _write_csvs(out, kind, ordered, summary)
        figs = _figures(out, kind, resolved["backend"]["name"], store, units, ordered, summary)
        timings = _timings(computed, t_units - t_start, time.perf_counter() - t_units)
        results_json = out / "results.json"
        result = RunResult(
            kind=kind,
            output_dir=out,
            metrics=summary["all"]["metrics"],
            groups=summary["groups"],
            failures=summary["all"]["failures"],
            n_incomplete=summary["all"]["n_incomplete"],
            n_cases=summary["all"]["n_cases"],
            n_units=len(units),
            n_computed=len(computed),
            results_json=results_json,
            csvs=csvs,
            figures=figs,
            recording=recording,
            timings=timings,
        )
        _write_results(result, resolved, digest, summary, ordered)
        result.timings["wall_s"] = time.perf_counter() - t_start
        pm.run_end(result=result)
    finally:
        if registered is not None:
            sink.close(publish=False)  # a no-op after run_end; else drops the unfinished file
            pm.unregister(registered)
    return result


def _executor_for(pm: Any, resolved: Mapping[str, Any], n_units: int) -> Mapping[str, Any]:
    """The executor section, made sequential if a plugin the run needs exists in-process only."""
    executor = resolved["executor"]
    if not _uses_processes(executor, n_units):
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


def _check_model_sections(units: Sequence[WorkUnit]) -> None:
    """Validate each distinct model section once, before any work is fanned out."""
    from casml.model import CASML

    seen: set[str] = set()
    for unit in units:
        key = repr(unit.model)
        if key not in seen:
            seen.add(key)
            CASML.from_config(unit.model)


def _timings(computed: Sequence[Mapping[str, Any]], units_s: float, outputs_s: float) -> dict:
    phases = ("sample_s", "learn_s", "approximate_s", "total_s")
    out: dict[str, float] = {"units_wall_s": units_s, "outputs_s": outputs_s}
    out["units_s"] = float(sum(r["timings"]["total_s"] for r in computed))
    for phase in phases:
        values = [r["timings"][phase] for r in computed]
        out[f"unit_mean_{phase}"] = float(np.mean(values)) if values else 0.0
    return out


def _write_results(
    result: RunResult, resolved: dict, digest: str, summary: dict, records: Sequence[dict]
) -> None:
    out = result.output_dir
    document = {
        "experiment": result.kind,
        "backend": resolved["backend"]["name"],
        "units": "metres (metrics), counts (failures, cases), seconds (timings)",
        "metrics": summary["all"]["metrics"],
        "failures": summary["all"]["failures"],
        "n_incomplete": summary["all"]["n_incomplete"],
        "n_cases": summary["all"]["n_cases"],
        "retained_fraction": summary["all"]["retained_fraction"],
        "n_units": result.n_units,
        "n_complete": summary["all"]["n_complete"],
        "groups": summary["groups"],
        "timings": {
            **result.timings,
            "wall_s": result.timings["units_wall_s"] + result.timings["outputs_s"],
        },
        "n_computed": result.n_computed,
        "config_hash": digest,
        "seed_rule": "unit streams are np.random.SeedSequence(seed, spawn_key=(stream, "
        "instance)) / (stream, radius_index, instance); see casml.experiments",
        "config": resolved,
        "versions": _versions(resolved["backend"]["name"]),
        "files": {
            "units_csv": result.csvs[0].name,
            "groups_csv": result.csvs[1].name,
            "figures": [p.relative_to(out).as_posix() for p in result.figures],
            "recording": None if result.recording is None else result.recording.name,
            "units": [f"units/{r['unit']}.json" for r in records],
        },
    }
    atomic_write_json(result.results_json, document)
