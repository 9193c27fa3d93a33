"""Recorded episodes on disk: the :class:`Dataset` class, ``.npz`` and CSV files.

A data set is a list of episodes (:class:`casml.Trajectory`: ``T_k + 1``
states, ``T_k`` actions, lengths may differ), the :class:`casml.SpaceInfo`
of its spaces, optionally the seconds per step and, for a data set that
holds several runs of one action sequence (the paper's setting), the
action sequence of each episode (``groups``, as scikit-learn calls the
labels of a grouped split).

Two file layouts, both data and never code (``allow_pickle=False``), both
written atomically; ``docs/datasets.md`` describes them exactly:

``.npz`` (:data:`FORMAT_VERSION` 1)
    ``format_version``; ``states`` (sum of ``T_k + 1`` rows, ``state_dim``);
    ``actions`` (sum of ``T_k`` rows, ``action_dim``); ``episode_lengths``
    (``T_k`` per episode); optional ``state_names``, ``state_units``,
    ``action_names``, ``action_units`` (unicode), ``state_low``,
    ``state_high``, ``action_low``, ``action_high``,
    ``action_is_displacement``, ``step_seconds`` and ``action_sequence_id``
    (one integer per episode).
CSV
    Optional ``# key: value`` lines, then a header ``episode,step,
    [action_sequence_id,]state.<name> [unit],...,action.<name> [unit],...``
    and one row per state; the last state of an episode has empty action
    cells.

Every file casml cannot read is refused with a :class:`DatasetError` that
names the file, the field (array or column) and the row or line.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import io
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.errors import CasmlError
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory
from casml.runs.storage import atomic_write_bytes

__all__ = [
    "FORMAT_VERSION",
    "NPZ_ARRAYS",
    "Dataset",
    "DatasetError",
    "load",
    "save",
]

FORMAT_VERSION = 1
"""The version of the ``.npz`` and CSV layouts this casml writes and reads."""

_REQUIRED = ("format_version", "states", "actions", "episode_lengths")
_NAMES = ("state_names", "state_units", "action_names", "action_units")
_BOUNDS = ("state_low", "state_high", "action_low", "action_high")
_OPTIONAL = (*_NAMES, *_BOUNDS, "action_is_displacement", "step_seconds", "action_sequence_id")
NPZ_ARRAYS = (*_REQUIRED, *_OPTIONAL)
"""Every array a data set ``.npz`` may hold: the first four are required."""

_CSV_KEYS = ("format_version", "action_is_displacement", "step_seconds", *_BOUNDS)
_CSV_LAYOUT = (
    "expected a header episode,step[,action_sequence_id],state.<name> [unit],...,"
    "action.<name> [unit],... (docs/datasets.md)"
)


class DatasetError(CasmlError, ValueError):
    """A data set file casml cannot read; the message names the file, the field and the row.

    Parameters
    ----------
    path : str or path-like
        The file (or folder, or ``minari:<id>``).
    field : str
        The array, column, header or metadata key at fault.
    message : str
        What is wrong, and what was expected.
    row : int, optional
        The 0-based row of the array (``.npz``).
    line : int, optional
        The 1-based line of the file (CSV).

    Attributes
    ----------
    path, field, row, line
        As given.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        field: str,
        message: str,
        *,
        row: int | None = None,
        line: int | None = None,
    ) -> None:
        self.path = str(path)
        self.field = field
        self.row = row
        self.line = line
        where = "".join(
            [
                f", line {line}" if line is not None else "",
                f", row {row}" if row is not None else "",
            ]
        )
        super().__init__(f"{self.path}: {field}{where}: {message}")


# --------------------------------------------------------------------------- the data set
def _as_groups(groups: ArrayLike | None, n: int) -> NDArray | None:
    if groups is None:
        return None
    raw = np.asarray(groups)
    if raw.ndim != 1 or len(raw) != n:
        raise ValueError(f"groups must hold one id per episode ({n}), got shape {raw.shape}")
    integral = raw.dtype.kind in "iu" or (
        raw.dtype.kind == "f"
        and bool(np.all(np.isfinite(raw)))
        and bool(np.all(raw == np.round(raw)))
    )
    if not integral:
        raise ValueError(f"groups must be integers (action sequence ids), got {raw.dtype}")
    out = raw.astype(np.int64)
    out.setflags(write=False)
    return out


