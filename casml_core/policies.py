"""Policies: action sequences and closed-loop policies, files, scripted and random motions.

A policy follows :class:`casml.Policy` (``act(state, t, rng)``).  The
paper's policies are fixed action sequences, ndarrays of shape
``(n_steps, action_dim)``; :class:`ActionSequence` makes one a
:class:`~casml.Policy`, and every function that takes a policy
(:func:`casml.rollout`, :func:`casml.approximate`, ...) takes the array
itself too, with the very same result.  :class:`FunctionPolicy` wraps a
closed-loop callable.

For any robot: policy files with any number of columns, named by a header
row (:func:`load_actions`, :func:`save_actions`), and random sequences
within the action bounds of a :class:`~casml.learner.protocols.SpaceInfo`
(:func:`random_policy`).

For the Nao arm (3-D Cartesian displacements in metres, as in the paper,
where a policy was recorded from a gamepad: two thumb sticks give values in
[-1, 1] on three axes, scaled so that no displacement exceeds ``max_step``,
4 mm, on the Euclidean norm as the backends apply it): :func:`sticks_to_actions`,
:func:`scripted` and :func:`smooth_random`.

Simulator-agnostic: nothing here imports a simulator.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import as_finite_array
from casml.utils.files import atomic_write_bytes
from casml.utils.validation import check_generator

if TYPE_CHECKING:
    from casml.learner.protocols import Policy, SpaceInfo

__all__ = [
    "NAO_ACTION_NAMES",
    "SCRIPTED_POLICIES",
    "ActionSequence",
    "FunctionPolicy",
    "as_policy",
    "load_actions",
    "random_policy",
    "save_actions",
    "scripted",
    "smooth_random",
    "sticks_to_actions",
]

NAO_ACTION_NAMES: tuple[str, ...] = ("dx", "dy", "dz")
"""The Nao arm's action names (``backend.metadata.action_names``), the header of its files."""

_NAO_DIM = len(NAO_ACTION_NAMES)  # the Nao-shaped generators: sticks, scripted, smooth_random
_DTYPE_KINDS = {
    "b": "booleans",
    "c": "complex numbers",
    "O": "Python objects",
    "U": "text",
    "S": "bytes",
    "V": "structured records",
    "M": "dates",
    "m": "time spans",
}


def _check_n_steps(n_steps: object, name: str = "n_steps") -> int:
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"{name} must be an int >= 1, got {n_steps!r}")
    return int(n_steps)


# --------------------------------------------------------------------------- Policy objects


class ActionSequence:
    """A fixed, open-loop action sequence as a :class:`~casml.Policy`.

    ``act(state, t, rng)`` returns ``actions[t]`` whatever the state; the
    generator is not used.  Rollouts and approximations recognise an
    ``ActionSequence`` and run its array directly, so passing
    ``ActionSequence(actions)`` or ``actions`` gives the same trajectories,
    bit for bit.

    Parameters
    ----------
    actions : array-like of shape (n_steps, action_dim)
        Finite actions, at least one; stored as a read-only float64 copy.

    Attributes
    ----------
    actions : ndarray of shape (n_steps, action_dim)
        The sequence (read-only).
    action_dim : int
        Length of an action vector.
    n_steps : int
        Number of actions.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.policies import ActionSequence
    >>> policy = ActionSequence([[0.001, 0.0], [0.0, 0.002]])
    >>> policy.act(np.zeros(7), 1, np.random.default_rng(0))
    array([0.   , 0.002])
    """

    def __init__(self, actions: ArrayLike) -> None:
        array = as_finite_array(actions, "actions", 2).copy()
        if array.shape[0] < 1:
            raise ValueError(f"actions must hold at least one step, got shape {array.shape}")
        array.setflags(write=False)
        self.actions = array
        self.action_dim = int(array.shape[1])
        self.n_steps = int(array.shape[0])

    def reset(self) -> None:
        """Start an episode (nothing to reset: the sequence is fixed)."""

    def act(self, state: NDArray, t: int, rng: np.random.Generator) -> NDArray:
        """The ``t``-th action of the sequence.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            Ignored (open loop).
        t : int
            Step index, ``0 <= t < n_steps``.
        rng : numpy.random.Generator
            Ignored.

        Returns
        -------
        ndarray of shape (action_dim,)
            ``actions[t]``, read-only.

        Raises
        ------
        IndexError
            For ``t`` outside the sequence.
        """
        if not 0 <= t < len(self.actions):
            raise IndexError(f"step {t} is outside the {len(self.actions)}-step action sequence")
        return self.actions[t]

    def __len__(self) -> int:
        return len(self.actions)

    def __repr__(self) -> str:
        return f"ActionSequence(n_steps={len(self.actions)}, action_dim={self.action_dim})"


