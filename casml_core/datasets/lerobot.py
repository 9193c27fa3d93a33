"""Local LeRobot datasets (format v2.0, v2.1 and v3.0) read and written as a :class:`Dataset`.

A LeRobot dataset is a folder holding ``meta/info.json`` (``codebase_version``,
``fps``, ``features``, ``data_path``, ...) and parquet files of frames under
``data/``: one file per episode in v2.x
(``data/chunk-000/episode_000000.parquet``), several episodes per file in
v3.0 (``data/chunk-000/file-000.parquet``).  A frame (a parquet row) holds
``episode_index``, ``frame_index`` and one column per feature, among them
``observation.state`` and ``action``: the state observed at that frame and
the action taken there.

An episode of ``N`` frames becomes a :class:`casml.Trajectory` of ``N``
states and the first ``N - 1`` actions (the last frame's action has no
observed outcome).  :func:`save_lerobot` writes the reverse: ``T + 1`` frames
per episode, the last frame's action a copy of the one before, so a
trajectory read back is the one written, to the bit.

Needs ``pyarrow`` (``pip install 'casml[lerobot]'``).  Nothing is
downloaded: a dataset of the Hugging Face Hub is read from a local copy.
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.datasets.dataset import Dataset, DatasetError
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory
from casml.utils.files import TMP_MARKER

__all__ = [
    "CODEBASE_VERSIONS",
    "DEFAULT_ACTION",
    "DEFAULT_STATE",
    "LEROBOT_PREFIX",
    "is_lerobot_folder",
    "lerobot_files",
    "load_lerobot",
    "parse_source",
    "save_lerobot",
]

LEROBOT_PREFIX = "lerobot:"
"""The prefix of a LeRobot dataset folder in :func:`casml.datasets.load` and configs."""

CODEBASE_VERSIONS = ("v2.0", "v2.1", "v3.0")
"""The LeRobot format versions casml reads (it writes v2.1 and v3.0)."""

DEFAULT_STATE = "observation.state"
"""The feature read as the state by default."""

DEFAULT_ACTION = "action"
"""The feature read as the action by default."""

INFO = Path("meta") / "info.json"
_DATA_PATHS = {
    "v2": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    "v3": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
}
_CHUNKS_SIZE = 1000  # LeRobot's files per chunk folder
_NON_NUMERIC = ("video", "image", "audio", "string")
_OPTIONS = ("state", "action")


def _pyarrow() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError as exc:
        raise ImportError(
            "LeRobot datasets need the pyarrow package: pip install 'casml[lerobot]'"
        ) from exc
    return pyarrow


# --------------------------------------------------------------------------- naming
def _features(value: str | Sequence[str], what: str) -> tuple[str, ...]:
    """Feature names from ``"a,b"`` or a sequence; at least one, none empty."""
    names = tuple(n.strip() for n in value.split(",")) if isinstance(value, str) else tuple(value)
    if not names or not all(isinstance(n, str) and n for n in names):
        raise ValueError(f"{what} must name one or more LeRobot features, got {value!r}")
    return names


def parse_source(
    source: str | os.PathLike[str],
) -> tuple[Path, tuple[str, ...] | None, tuple[str, ...] | None]:
    """Split ``lerobot:PATH[?state=A[,B]&action=C]`` into the folder and the feature names.

    Parameters
    ----------
    source : str or path-like
        ``"lerobot:<folder>"``, optionally followed by ``?state=<features>``
        and/or ``&action=<features>`` (comma-separated feature names whose
        values are concatenated, in that order); or a plain folder.

    Returns
    -------
    folder : pathlib.Path
        The dataset folder (the one holding ``meta/info.json``).
    state : tuple of str or None
        The state features given, or None for the default.
    action : tuple of str or None
        The action features given, or None for the default.

    Raises
    ------
    DatasetError
        For an empty folder name or an unknown option.
    """
    text = os.fspath(source)
    if not text.startswith(LEROBOT_PREFIX):
        return Path(text).expanduser(), None, None
    body = text[len(LEROBOT_PREFIX) :]
    chosen: dict[str, tuple[str, ...]] = {}
    head, sep, query = body.rpartition("?")
    if sep and re.fullmatch(r"[a-z]+=[^&]*(&[a-z]+=[^&]*)*", query):
        body = head
        for pair in query.split("&"):
            key, _, value = pair.partition("=")
            if key not in _OPTIONS:
                raise DatasetError(
                    text, key, f"unknown option {key!r}; lerobot: takes {', '.join(_OPTIONS)}"
                )
            try:
                chosen[key] = _features(value, key)
            except ValueError as exc:
                raise DatasetError(text, key, str(exc)) from None
    if not body.strip():
        raise DatasetError(text, "folder", "empty; write lerobot:<folder>")
    return Path(body).expanduser(), chosen.get("state"), chosen.get("action")


def is_lerobot_folder(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder holding ``meta/info.json``.

    Parameters
    ----------
    path : str or path-like
        A folder.

    Returns
    -------
    bool
    """
    return (Path(path) / INFO).is_file()