class Dataset:
    """Recorded episodes with the metadata of their spaces.

    Parameters
    ----------
    episodes : sequence of Trajectory
        At least one episode; all of one state and one action dimension,
        lengths may differ.
    metadata : SpaceInfo, optional
        The spaces; default :class:`casml.SpaceInfo` of the episodes'
        dimensions (names ``s0, s1, ...``, ``a0, ...``, no units, no bounds,
        actions not displacements).
    groups : array-like of int, shape (n_episodes,), optional
        The action sequence each episode follows: episodes with one id are
        runs of one action sequence.  None: every episode is its own.
    step_seconds : float, optional
        Seconds per step (> 0), for the figures' time axis.
    name : str, optional
        Where the data came from (a path, ``minari:<id>``), for messages.

    Attributes
    ----------
    episodes : list of Trajectory
        The episodes, in file order.
    metadata : SpaceInfo
        The spaces.
    groups : ndarray of int64 or None
        Read-only, one id per episode.
    step_seconds : float or None
        Seconds per step.
    name : str
        Where the data came from.

    Raises
    ------
    ValueError
        For no episode, an episode that is not a Trajectory, dimensions that
        differ between episodes or from the metadata, groups of the wrong
        shape, or a bad ``step_seconds``.

    Examples
    --------
    >>> import numpy as np, casml
    >>> from casml.datasets import Dataset
    >>> runs = [casml.Trajectory(np.zeros((n + 1, 2)), np.ones((n, 1))) for n in (3, 5, 4)]
    >>> data = Dataset(runs, groups=[0, 0, 1])
    >>> len(data), data.lengths.tolist(), data.metadata.state_names
    (3, [3, 5, 4], ('s0', 's1'))
    """

    def __init__(
        self,
        episodes: Sequence[Trajectory],
        metadata: SpaceInfo | None = None,
        *,
        groups: ArrayLike | None = None,
        step_seconds: float | None = None,
        name: str = "<dataset>",
    ) -> None:
        episodes = list(episodes)
        if not episodes:
            raise ValueError("a Dataset needs at least one episode, got none")
        for k, episode in enumerate(episodes):
            if not isinstance(episode, Trajectory):
                raise ValueError(
                    f"episode {k} is a {type(episode).__name__}, not a casml.Trajectory"
                )
        ds, da = episodes[0].state_dim, episodes[0].action_dim
        for k, episode in enumerate(episodes):
            if (episode.state_dim, episode.action_dim) != (ds, da):
                raise ValueError(
                    f"episode {k} has (state_dim, action_dim) "
                    f"{(episode.state_dim, episode.action_dim)}, episode 0 {(ds, da)}"
                )
        if metadata is None:
            metadata = SpaceInfo(state_dim=ds, action_dim=da)
        if not isinstance(metadata, SpaceInfo):
            raise ValueError(f"metadata must be a casml.SpaceInfo, got {type(metadata).__name__}")
        if (metadata.state_dim, metadata.action_dim) != (ds, da):
            raise ValueError(
                f"the metadata declares (state_dim, action_dim) "
                f"{(metadata.state_dim, metadata.action_dim)}, the episodes have {(ds, da)}"
            )
        if step_seconds is not None:
            if isinstance(step_seconds, bool) or not isinstance(step_seconds, int | float):
                raise ValueError(f"step_seconds must be a number, got {step_seconds!r}")
            if not math.isfinite(step_seconds) or step_seconds <= 0:
                raise ValueError(f"step_seconds must be finite and > 0, got {step_seconds!r}")
            step_seconds = float(step_seconds)
        self.episodes: list[Trajectory] = episodes
        self.metadata: SpaceInfo = metadata
        self.groups: NDArray | None = _as_groups(groups, len(episodes))
        self.step_seconds: float | None = step_seconds
        self.name: str = str(name)

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[Trajectory]:
        return iter(self.episodes)

    def __getitem__(self, index: int) -> Trajectory:
        return self.episodes[index]

    def __repr__(self) -> str:
        groups = "" if self.groups is None else f", {len(np.unique(self.groups))} action sequences"
        return (
            f"Dataset({self.name!r}: {len(self)} episodes of {self.lengths.min()} to "
            f"{self.lengths.max()} steps{groups}, state_dim={self.metadata.state_dim}, "
            f"action_dim={self.metadata.action_dim})"
        )

    @property
    def lengths(self) -> NDArray:
        """Steps (actions) of each episode, ndarray of int64 of shape (n_episodes,)."""
        return np.array([e.n_steps for e in self.episodes], dtype=np.int64)

    def subset(self, indices: Sequence[int] | NDArray) -> Dataset:
        """The episodes at ``indices``, in that order, with the same metadata.

        Parameters
        ----------
        indices : sequence of int
            Episode indices.

        Returns
        -------
        Dataset
        """
        idx = [int(i) for i in indices]
        groups = None if self.groups is None else self.groups[idx]
        return Dataset(
            [self.episodes[i] for i in idx],
            self.metadata,
            groups=groups,
            step_seconds=self.step_seconds,
            name=self.name,
        )

    def group_members(self) -> dict[int, list[int]]:
        """The episodes of each action sequence, in order of first appearance.

        Returns
        -------
        dict of int to list of int
            Action sequence id to episode indices; without ``groups`` every
            episode is its own sequence (its index).
        """
        labels = self.groups if self.groups is not None else np.arange(len(self))
        members: dict[int, list[int]] = {}
        for k, label in enumerate(labels.tolist()):
            members.setdefault(int(label), []).append(k)
        return members

    def split_indices(
        self,
        n_test: int | None = None,
        *,
        test_fraction: float | None = None,
        seed: int | np.random.SeedSequence = 0,
        by: str = "episodes",
    ) -> tuple[NDArray, NDArray]:
        """Training and test episode indices of a seeded random split (see :meth:`split`).

        Parameters
        ----------
        n_test : int, optional
            Held-out episodes (``by="episodes"``) or action sequences
            (``by="groups"``).
        test_fraction : float, optional
            Or the held-out fraction in (0, 1), rounded up (scikit-learn's
            ``train_test_split``); default 0.2 when neither is given.
        seed : int or numpy.random.SeedSequence, default=0
            Seed of the permutation.
        by : {"episodes", "groups"}, default="episodes"
            Hold out episodes, or whole action sequences (every run of each).

        Returns
        -------
        train, test : ndarray of int64
            Sorted episode indices.

        Raises
        ------
        ValueError
            For both or a bad ``n_test``/``test_fraction``, a split that
            leaves no training or no test episode, or ``by="groups"`` on a
            data set without groups.
        """
        if by not in ("episodes", "groups"):
            raise ValueError(f"by must be 'episodes' or 'groups', got {by!r}")
        if by == "groups" and self.groups is None:
            raise ValueError(
                f"{self.name}: by='groups' needs the episodes' action sequences "
                "(action_sequence_id), which this data set does not have"
            )
        members = self.group_members() if by == "groups" else {k: [k] for k in range(len(self))}
        what = "action sequences" if by == "groups" else "episodes"
        n = len(members)
        if n_test is not None and test_fraction is not None:
            raise ValueError("give n_test or test_fraction, not both")
        if n_test is None:
            fraction = 0.2 if test_fraction is None else test_fraction
            if isinstance(fraction, bool) or not 0 < float(fraction) < 1:
                raise ValueError(f"test_fraction must be in (0, 1), got {fraction!r}")
            n_test = math.ceil(float(fraction) * n)
        if isinstance(n_test, bool) or not isinstance(n_test, int | np.integer) or n_test < 1:
            raise ValueError(f"n_test must be an integer >= 1, got {n_test!r}")
        if n_test >= n:
            raise ValueError(
                f"{self.name}: holding out {n_test} of its {n} {what} leaves none to train on"
            )
        labels = np.array(list(members), dtype=np.int64)
        order = np.random.default_rng(seed).permutation(len(labels))
        test = sorted(k for label in labels[order[:n_test]] for k in members[int(label)])
        train = sorted(set(range(len(self))) - set(test))
        return np.array(train, dtype=np.int64), np.array(test, dtype=np.int64)

    def split(
        self,
        n_test: int | None = None,
        *,
        test_fraction: float | None = None,
        seed: int | np.random.SeedSequence = 0,
        by: str = "episodes",
    ) -> tuple[Dataset, Dataset]:
        """A seeded random split into training and held-out episodes.

        ``by="episodes"`` holds out ``n_test`` episodes drawn at random;
        ``by="groups"`` holds out every run of ``n_test`` action sequences
        drawn at random (a test of generalisation to unseen sequences).
        One seed, one split; both parts keep the file order.

        Parameters
        ----------
        n_test : int, optional
            Held-out episodes (``by="episodes"``) or action sequences
            (``by="groups"``).
        test_fraction : float, optional
            Or the held-out fraction in (0, 1), rounded up; default 0.2
            when neither is given.
        seed : int or numpy.random.SeedSequence, default=0
            Seed of the permutation (``numpy.random.default_rng(seed)``).
        by : {"episodes", "groups"}, default="episodes"
            What is held out.

        Returns
        -------
        train, test : Dataset

        Raises
        ------
        ValueError
            See :meth:`split_indices`.
        """
        train, test = self.split_indices(n_test, test_fraction=test_fraction, seed=seed, by=by)
        return self.subset(train), self.subset(test)

    def digest(self) -> str:
        """A SHA-256 of the content (episodes, metadata, groups, step_seconds).

        Returns
        -------
        str
            64 hexadecimal digits; equal content, equal digest.
        """
        h = hashlib.sha256()
        meta = json.dumps(self.metadata.to_dict(), sort_keys=True, default=str)
        h.update(meta.encode())
        h.update(repr(self.step_seconds).encode())
        h.update(self.lengths.tobytes())
        for episode in self.episodes:
            h.update(episode.states.tobytes())
            h.update(episode.actions.tobytes())
        if self.groups is not None:
            h.update(b"groups")
            h.update(self.groups.tobytes())
        return h.hexdigest()


