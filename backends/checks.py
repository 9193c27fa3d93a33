"""Conformance checks for backends, like gymnasium's ``check_env``.

``check_backend(backend)`` raises ``AssertionError`` with a message saying
which rule a backend breaks; the test suite runs it on every registered
backend, and plugin authors can run it on theirs
(``casml.testing.check_backend``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import Backend

__all__ = ["check_backend"]


def _default_actions(action_dim: int, n_steps: int, scale: float) -> NDArray:
    eye = np.vstack([np.eye(action_dim), -np.eye(action_dim)])
    return scale * eye[np.arange(n_steps) % eye.shape[0]]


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

    Checked, in order: the protocol's attributes; ``reset`` returns a finite
    float array of shape ``(state_dim,)``, and so does ``step``; one seed
    gives one trajectory, bit for bit; ``reset(seed=None)`` continues without
    reseeding; NaN, inf, wrong-shape and wrong-rank actions raise
    ``ValueError`` and leave the simulation and its generator as they were
    (the trajectory after the refused action equals the one without it);
    ``close`` works and is idempotent.

    Parameters
    ----------
    backend : Backend
        The backend to check; it is reset several times, and closed at the
        end when ``close`` is True.
    actions : array-like of shape (n_steps, action_dim) or None
        Actions to step with, at least 2; default: 6 steps of ±1 mm along
        each axis in turn (right for the Nao arm's metre-valued actions).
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
        f"{type(backend).__name__} lacks state_dim, action_dim, reset, step or close"
    )
    for attr in ("state_dim", "action_dim"):
        value = getattr(backend, attr)
        assert isinstance(value, int) and value > 0, f"{attr} must be a positive int, got {value!r}"
    if actions is None:
        actions = _default_actions(backend.action_dim, 6, 1e-3)
    actions = np.asarray(actions, dtype=np.float64)
    assert actions.ndim == 2 and actions.shape[0] >= 2, "actions must be (n_steps >= 2, dim)"
    assert actions.shape[1] == backend.action_dim, "actions do not match action_dim"

    state = backend.reset(seed=seed)
    _check_state(state, backend, "reset(seed)")
    _check_state(backend.step(actions[0]), backend, "step(action)")

    first = _run(backend, seed, actions)
    second = _run(backend, seed, actions)
    assert np.array_equal(first, second), (
        f"two episodes with seed={seed} differ (max {np.abs(first - second).max():.3g}): "
        "every random draw must come from the generator reset(seed) creates"
    )
    _check_state(backend.reset(seed=None), backend, "reset(seed=None)")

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
