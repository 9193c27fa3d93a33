"""The ``.npz`` layout of a data set: arrays only, never Python objects.

Every member's ``.npy`` header is checked (dtype, shape against
``episode_lengths``, and size: :class:`casml.utils.npz.NpzReader`) before
its data is read, so a zip bomb costs no memory.

``format_version``; ``states`` (sum of ``T_k + 1`` rows, ``state_dim``);
``actions`` (sum of ``T_k`` rows, ``action_dim``); ``episode_lengths``
(``T_k`` per episode); optional ``state_names``, ``state_units``,
``action_names``, ``action_units`` (unicode), ``state_low``,
``state_high``, ``action_low``, ``action_high``,
``action_is_displacement``, ``step_seconds`` and ``action_sequence_id``
(one integer per episode).  ``docs/datasets.md`` describes it exactly.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.datasets.dataset import Dataset, DatasetError
from casml.datasets.fields import (
    BOUND_FIELDS,
    FORMAT_VERSION,
    NAME_FIELDS,
    check_bounds,
    space_info,
    unknown_field,
)
from casml.learner.trajectory import MAX_DIMENSION, Trajectory
from casml.utils.npz import MemberInfo, NpzMemberError, NpzReader

__all__ = ["NPZ_ARRAYS"]

_REQUIRED = ("format_version", "states", "actions", "episode_lengths")


_OPTIONAL = (
    *NAME_FIELDS,
    *BOUND_FIELDS,
    "action_is_displacement",
    "step_seconds",
    "action_sequence_id",
)


NPZ_ARRAYS = (*_REQUIRED, *_OPTIONAL)
"""Every array a data set ``.npz`` may hold: the first four are required."""


# --------------------------------------------------------------------------- .npz
def npz_bytes(data: Dataset) -> bytes:
    meta = data.metadata
    arrays: dict[str, NDArray] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "states": np.concatenate([e.states for e in data.episodes]),
        "actions": np.concatenate([e.actions for e in data.episodes]),
        "episode_lengths": data.lengths,
        "state_names": np.array(meta.state_names, dtype=str),
        "state_units": np.array(meta.state_units, dtype=str),
        "action_names": np.array(meta.action_names, dtype=str),
        "action_units": np.array(meta.action_units, dtype=str),
        "action_is_displacement": np.array(meta.action_is_displacement),
    }
    for key in BOUND_FIELDS:
        arrays[key] = np.array(getattr(meta, key), dtype=np.float64)
    if data.step_seconds is not None:
        arrays["step_seconds"] = np.array(data.step_seconds, dtype=np.float64)
    if data.groups is not None:
        arrays["action_sequence_id"] = np.asarray(data.groups, dtype=np.int64)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]
    return buffer.getvalue()


def _npz_array(path: Path, npz: NpzReader, key: str) -> NDArray:
    """One member, read once its ``.npy`` header passed :class:`~casml.utils.npz.NpzReader`."""
    try:
        return npz.read(key)
    except NpzMemberError as exc:
        raise DatasetError(path, key, exc.message) from None
    except Exception as exc:  # a damaged member of the archive
        raise DatasetError(path, key, f"cannot be read: {type(exc).__name__}: {exc}") from None


def _member_info(path: Path, npz: NpzReader, key: str) -> MemberInfo:
    """A member's declared dtype and shape, checked for its size; no data is read."""
    try:
        return npz.info(key)
    except NpzMemberError as exc:
        raise DatasetError(path, key, exc.message) from None
    except Exception as exc:  # a damaged member of the archive
        raise DatasetError(path, key, f"cannot be read: {type(exc).__name__}: {exc}") from None


def _scalar(path: Path, key: str, value: NDArray, kinds: str, what: str) -> Any:
    if value.shape not in ((), (1,)) or value.dtype.kind not in kinds:
        raise DatasetError(
            path, key, f"expected {what} (a scalar), got dtype {value.dtype} shape {value.shape}"
        )
    return value.reshape(()).item()


def _check_2d(path: Path, key: str, info: MemberInfo) -> None:
    """Refuse, from its header, a member that is no 2-D array of real numbers."""
    if info.dtype.kind not in "fiu":
        raise DatasetError(
            path, key, f"expected real numbers (a float or integer dtype), got dtype {info.dtype}"
        )
    if len(info.shape) != 2 or info.shape[1] < 1:
        raise DatasetError(
            path, key, f"expected a 2-D array (rows, columns >= 1), got shape {info.shape}"
        )
    if info.shape[1] > MAX_DIMENSION:
        raise DatasetError(
            path,
            key,
            f"{info.shape[1]:,} columns; casml takes at most {MAX_DIMENSION:,} state or action "
            "dimensions",
        )