# --------------------------------------------------------------------------- load and save
def load(
    source: str | os.PathLike[str], *, minari_root: str | os.PathLike[str] | None = None
) -> Dataset:
    """Read a data set: an ``.npz`` or CSV file, a local Minari dataset.

    Parameters
    ----------
    source : str or path-like
        A ``.npz`` or ``.csv`` file (the layouts of ``docs/datasets.md``);
        ``"minari:<dataset_id>"``, a dataset of the local Minari root; or
        the folder of a Minari dataset (the one holding ``data/``).
        Nothing is downloaded.
    minari_root : str or path-like, optional
        The folder of local Minari datasets for a ``minari:`` id; default
        the ``MINARI_DATASETS_PATH`` environment variable, else Minari's
        ``~/.minari/datasets``.

    Returns
    -------
    Dataset

    Raises
    ------
    DatasetError
        For a file casml cannot read, naming the file, the field and the
        row or line; for a Minari dataset that is not local.
    FileNotFoundError
        For a missing file.
    """
    text = os.fspath(source)
    if isinstance(text, str) and text.startswith("minari:"):
        from casml.datasets.minari import load_minari

        return load_minari(text, root=minari_root)
    path = Path(text).expanduser()
    if path.is_dir():
        from casml.datasets.minari import load_minari

        return load_minari(path, root=minari_root)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise DatasetError(
            path,
            "file",
            f"unknown data set format {path.suffix or '(no suffix)'!r}; casml reads .npz and "
            ".csv files, Minari dataset folders and minari:<dataset_id>",
        )
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such data set file")
    return _load_npz(path) if suffix == ".npz" else _load_csv(path)


