"""The ``compare`` experiment: several transition models on the same data, by training budget.

Would a researcher do better with CASML than with the model they would pick
instead?  Every model of ``experiment.models`` (each a model section, as the
top-level ``model`` section of the other kinds: ``{name: casml, ...}``,
``{name: knn_gaussian}``, ``{name: gp, max_train: 300}``, ...) learns from
the same simulator trajectories of ``policies.policy`` and is scored on the
same held-out ones:

* **data**: instance ``i`` samples a pool of ``max(budgets)`` training
  trajectories (stream ``(0, i)``) and ``n_test`` held-out trajectories
  (stream ``(1, i)``); budget ``b`` trains on the first ``b`` of the pool,
  so the budgets are nested and every model of one instance sees the very
  same episodes (a paired design: differences between models are not
  differences between data);
* **one-step scores**: every transition ``⟨s, a, s'⟩`` of the held-out
  trajectories is one ``successors_batch`` query; its distribution is
  scored at ``s'`` by :func:`casml.metrics.energy_score` and
  :func:`casml.metrics.coverage` (at ``experiment.level``), averaged over
  the transitions the model predicted; ``heldout_predicted`` is the
  fraction it predicted at all (CASML's radius retrieval fails where no
  case is near; the regression models always answer);
* **the paper's metrics**: the policy is approximated through the model
  (:func:`casml.approximate_many`, ``max_attempts`` attempts, the first
  complete one kept, as the paper's kinds do) and scored against the
  held-out trajectories by :func:`casml.metrics.evaluate` (the ``action``
  metric only for displacement actions);
* **costs**: ``fit_s`` (``fit`` plus one query, which fits CASML's lazy
  HMM), ``query_s`` (the held-out batch query), ``n_cases`` and
  ``n_parameters`` (the numbers the model keeps to predict: cases or
  training points times their width, weights, hyperparameters, the HMM).

Units are ``<model>/b<budget>/i<instance>`` (instance-major, then budget,
then model, so a worker reuses its samples), one group per model and
budget.  A unit is ``complete`` when it has any score; ``approximated``
says whether the approximation completed (the paper's metrics are absent
otherwise, and the failed attempts are counted in ``failures``).

Outputs: ``compare.csv`` (one row per unit), ``compare_groups.csv`` (per
model and budget), ``figures/compare_vs_budget.png`` (every score and cost
against the budget, one line per model, mean ± std over instances) and
``figures/compare_table.md`` (the table of :func:`comparison_table`).

Seeding rule: ``(0, instance)`` the training pool, ``(1, instance)`` the
held-out trajectories, ``(2, model, instance)`` the model's
``random_state`` and the approximation's generator (the same for every
budget: a learning curve of one model and instance differs by the data
only).

Use it in a run config::

    experiment:
      kind: compare
      budgets: [5, 10, 25, 50]
      models: [{name: casml}, {name: knn_gaussian}, {name: gp}, {name: mlp_ensemble}]
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, ValidationError

from casml.experiments.base import (
    OutputContext,
    UnitOutcome,
    WorkUnit,
    backend_from_section,
    build_model,
    int_seed,
    replay_trajectories,
    unit_seed,
)
from casml.experiments.paper import (
    MAX_ATTEMPTS,
    STREAM_MODEL,
    STREAM_REFERENCE,
    STREAM_TRAIN,
    PaperExperiment,
    _sample,
    space_of,
    width,
)
from casml.schemas.sections import ConfigFloat, ConfigInt, Section, strict_scalars

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = [
    "COMPARE_METRICS",
    "Compare",
    "CompareSection",
    "budget_curves",
    "common_energy",
    "comparison_table",
    "model_labels",
    "model_size",
]

COMPARE_METRICS = (
    "energy_score",
    "coverage",
    "heldout_predicted",
    "action",
    "minmax",
    "delta",
    "position",
)
"""The scores a unit records, in the table's order (``action`` only for displacements)."""

_BUDGET = strict_scalars(Annotated[int, Field(ge=1, le=100_000)])
_LABEL = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]{0,39}$")
"""A label names unit folders (``units/<label>/...``): it never starts with ``.`` (no ``..``)."""
DEFAULT_MODELS = [
    {"name": "casml"},
    {"name": "knn_gaussian"},
    {"name": "gp"},
    {"name": "mlp_ensemble"},
]


