"""Sampling-based model-predictive control: ``cem`` and ``mppi``, and two baselines.

Both MPC planners replan at every control step over a receding horizon:
each iteration samples ``n_candidates`` action sequences around a mean plan,
rolls all of them out through the dynamics together (one batch query per
horizon step, :func:`casml.planning.base.unroll_returns`), scores them with
the task and moves the mean; the first action of the result is executed.
The next step starts from the previous plan shifted by one step (warm
start), its last action repeated.  The mean plan itself is always one of the
candidates (the first), so a step never loses a plan it already had.

Every draw comes from the generator passed to :meth:`~casml.planning.base.Planner.plan`,
so a seed reproduces the plans; memory is bounded by the arrays of one
iteration, ``n_candidates × (horizon + 1) × state_dim`` floats.

``cem`` (cross-entropy method)
    Gaussian sampling per step and action dimension, clipped to the action
    box; the ``n_elites`` best sequences refit the mean and the standard
    deviation (smoothed by ``momentum``); the standard deviation starts at
    ``init_std`` of the half-range and never falls below ``min_std`` of it.
    ``keep_elites`` of the best sequences of an iteration replace the last
    samples of the next one, and, shifted by one step, of the next control
    step's first iteration (iCEM's elite carry-over).
``mppi`` (model-predictive path integral)
    Gaussian perturbations of fixed ``noise_std`` (of the half-range); the new
    mean is the average of the candidates weighted by
    ``exp((R - max R) / (temperature · std R))``, the returns normalised by
    their spread so that ``temperature`` is unitless.

Both sample white noise by default; ``noise_beta > 0`` samples colored
noise, correlated along the horizon (:mod:`casml.planning.noise`; iCEM,
Pinneri et al. 2020), whose smoother sequences a small population covers
better.

Baselines that ignore the dynamics, for the same loop:

``random``
    Uniform in the action box at every step.
``straight_line``
    For Cartesian reaching (actions are hand displacements): a step of at most
    the action box straight at the target.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from casml.planning.base import (
    MAX_CANDIDATES,
    MAX_HORIZON,
    MAX_ITERATIONS,
    Dynamics,
    PlannerParams,
    PlanResult,
    _CommonParams,
    action_box,
    memory_problem,
    unroll_returns,
)
from casml.planning.base import Planner as _Planner
from casml.planning.noise import colored_noise

if TYPE_CHECKING:
    from casml.planning.tasks import Task

__all__ = ["CEMPlanner", "MPPIPlanner", "RandomPlanner", "StraightLinePlanner"]

_SHOWN = 16
"""Candidate rollouts of the last iteration kept in a :class:`PlanResult` (for the recording)."""


class _MPCParams(_CommonParams):
    n_candidates: int = Field(
        300,
        ge=2,
        le=MAX_CANDIDATES,
        description="Action sequences sampled per iteration (2 to 1,000,000).",
    )
    horizon: int = Field(
        15, ge=1, le=MAX_HORIZON, description="Steps each sequence looks ahead (1 to 10,000)."
    )
    iterations: int = Field(
        3,
        ge=1,
        le=MAX_ITERATIONS,
        description="Sampling iterations per control step (1 to 1,000).",
    )
    warm_start: bool = Field(
        True,
        description="Start each step from the previous plan shifted by one step (else from "
        "the middle of the action box).",
    )
    noise_beta: float = Field(
        0.0,
        ge=0,
        le=4,
        allow_inf_nan=False,
        description="Spectral exponent of the sampling noise along the horizon, 0 to 4 "
        "(casml.planning.noise): 0 white, 2 smooth sequences (iCEM's colored noise).",
    )


class _SamplingMPC(_Planner):
    """Shared loop of :class:`CEMPlanner` and :class:`MPPIPlanner`."""

    params: Any

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self._mean: NDArray | None = None
        self._kept: NDArray | None = None

    def reset(self) -> None:
        """Forget the warm start: the next plan starts from the middle of the action box."""
        self._mean = None
        self._kept = None

    def planned_memory(self, state_dim: int, action_dim: int) -> tuple[int, tuple[str, ...]]:
        """One iteration's arrays: ``n_candidates × (horizon + 1) × (state_dim + action_dim)``.

        Measured with ``tracemalloc`` on an exact integrator: a plan's peak is
        5.0-5.1 times that many float64s (the sequences, the rolled-out
        states, the rewards and their temporaries); the estimate takes 6.

        Parameters
        ----------
        state_dim, action_dim : int
            The robot's dimensions.

        Returns
        -------
        (int, tuple of str)
            Bytes, and ``("n_candidates", "horizon")``.
        """
        p = self.params
        floats = p.n_candidates * (p.horizon + 1) * (state_dim + action_dim)
        return 6 * 8 * floats, ("n_candidates", "horizon")

    def _initial_mean(self, low: NDArray, high: NDArray) -> NDArray:
        horizon = self.params.horizon
        middle = np.broadcast_to((low + high) / 2.0, (horizon, len(low)))
        if self._mean is None or not self.params.warm_start:
            return np.array(middle)
        shifted = np.empty_like(self._mean)
        shifted[:-1] = self._mean[1:]
        shifted[-1] = self._mean[-1]
        return shifted

    def plan(
        self, state: NDArray, dynamics: Dynamics, task: Task, rng: np.random.Generator
    ) -> PlanResult:
        """One control step: iterate, keep the plan for the next step, return its first action.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state.
        dynamics : casml.planning.base.Dynamics
            What to roll out through.
        task : casml.planning.tasks.Task
            Reward and termination.
        rng : numpy.random.Generator
            The only source of randomness.

        Returns
        -------
        casml.planning.base.PlanResult
            ``extras``: ``failed_fraction`` (rollouts of the last iteration
            with a failed prediction) and ``iterations``.

        Raises
        ------
        ValueError
            When its arrays would exceed :data:`~casml.planning.base.MEMORY_BOUND`
            (naming ``n_candidates`` and ``horizon``), before any is allocated.
        """
        p = self.params
        space = dynamics.space
        problem = memory_problem(self, space.state_dim, space.action_dim)
        if problem is not None:
            raise ValueError(problem)
        low, high = action_box(space)
        half = (high - low) / 2.0
        mean = self._initial_mean(low, high)
        std = self._initial_std(half)
        calls0 = dynamics.n_calls
        best_return, best_plan, best_states = -np.inf, mean, None
        failed_fraction = 0.0
        states = None
        kept = self._shifted_kept()
        for _ in range(p.iterations):
            if p.noise_beta == 0.0:
                noise = rng.standard_normal((p.n_candidates, p.horizon, len(low)))
            else:
                noise = colored_noise(rng, p.n_candidates, p.horizon, len(low), p.noise_beta)
            noise[0] = 0.0  # the mean plan itself
            candidates = np.clip(mean + std * noise, low, high)
            if kept is not None:  # carried-over elites replace the last samples
                candidates[len(candidates) - len(kept) :] = kept
            returns, states, ok = unroll_returns(
                dynamics,
                task,
                state,
                candidates,
                rng,
                successor=p.successor,
                gamma=p.gamma,
                failure_penalty=p.failure_penalty,
            )
            i = int(np.argmax(returns))
            if returns[i] > best_return:
                best_return, best_plan, best_states = float(returns[i]), candidates[i], states[i]
            failed_fraction = float(np.mean(~ok[:, -1]))
            kept = self._keep(candidates, returns)
            mean, std = self._update(mean, std, candidates, returns, half)
        chosen = self._chosen(mean, best_plan)
        self._mean = chosen.copy()
        self._kept = kept
        shown = shown_returns = None
        if states is not None:
            top = np.argsort(-returns, kind="stable")[:_SHOWN]
            shown, shown_returns = states[top], returns[top]
        return PlanResult(
            action=chosen[0].copy(),
            plan=chosen.copy(),
            predicted=None if best_states is None else best_states.copy(),
            value=best_return,
            n_calls=dynamics.n_calls - calls0,
            candidates=shown,
            candidate_returns=shown_returns,
            best=None if shown is None else 0,
            extras={"failed_fraction": failed_fraction, "iterations": p.iterations},
        )

    def _shifted_kept(self) -> NDArray | None:
        """The last step's kept sequences shifted by one step (last action repeated)."""
        if self._kept is None or not self.params.warm_start:
            return None
        shifted = np.empty_like(self._kept)
        shifted[:, :-1] = self._kept[:, 1:]
        shifted[:, -1] = self._kept[:, -1]
        return shifted

    def _keep(self, candidates: NDArray, returns: NDArray) -> NDArray | None:
        """Sequences carried into the next iteration (none: only :class:`CEMPlanner` keeps)."""
        return None

    def _chosen(self, mean: NDArray, best: NDArray) -> NDArray:
        return mean

    def _initial_std(self, half: NDArray) -> NDArray:
        raise NotImplementedError

    def _update(
        self, mean: NDArray, std: NDArray, candidates: NDArray, returns: NDArray, half: NDArray
    ) -> tuple[NDArray, NDArray]:
        raise NotImplementedError


