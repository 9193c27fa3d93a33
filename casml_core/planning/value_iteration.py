"""``value_iteration``: the case base as a sample-based MDP (kernel-based RL), solved exactly.

The paper's proposal (§7), built as Ormoneit & Sen's kernel-based
reinforcement learning, which the paper cites:

1. **States**: the model's retained case states (``dynamics.state_set``;
   at most ``max_states`` of them, drawn with the episode's generator), the
   set ``X = {x_1, ..., x_n}``.
2. **Actions**: a finite set ``A = {a_1, ..., a_m}``: the retained actions
   clustered by k-means into ``n_actions`` centres (``actions: kmeans``),
   or a grid of ``grid_levels`` values per action dimension over the action
   box (``actions: grid``; ``grid_levels ** action_dim`` actions).
3. **Transitions**: for every pair ``(x_i, a_k)`` one batch query of the
   model gives candidate successors ``y_c`` with probabilities ``p_c``
   (``successor: distribution``; or their mean, ``successor: mean``).  Each
   candidate is spread over its ``n_neighbors`` nearest states of ``X`` by
   normalised Gaussian kernel weights ``w_j ∝ exp(-‖y - x_j‖² / 2h²)`` on
   standardised states (bandwidth ``h``: ``bandwidth``, or the median
   distance from a state of ``X`` to its ``n_neighbors``-th nearest); the
   weights ``p_c w_cj`` of one pair are summed per state and the
   ``n_neighbors`` largest kept and renormalised: ``P[i, k]``.  The reward
   ``R[i, k] = Σ_c p_c r(x_i, a_k, y_c)`` and the termination probability
   ``T[i, k] = Σ_c p_c [y_c ends the episode]`` come from the task.  A pair
   the model cannot predict stays at ``x_i`` with reward ``-failure_penalty``.
4. **Value iteration**: ``V ← max_k R + γ (1 - T) P V`` from ``V = 0``
   until ``max |ΔV| < tol`` (or ``max_iterations``).
5. **Policy**: greedy with a one-step lookahead through the model at the real
   state ``s``: one batch query of ``(s, a_k)`` for every ``k``, each
   candidate valued by its reward plus ``γ`` times the kernel interpolation
   of ``V`` at it; the best ``a_k`` is executed.

Cost: building needs ``n_states × n_actions`` model queries (in chunks of
``chunk`` rows, one ``successors_batch`` call each) and keeps
``n_states × n_actions × n_neighbors`` transition entries (an int32 index
and a float64 weight each: 12 bytes; 3,000 states × 15 actions × 8
neighbours is 4.3 MB); an iteration is one gather and sum over them.  The
MDP is rebuilt in :meth:`~ValueIterationPlanner.prepare` (before each
episode) when the dynamics changed (``dynamics.version``) and otherwise
only its rewards (a new reach target).  A control step is one batch query
of ``n_actions`` rows plus a KD-tree lookup of their candidates.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml.planning.base import (
    MAX_ITERATIONS,
    PlannerParams,
    PlanResult,
    action_box,
    memory_problem,
)
from casml.planning.base import Planner as _Planner

if TYPE_CHECKING:
    from casml.planning.base import Dynamics
    from casml.planning.tasks import Task

__all__ = ["KernelMDP", "ValueIterationPlanner", "build_kernel_mdp", "solve"]


class KernelMDP:
    """A finite MDP over sampled states: sparse kernel transitions, rewards, terminations.

    Attributes
    ----------
    states : ndarray of shape (n_states, state_dim)
    actions : ndarray of shape (n_actions, action_dim)
    index : ndarray of int32, shape (n_states, n_actions, n_neighbors)
        The states each pair moves to.
    weight : ndarray of shape (n_states, n_actions, n_neighbors)
        Their probabilities (rows sum to 1; padding has weight 0).
    candidates : list
        Per chunk of pairs, the model's candidates (kept to recompute rewards
        for a new target without querying the model again).
    reward : ndarray of shape (n_states, n_actions)
    ends : ndarray of shape (n_states, n_actions)
        Probability that the step ends the episode.
    failed : ndarray of bool, shape (n_states, n_actions)
        Pairs without a prediction.
    scale : ndarray of shape (state_dim,)
        The standardisation of the kernel's distances.
    bandwidth : float
        ``h``, in standardised units.
    """

    def __init__(self) -> None:
        self.states = np.empty((0, 0))
        self.actions = np.empty((0, 0))
        self.index = np.empty((0, 0, 0), dtype=np.int32)
        self.weight = np.empty((0, 0, 0))
        self.reward = np.empty((0, 0))
        self.ends = np.empty((0, 0))
        self.failed = np.empty((0, 0), dtype=bool)
        self.scale = np.empty(0)
        self.bandwidth = 1.0
        self.tree: Any = None
        self.candidate_states = np.empty((0, 0))
        self.candidate_probs = np.empty(0)
        self.candidate_rows = np.empty(0, dtype=np.intp)

    @property
    def n_entries(self) -> int:
        """Transition entries kept: ``n_states × n_actions × n_neighbors``."""
        return int(self.index.size)

    def kernel(self, points: NDArray, k: int) -> tuple[NDArray, NDArray]:
        """Normalised kernel weights of ``points`` over their ``k`` nearest states.

        Parameters
        ----------
        points : ndarray of shape (n, state_dim)
            Where to weigh, in the state's units.
        k : int
            Nearest MDP states per point (at most the number of states).

        Returns
        -------
        index : ndarray of intp, shape (n, k)
            The ``k`` nearest MDP states of each point.
        weight : ndarray of shape (n, k)
            Rows sum to 1 (all weight on the nearest when the others underflow).
        """
        k = min(k, len(self.states))
        dist, index = self.tree.query(points / self.scale, k=k)
        dist = np.asarray(dist, dtype=float).reshape(len(points), k)
        index = np.asarray(index, dtype=np.intp).reshape(len(points), k)
        logw = -(dist**2) / (2.0 * self.bandwidth**2)
        logw -= logw.max(axis=1, keepdims=True)
        weight = np.exp(logw)
        weight /= weight.sum(axis=1, keepdims=True)
        return index, weight

    def interpolate(self, values: NDArray, points: NDArray, k: int) -> NDArray:
        """Kernel interpolation of state values at ``points``.

        Parameters
        ----------
        values : ndarray of shape (n_states,)
            A value per MDP state, in the task's reward units.
        points : ndarray of shape (n, state_dim)
            Where to interpolate, in the state's units.
        k : int
            Nearest MDP states weighed per point.

        Returns
        -------
        ndarray of shape (n,)
            The interpolated value at each point.
        """
        index, weight = self.kernel(points, k)
        return (weight * values[index]).sum(axis=1)


def build_kernel_mdp(
    dynamics: Dynamics,
    states: NDArray,
    actions: NDArray,
    *,
    n_neighbors: int,
    bandwidth: float | None,
    successor: str,
    rng: np.random.Generator,
    chunk: int = 4096,
) -> KernelMDP:
    """The transitions of the kernel MDP (see the module docstring); rewards come later.

    Parameters
    ----------
    dynamics : casml.planning.base.MarkovDynamics
        With ``step``; a :class:`~casml.planning.base.ModelDynamics` gives the
        whole successor distribution (``successor="distribution"``).
    states : ndarray of shape (n_states, state_dim)
        States, one per row, in the state's units.
    actions : ndarray of shape (n_actions, action_dim)
        Actions, one per row, in the actions' units.
    n_neighbors : int
        MDP states each successor is spread over by the kernel.
    bandwidth : float or None
        In standardised units; None: the median distance to the
        ``n_neighbors``-th nearest state.
    successor : {"distribution", "mean"}
        A model's whole successor distribution, or its mean.
    rng : numpy.random.Generator
        For dynamics that draw (an oracle's ``step`` is deterministic).
    chunk : int, default=4096
        Pairs per batch query.

    Returns
    -------
    KernelMDP
        The sample-based MDP: states, actions, successors, rewards.
    """
    from scipy.spatial import cKDTree

    mdp = KernelMDP()
    n_s, n_a = len(states), len(actions)
    mdp.states, mdp.actions = states, actions
    std = states.std(axis=0)
    mdp.scale = np.where(std > 0, std, 1.0)
    mdp.tree = cKDTree(states / mdp.scale)
    k = min(n_neighbors, n_s)
    if bandwidth is None:
        kk = min(k + 1, n_s)
        dist, _ = mdp.tree.query(states / mdp.scale, k=kk)
        far = np.asarray(dist).reshape(n_s, kk)[:, -1]
        positive = far[far > 0]
        bandwidth = float(np.median(positive)) if len(positive) else 1.0
    mdp.bandwidth = bandwidth
    index = np.zeros((n_s * n_a, k), dtype=np.int32)
    weight = np.zeros((n_s * n_a, k))
    failed = np.zeros(n_s * n_a, dtype=bool)
    cand_states, cand_probs, cand_rows = [], [], []
    pair_state = np.repeat(np.arange(n_s), n_a)
    pair_action = np.tile(np.arange(n_a), n_s)
    model = getattr(dynamics, "model", None)
    for start in range(0, n_s * n_a, chunk):
        rows = np.arange(start, min(start + chunk, n_s * n_a))
        S, A = states[pair_state[rows]], actions[pair_action[rows]]
        if model is not None and successor == "distribution":
            dynamics.n_calls += 1
            batch = model.successors_batch(S, A)
            counts = batch.counts
            owner = np.repeat(rows, counts)
            ys, ps = batch.states, batch.probs
        else:
            ys, ok = dynamics.step(S, A, rng, "mean")  # type: ignore[attr-defined]
            counts = ok.astype(np.intp)
            owner, ys = rows[ok], ys[ok]
            ps = np.ones(len(ys))
        failed[rows[counts == 0]] = True
        cand_states.append(ys)
        cand_probs.append(ps)
        cand_rows.append(owner)
        if len(ys) == 0:
            continue
        idx, w = mdp.kernel(ys, k)
        entries_row = np.repeat(owner, idx.shape[1])
        entries_state = idx.reshape(-1)
        entries_w = (w * ps[:, None]).reshape(-1)
        _top_k_into(entries_row, entries_state, entries_w, k, n_s, index, weight)
    self_rows = np.flatnonzero(failed)
    index[self_rows] = 0
    index[self_rows, 0] = pair_state[self_rows]
    weight[self_rows] = 0.0
    weight[self_rows, 0] = 1.0
    mdp.index = index.reshape(n_s, n_a, k)
    mdp.weight = weight.reshape(n_s, n_a, k)
    mdp.failed = failed.reshape(n_s, n_a)
    mdp.candidate_states = np.concatenate(cand_states) if cand_states else np.empty((0, 0))
    mdp.candidate_probs = np.concatenate(cand_probs) if cand_probs else np.empty(0)
    mdp.candidate_rows = np.concatenate(cand_rows) if cand_rows else np.empty(0, dtype=np.intp)
    return mdp


def _top_k_into(
    rows: NDArray,
    cols: NDArray,
    weights: NDArray,
    k: int,
    n_cols: int,
    index: NDArray,
    weight: NDArray,
) -> None:
    """Sum duplicate (row, col) weights, keep each row's ``k`` largest, renormalise, write."""
    key = rows.astype(np.int64) * n_cols + cols
    unique, inverse = np.unique(key, return_inverse=True)
    summed = np.bincount(inverse, weights=weights)
    order = np.lexsort((-summed, unique // n_cols))
    key_rows, key_cols, summed = unique[order] // n_cols, unique[order] % n_cols, summed[order]
    starts = np.flatnonzero(np.r_[True, key_rows[1:] != key_rows[:-1]])
    rank = np.arange(len(key_rows)) - np.repeat(starts, np.diff(np.r_[starts, len(key_rows)]))
    keep = rank < k
    kept_rows, kept_cols, kept, kept_rank = key_rows[keep], key_cols[keep], summed[keep], rank[keep]
    totals = np.bincount(kept_rows, weights=kept)
    index[kept_rows, kept_rank] = kept_cols
    weight[kept_rows, kept_rank] = kept / totals[kept_rows]


def set_rewards(mdp: KernelMDP, task: Task, failure_penalty: float) -> None:
    """The expected rewards and termination probabilities of every pair, from the kept candidates.

    Parameters
    ----------
    mdp : KernelMDP
    task : casml.planning.tasks.Task
        The episode's task: reward and termination.
    failure_penalty : float
    """
    n_s, n_a = len(mdp.states), len(mdp.actions)
    n = n_s * n_a
    rows = mdp.candidate_rows
    reward: NDArray = np.zeros(n)
    ends: NDArray = np.zeros(n)
    if len(rows):
        s = mdp.states[rows // n_a]
        a = mdp.actions[rows % n_a]
        r = np.asarray(task.reward(s, a, mdp.candidate_states), dtype=float)
        e = np.asarray(task.terminated(mdp.candidate_states), dtype=float)
        reward = np.bincount(rows, weights=mdp.candidate_probs * r, minlength=n)
        ends = np.bincount(rows, weights=mdp.candidate_probs * e, minlength=n)
    failed = mdp.failed.reshape(-1)
    reward[failed] = -failure_penalty
    ends[failed] = 0.0
    mdp.reward = reward.reshape(n_s, n_a)
    mdp.ends = ends.reshape(n_s, n_a)


def solve(
    mdp: KernelMDP, gamma: float, tol: float, max_iterations: int
) -> tuple[NDArray, int, float]:
    """Value iteration on a kernel MDP.

    Parameters
    ----------
    mdp : KernelMDP
        With rewards set.
    gamma : float
        Discount, in (0, 1).
    tol : float
        Stop when the largest change of a value is below it.
    max_iterations : int
        Sweeps at most.

    Returns
    -------
    values : ndarray of shape (n_states,)
        The state values at convergence (or after ``max_iterations``).
    iterations : int
        The sweeps made.
    residual : float
        The last largest change.
    """
    values = np.zeros(len(mdp.states))
    cont = gamma * (1.0 - mdp.ends)
    residual = math.inf
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported after the loop
        q = mdp.reward + cont * (mdp.weight * values[mdp.index]).sum(axis=2)
        new = q.max(axis=1)
        residual = float(np.max(np.abs(new - values))) if len(new) else 0.0
        values = new
        if residual < tol:
            break
    return values, iterations, residual


class ValueIterationPlanner(_Planner):
    """Value iteration on the case base as a kernel-based MDP; acts greedily on its values.

    Parameters
    ----------
    params : ValueIterationPlanner.Params, optional
        Or keywords: ``actions`` ("kmeans"), ``n_actions`` (15),
        ``grid_levels`` (7), ``max_states`` (3000), ``n_neighbors`` (8),
        ``bandwidth`` (None), ``successor`` ("distribution"), ``gamma``
        (0.97), ``tol`` (1e-4), ``max_iterations`` (2000),
        ``failure_penalty`` (100.0), ``chunk`` (4096).

    Attributes
    ----------
    mdp_ : KernelMDP
        The MDP of the current episode (after :meth:`prepare`).
    values_ : ndarray of shape (n_states,)
        Its optimal values.
    stats_ : dict
        ``n_states``, ``n_actions``, ``n_entries``, ``iterations``,
        ``residual``, ``build_s``, ``solve_s``, ``rebuilt``.
    """

    name = "value_iteration"
    needs_markov = True

    class Params(PlannerParams):
        actions: Literal["kmeans", "grid"] = Field(
            "kmeans",
            description="The finite action set: 'kmeans' (the retained actions clustered into "
            "n_actions centres) or 'grid' (grid_levels values per action dimension over the "
            "action box).",
        )
        n_actions: int = Field(
            15, ge=1, le=100_000, description="k-means centres (actions: kmeans; <= 100,000)."
        )
        grid_levels: int = Field(
            7,
            ge=2,
            le=1_000,
            description="Values per action dimension (actions: grid), ends included (2 to "
            "1,000; the grid has grid_levels ** action_dim actions).",
        )
        max_states: int = Field(
            3000,
            ge=2,
            le=1_000_000,
            description="Most states of the MDP (the retained states, subsampled when more; "
            "<= 1,000,000).",
        )
        n_neighbors: int = Field(
            8,
            ge=1,
            le=1_000,
            description="States of the MDP each successor is spread over by the kernel (<= 1,000).",
        )
        bandwidth: float | None = Field(
            None,
            gt=0,
            allow_inf_nan=False,
            description="Kernel bandwidth in standardised state units; null: the median "
            "distance from a state to its n_neighbors-th nearest.",
        )
        successor: Literal["distribution", "mean"] = Field(
            "distribution",
            description="'distribution': every candidate successor, with its probability; "
            "'mean': their mean only.",
        )
        gamma: float = Field(
            0.97, gt=0, lt=1, allow_inf_nan=False, description="Discount per step, in (0, 1)."
        )
        tol: float = Field(
            1e-4,
            gt=0,
            allow_inf_nan=False,
            description="Value iteration stops when no value changes by more (reward units).",
        )
        max_iterations: int = Field(
            2000,
            ge=1,
            le=1_000 * MAX_ITERATIONS,
            description="Most value-iteration sweeps (<= 1,000,000).",
        )
        failure_penalty: float = Field(
            100.0,
            ge=0,
            allow_inf_nan=False,
            description="Reward of a pair the model cannot predict (which stays put), negated.",
        )
        chunk: int = Field(
            4096,
            ge=1,
            le=1_000_000,
            description="(state, action) pairs per batch query while building (<= 1,000,000).",
        )

    params: Params

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self._key: Any = None
        self.stats_: dict[str, Any] = {}

    def planned_memory(self, state_dim: int, action_dim: int) -> tuple[int, tuple[str, ...]]:
        """The MDP's arrays: ``max_states × n_actions`` pairs of ``n_neighbors`` entries.

        Per pair: ``n_neighbors`` entries of 12 bytes (an int32 index, a
        float64 weight), the reward, the end probability and the failure
        flag (17 bytes), and at least one kept candidate successor
        (``8 × state_dim`` bytes).  With ``actions: grid`` the action count is
        ``grid_levels ** action_dim``.

        Parameters
        ----------
        state_dim, action_dim : int
            The robot's dimensions.

        Returns
        -------
        (int, tuple of str)
            Bytes, and the parameters they grow with.
        """
        p = self.params
        grid = p.actions == "grid"
        n_actions = p.grid_levels**action_dim if grid else p.n_actions
        per_pair = 12 * p.n_neighbors + 17 + 8 * state_dim
        fields = ("max_states", "grid_levels" if grid else "n_actions", "n_neighbors")
        return p.max_states * n_actions * per_pair, fields

    # -- the MDP ------------------------------------------------------------------------
    def _state_set(self, dynamics: Dynamics, rng: np.random.Generator) -> NDArray:
        states = getattr(dynamics, "state_set", None)
        if states is None or len(states) < 2:
            raise ValueError(
                "value_iteration needs sampled states (dynamics.state_set: a model's retained "
                f"states, or the states an oracle's episodes visited); {type(dynamics).__name__} "
                "has none"
            )
        states = np.asarray(states, dtype=float)
        if len(states) > self.params.max_states:
            keep = np.sort(rng.choice(len(states), self.params.max_states, replace=False))
            states = states[keep]
        return states

    def _action_set(self, dynamics: Dynamics, rng: np.random.Generator) -> NDArray:
        p = self.params
        low, high = action_box(dynamics.space)
        if p.actions == "grid":
            axes = [np.linspace(lo, hi, p.grid_levels) for lo, hi in zip(low, high, strict=True)]
            return np.array(list(itertools.product(*axes)), dtype=float)
        samples = getattr(dynamics, "action_set", None)
        if samples is None or len(samples) == 0:
            raise ValueError(
                "value_iteration with actions: kmeans needs sampled actions "
                f"(dynamics.action_set); {type(dynamics).__name__} has none (use actions: grid)"
            )
        samples = np.asarray(samples, dtype=float)
        n = min(p.n_actions, len(np.unique(samples, axis=0)))
        from sklearn.cluster import KMeans

        seed = int(rng.integers(2**31 - 1))
        centres = KMeans(n_clusters=n, n_init=3, random_state=seed).fit(samples).cluster_centers_
        return np.clip(centres, low, high)

    def prepare(self, dynamics: Dynamics, task: Task, rng: np.random.Generator) -> None:
        """Build (or reuse) the MDP, set its rewards for the task, solve it.

        The transitions are rebuilt when ``dynamics.version`` (a model's
        experience count) or its state set changed; otherwise only the
        rewards are recomputed (a new target).

        Parameters
        ----------
        dynamics : casml.planning.base.MarkovDynamics
            With ``state_set`` (and ``action_set`` for k-means actions).
        task : casml.planning.tasks.Task
            The episode's task: reward and termination.
        rng : numpy.random.Generator
            The source of every random draw.
        """
        import time

        p = self.params
        problem = memory_problem(self, dynamics.space.state_dim, dynamics.space.action_dim)
        if problem is not None:
            raise ValueError(problem)
        state_set = getattr(dynamics, "state_set", None)
        key = (
            id(dynamics),
            getattr(dynamics, "version", None),
            None if state_set is None else len(state_set),
        )
        t0 = time.perf_counter()
        rebuilt = key != self._key or not hasattr(self, "mdp_")
        if rebuilt:
            states = self._state_set(dynamics, rng)
            actions = self._action_set(dynamics, rng)
            self.mdp_ = build_kernel_mdp(
                dynamics,
                states,
                actions,
                n_neighbors=p.n_neighbors,
                bandwidth=p.bandwidth,
                successor=p.successor,
                rng=rng,
                chunk=p.chunk,
            )
            self._key = key
        t1 = time.perf_counter()
        set_rewards(self.mdp_, task, p.failure_penalty)
        self.values_, iterations, residual = solve(self.mdp_, p.gamma, p.tol, p.max_iterations)
        t2 = time.perf_counter()
        self.stats_ = {
            "n_states": len(self.mdp_.states),
            "n_actions": len(self.mdp_.actions),
            "n_entries": self.mdp_.n_entries,
            "iterations": iterations,
            "residual": residual,
            "build_s": t1 - t0,
            "solve_s": t2 - t1,
            "rebuilt": rebuilt,
        }

    # -- acting -------------------------------------------------------------------------
    def plan(
        self, state: NDArray, dynamics: Dynamics, task: Task, rng: np.random.Generator
    ) -> PlanResult:
        """The greedy action by a one-step lookahead through the dynamics.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state, in the state's units.
        dynamics : casml.planning.base.MarkovDynamics
            What the plans look ahead through (a model or an oracle).
        task : casml.planning.tasks.Task
            The episode's task: reward and termination.
        rng : numpy.random.Generator
            The source of every random draw.

        Returns
        -------
        casml.planning.base.PlanResult
            ``value`` is the best action's Q; ``extras`` the MDP's ``stats_``.

        Raises
        ------
        RuntimeError
            Before :meth:`prepare`.
        """
        if not hasattr(self, "mdp_"):
            raise RuntimeError("ValueIterationPlanner.prepare(dynamics, task, rng) comes first")
        p, mdp = self.params, self.mdp_
        calls0 = dynamics.n_calls
        actions = mdp.actions
        S = np.broadcast_to(state, (len(actions), len(state))).copy()
        model = getattr(dynamics, "model", None)
        if model is not None and p.successor == "distribution":
            dynamics.n_calls += 1
            batch = model.successors_batch(S, actions)
            counts = batch.counts
            ys, ps = batch.states, batch.probs
            owner = np.repeat(np.arange(len(actions)), counts)
        else:
            ys, ok = dynamics.step(S, actions, rng, "mean")  # type: ignore[attr-defined]
            counts = ok.astype(np.intp)
            owner = np.flatnonzero(ok)
            ys, ps = ys[ok], np.ones(int(ok.sum()))
        q = np.full(len(actions), -p.failure_penalty + p.gamma * self._value_at(state[None])[0])
        if len(ys):
            r = np.asarray(task.reward(S[owner], actions[owner], ys), dtype=float)
            e = np.asarray(task.terminated(ys), dtype=float)
            v = mdp.interpolate(self.values_, ys, p.n_neighbors)
            per = ps * (r + p.gamma * (1.0 - e) * v)
            sums = np.bincount(owner, weights=per, minlength=len(actions))
            q = np.where(counts > 0, sums, q)
        best = int(np.argmax(q))
        return PlanResult(
            action=actions[best].copy(),
            value=float(q[best]),
            n_calls=dynamics.n_calls - calls0,
            extras=dict(self.stats_),
        )

    def _value_at(self, points: NDArray) -> NDArray:
        return self.mdp_.interpolate(self.values_, points, self.params.n_neighbors)