class CompareSection(Section):
    """Several transition models on the same training and held-out data, per training budget."""

    kind: Literal["compare"] = Field(description="Experiment type: 'compare'.")
    budgets: list[_BUDGET] = Field(  # type: ignore[valid-type]
        default_factory=lambda: [5, 10, 25, 50],
        min_length=1,
        max_length=100,
        description="Training budgets: simulator trajectories of the policy a model learns "
        "(each 1 to 100,000, all different); budget b uses the first b of an instance's pool.",
    )
    models: list[dict[str, Any]] = Field(
        default_factory=lambda: [dict(m) for m in DEFAULT_MODELS],
        min_length=1,
        max_length=50,
        description="The models to compare: model sections {name: ..., ...parameters}, "
        "validated as the top-level model section is (1 to 50).",
    )
    labels: list[str] | None = Field(
        None,
        description="Names of the models in units, tables and figures, one per model "
        "(letters, digits, _ . + -, not starting with .; at most 40 characters); null: their "
        "names, a repeated one numbered (casml, casml-2).",
    )
    n_instances: ConfigInt = Field(
        5,
        ge=1,
        le=10_000,
        description="Instances: independent training pools and held-out sets (1 to 10,000).",
    )
    n_test: ConfigInt = Field(
        10,
        ge=1,
        le=100_000,
        description="Held-out simulator trajectories per instance: their transitions are "
        "scored one step ahead and they are the approximation's reference (1 to 100,000).",
    )
    level: ConfigFloat = Field(
        0.9,
        gt=0,
        lt=1,
        description="Probability of the central region of the coverage score (0 to 1).",
    )
    max_attempts: ConfigInt = MAX_ATTEMPTS


def model_labels(models: Sequence[Mapping[str, Any]], labels: Sequence[str] | None) -> list[str]:
    """The names of the compared models: ``labels``, or the model names numbered when repeated.

    Parameters
    ----------
    models : sequence of mapping
        The model sections.
    labels : sequence of str or None
        The given labels.

    Returns
    -------
    list of str
    """
    if labels is not None:
        return list(labels)
    names = [str(m.get("name", "casml")) for m in models]
    out = []
    for i, name in enumerate(names):
        k = names[:i].count(name)
        out.append(name if k == 0 else f"{name}-{k + 1}")
    return out


def model_size(model: Any) -> tuple[int, int]:
    """What a fitted model keeps to predict: cases, and numbers.

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model.

    Returns
    -------
    n_cases : int
        The experiences it keeps and queries (CASML's case base, a nearest-
        neighbour model's or a GP's training points; 0 for a network).
    n_parameters : int
        The numbers it keeps: the model's ``n_parameters_`` when it has one;
        for CASML its cases times ``2 state_dim + action_dim`` plus its HMM's
        start, transition, mean and covariance entries; else 0.
    """
    n_cases = getattr(model, "n_cases_", None)
    case_base = getattr(model, "case_base_", None)
    if n_cases is None:
        n_cases = len(case_base) if case_base is not None else 0
    n_parameters = getattr(model, "n_parameters_", None)
    if n_parameters is None:
        n_parameters = 0
        if case_base is not None:
            n_parameters = int(n_cases) * (2 * model.state_dim_ + model.action_dim_)
            try:
                hmm = model.hmm
            except AttributeError:  # a scorer without an HMM
                hmm = None
            if hmm is not None:
                for attribute in ("startprob_", "transmat_", "means_", "covars_"):
                    n_parameters += int(np.size(getattr(hmm, attribute, 0)))
    return int(n_cases), int(n_parameters)


