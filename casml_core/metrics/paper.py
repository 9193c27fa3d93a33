"""The paper's four trajectory metrics (§4): action, minmax, delta and position.

Each compares an approximated trajectory with the sampled (real) ones of
the same action sequence, in the state's units (metres for the Nao arm);
``action`` only where actions are commanded state displacements.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeGuard

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import Trajectory, as_finite_array

__all__ = [
    "METRICS",
    "STATE_METRICS",
    "action",
    "delta",
    "evaluate",
    "metric_names",
    "minmax",
    "position",
]

METRICS = ("action", "minmax", "delta", "position")
"""The paper's four metrics, in :func:`evaluate`'s order."""


STATE_METRICS = ("minmax", "delta", "position")
"""The metrics of any state space; ``action`` needs displacement actions."""


def metric_names(action_is_displacement: bool) -> tuple[str, ...]:
    """The keys :func:`evaluate` returns.

    Parameters
    ----------
    action_is_displacement : bool
        Whether actions are commanded state displacements.

    Returns
    -------
    tuple of str
        :data:`METRICS` if so, else :data:`STATE_METRICS`.
    """
    return METRICS if action_is_displacement else STATE_METRICS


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


_SAMPLED_FORM = (
    "sampled must be a Trajectory, a sequence of Trajectory or of state arrays of shape "
    "(n_steps_i + 1, state_dim) (lengths may differ), or an array of shape "
    "(n_samples, n_steps + 1, state_dim)"
)


@dataclass(frozen=True, eq=False)
class _Reference:
    """The sampled trajectories, cut to the states the approximated one shares with them.

    ``samples`` has shape (n_samples, T + 1, state_dim); with ``counts`` None
    every sample has all T + 1 states, else shorter ones are NaN-padded and
    ``counts[t]`` is the number of samples that reach state ``t``.
    """

    approx: NDArray
    samples: NDArray
    counts: NDArray | None

    def mean(self) -> NDArray:
        if self.counts is None:
            return self.samples.mean(axis=0)
        return np.nansum(self.samples, axis=0) / self.counts[:, None]

    def mean_deltas(self) -> NDArray:
        if self.counts is None:
            return np.diff(self.mean(), axis=0)
        # a sample takes step t iff it reaches state t + 1; NaN effects are the others
        effects = np.diff(self.samples, axis=1)
        return np.nansum(effects, axis=0) / self.counts[1:, None]

    def box(self) -> tuple[NDArray, NDArray]:
        if self.counts is None:
            return self.samples.min(axis=0), self.samples.max(axis=0)
        return np.nanmin(self.samples, axis=0), np.nanmax(self.samples, axis=0)


def _sampled_arrays(value: Sequence[Trajectory] | ArrayLike) -> NDArray | list[NDArray]:
    """One 3-D array for equal lengths (the old path), else a list of 2-D state arrays."""
    if isinstance(value, Trajectory):
        value = [value]
    if _is_trajectories(value):
        arrays = [v.states for v in value]
    else:
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):
            array = None  # ragged
        if array is not None and array.dtype.kind == "O":
            array = None  # a sequence holding Trajectory objects and arrays
        if array is not None:
            if array.ndim == 2:
                array = array[None]
            return as_finite_array(array, "sampled", 3)
        if not isinstance(value, Sequence) or isinstance(value, str):
            raise ValueError(_SAMPLED_FORM) from None
        arrays = []
        for i, item in enumerate(value):
            if isinstance(item, Trajectory):
                arrays.append(item.states)
                continue
            try:
                arrays.append(as_finite_array(item, f"sampled[{i}]", 2))
            except ValueError as exc:
                raise ValueError(f"{exc}; {_SAMPLED_FORM}") from None
    if len({a.shape for a in arrays}) == 1:
        return np.stack(arrays)
    return arrays


def _reference(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> _Reference:
    approx = _approximated(approximated)
    found = _sampled_arrays(sampled)
    if len(found) == 0:
        raise ValueError("sampled must hold at least one trajectory")
    dims = {a.shape[-1] for a in found}
    if dims != {approx.shape[1]}:
        raise ValueError(
            "sampled trajectories must have the approximated trajectory's state_dim "
            f"{approx.shape[1]}, got {sorted(dims)}"
        )
    longest = max(len(a) for a in found)
    n_states = min(len(approx), longest)  # T + 1: the states both sides have
    if n_states < 2:
        raise ValueError(
            "sampled trajectories must hold at least 2 states (one step) to compare with, "
            f"got {longest}"
        )
    if isinstance(found, np.ndarray):
        return _Reference(approx[:n_states], found[:, :n_states], None)
    samples = np.full((len(found), n_states, approx.shape[1]), np.nan)
    counts = np.zeros(n_states, dtype=np.int64)
    for i, states in enumerate(found):
        k = min(len(states), n_states)
        samples[i, :k] = states[:k]
        counts[:k] += 1
    return _Reference(approx[:n_states], samples, counts)


def _position(ref: _Reference) -> float:
    return float(np.linalg.norm(ref.mean() - ref.approx, axis=1).mean())


def _delta(ref: _Reference) -> float:
    diff = ref.mean_deltas() - np.diff(ref.approx, axis=0)
    return float(np.linalg.norm(diff, axis=1).mean())


def _minmax(ref: _Reference) -> float:
    approx = ref.approx
    lo, hi = ref.box()
    inside = ((lo <= approx) & (approx <= hi)).all(axis=1)
    err = np.minimum(np.linalg.norm(lo - approx, axis=1), np.linalg.norm(hi - approx, axis=1))
    return float(np.where(inside, 0.0, err).mean())


def _actions(
    approximated: Trajectory | ArrayLike, actions: ArrayLike | None, n_rows: int, dim: int
) -> NDArray:
    if actions is None:
        if not isinstance(approximated, Trajectory):
            raise ValueError("actions is required when approximated is not a Trajectory")
        actions = approximated.actions
    acts = as_finite_array(actions, "actions", 2)
    if acts.shape[1] != dim:
        raise ValueError(
            f"the action metric compares actions with state changes: actions must have the "
            f"state_dim {dim} (displacement actions), got shape {acts.shape}; for other "
            "actions use evaluate(..., action_is_displacement=False)"
        )
    if len(acts) != n_rows:
        raise ValueError(f"actions must have n_steps = {n_rows} rows, got {len(acts)}")
    return acts


def _action(ref: _Reference, acts: NDArray) -> float:
    acts = acts[: len(ref.approx) - 1]
    mean_deltas = ref.mean_deltas()
    dev_s = np.linalg.norm(acts - mean_deltas, axis=1).mean()
    dev_a = np.linalg.norm(acts - np.diff(ref.approx, axis=0), axis=1).mean()
    return float(abs(dev_s - dev_a))


def position(
    approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike
) -> float:
    """Mean distance between the approximated and the mean sampled states.

    ``position = 1/(T+1) Σ_{t=0}^{T} ‖s_s,t − s_a,t‖₂``

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).

    Returns
    -------
    float
        In state units, over the states both sides have (module docstring).
    """
    return _position(_reference(approximated, sampled))


def delta(approximated: Trajectory | ArrayLike, sampled: Sequence[Trajectory] | ArrayLike) -> float:
    """Mean distance between the approximated and the mean sampled effects of each action.

    ``delta = 1/T Σ_{t=0}^{T-1} ‖Δs_s,t − Δs_a,t‖₂``

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    return _delta(_reference(approximated, sampled))