class CEMPlanner(_SamplingMPC):
    """Cross-entropy-method MPC: Gaussian sampling refitted to the best sequences each iteration.

    Parameters
    ----------
    params : CEMPlanner.Params, optional
        Or keywords (the fields of ``CEMPlanner.Params``): ``n_candidates``
        (300), ``horizon`` (15), ``iterations`` (3), ``n_elites`` (30),
        ``init_std`` (0.5), ``min_std`` (0.05), ``momentum`` (0.1),
        ``keep_elites`` (0), ``execute`` ("mean"), ``warm_start``,
        ``noise_beta`` (0.0), ``successor`` ("mean"),
        ``gamma`` (1.0), ``failure_penalty`` (100.0).

    Examples
    --------
    >>> import numpy as np
    >>> from casml.planning import CEMPlanner
    >>> from casml.testing.planning import IntegratorDynamics, TargetTask
    >>> dyn, task = IntegratorDynamics(), TargetTask(target=(0.5, -0.3))
    >>> planner = CEMPlanner(n_candidates=64, horizon=5, iterations=3, n_elites=8)
    >>> state = np.zeros(2)
    >>> for _ in range(12):
    ...     state = state + planner.plan(state, dyn, task, np.random.default_rng(0)).action
    >>> bool(np.linalg.norm(state - [0.5, -0.3]) < 0.05)
    True
    """

    name = "cem"

    class Params(_MPCParams):
        n_elites: int = Field(
            30, ge=1, description="Best sequences that refit the sampling (<= n_candidates)."
        )
        init_std: float = Field(
            0.5,
            gt=0,
            allow_inf_nan=False,
            description="Initial standard deviation of each action, as a fraction of half the "
            "action box's width.",
        )
        min_std: float = Field(
            0.05,
            ge=0,
            allow_inf_nan=False,
            description="Smallest standard deviation, as a fraction of half the action box's "
            "width.",
        )
        momentum: float = Field(
            0.1,
            ge=0,
            lt=1,
            allow_inf_nan=False,
            description="Weight of the old mean and standard deviation in each refit, in [0, 1).",
        )
        keep_elites: int = Field(
            0,
            ge=0,
            description="Best sequences of each iteration carried into the next one in place "
            "of the last samples, and (shifted by one step) into the next control step's "
            "first iteration (iCEM's elite carry-over); < n_candidates.",
        )
        execute: Literal["mean", "best"] = Field(
            "mean",
            description="Which plan's first action is executed (and warm-starts the next step): "
            "the refitted mean or the best sequence seen.",
        )

        @model_validator(mode="after")
        def _elites_fit(self) -> CEMPlanner.Params:
            if self.n_elites > self.n_candidates:
                raise ValueError(
                    f"n_elites ({self.n_elites}) must not exceed n_candidates ({self.n_candidates})"
                )
            if self.keep_elites >= self.n_candidates:
                raise ValueError(
                    f"keep_elites ({self.keep_elites}) must be below n_candidates "
                    f"({self.n_candidates}): the mean plan is always sampled"
                )
            return self

    params: Params

    def _initial_std(self, half: NDArray) -> NDArray:
        return np.broadcast_to(self.params.init_std * half, (self.params.horizon, len(half))).copy()

    def _update(
        self, mean: NDArray, std: NDArray, candidates: NDArray, returns: NDArray, half: NDArray
    ) -> tuple[NDArray, NDArray]:
        p = self.params
        elites = candidates[np.argsort(-returns, kind="stable")[: p.n_elites]]
        new_mean = p.momentum * mean + (1.0 - p.momentum) * elites.mean(axis=0)
        new_std = p.momentum * std + (1.0 - p.momentum) * elites.std(axis=0)
        return new_mean, np.maximum(new_std, p.min_std * half)

    def _keep(self, candidates: NDArray, returns: NDArray) -> NDArray | None:
        k = self.params.keep_elites
        if k == 0:
            return None
        return candidates[np.argsort(-returns, kind="stable")[:k]].copy()

    def _chosen(self, mean: NDArray, best: NDArray) -> NDArray:
        return best if self.params.execute == "best" else mean