def model_list_problems(
    models: Sequence[Mapping[str, Any]], labels: Sequence[str] | None, registry: Registry
) -> list[tuple[str, str]]:
    """The problems of an ``experiment.models`` list and its ``labels`` (compare, benchmark).

    Each model section is validated by its registered model's section class;
    labels, when given, are one per model and safe as folder names.

    Parameters
    ----------
    models : sequence of mapping
        The model sections (``{name: ..., **params}``).
    labels : sequence of str or None
        Their labels.
    registry : casml.registry.Registry
        Where the models are looked up.

    Returns
    -------
    list of (str, str)
        Dotted paths and messages; empty when the list fits.
    """
    from casml.schemas.issues import closest, issues_from_error
    from casml.schemas.run import model_section

    problems: list[tuple[str, str]] = []
    names = registry.names("model")
    for i, section in enumerate(models):
        name = section.get("name", "casml")
        if name not in names:
            close = closest(name, list(names))
            hint = f" (did you mean {close!r}?)" if close is not None else ""
            problems.append(
                (
                    f"experiment.models.{i}.name",
                    f"unknown model {name!r}{hint}; expected one of "
                    + ", ".join(repr(n) for n in names),
                )
            )
            continue
        cls = model_section(name, registry)
        try:
            cls.model_validate(section)
        except ValidationError as exc:
            for issue in issues_from_error(exc, cls):
                path = f"experiment.models.{i}" + (f".{issue.path}" if issue.path else "")
                problems.append((path, issue.message))
    if labels is not None:
        if len(labels) != len(models):
            problems.append(
                (
                    "experiment.labels",
                    f"one label per model: {len(models)} models, {len(labels)} labels",
                )
            )
        bad = [label for label in labels if not _LABEL.match(label)]
        if bad:
            problems.append(
                (
                    "experiment.labels",
                    f"labels are 1 to 40 letters, digits, _ . + or -, starting with a letter, "
                    f"digit or _ (a label names a folder), got {bad}",
                )
            )
    return problems


