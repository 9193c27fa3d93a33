"""The ``planning`` experiment: learn a model, plan with it in the loop, measure the episodes.

The model-based RL loop of the paper's future work (§7), in the simulator:

1. **explore**: ``explore_episodes`` episodes of uniform random actions in
   the action box (``explore_smoothness`` correlates consecutive steps),
   learned by the model (``model.fit``);
2. **plan**: ``episodes`` episodes in which the planner chooses every action
   by looking ahead through the model (:class:`casml.planning.ModelDynamics`),
   the simulator executes it, and the new experiences are learned
   (``model.observe``: after each episode with ``observe: episode``, the
   default, or after each step with ``observe: step``; a CASML model refits
   its HMM scorer on the next query after new experiences, about 0.3 s, so
   learning step by step costs that at every step).

The same episodes (the same start states and reach targets: they are seeded
by episode, not by planner) are run by every variant of
``experiment.planners``: each entry's planner on the model (``on: [model]``),
on the simulator itself (``oracle``: :func:`casml.planning.make_oracle`), or
both; the baselines (``random``, ``straight_line``) ignore the dynamics.  An
oracle variant runs only the planned episodes (its dynamics need no data),
except value iteration on an oracle, which explores too, to sample the
states of its MDP.

Units ``<variant>/s<seed>`` (``cem/model/s00``), grouped by variant; seed
``k`` of every variant plays the same episodes.  Per episode the record
holds its return (the task's: Gymnasium's own reward, or ``-distance`` for
reaching), steps, success and final distance (reach), the model's size
(cases, experiences) and the planning time per step; the unit's
``metrics``: ``return_mean`` (planned episodes), ``return_last5`` (the last
five episodes), ``success_rate``, ``final_distance`` (m), ``steps_mean``,
``plan_ms`` (median per step).

Seeding rule
------------
Episode ``e`` (counted over exploration and planning) of seed ``k``:

* ``(0, k, e)``: the backend's ``reset`` seed (start state, noise);
* ``(1, k, e)``: the task's draws (the reach target);
* ``(2, k, e)``: the exploration actions;
* ``(3, k, e)``: the planner's generator;
* ``(4, k)``: the model's ``random_state``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, Field, model_validator

from casml.experiments.base import (
    ExperimentKind,
    OutputContext,
    UnitOutcome,
    WorkUnit,
    build_model,
    int_seed,
    make_backend,
    unit_seed,
)
from casml.schemas.sections import (
    ConfigBool,
    ConfigFloat,
    ConfigInt,
    ConfigIntOrNone,
    Section,
    field_error,
)

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = [
    "PlannerEntry",
    "Planning",
    "PlanningSection",
    "load_planning_unit",
    "planning_section",
]

STREAM_RESET, STREAM_TASK, STREAM_EXPLORE, STREAM_PLAN, STREAM_MODEL = 0, 1, 2, 3, 4

LAST_EPISODES = 5
"""``return_last5`` averages the returns of this many last episodes."""


class PlannerEntry(Section):
    """One planner of a planning run, and the dynamics it plans on."""

    planner: dict[str, Any] = Field(
        description="The planner: {name: ..., ...parameters} of a registered planner "
        "('cem', 'mppi', 'value_iteration', 'random', 'straight_line'); the parameters are "
        "checked by the planner's own Params."
    )
    dynamics: list[Literal["model", "oracle"]] = Field(
        default=["model"],
        min_length=1,
        description="What it plans on: 'model' (the learned model), 'oracle' (the simulator "
        "itself), or both (one variant each); ignored by the baselines (random, "
        "straight_line), which run once.",
    )
    label: str | None = Field(
        None,
        min_length=1,
        pattern=r"^[A-Za-z0-9_.-]+$",
        description="Name of the variant(s) in the results ('<label>/<on>'); null: the "
        "planner's name.",
    )


class PlanningSection(Section):
    """Explore, learn, then plan in the loop with the model; the same episodes on the oracle."""

    kind: Literal["planning"] = Field(description="Experiment type: 'planning'.")
    task: dict[str, Any] = Field(
        default_factory=lambda: {"name": "gym"},
        description="The task: {name: ..., ...parameters} of a registered task ('reach' for "
        "the Nao arm, 'gym' for a Gymnasium environment's own reward).",
    )
    planners: list[PlannerEntry] = Field(
        min_length=1, description="The planners and what each plans on (see PlannerEntry)."
    )
    explore_episodes: ConfigInt = Field(
        2,
        ge=0,
        le=10_000,
        description="Random exploration episodes before planning (model variants), each at "
        "most the task's max_steps long; they count in the episodes of the learning curve.",
    )
    explore_smoothness: ConfigFloat = Field(
        0.0,
        ge=0,
        lt=1,
        description="Correlation of consecutive exploration actions, in [0, 1) "
        "(casml.policies.random_policy's smoothness).",
    )
    episodes: ConfigInt = Field(
        13, ge=1, le=10_000, description="Planned episodes per unit after exploration."
    )
    n_seeds: ConfigInt = Field(
        1,
        ge=1,
        le=1_000,
        description="Units per variant, each with its own episodes (seed k plays the same "
        "episodes for every variant).",
    )
    learn: ConfigBool = Field(
        True, description="Whether the model learns the planned episodes' experiences."
    )
    observe: Literal["episode", "step"] = Field(
        "episode",
        description="When the model learns them: after each episode, or after each step "
        "(a CASML model then refits its HMM scorer at every step).",
    )
    record_plans: ConfigInt = Field(
        1,
        ge=0,
        le=10_000,
        description="Planned episodes per unit (the last ones) whose plans are kept: at every "
        "control step the planner's best candidate rollouts of its last iteration (up to 16; "
        "sampling MPC only), stored with the unit and shown in the Rerun recording; 0: none.",
    )
    kd_tree_from: ConfigIntOrNone = Field(
        256,
        ge=0,
        description="A CASML model's brute_force_threshold: the case count from which its "
        "retrieval uses a KD-tree (planners make many queries of a few hundred states); "
        "null: CASML's default (16,384).",
    )

    @model_validator(mode="after")
    def _labels_unique(self) -> PlanningSection:
        seen: set[str] = set()
        for entry in self.planners:
            base = entry.label or str(_as_dict(entry.planner).get("name"))
            for on in dict.fromkeys(entry.dynamics):
                label = f"{base}/{on}"
                if label in seen:
                    raise field_error(
                        "planners", f"two variants are named {label!r}: give them labels"
                    )
                seen.add(label)
        return self


def planning_section(registry: Registry) -> type[PlanningSection]:
    """The ``planning`` experiment section with typed ``task`` and ``planners[].planner``.

    Each is a union of the registered tasks' (planners') sections, chosen by
    ``name``: the class's ``Params`` plus ``name``, with strict scalars, as a
    strategy's section is built (:func:`casml.schemas.run.strategy_section`),
    so a bad key is reported with its whole path
    (``experiment.task.tolerance``, ``experiment.planners.0.planner.horizon``)
    and ``docs/configs.md`` lists every field.  A task section may be left
    out: the default is ``gym`` with its defaults; a planner needs its name.

    Parameters
    ----------
    registry : casml.registry.Registry
        The registered tasks and planners (with their plugins).

    Returns
    -------
    type of PlanningSection
        A generated subclass (``PlanningSection`` of ``casml.schemas``), or
        :class:`PlanningSection` itself when no task or no planner is registered.
    """
    from pydantic import create_model

    from casml.schemas.run import PUBLIC_MODULE
    from casml.schemas.unions import tagged_union

    members: dict[str, dict[str, Any]] = {}
    for kind in ("task", "planner"):
        members[kind] = {e.name: _named_section(kind, e) for e in registry.entries(kind)}
    tasks, planners = members["task"], members["planner"]
    if not tasks or not planners:
        return PlanningSection
    task_default = "gym" if "gym" in tasks else next(iter(tasks))
    entry: Any = create_model(
        "PlannerEntry",
        __base__=PlannerEntry,
        __doc__=PlannerEntry.__doc__,
        __module__=PUBLIC_MODULE,
        planner=(
            tagged_union("name", "planner", planners),
            Field(
                description="The planner: {name: ..., ...parameters}, one of "
                + ", ".join(repr(n) for n in planners)
                + "; the name is required."
            ),
        ),
    )
    section: type[PlanningSection] = create_model(
        "PlanningSection",
        __base__=PlanningSection,
        __doc__=PlanningSection.__doc__,
        __module__=PUBLIC_MODULE,
        task=(
            tagged_union("name", "task", tasks, default=task_default),
            Field(
                default_factory=tasks[task_default],
                description="The task: {name: ..., ...parameters}, one of "
                + ", ".join(repr(n) for n in tasks)
                + f" ('reach' for the Nao arm, 'gym' for a Gymnasium environment's own "
                f"reward); default {task_default!r} with its default parameters.",
            ),
        ),
        planners=(
            list[entry],  # type: ignore[valid-type]
            Field(
                min_length=1,
                description="The planners and what each plans on (see PlannerEntry).",
            ),
        ),
    )
    return section


def _named_section(kind: str, entry: Any) -> type[BaseModel]:
    """The section of one registered task or planner: its ``Params`` plus ``name``.

    Scalars are strict (``true`` is no 1), as in a strategy's section; the
    description is the class's summary line.
    """
    from pydantic import create_model

    from casml.schemas.run import PUBLIC_MODULE, _camel, _strict_fields, _summary

    cls = entry.load()
    params = cls.Params
    if "name" in params.model_fields:
        raise ValueError(
            f"{kind} {entry.name!r} (plugin {entry.plugin!r}): its Params model may not have a "
            "field called 'name', which selects it in a config"
        )
    name_field: Any = (
        Literal[entry.name],
        Field(
            entry.name, description=f"Selects the {kind} {entry.name!r} (plugin {entry.plugin!r})."
        ),
    )
    section: type[BaseModel] = create_model(
        f"{_camel(kind)}{_camel(entry.name)}Section",
        __base__=params,
        __doc__=_summary(cls) or f"The {kind} {entry.name!r}.",
        __module__=PUBLIC_MODULE,
        **_strict_fields(params),
        name=name_field,
    )
    return section


# --------------------------------------------------------------------------- helpers
def _as_dict(section: Any) -> dict[str, Any]:
    """A task or planner section as a plain mapping (a validated model is dumped)."""
    if hasattr(section, "model_dump"):
        return dict(section.model_dump(mode="json"))
    return dict(section)


def _variants(exp: Mapping[str, Any], registry: Registry) -> list[dict[str, Any]]:
    """The variants of the planners section: one per (entry, on), one per baseline."""
    variants = []
    for i, entry in enumerate(exp["planners"]):
        section = dict(entry["planner"])
        path = f"experiment.planners[{i}].planner"
        cls = registry.load("planner", str(section.get("name")), path)
        base = entry.get("label") or section["name"]
        if not getattr(cls, "uses_dynamics", True):
            variants.append({"label": base, "planner": section, "on": "none", "entry": i})
            continue
        for on in dict.fromkeys(entry.get("dynamics") or ["model"]):
            variants.append({"label": f"{base}/{on}", "planner": section, "on": on, "entry": i})
    return variants


def _build(registry: Registry, kind: str, section: Mapping[str, Any], path: str) -> Any:
    cls = registry.load(kind, str(section.get("name")), path)
    params = {k: v for k, v in section.items() if k != "name"}
    from casml.errors import ConfigError, ConfigIssue

    try:
        return cls(**params)
    except ConfigError as exc:
        raise ConfigError(
            [
                ConfigIssue(f"{path}.{issue.path.split('.', 1)[-1]}", issue.message)
                for issue in exc.errors
            ]
        ) from None


def _width(n: int) -> int:
    return max(2, len(str(max(n - 1, 0))))


def _stats(values: Sequence[float]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def _plan_arrays(plans: Sequence[tuple[int, Sequence[Any]]]) -> dict[str, NDArray]:
    """The kept plans as arrays: every recorded step's candidates, returns and best index.

    Steps that show fewer candidates than the most shown are NaN-padded (their
    returns too), so one array holds them all.
    """
    results = [r for _, episode in plans for r in episode]
    n_shown = max(len(r.candidates) for r in results)
    horizon, state_dim = results[0].candidates.shape[1:]
    candidates = np.full((len(results), n_shown, horizon, state_dim), np.nan)
    returns = np.full((len(results), n_shown), np.nan)
    for i, r in enumerate(results):
        candidates[i, : len(r.candidates)] = r.candidates
        if r.candidate_returns is not None:
            returns[i, : len(r.candidates)] = r.candidate_returns
    best = [0 if r.best is None else int(r.best) for r in results]
    return {
        "plan_episodes": np.array([e for e, _ in plans], dtype=np.int64),
        "plan_steps": np.array([len(episode) for _, episode in plans], dtype=np.int64),
        "plan_candidates": candidates,
        "plan_returns": returns,
        "plan_best": np.array(best, dtype=np.int64),
    }


def load_planning_unit(arrays: Mapping[str, NDArray]) -> dict[str, Any]:
    """Unpack a ``planning`` unit's stored arrays.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        A unit's arrays (:meth:`Planning.run_unit`).

    Returns
    -------
    dict
        ``episode``, ``planned`` (bool), ``returns``, ``steps``, ``success``
        (NaN where undefined), ``final_distance`` (NaN where undefined):
        arrays of shape (n_episodes,); ``states`` and ``actions``: lists of
        each episode's executed states (steps + 1, state_dim) and actions
        (steps, action_dim); ``plan_ms``: the planning time of every planned
        step, ms; ``plans``: one dict per episode whose plans were kept
        (``experiment.record_plans``), with ``episode`` (int), ``candidates``
        of shape (steps, n_shown, horizon + 1, state_dim) (the best rollouts
        of each control step's last iteration, NaN-padded), ``returns`` of
        shape (steps, n_shown) and ``best`` of shape (steps,) (the index of
        each step's best candidate).
    """
    lengths = arrays["lengths"].astype(np.intp)
    states = np.split(arrays["states"], np.cumsum(lengths + 1)[:-1])
    actions = np.split(arrays["actions"], np.cumsum(lengths)[:-1])
    return {
        "episode": arrays["episode"],
        "planned": arrays["planned"].astype(bool),
        "returns": arrays["returns"],
        "steps": lengths,
        "success": arrays["success"],
        "final_distance": arrays["final_distance"],
        "states": states,
        "actions": actions,
        "plan_ms": arrays["plan_ms"],
        "plans": _unpack_plans(arrays),
    }


def _unpack_plans(arrays: Mapping[str, NDArray]) -> list[dict[str, Any]]:
    if "plan_episodes" not in arrays:
        return []
    cuts = np.cumsum(arrays["plan_steps"])[:-1]
    return [
        {"episode": int(e), "candidates": c, "returns": r, "best": b}
        for e, c, r, b in zip(
            arrays["plan_episodes"],
            np.split(arrays["plan_candidates"], cuts),
            np.split(arrays["plan_returns"], cuts),
            np.split(arrays["plan_best"], cuts),
            strict=True,
        )
    ]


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

        exp = config.experiment
        problems: list[tuple[str, str]] = []
        try:
            _build(registry, "task", _as_dict(exp.task), "experiment.task")
        except ConfigError as exc:
            problems.extend((i.path, i.message) for i in exc.errors)
        needs_data = False
        for i, entry in enumerate(exp.planners):
            path = f"experiment.planners[{i}].planner"
            try:
                planner = _build(registry, "planner", _as_dict(entry.planner), path)
            except ConfigError as exc:
                problems.extend((issue.path, issue.message) for issue in exc.errors)
                continue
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

        backend = make_backend(config["backend"], registry)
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
        for e, (states, actions) in enumerate(zip(data["states"], data["actions"], strict=True)):
            observers.trajectory(
                unit=unit, role="sampled", index=e, states=states, actions=actions, candidates=None
            )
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


# --------------------------------------------------------------------------- one unit
class _UnitRun:
    """The state of one unit's run (the backend, the model, the episodes so far)."""

    def __init__(self, unit: WorkUnit, registry: Registry) -> None:
        self.unit, self.registry = unit, registry
        self.exp = unit.sections["experiment"]
        self.k = int(unit.data["seed_index"])
        self.on = unit.data["on"]
        self.episodes: list[dict[str, Any]] = []
        self.trajectories: list[tuple[NDArray, NDArray]] = []
        self.plan_ms: list[float] = []
        self.targets: list[NDArray] = []
        self.plans: list[tuple[int, list[Any]]] = []
        self.n_planned_end = int(self.exp["explore_episodes"]) + int(self.exp["episodes"])

    def _rng(self, stream: int, e: int) -> np.random.Generator:
        return np.random.default_rng(unit_seed(self.unit.seed, stream, self.k, e))

    def run(self) -> UnitOutcome:
        from casml.planning.base import ModelDynamics
        from casml.planning.oracle import make_oracle

        t0 = time.perf_counter()
        unit, registry, exp = self.unit, self.registry, self.exp
        backend = make_backend(unit.sections["backend"], registry)
        dynamics: Any = None
        try:
            task = _build(registry, "task", exp["task"], "experiment.task")
            task.bind(backend)
            planner = _build(
                registry,
                "planner",
                unit.data["planner"],
                f"experiment.planners[{unit.data['entry']}].planner",
            )
            space = backend.metadata
            n_explore = int(exp["explore_episodes"])
            explore = self.on == "model" or (self.on == "oracle" and type(planner).needs_markov)
            model = None
            t_explore = t_learn = 0.0
            if explore:
                explored = [self._explore(backend, task, e) for e in range(n_explore)]
                t_explore = time.perf_counter() - t0
            if self.on == "model":
                from casml.learner.trajectory import Trajectory

                random_state = int_seed(unit_seed(unit.seed, STREAM_MODEL, self.k))
                kwargs: dict[str, Any] = {"random_state": random_state}
                section = unit.sections["model"]
                if section.get("name", "casml") == "casml" and exp.get("kd_tree_from") is not None:
                    kwargs["brute_force_threshold"] = int(exp["kd_tree_from"])
                model = build_model(section, registry, **kwargs)
                model.fit([Trajectory(s, a) for s, a in explored])
                dynamics = ModelDynamics(model, space)
                t_learn = time.perf_counter() - t0 - t_explore
            elif self.on == "oracle":
                dynamics = make_oracle(
                    backend, lambda: make_backend(unit.sections["backend"], registry)
                )
                if type(planner).needs_markov and not hasattr(dynamics, "step"):
                    raise ValueError(
                        f"{unit.data['label']}: {planner.name} needs a Markov oracle (a state "
                        f"that is the whole simulator state); {type(dynamics).__name__} is not"
                    )
                if explore:
                    self._feed_oracle(dynamics, explored)
            else:
                from casml.planning.base import MarkovDynamics

                dynamics = MarkovDynamics(space)
            t_plan0 = time.perf_counter()
            for e in range(n_explore, n_explore + int(exp["episodes"])):
                self._planned(backend, task, planner, dynamics, model, e)
                if self.on == "oracle" and explore:
                    self._feed_oracle(dynamics, self.trajectories[-1:])
            t_plan = time.perf_counter() - t_plan0
        finally:
            backend.close()
            close = getattr(dynamics, "close", None)
            if close is not None:
                close()
        return self._outcome(
            model,
            space,
            {
                "explore_s": t_explore,
                "learn_s": t_learn,
                "plan_s": t_plan,
                "total_s": time.perf_counter() - t0,
            },
        )

    def _feed_oracle(self, dynamics: Any, trajectories: Sequence[tuple[NDArray, NDArray]]) -> None:
        states = [s for s, _ in trajectories]
        actions = [a for _, a in trajectories]
        if getattr(dynamics, "state_set", None) is not None:
            states.insert(0, dynamics.state_set)
            actions.insert(0, dynamics.action_set)
        dynamics.state_set = np.concatenate(states)
        dynamics.action_set = np.concatenate(actions)
        dynamics.version = len(dynamics.state_set)

    # -- episodes --------------------------------------------------------------------
    def _start(self, backend: Any, task: Any, e: int) -> NDArray:
        state = backend.reset(seed=int_seed(unit_seed(self.unit.seed, STREAM_RESET, self.k, e)))
        task.reset(backend, self._rng(STREAM_TASK, e))
        target = getattr(task, "target", None)
        if target is not None:
            self.targets.append(np.asarray(target, dtype=float).copy())
        return state

    def _explore(self, backend: Any, task: Any, e: int) -> tuple[NDArray, NDArray]:
        from casml.policies.objects import random_policy

        state = self._start(backend, task, e)
        n = task.max_steps
        actions = random_policy(
            backend.metadata,
            n,
            self._rng(STREAM_EXPLORE, e),
            smoothness=float(self.exp["explore_smoothness"]),
        )
        states, applied, total = [state], [], 0.0
        for t in range(n):
            nxt = backend.step(actions[t])
            a = backend.last_action
            total += task.step_reward(backend, state, a, nxt)
            states.append(nxt)
            applied.append(a)
            state = nxt
            if task.step_done(backend, nxt) or getattr(backend, "done", False):
                break
        self._record(e, "explore", np.array(states), np.array(applied), total, task, None, [], [])
        return self.trajectories[-1]

    def _planned(
        self, backend: Any, task: Any, planner: Any, dynamics: Any, model: Any, e: int
    ) -> None:
        state = self._start(backend, task, e)
        rng = self._rng(STREAM_PLAN, e)
        planner.reset()
        planner.prepare(dynamics, task, rng)
        policy = planner.policy(dynamics, task, backend if self.on == "oracle" else None)
        policy.reset()
        states, applied, total = [state], [], 0.0
        failed: list[float] = []
        learn_steps = self.exp.get("learn", True) and model is not None
        step_wise = learn_steps and self.exp.get("observe", "episode") == "step"
        first_recorded = self.n_planned_end - int(self.exp.get("record_plans", 1))
        plans: list[Any] | None = [] if e >= first_recorded else None
        for t in range(task.max_steps):
            action = policy.act(state, t, rng)
            nxt = backend.step(action)
            a = backend.last_action
            total += task.step_reward(backend, state, a, nxt)
            if policy.last is not None and "failed_fraction" in policy.last.extras:
                failed.append(float(policy.last.extras["failed_fraction"]))
            if plans is not None and policy.last is not None:
                plans.append(policy.last)
            if step_wise:
                model.observe(state, a, nxt, new_episode=t == 0)
            states.append(nxt)
            applied.append(a)
            state = nxt
            if task.step_done(backend, nxt) or getattr(backend, "done", False):
                break
        S, A = np.array(states), np.array(applied)
        if learn_steps and not step_wise:
            for t in range(len(A)):
                model.observe(S[t], A[t], S[t + 1], new_episode=t == 0)
        extras = dict(getattr(planner, "stats_", {}) or {})
        self._record(e, "plan", S, A, total, task, model, policy.plan_seconds, failed, extras)
        if plans and all(p.candidates is not None for p in plans):
            self.plans.append((e, plans))

    def _record(
        self,
        e: int,
        phase: str,
        states: NDArray,
        actions: NDArray,
        total: float,
        task: Any,
        model: Any,
        plan_seconds: Sequence[float],
        failed: Sequence[float],
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        outcome = task.outcome(states[-1])
        ms = [1000.0 * s for s in plan_seconds]
        self.plan_ms.extend(ms)
        self.trajectories.append((states, actions.reshape(len(actions), -1)))
        case_base = getattr(model, "case_base_", None)
        record = {
            "episode": e,
            "phase": phase,
            "return": float(total),
            "steps": len(actions),
            "success": outcome.get("success"),
            "final_distance": outcome.get("final_distance"),
            "n_cases": None if case_base is None else len(case_base),
            "n_observations": getattr(model, "n_observations_", None),
            "plan_ms_mean": float(np.mean(ms)) if ms else None,
            "plan_ms_median": float(np.median(ms)) if ms else None,
            "failed_fraction": float(np.mean(failed)) if failed else None,
        }
        if extras:
            record["planner"] = {
                k: (float(v) if isinstance(v, float | np.floating) else v)
                for k, v in extras.items()
            }
        self.episodes.append(record)

    # -- the outcome -----------------------------------------------------------------
    def _outcome(self, model: Any, space: Any, timings: dict[str, float]) -> UnitOutcome:
        unit = self.unit
        planned = [r for r in self.episodes if r["phase"] == "plan"]
        metrics: dict[str, float] = {}
        returns = [r["return"] for r in planned]
        metrics["return_mean"] = float(np.mean(returns))
        metrics["return_last5"] = float(
            np.mean([r["return"] for r in self.episodes][-LAST_EPISODES:])
        )
        metrics["steps_mean"] = float(np.mean([r["steps"] for r in planned]))
        success = [r["success"] for r in planned if r["success"] is not None]
        if success:
            metrics["success_rate"] = float(np.mean(success))
        distance = _stats([r["final_distance"] for r in planned])
        if distance is not None:
            metrics["final_distance"] = distance
        if self.plan_ms:
            metrics["plan_ms"] = float(np.median(self.plan_ms))
        lengths = np.array([len(a) for _, a in self.trajectories], dtype=np.int64)
        nan = float("nan")
        arrays: dict[str, NDArray] = {
            "episode": np.array([r["episode"] for r in self.episodes], dtype=np.int64),
            "planned": np.array([r["phase"] == "plan" for r in self.episodes], dtype=np.int8),
            "returns": np.array([r["return"] for r in self.episodes]),
            "success": np.array(
                [nan if r["success"] is None else float(r["success"]) for r in self.episodes]
            ),
            "final_distance": np.array(
                [nan if r["final_distance"] is None else r["final_distance"] for r in self.episodes]
            ),
            "lengths": lengths,
            "states": np.concatenate([s for s, _ in self.trajectories]),
            "actions": np.concatenate([a for _, a in self.trajectories]),
            "plan_ms": np.array(self.plan_ms),
        }
        if self.targets:
            arrays["targets"] = np.array(self.targets)
        if self.plans:
            arrays.update(_plan_arrays(self.plans))
        case_base = getattr(model, "case_base_", None)
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "variant": unit.data["label"],
            "on": self.on,
            "seed_index": self.k,
            "planner": dict(unit.data["planner"]),
            "complete": True,
            "failures": 0,
            "n_episodes": len(self.episodes),
            "n_cases": 0 if case_base is None else len(case_base),  # 0: no model
            "n_observations": int(getattr(model, "n_observations_", 0)),
            "episodes": self.episodes,
            "metrics": metrics,
            "space": {
                "state_names": list(space.state_names),
                "action_names": list(space.action_names),
            },
            "seed": {
                "run_seed": unit.seed,
                "reset": [STREAM_RESET, self.k, "e"],
                "task": [STREAM_TASK, self.k, "e"],
                "explore": [STREAM_EXPLORE, self.k, "e"],
                "plan": [STREAM_PLAN, self.k, "e"],
                "model": [STREAM_MODEL, self.k],
            },
            "timings": timings,
        }
        return UnitOutcome(record, arrays)


# --------------------------------------------------------------------------- figures
def _title(config: Mapping[str, Any]) -> str:
    backend = config.get("backend") or {}
    task = (config.get("experiment") or {}).get("task") or {}
    robot = backend.get("id") or backend.get("name", "")
    control = backend.get("control")
    if control:
        robot = f"{robot}, {control} control"
    return f"{task.get('name', '')} on {robot}"


def _save(fig: Any, path: Path, formats: Sequence[str]) -> Path:
    import io

    import matplotlib.pyplot as plt

    from casml.utils.files import atomic_write_bytes

    first: Path | None = None
    for fmt in formats:
        target = path.with_suffix(f".{fmt}")
        buffer = io.BytesIO()
        metadata = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}.get(fmt)
        fig.savefig(buffer, format=fmt, dpi=120, bbox_inches="tight", metadata=metadata)
        atomic_write_bytes(target, buffer.getvalue())
        first = first or target
    plt.close(fig)
    assert first is not None
    return first


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _returns_figure(
    curves: Mapping[str, list[dict[str, Any]]], path: Path, title: str, formats: Sequence[str]
) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for label, runs in curves.items():
        episodes = runs[0]["episode"]
        returns = np.stack([r["returns"] for r in runs])
        planned = runs[0]["planned"]
        mean = returns.mean(axis=0)
        style = "--" if label.endswith("/oracle") else (":" if "/" not in label else "-")
        (line,) = ax.plot(episodes[planned], mean[planned], style, marker="o", ms=3, label=label)
        if len(runs) > 1:
            ax.fill_between(
                episodes[planned],
                returns.min(axis=0)[planned],
                returns.max(axis=0)[planned],
                color=line.get_color(),
                alpha=0.15,
            )
        if (~planned).any():
            ax.plot(
                episodes[~planned],
                mean[~planned],
                "x",
                color=line.get_color(),
                alpha=0.6,
            )
    ax.set_xlabel("episode (x: random exploration)")
    ax.set_ylabel("return")
    ax.set_title(f"Return per episode: {title}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path, formats)


def _success_figure(
    curves: Mapping[str, list[dict[str, Any]]], path: Path, title: str, formats: Sequence[str]
) -> Path:
    plt = _pyplot()
    labels = list(curves)
    rates, distances = [], []
    for label in labels:
        success = np.concatenate([r["success"][r["planned"]] for r in curves[label]])
        distance = np.concatenate([r["final_distance"][r["planned"]] for r in curves[label]])
        rates.append(float(np.nanmean(success)) if np.isfinite(success).any() else 0.0)
        distances.append(
            float(np.nanmean(distance)) * 1000.0 if np.isfinite(distance).any() else 0.0
        )
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 4))
    x = np.arange(len(labels))
    left.bar(x, rates, color="tab:green")
    left.set_ylim(0, 1)
    left.set_ylabel("success rate (planned episodes)")
    right.bar(x, distances, color="tab:blue")
    right.set_ylabel("mean final distance, mm")
    for ax in (left, right):
        ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Success and final distance: {title}")
    return _save(fig, path, formats)