def save(
    path: str | os.PathLike[str],
    episodes: Dataset | Sequence[Trajectory],
    metadata: SpaceInfo | None = None,
    *,
    groups: ArrayLike | None = None,
    step_seconds: float | None = None,
) -> Path:
    """Write episodes to an ``.npz`` or CSV file, atomically.

    Parameters
    ----------
    path : str or path-like
        The file; its suffix (``.npz`` or ``.csv``) chooses the layout.
    episodes : Dataset or sequence of Trajectory
        The episodes; a :class:`Dataset` brings its own metadata, groups and
        step seconds (the arguments below override them).
    metadata : SpaceInfo, optional
        The spaces; default the data set's, else
        :class:`casml.SpaceInfo` of the episodes' dimensions.
    groups : array-like of int, optional
        The action sequence of each episode (``action_sequence_id``).
    step_seconds : float, optional
        Seconds per step.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    ValueError
        For an unknown suffix, no episode, or episodes that do not fit the
        metadata; for a CSV unit holding ``[``, ``]`` or a line break.
    """
    if isinstance(episodes, Dataset):
        data = Dataset(
            episodes.episodes,
            metadata if metadata is not None else episodes.metadata,
            groups=groups if groups is not None else episodes.groups,
            step_seconds=step_seconds if step_seconds is not None else episodes.step_seconds,
        )
    else:
        data = Dataset(episodes, metadata, groups=groups, step_seconds=step_seconds)
    path = Path(path).expanduser()
    suffix = path.suffix.lower()
    if suffix == ".npz":
        payload = _npz_bytes(data)
    elif suffix == ".csv":
        payload = _csv_text(data).encode("utf-8")
    else:
        raise ValueError(
            f"{path}: unknown data set format {path.suffix or '(no suffix)'!r}; "
            "save writes .npz or .csv"
        )
    atomic_write_bytes(path, payload)
    return path