class Compare(PaperExperiment):
    """Models against each other on the same data, against the training budget."""

    name = "compare"
    Section = CompareSection
    sections = ("backend", "policies")  # type: ignore[assignment]

    # -- configuration ----------------------------------------------------------------
    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """The policies against the backend, and every model section through the registry.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated config.
        registry : casml.registry.Registry
            The registry the config was validated against.

        Returns
        -------
        list of (str, str)
            Dotted paths and messages; empty when the config fits.
        """
        problems = super().check_config(config, registry)
        exp = config.experiment
        if "model" in config.model_fields_set:
            problems.append(
                (
                    "model",
                    "the experiment kind 'compare' takes its models from experiment.models; "
                    "remove the top-level model section",
                )
            )
        if config.policies is not None and config.policies.train:
            problems.append(
                ("policies.train", "a compare experiment learns policies.policy itself")
            )
        if len(set(exp.budgets)) != len(exp.budgets):
            problems.append(("experiment.budgets", f"budgets must differ, got {exp.budgets}"))
        problems += model_list_problems(exp.models, exp.labels, registry)
        labels = model_labels(exp.models, exp.labels)
        if len(set(labels)) != len(labels):
            problems.append(("experiment.labels", f"labels must differ, got {labels}"))
        return problems

    # -- work ---------------------------------------------------------------------------
    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Units ``<model>/b<budget>/i<instance>``: instance-major, then budget, then model.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry
            The registry the run (or the config) uses.

        Returns
        -------
        list of WorkUnit
            In reporting order; each unit's ``sections["model"]`` is its model's
            section with every default filled in.
        """
        from casml.schemas.run import model_section

        policy, _ = self.resolve_policies(config, registry)
        exp = config["experiment"]
        budgets = sorted(int(b) for b in exp["budgets"])
        models = [
            model_section(m.get("name", "casml"), registry)
            .model_validate(m)
            .model_dump(mode="json")
            for m in exp["models"]
        ]
        labels = model_labels(exp["models"], exp.get("labels"))
        n = int(exp["n_instances"])
        wi, wb = width(n), len(str(max(budgets)))
        units: list[WorkUnit] = []
        for i in range(n):
            for b, budget in enumerate(budgets):
                for m, (label, section) in enumerate(zip(labels, models, strict=True)):
                    unit = self.unit(
                        config,
                        id=f"{label}/b{budget:0{wb}d}/i{i:0{wi}d}",
                        index=len(units),
                        group=f"{label}/b{budget}",
                        group_index=m,
                        instance=i,
                        model=section,
                        policy=policy,
                    )
                    unit.data.update(
                        model=label, model_index=m, budget=budget, budget_index=b, pool=budgets[-1]
                    )
                    units.append(unit)
        return units

    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Sample, fit, score one step ahead, approximate and score one unit.

        Parameters
        ----------
        unit : WorkUnit
            The unit.
        registry : casml.registry.Registry
            The registry of the process running it.

        Returns
        -------
        UnitOutcome
            The record (``model``, ``budget``, ``instance``, ``complete``,
            ``approximated``, ``failures``, ``n_cases``, ``n_parameters``,
            ``metrics``, ``timings``, ``space``) and the arrays
            ``heldout_energy`` (n_transitions,), ``heldout_inside``
            (n_transitions, state_dim) and ``approximated``.
        """
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            try:
                return self._run_compare(unit, registry)
            except Exception as exc:
                exc.add_note(f"in casml work unit {unit.id!r} (experiment {unit.kind})")
                raise

    def _run_compare(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        from casml.learner.approximate import approximate_many
        from casml.metrics.paper import evaluate
        from casml.metrics.scores import coverage_batch, energy_score_batch, heldout_transitions

        t0 = time.perf_counter()
        exp, data = unit.sections["experiment"], unit.data
        actions = data["policy"]
        instance = int(data["instance"])
        section = unit.sections["backend"]
        backend = backend_from_section(section, registry)
        try:
            space = space_of(backend)
            train_seed = int_seed(unit_seed(unit.seed, STREAM_TRAIN, instance))
            test_seed = int_seed(unit_seed(unit.seed, STREAM_REFERENCE, instance))
            pool = _sample(backend, section, actions, int(data["pool"]), train_seed)
            test = _sample(backend, section, actions, int(exp["n_test"]), test_seed)
        finally:
            backend.close()
        train = pool[: int(data["budget"])]
        t_sampled = time.perf_counter()

        model_seq = unit_seed(unit.seed, STREAM_MODEL, int(data["model_index"]), instance)
        random_state, approx_seq = model_seq.spawn(2)
        model = build_model(unit.sections["model"], registry, random_state=int_seed(random_state))
        model.fit(train)
        model.successors(train[0].states[0], train[0].actions[0])  # a lazy part fits now
        t_fitted = time.perf_counter()

        states, taken, following = heldout_transitions(test)
        batch = model.successors_batch(states, taken)
        t_queried = time.perf_counter()
        energy = energy_score_batch(batch, following)
        inside = coverage_batch(batch, following, float(exp["level"]))
        t_scored = time.perf_counter()

        max_attempts = int(exp["max_attempts"])
        approximation = approximate_many(
            model, actions, max_attempts, np.random.default_rng(approx_seq)
        )
        complete = np.flatnonzero(approximation.complete)
        chosen = int(complete[0]) if complete.size else None
        d = space["state_dim"]
        metrics: dict[str, float] = {}
        n_predicted = len(states) - energy.n_failed
        if n_predicted:
            metrics["energy_score"] = energy.mean
            metrics["coverage"] = inside.mean
        metrics["heldout_predicted"] = n_predicted / len(states)
        approx = np.empty((0, d))
        if chosen is not None:
            approx = approximation.states[chosen]
            references = [t.states for t in test]
            reference: Any = (
                np.stack(references) if len({len(r) for r in references}) == 1 else references
            )
            metrics.update(
                evaluate(
                    approx,
                    reference,
                    actions,
                    action_is_displacement=space["action_is_displacement"],
                )
            )
        t_done = time.perf_counter()

        n_cases, n_parameters = model_size(model)
        n_failed = chosen if chosen is not None else max_attempts
        absent: dict[str, str] = {}
        if not space["action_is_displacement"]:
            absent["action"] = (
                "the backend's actions are not commanded state displacements "
                "(metadata.action_is_displacement is false)"
            )
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "model": data["model"],
            "model_name": unit.sections["model"].get("name", "casml"),
            "budget": int(data["budget"]),
            "instance": instance,
            "complete": bool(n_predicted or chosen is not None),
            "approximated": chosen is not None,
            "attempts": (chosen + 1) if chosen is not None else max_attempts,
            "failures": int(n_failed),
            "n_cases": n_cases,
            "n_parameters": n_parameters,
            "n_observations": int(getattr(model, "n_observations_", sum(t.n_steps for t in train))),
            "n_test_transitions": len(states),
            "metrics": metrics,
            "metrics_absent": absent,
            "space": space,
            "seed": {
                "run_seed": unit.seed,
                "train": [STREAM_TRAIN, instance],
                "test": [STREAM_REFERENCE, instance],
                "model": [STREAM_MODEL, int(data["model_index"]), instance],
            },
            "timings": {
                "sample_s": t_sampled - t0,
                "fit_s": t_fitted - t_sampled,
                "query_s": t_queried - t_fitted,
                "score_s": t_scored - t_queried,
                "approximate_s": t_done - t_scored,
                "total_s": t_done - t0,
            },
        }
        arrays = {
            "heldout_energy": energy.values,
            "heldout_inside": inside.values,
            "approximated": approx,
            "actions": actions,
        }
        return UnitOutcome(record, arrays)

    # -- outputs ------------------------------------------------------------------------
    def replay(
        self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray], observers: Any
    ) -> None:
        """Send a finished unit's approximated trajectory (if any) and record to the observers.

        Parameters
        ----------
        unit : str
            The unit's id.
        record : mapping
            Its record.
        arrays : mapping of str to ndarray
            Its arrays.
        observers : casml.hooks.manager.PluginManager
            The hook facade.
        """
        approx = arrays.get("approximated")
        if approx is not None and len(approx):
            replay_trajectories(observers, unit, "approximated", [(approx, arrays["actions"])])
        observers.unit_finished(unit=unit, record=dict(record))

    def summarize(self, records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """:func:`casml.runs.reporting.summarize`'s summary, each group with its model and costs.

        Parameters
        ----------
        records : sequence of dict
            Unit records in plan order.

        Returns
        -------
        dict
            ``{"all": ..., "groups": {"<model>/b<budget>": ...}}``; a group also
            holds ``model``, ``budget``, ``n_approximated``, ``n_parameters``
            and ``timings`` (``{"mean", "std"}`` of each phase, seconds).
        """
        from casml.reports.summaries import summarize

        summary = summarize(records)
        for label, group in summary["groups"].items():
            members = [r for r in records if r["group"] == label]
            group["model"] = members[0]["model"]
            group["budget"] = members[0]["budget"]
            group["n_approximated"] = sum(bool(r.get("approximated")) for r in members)
            group["n_parameters"] = _stats([r["n_parameters"] for r in members])
            phases = sorted({p for r in members for p in r.get("timings", {})})
            group["timings"] = {
                p: _stats([r["timings"][p] for r in members if p in r["timings"]]) for p in phases
            }
        return summary

    def csv_columns(self) -> tuple[str, ...]:
        """Per-unit CSV columns besides the metrics and timings."""
        return (
            "unit",
            "group",
            "model",
            "budget",
            "instance",
            "complete",
            "approximated",
            "attempts",
            "failures",
            "n_cases",
            "n_parameters",
            "n_observations",
            "n_test_transitions",
        )

    def figures(self, context: OutputContext) -> list[Path]:
        """Every score and cost against the budget, per model; and the comparison table.

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The finished run's units, records, summary and arrays.

        Returns
        -------
        list of pathlib.Path
            ``figures/compare_vs_budget.png`` (and the other formats asked
            for) and ``figures/compare_table.md``.
        """
        from casml.utils.files import atomic_write_text

        common = common_energy(context)
        fig_dir = context.output_dir / "figures"
        paths = [budget_curves(context, common, fig_dir / "compare_vs_budget.png")]
        table = fig_dir / "compare_table.md"
        atomic_write_text(table, comparison_table(context.records, common) + "\n")
        return [*paths, table]


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not len(values):
        return {"mean": None, "std": None}
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std())}