def _check_finite(
    path: Path, key: str, values: NDArray, starts: NDArray, names: Sequence[str]
) -> None:
    """Refuse the first NaN or infinite entry, naming its row, episode, step and column."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return
    row, col = (int(i) for i in np.argwhere(bad)[0])
    episode = int(np.searchsorted(starts, row, side="right") - 1)
    step = row - int(starts[episode])
    raise DatasetError(
        path,
        key,
        f"{float(values[row, col])} in column {names[col]!r} (episode {episode}, step {step}); "
        f"{key} must be finite",
        row=row,
    )


def load_npz(path: Path) -> Dataset:
    with path.open("rb") as fh:
        single = fh.read(6) == b"\x93NUMPY"
    if single:
        raise DatasetError(path, "file", "holds a single array (ndarray), not an .npz archive")
    try:
        npz = NpzReader(path)
    except Exception as exc:
        raise DatasetError(
            path, "file", f"not a readable .npz archive ({type(exc).__name__}: {exc})"
        ) from None
    with npz:
        keys = list(npz.files)
        for key in keys:
            if key not in NPZ_ARRAYS:
                raise unknown_field(path, key, key, NPZ_ARRAYS, "array")
        for key in _REQUIRED:
            if key not in keys:
                raise DatasetError(
                    path,
                    key,
                    f"missing array; a data set .npz holds {', '.join(_REQUIRED)}"
                    + (" (format_version = 1)" if key == "format_version" else ""),
                )
        infos = {key: _member_info(path, npz, key) for key in keys}  # every header first
        big = ("states", "actions")
        values = {key: _npz_array(path, npz, key) for key in keys if key not in big}
        version = _scalar(path, "format_version", values["format_version"], "iu", "an integer")
        if version != FORMAT_VERSION:
            raise DatasetError(
                path,
                "format_version",
                f"unknown format version {version}; this casml reads version {FORMAT_VERSION} "
                "(a newer casml wrote the file?)",
            )
        _check_2d(path, "states", infos["states"])
        _check_2d(path, "actions", infos["actions"])
        lengths = values["episode_lengths"]
        if lengths.dtype.kind not in "iu" or lengths.ndim != 1:
            raise DatasetError(
                path,
                "episode_lengths",
                f"expected a 1-D integer array (the actions of each episode), got dtype "
                f"{lengths.dtype} shape {lengths.shape}",
            )
        if len(lengths) == 0:
            raise DatasetError(path, "episode_lengths", "holds no episode")
        short = np.flatnonzero(lengths < 1)
        if short.size:
            k = int(short[0])
            raise DatasetError(
                path,
                "episode_lengths",
                f"episode {k} has {int(lengths[k])} actions; an episode needs at least one",
                row=k,
            )
        lengths = lengths.astype(np.int64)
        n_actions, n_states = int(lengths.sum()), int((lengths + 1).sum())
        if infos["actions"].shape[0] != n_actions:
            raise DatasetError(
                path,
                "actions",
                f"{infos['actions'].shape[0]} rows, but episode_lengths add up to {n_actions} "
                "actions",
            )
        if infos["states"].shape[0] != n_states:
            raise DatasetError(
                path,
                "states",
                f"{infos['states'].shape[0]} rows, but {len(lengths)} episodes of "
                f"episode_lengths + 1 states add up to {n_states}",
            )
        states = _npz_array(path, npz, "states").astype(np.float64)
        actions = _npz_array(path, npz, "actions").astype(np.float64)
    ds, da = states.shape[1], actions.shape[1]
    meta_kwargs: dict[str, Any] = {}
    for key, dim, space in zip(
        NAME_FIELDS, (ds, ds, da, da), ("state", "state", "action", "action"), strict=True
    ):
        if key not in values:
            continue
        value = values[key]
        if value.dtype.kind != "U" or value.ndim != 1:
            raise DatasetError(
                path,
                key,
                f"expected a 1-D unicode array, got dtype {value.dtype} shape {value.shape}",
            )
        if len(value) != dim:
            raise DatasetError(
                path,
                key,
                f"{len(value)} entries for the {dim} {space} columns of {space}s: {value.tolist()}",
            )
        meta_kwargs[key] = tuple(str(v) for v in value)
    for key, dim in zip(BOUND_FIELDS, (ds, ds, da, da), strict=True):
        if key not in values:
            continue
        value = values[key]
        if value.dtype.kind not in "fiu" or value.shape != (dim,):
            raise DatasetError(
                path,
                key,
                f"expected {dim} numbers (dtype float), got dtype {value.dtype} "
                f"shape {value.shape}",
            )
        if np.isnan(value.astype(np.float64)).any():
            raise DatasetError(
                path,
                key,
                "holds NaN; use ±inf for no bound",
                row=int(np.flatnonzero(np.isnan(value))[0]),
            )
        meta_kwargs[key] = tuple(float(v) for v in value)
    if "action_is_displacement" in values:
        meta_kwargs["action_is_displacement"] = bool(
            _scalar(path, "action_is_displacement", values["action_is_displacement"], "b", "a bool")
        )
    metadata = space_info(path, ds, da, meta_kwargs)
    step_seconds = None
    if "step_seconds" in values:
        step_seconds = float(
            _scalar(path, "step_seconds", values["step_seconds"], "fiu", "a number")
        )
        if not math.isfinite(step_seconds) or step_seconds <= 0:
            raise DatasetError(path, "step_seconds", f"must be finite and > 0, got {step_seconds}")
    groups = None
    if "action_sequence_id" in values:
        groups = values["action_sequence_id"]
        if groups.dtype.kind not in "iu" or groups.shape != (len(lengths),):
            raise DatasetError(
                path,
                "action_sequence_id",
                f"expected one integer per episode ({len(lengths)}), got dtype {groups.dtype} "
                f"shape {groups.shape}",
            )
    state_starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    action_starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    _check_finite(path, "states", states, state_starts, metadata.state_names)
    _check_finite(path, "actions", actions, action_starts, metadata.action_names)
    check_bounds(path, states, state_starts, metadata)
    episodes = [
        Trajectory(states[s : s + n + 1], actions[a : a + n])
        for s, a, n in zip(
            state_starts.tolist(), action_starts.tolist(), lengths.tolist(), strict=True
        )
    ]
    return Dataset(episodes, metadata, groups=groups, step_seconds=step_seconds, name=str(path))
