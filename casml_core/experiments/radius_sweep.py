"""The ``radius_sweep`` experiment: the approximation experiment per retrieval radius (Figure 5).

Units ``r<radius>/i<instance>``: the approximation unit for every radius of
``experiment.radii``, which replaces ``model.retrieval.radius``.  The units
of one instance share their training samples (a paired design); the plan is
instance-major, so a process that runs neighbouring units reuses them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field

from casml.errors import ConfigError, ConfigIssue
from casml.experiments.base import OutputContext, WorkUnit
from casml.experiments.paper import (
    MAX_ATTEMPTS,
    N_REFERENCE,
    N_TRAIN,
    PaperExperiment,
    n_instances_field,
    width,
)
from casml.schemas.sections import ConfigInt, ConfigIntOrNone, Section, strict_scalars

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = ["RadiusSweep", "RadiusSweepSection"]

_RADIUS = strict_scalars(Annotated[float, Field(gt=0, allow_inf_nan=False)])


class RadiusSweepSection(Section):
    """The approximation experiment once per retrieval radius (paper, Figure 5)."""

    kind: Literal["radius_sweep"] = Field(description="Experiment type: 'radius_sweep'.")
    radii: list[_RADIUS] = Field(  # type: ignore[valid-type]
        min_length=1,
        max_length=1_000,
        description="Retrieval radii to sweep, in the state's units (metres for the Nao arm; "
        "each > 0, 1 to 1,000 of them); each replaces model.retrieval.radius in turn.",
    )
    n_instances: ConfigInt = n_instances_field("Model instances per radius")
    n_train: ConfigInt = N_TRAIN
    n_reference: ConfigIntOrNone = N_REFERENCE
    max_attempts: ConfigInt = MAX_ATTEMPTS


def _label(radius: float) -> str:
    return f"r{radius:g}"


class RadiusSweep(PaperExperiment):
    """The paper's Figure 5: accuracy, failures and cases against the retrieval radius."""

    name = "radius_sweep"
    Section = RadiusSweepSection

    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """The paper kinds' checks, and a model whose retrieval has a radius.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated config.
        registry : casml.registry.Registry
            The registry the run (or the config) uses.

        Returns
        -------
        list of (str, str)
            Dotted paths and messages; empty when the config fits.
        """
        problems = super().check_config(config, registry)
        retrieval = getattr(config.model, "retrieval", None)
        if retrieval is None:
            problems.append(
                (
                    "model.name",
                    "a radius_sweep sweeps model.retrieval.radius, but the model "
                    f"{getattr(config.model, 'name', '?')!r} has no retrieval",
                )
            )
        elif "radius" not in type(retrieval).model_fields:
            problems.append(
                (
                    "model.retrieval.name",
                    "a radius_sweep experiment sweeps model.retrieval.radius, but the "
                    f"{retrieval.name!r} retrieval has no radius",
                )
            )
        return problems

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``r<radius>/i<instance>``, instance-major.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry
            The registry the run (or the config) uses.

        Returns
        -------
        list of WorkUnit
            In reporting order.
        """
        policy, _ = self.resolve_policies(config, registry)
        exp = config["experiment"]
        radii = [float(r) for r in exp["radii"]]
        labels = [_label(r) for r in radii]
        if len(set(labels)) != len(labels):
            raise ConfigError([ConfigIssue("experiment.radii", f"radii must differ, got {radii}")])
        model = dict(config.get("model") or {})
        retrieval = model.get("retrieval") or {"name": "radius"}
        if isinstance(retrieval, str):
            retrieval = {"name": retrieval}
        n = int(exp["n_instances"])
        w = width(n)
        units: list[WorkUnit] = []
        for i in range(n):
            for g, (radius, label) in enumerate(zip(radii, labels, strict=True)):
                units.append(
                    self.unit(
                        config,
                        id=f"{label}/i{i:0{w}d}",
                        index=len(units),
                        group=label,
                        group_index=g,
                        instance=i,
                        radius=radius,
                        model={**model, "retrieval": {**retrieval, "radius": radius}},
                        policy=policy,
                    )
                )
        return units

    def figures(self, context: OutputContext) -> list[Path]:
        """Figure 5(a), the metrics against the radius, and 5(b), failures and cases.

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The finished run's units, records, summary and arrays.

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        from casml.experiments.approximation import figure_space, policy_label
        from casml.reports import figures

        fig_dir = context.output_dir / "figures"
        backend = context.config["backend"]["name"]
        units = figure_space(context)["state_units"]
        policy = policy_label(context.config["policies"]["policy"])
        labels = list(context.summary["groups"])
        radii = [context.summary["groups"][g]["radius"] for g in labels]
        members = {g: [r for r in context.records if r["group"] == g] for g in labels}
        from casml.metrics.scores import FRACTION_METRICS

        # the curves are distances, in the state's units
        names = [m for m in context.summary["all"]["metrics"] if m not in FRACTION_METRICS]
        per_unit: list[dict[str, Any]] = [  # None where a unit has no value (incomplete)
            {m: [(r["metrics"] or {}).get(m) for r in members[g]] for m in names} for g in labels
        ]
        groups = [context.summary["groups"][g] for g in labels]
        return [
            figures.metrics_vs_radius(
                radii,
                per_unit,
                fig_dir / "fig5a_metrics_vs_radius.png",
                title=f"Accuracy vs radius ({backend})",
                state_units=units,
                policy=policy,
                formats=context.formats,
            ),
            figures.failures_cases_vs_radius(
                radii,
                [g["failures"] for g in groups],
                [g["n_cases"]["mean"] for g in groups],
                [g["n_cases"]["std"] for g in groups],
                fig_dir / "fig5b_failures_cases.png",
                title=f"Failures and cases vs radius ({backend})",
                cases_values=[[r["n_cases"] for r in members[g]] for g in labels],
                state_units=units,
                policy=policy,
                formats=context.formats,
            ),
        ]
