"""The backend protocol and the template-method base class every backend shares.

A backend is a simulated robot seen through states and actions::

    state = backend.reset(seed=0)        # ndarray of shape (state_dim,)
    state = backend.step(action)         # action: ndarray of shape (action_dim,)
    backend.close()

:class:`BaseBackend` owns ``reset`` and ``step``: it seeds, validates and
clips actions, and keeps the simulation untouched when an action is refused.
A subclass fills in :meth:`BaseBackend._reset_sim` and
:meth:`BaseBackend._apply_action`, and declares its spaces
(:class:`~casml.learner.protocols.SpaceInfo`, ``backend.metadata``) through class
attributes: names, units, bounds, and whether an action is a state
displacement.
"""

from __future__ import annotations

import contextlib
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import real_dtype_problem
from casml.utils.validation import SCALAR_ERRORS, error_message, numbers_only

__all__ = ["Backend", "BaseBackend", "BaseParams", "SpaceInfo", "clip_norm", "validate_params"]

_FLOAT64 = np.dtype(np.float64)


@runtime_checkable
class Backend(Protocol):
    """What casml needs from a simulated robot.

    Attributes
    ----------
    state_dim : int
        Length of a state vector.
    action_dim : int
        Length of an action vector.
    metadata : SpaceInfo
        The state and action spaces: dimensions (equal to ``state_dim`` and
        ``action_dim``), per-dimension names, units and bounds, and whether an
        action is a commanded state displacement.
    done : bool, optional
        Not required: a backend whose simulator ends episodes (a Gymnasium
        environment that terminates or truncates) says so by ``done`` turning
        True after the step that ended one, until the next ``reset``; the
        rollouts (:func:`casml.rollout`) end the trajectory there.  A backend
        without the attribute never ends an episode.
    """

    state_dim: int
    action_dim: int

    @property
    def metadata(self) -> SpaceInfo:
        """The state and action spaces (:class:`~casml.learner.protocols.SpaceInfo`)."""
        ...

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode; an int reseeds, None keeps the current generator.

        Unlike gymnasium's ``Env.reset``, this returns the state alone (no
        info dict).

        Parameters
        ----------
        seed : int or None, default=None
            A non-negative int reseeds the backend's random generator, so one
            seed gives one episode, bit for bit; None keeps the current
            generator (built unseeded on first use), so consecutive episodes
            differ.

        Returns
        -------
        ndarray of shape (state_dim,)
            The first state (the hand position in metres for the Nao arm).
        """
        ...

    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply one action and return the next state.

        Parameters
        ----------
        action : ndarray of shape (action_dim,)
            The commanded action (a Cartesian displacement in metres for the
            Nao arm); a backend may scale an over-long one down to its cap.

        Returns
        -------
        ndarray of shape (state_dim,)
            The state after the action, in the units of :meth:`reset`'s.

        Raises
        ------
        ValueError
            For a wrong shape or a NaN/inf entry, leaving the simulation and
            its generator as they were (:func:`casml.testing.check_backend`
            checks both).
        RuntimeError
            When called before ``reset`` or after ``close``
            (:class:`BaseBackend`'s rule).
        """
        ...

    def close(self) -> None:
        """Release the simulator; idempotent."""
        ...