# --------------------------------------------------------------------------- .npz
def _npz_bytes(data: Dataset) -> bytes:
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
    for key in _BOUNDS:
        arrays[key] = np.array(getattr(meta, key), dtype=np.float64)
    if data.step_seconds is not None:
        arrays["step_seconds"] = np.array(data.step_seconds, dtype=np.float64)
    if data.groups is not None:
        arrays["action_sequence_id"] = np.asarray(data.groups, dtype=np.int64)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]
    return buffer.getvalue()


def _unknown(path: Path, field: str, name: str, known: Sequence[str], what: str) -> DatasetError:
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return DatasetError(path, field, f"unknown {what} {name!r}{hint}; known: {', '.join(known)}")


def _npz_array(path: Path, npz: Any, key: str) -> NDArray:
    try:
        return np.asarray(npz[key])
    except ValueError as exc:  # an object array, refused by allow_pickle=False
        raise DatasetError(
            path,
            key,
            f"cannot be read without unpickling Python objects ({exc}); a data set "
            "holds numbers and unicode strings only",
        ) from None
    except Exception as exc:  # a damaged member of the archive
        raise DatasetError(path, key, f"cannot be read: {type(exc).__name__}: {exc}") from None


def _scalar(path: Path, key: str, value: NDArray, kinds: str, what: str) -> Any:
    if value.shape not in ((), (1,)) or value.dtype.kind not in kinds:
        raise DatasetError(
            path, key, f"expected {what} (a scalar), got dtype {value.dtype} shape {value.shape}"
        )
    return value.reshape(()).item()


def _numeric_2d(path: Path, key: str, value: NDArray) -> NDArray:
    if value.dtype.kind not in "fiu":
        raise DatasetError(
            path, key, f"expected real numbers (a float or integer dtype), got dtype {value.dtype}"
        )
    if value.ndim != 2 or value.shape[1] < 1:
        raise DatasetError(
            path, key, f"expected a 2-D array (rows, columns >= 1), got shape {value.shape}"
        )
    return value.astype(np.float64)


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


