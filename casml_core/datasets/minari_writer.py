"""casml episodes written as a local Minari dataset that ``minari.load_dataset`` opens.

:func:`save_minari` turns each :class:`casml.Trajectory` (sampled from a
simulator, recorded, or sampled from a learned model) into one Minari
episode: the ``T + 1`` states are its observations, the ``T`` actions its
actions.  casml has no reward, so every reward is 0; no episode terminates
and each is truncated at its last step (it ended by length).  The
observation and action spaces are ``gymnasium.spaces.Box`` spaces of
float64 with the metadata's bounds.

The dataset is built in a temporary root beside the target and moved into
``<root>/<dataset_id>`` when complete, so a reader never sees half of one.
Needs ``pip install 'casml[minari]'``.
"""

from __future__ import annotations

import os
import secrets
import shutil
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from casml.datasets.dataset import Dataset
from casml.datasets.minari import MINARI_PREFIX
from casml.datasets.minari import minari_root as local_root
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory
from casml.utils.files import TMP_MARKER

__all__ = ["save_minari"]

_ENV = "MINARI_DATASETS_PATH"


@contextmanager
def _datasets_path(root: Path) -> Iterator[None]:
    """Point Minari's writer at ``root`` (it reads only the environment variable)."""
    saved = os.environ.get(_ENV)
    os.environ[_ENV] = str(root)
    try:
        yield
    finally:
        if saved is None:
            del os.environ[_ENV]
        else:
            os.environ[_ENV] = saved


def save_minari(
    dataset_id: str,
    episodes: Dataset | Sequence[Trajectory],
    metadata: SpaceInfo | None = None,
    *,
    minari_root: str | os.PathLike[str] | None = None,
    algorithm_name: str = "casml",
    author: str = "casml",
    description: str | None = None,
    env: str | None = None,
    groups: ArrayLike | None = None,
) -> Path:
    """Write episodes as a local Minari dataset.

    Parameters
    ----------
    dataset_id : str
        The Minari id, ``(namespace/)(env_name/)dataset_name-v(version)``,
        with or without the ``minari:`` prefix.
    episodes : Dataset or sequence of Trajectory
        The episodes; a :class:`Dataset` brings its metadata.
    metadata : SpaceInfo, optional
        The spaces; its bounds become the Box spaces' bounds.  Minari keeps
        no names or units.
    minari_root : str or path-like, optional
        The folder of local Minari datasets; default the
        ``MINARI_DATASETS_PATH`` environment variable, else
        ``~/.minari/datasets``.
    algorithm_name : str, default="casml"
        Minari's ``algorithm_name``.
    author : str, default="casml"
        Minari's ``author``.
    description : str, optional
        Minari's ``description``.
    env : str, optional
        The Gymnasium id of the environment the episodes come from
        (Minari's ``env`` and ``eval_env``, made to read its spec); None:
        no environment, as for a robot of one's own.
    groups : array-like of int, optional
        Accepted for symmetry with the other writers and checked (one id
        per episode); Minari has no place for them, so they are not kept.

    Returns
    -------
    pathlib.Path
        The dataset folder, ``<root>/<dataset_id>``; the data is in its
        ``data/``, which :func:`casml.datasets.load` and
        ``minari.load_dataset(dataset_id)`` (with the same root) read.

    Raises
    ------
    ValueError
        For an empty id, a dataset that already exists, or episodes that do
        not fit the metadata.
    ImportError
        When the ``minari`` package is not installed.
    """
    data = (
        Dataset(episodes.episodes, metadata or episodes.metadata)
        if isinstance(episodes, Dataset)
        else Dataset(episodes, metadata, groups=groups)
    )
    name = dataset_id[len(MINARI_PREFIX) :] if dataset_id.startswith(MINARI_PREFIX) else dataset_id
    name = name.strip().strip("/")
    if not name:
        raise ValueError(f"an empty Minari dataset id: {dataset_id!r}")
    try:
        import minari
        from gymnasium import spaces
        from minari.data_collector import EpisodeBuffer
    except ImportError as exc:
        raise ImportError(
            "writing Minari datasets needs the minari package: pip install 'casml[minari]'"
        ) from exc
    root = local_root(minari_root).absolute()  # Minari mangles relative paths
    target = root / name
    if target.exists():
        raise ValueError(f"{target}: a Minari dataset {name!r} already exists in {root}")
    meta = data.metadata
    observation_space = spaces.Box(
        np.asarray(meta.state_low), np.asarray(meta.state_high), (meta.state_dim,), np.float64
    )
    action_space = spaces.Box(
        np.asarray(meta.action_low), np.asarray(meta.action_high), (meta.action_dim,), np.float64
    )
    buffers = [
        EpisodeBuffer(
            id=k,
            observations=list(e.states),
            actions=list(e.actions),
            rewards=[0.0] * e.n_steps,
            terminations=[False] * e.n_steps,
            truncations=[False] * (e.n_steps - 1) + [True],
        )
        for k, e in enumerate(data.episodes)
    ]
    root.mkdir(parents=True, exist_ok=True)
    staging = root / f"{TMP_MARKER}{secrets.token_hex(4)}"
    staging.mkdir()
    try:
        with _datasets_path(staging), warnings.catch_warnings():
            if env is None:  # Minari warns that there is no environment: there is none
                warnings.filterwarnings("ignore", message=".*(eval_env|env_spec)`? is")
            minari.create_dataset_from_buffers(
                name,
                buffers,
                env=env,
                eval_env=env,
                algorithm_name=algorithm_name,
                author=author,
                author_email="-",
                code_permalink="-",
                action_space=action_space,
                observation_space=observation_space,
                description=description or f"{len(buffers)} episodes written by casml",
            )
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / name, target)
        for built in sorted(staging.rglob("namespace_metadata.json")):
            placed = root / built.relative_to(staging)
            if not placed.exists():
                os.replace(built, placed)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target
