"""What casml's parts promise each other: space metadata and three protocols.

:class:`SpaceInfo` describes a robot's state and action spaces: their
dimensions, per-dimension names, units and bounds, and whether an action is a
commanded state displacement (the Nao arm's, and the paper's, case).  Every
trajectory source declares one (``backend.metadata``, ``source.metadata``);
metrics, policy files and figures read it instead of assuming three
Cartesian axes.

The protocols are structural (:class:`typing.Protocol`, checkable with
``isinstance``); their conformance checks are in :mod:`casml.testing`:

* :class:`TransitionModel`: a learned dynamics model (``casml.CASML`` is one);
* :class:`Policy`: chooses an action from a state, ``act(state, t, rng)``;
* :class:`TrajectorySource`: where trajectories come from (a simulator driven
  by a policy, :class:`casml.sources.simulation.BackendSource`; later an environment or
  a recorded data set).

Examples
--------
>>> from casml.learner.protocols import SpaceInfo
>>> info = SpaceInfo(state_dim=3, action_dim=1, state_names=("cos", "sin", "omega"),
...                  action_names=("torque",), action_units=("N m",),
...                  action_low=(-2.0,), action_high=(2.0,))
>>> info.action_names, info.state_units, info.state_low
(('torque',), ('', '', ''), (-inf, -inf, -inf))
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from casml.learner.successors import Successors, SuccessorsBatch
    from casml.learner.trajectory import Trajectory

__all__ = ["Policy", "SpaceInfo", "TrajectorySource", "TransitionModel"]

_FORBIDDEN_IN_NAMES = (",", ";", "|", "\t", "\n", "\r", '"')


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"SpaceInfo.{name} must be an int >= 1, got {value!r}")
    return int(value)


def _names(value: Sequence[str], dim: int, name: str, default: str) -> tuple[str, ...]:
    if isinstance(value, str):
        raise ValueError(f"SpaceInfo.{name} must be a sequence of str, got the str {value!r}")
    names = tuple(value) if len(value) else tuple(f"{default}{i}" for i in range(dim))
    if len(names) != dim:
        raise ValueError(f"SpaceInfo.{name} must hold {dim} names, got {len(names)}: {names}")
    for item in names:
        if not isinstance(item, str) or not item or item != item.strip():
            raise ValueError(
                f"SpaceInfo.{name}: every name must be a non-empty str without surrounding "
                f"spaces, got {item!r}"
            )
        if any(c in item for c in _FORBIDDEN_IN_NAMES) or _is_number(item):
            raise ValueError(
                f"SpaceInfo.{name}: {item!r} is a number or holds a comma, semicolon, '|', "
                "tab, quote or line break (names head the columns of CSV files)"
            )
    folded = [n.lower() for n in names]
    if len(set(folded)) != len(folded):
        raise ValueError(f"SpaceInfo.{name} must be distinct (ignoring case), got {names}")
    return names


def _units(value: Sequence[str], dim: int, name: str) -> tuple[str, ...]:
    if isinstance(value, str):
        raise ValueError(f"SpaceInfo.{name} must be a sequence of str, got the str {value!r}")
    units = tuple(value) if len(value) else ("",) * dim
    if len(units) != dim or not all(isinstance(u, str) for u in units):
        raise ValueError(f"SpaceInfo.{name} must hold {dim} str, got {units!r}")
    return units


def _bounds(value: Sequence[float], dim: int, name: str, fill: float) -> tuple[float, ...]:
    try:
        bounds = tuple(float(v) for v in value) if len(value) else (fill,) * dim
    except (TypeError, ValueError):
        raise ValueError(f"SpaceInfo.{name} must be a sequence of numbers, got {value!r}") from None
    if len(bounds) != dim:
        raise ValueError(f"SpaceInfo.{name} must hold {dim} numbers, got {len(bounds)}")
    if any(math.isnan(b) for b in bounds):
        raise ValueError(f"SpaceInfo.{name} must not hold NaN (use ±inf for no bound)")
    return bounds


@dataclass(frozen=True)
class SpaceInfo:
    """The state and action spaces of a robot, declared by its trajectory source.

    Every sequence is normalised to a tuple with one entry per dimension; an
    empty one (the default) takes the default named below.  The object is
    immutable, hashable and comparable, and :meth:`to_dict` /
    :meth:`from_dict` turn it into plain data and back.

    Parameters
    ----------
    state_dim : int
        Length of a state vector, >= 1.
    action_dim : int
        Length of an action vector, >= 1.
    state_names : sequence of str, default=()
        One name per state dimension (``x, y, z`` for the Nao arm); distinct
        ignoring case, non-empty, not a number, without surrounding spaces,
        commas, semicolons, ``|``, tabs, quotes or line breaks (they head CSV
        columns).  Default ``s0, s1, ...``.
    state_units : sequence of str, default=()
        One unit per state dimension (``m``); ``""`` for unknown or
        dimensionless.  Default all ``""``.
    action_names : sequence of str, default=()
        One name per action dimension (``dx, dy, dz`` for the Nao arm), the
        header of a policy file (:func:`casml.policies.load_actions`).
        Default ``a0, a1, ...``.
    action_units : sequence of str, default=()
        One unit per action dimension.  Default all ``""``.
    state_low, state_high : sequence of float, default=()
        Per-dimension bounds of the states the source can produce; ``-inf`` /
        ``inf`` for none (the default).
    action_low, action_high : sequence of float, default=()
        Per-dimension bounds of a meaningful action; ``-inf`` / ``inf`` for
        none (the default).  Declarative: a backend may clip differently (the
        Nao arm caps the Euclidean norm, inside the ``±max_step`` box it
        declares).
    action_is_displacement : bool, default=False
        Whether an action is a commanded state displacement, in the state's
        units (requires ``action_dim == state_dim``).  It decides whether
        the ``action`` metric means anything (:func:`casml.metrics.evaluate`)
        and whether action-offset adaptation applies.

    Attributes
    ----------
    state_bounds, action_bounds : tuple of ndarray
        ``(low, high)`` as float arrays (properties).

    Raises
    ------
    ValueError
        For a non-positive dimension, a sequence of the wrong length, an
        empty, repeated, numeric or comma-holding name, a NaN bound, a low bound above
        its high bound, or a displacement action whose dimension differs from
        the state's.
    """

    state_dim: int
    action_dim: int
    state_names: Sequence[str] = ()
    state_units: Sequence[str] = ()
    action_names: Sequence[str] = ()
    action_units: Sequence[str] = ()
    state_low: Sequence[float] = ()
    state_high: Sequence[float] = ()
    action_low: Sequence[float] = ()
    action_high: Sequence[float] = ()
    action_is_displacement: bool = False

    def __post_init__(self) -> None:
        ds = _positive_int(self.state_dim, "state_dim")
        da = _positive_int(self.action_dim, "action_dim")
        if not isinstance(self.action_is_displacement, bool | np.bool_):
            raise ValueError(
                "SpaceInfo.action_is_displacement must be True or False, got "
                f"{self.action_is_displacement!r}"
            )
        values: dict[str, Any] = {
            "state_dim": ds,
            "action_dim": da,
            "state_names": _names(self.state_names, ds, "state_names", "s"),
            "state_units": _units(self.state_units, ds, "state_units"),
            "action_names": _names(self.action_names, da, "action_names", "a"),
            "action_units": _units(self.action_units, da, "action_units"),
            "state_low": _bounds(self.state_low, ds, "state_low", -math.inf),
            "state_high": _bounds(self.state_high, ds, "state_high", math.inf),
            "action_low": _bounds(self.action_low, da, "action_low", -math.inf),
            "action_high": _bounds(self.action_high, da, "action_high", math.inf),
            "action_is_displacement": bool(self.action_is_displacement),
        }
        for space in ("state", "action"):
            low, high = values[f"{space}_low"], values[f"{space}_high"]
            bad = [i for i, (lo, hi) in enumerate(zip(low, high, strict=True)) if lo > hi]
            if bad:
                names = values[f"{space}_names"]
                pairs = ", ".join(f"{names[i]}: {low[i]} > {high[i]}" for i in bad)
                raise ValueError(f"SpaceInfo.{space}_low must be <= {space}_high: {pairs}")
        if values["action_is_displacement"] and da != ds:
            raise ValueError(
                "SpaceInfo.action_is_displacement=True needs action_dim == state_dim (an "
                f"action is a state displacement), got action_dim={da}, state_dim={ds}"
            )
        for key, value in values.items():
            object.__setattr__(self, key, value)

    @property
    def state_bounds(self) -> tuple[NDArray, NDArray]:
        """``(state_low, state_high)`` as float arrays of shape (state_dim,)."""
        return np.array(self.state_low, dtype=float), np.array(self.state_high, dtype=float)

    @property
    def action_bounds(self) -> tuple[NDArray, NDArray]:
        """``(action_low, action_high)`` as float arrays of shape (action_dim,)."""
        return np.array(self.action_low, dtype=float), np.array(self.action_high, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain data (ints, str, lists of str and float, bool).

        Infinite bounds stay ``float("inf")``; a JSON writer that refuses
        them should map them to null itself.

        Returns
        -------
        dict
            ``{field: value}``, every field of the class; :meth:`from_dict`
            rebuilds an equal object.
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SpaceInfo:
        """Rebuild a :class:`SpaceInfo` from :meth:`to_dict`'s output.

        Parameters
        ----------
        data : mapping
            Field names to values; unknown keys are refused, missing optional
            ones take their defaults; ``None`` for a bound means unbounded.

        Returns
        -------
        SpaceInfo
            Validated as the constructor validates.

        Raises
        ------
        ValueError
            For an unknown key or an invalid value.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"SpaceInfo: unknown fields {unknown}; known: {sorted(known)}")
        values = dict(data)
        for key in ("state_low", "action_low", "state_high", "action_high"):
            if key in values and values[key] is not None:
                fill = -math.inf if key.endswith("_low") else math.inf
                values[key] = [fill if v is None else v for v in values[key]]
            elif key in values:
                values[key] = ()
        return cls(**values)


