"""``one_step``: how well does a model predict the next state, compared with "no change"?

Each unit (one per model instance, ``i00``, ``i01``, ...) samples
``n_train`` simulator rollouts of the policy, trains a fresh model on them,
samples ``n_test`` held-out rollouts and, for every transition ``⟨s, a, s'⟩``
of those, asks the model for its successors of ``(s, a)`` (one
``successors_batch`` query for all of them).  Every action of every rollout
gets Gaussian noise of std ``action_noise`` (the backend's action units), so
the data explore the action space around the policy.

Metrics (state units; the distance is Euclidean over all state dimensions):

* ``one_step_error``: mean ``‖s' - E[ŝ']‖``, ``E[ŝ']`` the probability-weighted
  mean of the model's candidates (:meth:`casml.Successors.mean`);
* ``no_change_error``: mean ``‖s' - s‖`` over the same transitions, the
  baseline that predicts that nothing moves;
* ``error_ratio``: their ratio (below 1: better than standing still);
* ``coverage``: the fraction of transitions the model predicted at all.

A transition without candidates is a prediction failure (counted in
``failures``); a unit whose model predicts none is incomplete.  The record
also holds the per-dimension root-mean-square errors (``per_dimension``),
which the figure ``figures/one_step_error.png`` draws, each dimension in its
own unit.

Seeding rule: ``unit_seed(seed, 0, instance)`` spawns one child per training
rollout, ``unit_seed(seed, 1, instance)`` one per test rollout (each child
gives the backend's reset seed and the generator of the action noise), and
``unit_seed(seed, 2, instance)`` the model's ``random_state``.

Use it in a run config::

    experiment: {kind: one_step, n_instances: 5, n_train: 20, n_test: 5, action_noise: 0.2}
"""

from __future__ import annotations

import io
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

import casml
from casml.errors import ConfigError, ConfigIssue
from casml.experiments.base import (
    ExperimentKind,
    OutputContext,
    UnitOutcome,
    WorkUnit,
    backend_from_section,
    build_model,
    int_seed,
    unit_seed,
)
from casml.experiments.paper import resolve_policy, space_of
from casml.schemas.sections import ConfigFloat, ConfigInt, Section
from casml.utils.files import atomic_write_bytes

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = ["OneStep", "OneStepSection"]

STREAM_TRAIN, STREAM_TEST, STREAM_MODEL = 0, 1, 2


class OneStepSection(Section):
    """Train on rollouts of a policy; measure one-step prediction error on held-out ones."""

    kind: Literal["one_step"] = Field(description="Experiment type: 'one_step'.")
    n_instances: ConfigInt = Field(
        5, ge=1, le=10_000, description="Model instances, each on its own data (1 to 10,000)."
    )
    n_train: ConfigInt = Field(
        20, ge=1, le=100_000, description="Training rollouts of the policy per instance."
    )
    n_test: ConfigInt = Field(
        5, ge=1, le=100_000, description="Held-out rollouts whose transitions are predicted."
    )
    action_noise: ConfigFloat = Field(
        0.0,
        ge=0,
        allow_inf_nan=False,
        description="Std of the Gaussian noise added to every action of every rollout, in the "
        "backend's action units (>= 0); 0: the policy's actions as they are.",
    )


def _rollouts(
    backend: Any, actions: NDArray, n: int, seq: np.random.SeedSequence, noise: float
) -> list[casml.Trajectory]:
    trajectories = []
    for child in seq.spawn(n):
        reset_seq, noise_seq = child.spawn(2)
        noisy = actions + noise * np.random.default_rng(noise_seq).standard_normal(actions.shape)
        trajectories.append(casml.rollout(backend, noisy, int_seed(reset_seq)))
    return trajectories


def _transitions(trajectories: Sequence[casml.Trajectory]) -> tuple[NDArray, NDArray, NDArray]:
    states = np.concatenate([t.states[:-1] for t in trajectories])
    actions = np.concatenate([t.actions for t in trajectories])
    following = np.concatenate([t.states[1:] for t in trajectories])
    return states, actions, following


