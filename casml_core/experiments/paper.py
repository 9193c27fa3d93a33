"""What the paper's three experiments share: sample, learn, approximate, score (§4–5).

Each unit builds its own simulator, samples trajectories of one or more
policies, trains a fresh transition model on them, approximates a policy
through the model and scores the approximation against simulator samples.
:class:`PaperExperiment` implements that unit, its replay to the observer
plugins and its CSV columns; the kinds ``approximation``, ``radius_sweep``
and ``generalization`` only plan their units and draw their figures.

Seeding rule
------------
* ``(0, instance)``: the simulator samples a model is trained on.  A radius
  sweep therefore compares the radii on the same training data (a paired
  design), and ``approximation`` instance ``i`` sees the same data as the
  sweep's instance ``i``.
* ``(1, instance)``: separate reference samples of ``approximation`` and
  ``radius_sweep`` (when ``n_reference`` is set); ``(1,)``: the reference
  samples of the unseen policy in ``generalization``, shared by all units.
* ``(2, group, instance)``: the model's ``random_state`` and the generator of
  the approximation (``group`` is the radius index, 0 otherwise).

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

import math
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml.errors import BackendUnavailable
from casml.experiments.base import (
    ExperimentKind,
    UnitOutcome,
    WorkUnit,
    backend_from_section,
    build_model,
    int_seed,
    replay_trajectories,
    unit_seed,
)

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = [
    "MAX_ATTEMPTS",
    "N_INSTANCES_LIMIT",
    "N_REFERENCE",
    "N_TRAIN",
    "PaperExperiment",
    "common_length",
    "load_unit_arrays",
    "n_instances_field",
    "replay_approximation",
    "resolve_policy",
    "space_of",
]

STREAM_TRAIN, STREAM_REFERENCE, STREAM_MODEL = 0, 1, 2

MAX_ATTEMPTS: Any = Field(
    10,
    ge=1,
    le=10_000,
    description="Attempts at approximating a policy before the approximation counts as a "
    "prediction failure (1 to 10,000); failed attempts are counted (paper, Figure 5).",
)
N_REFERENCE: Any = Field(
    None,
    ge=1,
    le=100_000,
    description="Fresh simulator trajectories each approximation is compared with "
    "(1 to 100,000); null: compare with the training trajectories.",
)
N_INSTANCES_LIMIT = 100_000
"""Upper bound of ``n_instances`` / ``n_approximations``: a plan stays listable."""

N_TRAIN: Any = Field(
    50,
    ge=1,
    le=100_000,
    description="Simulator trajectories of the policy each instance learns (1 to 100,000).",
)


def n_instances_field(description: str) -> Any:
    """The ``n_instances`` field of a paper kind's section: 50 by default, 1 to the limit.

    Parameters
    ----------
    description : str
        What an instance is in the kind, without the range (appended here).

    Returns
    -------
    pydantic.fields.FieldInfo
    """
    return Field(
        50,
        ge=1,
        le=N_INSTANCES_LIMIT,
        description=f"{description} (1 to {N_INSTANCES_LIMIT:,}).",
    )


def width(n: int) -> int:
    """Digits of the zero-padded unit numbers of a plan of ``n`` units (at least 2)."""
    return max(2, len(str(max(n - 1, 0))))


# --------------------------------------------------------------------------- policies
def resolve_policy(
    spec: Mapping[str, Any],
    base_dir: Path | None = None,
    action_names: Sequence[str] | None = None,
    space: Any = None,
) -> NDArray:
    """The action sequence a policy spec describes.

    Parameters
    ----------
    spec : mapping
        ``{kind: scripted, name}``, ``{kind: file, path}`` or
        ``{kind: random, n_steps, seed, max_step}`` (the ``policies`` section).
    base_dir : pathlib.Path, optional
        Folder a relative ``path`` is resolved against (the config file's).
    action_names : sequence of str, optional
        The backend's action names: a policy file must have one column per
        name, and a header must name them (:func:`casml.policies.load_actions`).
    space : casml.SpaceInfo or mapping, optional
        The backend's spaces (or :func:`space_of`'s dict); a ``uniform``
        policy draws inside their action bounds and needs them.

    Returns
    -------
    ndarray of shape (n_steps, action_dim)
        The actions, in the backend's action units.
    """
    from casml import policies
    from casml.errors import ConfigError, ConfigIssue

    kind = spec.get("kind")
    if kind == "scripted":
        kwargs = {"max_step": spec["max_step"]} if spec.get("max_step") is not None else {}
        actions = policies.scripted(spec["name"], **kwargs)
    elif kind == "file":
        path = Path(spec["path"])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        actions = policies.load_actions(path, action_names)
    elif kind == "random":
        rng = np.random.default_rng(int(spec["seed"]))
        workspace = spec["workspace"]  # the resolved config always holds it
        actions = policies.smooth_random(
            int(spec["n_steps"]),
            rng,
            max_step=float(spec["max_step"]),
            workspace=None if workspace is None else float(workspace),
        )
    elif kind == "uniform":
        if space is None:
            raise ConfigError(
                [ConfigIssue("policies", "a uniform policy needs the backend's action bounds")]
            )
        bounds = _action_bounds(space)
        try:
            actions = policies.random_policy(
                bounds,
                int(spec["n_steps"]),
                np.random.default_rng(int(spec["seed"])),
                smoothness=float(spec["smoothness"]),
            )
        except ValueError as exc:
            raise ConfigError(
                [
                    ConfigIssue(
                        "policies",
                        f"a uniform policy draws inside the backend's action bounds: {exc}",
                    )
                ]
            ) from None
    else:
        raise ConfigError([ConfigIssue("policies", f"unknown policy kind {kind!r}")])
    return np.ascontiguousarray(actions, dtype=np.float64)


def _action_bounds(space: Any) -> tuple[list[float], list[float]]:
    """(low, high) from a SpaceInfo or a :func:`space_of` dict (None: infinite)."""
    if isinstance(space, Mapping):
        lows, highs = space["action_low"], space["action_high"]
    else:
        lows, highs = space.action_low, space.action_high
    inf = float("inf")
    low = [-inf if v is None else float(v) for v in lows]
    high = [inf if v is None else float(v) for v in highs]
    return low, high


def space_of(backend: Any) -> dict[str, Any]:
    """A backend's metadata as a JSON-able dict (names, units, bounds, displacement actions).

    Parameters
    ----------
    backend : casml.backends.Backend

    Returns
    -------
    dict
        :meth:`casml.backends.SpaceInfo.to_dict` of ``backend.metadata`` (a
        backend without one gets the defaults for its dimensions), plus
        ``step_seconds``: the duration of one step (the backend's
        ``step_seconds`` attribute; None when it has none).  An infinite
        bound is None (JSON has no infinity).
    """
    from casml.learner.protocols import SpaceInfo

    meta = getattr(backend, "metadata", None)
    if not isinstance(meta, SpaceInfo):
        meta = SpaceInfo(state_dim=int(backend.state_dim), action_dim=int(backend.action_dim))
    step = getattr(backend, "step_seconds", None)
    space = {
        key: [None if isinstance(v, float) and not math.isfinite(v) else v for v in value]
        if isinstance(value, list | tuple)
        else value
        for key, value in meta.to_dict().items()
    }
    return {**space, "step_seconds": None if step is None else float(step)}


# --------------------------------------------------------------------------- sampling
_CACHE_SIZE = 4
_sample_cache: OrderedDict[tuple, list] = OrderedDict()


def _sample(backend: Any, section: Mapping[str, Any], actions: NDArray, n: int, seed: int) -> list:
    """``casml.sample_trajectories``, memoised per process on its exact inputs.

    Units of a radius sweep share their training samples; the cache returns
    the very trajectories a fresh sampling would (the backend is seeded), so
    it changes timings, never results.
    """
    from casml.sources.simulation import sample_trajectories

    key = (repr(sorted(section.items())), actions.shape, actions.tobytes(), int(n), int(seed))
    if key in _sample_cache:
        _sample_cache.move_to_end(key)
        return _sample_cache[key]
    trajectories = sample_trajectories(backend, actions, n, seed)
    _sample_cache[key] = trajectories
    while len(_sample_cache) > _CACHE_SIZE:
        _sample_cache.popitem(last=False)
    return trajectories


def _flat(arrays: Sequence[NDArray], dim: int) -> tuple[NDArray, NDArray]:
    if not arrays:
        return np.empty((0, dim)), np.empty(0, dtype=np.int64)
    return np.concatenate(arrays), np.array([len(a) for a in arrays], dtype=np.int64)


def _split(flat: NDArray, lengths: NDArray) -> list[NDArray]:
    return np.split(flat, np.cumsum(lengths)[:-1]) if len(lengths) else []


def common_length(trajectories: Sequence[NDArray]) -> list[NDArray]:
    """Trajectories cut to the shortest one's length, for figures that stack them.

    Parameters
    ----------
    trajectories : sequence of ndarray of shape (n_steps_k + 1, state_dim)

    Returns
    -------
    list of ndarray of shape (min_k n_steps_k + 1, state_dim)
    """
    n = min((len(t) for t in trajectories), default=0)
    return [t[:n] for t in trajectories]


def load_unit_arrays(arrays: Mapping[str, NDArray]) -> dict[str, Any]:
    """Unpack a paper unit's stored arrays into trajectories.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        A unit's arrays (:meth:`PaperExperiment.run_unit`).

    Returns
    -------
    dict
        ``sampled``: list of (states (n_steps_k + 1, state_dim), actions
        (n_steps_k, action_dim)); ``reference``: list of ndarray of shape
        (n_steps_k + 1, state_dim) (stored flat as ``reference_states`` with
        ``reference_lengths``, so episodes may differ in length; the sampled
        states when the reference is the training set); ``approximated``:
        ndarray of shape (n_steps + 1, state_dim) or None; ``candidates``:
        :class:`casml.SuccessorsBatch` or None; ``failures``: list of (step,
        state); ``actions``.
    """
    from casml.learner.successors import SuccessorsBatch

    train = _split(arrays["train_actions"], arrays["train_lengths"])
    states = _split(arrays["sampled_states"], arrays["sampled_lengths"])
    sampled = [(s, train[int(p)]) for s, p in zip(states, arrays["sampled_policy"], strict=True)]
    if "reference_states" in arrays:
        reference = _split(arrays["reference_states"], arrays["reference_lengths"])
    else:
        reference = list(states)
    approx = arrays["approximated"]
    candidates = None
    if len(approx) and "cand_offsets" in arrays:
        candidates = SuccessorsBatch(
            arrays["cand_states"],
            arrays["cand_probs"],
            arrays["cand_log_likelihoods"],
            arrays["cand_cases"].astype(np.intp),
            arrays["cand_offsets"].astype(np.intp),
        )
    return {
        "actions": arrays["actions"],
        "sampled": sampled,
        "reference": reference,
        "reference_is_sampled": "reference_states" not in arrays,
        "approximated": approx if len(approx) else None,
        "candidates": candidates,
        "failures": list(zip(arrays["failure_steps"], arrays["failure_states"], strict=True)),
    }


def replay_approximation(
    unit: str, record: Mapping[str, Any], data: Mapping[str, Any], observers: Any
) -> None:
    """Send a unit's failures, its approximation (with candidates) and its record.

    The end of every approximating kind's :meth:`~ExperimentKind.replay`,
    after the kind has sent its own simulator or recorded trajectories.

    Parameters
    ----------
    unit : str
        The unit's id.
    record : mapping
        Its record.
    data : mapping
        ``failures`` (list of (step, state)), ``approximated`` (ndarray or
        None), ``actions`` and ``candidates``, as :func:`load_unit_arrays` gives.
    observers : casml.hooks.manager.PluginManager
        The hook facade.
    """
    for attempt, (step, state) in enumerate(data["failures"]):
        observers.prediction_failure(unit=unit, attempt=attempt, step=int(step), state=state)
    if data["approximated"] is not None:
        observers.trajectory(
            unit=unit,
            role="approximated",
            index=0,
            states=data["approximated"],
            actions=data["actions"],
            candidates=data["candidates"],
        )
    observers.unit_finished(unit=unit, record=dict(record))


# --------------------------------------------------------------------------- the kind
class PaperExperiment(ExperimentKind):
    """Base of the paper's experiments: a unit samples, learns, approximates and scores.

    A unit's ``data`` holds ``instance``, ``group_index``, ``radius`` (or
    None), ``policy`` (the approximated action sequence, ndarray of shape
    (n_steps, action_dim)) and ``train_policies`` (a tuple of action
    sequences; empty when the unit learns ``policy`` itself).
    """

    unit_count_fields = ("n_instances", "n_approximations", "radii")
    trajectory_count_fields = ("n_train", "n_reference", "max_attempts")

    sections: ClassVar[tuple[str, ...]] = ("backend", "policies", "model")

    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """Every policy's actions must fit the backend: its dimension, and a file's header.

        The backend's spaces are read from a backend built with the config's
        parameters (cheap once its simulator is imported, and cached per
        parameters), since they may depend on them (the Nao arm's
        ``control``).  A backend whose simulator or extra is missing is a
        problem at ``backend.name`` naming its install command; one whose
        parameters are refused is checked when the run builds it.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated config.
        registry : casml.registry.Registry
            The registry the config was validated against.

        Returns
        -------
        list of (str, str)
            Dotted paths and messages; empty when the policies fit the backend.
        """
        problems: list[tuple[str, str]] = []
        backend = config.backend.model_dump(mode="json")
        try:
            space = backend_space(registry, backend)
        except BackendUnavailable as exc:
            return [("backend.name", str(exc))]
        if space is None:
            return problems
        section = config.policies
        specs = [("policies.policy", section.policy)]
        specs += [(f"policies.train.{i}", p) for i, p in enumerate(section.train)]
        for path, spec in specs:
            spec_dict = spec.model_dump()
            if spec_dict["kind"] == "file":
                try:
                    resolve_policy(spec_dict, action_names=space.action_names)
                except (ValueError, OSError) as exc:
                    problems.append((path, f"{exc} (the backend {backend['name']!r})"))
                    continue
            columns = _policy_columns(spec_dict)
            if columns is not None and columns != space.action_dim:
                problems.append(
                    (
                        path,
                        f"the policy has {columns}-dimensional actions, but the backend "
                        f"{backend['name']!r} takes {space.action_dim}-dimensional actions "
                        "(backend.name"
                        + (
                            f", backend.control={backend['control']!r}"
                            if "control" in backend
                            else ""
                        )
                        + ")",
                    )
                )
        return problems

    def space(self, config: Mapping[str, Any], registry: Registry) -> dict[str, Any] | None:
        """The robot's metadata (:func:`space_of`), read from a backend built for the purpose.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry
            The registry the run (or the config) uses.

        Returns
        -------
        dict or None
            The robot's metadata (:func:`space_of`).
        """
        backend = backend_from_section(config["backend"], registry)
        try:
            return space_of(backend)
        finally:
            backend.close()

    def resolve_policies(
        self, config: Mapping[str, Any], registry: Registry | None = None
    ) -> tuple[NDArray, list[NDArray]]:
        """The evaluated policy and the training policies of a resolved config.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry, optional
            Where the backend's declared action names are read (a policy
            file's header must match them); None: no header check.

        Returns
        -------
        (ndarray of shape (n_steps, action_dim), list of ndarray)
            The evaluated policy and the training policies.
        """
        space = None if registry is None else backend_space(registry, config["backend"])
        names = None if space is None else space.action_names
        section = config["policies"]
        specs = [section["policy"], *(section.get("train") or [])]
        policy, *train = (resolve_policy(s, action_names=names, space=space) for s in specs)
        return policy, list(train)

    def hashed_arrays(self, units: Sequence[WorkUnit]) -> list[NDArray]:
        """The policies' actions: a policy file edited between runs changes the hash.

        Parameters
        ----------
        units : sequence of WorkUnit
            The plan, in reporting order.

        Returns
        -------
        list of ndarray
            The policies' action sequences.
        """
        if not units:
            return []
        data = units[0].data
        return [data["policy"], *data["train_policies"]]

    def unit(
        self,
        config: Mapping[str, Any],
        *,
        id: str,
        index: int,
        group: str = "all",
        group_index: int = 0,
        instance: int,
        radius: float | None = None,
        model: Mapping[str, Any] | None = None,
        policy: NDArray,
        train_policies: tuple[NDArray, ...] = (),
    ) -> WorkUnit:
        """One work unit of this kind (the plans of the three kinds call this).

        Parameters
        ----------
        config : mapping
            The resolved run config.
        id : str
            The unit's name.
        index : int
            Its position in the plan.
        group : str, default="all"
            Its group (a radius label in a sweep).
        group_index : int, default=0
            The group's index (seeds the model stream).
        instance : int
            The model instance (seeds the training and reference streams).
        radius : float or None, default=None
            The swept radius, in the state's units.
        model : mapping, optional
            The unit's model section (default: the config's).
        policy : ndarray of shape (n_steps, action_dim)
            The approximated action sequence.
        train_policies : tuple of ndarray, default=()
            The sequences the model learns, when not ``policy`` itself.

        Returns
        -------
        WorkUnit
        """
        return WorkUnit(
            id=id,
            index=index,
            kind=self.name,
            group=group,
            seed=int(config.get("seed", 0)),
            sections={
                "experiment": dict(config["experiment"]),
                "backend": dict(config["backend"]),
                "model": dict(model if model is not None else config.get("model") or {}),
            },
            data={
                "instance": instance,
                "group_index": group_index,
                "radius": radius,
                "policy": np.asarray(policy, dtype=np.float64),
                "train_policies": train_policies,
                "save_models": bool(config.get("save_models", False)),
            },
        )

    # -- running ---------------------------------------------------------------------
    def sample(
        self, unit: WorkUnit, backend: Any
    ) -> tuple[list[NDArray], list[Any], NDArray, list[Any] | None]:
        """The unit's training samples and reference samples.

        Parameters
        ----------
        unit : WorkUnit
            The unit being run.
        backend : casml.backends.Backend
            Its simulator; every rollout reseeds it.

        Returns
        -------
        policies : list of ndarray
            The action sequences the model learns.
        sampled : list of casml.Trajectory
            Simulator trajectories of them.
        sampled_policy : ndarray of shape (n_sampled,)
            Which policy each sampled trajectory follows.
        reference : list of casml.Trajectory or None
            Separate simulator samples of the evaluated policy; None: the
            sampled ones are the reference.
        """
        exp, data = unit.sections["experiment"], unit.data
        actions = data["policy"]
        train_seq = unit_seed(unit.seed, STREAM_TRAIN, data["instance"])
        sampled = _sample(
            backend, unit.sections["backend"], actions, int(exp["n_train"]), int_seed(train_seq)
        )
        n_reference = exp.get("n_reference")
        reference = None
        if n_reference is not None:
            ref_seq = unit_seed(unit.seed, STREAM_REFERENCE, data["instance"])
            reference = _sample(
                backend, unit.sections["backend"], actions, int(n_reference), int_seed(ref_seq)
            )
        return [actions], sampled, np.zeros(len(sampled), dtype=np.int64), reference

    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Sample, learn, approximate and score one unit (see the module docstring).

        Parameters
        ----------
        unit : WorkUnit
        registry : casml.registry.Registry

        Returns
        -------
        UnitOutcome
            The record (``complete``, ``attempts``, ``failures``, ``n_cases``,
            ``metrics`` in the state's units, ``timings`` in seconds, ``space``:
            the backend's metadata) and the arrays of
            :func:`load_unit_arrays`.
        """
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            try:
                return self._run_unit(unit, registry)
            except Exception as exc:
                exc.add_note(f"in casml work unit {unit.id!r} (experiment {unit.kind})")
                raise

    @staticmethod
    def model_seeds(unit: WorkUnit) -> tuple[int, np.random.SeedSequence]:
        """A unit's model seed and the seed sequence of its approximations.

        Drawn from ``SeedSequence(seed, spawn_key=(STREAM_MODEL, group, instance))``,
        never from the order of execution, so ``casml fit`` on a run config
        learns exactly the model of the run's first unit.

        Parameters
        ----------
        unit : WorkUnit
            A unit this kind planned.

        Returns
        -------
        random_state : int
            The model's ``random_state``.
        approximations : numpy.random.SeedSequence
            The seed of its approximated trajectories.
        """
        data = unit.data
        model_seq = unit_seed(unit.seed, STREAM_MODEL, data["group_index"], data["instance"])
        random_state, approximations = model_seq.spawn(2)
        return int_seed(random_state), approximations

    def _run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        from casml.learner.approximate import approximate_many
        from casml.metrics.paper import evaluate
        from casml.metrics.scores import heldout_scores

        t0 = time.perf_counter()
        exp, data = unit.sections["experiment"], unit.data
        actions = data["policy"]
        backend = backend_from_section(unit.sections["backend"], registry)
        try:
            space = space_of(backend)
            policies, sampled, sampled_policy, reference = self.sample(unit, backend)
        finally:
            backend.close()
        t_sampled = time.perf_counter()

        random_state, approx_seq = self.model_seeds(unit)
        model = build_model(unit.sections["model"], registry, random_state=random_state)
        model.fit(sampled)
        model.successors(sampled[0].states[0], actions[0])  # fits a lazy scorer now
        t_learned = time.perf_counter()
        # the successor distribution scored where held-out transitions exist (fresh
        # simulator samples, not the training ones): deterministic, draws nothing
        heldout = heldout_scores(model, reference) if reference is not None else None

        rng = np.random.default_rng(approx_seq)
        max_attempts = int(exp.get("max_attempts", 10))
        batch = approximate_many(model, actions, max_attempts, rng)
        complete = np.flatnonzero(batch.complete)
        chosen = int(complete[0]) if complete.size else None
        n_failed = chosen if chosen is not None else max_attempts
        failure_steps = batch.failed_at[:n_failed].astype(np.int64)
        failure_states = batch.states[np.arange(n_failed), failure_steps]

        ref_trajs = reference if reference is not None else sampled
        d = space["state_dim"]
        arrays: dict[str, NDArray] = {}
        if chosen is not None:
            approx = batch.states[chosen]
            ref_list = [t.states for t in ref_trajs]
            ref_states = np.stack(ref_list) if len({len(r) for r in ref_list}) == 1 else ref_list
            metrics = evaluate(
                approx,
                ref_states,
                actions,
                action_is_displacement=space["action_is_displacement"],
            )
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
            arrays["reference_states"], arrays["reference_lengths"] = _flat(
                [t.states for t in reference], d
            )
        n_cases = _n_cases(model)
        n_observations = int(getattr(model, "n_observations_", sum(len(t) for t in sampled)))
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "instance": data["instance"],
            "radius": data["radius"],
            "complete": chosen is not None,
            "attempts": (chosen + 1) if chosen is not None else max_attempts,
            "failures": int(n_failed),
            "failure_steps": [int(s) for s in failure_steps],
            "n_cases": int(n_cases),
            "n_observations": n_observations,
            "retained_fraction": float(n_cases / n_observations) if n_observations else 0.0,
            "n_sampled": len(sampled),
            "n_reference": len(ref_trajs),
            "reference": "sampled" if reference is None else "reference",
            "metrics": metrics if metrics is None or heldout is None else {**metrics, **heldout},
            "heldout": heldout,
            "metrics_absent": {}
            if space["action_is_displacement"]
            else {
                "action": "the backend's actions are not commanded state displacements "
                "(metadata.action_is_displacement is false)"
            },
            "space": space,
            "seed": {
                "run_seed": unit.seed,
                "train": [STREAM_TRAIN, data["instance"]],
                "model": [STREAM_MODEL, data["group_index"], data["instance"]],
            },
            "timings": {
                "sample_s": t_sampled - t0,
                "learn_s": t_learned - t_sampled,
                "approximate_s": t_done - t_learned,
                "total_s": t_done - t0,
            },
        }
        if data.get("save_models"):  # the fitted model, in the unit's .npz (casml.load_model)
            from casml.learner.model_file import UNIT_PREFIX, model_arrays

            arrays.update(model_arrays(model, metadata=space, prefix=UNIT_PREFIX))
        return UnitOutcome(record, arrays)

    # -- outputs ---------------------------------------------------------------------
    def replay(
        self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray], observers: Any
    ) -> None:
        """Send a finished unit's trajectories, failures and record to the observers.

        Parameters
        ----------
        unit : str
            The unit's id.
        record : mapping
            Its record.
        arrays : mapping of str to ndarray
            Its arrays (:func:`load_unit_arrays`).
        observers : casml.hooks.manager.PluginManager
            The hook facade.
        """
        data = load_unit_arrays(arrays)
        replay_trajectories(observers, unit, "sampled", data["sampled"])
        if not data["reference_is_sampled"]:
            reference = ((states, data["actions"]) for states in data["reference"])
            replay_trajectories(observers, unit, "reference", reference)
        replay_approximation(unit, record, data, observers)

    def csv_columns(self) -> tuple[str, ...]:
        """Per-unit CSV columns besides the metrics and timings."""
        return (
            "unit",
            "group",
            "radius",
            "instance",
            "complete",
            "attempts",
            "failures",
            "n_cases",
            "n_observations",
            "retained_fraction",
        )


