"""Reading and writing data sets by where they are: ``.npz``, CSV, a Minari or LeRobot dataset.

:func:`load` dispatches on the file suffix (:mod:`casml.datasets.npz_format`,
:mod:`casml.datasets.csv_format`), the ``minari:`` prefix or a Minari folder
(:mod:`casml.datasets.minari`), the ``lerobot:`` prefix or a folder holding
``meta/info.json`` (:mod:`casml.datasets.lerobot`); :func:`save` writes
either file layout, a LeRobot dataset or a local Minari dataset
(:mod:`casml.datasets.minari_writer`), atomically.  Both file layouts are
data and never code (``allow_pickle=False``); ``docs/datasets.md``
describes them exactly.  Every file casml cannot read is refused with a
:class:`~casml.datasets.dataset.DatasetError` that names the file, the
field (array or column) and the row or line.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from numpy.typing import ArrayLike

from casml.datasets.csv_format import csv_text, load_csv
from casml.datasets.dataset import Dataset, DatasetError
from casml.datasets.npz_format import load_npz, npz_bytes
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory
from casml.utils.files import atomic_write_bytes

__all__ = ["load", "save"]


# --------------------------------------------------------------------------- load and save
def load(
    source: str | os.PathLike[str], *, minari_root: str | os.PathLike[str] | None = None
) -> Dataset:
    """Read a data set: an ``.npz`` or CSV file, a local Minari dataset.

    Parameters
    ----------
    source : str or path-like
        A ``.npz`` or ``.csv`` file (the layouts of ``docs/datasets.md``);
        ``"minari:<dataset_id>"``, a dataset of the local Minari root; the
        folder of a Minari dataset (the one holding ``data/``); or a local
        LeRobot dataset, ``"lerobot:<folder>[?state=...&action=...]"`` or
        its folder (the one holding ``meta/info.json``;
        :func:`casml.datasets.lerobot.load_lerobot`).  Nothing is downloaded.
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
    from casml.datasets.lerobot import LEROBOT_PREFIX, is_lerobot_folder, load_lerobot

    if text.startswith(LEROBOT_PREFIX) or is_lerobot_folder(text):
        return load_lerobot(text)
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
    return load_npz(path) if suffix == ".npz" else load_csv(path)


def save(
    path: str | os.PathLike[str],
    episodes: Dataset | Sequence[Trajectory],
    metadata: SpaceInfo | None = None,
    *,
    groups: ArrayLike | None = None,
    step_seconds: float | None = None,
    **options: Any,
) -> Path:
    """Write episodes to an ``.npz`` or CSV file, a LeRobot or a Minari dataset, atomically.

    Parameters
    ----------
    path : str or path-like
        The file; its suffix (``.npz`` or ``.csv``) chooses the layout.
        ``"lerobot:<folder>"`` writes a LeRobot dataset
        (:func:`casml.datasets.lerobot.save_lerobot`), ``"minari:<dataset_id>"``
        a local Minari dataset (:func:`casml.datasets.minari_writer.save_minari`).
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
    **options
        Keywords of the LeRobot or Minari writer (``fps``,
        ``codebase_version``, ``minari_root``, ...); none for a file.

    Returns
    -------
    pathlib.Path
        The file (or dataset folder) written.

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
    text = os.fspath(path)
    if text.startswith(("lerobot:", "minari:")):
        from casml.datasets.lerobot import save_lerobot
        from casml.datasets.minari_writer import save_minari

        return (save_lerobot if text.startswith("lerobot:") else save_minari)(text, data, **options)
    if options:
        raise TypeError(f"save() got options {sorted(options)} that a file does not take")
    path = Path(path).expanduser()
    suffix = path.suffix.lower()
    if suffix == ".npz":
        payload = npz_bytes(data)
    elif suffix == ".csv":
        payload = csv_text(data).encode("utf-8")
    else:
        raise ValueError(
            f"{path}: unknown data set format {path.suffix or '(no suffix)'!r}; "
            "save writes .npz or .csv"
        )
    atomic_write_bytes(path, payload)
    return path
