"""One episode of experience: states visited and the actions taken."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MAX_DIMENSION", "MAX_MAGNITUDE", "Trajectory", "as_finite_array", "real_dtype_problem"]

MAX_MAGNITUDE = 1e150
"""Largest magnitude of a state or action coordinate casml accepts.

Squared distances, norms and variances of coordinates beyond about 1e154
overflow float64 (an ``IndexError`` in ranking, scikit-learn's ``reg_covar``
error, an infinite metric); below 1e150 a sum of squares of thousands of
coordinates stays finite.
"""

MAX_DIMENSION = 10_000
"""Largest state or action dimension casml reads from a file.

A model's scorer keeps ``state_dim × state_dim`` covariances per HMM state
(10,000 dimensions: 0.8 GB each), so a data set, a CSV file or a model
header with more columns is refused before anything is allocated.
"""

_DTYPE_KINDS = {
    "b": "booleans",
    "c": "complex numbers",
    "O": "Python objects",
    "U": "text",
    "S": "bytes",
    "V": "structured records",
    "M": "dates",
    "m": "time spans",
}


def real_dtype_problem(dtype: np.dtype, name: str) -> str | None:
    """Why an array of ``dtype`` cannot hold ``name``'s numbers, or None if it can.

    Only real numbers (floats, signed and unsigned integers) are states and
    actions: booleans and numeric strings convert to floats silently, and
    mean a mistake, as in :func:`casml.policies.load_actions`.

    Parameters
    ----------
    dtype : numpy.dtype
        The dtype of the input as given.
    name : str
        The argument's name, for the message.

    Returns
    -------
    str or None
        The message, naming ``name`` and the dtype, or None for a real dtype.
    """
    if dtype.kind in "fiu":
        return None
    what = _DTYPE_KINDS.get(dtype.kind, "no numbers")
    hint = "; convert with float() or numpy.asarray(..., dtype=float)" if dtype.kind in "US" else ""
    return f"{name} must be a numeric array of real numbers, got {what} (dtype {dtype}){hint}"


def as_finite_array(value: ArrayLike, name: str, ndim: int, dim: int | None = None) -> NDArray:
    """Convert ``value`` to a finite float64 array of a given rank, or raise.

    Parameters
    ----------
    value : array-like
        The input.
    name : str
        The argument's name, used in the error message.
    ndim : int
        Required number of dimensions.
    dim : int or None
        Required size of the last axis, if fixed.

    Returns
    -------
    ndarray of float64
        A C-contiguous copy-or-view of ``value``.

    Raises
    ------
    ValueError
        Naming ``name`` and the expected form, for a wrong rank (a scalar is
        not a 1-D array), a wrong or zero last dimension, a non-numeric or
        complex value, booleans or strings, a NaN/inf entry, or a magnitude
        above :data:`MAX_MAGNITUDE`.
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if raw.dtype.kind == "c":
        raise ValueError(f"{name} must be real, got complex values (dtype {raw.dtype})")
    problem = real_dtype_problem(raw.dtype, name)
    if problem is not None:
        raise ValueError(problem)
    array = np.ascontiguousarray(raw, dtype=np.float64)
    if raw.ndim != ndim:  # checked before ascontiguousarray's promotion of a scalar to 1-D
        form = {1: "(dim,)", 2: "(n, dim)", 3: "(m, n, dim)"}.get(ndim, f"{ndim}-D")
        raise ValueError(f"{name} must be a {ndim}-D array of shape {form}, got shape {raw.shape}")
    if dim is not None and array.shape[-1] != dim:
        raise ValueError(f"{name} must have last dimension {dim}, got shape {array.shape}")
    if array.shape[-1] == 0:
        raise ValueError(f"{name} must have a last dimension >= 1, got shape {array.shape}")
    if not (np.abs(array) <= MAX_MAGNITUDE).all():  # a NaN fails the comparison too
        if not np.isfinite(array).all():
            raise ValueError(f"{name} must be finite; it contains NaN or inf")
        raise ValueError(
            f"{name} has a coordinate of magnitude {np.abs(array).max():.3g}; casml accepts "
            f"at most {MAX_MAGNITUDE:g} (squared distances would overflow): rescale the data"
        )
    return array


@dataclass(frozen=True, eq=False)
class Trajectory:
    """An episode: ``n_steps + 1`` states and the ``n_steps`` actions between them.

    ``actions[t]`` is taken in ``states[t]`` and leads to ``states[t + 1]``.
    Shapes and finiteness are checked on construction; the arrays are stored
    as read-only float64 copies.

    Parameters
    ----------
    states : array-like of shape (n_steps + 1, state_dim)
        States visited, in the backend's units (metres for the Nao arm).
    actions : array-like of shape (n_steps, action_dim)
        Actions taken (metres of commanded displacement for the Nao arm).

    Attributes
    ----------
    n_steps : int
        Number of actions (transitions), at least 1.
    """

    states: NDArray
    actions: NDArray

    def __post_init__(self) -> None:
        states = as_finite_array(self.states, "states", 2).copy()
        actions = as_finite_array(self.actions, "actions", 2).copy()
        if actions.shape[0] < 1:
            raise ValueError(
                "actions must hold at least one step: an empty trajectory has no transition"
            )
        if states.shape[0] != actions.shape[0] + 1:
            raise ValueError(
                "states must have exactly one row more than actions (n_steps + 1, state_dim) "
                f"against (n_steps, action_dim); got states {states.shape} and "
                f"actions {actions.shape}"
            )
        states.setflags(write=False)
        actions.setflags(write=False)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)

    @property
    def n_steps(self) -> int:
        """Number of transitions in the episode."""
        return int(self.actions.shape[0])

    @property
    def state_dim(self) -> int:
        """Dimension of a state vector."""
        return int(self.states.shape[1])

    @property
    def action_dim(self) -> int:
        """Dimension of an action vector."""
        return int(self.actions.shape[1])

    @property
    def deltas(self) -> NDArray:
        """State changes ``states[t + 1] - states[t]``, shape (n_steps, state_dim)."""
        return np.diff(self.states, axis=0)

    def __len__(self) -> int:
        return self.n_steps

    def __repr__(self) -> str:
        return (
            f"Trajectory(n_steps={self.n_steps}, state_dim={self.state_dim}, "
            f"action_dim={self.action_dim})"
        )
