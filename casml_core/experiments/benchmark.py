"""The ``benchmark`` experiment: one planner through every model, beside the oracle and random.

A ``planning`` run (:mod:`casml.experiments.planning`) plans through one
model; a benchmark plans the same episodes through each model of
``experiment.models`` (model sections, as in ``compare``), so that the
planner is the only thing held fixed and the model the only thing varied.
Its units are ``<planner>/<model label>/s<seed>`` for the model variants
(``cem/casml_plus/s00``), ``<planner>/oracle/s<seed>`` and the baselines'
``random/s<seed>``; each runs exactly as a planning unit does (the same
seeding rule: seed ``k`` of every variant plays the same episodes, and
every model of seed ``k`` explores with the same random actions).

The results are return against environment steps
(:mod:`casml.experiments.benchmark_results`):
``figures/benchmark_curve``, the return of each episode at the number of
environment steps taken when it ended, mean over the seeds with a band
from the lowest to the highest seed; ``benchmark_table.md``, per variant:
environment steps until an episode reached ``experiment.threshold`` (mean
over the seeds that reached it, and how many did), the final return (mean
of the last ``final_episodes`` episodes), the mean return of the episodes
from index ``after_episode`` on, the success rate (reach) and the median
planning time per control step.  Each unit's record carries them as
metrics (:func:`casml.experiments.benchmark_results.benchmark_metrics`), so
``results.json`` and ``benchmark_groups.csv`` hold them per variant.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

from pydantic import Field

from casml.experiments.base import OutputContext, UnitOutcome, WorkUnit
from casml.experiments.compare import model_labels, model_list_problems
from casml.experiments.planning.kind import Planning
from casml.experiments.planning.section import (
    PlanningSection,
    _variants,
    _width,
    planning_section,
)
from casml.schemas.sections import ConfigFloat, ConfigInt

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = ["Benchmark", "BenchmarkSection"]

_OWN_FIELDS = ("kind", "models", "labels", "threshold", "final_episodes", "after_episode")


class BenchmarkSection(PlanningSection):
    """One planner through every model on one task, beside the oracle and random (a benchmark)."""

    kind: Literal["benchmark"] = Field(description="Experiment type: 'benchmark'.")  # type: ignore[assignment]
    models: list[dict[str, Any]] = Field(
        min_length=1,
        max_length=50,
        description="The models every planner on 'model' plans through: model sections "
        "{name: ..., ...parameters}, validated as the top-level model section is (1 to 50).",
    )
    labels: list[str] | None = Field(
        None,
        description="Names of the models in units, tables and figures, one per model "
        "(letters, digits, _ . + -, not starting with .; at most 40 characters); null: their "
        "names, a repeated one numbered (casml, casml-2).",
    )
    threshold: ConfigFloat = Field(
        description="The return an episode must reach for the table's 'steps to threshold' "
        "(environment steps taken when the first such episode ended), in the task's units."
    )
    final_episodes: ConfigInt = Field(
        3,
        ge=1,
        le=10_000,
        description="The table's final return is the mean return of this many last episodes.",
    )
    after_episode: ConfigInt = Field(
        0,
        ge=0,
        description="The table's 'return after' is the mean return of the episodes from "
        "this index on, counted over exploration and planning (Pendulum: 3, the episodes "
        "after the first 600 transitions); the oracle and random play the same episodes.",
    )


def benchmark_section(registry: Registry) -> type[PlanningSection]:
    """The ``benchmark`` section with typed ``task`` and ``planners[].planner``.

    Parameters
    ----------
    registry : casml.registry.Registry
        The registered tasks and planners (with their plugins).

    Returns
    -------
    type of PlanningSection
        :func:`casml.experiments.planning.planning_section`'s typed section
        with the benchmark's own fields (:class:`BenchmarkSection`'s), or
        :class:`BenchmarkSection` itself when no task or no planner is registered.
    """
    from pydantic import create_model

    from casml.schemas.run import PUBLIC_MODULE

    typed = planning_section(registry)
    if typed is PlanningSection:
        return BenchmarkSection
    own: dict[str, Any] = {
        name: (BenchmarkSection.model_fields[name].annotation, BenchmarkSection.model_fields[name])
        for name in _OWN_FIELDS
    }
    section = create_model(
        "BenchmarkSection",
        __base__=typed,
        __doc__=BenchmarkSection.__doc__,
        __module__=PUBLIC_MODULE,
        **own,
    )
    return cast("type[PlanningSection]", section)


class Benchmark(Planning):
    """Plan through every model with one planner, beside the oracle and the baselines."""

    name = "benchmark"
    Section = BenchmarkSection  # type: ignore[assignment]
    sections = ("backend",)  # type: ignore[assignment]

    def section(self, registry: Registry) -> type[PlanningSection]:
        """The section with typed tasks and planners (:func:`benchmark_section`).

        Parameters
        ----------
        registry : casml.registry.Registry
            The registered tasks and planners.

        Returns
        -------
        type of PlanningSection
            The experiment section.
        """
        return benchmark_section(registry)

    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """The planning checks, every model section, and the labels.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated config.
        registry : casml.registry.Registry
            Where the models, tasks and planners are looked up.

        Returns
        -------
        list of (str, str)
            Dotted paths and messages of the problems; empty when there are none.
        """
        problems = super().check_config(config, registry)
        exp = config.experiment
        if "model" in config.model_fields_set:
            problems.append(
                (
                    "model",
                    "the experiment kind 'benchmark' takes its models from experiment.models; "
                    "remove the top-level model section",
                )
            )
        problems += model_list_problems(exp.models, exp.labels, registry)
        labels = model_labels(exp.models, exp.labels)
        reserved = sorted(set(labels) & {"oracle", "none"})
        if len(set(labels)) != len(labels) or reserved:
            problems.append(
                ("experiment.labels", f"labels must differ and not be 'oracle', got {labels}")
            )
        return problems

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``<variant>/s<seed>``: each planner on each model, on the oracle, baselines.

        Parameters
        ----------
        config : mapping
            The resolved run config.
        registry : casml.registry.Registry
            Where the planners and models are looked up.

        Returns
        -------
        list of WorkUnit
            Variant by variant (a planner's models in ``experiment.models``
            order, then its oracle), seed by seed; a model unit's
            ``sections["model"]`` is its model's section with every default
            filled in.
        """
        from casml.schemas.run import model_section

        exp = config["experiment"]
        models = [
            model_section(m.get("name", "casml"), registry)
            .model_validate(m)
            .model_dump(mode="json")
            for m in exp["models"]
        ]
        labels = model_labels(exp["models"], exp.get("labels"))
        seed = int(config.get("seed", 0))
        n_seeds = int(exp["n_seeds"])
        w = _width(n_seeds)
        variants: list[tuple[dict[str, Any], dict[str, Any]]] = []
        for variant in _variants(exp, registry):
            if variant["on"] != "model":
                variants.append((variant, {}))
                continue
            base = variant["label"].rsplit("/", 1)[0]
            for label, section in zip(labels, models, strict=True):
                variants.append(({**variant, "label": f"{base}/{label}"}, section))
        units: list[WorkUnit] = []
        for v, (variant, section) in enumerate(variants):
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
                            "model": section,
                        },
                        data={"variant": v, "seed_index": k, **variant},
                    )
                )
        return units

    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Run the unit as a planning unit, then add the benchmark's metrics to its record.

        Parameters
        ----------
        unit : WorkUnit
            A unit of :meth:`plan`.
        registry : casml.registry.Registry
            Where the backend, model, task and planner are built.

        Returns
        -------
        UnitOutcome
            The planning unit's record and arrays; ``metrics`` also holds
            :func:`~casml.experiments.benchmark_results.benchmark_metrics`.
        """
        from casml.experiments.benchmark_results import benchmark_metrics

        outcome = super().run_unit(unit, registry)
        outcome.record["metrics"].update(
            benchmark_metrics(outcome.record["episodes"], unit.sections["experiment"])
        )
        return outcome

    def figures(self, context: OutputContext) -> list[Path]:
        """The planning figures, the learning curve against steps, and the results table.

        ``figures/benchmark_curve``: return against environment steps per
        variant with seed bands; ``benchmark_table.md``
        in the run folder (:func:`casml.experiments.benchmark_results.write_table`).

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The run's config, units, records and stored arrays.

        Returns
        -------
        list of pathlib.Path
            The files written (figures in their first format, then the tables).
        """
        from casml.experiments.benchmark_results import curves_of, steps_figure, write_table

        if not context.records:
            return []
        paths = super().figures(context)
        curves = curves_of(context)
        exp = context.config["experiment"]
        title = f"{exp.get('task', {}).get('name', '')} on {_robot(context.config)}"
        paths.append(
            steps_figure(
                curves, context.output_dir / "figures" / "benchmark_curve", title, context.formats
            )
        )
        paths.append(write_table(context.summary, exp, context.output_dir))
        return paths


def _robot(config: Mapping[str, Any]) -> str:
    backend = config.get("backend") or {}
    robot = str(backend.get("id") or backend.get("name", ""))
    control = backend.get("control")
    return f"{robot}, {control} control" if control else robot
