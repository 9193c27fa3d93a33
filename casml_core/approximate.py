"""Rolling a policy out through a learned model: approximated trajectories."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.utils.validation import check_is_fitted

from casml.errors import NoPrediction
from casml.model import CASML
from casml.trajectory import Trajectory, as_finite_array
from casml.validation import check_generator

__all__ = ["ApproximationBatch", "approximate", "approximate_many"]


def approximate(
    model: CASML,
    actions: ArrayLike,
    rng: np.random.Generator,
    *,
    initial_state: ArrayLike | None = None,
) -> Trajectory:
    """Sample a trajectory of ``actions`` from the model.

    The start state is ``initial_state`` or a uniform draw from the model's
    ``D``; each next state is drawn from :meth:`CASML.successors`.

    Parameters
    ----------
    model : CASML
        A fitted model.
    actions : array-like of shape (n_steps, action_dim)
        The policy (an open-loop action sequence).
    rng : numpy.random.Generator
        Source of every draw.
    initial_state : array-like of shape (state_dim,), optional
        The start state; by default a uniform draw from the model's start
        states ``D``.

    Returns
    -------
    Trajectory
        The approximated trajectory, with ``n_steps + 1`` states.

    Raises
    ------
    casml.NoPrediction
        At the first step with no candidate successor; ``.step`` is the index
        of that action and ``.partial`` the states reached before it.
    """
    check_is_fitted(model, "case_base_")
    check_generator(rng)
    acts = as_finite_array(actions, "actions", 2, model.action_dim_)
    if len(acts) == 0:
        raise ValueError("actions must hold at least one step, got shape (0, action_dim)")
    s = (
        model.sample_initial(rng)
        if initial_state is None
        else as_finite_array(initial_state, "initial_state", 1, model.state_dim_)
    )
    states = np.empty((len(acts) + 1, len(s)))
    states[0] = s
    for t, a in enumerate(acts):
        successors = model.successors(states[t], a)
        if successors.empty:
            raise NoPrediction(
                f"no candidate successor at step {t} of {len(acts)}",
                step=t,
                partial=states[: t + 1],
            )
        states[t + 1] = successors.sample(rng)
    return Trajectory(states, acts)


@dataclass(frozen=True, eq=False)
class ApproximationBatch:
    """Many approximated trajectories of one policy, some possibly incomplete.

    Attributes
    ----------
    states : ndarray of shape (n_trajectories, n_steps + 1, state_dim)
        States reached; NaN after a trajectory's failure.
    failed_at : ndarray of int, shape (n_trajectories,)
        Index of the action whose prediction failed, or -1 for a complete one.
    """

    states: NDArray
    failed_at: NDArray

    @property
    def complete(self) -> NDArray:
        """Boolean mask of the trajectories that reached the last step."""
        return self.failed_at < 0

    def trajectories(self, actions: ArrayLike) -> list[Trajectory]:
        """The complete trajectories as :class:`Trajectory` objects.

        The batch stores only states (the policy is shared), so the actions
        are passed back in to pair each complete state sequence with them.

        Parameters
        ----------
        actions : array-like of shape (n_steps, action_dim)
            The policy the batch approximated, in the units of the backend
            (metres for the Nao arm).

        Returns
        -------
        list of Trajectory
            One per complete trajectory, in batch order; failed ones are left out.
        """
        acts = np.asarray(actions, dtype=float)
        return [Trajectory(s, acts) for s in self.states[self.complete]]


def approximate_many(
    model: CASML,
    actions: ArrayLike,
    n: int,
    rng: np.random.Generator,
    *,
    initial_states: ArrayLike | None = None,
) -> ApproximationBatch:
    """Approximate ``n`` trajectories of one policy at once, one batch query per step.

    Parameters
    ----------
    model : CASML
        A fitted model.
    actions : array-like of shape (n_steps, action_dim)
        The policy (an open-loop action sequence), shared by all trajectories.
    n : int
        Number of trajectories, >= 1.
    rng : numpy.random.Generator
        Source of every draw.
    initial_states : array-like of shape (n, state_dim), optional
        Start states; by default ``n`` uniform draws from ``D``.

    Returns
    -------
    ApproximationBatch
        Failures do not raise: they are recorded in ``failed_at``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    check_is_fitted(model, "case_base_")
    check_generator(rng)
    acts = as_finite_array(actions, "actions", 2, model.action_dim_)
    if len(acts) == 0:
        raise ValueError("actions must hold at least one step, got shape (0, action_dim)")
    if initial_states is None:
        D = model.initial_states
        start = D[rng.integers(len(D), size=n)]
    else:
        start = as_finite_array(initial_states, "initial_states", 2, model.state_dim_)
        if len(start) != n:
            raise ValueError(f"initial_states must have n={n} rows, got {len(start)}")
    states = np.full((n, len(acts) + 1, model.state_dim_), np.nan)
    states[:, 0] = start
    failed_at = np.full(n, -1)
    active = np.arange(n)
    for t, a in enumerate(acts):
        batch = model.successors_batch(states[active, t], np.broadcast_to(a, (len(active), len(a))))
        nxt = batch.sample(rng)
        lost = batch.failed
        failed_at[active[lost]] = t
        active, nxt = active[~lost], nxt[~lost]
        states[active, t + 1] = nxt
        if len(active) == 0:
            break
    return ApproximationBatch(states, failed_at)
