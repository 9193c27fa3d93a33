"""The Nao arm's action sequences: thumb-stick input, the scripted motions and
smooth random ones, as Cartesian displacements in metres (at most 4 mm a step).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import as_finite_array
from casml.utils.validation import check_generator

if TYPE_CHECKING:
    pass

from casml.policies.objects import _check_n_steps

__all__ = [
    "NAO_ACTION_NAMES",
    "SCRIPTED_POLICIES",
    "scripted",
    "smooth_random",
    "sticks_to_actions",
]

NAO_ACTION_NAMES: tuple[str, ...] = ("dx", "dy", "dz")
"""The Nao arm's action names (``backend.metadata.action_names``), the header of its files."""


_NAO_DIM = len(NAO_ACTION_NAMES)  # the Nao-shaped generators: sticks, scripted, smooth_random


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