def common_energy(context: OutputContext) -> dict[str, float]:
    """Each unit's mean energy score over the held-out transitions every model predicted.

    The models of one budget and instance saw the same data and were scored
    on the same transitions; a model that fails on the hard ones (CASML's
    radius retrieval) would otherwise be averaged over easier ones than the
    others.  Here each is averaged over the transitions that all of them
    predicted.

    Parameters
    ----------
    context : casml.experiments.OutputContext
        The finished run.

    Returns
    -------
    dict of str to float
        Unit id to its mean energy score over the common transitions; a unit
        whose budget and instance share none is left out.
    """
    groups: dict[tuple[int, int], list[tuple[str, NDArray]]] = {}
    for record in context.records:
        energy = np.asarray(context.load_arrays(record["unit"])["heldout_energy"])
        groups.setdefault((record["budget"], record["instance"]), []).append(
            (record["unit"], energy)
        )
    out: dict[str, float] = {}
    for members in groups.values():
        if len({len(e) for _, e in members}) != 1:
            continue
        ok = np.logical_and.reduce([~np.isnan(e) for _, e in members])
        if ok.any():
            for unit, energy in members:
                out[unit] = float(energy[ok].mean())
    return out


def _by_model(
    records: Sequence[Mapping[str, Any]],
) -> dict[str, dict[int, list[Mapping[str, Any]]]]:
    out: dict[str, dict[int, list[Mapping[str, Any]]]] = {}
    for record in records:
        out.setdefault(record["model"], {}).setdefault(record["budget"], []).append(record)
    return out


