"""Fan work units out: in this process, over loky processes, or on a Dask cluster.

Only plain data crosses a process boundary: a :class:`casml.experiments.WorkUnit`
and a :class:`PluginSpec` saying how a worker builds its plugins.  A worker
builds one plugin manager per spec (cached for the worker's life), looks up
the unit's experiment kind in that manager's registry and runs the unit; no
process-wide state is swapped, so runs in two threads with different
managers do not see each other's plugins.

A loky worker dies with the process that started it: each worker runs a
daemon thread (:func:`exit_with_parent`) that ends the worker within half a
second of its parent's death, however the parent ended (SIGKILL, a crash),
so no orphaned worker stays behind holding memory.  (``PR_SET_PDEATHSIG``
would be immediate, but on Linux it fires when the parent *thread* that
started the worker exits, and loky may start workers from a helper thread or
a run may be started from one.)
"""

from __future__ import annotations

import os
import threading
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from casml.errors import CasmlError
from casml.experiments.base import UnitOutcome, WorkUnit

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = ["PluginSpec", "execute", "exit_with_parent", "run_unit", "uses_processes"]

ORPHAN_EXIT_CODE = 70
"""Exit status of a worker whose parent died (``EX_SOFTWARE``): nobody reads it but ps."""

_WATCH_INTERVAL = 0.5
""":func:`exit_with_parent`'s polling period, seconds."""


@dataclass(frozen=True)
class PluginSpec:
    """How a worker process builds the plugin manager of the run that sent it a unit.

    Parameters
    ----------
    load_entrypoints : bool
        Load the installed entry points (as the run's manager did).
    blocked : tuple of str
        Plugin names to block.
    factory : str
        ``"module:callable"`` of the plugin host: called with
        ``load_entrypoints`` and ``blocked``, it returns an object with a
        ``registry`` (default: :class:`casml.hooks.manager.PluginManager`).
    """

    load_entrypoints: bool = True
    blocked: tuple[str, ...] = ()
    factory: str = "casml.hooks.manager:PluginManager"

    def build(self) -> Any:
        """A new plugin host (manager) as this spec describes."""
        from casml.registry import load_target

        return load_target(self.factory)(
            load_entrypoints=self.load_entrypoints, blocked=self.blocked
        )


_WORKER_REGISTRIES: dict[PluginSpec, Registry] = {}


def _worker_registry(spec: PluginSpec) -> Registry:
    """The registry of a worker's manager for ``spec``, built once per worker process."""
    registry = _WORKER_REGISTRIES.get(spec)
    if registry is None:
        registry = _WORKER_REGISTRIES[spec] = spec.build().registry
    return registry


def run_unit(unit: WorkUnit, registry: Registry) -> UnitOutcome:
    """Run one unit with the experiment kind ``registry`` holds under ``unit.kind``.

    Parameters
    ----------
    unit : casml.experiments.WorkUnit
    registry : casml.registry.Registry

    Returns
    -------
    casml.experiments.UnitOutcome
    """
    kind = registry.load("experiment", unit.kind, "experiment.kind")()
    return kind.run_unit(unit, registry)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, another user's
    return True


def exit_with_parent(parent: int) -> None:
    """End this process (``os._exit``) when its parent ends; the loky workers' initializer.

    Starts a daemon thread that polls :func:`os.getppid` every half second:
    a process whose parent ends is given another parent (init, or a
    subreaper), so a changed value means the run that started this worker is
    gone and nobody will read its results.  A worker started after its
    parent died ends at once.

    Parameters
    ----------
    parent : int
        PID of the process that started the worker (the run's).
    """
    started_by = os.getppid()
    if started_by != parent and not _alive(parent):
        os._exit(ORPHAN_EXIT_CODE)

    def watch() -> None:
        while True:
            time.sleep(_WATCH_INTERVAL)
            if os.getppid() != started_by:
                os._exit(ORPHAN_EXIT_CODE)

    threading.Thread(target=watch, name="casml-exit-with-parent", daemon=True).start()


_Caught = tuple[str, type[Warning], str, int]
"""A warning a worker caught: message, category, file name, line number."""


def _run_in_worker(unit: WorkUnit, spec: PluginSpec) -> tuple[UnitOutcome, list[_Caught]]:
    """Run a unit in a worker process, with the warnings it issued (shown by the parent)."""
    with warnings.catch_warnings(record=True) as caught:
        outcome = run_unit(unit, _worker_registry(spec))
    return outcome, [(str(w.message), w.category, w.filename, w.lineno) for w in caught]


def _reissue(results: Iterator[tuple[UnitOutcome, list[_Caught]]]) -> Iterator[UnitOutcome]:
    """Issue the workers' warnings in this process, where the run's handler shows them.

    A worker's own ``warnings.showwarning`` would print them raw to its
    stderr, with the source line (``casml run`` shows one ``casml: warning:``
    line instead).
    """
    for outcome, caught in results:
        for message, category, filename, lineno in caught:
            warnings.warn_explicit(message, category, filename, lineno)
        yield outcome


def uses_processes(executor: Mapping[str, Any], n_units: int) -> bool:
    """Whether :func:`execute` would run ``n_units`` units in other processes.

    Parameters
    ----------
    executor : mapping
        The resolved ``executor`` section.
    n_units : int

    Returns
    -------
    bool
    """
    backend = executor.get("backend", "loky")
    n_jobs = int(executor.get("n_jobs", 2))
    if n_units == 0 or backend == "sequential":
        return False
    return not (backend == "loky" and (n_jobs == 1 or n_units == 1))


def execute(
    units: Sequence[WorkUnit],
    executor: Mapping[str, Any],
    registry: Registry,
    plugins: PluginSpec,
) -> Iterator[UnitOutcome]:
    """Run units, yielding their outcomes as they finish (in completion order).

    Parameters
    ----------
    units : sequence of casml.experiments.WorkUnit
    executor : mapping
        The resolved ``executor`` section (``backend``, ``n_jobs``,
        ``scheduler_address``).
    registry : casml.registry.Registry
        The run's registry, used for units run in this process.
    plugins : PluginSpec
        How worker processes build theirs.

    Yields
    ------
    casml.experiments.UnitOutcome
    """
    if not units:
        return
    backend = executor.get("backend", "loky")
    n_jobs = int(executor.get("n_jobs", 2))
    if not uses_processes(executor, len(units)):
        for unit in units:
            yield run_unit(unit, registry)
        return
    from joblib import Parallel, delayed, parallel_config

    tasks = (delayed(_run_in_worker)(unit, plugins) for unit in units)
    if backend == "loky":
        if n_jobs < 1:  # -1: one per core, as joblib's; never more workers than units
            n_jobs = os.cpu_count() or 1
        parallel = Parallel(
            n_jobs=min(n_jobs, len(units)),
            backend="loky",
            return_as="generator_unordered",
            batch_size=1,
            pre_dispatch="2*n_jobs",
            # joblib passes it to loky's executor: run in every worker as it starts
            initializer=exit_with_parent,
            initargs=(os.getpid(),),
        )
        yield from _reissue(parallel(tasks))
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
                yield from _reissue(parallel(tasks))
    else:
        raise CasmlError(f"unknown executor.backend {backend!r}; expected loky, dask or sequential")