class MPPIPlanner(_SamplingMPC):
    """Model-predictive path integral control: the plan moves to the return-weighted mean.

    Parameters
    ----------
    params : MPPIPlanner.Params, optional
        Or keywords: ``n_candidates`` (300), ``horizon`` (15), ``iterations``
        (3), ``noise_std`` (0.3), ``temperature`` (0.5), ``warm_start``,
        ``noise_beta`` (0.0), ``successor``, ``gamma``, ``failure_penalty``.
    """

    name = "mppi"

    class Params(_MPCParams):
        noise_std: float = Field(
            0.3,
            gt=0,
            allow_inf_nan=False,
            description="Standard deviation of the perturbations, as a fraction of half the "
            "action box's width.",
        )
        temperature: float = Field(
            0.5,
            gt=0,
            allow_inf_nan=False,
            description="Temperature of the weights exp((R - max R) / (temperature · std R)); "
            "unitless (the returns are normalised by their standard deviation).",
        )

    params: Params

    def _initial_std(self, half: NDArray) -> NDArray:
        return np.broadcast_to(
            self.params.noise_std * half, (self.params.horizon, len(half))
        ).copy()

    def _update(
        self, mean: NDArray, std: NDArray, candidates: NDArray, returns: NDArray, half: NDArray
    ) -> tuple[NDArray, NDArray]:
        spread = float(np.std(returns))
        if not np.isfinite(spread) or spread == 0.0:
            return mean, std
        weights = np.exp((returns - returns.max()) / (self.params.temperature * spread))
        weights /= weights.sum()
        return np.einsum("n,nhd->hd", weights, candidates), std