def _values(
    members: Sequence[Mapping[str, Any]], key: str, common: Mapping[str, float]
) -> list[float]:
    if key == "energy_common":
        return [common[r["unit"]] for r in members if r["unit"] in common]
    if key in ("fit_s", "query_s"):
        return [r["timings"][key] for r in members if key in r.get("timings", {})]
    if key in ("n_cases", "n_parameters"):
        return [r[key] for r in members]
    return [r["metrics"][key] for r in members if key in (r.get("metrics") or {})]


def _state_unit(records: Sequence[Mapping[str, Any]]) -> tuple[str, float]:
    """The metrics' display unit and factor: millimetres for metres, else as recorded."""
    space = next((r.get("space") for r in records if r.get("space")), None) or {}
    units = set(space.get("state_units") or ())
    if units == {"m"}:
        return "mm", 1000.0
    if len(units) == 1 and "" not in units:
        return next(iter(units)), 1.0
    return "state units", 1.0


_PANELS = (
    ("energy_score", "energy score", True),
    ("energy_common", "energy score, common transitions", True),
    ("coverage", "coverage (fraction inside)", False),
    ("heldout_predicted", "held-out transitions predicted", False),
    ("action", "action", True),
    ("minmax", "minmax", True),
    ("delta", "delta", True),
    ("position", "position", True),
    ("fit_s", "fit time (s)", False),
    ("query_s", "query time (s)", False),
    ("n_parameters", "model size (numbers kept)", False),
)


_LOG_PANELS = ("fit_s", "query_s", "n_parameters")

_FRACTION_PANELS = ("coverage", "heldout_predicted")

_MIN_SPREAD = 5
"""Fewest instances for which the budget curves draw mean ± std; fewer: every value."""


def budget_curves(context: OutputContext, common: Mapping[str, float], path: Path) -> Path:
    """Draw every score and cost against the training budget, one line per model.

    Parameters
    ----------
    context : casml.experiments.OutputContext
        The finished run.
    common : mapping of str to float
        :func:`common_energy` of the run.
    path : pathlib.Path
        The file to write (``context.formats`` beside it).

    Returns
    -------
    pathlib.Path
        The first file written.
    """
    from casml.reports import figures

    plt = figures._pyplot()
    by_model = _by_model(context.records)
    unit, factor = _state_unit(context.records)
    panels = [
        p
        for p in _PANELS
        if any(_values(m, p[0], common) for b in by_model.values() for m in b.values())
    ]
    cols = 4
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    n_instances = len({r["instance"] for r in context.records})
    spread = n_instances >= _MIN_SPREAD  # a std of 2 or 3 values says little: show them
    for ax, (key, title, in_state_units) in zip(axes.ravel(), panels, strict=False):
        scale = factor if in_state_units else 1.0
        for label, budgets in by_model.items():
            xs, means, stds, points = [], [], [], []
            for budget in sorted(budgets):
                values = _values(budgets[budget], key, common)
                if values:
                    xs.append(budget)
                    means.append(scale * float(np.mean(values)))
                    stds.append(scale * float(np.std(values)))
                    points += [(budget, scale * v) for v in values]
            if not xs:
                continue
            if spread:
                low = np.asarray(stds)
                if key in _LOG_PANELS:  # a bar below zero has no place on a log axis
                    low = np.minimum(low, 0.9 * np.asarray(means))
                ax.errorbar(xs, means, yerr=[low, stds], marker="o", capsize=3, label=label)
            else:
                (line,) = ax.plot(xs, means, marker="_", markersize=10, label=label)
                px, py = zip(*points, strict=True)
                ax.scatter(px, py, s=12, color=line.get_color(), alpha=0.7, linewidths=0)
        if key in _FRACTION_PANELS:  # from 0: 0.98 against 1.00 is no visible gulf
            ax.set_ylim(0.0, 1.05)
        ax.set_xscale("log")
        budgets_all = sorted({r["budget"] for r in context.records})
        ax.set_xticks(budgets_all, [str(b) for b in budgets_all])
        ax.minorticks_off()
        ax.set_title(title + (f" ({unit})" if in_state_units else ""), fontsize=9)
        ax.set_xlabel("training trajectories")
        ax.grid(alpha=0.3)
        if key in _LOG_PANELS:
            ax.set_yscale("log")
        if key == "coverage":
            level = context.config["experiment"].get("level", 0.9)
            ax.axhline(level, color="grey", linestyle=":", linewidth=1)
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    handles, names = axes.ravel()[0].get_legend_handles_labels()
    spare = axes.ravel()[len(panels) :]
    if len(spare):  # in the first empty panel
        spare[0].set_visible(True)
        spare[0].axis("off")
        spare[0].legend(handles, names, loc="center", title="model")
    else:
        fig.legend(handles, names, loc="upper right", fontsize=8)
    backend = (context.config.get("backend") or {}).get("name", "?")
    shown = (
        f"mean ± std over n = {n_instances} instances"
        if spread
        else f"n = {n_instances} instance{'s' * (n_instances != 1)}: a dot each, "
        "the line through their means"
    )
    fig.suptitle(
        f"Models against the training budget ({backend}; {shown}; lower is better except "
        "coverage, which should reach the dotted level; fractions on a 0-1 axis)"
    )
    fig.tight_layout()
    return figures._save(fig, path, context.formats)