def _load_npz(path: Path) -> Dataset:
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise DatasetError(
            path, "file", f"not a readable .npz archive ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(npz, np.lib.npyio.NpzFile):
        npz_type = type(npz).__name__
        raise DatasetError(path, "file", f"holds a single array ({npz_type}), not an .npz archive")
    with npz:
        keys = list(npz.files)
        for key in keys:
            if key not in NPZ_ARRAYS:
                raise _unknown(path, key, key, NPZ_ARRAYS, "array")
        for key in _REQUIRED:
            if key not in keys:
                raise DatasetError(
                    path,
                    key,
                    f"missing array; a data set .npz holds {', '.join(_REQUIRED)}"
                    + (" (format_version = 1)" if key == "format_version" else ""),
                )
        values = {key: _npz_array(path, npz, key) for key in keys}
    version = _scalar(path, "format_version", values["format_version"], "iu", "an integer")
    if version != FORMAT_VERSION:
        raise DatasetError(
            path,
            "format_version",
            f"unknown format version {version}; this casml reads version {FORMAT_VERSION} "
            "(a newer casml wrote the file?)",
        )
    states = _numeric_2d(path, "states", values["states"])
    actions = _numeric_2d(path, "actions", values["actions"])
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
    if len(actions) != n_actions:
        raise DatasetError(
            path,
            "actions",
            f"{len(actions)} rows, but episode_lengths add up to {n_actions} actions",
        )
    if len(states) != n_states:
        raise DatasetError(
            path,
            "states",
            f"{len(states)} rows, but {len(lengths)} episodes of episode_lengths + 1 states "
            f"add up to {n_states}",
        )
    ds, da = states.shape[1], actions.shape[1]
    meta_kwargs: dict[str, Any] = {}
    for key, dim, space in zip(
        _NAMES, (ds, ds, da, da), ("state", "state", "action", "action"), strict=True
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
    for key, dim in zip(_BOUNDS, (ds, ds, da, da), strict=True):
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
    metadata = _metadata(path, ds, da, meta_kwargs)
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
    _check_bounds(path, states, state_starts, metadata)
    episodes = [
        Trajectory(states[s : s + n + 1], actions[a : a + n])
        for s, a, n in zip(
            state_starts.tolist(), action_starts.tolist(), lengths.tolist(), strict=True
        )
    ]
    return Dataset(episodes, metadata, groups=groups, step_seconds=step_seconds, name=str(path))


def _metadata(
    path: Path, ds: int, da: int, kwargs: Mapping[str, Any], line: int | None = None
) -> SpaceInfo:
    try:
        return SpaceInfo(state_dim=ds, action_dim=da, **kwargs)
    except ValueError as exc:
        field = str(exc).split(":", 1)[0].split()[0].removeprefix("SpaceInfo.")
        where = "" if line is None else " (the header's column names)"
        raise DatasetError(path, field or "metadata", f"{exc}{where}", line=line) from None


def _check_bounds(
    path: Path,
    states: NDArray,
    starts: NDArray,
    meta: SpaceInfo,
    *,
    episode: int | None = None,
    lines: Sequence[int] | None = None,
) -> None:
    """Refuse the first state outside the metadata's finite bounds.

    ``starts``: the first row of each episode (``.npz``); or one episode
    (``episode``, its id) whose rows were read from ``lines`` (CSV).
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


# --------------------------------------------------------------------------- CSV
def _header_cell(prefix: str, name: str, unit: str) -> str:
    if unit:
        return f"{prefix}.{name} [{unit}]"
    return f"{prefix}.{name} []" if name.endswith("]") else f"{prefix}.{name}"


def _number(value: float) -> str:
    return repr(float(value))


def _csv_text(data: Dataset) -> str:
    meta = data.metadata
    for key in ("state_units", "action_units"):
        for unit in getattr(meta, key):
            if any(c in unit for c in "[]\n\r"):
                raise ValueError(
                    f"{key}: the unit {unit!r} holds '[', ']' or a line break, which a CSV "
                    "header cannot carry; save to .npz instead"
                )
    buffer = io.StringIO()
    buffer.write(f"# format_version: {FORMAT_VERSION}\n")
    buffer.write(f"# action_is_displacement: {str(meta.action_is_displacement).lower()}\n")
    if data.step_seconds is not None:
        buffer.write(f"# step_seconds: {_number(data.step_seconds)}\n")
    for key in _BOUNDS:
        values = getattr(meta, key)
        if any(math.isfinite(v) for v in values):
            buffer.write(f"# {key}: {', '.join(_number(v) for v in values)}\n")
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["episode", "step"] + (["action_sequence_id"] if data.groups is not None else [])
    header += [
        _header_cell("state", n, u) for n, u in zip(meta.state_names, meta.state_units, strict=True)
    ]
    header += [
        _header_cell("action", n, u)
        for n, u in zip(meta.action_names, meta.action_units, strict=True)
    ]
    writer.writerow(header)
    empty = [""] * meta.action_dim
    for k, episode in enumerate(data.episodes):
        lead = [str(k)]
        group = [] if data.groups is None else [str(int(data.groups[k]))]
        for t, state in enumerate(episode.states):
            actions = [_number(a) for a in episode.actions[t]] if t < episode.n_steps else empty
            writer.writerow([*lead, str(t), *group, *(_number(s) for s in state), *actions])
    return buffer.getvalue()


def _parse_column(cell: str) -> tuple[str, str, str] | None:
    """``(role, name, unit)`` of a ``state.<name> [unit]`` / ``action.<name> [unit]`` cell."""
    for role in ("state", "action"):
        if cell.startswith(f"{role}."):
            rest = cell[len(role) + 1 :]
            unit = ""
            if rest.endswith("]") and " [" in rest:
                cut = rest.rindex(" [")
                rest, unit = rest[:cut], rest[cut + 2 : -1]
            return role, rest, unit
    return None


def _csv_meta_line(path: Path, line: int, text: str, meta: dict[str, Any]) -> None:
    body = text.lstrip("#").strip()
    if not body:
        return
    key, sep, value = body.partition(":")
    key, value = key.strip(), value.strip()
    if not sep:
        raise DatasetError(
            path, "metadata", f"expected '# key: value' before the header, got {text!r}", line=line
        )
    if key not in _CSV_KEYS:
        raise _unknown(path, "metadata", key, _CSV_KEYS, f"metadata key (line {line})")
    if key in meta:
        raise DatasetError(path, key, "given twice", line=line)
    if key == "format_version":
        if value != str(FORMAT_VERSION):
            raise DatasetError(
                path,
                key,
                f"unknown format version {value!r}; this casml reads version {FORMAT_VERSION} "
                "(a newer casml wrote the file?)",
                line=line,
            )
        meta[key] = FORMAT_VERSION
    elif key == "action_is_displacement":
        if value.lower() not in ("true", "false"):
            raise DatasetError(path, key, f"expected true or false, got {value!r}", line=line)
        meta[key] = value.lower() == "true"
    elif key == "step_seconds":
        try:
            seconds = float(value)
        except ValueError:
            raise DatasetError(path, key, f"{value!r} is not a number", line=line) from None
        if not math.isfinite(seconds) or seconds <= 0:
            raise DatasetError(path, key, f"must be finite and > 0, got {value!r}", line=line)
        meta[key] = seconds
    else:
        try:
            bounds = tuple(float(v) for v in value.split(","))
        except ValueError:
            raise DatasetError(
                path,
                key,
                f"expected comma-separated numbers (inf, -inf for none), got {value!r}",
                line=line,
            ) from None
        if any(math.isnan(b) for b in bounds):
            raise DatasetError(path, key, "holds NaN; use inf or -inf for no bound", line=line)
        meta[key] = (bounds, line)


def _load_csv(path: Path) -> Dataset:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DatasetError(path, "file", f"not UTF-8 text ({exc})") from None
    lines = text.splitlines(keepends=True)
    meta: dict[str, Any] = {}
    first = 0
    while first < len(lines) and (lines[first].startswith("#") or not lines[first].strip()):
        if lines[first].startswith("#"):
            _csv_meta_line(path, first + 1, lines[first].rstrip("\r\n"), meta)
        first += 1
    if first == len(lines):
        raise DatasetError(path, "header", f"no header and no data; {_CSV_LAYOUT}")
    reader = csv.reader(io.StringIO("".join(lines[first:])))
    header_line = first + 1
    try:
        header = [cell.strip() for cell in next(reader)]
    except csv.Error as exc:
        raise DatasetError(path, "header", f"not CSV ({exc})", line=header_line) from None
    lead: dict[str, int] = {}
    columns: dict[str, list[tuple[int, str, str]]] = {"state": [], "action": []}
    for i, cell in enumerate(header):
        if cell in ("episode", "step", "action_sequence_id"):
            if cell in lead:
                raise DatasetError(path, "header", f"column {cell!r} given twice", line=header_line)
            lead[cell] = i
            continue
        parsed = _parse_column(cell)
        if parsed is None:
            raise DatasetError(
                path,
                "header",
                f"column {i + 1} {cell!r} is none of episode, step, action_sequence_id, "
                f"state.<name>, action.<name>; {_CSV_LAYOUT}",
                line=header_line,
            )
        role, name, unit = parsed
        columns[role].append((i, name, unit))
    for required in ("episode", "step"):
        if required not in lead:
            raise DatasetError(
                path, "header", f"no column {required!r}; {_CSV_LAYOUT}", line=header_line
            )
    for role in ("state", "action"):
        if not columns[role]:
            raise DatasetError(
                path, "header", f"no {role} column ({role}.<name>); {_CSV_LAYOUT}", line=header_line
            )
    state_cols = [c[0] for c in columns["state"]]
    action_cols = [c[0] for c in columns["action"]]
    ds, da = len(state_cols), len(action_cols)
    kwargs: dict[str, Any] = {
        "state_names": tuple(c[1] for c in columns["state"]),
        "state_units": tuple(c[2] for c in columns["state"]),
        "action_names": tuple(c[1] for c in columns["action"]),
        "action_units": tuple(c[2] for c in columns["action"]),
    }
    if "action_is_displacement" in meta:
        kwargs["action_is_displacement"] = meta["action_is_displacement"]
    for key, dim in zip(_BOUNDS, (ds, ds, da, da), strict=True):
        if key in meta:
            bounds, line = meta[key]
            if len(bounds) != dim:
                raise DatasetError(path, key, f"{len(bounds)} numbers for {dim} columns", line=line)
            kwargs[key] = bounds
    metadata = _metadata(path, ds, da, kwargs, header_line)
    names = {i: cell for i, cell in enumerate(header)}

    def number(cell: str, line: int, col: int, integer: bool = False) -> float:
        text = cell.strip()
        try:
            value = float(text)
        except ValueError:
            what = "an integer" if integer else "a number"
            raise DatasetError(path, names[col], f"{cell!r} is not {what}", line=line) from None
        if integer and (not math.isfinite(value) or value != int(value)):
            raise DatasetError(path, names[col], f"{cell!r} is not an integer", line=line)
        if not math.isfinite(value):
            raise DatasetError(path, names[col], f"{cell!r}: values must be finite", line=line)
        return value

    episodes: list[Trajectory] = []
    groups: list[int] = []
    seen: set[int] = set()
    current: int | None = None
    rows: list[list[float]] = []
    acts: list[list[float]] = []
    start_line = 0
    ended = False  # the current episode's last row (no actions) was read
    group: int | None = None
    row_lines: list[int] = []

    def close(line: int) -> None:
        if not acts:
            raise DatasetError(
                path,
                "step",
                f"episode {current} has one state and no action; an episode needs at least "
                "one action",
                line=start_line,
            )
        if not ended:
            raise DatasetError(
                path,
                "action",
                f"the last row of episode {current} has actions; the last state of an episode "
                "has none (leave its action cells empty)",
                line=line,
            )
        states = np.array(rows, dtype=np.float64)
        _check_bounds(path, states, np.array([0]), metadata, episode=current, lines=row_lines)
        episodes.append(Trajectory(states, np.array(acts, dtype=np.float64)))
        groups.append(group if group is not None else 0)

    last_line = header_line
    width = len(header)
    try:
        for cells in reader:
            line = header_line + reader.line_num - 1
            if not cells or all(not c.strip() for c in cells):
                continue
            if len(cells) != width:
                raise DatasetError(
                    path,
                    "row",
                    f"{len(cells)} cells, the header has {width} columns; {_CSV_LAYOUT}",
                    line=line,
                )
            episode = int(number(cells[lead["episode"]], line, lead["episode"], integer=True))
            step = int(number(cells[lead["step"]], line, lead["step"], integer=True))
            gid = None
            if "action_sequence_id" in lead:
                col = lead["action_sequence_id"]
                gid = int(number(cells[col], line, col, integer=True))
            if episode != current:
                if current is not None:
                    close(last_line)
                if episode in seen:
                    raise DatasetError(
                        path,
                        "episode",
                        f"episode {episode} appears again after episode {current}; the rows "
                        "of an episode must be consecutive",
                        line=line,
                    )
                seen.add(episode)
                current, rows, acts, row_lines, start_line = episode, [], [], [], line
                ended, group = False, gid
                if step != 0:
                    raise DatasetError(
                        path, "step", f"episode {episode} starts at step {step}, not 0", line=line
                    )
            else:
                if ended:
                    raise DatasetError(
                        path,
                        "action",
                        f"episode {episode} goes on after a row without actions (line "
                        f"{last_line}); only its last state has no action",
                        line=last_line,
                    )
                if step != len(rows):
                    raise DatasetError(
                        path,
                        "step",
                        f"step {step} follows step {len(rows) - 1} in episode {episode}; steps "
                        "count 0, 1, 2, ...",
                        line=line,
                    )
                if gid != group:
                    raise DatasetError(
                        path,
                        "action_sequence_id",
                        f"{gid} in episode {episode}, whose first row has {group}; one episode "
                        "follows one action sequence",
                        line=line,
                    )
            rows.append([number(cells[c], line, c) for c in state_cols])
            row_lines.append(line)
            blank = [not cells[c].strip() for c in action_cols]
            if all(blank):
                ended = True
            elif any(blank):
                col = action_cols[blank.index(True)]
                raise DatasetError(
                    path,
                    names[col],
                    "empty, while other action cells of the row are not; leave every action "
                    "cell empty on the last row of an episode only",
                    line=line,
                )
            else:
                acts.append([number(cells[c], line, c) for c in action_cols])
            last_line = line
    except csv.Error as exc:
        raise DatasetError(
            path, "row", f"not CSV ({exc})", line=header_line + reader.line_num - 1
        ) from None
    if current is None:
        raise DatasetError(path, "row", "no data row after the header", line=header_line)
    close(last_line)
    return Dataset(
        episodes,
        metadata,
        groups=groups if "action_sequence_id" in lead else None,
        step_seconds=meta.get("step_seconds"),
        name=str(path),
    )