# --------------------------------------------------------------------------- baselines
class RandomPlanner(_Planner):
    """Uniform random actions in the action box (a baseline; ignores the dynamics).

    Parameters
    ----------
    params : RandomPlanner.Params, optional
        No parameters.
    """

    name = "random"
    uses_dynamics = False
    Params = PlannerParams

    def plan(
        self, state: NDArray, dynamics: Dynamics, task: Task, rng: np.random.Generator
    ) -> PlanResult:
        """A uniform draw in the action box.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state, in the state's units.
        dynamics : casml.planning.base.Dynamics
            Only its ``space`` is read.
        task : casml.planning.tasks.Task
            The episode's task: reward and termination.
        rng : numpy.random.Generator
            The source of every random draw.

        Returns
        -------
        casml.planning.base.PlanResult
            The drawn action (no plan, no prediction).
        """
        low, high = action_box(dynamics.space)
        return PlanResult(action=rng.uniform(low, high))


class StraightLinePlanner(_Planner):
    """Step straight at the reach target (Cartesian control; a baseline).

    The action is ``target - hand``, scaled down to fit the action box, then
    to the backend's step cap when it has one (the backend clips it anyway).

    Parameters
    ----------
    params : StraightLinePlanner.Params, optional
        Or ``gain`` (1.0): the fraction of the gap commanded per step.
    """

    name = "straight_line"
    uses_dynamics = False

    class Params(PlannerParams):
        gain: float = Field(
            1.0,
            gt=0,
            le=1,
            allow_inf_nan=False,
            description="Fraction of the remaining gap commanded per step, in (0, 1].",
        )

    params: Params

    def plan(
        self, state: NDArray, dynamics: Dynamics, task: Task, rng: np.random.Generator
    ) -> PlanResult:
        """The capped step at the target.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state, in the state's units.
        dynamics : casml.planning.base.Dynamics
            Its ``space``: actions must be displacements of the hand.
        task : casml.planning.tasks.Task
            A reach task (``target``, ``hand_index``).
        rng : numpy.random.Generator
            Unused.

        Returns
        -------
        casml.planning.base.PlanResult
            The capped step at the target (no plan, no prediction).

        Raises
        ------
        ValueError
            When actions are not hand displacements or the task has no target.
        """
        space = dynamics.space
        target = getattr(task, "target", None)
        if not space.action_is_displacement or target is None:
            raise ValueError(
                "straight_line needs Cartesian displacement actions and a reach task "
                f"(action_is_displacement={space.action_is_displacement}, task {task!r})"
            )
        low, high = action_box(space)
        hand = state[task.hand_index]  # type: ignore[attr-defined]
        step = self.params.gain * (np.asarray(target) - hand)
        # scale (keeping the direction) into the box, then into the ball the box encloses
        ratio = np.max(np.where(step > 0, step / high, np.where(step < 0, step / low, 0.0)))
        if ratio > 1.0:
            step = step / ratio
        cap = float(np.min(high))
        norm = float(np.linalg.norm(step))
        if norm > cap:
            step = step * (cap / norm)
        return PlanResult(action=step)