@runtime_checkable
class TransitionModel(Protocol):
    """A learned dynamics model: successor-state distributions of ``(state, action)``.

    Scikit-learn's conventions: ``fit`` returns ``self`` and discards what was
    learned before; fitted state ends in ``_``, so ``isinstance(model,
    TransitionModel)`` holds only once the model is fitted (``state_dim_`` and
    ``action_dim_`` exist from then on); before, every query raises
    :class:`casml.NotFittedError`.  :func:`casml.testing.check_model`
    checks these rules.

    Attributes
    ----------
    state_dim_ : int
        Length of a state vector, fixed by the first experience.
    action_dim_ : int
        Length of an action vector, fixed by the first experience.
    """

    state_dim_: int
    action_dim_: int

    def fit(self, trajectories: Iterable[Trajectory]) -> Self:
        """Learn from whole episodes, discarding anything learned before.

        Parameters
        ----------
        trajectories : iterable of Trajectory
            One episode each, all of one state and action dimension; episodes
            may have different lengths.

        Returns
        -------
        self
            The fitted model.
        """
        ...

    def observe(
        self,
        state: ArrayLike,
        action: ArrayLike,
        next_state: ArrayLike,
        *,
        new_episode: bool | None = None,
    ) -> Self:
        """Learn one experience ``⟨s, a, s'⟩`` (online; scikit-learn's ``partial_fit``).

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The state the action was taken in.
        action : array-like of shape (action_dim,)
            The action.
        next_state : array-like of shape (state_dim,)
            The state it led to.
        new_episode : bool or None, default=None
            Whether ``state`` starts an episode; None: when it does not
            continue the previous experience.

        Returns
        -------
        self
            The updated model.
        """
        ...

    def successors(self, state: ArrayLike, action: ArrayLike) -> Successors:
        """The successor distribution of one query.

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The query state.
        action : array-like of shape (action_dim,)
            The query action.

        Returns
        -------
        Successors
            ``states`` of shape (n_candidates, state_dim) and ``probs`` summing
            to 1; empty when the model cannot predict (a prediction failure).
        """
        ...

    def successors_batch(self, states: ArrayLike, actions: ArrayLike) -> SuccessorsBatch:
        """The successor distributions of many queries; ``batch[q]`` equals ``successors(q)``.

        Parameters
        ----------
        states : array-like of shape (n_queries, state_dim)
            The query states.
        actions : array-like of shape (n_queries, action_dim)
            The query actions, one per state.

        Returns
        -------
        SuccessorsBatch
            Query ``q``'s candidates are ``batch[q]``.
        """
        ...

    def sample_initial(self, rng: np.random.Generator) -> NDArray:
        """Draw a start state.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the draw.

        Returns
        -------
        ndarray of shape (state_dim,)
            A start state the caller may modify.
        """
        ...


