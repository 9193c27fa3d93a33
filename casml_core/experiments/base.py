"""What an experiment kind is: its section, its plan of work units, ``run_unit``, its outputs.

An experiment kind is a class registered under the kind ``"experiment"``
(``registry.add("experiment", "pkg.module:MyKind")``).  It owns

* its config section (:attr:`ExperimentKind.Section`, the ``experiment``
  section with a ``kind`` literal) and the other sections it needs
  (:attr:`ExperimentKind.sections`: ``backend``, ``policies``, ``model``);
* its plan: :meth:`ExperimentKind.plan` splits a resolved config into
  picklable :class:`WorkUnit` objects;
* :meth:`ExperimentKind.run_unit`, which runs one unit in any process and
  returns a :class:`UnitOutcome` (a JSON-able record and named arrays);
* what a finished unit tells the observer plugins (:meth:`ExperimentKind.replay`),
  its summary, its CSV columns and its figures.

The runner (:mod:`casml.runs.runner`) asks the registry for the kind and never
looks inside a unit; adding a kind is a new module and one registration.

Seeding rule
------------
Every random draw of a unit comes from ``np.random.SeedSequence(seed,
spawn_key=key)`` (:func:`unit_seed`), where ``seed`` is the run's seed and
``key`` names the stream and the unit's coordinates, never the order of
execution, so one seed gives one result, bit for bit, whatever ``n_jobs``,
the executor or how often the run was resumed.  Each unit runs its numerical
libraries single-threaded (:func:`threadpoolctl.threadpool_limits`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

if TYPE_CHECKING:
    from casml.registry import Registry

__all__ = [
    "ExperimentKind",
    "OutputContext",
    "UnitOutcome",
    "WorkUnit",
    "backend_from_section",
    "build_model",
    "int_seed",
    "replay_trajectories",
    "unit_seed",
]


def unit_seed(run_seed: int, *key: int) -> np.random.SeedSequence:
    """The seed sequence of one random stream of one unit.

    Parameters
    ----------
    run_seed : int
        The run's ``seed``.
    *key : int
        Stream number, then the unit's coordinates (the kind's docstring says which).

    Returns
    -------
    numpy.random.SeedSequence
        ``SeedSequence(run_seed, spawn_key=key)``.
    """
    return np.random.SeedSequence(int(run_seed), spawn_key=tuple(int(k) for k in key))


def int_seed(seq: np.random.SeedSequence) -> int:
    """A 32-bit integer seed drawn from ``seq`` (for APIs that take an int).

    Parameters
    ----------
    seq : numpy.random.SeedSequence

    Returns
    -------
    int
    """
    return int(seq.generate_state(1, dtype=np.uint32)[0])


@dataclass(frozen=True, eq=False)
class WorkUnit:
    """One independent piece of a run: plain data, picklable.

    Parameters
    ----------
    id : str
        The unit's name, unique in its run: ``"i07"``, ``"r0.001/i07"``, ...
    index : int
        Position in the run's plan (the order results are reported in).
    kind : str
        The experiment kind that planned it and runs it.
    group : str
        Units of one group are summarised together (``"all"`` by default).
    seed : int
        The run's seed.
    sections : dict
        The resolved config sections the unit needs (``experiment``,
        ``backend``, ``model``, ...), as plain dicts.
    data : dict
        The kind's own coordinates and arrays (instance numbers, policies...).
    """

    id: str
    index: int
    kind: str
    group: str
    seed: int
    sections: dict[str, Any]
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class UnitOutcome:
    """What a unit returns: a JSON-able record and named arrays.

    Attributes
    ----------
    record : dict
        JSON-able; at least ``unit``, ``index``, ``kind``, ``group``,
        ``complete`` (bool), ``metrics`` (dict or None) and ``timings`` (s).
    arrays : dict of str to ndarray
        Stored in the unit's ``.npz`` (``allow_pickle=False``).
    """

    record: dict[str, Any]
    arrays: dict[str, NDArray] = field(default_factory=dict)


@dataclass(frozen=True)
class OutputContext:
    """What a kind's :meth:`ExperimentKind.figures` may read.

    Parameters
    ----------
    output_dir : pathlib.Path
        The run's folder; figures go to ``output_dir / "figures"``.
    config : dict
        The resolved run config.
    units : list of WorkUnit
        The run's units, in plan order.
    records : list of dict
        Their records, in the same order.
    summary : dict
        :meth:`ExperimentKind.summarize` of the records.
    load_arrays : callable
        ``load_arrays(unit_id) -> dict of ndarray``: a finished unit's arrays.
    formats : tuple of str
        File formats of the figures (``("png",)``, or also ``"svg"``/``"pdf"``).
    """

    output_dir: Path
    config: dict[str, Any]
    units: list[WorkUnit]
    records: list[dict[str, Any]]
    summary: dict[str, Any]
    load_arrays: Any
    formats: tuple[str, ...] = ("png",)


class ExperimentKind:
    """Base class of experiment kinds; subclass it and register the subclass.

    Subclasses set :attr:`name`, :attr:`Section` and :attr:`sections`, and
    implement :meth:`plan` and :meth:`run_unit`; the other methods have
    defaults that suit a kind whose records carry ``metrics`` dicts.

    Attributes
    ----------
    name : str
        The ``experiment.kind`` value that selects it.
    Section : type of pydantic.BaseModel
        The ``experiment`` section; its ``kind`` field is ``Literal[name]``.
    sections : tuple of str
        The top-level sections it reads besides ``experiment``, ``seed`` and
        the run's own (``logging``, ``executor``, ``output``): a subset of
        ``("backend", "policies", "model")``.  A config that gives a section
        the kind does not read is refused, naming the section.
    """

    name: ClassVar[str] = ""
    Section: ClassVar[type[BaseModel]] = BaseModel
    sections: ClassVar[tuple[str, ...]] = ("backend", "policies", "model")
    unit_count_fields: ClassVar[tuple[str, ...]] = ()
    """Section fields whose product is the number of units (a list counts its length):
    how the runner sizes a plan before the kind makes it (see ``casml.runs.runner``)."""
    trajectory_count_fields: ClassVar[tuple[str, ...]] = ()
    """Section fields whose sum is the number of trajectories a unit holds."""

    # -- configuration ---------------------------------------------------------------
    def section(self, registry: Registry) -> type[BaseModel]:
        """The ``experiment`` section to validate with, for the contributions of ``registry``.

        The default is :attr:`Section`; a kind whose section holds
        registry-named parts (the planning kind's task and planners) builds
        them here, typed, so that validation and ``docs/configs.md`` know
        their fields.

        Parameters
        ----------
        registry : casml.registry.Registry
            The registry the run config is built for.

        Returns
        -------
        type of pydantic.BaseModel
            A subclass of :attr:`Section` (or it).
        """
        return self.Section

    def check_config(self, config: Any, registry: Registry) -> list[tuple[str, str]]:
        """Problems across sections of a validated config, as ``(path, message)``.

        Called by the config's validation, so ``casml validate`` reports them.
        Keep it cheap (no simulator is built here): it runs on every validation.

        Parameters
        ----------
        config : casml.schemas.RunConfig
            The validated config.
        registry : casml.registry.Registry
            The registry the config was validated against.

        Returns
        -------
        list of (str, str)
            Dotted paths and messages; empty when the config fits the kind.
        """
        return []

    def result_keys(self) -> tuple[str, ...]:
        """The config sections that determine the results (and the run's hash)."""
        return ("experiment", *self.sections, "seed")

    # -- work ------------------------------------------------------------------------
    def plan(self, config: Mapping[str, Any], registry: Registry) -> list[WorkUnit]:
        """Split a resolved config into work units, in reporting order.

        Parameters
        ----------
        config : mapping
            The resolved run config (``RunConfig.model_dump(mode="json")``).
        registry : casml.registry.Registry
            The run's registry (models, backends, sources by name).

        Returns
        -------
        list of WorkUnit
        """
        raise NotImplementedError(f"{type(self).__name__}.plan is not implemented")

    def hashed_arrays(self, units: Sequence[WorkUnit]) -> list[NDArray]:
        """Arrays that determine the results besides the config (e.g. policies read from files).

        Parameters
        ----------
        units : sequence of WorkUnit

        Returns
        -------
        list of ndarray
        """
        return []

    def space(self, config: Mapping[str, Any], registry: Registry) -> dict[str, Any] | None:
        """The robot's spaces for the observers (names, units), or None if the kind has none.

        Called once in the main process before the units run, so the Rerun
        sink can name every dimension.

        Parameters
        ----------
        config : mapping
            The resolved run config.
        registry : casml.registry.Registry

        Returns
        -------
        dict or None
            :meth:`casml.backends.SpaceInfo.to_dict` plus ``step_seconds``.
        """
        return None

    def check_units(self, units: Sequence[WorkUnit], registry: Registry) -> None:
        """Check the plan in the main process before any unit is fanned out.

        The default builds each distinct model section once, so that an
        invalid strategy parameter is a config error before any work.

        Parameters
        ----------
        units : sequence of WorkUnit
        registry : casml.registry.Registry
        """
        seen: set[str] = set()
        for unit in units:
            section = unit.sections.get("model")
            if section is None or repr(section) in seen:
                continue
            seen.add(repr(section))
            build_model(section, registry)

    def run_unit(self, unit: WorkUnit, registry: Registry) -> UnitOutcome:
        """Run one unit from scratch, in any process.

        Parameters
        ----------
        unit : WorkUnit
        registry : casml.registry.Registry
            The registry of the process running it.

        Returns
        -------
        UnitOutcome
        """
        raise NotImplementedError(f"{type(self).__name__}.run_unit is not implemented")

    # -- outputs ---------------------------------------------------------------------
    def replay(
        self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray], observers: Any
    ) -> None:
        """Tell the observer plugins about a finished unit.

        The default sends ``casml_unit_finished`` only.

        Parameters
        ----------
        unit : str
            The unit's id.
        record : mapping
            Its record.
        arrays : mapping of str to ndarray
            Its arrays.
        observers : casml.hooks.manager.PluginManager
            The hook facade (``trajectory``, ``prediction_failure``,
            ``unit_finished``).
        """
        observers.unit_finished(unit=unit, record=dict(record))

    def summarize(self, records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """Aggregate unit records over the run and per group.

        Parameters
        ----------
        records : sequence of dict
            Unit records in plan order.

        Returns
        -------
        dict
            ``{"all": summary, "groups": {label: summary}}``
            (:func:`casml.runs.reporting.summarize`).
        """
        from casml.reports.summaries import summarize

        return summarize(records)

    def csv_columns(self) -> tuple[str, ...]:
        """Columns of the per-unit CSV besides the metrics and timings."""
        return ("unit", "group", "complete")

    def figures(self, context: OutputContext) -> list[Path]:
        """Draw the kind's figures; the default draws none.

        Parameters
        ----------
        context : OutputContext

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        return []


def build_model(section: Mapping[str, Any], registry: Registry, **kwargs: Any) -> Any:
    """A transition model from a ``model`` section ``{name: ..., ...}`` (default ``casml``).

    Parameters
    ----------
    section : mapping
        The resolved ``model`` section.
    registry : casml.registry.Registry
        Where the model's name (and its strategies) are looked up.
    **kwargs
        Constructor arguments besides the section (``random_state``).

    Returns
    -------
    casml.TransitionModel

    Raises
    ------
    casml.ConfigError
        For an unknown model name or invalid parameters, at ``model.*``.
    """
    name = section.get("name", "casml")
    cls = registry.load("model", name, "model")
    from_config = getattr(cls, "from_config", None)
    if from_config is not None:
        return from_config(section, registry=registry, **kwargs)
    params = {k: v for k, v in section.items() if k != "name"}
    return cls(**params, **kwargs)


def replay_trajectories(
    observers: Any, unit: str, role: str, trajectories: Iterable[tuple[NDArray, NDArray]]
) -> None:
    """Send a finished unit's trajectories of one role to the observers, in order.

    What every kind's :meth:`ExperimentKind.replay` does with its sampled,
    reference or planned trajectories (``candidates`` None: those are the
    approximation's).

    Parameters
    ----------
    observers : casml.hooks.manager.PluginManager
        The hook facade.
    unit : str
        The unit's id.
    role : str
        ``"sampled"``, ``"reference"``, ``"approximated"`` (see
        :data:`casml.plugins.sinks.rerun.ROLES`).
    trajectories : iterable of (ndarray, ndarray)
        ``(states, actions)`` of each, shapes (n_steps + 1, state_dim) and
        (n_steps, action_dim); the ``index`` sent is its position.
    """
    for index, (states, actions) in enumerate(trajectories):
        observers.trajectory(
            unit=unit, role=role, index=index, states=states, actions=actions, candidates=None
        )


def backend_from_section(section: Mapping[str, Any], registry: Registry) -> Any:
    """The backend a ``backend`` section ``{name: ..., **params}`` describes.

    Parameters
    ----------
    section : mapping
        The resolved ``backend`` section.
    registry : casml.registry.Registry

    Returns
    -------
    casml.backends.Backend
    """
    params = {k: v for k, v in section.items() if k != "name"}
    return registry.make_backend(section["name"], **params)