# --------------------------------------------------------------------------- reading
def _read_info(root: Path) -> dict[str, Any]:
    path = root / INFO
    if not path.is_file():
        raise DatasetError(
            root,
            "meta/info.json",
            f"no such file ({path}); a LeRobot dataset folder holds meta/info.json",
        )
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(path, "info.json", f"not JSON: {exc}") from None
    if not isinstance(info, dict):
        raise DatasetError(path, "info.json", f"holds a {type(info).__name__}, not an object")
    version = info.get("codebase_version")
    if version not in CODEBASE_VERSIONS:
        raise DatasetError(
            path,
            "codebase_version",
            f"{version!r}; this casml reads LeRobot datasets of version "
            f"{', '.join(CODEBASE_VERSIONS)}",
        )
    if not isinstance(info.get("features"), dict):
        raise DatasetError(path, "features", "missing or not an object of feature specs")
    return info


def _feature_spec(info_path: Path, info: dict[str, Any], name: str) -> tuple[int, list[str]]:
    """``(dim, names)`` of a numeric vector feature declared in info.json."""
    features = info["features"]
    if name not in features:
        raise DatasetError(
            info_path,
            f"features.{name}",
            f"no feature {name!r}; the dataset has {', '.join(sorted(features))}",
        )
    spec = features[name]
    dtype = spec.get("dtype") if isinstance(spec, dict) else None
    if (
        not isinstance(dtype, str)
        or dtype in _NON_NUMERIC
        or not re.fullmatch(r"u?int\d+|float\d+|bool", dtype)
    ):
        raise DatasetError(
            info_path,
            f"features.{name}.dtype",
            f"{dtype!r}; a state or action feature holds numbers (float32, float64, int64, ...)",
        )
    shape = spec.get("shape")
    if not (
        isinstance(shape, list | tuple)
        and len(shape) == 1
        and isinstance(shape[0], int)
        and shape[0] >= 1
    ):
        raise DatasetError(
            info_path,
            f"features.{name}.shape",
            f"{shape!r}; a state or action feature is a flat vector, shape [n] with n >= 1",
        )
    dim = int(shape[0])
    raw = spec.get("names")
    if isinstance(raw, dict) and len(raw) == 1:  # v2.0 wrote {"motors": [...]}
        raw = next(iter(raw.values()))
    names = [str(n) for n in raw] if isinstance(raw, list) and len(raw) == dim else []
    return dim, names


def _data_files(root: Path, info: dict[str, Any]) -> list[Path]:
    version = str(info["codebase_version"])
    template = info.get("data_path") or _DATA_PATHS[version[:2]]
    if not isinstance(template, str):
        raise DatasetError(root / INFO, "data_path", f"{template!r} is not a path template")
    pattern = re.sub(r"\{[^}]*\}", "*", template)
    files = sorted(p for p in root.glob(pattern) if p.is_file())
    if not files:
        raise DatasetError(
            root / INFO,
            "data_path",
            f"no data file matches {template!r} (looked for {root / pattern})",
        )
    return files


