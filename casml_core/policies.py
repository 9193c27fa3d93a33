"""Action sequences (policies) for the arm: files, scripted motions, smooth random ones.

A policy is a fixed action sequence, an ndarray of shape ``(n_steps, 3)`` of
Cartesian end-effector displacements in metres, as in the paper, where it was
recorded from a gamepad: two thumb sticks give values in [-1, 1] on three
axes, scaled so that no displacement exceeds ``max_step`` (4 mm).  The cap is
on the Euclidean norm (see :func:`sticks_to_actions`), as the backends apply it.

Simulator-agnostic: nothing here imports a simulator.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .storage import atomic_write_bytes
from .trajectory import as_finite_array
from .validation import check_generator

__all__ = [
    "SCRIPTED_POLICIES",
    "load_actions",
    "save_actions",
    "scripted",
    "smooth_random",
    "sticks_to_actions",
]

ACTION_DIM = 3
CSV_HEADER = ("dx", "dy", "dz")
_NPY_FORM = "a .npy array of shape (n, 3), floats or integers (numpy.save)"
_CSV_FORM = "comma-separated values with 3 columns, one action per row (header dx,dy,dz optional)"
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
    u = as_finite_array(sticks, "sticks", 2, ACTION_DIM)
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
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1, got {n_steps!r}")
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
    mean = bias * rng.standard_normal(ACTION_DIM)
    shocks = intensity * math.sqrt(1.0 - smoothness**2) * rng.standard_normal((n_steps, 3))
    x = np.empty((n_steps, ACTION_DIM))
    x[0] = intensity * rng.standard_normal(ACTION_DIM)
    for t in range(1, n_steps):
        x[t] = smoothness * x[t - 1] + shocks[t]
    sticks = mean + x
    if workspace is None:
        return sticks_to_actions(np.clip(sticks, -1.0, 1.0), max_step=max_step)
    actions = np.empty((n_steps, ACTION_DIM))
    commanded = np.zeros(ACTION_DIM)  # p_t, metres
    for t in range(n_steps):  # the pull depends on the actions before: sequential
        stick = np.clip(sticks[t] - commanded / workspace, -1.0, 1.0)
        actions[t] = max_step * stick / max(1.0, math.sqrt(float(stick @ stick)))
        commanded += actions[t]
    return actions


# --------------------------------------------------------------------------- files


def _validate(actions: ArrayLike, where: str) -> NDArray:
    try:
        array = as_finite_array(actions, "actions", 2, ACTION_DIM)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if array.shape[0] < 1:
        raise ValueError(f"{where}: actions must have at least one row, got shape {array.shape}")
    return array


def load_actions(path: str | os.PathLike[str]) -> NDArray:
    """Read an action sequence from a ``.csv`` or ``.npy`` file.

    A CSV file is UTF-8 text (a byte-order mark is allowed) of
    comma-separated values: one action per row, three numeric columns in
    metres, and an optional header row ``dx,dy,dz``, as :func:`save_actions`
    writes it (matched case-insensitively, spaces around names allowed).
    Any other first row is data and must be numeric.  Blank lines are
    skipped.  A ``.npy`` file holds a 2-D array of shape (n, 3) of floats or
    integers; boolean, complex, text, object and structured arrays are
    refused rather than converted.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    ndarray of shape (n_steps, 3)
        Displacements in metres, float64.

    Raises
    ------
    ValueError
        Naming the file, the problem and the expected form: unknown suffix,
        content that is not UTF-8 text or not a ``.npy`` array (empty,
        truncated, pickled), another delimiter than commas, a row without 3
        columns, a non-numeric data row (with its number), a non-real dtype,
        not 2-D, no rows, NaN or inf.
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        data: ArrayLike = _read_npy(path)
    elif suffix == ".csv":
        data = _read_csv(path)
    else:
        raise ValueError(f"{path}: unknown action file type {suffix!r}; use .csv or .npy")
    return _validate(data, str(path))


def _read_npy(path: Path) -> NDArray:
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
        raise ValueError(f"{path}: {problem}; expected {_NPY_FORM}") from None
    if not _is_real(dtype):
        what = _DTYPE_KINDS.get(dtype.kind, "no numbers")
        raise ValueError(f"{path}: the array holds {what} (dtype {dtype}); expected {_NPY_FORM}")
    return array


def _is_real(dtype: np.dtype) -> bool:
    return dtype.kind in "fiu"


def _read_csv(path: Path) -> list[list[float]]:
    """Parse a CSV action file; every error names the file and the row."""
    rows: list[tuple[int, list[str]]] = []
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
            f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); expected {_CSV_FORM}"
        ) from None
    except (csv.Error, OSError) as exc:
        raise ValueError(f"{path}: not readable as CSV ({exc}); expected {_CSV_FORM}") from None
    header = bool(rows) and [cell.strip().lower() for cell in rows[0][1]] == list(CSV_HEADER)
    if header:
        rows = rows[1:]
    if not rows:
        has = "only the header" if header else "none"
        raise ValueError(f"{path}: actions must have at least one row; the file has {has}")
    data = []
    for number, (line, cells) in enumerate(rows, start=1):
        if len(cells) != ACTION_DIM:
            raise ValueError(
                f"{path}: data row {number} (line {line}) has {len(cells)} column(s): {cells}"
                f"{_separator_hint(cells)}; expected {_CSV_FORM}"
            )
        try:
            data.append([float(cell) for cell in cells])
        except ValueError:
            looks_like_header = number == 1 and not any(_is_number(cell) for cell in cells)
            hint = "; the only header accepted is dx,dy,dz" if looks_like_header else ""
            raise ValueError(
                f"{path}: data row {number} is not numeric: {cells} (line {line}){hint}"
            ) from None
    return data


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _separator_hint(cells: list[str]) -> str:
    """Name the delimiter a row seems to use instead of commas, if any."""
    names = {";": "semicolons", "\t": "tabs", "|": "'|'"}
    for sep, name in names.items():
        if any(sep in cell for cell in cells):
            return f" (the file seems to be separated by {name}, not commas)"
    if len(cells) == 1 and len(cells[0].split()) == ACTION_DIM:
        return " (the file seems to be separated by spaces, not commas)"
    return ""


def save_actions(path: str | os.PathLike[str], actions: ArrayLike) -> Path:
    """Write an action sequence to a ``.csv`` or ``.npy`` file, atomically.

    The data goes to a temporary file in the same folder, which then replaces
    ``path`` (``os.replace``), so a reader never sees a half-written file.
    CSV files get a ``dx,dy,dz`` header and values with 17 significant
    digits, so they load back bit for bit.

    Parameters
    ----------
    path : str or path-like
        Target file; its suffix picks the format.
    actions : array-like of shape (n_steps, 3)
        Displacements in metres.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For an unknown suffix or invalid actions (naming the file).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npy"):
        raise ValueError(f"{path}: unknown action file type {suffix!r}; use .csv or .npy")
    array = _validate(actions, str(path))
    if suffix == ".npy":
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        payload = buffer.getvalue()
    else:
        text = io.StringIO()
        writer = csv.writer(text, lineterminator="\n")
        writer.writerow(CSV_HEADER)
        writer.writerows([[repr(float(v)) for v in row] for row in array])
        payload = text.getvalue().encode("utf-8")
    atomic_write_bytes(path, payload)
    return path
