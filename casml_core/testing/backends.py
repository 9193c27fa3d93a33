"""Conformance checks for backends, like gymnasium's ``check_env``.

``check_backend(backend)`` raises ``AssertionError`` with a message saying
which rule a backend breaks; the test suite runs it on every registered
backend, and plugin authors can run it on theirs
(``casml.testing.check_backend``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.backends.base import Backend
from casml.testing.metadata import check_metadata, check_states_in_bounds

__all__ = ["check_backend"]

_UNBOUNDED_STEP = 1e-3
"""Default action component on an axis without finite bounds (1 mm for metre-valued actions)."""


def _default_actions(metadata: Any, n_steps: int) -> NDArray:
    """Steps along each action axis in turn, both ways, inside the declared bounds.

    On a bounded axis: its centre ± a quarter of its half-width (±1 mm for
    the Nao arm's ±4 mm); on an unbounded one, ±1e-3 around 0 (or around its
    one finite bound, inwards).
    """
    dim = metadata.action_dim
    centre, step = np.zeros(dim), np.full(dim, _UNBOUNDED_STEP)
    for i, (lo, hi) in enumerate(zip(metadata.action_low, metadata.action_high, strict=True)):
        if math.isfinite(lo) and math.isfinite(hi):
            centre[i], step[i] = (lo + hi) / 2, 0.25 * (hi - lo) / 2
        elif math.isfinite(lo):
            centre[i] = lo + 2 * _UNBOUNDED_STEP
        elif math.isfinite(hi):
            centre[i] = hi - 2 * _UNBOUNDED_STEP
    eye = np.vstack([np.eye(dim), -np.eye(dim)])
    return centre + step * eye[np.arange(n_steps) % eye.shape[0]]


def _run(backend: Backend, seed: int, actions: NDArray, bad: object = None) -> NDArray:
    states = [np.array(backend.reset(seed=seed), copy=True)]
    for t, action in enumerate(actions):
        if bad is not None and t == 1:
            try:
                backend.step(bad)  # type: ignore[arg-type]
            except ValueError:
                pass
            else:
                raise AssertionError(f"step({bad!r}) did not raise ValueError")
        states.append(np.array(backend.step(action), copy=True))
    return np.asarray(states)


def _check_state(state: object, backend: Backend, where: str) -> None:
    assert isinstance(state, np.ndarray), f"{where} returned {type(state).__name__}, not ndarray"
    assert state.shape == (backend.state_dim,), (
        f"{where} returned shape {state.shape}, expected ({backend.state_dim},)"
    )
    assert np.issubdtype(state.dtype, np.floating), f"{where} returned dtype {state.dtype}"
    assert np.isfinite(state).all(), f"{where} returned a non-finite state {state}"


def check_backend(
    backend: Backend,
    *,
    actions: ArrayLike | None = None,
    seed: int = 0,
    close: bool = True,
) -> None:
    """Check that a backend follows the :class:`~casml.backends.Backend` rules.

    Checked, in order: the protocol's attributes; the metadata is coherent
    (:func:`casml.testing.check_metadata`: one name, unit and bound
    per dimension, dimensions equal to ``state_dim`` and ``action_dim``,
    ``low <= high``, displacement actions only with ``action_dim ==
    state_dim``); ``reset`` returns a finite float array of shape
    ``(state_dim,)``, and so does ``step``; every state lies within the
    finite state bounds; one seed gives one trajectory, bit for bit;
    ``reset(seed=None)`` continues without reseeding; NaN, inf, wrong-shape
    and wrong-rank actions raise ``ValueError`` and leave the simulation and
    its generator as they were (the trajectory after the refused action
    equals the one without it); ``close`` works and is idempotent.

    Parameters
    ----------
    backend : Backend
        The backend to check; it is reset several times, and closed at the
        end when ``close`` is True.
    actions : array-like of shape (n_steps, action_dim) or None
        Actions to step with, at least 2; default: 6 steps along each action
        axis in turn, both ways, a quarter of the way from the centre of its
        declared bounds to their edge (±1 mm for the Nao arm's ±4 mm), or
        ±1e-3 on an axis without finite bounds.
    seed : int
        Seed of the repeated episodes.
    close : bool
        Whether to check ``close`` (twice) at the end.

    Raises
    ------
    AssertionError
        Naming the first rule broken.
    """
    assert isinstance(backend, Backend), (
        f"{type(backend).__name__} lacks state_dim, action_dim, metadata, reset, step or close"
    )
    for attr in ("state_dim", "action_dim"):
        value = getattr(backend, attr)
        assert isinstance(value, int) and value > 0, f"{attr} must be a positive int, got {value!r}"
    metadata = backend.metadata
    try:
        check_metadata(metadata, state_dim=backend.state_dim, action_dim=backend.action_dim)
    except AssertionError as exc:
        raise AssertionError(f"{type(backend).__name__}.{exc}") from None
    if actions is None:
        actions = _default_actions(metadata, 6)
    actions = np.asarray(actions, dtype=np.float64)
    assert actions.ndim == 2 and actions.shape[0] >= 2, (
        f"actions must be (n_steps >= 2, action_dim={backend.action_dim}), got {actions.shape}"
    )
    assert actions.shape[1] == backend.action_dim, (
        f"actions have {actions.shape[1]} columns, the backend's action_dim is {backend.action_dim}"
    )

    state = backend.reset(seed=seed)
    _check_state(state, backend, "reset(seed)")
    check_states_in_bounds(state, metadata, f"reset(seed={seed})")
    _check_state(backend.step(actions[0]), backend, "step(action)")

    first = _run(backend, seed, actions)
    check_states_in_bounds(first, metadata, "the episode")
    second = _run(backend, seed, actions)
    assert np.array_equal(first, second), (
        f"two episodes with seed={seed} differ (max {np.abs(first - second).max():.3g}): "
        "every random draw must come from the generator reset(seed) creates"
    )
    state = backend.reset(seed=None)
    _check_state(state, backend, "reset(seed=None)")
    check_states_in_bounds(state, metadata, "reset(seed=None)")

    dim = backend.action_dim
    bad_actions = {
        "NaN": np.full(dim, np.nan),
        "inf": np.full(dim, np.inf),
        "too long": np.zeros(dim + 1),
        "2-D": np.zeros((1, dim)),
        "scalar": np.float64(0.0),
        "text": ["a"] * dim,
    }
    for label, bad in bad_actions.items():
        try:
            with_bad = _run(backend, seed, actions, bad=bad)
        except AssertionError as exc:
            raise AssertionError(f"{label} action: {exc}") from None
        assert np.array_equal(with_bad, first), (
            f"a refused {label} action changed the simulation: the states after it differ "
            "from those of the same episode without it"
        )

    if close:
        backend.close()
        backend.close()
