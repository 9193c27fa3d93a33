"""The paper's three experiments as independent, picklable work units (§4–5).

A run is split into work units; each unit builds its own simulator, samples
trajectories, trains a fresh CASML model, approximates a policy and scores
the approximation.  Only plain data crosses a process boundary: a
:class:`WorkUnit` holds config sections (dicts) and action arrays, and
:func:`run_unit` returns a :class:`UnitOutcome` of a JSON-able record and
named arrays.

Experiments and their units
---------------------------
``approximation`` (Figure 4)
    Units ``i00 … i49``: sample ``n_train`` trajectories of the policy, train
    a model on them, approximate the policy (start drawn from ``D``) and
    score it against the simulator's samples (the training ones, or
    ``n_reference`` fresh ones).
``radius_sweep`` (Figure 5)
    Units ``r<radius>/i<instance>``: the same for every radius of
    ``experiment.radii``, which replaces ``model.retrieval.radius``.
``generalization`` (Figures 6–7)
    Units ``a00 … a19``: sample one trajectory of each training policy, train
    a model on them, approximate the unseen policy and score it against
    ``n_reference`` simulator samples of that policy (the same samples for
    every unit).

Seeding rule
------------
Every random draw of a unit comes from ``np.random.SeedSequence(seed,
spawn_key=key)``, where ``seed`` is the run's seed and ``key`` names the
stream and the unit's coordinates, never the order of execution:

* ``(0, instance)``: the simulator samples a model is trained on.  A radius
  sweep therefore compares the radii on the same training data (a paired
  design), and ``approximation`` instance ``i`` sees the same data as the
  sweep's instance ``i``.
* ``(1, instance)``: separate reference samples of ``approximation`` and
  ``radius_sweep`` (when ``n_reference`` is set); ``(1,)``: the reference
  samples of the unseen policy in ``generalization``, shared by all units.
* ``(2, group, instance)``: the model's ``random_state`` and the generator of
  the approximation (``group`` is the radius index, 0 otherwise).

So one seed gives one result, bit for bit, whatever ``n_jobs``, the executor
or how often the run was resumed.  Each unit runs its numerical libraries
single-threaded (:func:`threadpoolctl.threadpool_limits`) so that BLAS
reductions do not depend on the machine's thread count either.

Retries
-------
A model's approximation can meet a state and action with no similar case
(a prediction failure): the trajectory is then incomplete.  Like the paper,
a unit retries, up to ``experiment.max_attempts`` attempts.  The attempts run
as one vectorised batch (:func:`casml.approximate_many`); the unit keeps the
first complete one, in batch order, and counts the incomplete attempts before
it as its failures.  When none completes, the unit is incomplete: it counts
``max_attempts`` failures and has no metrics.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import ConfigError, ConfigIssue

__all__ = [
    "EXPERIMENT_KINDS",
    "UnitOutcome",
    "WorkUnit",
    "plan_units",
    "resolve_policy",
    "run_unit",
    "unit_seed",
]

EXPERIMENT_KINDS = ("approximation", "radius_sweep", "generalization")

STREAM_TRAIN, STREAM_REFERENCE, STREAM_MODEL = 0, 1, 2


def unit_seed(run_seed: int, *key: int) -> np.random.SeedSequence:
    """The seed sequence of one random stream of one unit.

    Parameters
    ----------
    run_seed : int
        The run's ``seed``.
    *key : int
        Stream number, then the unit's coordinates (see the module docstring).

    Returns
    -------
    numpy.random.SeedSequence
        ``SeedSequence(run_seed, spawn_key=key)``.
    """
    return np.random.SeedSequence(int(run_seed), spawn_key=tuple(int(k) for k in key))


def _int_seed(seq: np.random.SeedSequence) -> int:
    """A 32-bit integer seed drawn from ``seq`` (for APIs that take an int)."""
    return int(seq.generate_state(1, dtype=np.uint32)[0])


# --------------------------------------------------------------------------- policies
def resolve_policy(spec: Mapping[str, Any], base_dir: Path | None = None) -> NDArray:
    """The action sequence a policy spec describes.

    Parameters
    ----------
    spec : mapping
        ``{kind: scripted, name}``, ``{kind: file, path}`` or
        ``{kind: random, n_steps, seed, max_step}`` (the ``policies`` section).
    base_dir : pathlib.Path, optional
        Folder a relative ``path`` is resolved against (the config file's).

    Returns
    -------
    ndarray of shape (n_steps, action_dim)
        Actions in metres.
    """
    from casml import policies

    kind = spec.get("kind")
    if kind == "scripted":
        kwargs = {"max_step": spec["max_step"]} if spec.get("max_step") is not None else {}
        actions = policies.scripted(spec["name"], **kwargs)
    elif kind == "file":
        path = Path(spec["path"])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        actions = policies.load_actions(path)
    elif kind == "random":
        rng = np.random.default_rng(int(spec["seed"]))
        workspace = spec["workspace"]  # the resolved config always holds it
        actions = policies.smooth_random(
            int(spec["n_steps"]),
            rng,
            max_step=float(spec["max_step"]),
            workspace=None if workspace is None else float(workspace),
        )
    else:
        raise ConfigError([ConfigIssue("policies", f"unknown policy kind {kind!r}")])
    return np.ascontiguousarray(actions, dtype=np.float64)


# --------------------------------------------------------------------------- units
@dataclass(frozen=True, eq=False)
class WorkUnit:
    """One independent piece of a run: plain data, picklable.

    Parameters
    ----------
    id : str
        ``"i07"``, ``"r0.001/i07"`` or ``"a07"``.
    index : int
        Position in the run's plan (the order results are reported in).
    kind : str
        The experiment kind.
    group : str
        The unit's group: ``"r0.001"`` in a radius sweep, ``"all"`` otherwise.
    group_index : int
        Index of the group (the radius index; 0 otherwise).
    instance : int
        The model instance within its group.
    radius : float or None
        The retrieval radius of a radius sweep, m.
    seed : int
        The run's seed.
    experiment, backend, model : dict
        Sections of the resolved config.
    policy : ndarray of shape (n_steps, action_dim)
        The evaluated (or, for generalization, unseen) policy, m.
    train_policies : tuple of ndarray
        The training policies of a generalization unit; empty otherwise.
    """

    id: str
    index: int
    kind: str
    group: str
    group_index: int
    instance: int
    radius: float | None
    seed: int
    experiment: dict[str, Any]
    backend: dict[str, Any]
    model: dict[str, Any]
    policy: NDArray
    train_policies: tuple[NDArray, ...] = ()


@dataclass(frozen=True, eq=False)
class UnitOutcome:
    """What a unit returns.

    Attributes
    ----------
    record : dict
        JSON-able: ``unit``, ``index``, ``group``, ``instance``, ``radius``,
        ``complete``, ``attempts``, ``failures``, ``failure_steps``,
        ``n_cases``, ``n_observations``, ``metrics`` (m, or None when
        incomplete) and ``timings`` (s).
    arrays : dict of str to ndarray
        ``actions`` (n_steps, action_dim); ``train_actions`` (sum of training
        policy lengths, action_dim) with ``train_lengths`` (n_policies,);
        ``sampled_states`` (sum of n_steps_k + 1, state_dim) with
        ``sampled_lengths`` (n_sampled,) and ``sampled_policy``
        (n_sampled,); ``reference`` (n_reference, n_steps + 1, state_dim)
        when the reference is not the training set; ``approximated``
        (n_steps + 1, state_dim), or (0, state_dim) when incomplete;
        ``failure_steps`` (n_failures,), ``failure_states`` (n_failures,
        state_dim); the candidates at each approximated step as flat arrays
        ``cand_states`` (n_candidates, state_dim), ``cand_probs``,
        ``cand_log_likelihoods``, ``cand_cases`` (n_candidates,) and
        ``cand_offsets`` (n_steps + 1,).
    """

    record: dict[str, Any]
    arrays: dict[str, NDArray] = field(default_factory=dict)


def _width(n: int) -> int:
    return max(2, len(str(max(n - 1, 0))))


def _radius_label(radius: float) -> str:
    return f"r{radius:g}"


def plan_units(
    config: Mapping[str, Any], policy: NDArray, train_policies: Sequence[NDArray] = ()
) -> list[WorkUnit]:
    """Split a run into its work units, in reporting order.

    Parameters
    ----------
    config : mapping
        The resolved run config as a dict (``RunConfig.model_dump(mode="json")``).
    policy : ndarray of shape (n_steps, action_dim)
        The actions of ``policies.policy``.
    train_policies : sequence of ndarray
        The actions of ``policies.train`` (generalization).

    Returns
    -------
    list of WorkUnit
        Radius sweeps are ordered instance-major (all radii of instance 0,
        then instance 1, ...), so a process that runs neighbouring units can
        reuse their shared training samples.

    Raises
    ------
    casml.ConfigError
        For an unknown kind, a radius sweep whose retrieval has no radius, or
        a generalization run without training policies.
    """
    exp = dict(config["experiment"])
    kind = exp.get("kind")
    common: dict[str, Any] = {
        "kind": kind,
        "seed": int(config.get("seed", 0)),
        "experiment": exp,
        "backend": dict(config["backend"]),
        "policy": np.asarray(policy, dtype=np.float64),
    }
    model = dict(config.get("model") or {})
    units: list[WorkUnit] = []
    if kind == "approximation":
        n, w = int(exp["n_instances"]), _width(int(exp["n_instances"]))
        for i in range(n):
            units.append(
                WorkUnit(
                    id=f"i{i:0{w}d}",
                    index=i,
                    group="all",
                    group_index=0,
                    instance=i,
                    radius=None,
                    model=model,
                    **common,
                )
            )
    elif kind == "radius_sweep":
        radii = [float(r) for r in exp["radii"]]
        labels = [_radius_label(r) for r in radii]
        if len(set(labels)) != len(labels):
            raise ConfigError([ConfigIssue("experiment.radii", f"radii must differ, got {radii}")])
        retrieval = model.get("retrieval") or {"name": "radius"}
        if isinstance(retrieval, str):
            retrieval = {"name": retrieval}
        if retrieval.get("name") != "radius":
            raise ConfigError(
                [
                    ConfigIssue(
                        "model.retrieval.name",
                        "a radius_sweep needs the 'radius' "
                        f"retrieval, got {retrieval.get('name')!r}",
                    )
                ]
            )
        n, w = int(exp["n_instances"]), _width(int(exp["n_instances"]))
        for i in range(n):
            for g, (radius, label) in enumerate(zip(radii, labels, strict=True)):
                section = {**model, "retrieval": {**retrieval, "radius": radius}}
                units.append(
                    WorkUnit(
                        id=f"{label}/i{i:0{w}d}",
                        index=len(units),
                        group=label,
                        group_index=g,
                        instance=i,
                        radius=radius,
                        model=section,
                        **common,
                    )
                )
    elif kind == "generalization":
        if not train_policies:
            raise ConfigError(
                [ConfigIssue("policies.train", "a generalization run needs training policies")]
            )
        n, w = int(exp["n_approximations"]), _width(int(exp["n_approximations"]))
        trains = tuple(np.asarray(p, dtype=np.float64) for p in train_policies)
        for i in range(n):
            units.append(
                WorkUnit(
                    id=f"a{i:0{w}d}",
                    index=i,
                    group="all",
                    group_index=0,
                    instance=i,
                    radius=None,
                    model=model,
                    train_policies=trains,
                    **common,
                )
            )
    else:
        raise ConfigError(
            [
                ConfigIssue(
                    "experiment.kind",
                    f"unknown experiment kind {kind!r}; expected one "
                    f"of {', '.join(EXPERIMENT_KINDS)}",
                )
            ]
        )
    return units


# --------------------------------------------------------------------------- sampling
_CACHE_SIZE = 4
_sample_cache: OrderedDict[tuple, list] = OrderedDict()


def _sample(backend: Any, section: Mapping[str, Any], actions: NDArray, n: int, seed: int) -> list:
    """``casml.sample_trajectories``, memoised per process on its exact inputs.

    Units of a radius sweep share their training samples; the cache returns
    the very trajectories a fresh sampling would (the backend is seeded), so
    it changes timings, never results.
    """
    from casml.rollout import sample_trajectories

    key = (repr(sorted(section.items())), actions.shape, actions.tobytes(), int(n), int(seed))
    if key in _sample_cache:
        _sample_cache.move_to_end(key)
        return _sample_cache[key]
    trajectories = sample_trajectories(backend, actions, n, seed)
    _sample_cache[key] = trajectories
    while len(_sample_cache) > _CACHE_SIZE:
        _sample_cache.popitem(last=False)
    return trajectories


def _make_backend(section: Mapping[str, Any]) -> Any:
    from casml.backends import make_backend

    params = {k: v for k, v in section.items() if k != "name"}
    return make_backend(section["name"], **params)


# --------------------------------------------------------------------------- running
def run_unit(unit: WorkUnit) -> UnitOutcome:
    """Run one work unit from scratch (in any process).

    Parameters
    ----------
    unit : WorkUnit

    Returns
    -------
    UnitOutcome
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        try:
            return _run_unit(unit)
        except Exception as exc:
            exc.add_note(f"in casml work unit {unit.id!r} (experiment {unit.kind})")
            raise


def _flat(arrays: Sequence[NDArray], dim: int) -> tuple[NDArray, NDArray]:
    if not arrays:
        return np.empty((0, dim)), np.empty(0, dtype=np.int64)
    return np.concatenate(arrays), np.array([len(a) for a in arrays], dtype=np.int64)


def _run_unit(unit: WorkUnit) -> UnitOutcome:
    from casml.approximate import approximate_many
    from casml.metrics import evaluate
    from casml.model import CASML

    t0 = time.perf_counter()
    exp = unit.experiment
    actions = unit.policy
    backend = _make_backend(unit.backend)
    try:
        train_seq = unit_seed(unit.seed, STREAM_TRAIN, unit.instance)
        if unit.kind == "generalization":
            policies = list(unit.train_policies)
            seeds = train_seq.generate_state(len(policies), dtype=np.uint32)
            sampled = [
                _sample(backend, unit.backend, p, 1, int(s))[0]
                for p, s in zip(policies, seeds, strict=True)
            ]
            sampled_policy = np.arange(len(policies))
            ref_seq = unit_seed(unit.seed, STREAM_REFERENCE)
            reference = _sample(
                backend, unit.backend, actions, int(exp["n_reference"]), _int_seed(ref_seq)
            )
        else:
            policies = [actions]
            sampled = _sample(
                backend, unit.backend, actions, int(exp["n_train"]), _int_seed(train_seq)
            )
            sampled_policy = np.zeros(len(sampled), dtype=np.int64)
            n_reference = exp.get("n_reference")
            if n_reference is None:
                reference = None
            else:
                ref_seq = unit_seed(unit.seed, STREAM_REFERENCE, unit.instance)
                reference = _sample(
                    backend, unit.backend, actions, int(n_reference), _int_seed(ref_seq)
                )
    finally:
        backend.close()
    t_sampled = time.perf_counter()

    model_seq = unit_seed(unit.seed, STREAM_MODEL, unit.group_index, unit.instance)
    random_state, approx_seq = model_seq.spawn(2)
    model = CASML.from_config(unit.model, random_state=_int_seed(random_state))
    model.fit(sampled)
    model.successors(model.initial_states[0], actions[0])  # fits the (lazy) scorer now
    t_learned = time.perf_counter()

    rng = np.random.default_rng(approx_seq)
    max_attempts = int(exp.get("max_attempts", 10))
    batch = approximate_many(model, actions, max_attempts, rng)
    complete = np.flatnonzero(batch.complete)
    chosen = int(complete[0]) if complete.size else None
    n_failed = chosen if chosen is not None else max_attempts
    failure_steps = batch.failed_at[:n_failed].astype(np.int64)
    failure_states = batch.states[np.arange(n_failed), failure_steps]

    ref_states = np.stack([t.states for t in (reference if reference is not None else sampled)])
    d = ref_states.shape[-1]
    arrays: dict[str, NDArray] = {}
    if chosen is not None:
        approx = batch.states[chosen]
        metrics = evaluate(approx, ref_states, actions)
        cands = model.successors_batch(approx[:-1], actions)
        arrays.update(
            cand_states=cands.states,
            cand_probs=cands.probs,
            cand_log_likelihoods=cands.log_likelihoods,
            cand_cases=cands.cases.astype(np.int64),
            cand_offsets=cands.offsets.astype(np.int64),
        )
    else:
        approx = np.empty((0, d))
        metrics = None
    t_done = time.perf_counter()

    train_actions, train_lengths = _flat(policies, actions.shape[1])
    sampled_states, sampled_lengths = _flat([t.states for t in sampled], d)
    arrays.update(
        actions=actions,
        train_actions=train_actions,
        train_lengths=train_lengths,
        sampled_states=sampled_states,
        sampled_lengths=sampled_lengths,
        sampled_policy=np.asarray(sampled_policy, dtype=np.int64),
        approximated=approx,
        failure_steps=failure_steps,
        failure_states=failure_states.reshape(-1, d),
    )
    if reference is not None:
        arrays["reference"] = ref_states
    n_cases = len(model.case_base)
    record = {
        "unit": unit.id,
        "index": unit.index,
        "kind": unit.kind,
        "group": unit.group,
        "instance": unit.instance,
        "radius": unit.radius,
        "complete": chosen is not None,
        "attempts": (chosen + 1) if chosen is not None else max_attempts,
        "failures": int(n_failed),
        "failure_steps": [int(s) for s in failure_steps],
        "n_cases": int(n_cases),
        "n_observations": int(model.n_observations_),
        "retained_fraction": float(n_cases / model.n_observations_),
        "n_sampled": len(sampled),
        "n_reference": len(ref_states),
        "reference": "sampled" if reference is None else "reference",
        "metrics": metrics,
        "seed": {
            "run_seed": unit.seed,
            "train": [STREAM_TRAIN, unit.instance],
            "model": [STREAM_MODEL, unit.group_index, unit.instance],
        },
        "timings": {
            "sample_s": t_sampled - t0,
            "learn_s": t_learned - t_sampled,
            "approximate_s": t_done - t_learned,
            "total_s": t_done - t0,
        },
    }
    return UnitOutcome(record, arrays)