def _column(path: Path, table: Any, name: str, dim: int | None) -> NDArray:
    """A column as an ndarray: ``(n_rows,)`` of int64 for ``dim`` None, else ``(n_rows, dim)``."""
    pa = _pyarrow()
    if name not in table.column_names:
        raise DatasetError(
            path, name, f"no such column; the file has {', '.join(table.column_names)}"
        )
    column = table.column(name).combine_chunks()
    if column.null_count:
        row = int(np.flatnonzero(np.asarray(column.is_null()))[0])
        raise DatasetError(path, name, "a missing value (null)", row=row)
    kind = column.type
    if dim is None:
        if not pa.types.is_integer(kind):
            raise DatasetError(path, name, f"holds {kind}; expected integers")
        return np.asarray(column.to_numpy(), dtype=np.int64)
    if pa.types.is_list(kind) or pa.types.is_large_list(kind) or pa.types.is_fixed_size_list(kind):
        value_type = kind.value_type
        lengths = np.asarray(column.value_lengths().fill_null(0))
        bad = np.flatnonzero(lengths != dim)
        if bad.size:
            row = int(bad[0])
            raise DatasetError(
                path,
                name,
                f"holds {lengths[row]} values where info.json declares shape [{dim}] (ragged "
                "vectors: every frame of a feature has the same length)",
                row=row,
            )
        values = column.flatten()
    else:
        value_type = kind
        if dim != 1:
            raise DatasetError(
                path, name, f"holds scalars ({kind}) where info.json declares shape [{dim}]"
            )
        values = column
    if not (
        pa.types.is_floating(value_type)
        or pa.types.is_integer(value_type)
        or pa.types.is_boolean(value_type)
    ):
        raise DatasetError(path, name, f"holds {kind}; a state or action feature holds numbers")
    if values.null_count:
        raise DatasetError(path, name, "a missing value (null) inside a vector")
    array = np.asarray(values.to_numpy(zero_copy_only=False), dtype=np.float64)
    array = array.reshape(len(column), dim)
    bad_rows = np.flatnonzero(~np.all(np.isfinite(array), axis=1))
    if bad_rows.size:
        raise DatasetError(
            path, name, "a non-finite value; values must be finite", row=int(bad_rows[0])
        )
    return array


