"""The ``planning`` experiment kind: plan the units, check them, summarise and replay them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.experiments.base import (
    ExperimentKind,
    OutputContext,
    UnitOutcome,
    WorkUnit,
    backend_from_section,
    replay_trajectories,
)

if TYPE_CHECKING:
    from casml.registry import Registry

from casml.experiments.planning.figures import _returns_figure, _success_figure, _title
from casml.experiments.planning.records import load_planning_unit
from casml.experiments.planning.section import (
    PlanningSection,
    _as_dict,
    _build,
    _variants,
    _width,
    planning_section,
)
from casml.experiments.planning.unit import _UnitRun

__all__ = ["Planning"]


# --------------------------------------------------------------------------- the kind
class Planning(ExperimentKind):
    """Plan in the loop with the learned model, beside the oracle and the baselines."""

    name = "planning"
    Section = PlanningSection
    sections = ("backend", "model")

    # -- configuration ---------------------------------------------------------------
    def section(self, registry: Registry) -> type[PlanningSection]:
        """The section with typed tasks and planners (:func:`planning_section`).

        Parameters
        ----------
        registry : casml.registry.Registry
            The registered tasks and planners.

        Returns
        -------
        type of PlanningSection
            The experiment section with typed ``task`` and ``planners``.
        """
        return planning_section(registry)

    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """The task's and the planners' parameters, checked by their own ``Params``.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated config.
        registry : casml.registry.Registry
            Where the task and the planners are looked up.

        Returns
        -------
        list of (str, str)
            Dotted paths and messages of the problems; empty when there are none.
        """
        from casml.errors import ConfigError
        from casml.experiments.paper import backend_space
        from casml.planning.base import memory_problem

        exp = config.experiment
        problems: list[tuple[str, str]] = []
        try:
            _build(registry, "task", _as_dict(exp.task), "experiment.task")
        except ConfigError as exc:
            problems.extend((i.path, i.message) for i in exc.errors)
        needs_data = False
        backend = config.backend
        space = (
            None if backend is None else backend_space(registry, backend.model_dump(mode="json"))
        )
        for i, entry in enumerate(exp.planners):
            path = f"experiment.planners[{i}].planner"
            try:
                planner = _build(registry, "planner", _as_dict(entry.planner), path)
            except ConfigError as exc:
                problems.extend((issue.path, issue.message) for issue in exc.errors)
                continue
            if space is not None:
                fields = planner.planned_memory(space.state_dim, space.action_dim)[1]
                problem = memory_problem(planner, space.state_dim, space.action_dim)
                if problem is not None:
                    problems.append((f"{path}.{fields[0]}", problem))
            uses = getattr(type(planner), "uses_dynamics", True)
            needs_data |= uses and ("model" in entry.dynamics or type(planner).needs_markov)
        if needs_data and exp.explore_episodes == 0:
            problems.append(
                (
                    "experiment.explore_episodes",
                    "a planner on the model (or value iteration) needs exploration episodes "
                    "to learn from; set explore_episodes >= 1",
                )
            )
        return problems

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``<variant>/s<seed>``, variant by variant.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry
            Where the planners are looked up.

        Returns
        -------
        list of WorkUnit
            The units, variant by variant, seed by seed.
        """
        exp = config["experiment"]
        seed = int(config.get("seed", 0))
        n_seeds = int(exp["n_seeds"])
        w = _width(n_seeds)
        units: list[WorkUnit] = []
        for v, variant in enumerate(_variants(exp, registry)):
            for k in range(n_seeds):
                units.append(
                    WorkUnit(
                        id=f"{variant['label']}/s{k:0{w}d}",
                        index=len(units),
                        kind=self.name,
                        group=variant["label"],
                        seed=seed,
                        sections={
                            "experiment": dict(exp),
                            "backend": dict(config["backend"]),
                            "model": dict(config.get("model") or {}),
                        },
                        data={"variant": v, "seed_index": k, **variant},
                    )
                )
        return units

    def check_units(self, units: Sequence[WorkUnit], registry: Registry) -> None:
        """Build the model, task and planner sections once each, before any work.

        Parameters
        ----------
        units : sequence of WorkUnit
            The run's work units, in plan order.
        registry : casml.registry.Registry
            Where the tasks, planners, models and backends are looked up.
        """
        super().check_units([u for u in units if u.data["on"] == "model"], registry)
        if units:
            _build(registry, "task", units[0].sections["experiment"]["task"], "experiment.task")
        for unit in units:
            path = f"experiment.planners[{unit.data['entry']}].planner"
            _build(registry, "planner", unit.data["planner"], path)

    def space(self, config: Mapping[str, Any], registry: Registry) -> dict[str, Any] | None:
        """The robot's metadata, from a backend built for the purpose.

        Parameters
        ----------
        config : mapping
            The resolved run config.
        registry : casml.registry.Registry
            Where the tasks, planners, models and backends are looked up.

        Returns
        -------
        dict
            :func:`casml.experiments.space_of` of the backend.
        """
        from casml.experiments.paper import space_of

        backend = backend_from_section(config["backend"], registry)
        try:
            return space_of(backend)
        finally:
            backend.close()

    # -- work ------------------------------------------------------------------------
    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Explore, learn, plan every episode, learn its experiences; record each episode.

        Parameters
        ----------
        unit : WorkUnit
            A unit of :meth:`plan`.
        registry : casml.registry.Registry
            Where the backend, model, task and planner are built.

        Returns
        -------
        UnitOutcome
            The record (``episodes``, ``metrics``, ``timings``...) and the
            arrays of :func:`load_planning_unit`.
        """
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            try:
                return _UnitRun(unit, registry).run()
            except Exception as exc:
                exc.add_note(f"in casml work unit {unit.id!r} (experiment {unit.kind})")
                raise

    # -- outputs ---------------------------------------------------------------------
    def replay(
        self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray], observers: Any
    ) -> None:
        """Send the executed episodes (role ``sampled``), the kept plans and the record.

        Each episode whose plans were kept (``experiment.record_plans``) is
        also sent to :func:`~casml.hooks.specs.casml_plans`: its
        executed states and, per control step, the candidate rollouts.

        Parameters
        ----------
        unit : str
            The unit's id.
        record : mapping
            Its record.
        arrays : mapping of str to ndarray
            Its arrays (:func:`load_planning_unit`).
        observers : casml.hooks.manager.PluginManager
            The hook facade.
        """
        data = load_planning_unit(arrays)
        episodes = zip(data["states"], data["actions"], strict=True)
        replay_trajectories(observers, unit, "sampled", episodes)
        position = {int(e): i for i, e in enumerate(data["episode"])}
        for kept in data["plans"]:
            observers.plans(
                unit=unit,
                episode=kept["episode"],
                states=data["states"][position[kept["episode"]]],
                candidates=kept["candidates"],
                returns=kept["returns"],
                best=kept["best"],
            )
        observers.unit_finished(unit=unit, record=dict(record))

    def csv_columns(self) -> tuple[str, ...]:
        """Per-unit CSV columns besides the metrics and timings.

        Returns
        -------
        tuple of str
            Keys of a unit's record, in column order.
        """
        return (
            "unit",
            "group",
            "seed_index",
            "on",
            "complete",
            "n_episodes",
            "n_cases",
            "n_observations",
        )

    def figures(self, context: OutputContext) -> list[Path]:
        """The learning curve and, for a task with success, success rate and final distance.

        ``figures/planning_returns``: the return of every episode, mean over
        the seeds of each variant (a band from the lowest to the highest
        seed), the oracle and the random baseline among them;
        ``figures/planning_success`` (tasks with a success criterion, such as
        reaching): the success rate and the mean final distance of the planned
        episodes per variant.

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The run's config, units, records and stored arrays.

        Returns
        -------
        list of pathlib.Path
            The figures written (their first format).
        """
        if not context.records:
            return []
        curves: dict[str, list[dict[str, Any]]] = {}
        for unit in context.units:
            data = load_planning_unit(context.load_arrays(unit.id))
            curves.setdefault(unit.group, []).append(data)
        fig_dir = context.output_dir / "figures"
        title = _title(context.config)
        paths = [_returns_figure(curves, fig_dir / "planning_returns", title, context.formats)]
        if any(np.isfinite(d["success"]).any() for runs in curves.values() for d in runs):
            paths.append(
                _success_figure(curves, fig_dir / "planning_success", title, context.formats)
            )
        return paths
