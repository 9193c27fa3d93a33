"""Local Minari datasets read as :class:`casml.datasets.Dataset` (the ``minari`` package).

``casml.datasets.load("minari:<dataset_id>")`` reads the dataset
``<root>/<dataset_id>/data`` of a local Minari root: the ``minari_root``
argument, else the ``MINARI_DATASETS_PATH`` environment variable, else
Minari's default ``~/.minari/datasets``.  A dataset folder (the one holding
``data/``, or ``data/`` itself) is read by path.  Nothing is ever downloaded,
and the root is not created: a dataset that is not there is an error that
says where casml looked.

Observations become states and actions actions; both spaces must be flat
``gymnasium.spaces.Box`` spaces (shape ``(n,)``), whose bounds become the
metadata's.  Minari stores no dimension names or units, so states are
``s0, s1, ...`` and actions ``a0, ...``, without units, and actions are not
displacements.  Every episode is its own action sequence (no ``groups``).

Needs ``pip install 'casml[minari]'``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from casml.datasets.dataset import Dataset, DatasetError
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory

__all__ = ["MINARI_PREFIX", "data_folder", "load_minari", "minari_root"]

MINARI_PREFIX = "minari:"
"""The prefix of a Minari dataset id in :func:`casml.datasets.load` and configs."""

_METADATA = "metadata.json"

MAX_ID_LENGTH = 200
"""Longest dataset id accepted, characters (Minari's are a few dozen)."""

_ID_PART = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
"""One ``/``-separated part of an id: letters, digits, ``_ . -``; not ``.`` or ``..``."""


def _check_id(text: str, dataset_id: str) -> None:
    """Refuse an id that could leave the root, or that no file system could hold.

    Minari ids are ``[namespace/]name-v<N>`` (namespaces may nest); each
    ``/``-separated part must start with a letter, digit or ``_`` and hold
    only letters, digits and ``_ . -``, so ``..``, an absolute path, a
    backslash or a drive never reach the file system.
    """
    if len(dataset_id) > MAX_ID_LENGTH:
        raise DatasetError(
            text,
            "dataset_id",
            f"{len(dataset_id)} characters long; a Minari dataset id has at most {MAX_ID_LENGTH}",
        )
    bad = [part for part in dataset_id.split("/") if not _ID_PART.fullmatch(part)]
    if bad:
        raise DatasetError(
            text,
            "dataset_id",
            f"the part {bad[0]!r} is not a dataset name: a Minari id is "
            "[namespace/]name-v<N>, each part letters, digits, '_', '.' and '-' (not '..'), "
            "and always inside the root; give a folder by path instead of an id",
        )


def minari_root(root: str | os.PathLike[str] | None = None) -> Path:
    """The folder of local Minari datasets: ``root``, else ``MINARI_DATASETS_PATH``, else Minari's.

    Parameters
    ----------
    root : str or path-like, optional
        A folder the user gave.

    Returns
    -------
    pathlib.Path
        Not created when missing (unlike ``minari``'s own look-up).
    """
    if root is not None:
        return Path(root).expanduser()
    env = os.environ.get("MINARI_DATASETS_PATH")
    if env:
        return Path(env).expanduser()
    return Path("~/.minari/datasets").expanduser()


def _local_ids(root: Path, limit: int = 8) -> list[str]:
    """Up to ``limit`` dataset ids found under ``root`` (at most three levels deep)."""
    found: list[str] = []
    if not root.is_dir():
        return found
    for depth in ("*", "*/*", "*/*/*"):
        for data in sorted(root.glob(f"{depth}/data/{_METADATA}")):
            found.append(data.parent.parent.relative_to(root).as_posix())
            if len(found) >= limit:
                return found
    return found


def data_folder(source: str | os.PathLike[str], root: str | os.PathLike[str] | None = None) -> Path:
    """The ``data`` folder of a local Minari dataset (the one holding ``metadata.json``).

    Parameters
    ----------
    source : str or path-like
        ``"minari:<dataset_id>"`` (looked up in the root) or a dataset folder.
    root : str or path-like, optional
        The folder of local Minari datasets (:func:`minari_root`).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    DatasetError
        When there is no such local dataset; the message says where casml
        looked and lists local datasets there.
    """
    text = os.fspath(source)
    if isinstance(text, str) and text.startswith(MINARI_PREFIX):
        dataset_id = text[len(MINARI_PREFIX) :].strip().strip("/")
        if not dataset_id:
            raise DatasetError(text, "dataset_id", "empty; write minari:<dataset_id>")
        _check_id(text, dataset_id)
        base = minari_root(root)
        data = base / dataset_id / "data"
        if (data / _METADATA).is_file() and not data.resolve().is_relative_to(base.resolve()):
            raise DatasetError(
                text,
                "dataset_id",
                f"{data} leads outside the root {base} (through a link); an id is always "
                "read inside the root: give the folder by path to read it",
            )
        if not (data / _METADATA).is_file():
            local = _local_ids(base)
            listed = f" (local datasets there: {', '.join(local)})" if local else ""
            raise DatasetError(
                text,
                "dataset_id",
                f"no local Minari dataset {dataset_id!r} in {base}: looked for "
                f"{data / _METADATA}{listed}. casml reads local datasets only and never "
                "downloads one: download it yourself (minari download "
                f"{dataset_id}) or give the folder that holds it (minari_root, or the "
                "MINARI_DATASETS_PATH environment variable)",
            )
        return data
    path = Path(text).expanduser()
    for candidate in (path / "data", path):
        if (candidate / _METADATA).is_file():
            return candidate
    raise DatasetError(
        path,
        "folder",
        f"not a Minari dataset folder: neither {path / 'data' / _METADATA} nor "
        f"{path / _METADATA} exists",
    )


def _box(space: Any, what: str, source: str) -> tuple[int, Any, Any]:
    """``(dim, low, high)`` of a flat Box space, or a DatasetError naming the space."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise DatasetError(
            source,
            f"{what}_space",
            f"{space} is a {type(space).__name__} space; casml reads Box spaces only (states "
            "and actions are real vectors)",
        )
    if len(space.shape) > 1:
        raise DatasetError(
            source,
            f"{what}_space",
            f"{space} has shape {space.shape}; casml reads flat Box spaces (shape (n,))",
        )
    dim = int(np.prod(space.shape)) if space.shape else 1
    low = np.asarray(space.low, dtype=np.float64).reshape(dim)
    high = np.asarray(space.high, dtype=np.float64).reshape(dim)
    return dim, low, high


def load_minari(
    source: str | os.PathLike[str], *, root: str | os.PathLike[str] | None = None
) -> Dataset:
    """A local Minari dataset as a :class:`~casml.datasets.Dataset`.

    Parameters
    ----------
    source : str or path-like
        ``"minari:<dataset_id>"`` (looked up in the root) or a dataset folder.
    root : str or path-like, optional
        The folder of local Minari datasets (:func:`minari_root`).

    Returns
    -------
    Dataset
        Named ``minari:<dataset_id>``.

    Raises
    ------
    DatasetError
        For a dataset that is not local, spaces that are not flat Box
        spaces, an episode without a step, or non-finite values; naming the
        dataset, the field and the episode.
    ImportError
        When the ``minari`` package is not installed.
    """
    data = data_folder(source, root)
    try:
        import minari
    except ImportError as exc:
        raise ImportError(
            "reading Minari datasets needs the minari package: pip install 'casml[minari]'"
        ) from exc
    try:
        dataset = minari.MinariDataset(data)
    except Exception as exc:
        raise DatasetError(
            data, "dataset", f"Minari cannot read it: {type(exc).__name__}: {exc}"
        ) from None
    name = f"{MINARI_PREFIX}{dataset.spec.dataset_id}"
    ds, s_low, s_high = _box(dataset.observation_space, "observation", name)
    da, a_low, a_high = _box(dataset.action_space, "action", name)
    metadata = SpaceInfo(
        state_dim=ds,
        action_dim=da,
        state_low=tuple(s_low),
        state_high=tuple(s_high),
        action_low=tuple(a_low),
        action_high=tuple(a_high),
    )
    episodes = []
    for episode in dataset.iterate_episodes():
        states = np.asarray(episode.observations, dtype=np.float64).reshape(-1, ds)
        actions = np.asarray(episode.actions, dtype=np.float64).reshape(-1, da)
        where = f"episode {episode.id}"
        if len(actions) < 1:
            raise DatasetError(name, "actions", f"{where} has no step; an episode needs one")
        if len(states) != len(actions) + 1:
            raise DatasetError(
                name,
                "observations",
                f"{where} has {len(states)} observations for {len(actions)} actions; expected "
                "one more observation than actions",
            )
        for field, values in (("observations", states), ("actions", actions)):
            bad = np.argwhere(~np.isfinite(values))
            if bad.size:
                step, col = (int(i) for i in bad[0])
                raise DatasetError(
                    name,
                    field,
                    f"{where}, step {step}, column {col}: {values[step, col]}; values must be "
                    "finite",
                )
        episodes.append(Trajectory(states, actions))
    if not episodes:
        raise DatasetError(name, "episodes", f"the dataset at {data} holds no episode")
    return Dataset(episodes, metadata, name=name)