def expected_successors(batch: casml.SuccessorsBatch) -> NDArray:
    """Each query's expected next state ``Σ p_c s_c``; NaN rows for queries without candidates.

    Parameters
    ----------
    batch : casml.SuccessorsBatch

    Returns
    -------
    ndarray of shape (n_queries, state_dim)
    """
    out = np.full((len(batch), batch.states.shape[1]), np.nan)
    ok = ~batch.failed
    if ok.any():
        weighted = batch.probs[:, None] * batch.states
        sums = np.add.reduceat(weighted, batch.offsets[:-1][ok], axis=0)
        out[ok] = sums / np.add.reduceat(batch.probs, batch.offsets[:-1][ok])[:, None]
    return out


class OneStep(ExperimentKind):
    """One-step prediction error of a model against the "no change" baseline."""

    name = "one_step"
    Section = OneStepSection
    sections = ("backend", "policies", "model")

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``i00 … i<n-1>``, one per model instance."""
        policy = resolve_policy(config["policies"]["policy"])
        n = int(config["experiment"]["n_instances"])
        width = max(2, len(str(n - 1)))
        return [
            WorkUnit(
                id=f"i{i:0{width}d}",
                index=i,
                kind=self.name,
                group="all",
                seed=int(config["seed"]),
                sections={k: dict(config[k]) for k in ("experiment", "backend", "model")},
                data={"instance": i, "policy": policy},
            )
            for i in range(n)
        ]

    def hashed_arrays(self, units: Sequence[WorkUnit]) -> list[NDArray]:
        """The policy's actions: an edited policy file changes the run's hash."""
        return [units[0].data["policy"]] if units else []

    def check_units(self, units: Sequence[WorkUnit], registry: Registry) -> None:
        """Build the model, and the backend once: its action dimension must fit the policy."""
        super().check_units(units, registry)
        if not units:
            return
        backend = backend_from_section(units[0].sections["backend"], registry)
        try:
            action_dim = int(backend.action_dim)
            names = list(space_of(backend)["action_names"])
        finally:
            backend.close()
        width = units[0].data["policy"].shape[1]
        if width != action_dim:
            raise ConfigError(
                [
                    ConfigIssue(
                        "policies.policy",
                        f"the policy has {width} action columns, the backend "
                        f"{units[0].sections['backend']['name']!r} takes {action_dim} "
                        f"({', '.join(names)})",
                    )
                ]
            )

    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Sample, learn and predict one unit (see the module docstring)."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            return self._run_unit(unit, registry)

    def _run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        t0 = time.perf_counter()
        exp, instance = unit.sections["experiment"], int(unit.data["instance"])
        actions = np.asarray(unit.data["policy"], dtype=np.float64)
        noise = float(exp["action_noise"])
        backend = backend_from_section(unit.sections["backend"], registry)
        try:
            space = space_of(backend)
            train_seq = unit_seed(unit.seed, STREAM_TRAIN, instance)
            test_seq = unit_seed(unit.seed, STREAM_TEST, instance)
            train = _rollouts(backend, actions, int(exp["n_train"]), train_seq, noise)
            test = _rollouts(backend, actions, int(exp["n_test"]), test_seq, noise)
        finally:
            backend.close()
        t_sampled = time.perf_counter()

        random_state = int_seed(unit_seed(unit.seed, STREAM_MODEL, instance))
        model = build_model(unit.sections["model"], registry, random_state=random_state)
        model.fit(train)
        t_learned = time.perf_counter()

        states, taken, following = _transitions(test)
        predicted = expected_successors(model.successors_batch(states, taken))
        ok = ~np.isnan(predicted).any(axis=1)
        t_done = time.perf_counter()

        metrics: dict[str, float] | None = None
        per_dimension: dict[str, dict[str, float]] | None = None
        if ok.any():
            model_err = np.linalg.norm(following[ok] - predicted[ok], axis=1).mean()
            still_err = np.linalg.norm(following[ok] - states[ok], axis=1).mean()
            metrics = {"one_step_error": float(model_err), "no_change_error": float(still_err)}
            if still_err > 0:  # else nothing moved: no ratio
                metrics["error_ratio"] = float(model_err / still_err)
            metrics["coverage"] = float(ok.mean())
            rmse_model = np.sqrt(np.mean((following[ok] - predicted[ok]) ** 2, axis=0))
            rmse_still = np.sqrt(np.mean((following[ok] - states[ok]) ** 2, axis=0))
            per_dimension = {
                name: {"model": float(m), "no_change": float(c)}
                for name, m, c in zip(space["state_names"], rmse_model, rmse_still, strict=True)
            }
        n_train_transitions = sum(len(t) for t in train)
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "instance": instance,
            "complete": bool(ok.any()),
            "failures": int((~ok).sum()),
            "n_train_transitions": int(n_train_transitions),
            "n_test_transitions": len(states),
            "n_observations": int(getattr(model, "n_observations_", n_train_transitions)),
            "metrics": metrics,
            "per_dimension": per_dimension,
            "space": space,
            "seed": {
                "run_seed": unit.seed,
                "train": [STREAM_TRAIN, instance],
                "test": [STREAM_TEST, instance],
                "model": [STREAM_MODEL, instance],
            },
            "timings": {
                "sample_s": t_sampled - t0,
                "learn_s": t_learned - t_sampled,
                "predict_s": t_done - t_learned,
                "total_s": t_done - t0,
            },
        }
        arrays = {
            "test_states": states,
            "test_actions": taken,
            "test_next_states": following,
            "predicted": predicted,
        }
        return UnitOutcome(record, arrays)

    def csv_columns(self) -> tuple[str, ...]:
        """Per-unit CSV columns besides the metrics and timings."""
        return (
            "unit",
            "group",
            "instance",
            "complete",
            "failures",
            "n_train_transitions",
            "n_test_transitions",
        )

    def figures(self, context: OutputContext) -> list[Path]:
        """``one_step_error``: per-dimension RMSE of the model and of "no change"."""
        from matplotlib.figure import Figure

        complete = [r for r in context.records if r["complete"] and r.get("per_dimension")]
        if not complete:
            return []
        space = complete[0]["space"]
        names, units = space["state_names"], space["state_units"]
        model = np.array([[r["per_dimension"][n]["model"] for n in names] for r in complete])
        still = np.array([[r["per_dimension"][n]["no_change"] for n in names] for r in complete])
        cols = min(4, len(names))
        rows = -(-len(names) // cols)
        fig = Figure(figsize=(2.6 * cols, 2.4 * rows), layout="constrained")
        axes = fig.subplots(rows, cols, squeeze=False).ravel()
        for i, (name, unit_name) in enumerate(zip(names, units, strict=True)):
            ax = axes[i]
            means = [model[:, i].mean(), still[:, i].mean()]
            spread = [model[:, i].std(), still[:, i].std()]
            ax.bar([0, 1], means, yerr=spread, color=["tab:blue", "tab:gray"], capsize=3)
            ax.set_xticks([0, 1], ["model", "no change"])
            ax.set_title(name)
            ax.set_ylabel(f"RMSE ({unit_name})" if unit_name else "RMSE")
        for ax in axes[len(names) :]:
            ax.set_visible(False)
        model_name = context.config.get("model", {}).get("name", "casml")
        fig.suptitle(
            f"One-step prediction error: {model_name} on {context.config['backend']['name']} "
            f"({len(complete)} of {len(context.records)} units; mean ± std over units)"
        )
        paths = []
        dates = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}  # same run, same bytes
        for fmt in context.formats:
            buffer = io.BytesIO()
            fig.savefig(buffer, format=fmt, dpi=120, metadata=dates.get(fmt))
            path = context.output_dir / "figures" / f"one_step_error.{fmt}"
            atomic_write_bytes(path, buffer.getvalue())
            paths.append(path)
        return paths