def _read_file(
    path: Path, state: Sequence[tuple[str, int]], action: Sequence[tuple[str, int]]
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    pa = _pyarrow()
    names = ["episode_index", "frame_index", *(n for n, _ in state), *(n for n, _ in action)]
    try:  # one ParquetFile per file: read_table's dataset machinery costs ~6x per small file
        parquet = pa.parquet.ParquetFile(path)
        present = [n for n in dict.fromkeys(names) if n in parquet.schema_arrow.names]
        table = parquet.read(columns=present, use_threads=False)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(path, "file", f"not a parquet file casml can read: {exc}") from None
    episodes = _column(path, table, "episode_index", None)
    frames = _column(path, table, "frame_index", None)
    states = np.concatenate([_column(path, table, n, d) for n, d in state], axis=1)
    actions = np.concatenate([_column(path, table, n, d) for n, d in action], axis=1)
    return episodes, frames, states, actions


def _space(
    info: dict[str, Any],
    state: Sequence[tuple[str, int]],
    action: Sequence[tuple[str, int]],
    names: tuple[list[str], list[str]],
    info_path: Path,
) -> SpaceInfo:
    ds, da = sum(d for _, d in state), sum(d for _, d in action)
    extra = info.get("casml")
    saved = extra.get("metadata") if isinstance(extra, dict) else None
    # casml's own metadata describes the features it wrote, read as written
    as_written = [n for n, _ in state] == [DEFAULT_STATE] and [n for n, _ in action] == [
        DEFAULT_ACTION
    ]
    if isinstance(saved, dict) and as_written:
        try:
            return SpaceInfo.from_dict(saved)
        except (TypeError, ValueError) as exc:
            raise DatasetError(info_path, "casml.metadata", str(exc)) from None
    state_names, action_names = names
    try:
        return SpaceInfo(ds, da, state_names=state_names, action_names=action_names)
    except ValueError as exc:
        warnings.warn(
            f"{info_path}: the feature names cannot name casml dimensions ({exc}); using "
            "s0, s1, ... and a0, a1, ...",
            stacklevel=3,
        )
        return SpaceInfo(ds, da)


def load_lerobot(
    source: str | os.PathLike[str],
    *,
    state: str | Sequence[str] | None = None,
    action: str | Sequence[str] | None = None,
) -> Dataset:
    """A local LeRobot dataset (v2.0, v2.1 or v3.0) as a :class:`~casml.datasets.Dataset`.

    Parameters
    ----------
    source : str or path-like
        The dataset folder (holding ``meta/info.json``), or
        ``"lerobot:<folder>[?state=...&action=...]"`` (:func:`parse_source`).
    state : str or sequence of str, optional
        The feature(s) read as the state, concatenated in order (a string
        may list several, comma-separated); default the source's
        ``state=`` option, else ``observation.state``.
    action : str or sequence of str, optional
        The feature(s) read as the action; default the source's ``action=``
        option, else ``action``.

    Returns
    -------
    Dataset
        One episode per ``episode_index``, in increasing order: the frames'
        states, ``(n_frames, state_dim)``, and the actions of all frames
        but the last, ``(n_frames - 1, action_dim)``, as float64;
        ``step_seconds`` ``1 / fps``; dimension names from the features'
        ``names`` (``s0, ...`` without them); no units, unless casml wrote
        the dataset (:func:`save_lerobot` keeps the metadata and groups).

    Raises
    ------
    DatasetError
        Naming the file and the field: no ``meta/info.json``, an unknown
        ``codebase_version``, a feature that is missing, not numeric or not
        a flat vector, no data file, a file that is not parquet, a missing
        column, ragged vectors, non-integer indices, nulls or non-finite
        values, an episode whose ``frame_index`` is not ``0, 1, ..., n-1``
        or that has a single frame.
    ImportError
        When pyarrow is not installed.
    """
    root, given_state, given_action = parse_source(source)
    name = f"{LEROBOT_PREFIX}{root}"
    state_names = (
        _features(state, "state") if state is not None else given_state or (DEFAULT_STATE,)
    )
    action_names = (
        _features(action, "action") if action is not None else given_action or (DEFAULT_ACTION,)
    )
    info = _read_info(root)
    info_path = root / INFO
    specs = {n: _feature_spec(info_path, info, n) for n in (*state_names, *action_names)}
    state_cols = [(n, specs[n][0]) for n in state_names]
    action_cols = [(n, specs[n][0]) for n in action_names]
    files = _data_files(root, info)
    parts = [_read_file(f, state_cols, action_cols) for f in files]
    file_of_row = np.concatenate([np.full(len(p[0]), i) for i, p in enumerate(parts)])
    episode = np.concatenate([p[0] for p in parts])
    frame = np.concatenate([p[1] for p in parts])
    states = np.concatenate([p[2] for p in parts])
    actions = np.concatenate([p[3] for p in parts])
    order = np.lexsort((frame, episode))
    ids, starts, counts = np.unique(episode[order], return_index=True, return_counts=True)
    trajectories = []
    for ep, start, count in zip(ids.tolist(), starts.tolist(), counts.tolist(), strict=True):
        rows = order[start : start + count]
        where = files[int(file_of_row[rows[0]])]
        expected = np.arange(count)
        if not np.array_equal(frame[rows], expected):
            k = int(np.flatnonzero(frame[rows] != expected)[0])
            raise DatasetError(
                where,
                "frame_index",
                f"episode {ep} is ragged: its frame {k} has frame_index {frame[rows][k]} "
                f"(a missing or repeated frame); expected {count} frames numbered "
                f"0, 1, ..., {count - 1}",
            )
        if count < 2:
            raise DatasetError(
                where, "episode_index", f"episode {ep} has one frame; an episode needs two"
            )
        trajectories.append(Trajectory(states[rows], actions[rows[:-1]]))
    names = (
        [n for s in state_names for n in specs[s][1]],
        [n for a in action_names for n in specs[a][1]],
    )
    metadata = _space(info, state_cols, action_cols, names, info_path)
    fps = info.get("fps")
    step = 1.0 / fps if isinstance(fps, int | float) and fps > 0 else None
    extra = info.get("casml")
    groups = extra.get("groups") if isinstance(extra, dict) else None
    if groups is not None and len(groups) != len(trajectories):
        raise DatasetError(
            info_path,
            "casml.groups",
            f"{len(groups)} action sequence ids for {len(trajectories)} episodes",
        )
    return Dataset(trajectories, metadata, groups=groups, step_seconds=step, name=name)


def lerobot_files(source: str | os.PathLike[str]) -> list[Path]:
    """The files a LeRobot dataset is read from: ``meta/info.json`` and its data files.

    Parameters
    ----------
    source : str or path-like
        As for :func:`load_lerobot`.

    Returns
    -------
    list of pathlib.Path

    Raises
    ------
    DatasetError
        As :func:`load_lerobot` for a missing or unreadable ``info.json`` or
        no data file.
    """
    root, _, _ = parse_source(source)
    return [root / INFO, *_data_files(root, _read_info(root))]


# --------------------------------------------------------------------------- writing
def _feature(dim: int, names: Sequence[str], dtype: str = "float64") -> dict[str, Any]:
    return {"dtype": dtype, "shape": [dim], "names": list(names)}


def _stats(column: Any, dim: int) -> dict[str, list[float]]:
    """LeRobot's per-feature statistics of a fixed-size-list column of ``dim`` values."""
    values = np.asarray(column.combine_chunks().flatten()).reshape(-1, dim)
    return {
        "min": values.min(axis=0).tolist(),
        "max": values.max(axis=0).tolist(),
        "mean": values.mean(axis=0).tolist(),
        "std": values.std(axis=0).tolist(),
        "count": [len(values)],
    }


def _frames(pa: Any, data: Dataset, first: int, episodes: range, fps: float) -> Any:
    """The parquet table of ``episodes`` (frames numbered from ``first``)."""
    states, actions, frame, episode = [], [], [], []
    for k in episodes:
        e = data.episodes[k]
        states.append(e.states)
        actions.append(np.concatenate([e.actions, e.actions[-1:]]))
        frame.append(np.arange(len(e.states), dtype=np.int64))
        episode.append(np.full(len(e.states), k, dtype=np.int64))
    s, a = np.concatenate(states), np.concatenate(actions)
    f, ep = np.concatenate(frame), np.concatenate(episode)
    ds, da = s.shape[1], a.shape[1]
    return pa.table(
        {
            DEFAULT_STATE: pa.FixedSizeListArray.from_arrays(pa.array(s.ravel()), ds),
            DEFAULT_ACTION: pa.FixedSizeListArray.from_arrays(pa.array(a.ravel()), da),
            "timestamp": pa.array((f / fps).astype(np.float32)),
            "frame_index": pa.array(f),
            "episode_index": pa.array(ep),
            "index": pa.array(np.arange(first, first + len(f), dtype=np.int64)),
            "task_index": pa.array(np.zeros(len(f), dtype=np.int64)),
        }
    )


def _fps(data: Dataset, fps: float | None) -> float:
    value = fps if fps is not None else (1.0 / data.step_seconds if data.step_seconds else None)
    if value is None:
        raise ValueError(
            "a LeRobot dataset needs its frame rate: give fps, or episodes with step_seconds"
        )
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ValueError(f"fps must be a number > 0, got {value!r}")
    return round(value) if math.isclose(value, round(value), rel_tol=1e-9) else float(value)


def _metadata_json(meta: SpaceInfo) -> dict[str, Any]:
    out = meta.to_dict()
    for key in ("state_low", "state_high", "action_low", "action_high"):
        out[key] = [None if math.isinf(v) else v for v in getattr(meta, key)]
    return out


def _write_json(path: Path, value: Any, *, lines: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if lines:
        text = "".join(json.dumps(v) + "\n" for v in value)
    else:
        text = json.dumps(value, indent=4) + "\n"
    path.write_text(text, encoding="utf-8")


def _write_tree(
    pa: Any, root: Path, data: Dataset, fps: float, version: str, task: str, robot_type: str | None
) -> None:
    meta = data.metadata
    lengths = [len(e.states) for e in data.episodes]
    n = len(data.episodes)
    features = {
        DEFAULT_STATE: _feature(meta.state_dim, meta.state_names),
        DEFAULT_ACTION: _feature(meta.action_dim, meta.action_names),
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    info: dict[str, Any] = {
        "codebase_version": version,
        "robot_type": robot_type,
        "total_episodes": n,
        "total_frames": sum(lengths),
        "total_tasks": 1,
        "chunks_size": _CHUNKS_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{n}"},
        "data_path": _DATA_PATHS[version[:2]],
        "video_path": None,
        "features": features,
        "casml": {
            "metadata": _metadata_json(meta),
            "groups": None if data.groups is None else data.groups.tolist(),
        },
    }
    offsets = np.concatenate([[0], np.cumsum(lengths)]).tolist()
    if version == "v3.0":
        info["data_files_size_in_mb"] = 100
        info["video_files_size_in_mb"] = 200
        table = _frames(pa, data, 0, range(n), fps)
        path = root / _DATA_PATHS["v3"].format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        pa.parquet.write_table(table, path)
        episodes = pa.table(
            {
                "episode_index": pa.array(np.arange(n, dtype=np.int64)),
                "tasks": pa.array([[task]] * n),
                "length": pa.array(np.asarray(lengths, dtype=np.int64)),
                "data/chunk_index": pa.array(np.zeros(n, dtype=np.int64)),
                "data/file_index": pa.array(np.zeros(n, dtype=np.int64)),
                "dataset_from_index": pa.array(np.asarray(offsets[:-1], dtype=np.int64)),
                "dataset_to_index": pa.array(np.asarray(offsets[1:], dtype=np.int64)),
                "meta/episodes/chunk_index": pa.array(np.zeros(n, dtype=np.int64)),
                "meta/episodes/file_index": pa.array(np.zeros(n, dtype=np.int64)),
            }
        )
        meta_path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        meta_path.parent.mkdir(parents=True)
        pa.parquet.write_table(episodes, meta_path)
        tasks = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([task])})
        pandas_index = {
            "index_columns": ["task"],
            "column_indexes": [],
            "columns": [
                {
                    "name": "task_index",
                    "field_name": "task_index",
                    "pandas_type": "int64",
                    "numpy_type": "int64",
                    "metadata": None,
                },
                {
                    "name": "task",
                    "field_name": "task",
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": None,
                },
            ],
        }
        tasks = tasks.replace_schema_metadata({"pandas": json.dumps(pandas_index)})
        pa.parquet.write_table(tasks, root / "meta" / "tasks.parquet")
        _write_json(
            root / "meta" / "stats.json",
            {
                DEFAULT_STATE: _stats(table.column(DEFAULT_STATE), meta.state_dim),
                DEFAULT_ACTION: _stats(table.column(DEFAULT_ACTION), meta.action_dim),
            },
        )
    else:
        info["total_chunks"] = (n - 1) // _CHUNKS_SIZE + 1
        info["total_videos"] = 0
        stats = []
        for k in range(n):
            table = _frames(pa, data, offsets[k], range(k, k + 1), fps)
            path = root / _DATA_PATHS["v2"].format(episode_chunk=k // _CHUNKS_SIZE, episode_index=k)
            path.parent.mkdir(parents=True, exist_ok=True)
            pa.parquet.write_table(table, path)
            stats.append(
                {
                    "episode_index": k,
                    "stats": {
                        DEFAULT_STATE: _stats(table.column(DEFAULT_STATE), meta.state_dim),
                        DEFAULT_ACTION: _stats(table.column(DEFAULT_ACTION), meta.action_dim),
                    },
                }
            )
        _write_json(
            root / "meta" / "episodes.jsonl",
            [{"episode_index": k, "tasks": [task], "length": lengths[k]} for k in range(n)],
            lines=True,
        )
        _write_json(root / "meta" / "tasks.jsonl", [{"task_index": 0, "task": task}], lines=True)
        _write_json(root / "meta" / "episodes_stats.jsonl", stats, lines=True)
    _write_json(root / INFO, info)


def save_lerobot(
    path: str | os.PathLike[str],
    episodes: Dataset | Sequence[Trajectory],
    metadata: SpaceInfo | None = None,
    *,
    groups: ArrayLike | None = None,
    fps: float | None = None,
    codebase_version: str = "v3.0",
    task: str = "casml",
    robot_type: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write episodes as a local LeRobot dataset folder, atomically.

    Parameters
    ----------
    path : str or path-like
        The dataset folder to create (a ``lerobot:`` prefix is accepted).
    episodes : Dataset or sequence of Trajectory
        The episodes; a :class:`Dataset` brings its metadata, groups and
        step seconds (the arguments below override them).
    metadata : SpaceInfo, optional
        The spaces; their names become the features' ``names``.
    groups : array-like of int, optional
        The action sequence of each episode, kept in ``info.json``.
    fps : float, optional
        Frames per second; default ``1 / step_seconds`` of the data set.
    codebase_version : {"v3.0", "v2.1"}, default="v3.0"
        The layout: one ``data/chunk-000/file-000.parquet`` with every
        episode, or one ``data/chunk-XXX/episode_XXXXXX.parquet`` per
        episode.
    task : str, default="casml"
        The task description every episode gets (``meta/tasks``).
    robot_type : str, optional
        ``robot_type`` of ``info.json``.
    overwrite : bool, default=False
        Replace an existing folder.

    Returns
    -------
    pathlib.Path
        The folder written.

    Raises
    ------
    ValueError
        For an unknown version, no frame rate, an existing folder without
        ``overwrite``, or episodes that do not fit the metadata.
    ImportError
        When pyarrow is not installed.

    Notes
    -----
    An episode of ``T`` actions becomes ``T + 1`` frames; the last frame's
    action repeats the one before (LeRobot stores an action on every
    frame).  States and actions are written as float64 (``info.json``
    declares it), so :func:`load_lerobot` gives back the same bits; the
    casml metadata (units, bounds, displacement actions) and the groups go
    into a ``casml`` entry of ``info.json``.
    """
    if codebase_version not in ("v2.1", "v3.0"):
        raise ValueError(f"codebase_version must be 'v2.1' or 'v3.0', got {codebase_version!r}")
    if isinstance(episodes, Dataset):
        data = Dataset(
            episodes.episodes,
            metadata if metadata is not None else episodes.metadata,
            groups=groups if groups is not None else episodes.groups,
            step_seconds=episodes.step_seconds,
        )
    else:
        data = Dataset(episodes, metadata, groups=groups)
    rate = _fps(data, fps)
    pa = _pyarrow()
    root, _, _ = parse_source(path)
    if root.exists() and not overwrite:
        raise ValueError(f"{root}: already exists; pass overwrite=True to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    # Built in a sibling folder (made with the umask's mode), then renamed into place.
    tmp = root.parent / f".{root.name}{TMP_MARKER}{secrets.token_hex(4)}"
    tmp.mkdir()
    try:
        _write_tree(pa, tmp, data, rate, codebase_version, task, robot_type)
        if root.exists():
            old = root.parent / f".{root.name}{TMP_MARKER}{secrets.token_hex(4)}"
            os.replace(root, old)
            os.replace(tmp, root)
            shutil.rmtree(old)
        else:
            os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root
