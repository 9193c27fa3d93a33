"""The paper's four error metrics (§4), in state units (metres for the Nao arm).

Every metric compares one approximated trajectory with the trajectories the
simulator sampled under the same policy.  ``action``, ``delta`` and
``position`` compare against the per-step *mean* of the sampled trajectories;
``minmax`` against their per-step min/max box.

Notation: the approximated states are ``s_a,t`` for ``t = 0..T``, the mean
sampled states ``s_s,t``, the policy's actions ``a_t`` (``t = 0..T-1``), and
the effects ``Δs_t = s_{t+1} - s_t``.

The paper writes every average as ``1/(n-1) Σ_{t=0}^{n}`` over an ``n``-length
trajectory, which counts ``n + 1`` terms and uses an undefined ``Δs_0``.  Here
each is the plain mean over its terms: over the ``T`` steps for the
step-based metrics (``action``, ``delta``), over the ``T + 1`` states for the
state-based ones (``minmax``, ``position``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.trajectory import Trajectory, as_finite_array

__all__ = ["METRICS", "action", "delta", "evaluate", "minmax", "position"]

METRICS = ("action", "minmax", "delta", "position")


def _approximated(value: Trajectory | ArrayLike) -> NDArray:
    if isinstance(value, Trajectory):
        return value.states
    states = as_finite_array(value, "approximated", 2)
    if len(states) < 2:
        raise ValueError(
            "approximated must hold at least 2 states (one step), got shape "
            f"{states.shape}; expected (n_steps + 1, state_dim)"
        )
    return states


def _is_trajectories(value: object) -> TypeGuard[Sequence[Trajectory]]:
    """Whether ``value`` is a non-empty sequence of trajectories (not an array of states)."""
    return (
        isinstance(value, Sequence)
        and len(value) > 0
        and all(isinstance(v, Trajectory) for v in value)
    )


def _sampled(value: Sequence[Trajectory] | ArrayLike, like: NDArray) -> NDArray:
    if isinstance(value, Trajectory):
        value = [value]
    if _is_trajectories(value):
        lengths = {v.states.shape for v in value}
        if len(lengths) != 1:
            raise ValueError(f"sampled trajectories must all have one shape, got {sorted(lengths)}")
        array = np.stack([v.states for v in value])
    else:
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                "sampled must be a sequence of Trajectory or an array of shape "
                "(n_samples, n_steps + 1, state_dim) with trajectories of one length"
            ) from None
        if array.ndim == 2:
            array = array[None]
        array = as_finite_array(array, "sampled", 3)
    if array.shape[0] == 0:
        raise ValueError("sampled must hold at least one trajectory")
    if array.shape[1:] != like.shape:
        raise ValueError(
            "sampled trajectories must have the approximated trajectory's shape "
            f"{like.shape} (n_steps + 1, state_dim), got {array.shape[1:]}"
        )
    return array


def position(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> float:
    """Mean distance between the approximated and the mean sampled states.

    ``position = 1/(T+1) Σ_{t=0}^{T} ‖s_s,t − s_a,t‖₂``

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : sequence of Trajectory or array-like of shape (n_samples, n_steps + 1, state_dim)
        The simulator's trajectories under the same policy, in the same units.

    Returns
    -------
    float
        In state units.
    """
    approx = _approximated(approximated)
    mean = _sampled(sampled, approx).mean(axis=0)
    return float(np.linalg.norm(mean - approx, axis=1).mean())


def delta(approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike) -> float:
    """Mean distance between the approximated and the mean sampled effects of each action.

    ``delta = 1/T Σ_{t=1}^{T} ‖Δs_s,t − Δs_a,t‖₂``

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : sequence of Trajectory or array-like of shape (n_samples, n_steps + 1, state_dim)
        The simulator's trajectories under the same policy, in the same units.

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    approx = _approximated(approximated)
    mean = _sampled(sampled, approx).mean(axis=0)
    return float(np.linalg.norm(np.diff(mean, axis=0) - np.diff(approx, axis=0), axis=1).mean())


def action(
    approximated: Trajectory | ArrayLike,
    sampled: Sequence[Trajectory] | ArrayLike,
    actions: ArrayLike | None = None,
) -> float:
    """How differently the simulator and the model deviate from the intended actions.

    ``action = | 1/T Σ_t ‖a_t − Δs_s,t‖₂  −  1/T Σ_t ‖a_t − Δs_a,t‖₂ |``

    The paper typesets ``|X| − |Y|``; both terms are means of norms, so that
    is ``X − Y``, which can be negative.  As an error, casml reports its
    magnitude.  Meaningful when actions are commanded state changes (the Nao
    arm's Cartesian displacements).

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : sequence of Trajectory or array-like of shape (n_samples, n_steps + 1, state_dim)
        The simulator's trajectories under the same policy, in the same units.
    actions : array-like of shape (n_steps, state_dim), optional
        The intended actions; by default ``approximated.actions``.

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    approx = _approximated(approximated)
    if actions is None:
        if not isinstance(approximated, Trajectory):
            raise ValueError("actions is required when approximated is not a Trajectory")
        actions = approximated.actions
    acts = as_finite_array(actions, "actions", 2, approx.shape[1])
    if len(acts) != len(approx) - 1:
        raise ValueError(f"actions must have n_steps = {len(approx) - 1} rows, got {len(acts)}")
    mean = _sampled(sampled, approx).mean(axis=0)
    dev_s = np.linalg.norm(acts - np.diff(mean, axis=0), axis=1).mean()
    dev_a = np.linalg.norm(acts - np.diff(approx, axis=0), axis=1).mean()
    return float(abs(dev_s - dev_a))


def minmax(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> float:
    """Mean distance of the approximated states outside the sampled per-step box.

    With ``lo_t``/``hi_t`` the per-axis minimum/maximum of the sampled states
    at step ``t``::

        e_t = 0                                   if lo_t <= s_a,t <= hi_t (every axis)
        e_t = min(‖lo_t − s_a,t‖₂, ‖hi_t − s_a,t‖₂)   otherwise
        minmax = 1/(T+1) Σ_{t=0}^{T} e_t

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : sequence of Trajectory or array-like of shape (n_samples, n_steps + 1, state_dim)
        The simulator's trajectories under the same policy, in the same units.

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    approx = _approximated(approximated)
    samples = _sampled(sampled, approx)
    lo, hi = samples.min(axis=0), samples.max(axis=0)
    inside = ((lo <= approx) & (approx <= hi)).all(axis=1)
    err = np.minimum(np.linalg.norm(lo - approx, axis=1), np.linalg.norm(hi - approx, axis=1))
    return float(np.where(inside, 0.0, err).mean())


def evaluate(
    approximated: Trajectory | ArrayLike,
    sampled: Sequence[Trajectory] | ArrayLike,
    actions: ArrayLike | None = None,
) -> dict[str, float]:
    """Compute all four metrics of one approximated trajectory at once.

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : sequence of Trajectory or array-like of shape (n_samples, n_steps + 1, state_dim)
        The simulator's trajectories under the same policy, in the same units.
    actions : array-like of shape (n_steps, state_dim), optional
        The intended actions, for :func:`action`; by default
        ``approximated.actions``.

    Returns
    -------
    dict of str to float
        ``{"action": ..., "minmax": ..., "delta": ..., "position": ...}`` in
        the order of :data:`METRICS`, state units.

    See Also
    --------
    action, minmax, delta, position : The metrics, one at a time.
    """
    return {
        "action": action(approximated, sampled, actions),
        "minmax": minmax(approximated, sampled),
        "delta": delta(approximated, sampled),
        "position": position(approximated, sampled),
    }