class FunctionPolicy:
    """A closed-loop :class:`~casml.Policy` from a callable ``fn(state, t, rng) -> action``.

    Parameters
    ----------
    fn : callable
        ``fn(state, t, rng)`` returns the action at step ``t`` in ``state``
        (array-like of shape (action_dim,)); it draws any randomness from
        ``rng``.
    action_dim : int
        Length of an action vector, >= 1.
    n_steps : int or None, default=None
        Episode length; None: the caller (or the trajectory source) decides.
    reset : callable or None, default=None
        Called with no argument at each episode start (to clear the state a
        stateful ``fn`` keeps); None: nothing to reset.

    Attributes
    ----------
    action_dim : int
        Length of an action vector.
    n_steps : int or None
        Episode length, or None.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.policies import FunctionPolicy
    >>> target = np.array([0.2, 0.1, 0.1])
    >>> towards = FunctionPolicy(lambda s, t, rng: 0.1 * (target - s), action_dim=3, n_steps=50)
    >>> towards.act(np.zeros(3), 0, np.random.default_rng(0))
    array([0.02, 0.01, 0.01])
    """

    def __init__(
        self,
        fn: Callable[[NDArray, int, np.random.Generator], ArrayLike],
        action_dim: int,
        *,
        n_steps: int | None = None,
        reset: Callable[[], object] | None = None,
    ) -> None:
        if not callable(fn):
            raise ValueError(f"fn must be callable, got {type(fn).__name__}")
        if reset is not None and not callable(reset):
            raise ValueError(f"reset must be callable or None, got {type(reset).__name__}")
        self.fn = fn
        self.action_dim = _check_n_steps(action_dim, "action_dim")
        self.n_steps = None if n_steps is None else _check_n_steps(n_steps)
        self._reset = reset

    def reset(self) -> None:
        """Start an episode: call the ``reset`` callable, if any."""
        if self._reset is not None:
            self._reset()

    def act(self, state: NDArray, t: int, rng: np.random.Generator) -> NDArray:
        """Call ``fn`` and check its action.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state.
        t : int
            Step index, from 0.
        rng : numpy.random.Generator
            Passed to ``fn``.

        Returns
        -------
        ndarray of shape (action_dim,)
            The action, float64.

        Raises
        ------
        ValueError
            If ``fn`` returns anything but a finite array of shape (action_dim,).
        """
        action = self.fn(state, t, rng)
        try:
            return as_finite_array(action, "action", 1, self.action_dim)
        except ValueError as exc:
            raise ValueError(f"{self!r} at step {t}: {exc}") from None

    def __repr__(self) -> str:
        name = getattr(self.fn, "__qualname__", type(self.fn).__name__)
        return f"FunctionPolicy({name}, action_dim={self.action_dim}, n_steps={self.n_steps})"


def as_policy(policy: Policy | ArrayLike) -> Policy:
    """A :class:`~casml.Policy` as it is, an action array as an :class:`ActionSequence`.

    Parameters
    ----------
    policy : Policy or array-like of shape (n_steps, action_dim)
        A policy object or a fixed action sequence.

    Returns
    -------
    Policy
        ``policy`` itself, or ``ActionSequence(policy)``.

    Raises
    ------
    ValueError
        For something that is neither a policy nor a finite 2-D action array.
    """
    from casml.learner.protocols import Policy

    if isinstance(policy, Policy):
        return policy
    if callable(policy):
        raise ValueError(
            f"a callable is not a policy: wrap it, FunctionPolicy(fn, action_dim=...) "
            f"(got {policy!r})"
        )
    return ActionSequence(policy)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- sticks