class BaseParams(BaseModel):
    """Base of every backend's ``Params`` model: frozen, unknown keys and NaN/inf refused.

    ``allow_inf_nan=False`` makes every float field, and every float inside a
    tuple field, reject NaN and ±inf ("Input should be a finite number"), so
    a field without bounds cannot let a non-finite value into a simulator.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    _numbers_only = field_validator("*", mode="before")(numbers_only)


def validate_params(model: type[BaseModel], params: dict[str, Any], owner: str) -> BaseModel:
    """Validate keyword parameters against a pydantic model.

    Parameters
    ----------
    model : type of pydantic.BaseModel
        The ``Params`` model.
    params : dict
        Keyword parameters.
    owner : str
        Prefix of each parameter in the message, e.g. ``"backend"``.

    Returns
    -------
    pydantic.BaseModel
        The validated parameters.

    Raises
    ------
    ValueError
        Listing each invalid parameter as ``owner.name: problem (got value)``.
    """
    try:
        return model(**params)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err["loc"]) or "<params>"
            named = err["type"] == "missing" or err["type"] in SCALAR_ERRORS  # no value, or said
            got = "" if named else f" (got {err['input']!r})"
            problems.append(f"{owner}.{where}: {error_message(err)}{got}")
        raise ValueError("invalid backend parameters:\n  " + "\n  ".join(problems)) from None


# Components up to _SCALE_MAX in magnitude square without overflow, and with the
# largest at least _SCALE_MIN their sum of squares loses nothing that matters to
# underflow: there the plain norm is exact to rounding.  Outside, clip_norm takes
# the norm of the action divided by its largest component.
_SCALE_MIN = 1e-140
_SCALE_MAX = 1e140
# The fast path of clip_action takes sums of squares in this range as they come:
# no component's square overflowed, and a sum below the (squared) cap that has
# underflowed is still below the cap when the cap is >= _SCALE_MIN.
_SQUARED_MIN = _SCALE_MIN**2
_SQUARED_MAX = _SCALE_MAX**2
_vdot = np.vdot  # ndarray.dot's BLAS ddot, bit for bit, but no RuntimeWarning on overflow


def clip_norm(action: NDArray, cap: float) -> NDArray:
    """Scale ``action`` down so its Euclidean norm is at most ``cap``.

    Overflow- and underflow-safe: huge components (whose squares overflow)
    are scaled down to the cap, not to zero, and tiny ones (whose squares
    underflow) are compared with the cap correctly.

    Parameters
    ----------
    action : ndarray of shape (action_dim,)
        A finite displacement.
    cap : float
        Largest allowed norm, same unit as ``action``.

    Returns
    -------
    ndarray of shape (action_dim,)
        ``action`` itself when within the cap, else a rescaled copy with the
        same direction.
    """
    scale = float(np.max(np.abs(action), initial=0.0))
    if _SCALE_MIN <= scale <= _SCALE_MAX:  # the plain formula, exact to rounding
        norm = math.sqrt(float(action @ action))
        if norm <= cap:
            return action
        return action * (cap / norm)
    if scale == 0.0:
        return action
    unit = action / scale  # largest component ±1: no overflow, nothing that matters lost
    unit_norm = math.sqrt(float(unit @ unit))  # in [1, sqrt(action_dim)]
    if scale <= cap / unit_norm:  # norm = scale * unit_norm <= cap, without overflow
        return action
    return unit * (cap / unit_norm)


class BaseBackend(ABC):
    """Template method for backends: seeding, validation and clipping live here.

    Subclasses define ``Params`` (a :class:`BaseParams` subclass), set
    ``state_dim`` and ``action_dim``, and implement :meth:`_reset_sim`,
    :meth:`_apply_action` and, when they hold resources, :meth:`_close_sim`.

    The spaces (:attr:`metadata`) come from class attributes a subclass sets:
    ``state_names``, ``state_units``, ``action_names``, ``action_units``,
    ``state_low``/``state_high``, ``action_low``/``action_high`` (tuples, one
    entry per dimension; empty: the defaults of
    :class:`~casml.learner.protocols.SpaceInfo`) and ``action_is_displacement``
    (default False: say True only for actions that are commanded state
    displacements).  Without declared action bounds, a backend with an
    ``action_cap`` declares ``±action_cap`` on every axis (the box around
    the cap's ball).  Bounds are declarative: ``step`` clips the norm to
    ``action_cap`` and nothing else.  A subclass whose spaces depend on its
    parameters overrides :meth:`_space_info` instead.

    Parameters
    ----------
    **params
        Validated by ``type(self).Params``; an invalid value raises
        ``ValueError`` naming it (``backend.servo_noise: ...``).

    Attributes
    ----------
    params : BaseParams
        The validated parameters.
    action_cap : float or None
        Largest Euclidean norm of an action; ``step`` scales a longer one down
        to it, keeping its direction.  None: no cap.
    last_action : ndarray of shape (action_dim,) or None
        The action the last ``step`` applied, after clipping.
    done : bool
        Whether the last ``step`` ended the episode (the simulator terminated
        or truncated it); False after ``reset``, and always for a simulator
        that never ends one (the Nao arms).  A subclass whose simulator ends
        episodes sets ``self.done = True`` in :meth:`_apply_action`; ``step``
        then raises ``RuntimeError`` until the next ``reset``, and the
        rollouts end the trajectory there.
    metadata : SpaceInfo
        The spaces, built from the class attributes on first use (property).
    """

    Params: ClassVar[type[BaseParams]] = BaseParams
    state_dim: int
    action_dim: int
    action_cap: float | None = None
    state_names: ClassVar[Sequence[str]] = ()
    state_units: ClassVar[Sequence[str]] = ()
    action_names: ClassVar[Sequence[str]] = ()
    action_units: ClassVar[Sequence[str]] = ()
    state_low: ClassVar[Sequence[float]] = ()
    state_high: ClassVar[Sequence[float]] = ()
    action_low: ClassVar[Sequence[float]] = ()
    action_high: ClassVar[Sequence[float]] = ()
    action_is_displacement: ClassVar[bool] = False

    def __init__(self, **params: Any) -> None:
        self.params = validate_params(type(self).Params, params, "backend")
        self._np_random: np.random.Generator | None = None
        self._needs_reset = True
        self._closed = False
        self.done = False
        self.last_action: NDArray | None = None
        self._metadata: SpaceInfo | None = None

    # ------------------------------------------------------------------ spaces
    @property
    def metadata(self) -> SpaceInfo:
        """The state and action spaces, built once by :meth:`_space_info`."""
        if self._metadata is None:
            self._metadata = self._space_info()
        return self._metadata

    def _space_info(self) -> SpaceInfo:
        """Build :attr:`metadata` from the class attributes; override for other spaces.

        Returns
        -------
        SpaceInfo
            The declared spaces; action bounds ``±action_cap`` per axis when
            none are declared and ``action_cap`` is set.

        Raises
        ------
        ValueError
            For incoherent declarations (naming the field).
        """
        cls = type(self)
        low, high = cls.action_low, cls.action_high
        cap = self.action_cap
        if cap is not None and not low and not high:
            low, high = (-cap,) * self.action_dim, (cap,) * self.action_dim
        return SpaceInfo(
            state_dim=self.state_dim,
            action_dim=self.action_dim,
            state_names=cls.state_names,
            state_units=cls.state_units,
            action_names=cls.action_names,
            action_units=cls.action_units,
            state_low=cls.state_low,
            state_high=cls.state_high,
            action_low=low,
            action_high=high,
            action_is_displacement=cls.action_is_displacement,
        )

    # ------------------------------------------------------------------ seeding
    @property
    def np_random(self) -> np.random.Generator:
        """The episode generator; built unseeded on first use (gym's rule)."""
        if self._np_random is None:
            self._np_random = np.random.default_rng()
        return self._np_random

    # ------------------------------------------------------------------ public API
    def reset(self, seed: int | None = None) -> NDArray:
        """Start an episode.

        Parameters
        ----------
        seed : int or None
            An int reseeds the backend's generator (so one seed gives one
            trajectory, bit for bit); None keeps the current generator, so
            consecutive episodes differ.

        Returns
        -------
        ndarray of shape (state_dim,)
            The first state.
        """
        self._check_open("reset")
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
            self._np_random = np.random.default_rng(int(seed))
        self.done = False
        state = self._reset_sim(self.np_random)
        self._needs_reset = False
        self.last_action = None
        return state

    def clip_action(self, action: ArrayLike) -> NDArray:
        """Validate an action and clip it to the cap, without touching the simulation.

        Parameters
        ----------
        action : array-like of shape (action_dim,)
            The commanded action.

        Returns
        -------
        ndarray of shape (action_dim,)
            The action ``step`` would apply.

        Raises
        ------
        ValueError
            For a wrong shape or a NaN/inf entry.
        RuntimeError
            After :meth:`close`.
        """
        self._check_open("clip_action")
        return self._clip_action(action)

    def _clip_action(self, action: ArrayLike) -> NDArray:
        """:meth:`clip_action` without the closed check (``step`` has made it)."""
        if (
            type(action) is np.ndarray
            and action.dtype is _FLOAT64
            and action.shape == (self.action_dim,)
        ):
            # fast path: one dot product checks finiteness and gives the norm
            # (np.vdot: the same BLAS dot as ``@``, without matmul's dispatch);
            # NaN, inf and an overflowed or underflowed sum of squares take the
            # slow path (a NaN fails every comparison)
            squared = float(_vdot(action, action))
            if squared <= _SQUARED_MAX:
                cap = self.action_cap
                if cap is None:
                    return action
                if squared > cap * cap:
                    return action * (cap / math.sqrt(squared))
                if squared >= _SQUARED_MIN or cap >= _SCALE_MIN:
                    return action
        array = np.asarray(action)
        if array.shape != (self.action_dim,):
            raise ValueError(
                f"action must be an array of shape ({self.action_dim},), got shape {array.shape}"
            )
        if array.dtype != np.float64:
            problem = real_dtype_problem(array.dtype, "action")
            if problem is not None:
                raise ValueError(problem)
            array = array.astype(np.float64)
        if not np.isfinite(array).all():
            raise ValueError(f"action must be finite; got {array.tolist()}")
        if self.action_cap is not None:
            return clip_norm(array, self.action_cap)
        return array

    def step(self, action: ArrayLike) -> NDArray:
        """Apply one action and return the next state.

        Parameters
        ----------
        action : array-like of shape (action_dim,)
            The commanded action; a longer one than ``action_cap`` is scaled
            down to it.

        Returns
        -------
        ndarray of shape (state_dim,)
            The next state.

        Raises
        ------
        ValueError
            For a wrong shape, a NaN/inf entry, or booleans, strings or
            another non-real dtype (any finite magnitude is clipped, to
            :attr:`action_cap` or by the backend); the simulation (and the
            random generator) is left unchanged.
        RuntimeError
            When called before :meth:`reset`, after the step that ended the
            episode (:attr:`done`), or after :meth:`close`.
        """
        if self._needs_reset:
            self._check_open("step")
            if self.done:
                raise RuntimeError(
                    f"{type(self).__name__}.step: the episode has ended (done is True: the "
                    "simulator terminated or truncated it); call reset()"
                )
            raise RuntimeError(f"{type(self).__name__}.step called before reset()")
        applied = self._clip_action(action)
        if applied is action:
            applied = applied.copy()
        state = self._apply_action(applied)
        self.last_action = applied
        if self.done:
            self._needs_reset = True
        return state

    def close(self) -> None:
        """Release the simulator; calling it again does nothing.

        Afterwards every public method (``reset``, ``step``, ``clip_action``
        and a subclass's simulator queries) raises ``RuntimeError``: "... the
        backend is closed".
        """
        if self._closed:
            return
        self._closed = True
        self._needs_reset = True
        self._close_sim()

    def __enter__(self) -> Self:
        self._check_open("__enter__")
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_closed", True) is False:
            with contextlib.suppress(Exception):  # never raise from a finaliser
                self.close()

    # ------------------------------------------------------------------ to implement
    @abstractmethod
    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        """Put the simulation into a (randomised) start state; return the first state."""
        raise NotImplementedError(f"{type(self).__name__}._reset_sim is not implemented")

    @abstractmethod
    def _apply_action(self, action: NDArray) -> NDArray:
        """Simulate one step for a validated, clipped action; return the next state.

        A simulator that ended the episode with this step (terminated or
        truncated it) sets ``self.done = True`` here.
        """
        raise NotImplementedError(f"{type(self).__name__}._apply_action is not implemented")

    def _close_sim(self) -> None:
        """Release simulator resources (nothing by default)."""
        return None

    def _check_open(self, method: str) -> None:
        """Raise the closed-backend ``RuntimeError`` for ``method`` after :meth:`close`."""
        if self._closed:
            raise RuntimeError(
                f"{type(self).__name__}.{method}: the backend is closed (close() was "
                "called); make a new one"
            )

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"
