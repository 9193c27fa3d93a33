"""Rolling a policy out through a learned model: approximated trajectories.

Any fitted :class:`casml.TransitionModel` (``casml.CASML`` is one), any
policy: a fixed action sequence (an array, or
:class:`casml.policies.ActionSequence`, which runs as its array does, bit
for bit), one sequence per trajectory (:func:`approximate_many`), or a
closed-loop :class:`casml.Policy` called as ``act(state, t, rng)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.utils.validation import check_is_fitted

from casml.errors import NoPrediction
from casml.learner.trajectory import Trajectory, as_finite_array
from casml.policies.objects import ActionSequence
from casml.utils.validation import check_generator

if TYPE_CHECKING:
    from casml.learner.protocols import Policy, TransitionModel

__all__ = ["ApproximationBatch", "approximate", "approximate_many"]


def _closed_loop(actions: object) -> Policy | None:
    """``actions`` if it is a policy other than an :class:`ActionSequence`, else None."""
    from casml.learner.protocols import Policy

    if isinstance(actions, Policy) and not isinstance(actions, ActionSequence):
        return actions
    return None


def _open_loop(actions: ArrayLike | Policy) -> ArrayLike:
    """The array of an open-loop policy (an array or an :class:`ActionSequence`)."""
    return actions.actions if isinstance(actions, ActionSequence) else actions  # type: ignore[return-value]


def _n_steps(policy: Policy, n_steps: int | None, action_dim: int) -> int:
    """The episode length of a closed-loop policy, checked against the model."""
    if policy.action_dim != action_dim:
        raise ValueError(
            f"the policy's action_dim {policy.action_dim} differs from the model's {action_dim}"
        )
    own = policy.n_steps
    if n_steps is None:
        if own is None:
            raise ValueError(
                f"{policy!r} has no n_steps and a model never ends an episode: pass n_steps"
            )
        return int(own)
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1 or None, got {n_steps!r}")
    if own is not None and own != n_steps:
        raise ValueError(f"n_steps={n_steps} contradicts the policy's n_steps={own}")
    return int(n_steps)


def _act(policy: Policy, state: NDArray, t: int, rng: np.random.Generator, dim: int) -> NDArray:
    """One checked action of a closed-loop policy; ``state`` is passed read-only."""
    view = state.view()
    view.flags.writeable = False
    try:
        return as_finite_array(policy.act(view, t, rng), "action", 1, dim)
    except ValueError as exc:
        raise ValueError(f"{policy!r} at step {t}: {exc}") from None


def approximate(
    model: TransitionModel,
    actions: ArrayLike | Policy,
    rng: np.random.Generator,
    *,
    initial_state: ArrayLike | None = None,
    n_steps: int | None = None,
) -> Trajectory:
    """Sample a trajectory of a policy from the model.

    The start state is ``initial_state`` or ``model.sample_initial(rng)``
    (for CASML a uniform draw from its ``D``); each next state is drawn from
    :meth:`~casml.TransitionModel.successors`.

    Parameters
    ----------
    model : TransitionModel
        A fitted model.
    actions : array-like of shape (n_steps, action_dim) or Policy
        An open-loop action sequence, or a policy: ``reset()`` once, then
        ``act(state, t, rng)`` on each state reached, with the same ``rng``
        as the model's draws.
    rng : numpy.random.Generator
        Source of every draw.
    initial_state : array-like of shape (state_dim,), optional
        The start state; by default drawn by ``model.sample_initial``.
    n_steps : int or None, default=None
        Episode length for a policy without ``n_steps`` (a model never ends
        an episode); None for an action array.

    Returns
    -------
    Trajectory
        The approximated trajectory, with ``n_steps + 1`` states and the
        actions taken.

    Raises
    ------
    casml.NoPrediction
        At the first step with no candidate successor; ``.step`` is the index
        of that action and ``.partial`` the states reached before it.
    ValueError
        For actions of another dimension than the model's, a non-finite
        action, or a missing or contradicting ``n_steps``.
    """
    check_is_fitted(model)
    check_generator(rng)
    policy = _closed_loop(actions)
    if policy is None:
        acts = as_finite_array(_open_loop(actions), "actions", 2, model.action_dim_)
        if len(acts) == 0:
            raise ValueError("actions must hold at least one step, got shape (0, action_dim)")
        if n_steps is not None and n_steps != len(acts):
            raise ValueError(f"n_steps={n_steps} contradicts the {len(acts)} actions given")
        total = len(acts)
    else:
        total = _n_steps(policy, n_steps, model.action_dim_)
        acts = np.empty((total, model.action_dim_))
    s = (
        model.sample_initial(rng)
        if initial_state is None
        else as_finite_array(initial_state, "initial_state", 1, model.state_dim_)
    )
    states = np.empty((total + 1, len(s)))
    states[0] = s
    if policy is not None:
        policy.reset()
    for t in range(total):
        if policy is None:
            a = acts[t]
        else:
            a = acts[t] = _act(policy, states[t], t, rng, model.action_dim_)
        successors = model.successors(states[t], a)
        if successors.empty:
            raise NoPrediction(
                f"no candidate successor at step {t} of {total}",
                step=t,
                partial=states[: t + 1],
            )
        states[t + 1] = successors.sample(rng)
    return Trajectory(states, acts)


@dataclass(frozen=True, eq=False)
class ApproximationBatch:
    """Many approximated trajectories, some possibly incomplete.

    Attributes
    ----------
    states : ndarray of shape (n_trajectories, n_steps + 1, state_dim)
        States reached; NaN after a trajectory's failure.
    failed_at : ndarray of int, shape (n_trajectories,)
        Index of the action whose prediction failed, or -1 for a complete one.
    actions : ndarray of shape (n_trajectories, n_steps, action_dim) or None
        The actions of each trajectory (NaN from a failed step on, for a
        closed-loop policy); for one shared sequence a read-only broadcast
        view of it.  None when the batch was built without them.
    """

    states: NDArray
    failed_at: NDArray
    actions: NDArray | None = None

    @property
    def complete(self) -> NDArray:
        """Boolean mask of the trajectories that reached the last step."""
        return self.failed_at < 0

    def trajectories(self, actions: ArrayLike | None = None) -> list[Trajectory]:
        """The complete trajectories as :class:`Trajectory` objects.

        Parameters
        ----------
        actions : array-like of shape (n_steps, action_dim), optional
            One action sequence for every trajectory (how the batch was
            approximated, in the backend's units); by default each
            trajectory's own, :attr:`actions`.

        Returns
        -------
        list of Trajectory
            One per complete trajectory, in batch order; failed ones are left out.

        Raises
        ------
        ValueError
            Without ``actions`` when the batch holds none.
        """
        keep = np.flatnonzero(self.complete)
        if actions is not None:
            acts = np.asarray(actions, dtype=float)
            return [Trajectory(self.states[i], acts) for i in keep]
        if self.actions is None:
            raise ValueError("this batch holds no actions: pass the policy's actions")
        return [Trajectory(self.states[i], self.actions[i]) for i in keep]


def approximate_many(
    model: TransitionModel,
    actions: ArrayLike | Policy,
    n: int,
    rng: np.random.Generator,
    *,
    initial_states: ArrayLike | None = None,
    n_steps: int | None = None,
) -> ApproximationBatch:
    """Approximate ``n`` trajectories at once, one batch query per step.

    Each step asks :meth:`~casml.TransitionModel.successors_batch` for every
    trajectory still running and draws one successor each; a trajectory
    whose query has no candidate stops there (``failed_at``).

    Parameters
    ----------
    model : TransitionModel
        A fitted model.
    actions : array-like or Policy
        One of:

        - shape (n_steps, action_dim): one open-loop sequence shared by all
          trajectories (or an :class:`~casml.policies.ActionSequence`: the
          same, bit for bit);
        - shape (n, n_steps, action_dim): one sequence per trajectory, as a
          sampling-based planner evaluates candidate plans; still one batch
          query per step;
        - a closed-loop :class:`~casml.Policy`: ``reset()`` once, then at
          each step ``act(state, t, rng)`` for each running trajectory in
          turn, with the model's ``rng``.  Slower (one Python call per
          trajectory and step, on top of the batch query), and one policy
          object serves every trajectory, so a policy that keeps state
          between calls sees them interleaved: loop over :func:`approximate`
          for such a policy.
    n : int
        Number of trajectories, >= 1.
    rng : numpy.random.Generator
        Source of every draw.
    initial_states : array-like of shape (n, state_dim), optional
        Start states; by default ``n`` uniform draws from the model's
        ``initial_states`` (CASML's ``D``), or ``n`` calls of
        ``model.sample_initial`` for a model without them.
    n_steps : int or None, default=None
        Episode length for a policy without ``n_steps``.

    Returns
    -------
    ApproximationBatch
        Failures do not raise: they are recorded in ``failed_at``.

    Raises
    ------
    ValueError
        For a bad ``n``, actions of another shape than listed, or a policy
        of another action dimension than the model's.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    check_is_fitted(model)
    check_generator(rng)
    da = model.action_dim_
    policy = _closed_loop(actions)
    acts: NDArray | None = None
    per_trajectory: NDArray | None = None
    if policy is not None:
        total = _n_steps(policy, n_steps, da)
    else:
        raw = _open_loop(actions)
        try:
            rank = np.ndim(raw)
        except ValueError:  # ragged: as_finite_array below says what is wrong
            rank = 2
        if rank == 3:
            per_trajectory = as_finite_array(raw, "actions", 3, da)
            if len(per_trajectory) != n:
                raise ValueError(
                    f"actions of shape (n, n_steps, action_dim) must have n={n} sequences, "
                    f"got {len(per_trajectory)}"
                )
            total = per_trajectory.shape[1]
        else:
            acts = as_finite_array(raw, "actions", 2, da)
            total = len(acts)
        if total == 0:
            raise ValueError("actions must hold at least one step, got 0")
        if n_steps is not None and n_steps != total:
            raise ValueError(f"n_steps={n_steps} contradicts the {total} actions given")
    if initial_states is None:
        D = getattr(model, "initial_states", None)
        if D is not None:
            start = D[rng.integers(len(D), size=n)]
        else:
            start = np.array([model.sample_initial(rng) for _ in range(n)])
    else:
        start = as_finite_array(initial_states, "initial_states", 2, model.state_dim_)
        if len(start) != n:
            raise ValueError(f"initial_states must have n={n} rows, got {len(start)}")
    states = np.full((n, total + 1, model.state_dim_), np.nan)
    states[:, 0] = start
    failed_at = np.full(n, -1)
    active = np.arange(n)
    if acts is not None:  # one shared sequence: the paper's case, kept as it always ran
        for t, a in enumerate(acts):
            batch = model.successors_batch(
                states[active, t], np.broadcast_to(a, (len(active), len(a)))
            )
            nxt = batch.sample(rng)
            lost = batch.failed
            failed_at[active[lost]] = t
            active, nxt = active[~lost], nxt[~lost]
            states[active, t + 1] = nxt
            if len(active) == 0:
                break
        shared = np.broadcast_to(acts.copy(), (n, *acts.shape))  # read-only; not the caller's
        return ApproximationBatch(states, failed_at, shared)
    # the batch's own array, not the caller's
    taken = np.full((n, total, da), np.nan) if per_trajectory is None else per_trajectory.copy()
    if policy is not None:
        policy.reset()
    for t in range(total):
        if policy is not None:
            for i in active:
                taken[i, t] = _act(policy, states[i, t], t, rng, da)
        batch = model.successors_batch(states[active, t], taken[active, t])
        nxt = batch.sample(rng)
        lost = batch.failed
        failed_at[active[lost]] = t
        active, nxt = active[~lost], nxt[~lost]
        states[active, t + 1] = nxt
        if len(active) == 0:
            break
    return ApproximationBatch(states, failed_at, taken)
