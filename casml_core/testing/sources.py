"""The conformance suite of trajectory sources: :func:`check_source`."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from casml.learner.protocols import TrajectorySource
from casml.learner.trajectory import Trajectory

if TYPE_CHECKING:
    from casml.testing.base import Check

from casml.testing.metadata import check_metadata, check_states_in_bounds
from casml.testing.models import _check_instance

__all__ = ["check_source"]


def check_source(source: Any, *, n: int = 3, seed: int = 0) -> Iterator[Check]:
    """The conformance checks of a :class:`~casml.TrajectorySource`.

    The rules: it is a ``TrajectorySource`` with coherent metadata
    (:func:`check_metadata`); ``sample(n, seed)`` returns a list of ``n``
    trajectories of the metadata's dimensions, with states within its
    finite bounds; the same seed gives the same episodes bit for bit, and
    ``sample(0, seed)`` none; ``close()`` is idempotent.

    Parameters
    ----------
    source : TrajectorySource or callable
        A source (the checks share it, and the last closes it: run them in
        order), or a callable with no argument that builds a fresh one for
        each check (each check closes its own).
    n : int, default=3
        Episodes per sample.
    seed : int, default=0
        Root seed of the samples.

    Yields
    ------
    Check
        One per rule.
    """
    factory = isinstance(source, type) or (callable(source) and not hasattr(source, "sample"))
    subject = "source" if factory else type(source).__name__
    for func in (_check_source_protocol, _check_source_sample, _check_source_seeded):
        yield _check_instance(func, subject, source, factory, n, seed)
    yield _check_instance(_check_source_close, subject, source, factory, n, seed)


def _with_source(source: Any, factory: bool, run: Callable[[Any], None]) -> None:
    if not factory:
        run(source)
        return
    built = source()
    try:
        run(built)
    finally:
        built.close()


def _check_source_protocol(source: Any, factory: bool, n: int, seed: int) -> None:
    def run(src: Any) -> None:
        assert isinstance(src, TrajectorySource), (
            f"{type(src).__name__} lacks metadata, sample or close"
        )
        check_metadata(src.metadata)

    _with_source(source, factory, run)


def _check_source_sample(source: Any, factory: bool, n: int, seed: int) -> None:
    def run(src: Any) -> None:
        meta = src.metadata
        episodes = src.sample(n, seed)
        name = type(src).__name__
        assert isinstance(episodes, list) and len(episodes) == n, (
            f"{name}.sample({n}, {seed}) returned {type(episodes).__name__} of "
            f"{len(episodes)} items, not a list of {n}"
        )
        for i, episode in enumerate(episodes):
            assert isinstance(episode, Trajectory), (
                f"{name}.sample: episode {i} is a {type(episode).__name__}, not a Trajectory"
            )
            dims = (episode.state_dim, episode.action_dim)
            assert dims == (meta.state_dim, meta.action_dim), (
                f"{name}.sample: episode {i} has (state_dim, action_dim) {dims}, the metadata "
                f"{(meta.state_dim, meta.action_dim)}"
            )
            check_states_in_bounds(episode.states, meta, f"{name}.sample episode {i}")
        none = src.sample(0, seed)
        assert none == [], f"{name}.sample(0, {seed}) returned {none!r}, not []"

    _with_source(source, factory, run)


def _check_source_seeded(source: Any, factory: bool, n: int, seed: int) -> None:
    def run(src: Any) -> None:
        first, second = src.sample(n, seed), src.sample(n, seed)
        for i, (a, b) in enumerate(zip(first, second, strict=True)):
            assert np.array_equal(a.states, b.states) and np.array_equal(a.actions, b.actions), (
                f"{type(src).__name__}.sample({n}, {seed}) twice: episode {i} differs"
            )

    _with_source(source, factory, run)


def _check_source_close(source: Any, factory: bool, n: int, seed: int) -> None:
    src = source() if factory else source
    src.close()
    src.close()