def sticks_to_actions(sticks: ArrayLike, *, max_step: float = 0.004) -> NDArray:
    """Turn thumb-stick values into displacements, as the gamepad teleoperation does.

    ``action = max_step * u / max(1, ‖u‖)``: each axis is scaled by
    ``max_step``, and a stick vector longer than 1 (a diagonal push) is
    shortened to length 1, so no displacement is longer than ``max_step`` in
    any direction and the direction is the one pushed.

    Parameters
    ----------
    sticks : array-like of shape (n_steps, 3)
        Stick values in [-1, 1] (left stick x/y → dx/dy, right stick → dz).
    max_step : float
        Cap on the displacement's norm, metres.

    Returns
    -------
    ndarray of shape (n_steps, 3)
        Displacements in metres.

    Raises
    ------
    ValueError
        If ``sticks`` is not finite, not (n, 3), or outside [-1, 1].
    """
    u = as_finite_array(sticks, "sticks", 2, _NAO_DIM)
    if np.abs(u).max(initial=0.0) > 1.0:
        raise ValueError("sticks must lie in [-1, 1] on every axis")
    _check_max_step(max_step)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return max_step * u / np.maximum(norm, 1.0)


def _check_max_step(max_step: float) -> None:
    if not (isinstance(max_step, int | float) and math.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step must be a positive number of metres, got {max_step!r}")


# --------------------------------------------------------------------------- scripted


def _segments(*parts: tuple[int, tuple[float, float, float]]) -> NDArray:
    """Constant stick vectors held for a number of steps each."""
    return np.vstack([np.tile(np.asarray(v, dtype=float), (n, 1)) for n, v in parts])


def _reach_forward() -> NDArray:
    # slowly forward and up to ~0.2 m from the shoulder, pause, back: 68 steps
    return _segments((30, (0.3, 0.0, 0.45)), (8, (0.0, 0.0, 0.0)), (30, (-0.3, 0.0, -0.45)))


def _lift() -> NDArray:
    # the hand rises, swings outward, comes back down and in: 74 steps
    return _segments(
        (25, (0.3, 0.0, 0.78)), (12, (0.0, 0.8, 0.25)), (12, (0.0, -0.8, -0.25)),
        (25, (-0.3, 0.0, -0.78)),
    )  # fmt: skip


def _wave() -> NDArray:
    # raise the hand, wave sideways three times, lower it: 120 steps
    t = np.arange(72)
    wave = np.column_stack([np.zeros(72), 0.85 * np.cos(2 * np.pi * t / 24), np.zeros(72)])
    up = _segments((24, (0.2, 0.0, 0.85)))
    return np.vstack([up, wave, -up[::-1]])


def _circle() -> NDArray:
    # one circle of radius ~40 mm in the y-z plane, speed 0.8 of the cap: 80 steps
    t = np.arange(80)
    angle = 2 * np.pi * t / 80
    return np.column_stack([np.zeros(80), -0.8 * np.sin(angle), 0.8 * np.cos(angle)])


_SCRIPTS: dict[str, Callable[[], NDArray]] = {
    "reach_forward": _reach_forward,
    "lift": _lift,
    "wave": _wave,
    "circle": _circle,
}

SCRIPTED_POLICIES: tuple[str, ...] = tuple(_SCRIPTS)
"""Names accepted by :func:`scripted`."""


def scripted(name: str, *, max_step: float = 0.004) -> NDArray:
    """A named, hand-designed arm motion from the default start pose.

    ``"reach_forward"`` (68 steps): slowly forward and up, a pause, and back.
    ``"lift"`` (74 steps, mean step 3.3 mm at the default cap, the length
    and speed of the paper's recorded policy): up, out to the side, back.
    ``"wave"`` (120 steps): raise the hand, three sideways waves, lower it.
    ``"circle"`` (80 steps): a circle of about 40 mm radius in the y-z plane.
    All stay clear of the joint limits from the default start pose.

    Parameters
    ----------
    name : str
        One of :data:`SCRIPTED_POLICIES`.
    max_step : float
        Cap on the displacement norm, metres; stick values scale with it.

    Returns
    -------
    ndarray of shape (n_steps, 3)
        Displacements in metres, each at most ``max_step`` long.

    Raises
    ------
    ValueError
        For an unknown name (listing the known ones) or a bad ``max_step``.
    """
    try:
        make = _SCRIPTS[name]
    except (KeyError, TypeError):
        known = ", ".join(repr(n) for n in SCRIPTED_POLICIES)
        raise ValueError(f"unknown scripted policy {name!r}; known: {known}") from None
    return sticks_to_actions(make(), max_step=max_step)


# --------------------------------------------------------------------------- random


def smooth_random(
    n_steps: int,
    rng: np.random.Generator,
    *,
    max_step: float = 0.004,
    smoothness: float = 0.92,
    intensity: float = 0.7,
    bias: float = 0.3,
    workspace: float | None = 0.04,
) -> NDArray:
    """Thumb-stick signals that drift smoothly, as a person's hand would, as actions.

    Each stick axis is ``m + x_t - p_t / workspace``: ``m ~ N(0, bias²)`` is
    a per-sequence intention (where the operator means to go), ``x_t`` an
    AR(1) process
    ``x_t = smoothness · x_{t-1} + sqrt(1 - smoothness²) · intensity · ξ_t``
    (stationary std ``intensity``), and ``p_t`` the displacement commanded so
    far (the sum of the previous actions): an operator steers back towards
    where the hand started, with full deflection ``workspace`` metres away
    from it, as a person keeps an arm inside its reach.  The sum is clipped
    to [-1, 1] per axis and mapped as :func:`sticks_to_actions` does.
    Different generators give distinct policies, for training sets of many
    policies.

    Without the pull (``workspace=None``) the drift is a random walk: of 20
    default 100-step policies run on the MuJoCo arm from its start pose,
    every one ran into a joint limit or the arm's full reach, 18 % of all
    steps moving the hand less than half the commanded distance.  With the
    default 4 cm, 1.4 % of the steps do, and the hand still covers 67 mm per
    policy (largest per-axis extent, mean over the 20).

    Parameters
    ----------
    n_steps : int
        Length of the sequence, at least 1.
    rng : numpy.random.Generator
        Source of every draw; one seed, one sequence.
    max_step : float
        Cap on the displacement norm, metres.
    smoothness : float
        AR(1) coefficient per step in [0, 1): 0.92 gives a correlation time
        of about 12 steps (0.25 s).
    intensity : float
        Stationary std of the drifting part of each stick value, >= 0.
    bias : float
        Std of each axis's per-sequence constant part, >= 0.
    workspace : float or None, default=0.04
        Commanded displacement from the start, metres (> 0), at which the
        operator's pull back reaches a full stick deflection; None: no pull.

    Returns
    -------
    ndarray of shape (n_steps, 3)
        Displacements in metres, each at most ``max_step`` long.
    """
    _check_n_steps(n_steps)
    check_generator(rng)
    if not 0.0 <= smoothness < 1.0:
        raise ValueError(f"smoothness must be in [0, 1), got {smoothness!r}")
    if intensity < 0 or bias < 0:
        raise ValueError(f"intensity and bias must be >= 0, got {intensity!r}, {bias!r}")
    _check_max_step(max_step)
    if workspace is not None and not (
        isinstance(workspace, int | float)
        and not isinstance(workspace, bool)
        and math.isfinite(workspace)
        and workspace > 0
    ):
        raise ValueError(f"workspace must be a positive number of metres or None: {workspace!r}")
    mean = bias * rng.standard_normal(_NAO_DIM)
    shocks = intensity * math.sqrt(1.0 - smoothness**2) * rng.standard_normal((n_steps, _NAO_DIM))
    x = np.empty((n_steps, _NAO_DIM))
    x[0] = intensity * rng.standard_normal(_NAO_DIM)
    for t in range(1, n_steps):
        x[t] = smoothness * x[t - 1] + shocks[t]
    sticks = mean + x
    if workspace is None:
        return sticks_to_actions(np.clip(sticks, -1.0, 1.0), max_step=max_step)
    actions = np.empty((n_steps, _NAO_DIM))
    commanded = np.zeros(_NAO_DIM)  # p_t, metres
    for t in range(n_steps):  # the pull depends on the actions before: sequential
        stick = np.clip(sticks[t] - commanded / workspace, -1.0, 1.0)
        actions[t] = max_step * stick / max(1.0, math.sqrt(float(stick @ stick)))
        commanded += actions[t]
    return actions


def random_policy(
    space: SpaceInfo | tuple[ArrayLike, ArrayLike],
    n_steps: int,
    rng: np.random.Generator,
    *,
    smoothness: float = 0.0,
) -> NDArray:
    """A random action sequence inside an action box, for any number of dimensions.

    Every action lies in ``[low, high]`` on every axis, and each axis is
    uniform there at every step.  ``smoothness`` correlates consecutive
    actions: each axis is ``low + (high - low) Φ(z_t)``, with ``Φ`` the
    standard normal CDF and ``z_t`` a stationary AR(1) process
    ``z_t = smoothness · z_{t-1} + sqrt(1 - smoothness²) · ξ_t`` of unit
    variance (``ξ_t ~ N(0, 1)``); ``smoothness=0`` gives independent uniform
    actions, 0.9 actions that drift over about ten steps.

    Parameters
    ----------
    space : SpaceInfo or (low, high)
        The action bounds: a :class:`~casml.learner.protocols.SpaceInfo`'s
        ``action_low``/``action_high`` (``backend.metadata``), or two
        array-likes of shape (action_dim,); every bound finite.
    n_steps : int
        Length of the sequence, >= 1.
    rng : numpy.random.Generator
        Source of every draw; one seed, one sequence.
    smoothness : float, default=0.0
        Correlation of consecutive draws per axis, in [0, 1).

    Returns
    -------
    ndarray of shape (n_steps, action_dim)
        The actions, in the bounds' units.

    Raises
    ------
    ValueError
        For an infinite or NaN bound (naming the axis), ``low > high``, a bad
        ``n_steps`` or ``smoothness``.

    See Also
    --------
    smooth_random : The Nao arm's thumb-stick-like random policies.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.policies import random_policy
    >>> actions = random_policy(([-2.0], [2.0]), 200, np.random.default_rng(0), smoothness=0.9)
    >>> actions.shape, bool(np.abs(actions).max() <= 2.0)
    ((200, 1), True)
    """
    from scipy.special import ndtr

    names: Sequence[str] | None = None
    if isinstance(space, tuple | list):
        if len(space) != 2:
            raise ValueError(f"space must be a SpaceInfo or a (low, high) pair, got {space!r}")
        low = as_finite_array(space[0], "low", 1)
        high = as_finite_array(space[1], "high", 1, len(low))
    else:
        names = space.action_names
        low, high = space.action_bounds
        unbounded = [
            f"{n} [{lo}, {hi}]"
            for n, lo, hi in zip(names, low, high, strict=True)
            if not (math.isfinite(lo) and math.isfinite(hi))
        ]
        if unbounded:
            raise ValueError(
                "random_policy needs finite action bounds; unbounded: "
                + ", ".join(unbounded)
                + "; pass (low, high) instead"
            )
    if (low > high).any():
        raise ValueError(f"low must be <= high on every axis, got low={low}, high={high}")
    n_steps = _check_n_steps(n_steps)
    check_generator(rng)
    if isinstance(smoothness, bool) or not (
        isinstance(smoothness, int | float) and 0.0 <= smoothness < 1.0
    ):
        raise ValueError(f"smoothness must be a number in [0, 1), got {smoothness!r}")
    z = rng.standard_normal((n_steps, len(low)))
    if smoothness > 0.0:
        z[1:] *= math.sqrt(1.0 - smoothness**2)
        for t in range(1, n_steps):  # AR(1): z_t = rho z_{t-1} + sqrt(1 - rho^2) xi_t
            z[t] += smoothness * z[t - 1]
    return np.clip(low + (high - low) * ndtr(z), low, high)


# --------------------------------------------------------------------------- files


def _names_or_none(action_names: Sequence[str] | None) -> tuple[str, ...] | None:
    if action_names is None:
        return None
    if isinstance(action_names, str) or not all(isinstance(n, str) for n in action_names):
        raise ValueError(f"action_names must be a sequence of str, got {action_names!r}")
    names = tuple(action_names)
    if not names:
        raise ValueError("action_names must hold at least one name")
    return names


def _npy_form(names: tuple[str, ...] | None) -> str:
    shape = f"(n, {len(names)})" if names else "(n, action_dim)"
    return f"a .npy array of shape {shape}, floats or integers (numpy.save)"


def _csv_form(width: int | None, names: tuple[str, ...] | None, why: str = "") -> str:
    if width is None:
        return (
            "comma-separated values, one action per row and the same number of columns in "
            "every row (a first row of column names optional)"
        )
    columns = f"{width} column{'s' if width != 1 else ''}{why}"
    header = ",".join(names) if names else "naming the columns"
    return f"comma-separated values with {columns}, one action per row, header {header} optional"


def _validate(actions: ArrayLike, where: str, names: tuple[str, ...] | None) -> NDArray:
    try:
        array = as_finite_array(actions, "actions", 2, None if names is None else len(names))
    except ValueError as exc:
        named = f" ({len(names)} action names: {', '.join(names)})" if names else ""
        raise ValueError(f"{where}: {exc}{named}") from None
    if array.shape[0] < 1:
        raise ValueError(f"{where}: actions must have at least one row, got shape {array.shape}")
    return array


def load_actions(
    path: str | os.PathLike[str], action_names: Sequence[str] | None = None
) -> NDArray:
    """Read an action sequence from a ``.csv`` or ``.npy`` file, any number of columns.

    A CSV file is UTF-8 text (a byte-order mark is allowed) of
    comma-separated values: one action per row, every row with the same
    number of numeric columns, and an optional first row naming the columns
    (``dx,dy,dz`` for the Nao arm), as :func:`save_actions` writes it.  A
    first row is a header when none of its cells is a number; any other
    first row is data and must be numeric.  Blank lines are skipped.  A
    ``.npy`` file holds a 2-D array of floats or integers; boolean, complex,
    text, object and structured arrays are refused rather than converted.

    With ``action_names`` (a backend's ``metadata.action_names``), the file
    must have one column per name, and a header must name them, in order
    (compared case-insensitively, spaces around names allowed) or be the
    generic ``a0,a1,...`` that :func:`save_actions` writes without names;
    without, any number of columns is read and any header accepted.

    Parameters
    ----------
    path : str or path-like
        The file.
    action_names : sequence of str or None, default=None
        The action dimensions expected, in order; None: take the file's.

    Returns
    -------
    ndarray of shape (n_steps, action_dim)
        The actions, float64, in the file's units (metres for the Nao arm).

    Raises
    ------
    ValueError
        Naming the file, the problem and the expected form: unknown suffix,
        content that is not UTF-8 text or not a ``.npy`` array (empty,
        truncated, pickled), another delimiter than commas, a header that
        does not name ``action_names`` (with its line and the expected
        names), a row with another number of columns (with its number and
        line), a non-numeric data row, a non-real dtype, not 2-D, no rows,
        NaN or inf.
    FileNotFoundError
        If the file does not exist.
    """
    names = _names_or_none(action_names)
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        data: ArrayLike = _read_npy(path, names)
    elif suffix == ".csv":
        data = _read_csv(path, names)
    else:
        raise ValueError(f"{path}: unknown action file type {suffix!r}; use .csv or .npy")
    return _validate(data, str(path), names)


def _read_npy(path: Path, names: tuple[str, ...] | None) -> NDArray:
    """Read a ``.npy`` file without pickles, refusing non-real dtypes by name."""
    fmt = np.lib.format
    try:
        with path.open("rb") as handle:
            version = fmt.read_magic(handle)
            if version in ((1, 0), (2, 0)):  # learn the dtype before reading the data
                read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                dtype = read(handle)[2]
                handle.seek(0)
            if version not in ((1, 0), (2, 0)) or _is_real(dtype):
                array = fmt.read_array(handle, allow_pickle=False)
                dtype = array.dtype
    except FileNotFoundError:
        raise
    except (ValueError, OSError, EOFError) as exc:
        problem = f"not a readable .npy file ({exc})"
        raise ValueError(f"{path}: {problem}; expected {_npy_form(names)}") from None
    if not _is_real(dtype):
        what = _DTYPE_KINDS.get(dtype.kind, "no numbers")
        raise ValueError(
            f"{path}: the array holds {what} (dtype {dtype}); expected {_npy_form(names)}"
        )
    return array


def _is_real(dtype: np.dtype) -> bool:
    return dtype.kind in "fiu"


_SEPARATORS = {";": "semicolons", "\t": "tabs", "|": "'|'"}


def _is_name(cell: str) -> bool:
    """Whether a cell can be a column name: text, not a number, no other delimiter."""
    text = cell.strip()
    if not text or _is_number(text) or any(sep in text for sep in _SEPARATORS):
        return False
    words = text.split()
    return not (len(words) > 1 and all(_is_number(w) for w in words))


def _read_csv(path: Path, names: tuple[str, ...] | None) -> list[list[float]]:
    """Parse a CSV action file; every error names the file and the row."""
    rows: list[tuple[int, list[str]]] = []
    width = None if names is None else len(names)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            for cells in reader:
                if any(cell.strip() for cell in cells):
                    rows.append((reader.line_num, cells))
    except FileNotFoundError:
        raise
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); expected "
            f"{_csv_form(width, names)}"
        ) from None
    except (csv.Error, OSError) as exc:
        raise ValueError(
            f"{path}: not readable as CSV ({exc}); expected {_csv_form(width, names)}"
        ) from None
    header = bool(rows) and all(_is_name(cell) for cell in rows[0][1])
    why = ""
    if header:
        line, cells = rows.pop(0)
        found = [cell.strip() for cell in cells]
        folded = [n.lower() for n in found]
        if len(set(folded)) != len(folded):
            raise ValueError(
                f"{path}: the header (line {line}) repeats a column name: {','.join(found)}"
            )
        # a0, a1, ... is what save_actions writes without names: it names nothing
        unnamed = folded == [f"a{i}" for i in range(len(folded))]
        if names is not None and not unnamed and folded != [n.lower() for n in names]:
            raise ValueError(
                f"{path}: the header (line {line}) names the columns {','.join(found)}; "
                f"expected {','.join(names)} (the action names asked for, in order)"
            )
        if width is None:
            width, why = len(found), " (as the header names)"
    if not rows:
        has = "only the header" if header else "none"
        raise ValueError(f"{path}: actions must have at least one row; the file has {has}")
    if width is None:
        width, why = len(rows[0][1]), " (as data row 1)"
    data = []
    for number, (line, cells) in enumerate(rows, start=1):
        hint = _separator_hint(cells)
        if len(cells) != width:
            raise ValueError(
                f"{path}: data row {number} (line {line}) has {len(cells)} column(s): {cells}"
                f"{hint}; expected {_csv_form(width, names, why)}"
            )
        try:
            data.append([float(cell) for cell in cells])
        except ValueError:
            raise ValueError(
                f"{path}: data row {number} is not numeric: {cells} (line {line}){hint}; "
                f"expected {_csv_form(width, names, why)}"
            ) from None
        if not all(map(math.isfinite, data[-1])):
            raise ValueError(
                f"{path}: data row {number} (line {line}) holds NaN or inf: {cells}; expected "
                "finite numbers"
            )
    return data


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _separator_hint(cells: list[str]) -> str:
    """Name the delimiter a row seems to use instead of commas, if any."""
    for sep, name in _SEPARATORS.items():
        if any(sep in cell for cell in cells):
            return f" (the file seems to be separated by {name}, not commas)"
    words = cells[0].split() if len(cells) == 1 else []
    if len(words) > 1 and all(_is_number(w) for w in words):
        return " (the file seems to be separated by spaces, not commas)"
    return ""