def _cell(values: Sequence[float], scale: float = 1.0, digits: int = 3, spread: bool = True) -> str:
    if not values:
        return "–"
    mean = scale * float(np.mean(values))
    if digits == 0:
        return f"{mean:,.0f}"
    if not spread or len(values) < 2:
        return f"{mean:.{digits}g}"
    return f"{mean:.{digits}g} ± {scale * float(np.std(values)):.2g}"


def comparison_table(
    records: Sequence[Mapping[str, Any]], common: Mapping[str, float] | None = None
) -> str:
    """A Markdown table of the scores and costs, one row per model and budget.

    Parameters
    ----------
    records : sequence of dict
        The run's unit records.
    common : mapping of str to float, optional
        :func:`common_energy` of the run (the column is left out without it).

    Returns
    -------
    str
        The table: the energy score (on the transitions each model predicted,
        and on those all predicted), coverage, the fraction predicted, the
        paper's metrics, the approximations completed, fit and query time and
        the model's size; mean ± std over the instances (std with ddof 0),
        metres shown in millimetres.
    """
    common = common or {}
    unit, factor = _state_unit(records)
    has_action = any("action" in (r.get("metrics") or {}) for r in records)
    metrics = (
        ["action", "minmax", "delta", "position"] if has_action else ["minmax", "delta", "position"]
    )
    header = ["model", "budget", f"ES ({unit})"]
    if common:
        header.append(f"ES common ({unit})")
    header += ["coverage", "predicted"]
    header += [f"{m} ({unit})" for m in metrics]
    header += ["approximated", "fit (s)", "query (ms)", "cases", "numbers kept"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, budgets in _by_model(records).items():
        for budget in sorted(budgets):
            members = budgets[budget]
            row = [label, str(budget), _cell(_values(members, "energy_score", common), factor)]
            if common:
                row.append(_cell(_values(members, "energy_common", common), factor))
            row.append(_cell(_values(members, "coverage", common), spread=False, digits=2))
            row.append(_cell(_values(members, "heldout_predicted", common), spread=False, digits=2))
            row += [_cell(_values(members, m, common), factor) for m in metrics]
            row.append(f"{sum(bool(r.get('approximated')) for r in members)}/{len(members)}")
            row.append(_cell(_values(members, "fit_s", common), spread=False, digits=2))
            row.append(_cell(_values(members, "query_s", common), 1000.0, spread=False, digits=2))
            row.append(_cell(_values(members, "n_cases", common), spread=False, digits=0))
            row.append(_cell(_values(members, "n_parameters", common), spread=False, digits=0))
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)
