"""A recorded data set as a :class:`casml.TrajectorySource` (registered as source ``dataset``)."""

from __future__ import annotations

import os

import numpy as np

from casml.datasets.dataset import Dataset
from casml.datasets.loading import load
from casml.learner.protocols import SpaceInfo
from casml.learner.trajectory import Trajectory

__all__ = ["DatasetSource"]


class DatasetSource:
    """Episodes drawn from a recorded data set: a :class:`~casml.TrajectorySource`.

    ``sample(n, seed)`` draws ``n`` of the data set's episodes with
    ``numpy.random.default_rng(seed)``: without replacement (so ``n`` at
    most the data set's size) unless ``replace``, in the order drawn.  One
    seed, the same episodes; the episodes are the data set's own
    (read-only) trajectories, not copies.

    Parameters
    ----------
    data : Dataset, str or path-like
        A data set, or what :func:`casml.datasets.load` reads (a file, a
        Minari folder, ``minari:<id>``), read on first use.
    replace : bool, default=False
        Draw with replacement (a bootstrap resample).
    minari_root : str or path-like, optional
        The folder of local Minari datasets, for a ``minari:`` id.

    Attributes
    ----------
    metadata : SpaceInfo
        The data set's spaces (property).
    dataset : Dataset
        The data set (property; read on first use).

    Examples
    --------
    >>> import numpy as np, casml
    >>> from casml.datasets import Dataset, DatasetSource
    >>> runs = [casml.Trajectory(np.zeros((4, 2)), np.ones((3, 1))) for _ in range(5)]
    >>> with DatasetSource(Dataset(runs)) as source:
    ...     len(source.sample(3, seed=0)), source.metadata.state_dim
    (3, 2)
    """

    def __init__(
        self,
        data: Dataset | str | os.PathLike[str],
        *,
        replace: bool = False,
        minari_root: str | os.PathLike[str] | None = None,
    ) -> None:
        if not isinstance(data, Dataset | str | os.PathLike):
            raise ValueError(
                f"data must be a casml.datasets.Dataset or a path, got {type(data).__name__}"
            )
        self._data: Dataset | None = data if isinstance(data, Dataset) else None
        self._where = None if isinstance(data, Dataset) else data
        self._minari_root = minari_root
        self.replace = bool(replace)
        self._closed = False

    @property
    def dataset(self) -> Dataset:
        """The data set, read on first use."""
        if self._closed:
            raise RuntimeError("DatasetSource: the source is closed (close() was called)")
        if self._data is None:
            assert self._where is not None
            self._data = load(self._where, minari_root=self._minari_root)
        return self._data

    @property
    def metadata(self) -> SpaceInfo:
        """The data set's state and action spaces."""
        return self.dataset.metadata

    def sample(self, n: int, seed: int) -> list[Trajectory]:
        """Draw ``n`` episodes.

        Parameters
        ----------
        n : int
            Number of episodes, >= 0 (at most the data set's size without
            replacement).
        seed : int
            Seed of the draw, >= 0.

        Returns
        -------
        list of Trajectory
            In the order drawn.

        Raises
        ------
        ValueError
            For a negative ``n``, or more episodes than the data set holds
            without replacement.
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        data = self.dataset
        if n > len(data) and not self.replace:
            raise ValueError(
                f"{data.name}: cannot draw {n} episodes without replacement from its "
                f"{len(data)}; ask for fewer, or pass replace=True"
            )
        rng = np.random.default_rng(seed)
        if not n:
            return []
        picks = rng.choice(len(data), size=int(n), replace=self.replace)
        return [data.episodes[int(i)] for i in picks]

    def close(self) -> None:
        """Release the data set; calling it again does nothing."""
        self._closed = True
        self._data = None

    def __enter__(self) -> DatasetSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        where = self._data.name if self._data is not None else self._where
        return f"DatasetSource({where!r}, replace={self.replace})"
