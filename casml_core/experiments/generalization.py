"""The ``generalization`` experiment: learn several policies, approximate an unseen one (Figs 6–7).

Units ``a00 … a19``: each samples one trajectory of every training policy,
trains a model on them, approximates the unseen policy and scores it against
``n_reference`` simulator samples of that policy (the same samples for every
unit: stream ``(1,)``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml.experiments.base import OutputContext, WorkUnit, int_seed, unit_seed
from casml.experiments.paper import (
    MAX_ATTEMPTS,
    N_INSTANCES_LIMIT,
    STREAM_REFERENCE,
    STREAM_TRAIN,
    PaperExperiment,
    _sample,
    load_unit_arrays,
    width,
)
from casml.schemas.sections import ConfigInt, Section

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = ["Generalization", "GeneralizationSection"]


class GeneralizationSection(Section):
    """Learn several policies, approximate an unseen one (paper, Figures 6-7)."""

    kind: Literal["generalization"] = Field(description="Experiment type: 'generalization'.")
    n_approximations: ConfigInt = Field(
        20,
        ge=1,
        le=N_INSTANCES_LIMIT,
        description="Approximations of the unseen policy, each by its own model "
        f"(1 to {N_INSTANCES_LIMIT:,}).",
    )
    n_reference: ConfigInt = Field(
        20,
        ge=1,
        le=100_000,
        description="Simulator trajectories of the unseen policy, the reference (1 to 100,000).",
    )
    max_attempts: ConfigInt = MAX_ATTEMPTS


class Generalization(PaperExperiment):
    """The paper's Figures 6–7: train on ``policies.train``, approximate ``policies.policy``."""

    name = "generalization"
    Section = GeneralizationSection

    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """The paper kinds' checks, and at least one training policy.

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
        if not config.policies.train:
            problems.append(
                (
                    "policies.train",
                    "a generalization experiment needs at least one training policy, got none",
                )
            )
        return problems

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``a00 … a<n-1>``, one per approximation of the unseen policy.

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
        from casml.errors import ConfigError, ConfigIssue

        policy, train = self.resolve_policies(config, registry)
        if not train:
            raise ConfigError(
                [ConfigIssue("policies.train", "a generalization run needs training policies")]
            )
        n = int(config["experiment"]["n_approximations"])
        w = width(n)
        trains = tuple(np.asarray(p, dtype=np.float64) for p in train)
        return [
            self.unit(
                config, id=f"a{i:0{w}d}", index=i, instance=i, policy=policy, train_policies=trains
            )
            for i in range(n)
        ]

    def sample(
        self, unit: WorkUnit, backend: Any
    ) -> tuple[list[NDArray], list[Any], NDArray, list[Any] | None]:
        """One trajectory of every training policy; the shared reference of the unseen one.

        Parameters
        ----------
        unit : WorkUnit
            The unit being run.
        backend : casml.backends.Backend
            Its simulator; every rollout reseeds it.

        Returns
        -------
        policies : list of ndarray
            The training action sequences.
        sampled : list of casml.Trajectory
            One simulator trajectory of each.
        sampled_policy : ndarray of shape (n_policies,)
            Which policy each sampled trajectory follows.
        reference : list of casml.Trajectory
            Simulator samples of the unseen policy (stream ``(1,)``, shared by all units).
        """
        data, section = unit.data, unit.sections["backend"]
        policies = list(data["train_policies"])
        train_seq = unit_seed(unit.seed, STREAM_TRAIN, data["instance"])
        seeds = train_seq.generate_state(len(policies), dtype=np.uint32)
        sampled = [
            _sample(backend, section, p, 1, int(s))[0] for p, s in zip(policies, seeds, strict=True)
        ]
        ref_seq = unit_seed(unit.seed, STREAM_REFERENCE)
        n_reference = int(unit.sections["experiment"]["n_reference"])
        reference = _sample(backend, section, data["policy"], n_reference, int_seed(ref_seq))
        return policies, sampled, np.arange(len(policies)), reference

    def figures(self, context: OutputContext) -> list[Path]:
        """Figure 6, the deviation of the unseen policy, and Figure 7, the metrics.

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The finished run's units, records, summary and arrays.

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        from casml.experiments.approximation import paper_figures
        from casml.reports import figures

        references: list[NDArray] = []
        approximations = []
        for unit, record in zip(context.units, context.records, strict=True):
            data = load_unit_arrays(context.load_arrays(unit.id))
            if not references:
                references.extend(data["reference"])  # shared by every unit
            if record["complete"]:
                approximations.append(data["approximated"])
        return paper_figures(
            context,
            references,
            approximations,
            metrics_name="fig7_metrics",
            metrics_title="Generalization error",
            trajectory=lambda ref, app, path, title, kw: figures.deviation_plot(
                ref, app, path, title=f"Unseen policy: simulator vs model ({title})", **kw
            ),
            trajectory_name="fig6_deviation",
            metrics_first=False,
        )
