"""What every data-set file format shares: the format version, the space fields
and their checks (names, units, bounds), and the errors naming a field.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.datasets.dataset import DatasetError
from casml.learner.protocols import SpaceInfo

__all__ = [
    "BOUND_FIELDS",
    "FORMAT_VERSION",
    "NAME_FIELDS",
    "check_bounds",
    "space_info",
    "unknown_field",
]

FORMAT_VERSION = 1
"""The version of the ``.npz`` and CSV layouts this casml writes and reads."""


NAME_FIELDS = ("state_names", "state_units", "action_names", "action_units")
"""The per-dimension name and unit fields of a data set's spaces."""

BOUND_FIELDS = ("state_low", "state_high", "action_low", "action_high")
"""The per-dimension bound fields of a data set's spaces."""


def unknown_field(
    path: Path, field: str, name: str, known: Sequence[str], what: str
) -> DatasetError:
    """The error for a name a file gives that the format does not know, with the closest one.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    field : str
        The field the error names (an array, a column, ``metadata``).
    name : str
        The unknown name.
    known : sequence of str
        The names the format knows.
    what : str
        What ``name`` is (``"array"``, ``"metadata key (line 3)"``).

    Returns
    -------
    DatasetError
    """
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return DatasetError(path, field, f"unknown {what} {name!r}{hint}; known: {', '.join(known)}")


def space_info(
    path: Path, ds: int, da: int, kwargs: Mapping[str, Any], line: int | None = None
) -> SpaceInfo:
    """The :class:`casml.SpaceInfo` a file's fields describe; a bad field names the file.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    ds, da : int
        State and action dimensions.
    kwargs : mapping
        The other :class:`~casml.SpaceInfo` fields the file gives.
    line : int, optional
        The CSV header's line, for the error.

    Returns
    -------
    casml.SpaceInfo

    Raises
    ------
    DatasetError
        Naming the field ``SpaceInfo`` refused.
    """
    try:
        return SpaceInfo(state_dim=ds, action_dim=da, **kwargs)
    except ValueError as exc:
        field = str(exc).split(":", 1)[0].split()[0].removeprefix("SpaceInfo.")
        where = "" if line is None else " (the header's column names)"
        raise DatasetError(path, field or "metadata", f"{exc}{where}", line=line) from None


def check_bounds(
    path: Path,
    states: NDArray,
    starts: NDArray,
    meta: SpaceInfo,
    *,
    episode: int | None = None,
    lines: Sequence[int] | None = None,
) -> None:
    """Refuse the first state outside the metadata's finite bounds.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    states : ndarray of shape (n_rows, state_dim)
        The states read.
    starts : ndarray of shape (n_episodes,)
        The first row of each episode (``.npz``); ``[0]`` for one episode (CSV).
    meta : casml.SpaceInfo
        The spaces, with their bounds.
    episode : int, optional
        The id of the one episode ``states`` holds (CSV).
    lines : sequence of int, optional
        The file line of each row (CSV); the error then names the line.

    Raises
    ------
    DatasetError
        For the first state below ``state_low`` or above ``state_high``.
    """
    low, high = meta.state_bounds
    for side, bad in (("state_low", states < low), ("state_high", states > high)):
        if not bad.any():
            continue
        row, col = (int(i) for i in np.argwhere(bad)[0])
        k = int(np.searchsorted(starts, row, side="right") - 1)
        bound = low[col] if side == "state_low" else high[col]
        relation = "below" if side == "state_low" else "above"
        raise DatasetError(
            path,
            "states" if lines is None else f"state.{meta.state_names[col]}",
            f"{float(states[row, col])!r} in column {meta.state_names[col]!r} (episode "
            f"{k if episode is None else episode}, step {row - int(starts[k])}) is {relation} "
            f"{side} {float(bound)!r}",
            row=row if lines is None else None,
            line=None if lines is None else lines[row],
        )
