"""The ``approximation`` experiment: learn one policy, approximate it, measure (paper, Figure 4).

Units ``i00 … i49``: each samples ``n_train`` trajectories of the policy,
trains a model on them, approximates the policy (start drawn from the
model's initial states) and scores it against the simulator's samples (the
training ones, or ``n_reference`` fresh ones).  See
:mod:`casml.experiments.paper` for the unit and its seeding rule.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field

from casml.experiments.base import OutputContext, WorkUnit
from casml.experiments.paper import (
    MAX_ATTEMPTS,
    N_REFERENCE,
    N_TRAIN,
    PaperExperiment,
    common_length,
    load_unit_arrays,
    n_instances_field,
    width,
)
from casml.schemas.sections import ConfigInt, ConfigIntOrNone, Section

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = ["Approximation", "ApproximationSection"]


class ApproximationSection(Section):
    """Learn a policy's trajectories, approximate it, measure the error (paper, Figure 4)."""

    kind: Literal["approximation"] = Field(description="Experiment type: 'approximation'.")
    n_instances: ConfigInt = n_instances_field(
        "Model instances, each trained on its own simulator samples"
    )
    n_train: ConfigInt = N_TRAIN
    n_reference: ConfigIntOrNone = N_REFERENCE
    max_attempts: ConfigInt = MAX_ATTEMPTS


class Approximation(PaperExperiment):
    """The paper's Figure 4: one policy, ``n_instances`` models, the four metrics."""

    name = "approximation"
    Section = ApproximationSection

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``i00 … i<n-1>``, one per model instance.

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
        n = int(config["experiment"]["n_instances"])
        w = width(n)
        return [
            self.unit(config, id=f"i{i:0{w}d}", index=i, instance=i, policy=policy)
            for i in range(n)
        ]

    def figures(self, context: OutputContext) -> list[Path]:
        """Figure 4(a), the metrics, and 4(b), sampled against approximated trajectories.

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The finished run's units, records, summary and arrays.

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        from casml.reports import figures

        references, approximations = [], []
        for unit, record in zip(context.units, context.records, strict=True):
            data = load_unit_arrays(context.load_arrays(unit.id))
            references.extend(data["reference"])
            if record["complete"]:
                approximations.append(data["approximated"])
        return paper_figures(
            context,
            references,
            approximations,
            metrics_name="fig4a_metrics",
            metrics_title="Approximation error",
            trajectory=lambda ref, app, path, title, kw: figures.trajectory_comparison(
                ref, app, path, title=f"Sampled vs approximated trajectory ({title})", **kw
            ),
            trajectory_name="fig4b_trajectory",
        )


def policy_label(spec: Mapping[str, Any]) -> str:
    """A short name of a policy spec for figure titles (``lift``, ``acts.csv``, ``random #3``)."""
    kind = spec.get("kind")
    if kind == "scripted":
        return str(spec["name"])
    if kind == "file":
        return Path(str(spec["path"])).name
    return f"{kind} #{spec.get('seed', '?')}"


def figure_space(context: OutputContext) -> dict[str, Any]:
    """What the figures name the dimensions by: the first unit's recorded ``space``."""
    space = next((r.get("space") for r in context.records if r.get("space")), None) or {}
    return {
        "state_names": space.get("state_names"),
        "state_units": space.get("state_units"),
        "step_seconds": space.get("step_seconds"),
    }


def paper_figures(
    context: OutputContext,
    references: list[Any],
    approximations: list[Any],
    *,
    metrics_name: str,
    metrics_title: str,
    trajectory: Any,
    trajectory_name: str,
    metrics_first: bool = True,
) -> list[Path]:
    """The metrics bar chart and a trajectory figure of an approximation-like kind.

    Parameters
    ----------
    context : OutputContext
    references, approximations : list of ndarray of shape (n_steps + 1, state_dim)
        Simulator trajectories, and the complete approximations.
    metrics_name, trajectory_name : str
        File stems under ``figures/``.
    metrics_title : str
        Title of the bar chart.
    trajectory : callable
        ``trajectory(ref, app, path, title, kwargs)`` draws the trajectory figure.
    metrics_first : bool, default=True
        Order of the two paths returned.

    Returns
    -------
    list of pathlib.Path
    """
    from casml.reports import figures

    fig_dir = context.output_dir / "figures"
    backend = context.config["backend"]["name"]
    space = figure_space(context)
    policy = policy_label(context.config["policies"]["policy"])
    # episodes of different lengths are drawn over the steps they share
    ref = np.stack(common_length(references))
    app = (
        np.stack(common_length(approximations))[:, : ref.shape[1]]
        if approximations
        else np.empty((0, *ref.shape[1:]))
    )
    if app.shape[1] < ref.shape[1]:
        ref = ref[:, : app.shape[1]]
    from casml.metrics.scores import FRACTION_METRICS

    per_unit: dict[str, Any] = {  # None where a unit has no value (incomplete)
        m: [(r["metrics"] or {}).get(m) for r in context.records]
        for m in context.summary["all"]["metrics"]
        if m not in FRACTION_METRICS  # the bars are distances, in the state's units
    }
    bar = figures.metrics_bar(
        per_unit,
        fig_dir / f"{metrics_name}.png",
        title=f"{metrics_title} ({backend})",
        state_units=space["state_units"],
        policy=policy,
        formats=context.formats,
    )
    kwargs = {
        **{k: v for k, v in space.items() if v is not None},
        "policy": policy,
        "n_units": len(context.records),
        "formats": context.formats,
    }
    path = trajectory(ref, app, fig_dir / f"{trajectory_name}.png", backend, kwargs)
    return [bar, path] if metrics_first else [path, bar]
