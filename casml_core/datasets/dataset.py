"""A data set: recorded episodes, the spaces they live in, and how to split them.

A data set is a list of episodes (:class:`casml.Trajectory`: ``T_k + 1``
states, ``T_k`` actions, lengths may differ), the :class:`casml.SpaceInfo`
of its spaces, optionally the seconds per step and, for a data set that
holds several runs of one action sequence (the paper's setting), the
action sequence of each episode (``groups``, as scikit-learn calls the
labels of a grouped split).  Its file formats are
:mod:`casml.datasets.npz_format` and :mod:`casml.datasets.csv_format`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.errors import CasmlError
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory

__all__ = ["Dataset", "DatasetError"]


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