def save_actions(
    path: str | os.PathLike[str],
    actions: ArrayLike,
    action_names: Sequence[str] | None = None,
) -> Path:
    """Write an action sequence to a ``.csv`` or ``.npy`` file, atomically.

    The data goes to a temporary file in the same folder, which then replaces
    ``path`` (``os.replace``), so a reader never sees a half-written file.
    CSV files get a header row naming the columns and values with 17
    significant digits, so they load back bit for bit.

    Parameters
    ----------
    path : str or path-like
        Target file; its suffix picks the format.
    actions : array-like of shape (n_steps, action_dim)
        The actions (metres for the Nao arm).
    action_names : sequence of str or None, default=None
        The CSV header, one name per column (``NAO_ACTION_NAMES`` or a
        backend's ``metadata.action_names``, so that ``load_actions(path,
        action_names)`` accepts the file); None: ``a0, a1, ...``.  Checked
        against the number of columns for ``.npy`` files too (which store
        no names).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For an unknown suffix, invalid actions or names (naming the file).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npy"):
        raise ValueError(f"{path}: unknown action file type {suffix!r}; use .csv or .npy")
    names = _names_or_none(action_names)
    array = _validate(actions, str(path), names)
    if names is None:
        names = tuple(f"a{i}" for i in range(array.shape[1]))
    bad = [n for n in names if not _is_name(n) or n != n.strip() or any(c in n for c in ',"\n\r')]
    if bad or len({n.lower() for n in names}) != len(names):
        raise ValueError(
            f"{path}: action names must be distinct text that is not a number, without "
            "commas, semicolons, tabs, '|', quotes, line breaks or surrounding spaces (a CSV "
            f"header reads them back); got {list(names)}"
        )
    if suffix == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        payload = buffer.getvalue()
    else:
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(names)
        writer.writerows([[repr(float(v)) for v in row] for row in array])
        payload = text.getvalue().encode("utf-8")
    atomic_write_bytes(path, payload)
    return path
