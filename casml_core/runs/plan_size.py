"""The size of a plan, checked before a run: the bytes of trajectory states it would hold.

Counted from the config before the kind makes its plan (so a huge policy is
refused before its actions are made) and again from the plan.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from casml.experiments.base import WorkUnit

__all__ = ["PLANNED_BYTES_LIMIT", "backend_class", "planned_bytes"]

PLANNED_BYTES_LIMIT = 32 * 2**30
"""Most bytes of trajectory states a run may plan (32 GiB; :func:`planned_bytes`).

Every unit's trajectories are held by a worker while it runs and stored in
its ``.npz``, and the figures read them back, so a run past this size is a
config error before any work rather than a MemoryError (or a full disk) later.
"""


# --------------------------------------------------------------------------- plan size
def planned_bytes(
    config: Mapping[str, Any],
    n_units: int | None = None,
    inputs: Sequence[Any] = (),
    state_dim: int | None = None,
    *,
    kind: Any = None,
) -> tuple[int, str]:
    """The bytes of trajectory states a plan holds, and how they were counted.

    ``n_units × trajectories × (n_steps + 1) × state_dim × 8`` bytes, where
    a unit's trajectories are the sum of the kind's
    :attr:`~casml.experiments.ExperimentKind.trajectory_count_fields` (the
    paper's kinds: ``experiment.n_train`` (or one per ``policies.train``
    policy) ``+ experiment.n_reference + experiment.max_attempts``; the fields
    the config has), ``n_steps`` is the longest policy: a random
    policy's ``n_steps``, or the longest action sequence among ``inputs``
    (the kind's :meth:`~casml.experiments.ExperimentKind.hashed_arrays`, the
    policies' actions), and ``state_dim`` the backend's (1 when unknown).

    Parameters
    ----------
    config : mapping
        The resolved run config.
    n_units : int, optional
        Units of the plan.  Default: counted from the config, before there is
        a plan: the product of the kind's
        :attr:`~casml.experiments.ExperimentKind.unit_count_fields` (the
        paper's: ``experiment.n_instances``, the number of
        ``experiment.radii`` and ``experiment.n_approximations``; those
        present, 1 when none is).
    inputs : sequence of ndarray, optional
        Action sequences of shape (n_steps, action_dim).
    state_dim : int or None, optional
        The backend's state dimension; None counts 1.
    kind : type of casml.experiments.ExperimentKind, optional
        The experiment kind; default: the built-in one ``experiment.kind`` names.

    Returns
    -------
    bytes : int
    formula : str
        The product spelled out with the config fields it comes from.
    """
    experiment = config.get("experiment") or {}
    policies = config.get("policies") or {}
    if kind is None:
        from casml.registry import builtin_registry

        kind = builtin_registry().load("experiment", str(experiment.get("kind")), "experiment.kind")
    unit_count_fields = kind.unit_count_fields
    trajectory_count_fields = kind.trajectory_count_fields
    terms: list[str] = []
    n_traj = 0
    for key in trajectory_count_fields:
        value = experiment.get(key)
        if isinstance(value, int) and not isinstance(value, bool):
            n_traj += value
            terms.append(f"experiment.{key} {value:,}")
    trains = "n_train" in trajectory_count_fields and "n_train" not in experiment
    if trains and policies.get("train"):
        n_traj += len(policies["train"])
        terms.append(f"policies.train {len(policies['train']):,}")
    n_traj = max(n_traj, 1)
    specs = [("policies.policy", policies.get("policy"))]
    specs += [(f"policies.train.{i}", t) for i, t in enumerate(policies.get("train") or [])]
    steps, step_field = 1, "n_steps"
    for path, spec in specs:
        n_steps = spec.get("n_steps") if isinstance(spec, Mapping) else None
        if isinstance(n_steps, int) and n_steps > steps:
            steps, step_field = n_steps, f"{path}.n_steps"
    for array in inputs:
        length = len(array) if getattr(array, "ndim", 0) else 0
        if length > steps:
            steps, step_field = length, "the policies' actions"
    dim = state_dim if state_dim is not None else 1
    unit_fields = [f"experiment.{k}" for k in unit_count_fields if k in experiment]
    if n_units is None:
        n_units = 1
        for key in unit_count_fields:
            value = experiment.get(key)
            if isinstance(value, list):
                n_units *= len(value)
            elif isinstance(value, int) and not isinstance(value, bool):
                n_units *= value
    total = n_units * n_traj * (steps + 1) * dim * 8
    formula = (
        f"{n_units:,} units ({' × '.join(unit_fields) or 'the plan'}) × {n_traj:,} "
        f"trajectories ({' + '.join(terms) or 'one'}) × {steps + 1:,} states "
        f"({step_field} + 1) × state_dim {dim}{'' if state_dim else ' (unknown)'} × 8 bytes"
    )
    return total, formula


def _human(n: float) -> str:
    units = ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")
    i = 0
    while n >= 1024 and i < len(units) - 1:
        n, i = n / 1024, i + 1
    return f"{n:,.0f} bytes" if i == 0 else f"{n:,.1f} {units[i]}"


def backend_class(resolved: Mapping[str, Any], registry: Any) -> Any:
    """The class of the config's backend, or None (no backend section, or not importable).

    An unavailable simulator is reported when the backend is built; before
    that, the run only asks the class what it declares.

    Parameters
    ----------
    resolved : mapping
        The resolved run config.
    registry : casml.registry.Registry
        Where the backend name is looked up.

    Returns
    -------
    type or None
    """
    name = (resolved.get("backend") or {}).get("name")
    if name is None:
        return None
    try:
        return registry.load("backend", name, "backend.name")
    except Exception:
        return None


def _check_planned_size(
    resolved: Mapping[str, Any],
    units: Sequence[WorkUnit] | None,
    inputs: Sequence[Any],
    registry: Any,
) -> None:
    """A ConfigError when the plan holds more than :data:`PLANNED_BYTES_LIMIT` bytes.

    Called before the plan (``units`` None: counted from the config, so that a
    huge policy is refused before the kind makes its actions) and after it.
    """
    state_dim = None
    declared = getattr(backend_class(resolved, registry), "state_dim", None)
    if isinstance(declared, int) and not isinstance(declared, bool) and declared > 0:
        state_dim = declared
    kind = registry.load("experiment", resolved["experiment"]["kind"], "experiment.kind")
    total, formula = planned_bytes(
        resolved, None if units is None else len(units), inputs, state_dim, kind=kind
    )
    if total <= PLANNED_BYTES_LIMIT:
        return
    from casml.errors import ConfigError, ConfigIssue

    message = (
        f"the run plans {_human(total)} of trajectory states: {formula}, more than the "
        f"limit of {_human(PLANNED_BYTES_LIMIT)} (casml.runs.plan_size.PLANNED_BYTES_LIMIT) that "
        "the workers' memory, the unit files and the figures must hold; make the "
        "fields named smaller"
    )
    raise ConfigError([ConfigIssue("experiment", message)], source="casml.run")
