"""The ``dataset`` experiment: learn from recorded episodes, approximate held-out ones.

No simulator: the episodes come from a data set (:func:`casml.datasets.load`:
an ``.npz`` or CSV file, a local Minari dataset).  The plan splits them once,
with the run's seed, into training and held-out episodes
(``experiment.split``: ``episodes`` holds out episodes at random,
``groups`` every run of some action sequences).  The held-out episodes of one
action sequence (one ``action_sequence_id``; without ids every episode is its
own) form a *target*: its actions (those of its longest held-out run) are
approximated through the model, from the first state of that run
(``start: held_out``) or from the model's start states (``start: model``,
the paper's way), and the approximation is scored against every held-out
run of the sequence (:func:`casml.metrics.evaluate`: the ``action`` metric
only where the data set says actions are displacements; the ``minmax``
metric against their spread).

Units ``<target>/i<instance>`` (``seq3/i00``, or ``ep12/i00`` without
ids), planned instance by instance and summarised by target (their group):
each trains model instance ``i`` on ``n_train`` training episodes (all of
them by default), drawn for that instance, and approximates the target, with
up to ``max_attempts`` attempts in one batch (:func:`casml.approximate_many`):
the first complete attempt is kept, the incomplete ones before it count as
failures, and a unit none of whose attempts completes is incomplete.

Seeding rule
------------
* ``(3,)``: the split (one for the run).
* ``(0, instance)``: the training episodes of instance ``instance`` (when
  ``n_train`` is set).
* ``(2, instance)``: the model's ``random_state``, the same for every
  target of the instance.
* ``(4, target, instance)``: the generator of the approximation.

A process trains each instance's model once and keeps it for the instance's
other targets (the model is seeded and its queries change nothing, so
this changes ``learn_s``, never a result).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

from casml.experiments.base import (
    ExperimentKind,
    OutputContext,
    UnitOutcome,
    WorkUnit,
    build_model,
    int_seed,
    replay_trajectories,
    unit_seed,
)
from casml.experiments.paper import (
    MAX_ATTEMPTS,
    N_INSTANCES_LIMIT,
    common_length,
    replay_approximation,
    space_of,
    width,
)
from casml.schemas.sections import ConfigFloat, ConfigInt, ConfigIntOrNone, Section, field_error

if TYPE_CHECKING:
    from casml.datasets import Dataset
    from casml.registry import Registry

__all__ = ["DatasetExperiment", "DatasetSection", "load_dataset_unit"]

STREAM_TRAIN, STREAM_MODEL, STREAM_SPLIT, STREAM_APPROXIMATE = 0, 2, 3, 4

_MINARI = "minari:"
_LEROBOT = "lerobot:"


def _resolve(path: str, info: ValidationInfo) -> Path:
    base = (info.context or {}).get("base_dir")
    resolved = Path(path).expanduser()
    if not resolved.is_absolute() and base is not None:
        resolved = Path(base) / resolved
    return resolved.resolve()


class DatasetSection(Section):
    """Learn from recorded episodes; approximate held-out ones (no simulator)."""

    kind: Literal["dataset"] = Field(description="Experiment type: 'dataset'.")
    data: str = Field(
        min_length=1,
        description="The data set: an .npz or .csv file (docs/datasets.md), a Minari or "
        "LeRobot dataset folder, relative to the config file; minari:<dataset_id>, a local "
        "Minari dataset; or lerobot:<folder>[?state=<features>&action=<features>], a local "
        "LeRobot dataset (never downloaded).",
    )
    minari_root: str | None = Field(
        None,
        description="Folder of the local Minari datasets for a minari:<dataset_id>, relative "
        "to the config file; null: the MINARI_DATASETS_PATH environment variable, else "
        "~/.minari/datasets.",
    )
    split: Literal["episodes", "groups"] = Field(
        "episodes",
        description="What is held out: 'episodes' (drawn at random; runs of one action sequence "
        "may be on both sides) or 'groups' (every run of some action sequences: generalisation "
        "to unseen sequences; needs action_sequence_id in the data).",
    )
    n_test: ConfigIntOrNone = Field(
        None,
        ge=1,
        description="Held-out episodes (split: episodes) or action sequences (split: groups); "
        "null: test_fraction of them.",
    )
    test_fraction: ConfigFloat | None = Field(
        None,
        gt=0,
        lt=1,
        description="Held-out fraction, rounded up, when n_test is null; null with n_test null: "
        "0.2.",
    )
    n_train: ConfigIntOrNone = Field(
        None,
        ge=1,
        description="Training episodes of each model instance, drawn (per instance) from those "
        "not held out; null: all of them.",
    )
    n_instances: ConfigInt = Field(
        1,
        ge=1,
        le=N_INSTANCES_LIMIT,
        description=f"Model instances (1 to {N_INSTANCES_LIMIT:,}), each with its own seed and "
        "its own draw of n_train training episodes; every instance approximates every target.",
    )
    start: Literal["held_out", "model"] = Field(
        "held_out",
        description="Where an approximation starts: 'held_out', the first state of the "
        "target's run; 'model', a start state drawn by the model (the paper's way).",
    )
    max_attempts: ConfigInt = MAX_ATTEMPTS

    @field_validator("data")
    @classmethod
    def _data_exists(cls, data: str, info: ValidationInfo) -> str:
        if data.startswith(_MINARI):
            if not data[len(_MINARI) :].strip("/ "):
                raise PydanticCustomError(
                    "dataset_id", "expected minari:<dataset_id>, got {data!r}", {"data": data}
                )
            return data
        if data.startswith(_LEROBOT):  # the folder is relative to the config file, like a path
            folder, sep, query = data[len(_LEROBOT) :].rpartition("?")
            if not sep:
                folder, query = query, ""
            return f"{_LEROBOT}{_resolve(folder, info)}{sep}{query}"
        resolved = _resolve(data, info)
        if not resolved.exists():
            raise PydanticCustomError(
                "file_not_found",
                "no such data set: {path} (relative paths are read from the config file's "
                "folder; a Minari dataset id is written minari:<dataset_id>)",
                {"path": str(resolved)},
            )
        return str(resolved)

    @field_validator("minari_root")
    @classmethod
    def _root_is_folder(cls, root: str | None, info: ValidationInfo) -> str | None:
        if root is None:
            return None
        resolved = _resolve(root, info)
        if not resolved.is_dir():
            raise PydanticCustomError(
                "not_a_folder",
                "no such folder: {path} (the folder of local Minari datasets)",
                {"path": str(resolved)},
            )
        return str(resolved)

    @model_validator(mode="after")
    def _one_test_size(self) -> DatasetSection:
        if self.n_test is not None and self.test_fraction is not None:
            raise field_error("test_fraction", "give n_test or test_fraction, not both")
        return self


# --------------------------------------------------------------------------- data
_CACHE_SIZE = 2
_data_cache: OrderedDict[tuple, tuple[Dataset, str]] = OrderedDict()
_model_cache: OrderedDict[tuple, Any] = OrderedDict()


def _fingerprint(data: str, root: str | None) -> tuple[tuple[str, int, int], ...]:
    """Path, modification time and size of the files a data set is read from."""
    try:
        if data.startswith(_LEROBOT) or Path(data, "meta", "info.json").is_file():
            from casml.datasets.lerobot import lerobot_files

            files = lerobot_files(data)
        elif data.startswith(_MINARI) or Path(data).is_dir():
            from casml.datasets.minari import data_folder

            files = sorted(f for f in data_folder(data, root).rglob("*") if f.is_file())
        else:
            files = [Path(data)]
        return tuple((str(f), f.stat().st_mtime_ns, f.stat().st_size) for f in files)
    except (OSError, ValueError):
        return ()  # reading the data set reports it


def _read(section: Mapping[str, Any]) -> tuple[Dataset, str]:
    """The section's data set and its digest, memoised per process while its files are unchanged."""
    from casml.datasets import load

    data, root = str(section["data"]), section.get("minari_root")
    key = (data, root, _fingerprint(data, root))
    if key in _data_cache:
        _data_cache.move_to_end(key)
        return _data_cache[key]
    dataset = load(data, minari_root=root)
    _data_cache[key] = (dataset, dataset.digest())
    while len(_data_cache) > _CACHE_SIZE:
        _data_cache.popitem(last=False)
    return _data_cache[key]