_SPACES: OrderedDict[tuple[int, str], Any] = OrderedDict()


def backend_space(registry: Registry, section: Mapping[str, Any]) -> Any:
    """The spaces (:class:`casml.SpaceInfo`) of the backend a ``backend`` section describes.

    Built once per registry entry and parameters, then cached (a few per
    process): building the Nao arm takes milliseconds once its simulator is
    imported.

    Parameters
    ----------
    registry : casml.registry.Registry
    section : mapping
        The resolved ``backend`` section, ``{name, **params}``.

    Returns
    -------
    casml.SpaceInfo or None
        None when the backend's parameters are refused (the run reports
        that, with its own message).

    Raises
    ------
    casml.BackendUnavailable
        When the backend's simulator or optional extra is not installed; its
        message names the ``pip install`` command.
    """
    key = (
        id(registry.get("backend", section["name"], "backend").target),
        repr(sorted(section.items())),
    )
    if key not in _SPACES:
        try:
            backend = backend_from_section(section, registry)
        except BackendUnavailable:  # a missing extra: named now, not as a later symptom
            raise
        except Exception:  # reported, with its own message, when the run builds the backend
            return None
        try:
            _SPACES[key] = backend.metadata
        finally:
            backend.close()
        while len(_SPACES) > 16:
            _SPACES.popitem(last=False)
    return _SPACES[key]


def _policy_columns(spec: Mapping[str, Any]) -> int | None:
    """The action dimension a policy spec produces, or None if it cannot be told cheaply."""
    kind = spec.get("kind")
    if kind in ("scripted", "random"):
        return 3  # the Nao arm's Cartesian steps (casml.policies.scripted, smooth_random)
    if kind == "file":
        try:
            return int(resolve_policy(spec).shape[1])
        except (ValueError, OSError):
            return None  # the file's own validation reports it
    return None


def _n_cases(model: Any) -> int:
    """Cases a model keeps (a CASML case base; the training set size of another model)."""
    n = getattr(model, "n_cases_", None)
    if n is not None:
        return int(n)
    case_base = getattr(model, "case_base_", None)
    return len(case_base) if case_base is not None else 0
