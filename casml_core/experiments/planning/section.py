"""The ``planning`` experiment's config section, built from the registered planners and tasks."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, Field, model_validator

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

__all__ = ["LAST_EPISODES", "PlannerEntry", "PlanningSection", "planning_section"]

STREAM_RESET, STREAM_TASK, STREAM_EXPLORE, STREAM_PLAN, STREAM_MODEL = 0, 1, 2, 3, 4
"""The seed streams of a planning unit: ``SeedSequence(seed, spawn_key=(stream, ...))``."""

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
        pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$",
        description="Name of the variant(s) in the results ('<label>/<on>', also their unit "
        "folders): letters, digits, _ . -, not starting with '.'; null: the planner's name.",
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