def _config_error(path: str, exc: Exception) -> Exception:
    from casml.errors import ConfigError, ConfigIssue

    return ConfigError([ConfigIssue(path, str(exc))])


def _targets(dataset: Dataset, test: NDArray) -> list[dict[str, Any]]:
    """The held-out episodes grouped by action sequence, in order of their first episode."""
    labels = dataset.groups if dataset.groups is not None else np.arange(len(dataset))
    by_label: dict[int, list[int]] = {}
    for k in test.tolist():
        by_label.setdefault(int(labels[k]), []).append(int(k))
    prefix = "seq" if dataset.groups is not None else "ep"
    targets = []
    for label, runs in by_label.items():
        longest = max(runs, key=lambda k: (dataset.episodes[k].n_steps, -k))
        targets.append({"label": f"{prefix}{label}", "runs": runs, "actions_from": longest})
    return targets


def load_dataset_unit(arrays: Mapping[str, NDArray]) -> dict[str, Any]:
    """Unpack a ``dataset`` unit's stored arrays.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        A unit's arrays (:meth:`DatasetExperiment.run_unit`).

    Returns
    -------
    dict
        ``actions`` (n_steps, action_dim): the approximated action sequence;
        ``reference``: list of the held-out runs' states (n_steps_k + 1,
        state_dim); ``approximated``: ndarray (n_steps + 1, state_dim) or
        None; ``candidates``: :class:`casml.SuccessorsBatch` or None;
        ``failures``: list of (step, state).
    """
    from casml.learner.successors import SuccessorsBatch

    lengths = arrays["reference_lengths"]
    reference = np.split(arrays["reference_states"], np.cumsum(lengths)[:-1])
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
        "reference": reference,
        "approximated": approx if len(approx) else None,
        "candidates": candidates,
        "failures": list(zip(arrays["failure_steps"], arrays["failure_states"], strict=True)),
    }