def action(
    approximated: Trajectory | ArrayLike,
    sampled: Sequence[Trajectory] | ArrayLike,
    actions: ArrayLike | None = None,
) -> float:
    """How differently the simulator and the model deviate from the intended actions.

    ``action = | 1/T Σ_t ‖a_t − Δs_s,t‖₂  −  1/T Σ_t ‖a_t − Δs_a,t‖₂ |``

    The paper typesets ``|X| − |Y|``; both terms are means of norms, so that
    is ``X − Y``, which can be negative.  As an error, casml reports its
    magnitude.  Defined only when actions are commanded state changes, of
    the state's dimension (the Nao arm's Cartesian displacements;
    ``metadata.action_is_displacement``).

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).
    actions : array-like of shape (n_steps, state_dim), optional
        The intended actions, one per approximated step; by default
        ``approximated.actions``.

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.

    Raises
    ------
    ValueError
        For actions of another dimension than the state's (not displacements)
        or another number than the approximated steps.
    """
    approx = _approximated(approximated)
    acts = _actions(approximated, actions, len(approx) - 1, approx.shape[1])
    return _action(_reference(approximated, sampled), acts)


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
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).

    Returns
    -------
    float
        In state units; 0 for a perfect approximation.
    """
    return _minmax(_reference(approximated, sampled))


def evaluate(
    approximated: Trajectory | ArrayLike,
    sampled: Sequence[Trajectory] | ArrayLike,
    actions: ArrayLike | None = None,
    *,
    action_is_displacement: bool = True,
) -> dict[str, float]:
    """Compute the metrics of one approximated trajectory at once.

    Parameters
    ----------
    approximated : Trajectory or array-like of shape (n_steps + 1, state_dim)
        The model's trajectory, metres for the Nao arm.
    sampled : Trajectory, sequence of Trajectory or array-like
        The simulator's trajectories under the same policy, in the same
        units: a sequence of trajectories or of state arrays of shape
        (n_steps_i + 1, state_dim), whose lengths may differ, or an array of
        shape (n_samples, n_steps + 1, state_dim).
    actions : array-like of shape (n_steps, action_dim), optional
        The intended actions, for :func:`action`; by default
        ``approximated.actions``.  Not used without displacement actions.
    action_is_displacement : bool, default=True
        Whether an action is a commanded state displacement: pass the
        source's ``metadata.action_is_displacement``.  True (the default,
        the paper's Nao arm and casml's behaviour before metadata existed)
        computes all four metrics and needs actions of the state's
        dimension; False leaves the ``action`` metric out of the result.

    Returns
    -------
    dict of str to float
        ``{"action": ..., "minmax": ..., "delta": ..., "position": ...}`` in
        the order of :data:`METRICS`, state units; without the ``"action"``
        key when ``action_is_displacement`` is False
        (:func:`metric_names`).

    Raises
    ------
    ValueError
        For invalid trajectories, or displacement actions that do not match
        the states (naming ``action_is_displacement``).

    See Also
    --------
    action, minmax, delta, position : The metrics, one at a time.
    """
    if not isinstance(action_is_displacement, bool | np.bool_):
        raise ValueError(
            f"action_is_displacement must be True or False, got {action_is_displacement!r}"
        )
    ref = _reference(approximated, sampled)
    result: dict[str, float] = {}
    if action_is_displacement:
        approx = _approximated(approximated)
        acts = _actions(approximated, actions, len(approx) - 1, approx.shape[1])
        result["action"] = _action(ref, acts)
    result["minmax"] = _minmax(ref)
    result["delta"] = _delta(ref)
    result["position"] = _position(ref)
    return result