@runtime_checkable
class Policy(Protocol):
    """Chooses actions: ``act(state, t, rng)`` is the action at step ``t`` in ``state``.

    Closed loop in general; an open-loop action sequence is the special case
    :class:`casml.policies.ActionSequence`, which rollouts and approximations
    recognise and run without calling ``act`` (bit for bit what the array
    gives).  ``reset()`` is called at the start of every episode, before the
    first ``act``; a policy that keeps state between steps clears it there.
    :func:`casml.testing.check_policy` checks these rules.

    Attributes
    ----------
    action_dim : int
        Length of an action vector.
    n_steps : int or None
        Number of actions of an episode; None: the policy does not know, and
        the trajectory source (or an explicit ``n_steps`` argument) ends the
        episode.
    """

    @property
    def action_dim(self) -> int:
        """Length of an action vector."""
        ...

    @property
    def n_steps(self) -> int | None:
        """Number of actions of an episode, or None when the source ends it."""
        ...

    def reset(self) -> None:
        """Start an episode; called before its first :meth:`act`."""
        ...

    def act(self, state: NDArray, t: int, rng: np.random.Generator) -> NDArray:
        """The action to take in ``state`` at step ``t``.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state (read-only: copy it to keep it).
        t : int
            Step index in the episode, from 0.
        rng : numpy.random.Generator
            Source of any random draw, so a seed reproduces the episode.

        Returns
        -------
        ndarray of shape (action_dim,)
            The action.
        """
        ...


@runtime_checkable
class TrajectorySource(Protocol):
    """Where trajectories come from: a simulator driven by a policy, an environment, a data set.

    ``sample(n, seed)`` returns ``n`` episodes, the same ones bit for bit for
    one seed; episodes may have different lengths (an environment may end
    one early).  ``close()`` releases what the source holds and is
    idempotent.  :func:`casml.testing.check_source` checks these
    rules.

    Attributes
    ----------
    metadata : SpaceInfo
        The state and action spaces of the trajectories.
    """

    @property
    def metadata(self) -> SpaceInfo:
        """The state and action spaces of the trajectories."""
        ...

    def sample(self, n: int, seed: int) -> list[Trajectory]:
        """Sample ``n`` episodes.

        Parameters
        ----------
        n : int
            Number of episodes, >= 0.
        seed : int
            Root seed, >= 0: one seed, one list of episodes.

        Returns
        -------
        list of Trajectory
            ``n`` episodes, in order, of the dimensions of :attr:`metadata`.
        """
        ...

    def close(self) -> None:
        """Release the source's resources; calling it again does nothing."""
        ...