# --------------------------------------------------------------------------- the kind
class DatasetExperiment(ExperimentKind):
    """Learn from a recorded data set, approximate its held-out action sequences, measure."""

    unit_count_fields = ("n_instances",)
    trajectory_count_fields = ("n_train", "max_attempts")

    name = "dataset"
    Section = DatasetSection
    sections = ("model",)

    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Read and split the data set; units ``<target>/i<instance>``, grouped by target.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry
            The registry the run (or the config) uses.

        Returns
        -------
        list of WorkUnit
            Instance by instance, target by target.

        Raises
        ------
        casml.ConfigError
            For a data set that cannot be read (at ``experiment.data``) or
            split as asked (at ``experiment.n_test``, ``experiment.split``,
            ``experiment.n_train``).
        """
        exp = config["experiment"]
        try:
            dataset, digest = _read(exp)
        except (ValueError, OSError, ImportError) as exc:
            raise _config_error("experiment.data", exc) from None
        seed = int(config.get("seed", 0))
        by = exp.get("split", "episodes")
        try:
            train, test = dataset.split_indices(
                exp.get("n_test"),
                test_fraction=exp.get("test_fraction"),
                seed=unit_seed(seed, STREAM_SPLIT),
                by=by,
            )
        except ValueError as exc:
            field = "experiment.split" if "by='groups'" in str(exc) else "experiment.n_test"
            raise _config_error(field, exc) from None
        n_train = exp.get("n_train")
        if n_train is not None and n_train > len(train):
            raise _config_error(
                "experiment.n_train",
                ValueError(
                    f"{n_train} training episodes asked for, but {dataset.name} leaves "
                    f"{len(train)} of its {len(dataset)} episodes for training"
                ),
            )
        targets = _targets(dataset, test)
        n = int(exp["n_instances"])
        w = width(n)
        units: list[WorkUnit] = []
        for i in range(n):  # instance by instance: a process trains each instance's model once
            for t, target in enumerate(targets):
                units.append(
                    WorkUnit(
                        id=f"{target['label']}/i{i:0{w}d}",
                        index=len(units),
                        kind=self.name,
                        group=target["label"],
                        seed=seed,
                        sections={
                            "experiment": dict(exp),
                            "model": dict(config.get("model") or {}),
                        },
                        data={
                            "instance": i,
                            "target": t,
                            "label": target["label"],
                            "runs": tuple(target["runs"]),
                            "actions_from": target["actions_from"],
                            "train": tuple(int(k) for k in train),
                            "n_test_episodes": len(test),
                            "digest": digest,
                        },
                    )
                )
        return units

    def hashed_arrays(self, units: Sequence[WorkUnit]) -> list[NDArray]:
        """The data set's digest: an edited data file changes the run's hash.

        Parameters
        ----------
        units : sequence of WorkUnit
            The plan.

        Returns
        -------
        list of ndarray
            One array of the 32 bytes of the SHA-256 of the data set's content.
        """
        if not units:
            return []
        return [np.frombuffer(bytes.fromhex(units[0].data["digest"]), dtype=np.uint8)]

    def space(self, config: Mapping[str, Any], registry: Registry) -> dict[str, Any] | None:
        """The data set's metadata, for the observers (names, units, step seconds).

        Parameters
        ----------
        config : mapping
            The resolved run config.
        registry : casml.registry.Registry
            Unused: a data set needs no registry.

        Returns
        -------
        dict
            :func:`casml.experiments.space_of` of the data set.
        """
        dataset, _ = _read(config["experiment"])
        return space_of(dataset)

    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Train (or reuse) the instance's model, approximate the target, score it.

        Parameters
        ----------
        unit : WorkUnit
            A unit of :meth:`plan`.
        registry : casml.registry.Registry
            Where the model is built.

        Returns
        -------
        UnitOutcome
            The record (``complete``, ``attempts``, ``failures``, ``runs``,
            ``metrics`` in the state's units, ``timings``, ``space``) and the
            arrays of :func:`load_dataset_unit`.
        """
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            try:
                return self._run_unit(unit, registry)
            except Exception as exc:
                exc.add_note(f"in casml work unit {unit.id!r} (experiment {unit.kind})")
                raise

    def _model(
        self, unit: WorkUnit, registry: Registry, dataset: Dataset, digest: str
    ) -> tuple[Any, list[int], bool]:
        exp, data = unit.sections["experiment"], unit.data
        instance = int(data["instance"])
        pool = list(data["train"])
        n_train = exp.get("n_train")
        if n_train is not None and n_train < len(pool):
            rng = np.random.default_rng(unit_seed(unit.seed, STREAM_TRAIN, instance))
            pool = sorted(int(k) for k in rng.choice(pool, size=int(n_train), replace=False))
        random_state = int_seed(unit_seed(unit.seed, STREAM_MODEL, instance))
        key = (
            registry.signature(),
            digest,
            repr(sorted(unit.sections["model"].items())),
            tuple(pool),
            random_state,
        )
        if key in _model_cache:
            _model_cache.move_to_end(key)
            return _model_cache[key], pool, True
        model = build_model(unit.sections["model"], registry, random_state=random_state)
        episodes = [dataset.episodes[k] for k in pool]
        model.fit(episodes)
        model.successors(episodes[0].states[0], episodes[0].actions[0])  # fits a lazy scorer now
        _model_cache.clear()  # one model per process: the next units are the same instance's
        _model_cache[key] = model
        return model, pool, False

    def _run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        from casml.experiments.paper import _n_cases
        from casml.learner.approximate import approximate_many
        from casml.metrics.paper import evaluate

        t0 = time.perf_counter()
        exp, data = unit.sections["experiment"], unit.data
        dataset, digest = _read(exp)
        if digest != data["digest"]:
            raise RuntimeError(
                f"{dataset.name} changed since the run was planned (its content digest "
                "differs); run again"
            )
        space = space_of(dataset)
        t_read = time.perf_counter()
        model, pool, reused = self._model(unit, registry, dataset, digest)
        t_learned = time.perf_counter()

        runs = [dataset.episodes[k] for k in data["runs"]]
        source = dataset.episodes[int(data["actions_from"])]
        actions = np.array(source.actions)
        max_attempts = int(exp.get("max_attempts", 10))
        initial = None
        if exp.get("start", "held_out") == "held_out":
            initial = np.repeat(source.states[:1], max_attempts, axis=0)
        instance, target = int(data["instance"]), int(data["target"])
        rng = np.random.default_rng(unit_seed(unit.seed, STREAM_APPROXIMATE, target, instance))
        batch = approximate_many(model, actions, max_attempts, rng, initial_states=initial)
        complete = np.flatnonzero(batch.complete)
        chosen = int(complete[0]) if complete.size else None
        n_failed = chosen if chosen is not None else max_attempts
        failure_steps = batch.failed_at[:n_failed].astype(np.int64)
        failure_states = batch.states[np.arange(n_failed), failure_steps]

        d = dataset.metadata.state_dim
        displacement = bool(dataset.metadata.action_is_displacement)
        arrays: dict[str, NDArray] = {}
        if chosen is not None:
            approx = batch.states[chosen]
            states = [r.states for r in runs]
            reference: Any = np.stack(states) if len({len(s) for s in states}) == 1 else states
            metrics = evaluate(approx, reference, actions, action_is_displacement=displacement)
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

        arrays.update(
            actions=actions,
            approximated=approx,
            reference_states=np.concatenate([r.states for r in runs]),
            reference_lengths=np.array([len(r.states) for r in runs], dtype=np.int64),
            failure_steps=failure_steps,
            failure_states=failure_states.reshape(-1, d),
        )
        n_cases = _n_cases(model)
        n_observations = int(
            getattr(model, "n_observations_", sum(dataset.episodes[k].n_steps for k in pool))
        )
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "instance": instance,
            "target": data["label"],
            "runs": [int(k) for k in data["runs"]],
            "n_runs": len(runs),
            "actions_from": int(data["actions_from"]),
            "n_steps": len(actions),
            "start": exp.get("start", "held_out"),
            "complete": chosen is not None,
            "attempts": (chosen + 1) if chosen is not None else max_attempts,
            "failures": int(n_failed),
            "failure_steps": [int(s) for s in failure_steps],
            "n_train_episodes": len(pool),
            "n_test_episodes": int(data["n_test_episodes"]),
            "n_cases": int(n_cases),
            "n_observations": n_observations,
            "retained_fraction": float(n_cases / n_observations) if n_observations else 0.0,
            "metrics": metrics,
            "metrics_absent": {}
            if displacement
            else {
                "action": "the data set's actions are not commanded state displacements "
                "(metadata action_is_displacement is false)"
            },
            "data": {"name": dataset.name, "digest": digest, "n_episodes": len(dataset)},
            "space": space,
            "seed": {
                "run_seed": unit.seed,
                "split": [STREAM_SPLIT],
                "train": [STREAM_TRAIN, instance],
                "model": [STREAM_MODEL, instance],
                "approximate": [STREAM_APPROXIMATE, target, instance],
            },
            "timings": {
                "read_s": t_read - t0,
                "learn_s": 0.0 if reused else t_learned - t_read,
                "approximate_s": t_done - t_learned,
                "total_s": t_done - t0,
            },
        }
        return UnitOutcome(record, arrays)

    # -- outputs ---------------------------------------------------------------------
    def replay(
        self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray], observers: Any
    ) -> None:
        """Send the held-out runs, the failures, the approximation and the record.

        Parameters
        ----------
        unit : str
            The unit's id.
        record : mapping
            Its record.
        arrays : mapping of str to ndarray
            Its arrays (:func:`load_dataset_unit`).
        observers : casml.hooks.manager.PluginManager
            The hook facade.
        """
        data = load_dataset_unit(arrays)
        reference = ((s, data["actions"][: len(s) - 1]) for s in data["reference"])
        replay_trajectories(observers, unit, "reference", reference)
        replay_approximation(unit, record, data, observers)

    def csv_columns(self) -> tuple[str, ...]:
        """Per-unit CSV columns besides the metrics and timings."""
        return (
            "unit",
            "group",
            "instance",
            "complete",
            "attempts",
            "failures",
            "n_runs",
            "n_steps",
            "n_train_episodes",
            "n_cases",
            "n_observations",
            "retained_fraction",
        )

    def figures(self, context: OutputContext) -> list[Path]:
        """The metrics of every unit, and the first target's runs against its approximations.

        ``figures/dataset_metrics`` (a bar per metric over the complete units)
        and ``figures/dataset_trajectory`` (the held-out runs of the first
        target against every instance's approximation of it, over the steps
        they share), each dimension named as the data set names it.

        Parameters
        ----------
        context : casml.experiments.OutputContext
            The finished run's units, records, summary and arrays.

        Returns
        -------
        list of pathlib.Path
            The files written (none for a run without units).
        """
        from casml.reports import figures

        if not context.records:
            return []
        fig_dir = context.output_dir / "figures"
        space = next((r.get("space") for r in context.records if r.get("space")), None) or {}
        data_name = Path(str(context.config["experiment"]["data"])).name
        per_unit: dict[str, Any] = {
            m: [(r["metrics"] or {}).get(m) for r in context.records]
            for m in context.summary["all"]["metrics"]
        }
        paths = [
            figures.metrics_bar(
                per_unit,
                fig_dir / "dataset_metrics.png",
                title=f"Approximation error of held-out episodes ({data_name})",
                state_units=space.get("state_units"),
                formats=context.formats,
            )
        ]
        first = context.units[0].group
        reference: list[NDArray] = []
        approximations: list[NDArray] = []
        for unit, record in zip(context.units, context.records, strict=True):
            if unit.group != first:
                continue
            data = load_dataset_unit(context.load_arrays(unit.id))
            reference = list(data["reference"])
            if record["complete"]:
                approximations.append(data["approximated"])
        ref = np.stack(common_length(reference))
        app = (
            np.stack(common_length(approximations))[:, : ref.shape[1]]
            if approximations
            else np.empty((0, *ref.shape[1:]))
        )
        if len(app) and app.shape[1] < ref.shape[1]:
            ref = ref[:, : app.shape[1]]
        kwargs: dict[str, Any] = {
            k: space.get(k)
            for k in ("state_names", "state_units", "step_seconds")
            if space.get(k) is not None
        }
        paths.append(
            figures.trajectory_comparison(
                ref,
                app,
                fig_dir / "dataset_trajectory.png",
                title=f"Held-out runs vs approximations ({data_name}, {first})",
                n_units=sum(1 for u in context.units if u.group == first),
                formats=context.formats,
                **kwargs,
            )
        )
        return paths
