"""What planners plan on and what they return: dynamics, rollouts, the planner base class.

A planner chooses an action from a state by looking ahead through some
*dynamics*: a learned model (:class:`ModelDynamics`, any
:class:`casml.TransitionModel` through ``successors_batch``) or the simulator
itself (an *oracle*, :mod:`casml.planning.oracle`).  It scores what it sees
with a *task* (:mod:`casml.planning.tasks`): a vectorised reward and
termination.  The same planner on either dynamics measures "model vs true
dynamics" with nothing else changed.

Dynamics
--------
Every dynamics has ``space`` (a :class:`casml.SpaceInfo`: dimensions and the
action box the planners sample in), ``n_calls`` (batch queries so far) and

``unroll(state, actions, rng, successor) -> (states, ok)``
    ``actions`` of shape (n_sequences, horizon, action_dim) from the one
    start ``state``; ``states`` (n_sequences, horizon + 1, state_dim),
    ``ok`` (n_sequences, horizon) False from the first step with no
    prediction on (its state and the later ones repeat the last predicted).

:class:`MarkovDynamics` (the models and the Pendulum equations) builds the
rollout from ``step(states, actions, rng, successor) -> (next_states, ok)``,
one batch call per horizon step for all the sequences together, which value
iteration uses too.  ``sync(backend)`` is called before each plan: an oracle
copies the simulator's current state there; a model does nothing.

Rollout returns
---------------
:func:`unroll_returns` scores sequences with a task: the discounted sum of
``task.reward`` over the steps taken; a sequence stops at the step after
which ``task.terminated`` holds (no reward after it), and one whose
prediction fails at step ``t`` is charged ``failure_penalty`` for each of
the ``horizon - t`` steps it could not predict, so a planner avoids what the
model does not know.  Steps after an end are not queried: the batch of step
``t`` holds only the sequences still running.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from casml.errors import ConfigError
from casml.utils.validation import issues_from_validation_error, numbers_only

if TYPE_CHECKING:
    from casml.learner.protocols import SpaceInfo
    from casml.planning.tasks import Task

__all__ = [
    "Dynamics",
    "MarkovDynamics",
    "ModelDynamics",
    "PlanResult",
    "Planner",
    "PlannerParams",
    "PlannerPolicy",
    "Successor",
    "action_box",
    "memory_problem",
    "unroll_returns",
]

Successor = Literal["sample", "mean"]
"""How a model's successor distribution becomes one next state: a draw, or its mean."""

MAX_HORIZON = 10_000
"""Largest look-ahead of a planner, steps."""
MAX_CANDIDATES = 1_000_000
"""Most action sequences a sampling planner draws per iteration."""
MAX_ITERATIONS = 1_000
"""Most sampling iterations per control step."""
MAX_STEPS = 100_000
"""Largest episode cap of a task, steps."""
MEMORY_BOUND = 2 * 1024**3
"""Largest working memory a planner may plan for, bytes (2 GiB); checked before a run.

A planner estimates its own (:meth:`Planner.planned_memory`) from its
parameters and the robot's dimensions, so a config whose arrays could not be
allocated is refused at validation, naming the fields, instead of growing
until the kernel kills the process.
"""


def action_box(space: SpaceInfo) -> tuple[NDArray, NDArray]:
    """The finite action box of a space, as two arrays.

    Parameters
    ----------
    space : casml.SpaceInfo
        The robot's spaces.

    Returns
    -------
    low : ndarray of shape (action_dim,)
        The lower bound of each action dimension, in the actions' units.
    high : ndarray of shape (action_dim,)
        The upper bound of each action dimension.

    Raises
    ------
    ValueError
        When a bound is infinite (a planner samples inside the box), naming the axis.
    """
    low = np.asarray(space.action_low, dtype=float)
    high = np.asarray(space.action_high, dtype=float)
    bad = np.flatnonzero(~(np.isfinite(low) & np.isfinite(high)))
    if len(bad):
        name = space.action_names[int(bad[0])]
        raise ValueError(
            f"planners sample inside the action box, but action {name!r} has an infinite "
            f"bound ({low[bad[0]]}, {high[bad[0]]})"
        )
    return low, high


# --------------------------------------------------------------------------- dynamics
@runtime_checkable
class Dynamics(Protocol):
    """What a planner looks ahead through (see the module docstring)."""

    space: SpaceInfo
    n_calls: int

    def sync(self, backend: Any) -> None:
        """Match the simulator's current state (oracles); called before each plan.

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator the episode runs on.
        """
        ...

    def unroll(
        self,
        state: NDArray,
        actions: NDArray,
        rng: np.random.Generator,
        successor: Successor,
        until: Callable[[NDArray], NDArray] | None = None,
    ) -> tuple[NDArray, NDArray]:
        """Roll action sequences out from one state.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The start of every sequence.
        actions : ndarray of shape (n, horizon, action_dim)
            The sequences.
        rng : numpy.random.Generator
            Source of any draw.
        successor : {"sample", "mean"}
            How a distribution of successors becomes one state.
        until : callable, optional
            ``until(next_states) -> bool array``: where a sequence ends.

        Returns
        -------
        states : ndarray of shape (n, horizon + 1, state_dim)
            The predicted states of each sequence, its start first.
        ok : ndarray of bool, shape (n, horizon)
            False from a sequence's first step with no prediction on.
        """
        ...


class MarkovDynamics:
    """Dynamics whose next state depends on the state and action only (one ``step`` per call).

    Subclasses implement :meth:`step`; :meth:`unroll` calls it once per
    horizon step with every sequence still running.

    Parameters
    ----------
    space : casml.SpaceInfo
        The robot's spaces.

    Attributes
    ----------
    n_calls : int
        Calls of :meth:`step` so far (each one batch query of the model).

    Notes
    -----
    Value iteration also reads, where they exist, ``state_set`` (sampled
    states for its MDP: a model's retained states, see
    :class:`ModelDynamics`; for an oracle the caller sets the states its
    episodes visited), ``action_set`` (sampled actions, for its k-means
    action set) and ``version`` (changes when the dynamics change, e.g. a
    model's experience count: the MDP is rebuilt then).
    """

    markov: ClassVar[bool] = True

    def __init__(self, space: SpaceInfo) -> None:
        self.space = space
        self.n_calls = 0

    def sync(self, backend: Any) -> None:
        """Nothing to match: the state is the whole story.

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator the episode runs on (unused).
        """

    def step(
        self, states: NDArray, actions: NDArray, rng: np.random.Generator, successor: Successor
    ) -> tuple[NDArray, NDArray]:
        """Next states of many (state, action) pairs at once.

        Parameters
        ----------
        states : ndarray of shape (n, state_dim)
            States, one per row, in the state's units.
        actions : ndarray of shape (n, action_dim)
            Actions, one per row, in the actions' units.
        rng : numpy.random.Generator
            Source of any draw.
        successor : {"sample", "mean"}
            A draw from a distribution of successors, or its mean.

        Returns
        -------
        next_states : ndarray of shape (n, state_dim)
            NaN rows where ``ok`` is False.
        ok : ndarray of bool, shape (n,)
            False where there is no prediction.
        """
        raise NotImplementedError(f"{type(self).__name__}.step is not implemented")

    def unroll(
        self,
        state: NDArray,
        actions: NDArray,
        rng: np.random.Generator,
        successor: Successor,
        until: Callable[[NDArray], NDArray] | None = None,
    ) -> tuple[NDArray, NDArray]:
        """Roll sequences out from one state, one :meth:`step` per horizon step.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The start of every sequence.
        actions : ndarray of shape (n, horizon, action_dim)
            The sequences.
        rng : numpy.random.Generator
            Source of any draw.
        successor : {"sample", "mean"}
            See :meth:`step`.
        until : callable, optional
            ``until(next_states) -> bool array``: a sequence whose new state
            satisfies it ends there (a task's termination); its later steps
            are not queried and stay ``ok``, its state repeating.

        Returns
        -------
        states : ndarray of shape (n, horizon + 1, state_dim)
            After a failed step (or an end), the last predicted state repeats.
        ok : ndarray of bool, shape (n, horizon)
            False from a sequence's first failed step on.
        """
        n, horizon, _ = actions.shape
        states = np.empty((n, horizon + 1, len(state)))
        states[:, 0] = state
        ok = np.ones((n, horizon), dtype=bool)
        alive = np.arange(n)
        for t in range(horizon):
            if len(alive) == 0:
                states[:, t + 1] = states[:, t]
                continue
            nxt, good = self.step(states[alive, t], actions[alive, t], rng, successor)
            states[:, t + 1] = states[:, t]
            states[alive[good], t + 1] = nxt[good]
            ok[alive[~good], t:] = False
            alive = alive[good]
            if until is not None and len(alive):
                alive = alive[~np.asarray(until(states[alive, t + 1]), dtype=bool)]
        return states, ok


class ModelDynamics(MarkovDynamics):
    """A transition model as dynamics: one ``successors_batch`` call per step.

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model (CASML or any other).
    space : casml.SpaceInfo
        The robot's spaces.

    Notes
    -----
    ``successor="sample"`` draws one candidate per query with one uniform
    each against the cumulative probabilities
    (:meth:`casml.SuccessorsBatch.sample`); ``"mean"`` takes the
    probability-weighted mean of the candidates.  A query with no candidate
    (an empty slice) is a failed prediction.
    """

    def __init__(self, model: Any, space: SpaceInfo) -> None:
        super().__init__(space)
        self.model = model

    @property
    def state_set(self) -> NDArray | None:
        """The model's retained case states (None for a model without a case base)."""
        case_base = getattr(self.model, "case_base_", None)
        return None if case_base is None else case_base.states

    @property
    def action_set(self) -> NDArray | None:
        """The model's retained case actions (None without a case base)."""
        case_base = getattr(self.model, "case_base_", None)
        return None if case_base is None else case_base.actions

    @property
    def version(self) -> Any:
        """The model's experience count: it changes when the model learns."""
        return getattr(self.model, "n_observations_", None)

    def step(
        self, states: NDArray, actions: NDArray, rng: np.random.Generator, successor: Successor
    ) -> tuple[NDArray, NDArray]:
        """Next states through ``model.successors_batch`` (see :meth:`MarkovDynamics.step`).

        Parameters
        ----------
        states : ndarray of shape (n, state_dim)
            States, one per row, in the state's units.
        actions : ndarray of shape (n, action_dim)
            Actions, one per row, in the actions' units.
        rng : numpy.random.Generator
            The source of every random draw.
        successor : {"sample", "mean"}

        Returns
        -------
        next_states : ndarray of shape (n, state_dim)
            The predicted next states; NaN rows where ``ok`` is False.
        ok : ndarray of bool, shape (n,)
            False where the model has no candidate successor.
        """
        self.n_calls += 1
        batch = self.model.successors_batch(states, actions)
        ok = ~batch.failed
        if successor == "sample":
            return batch.sample(rng), ok
        return successor_means(batch), ok


def successor_means(batch: Any) -> NDArray:
    """The probability-weighted mean candidate of each query; NaN for a query with none.

    Parameters
    ----------
    batch : casml.SuccessorsBatch

    Returns
    -------
    ndarray of shape (n_queries, state_dim)
        The mean candidate of each query; NaN rows for queries without one.
    """
    counts = batch.counts
    out = np.full((len(counts), batch.states.shape[1]), np.nan)
    ok = counts > 0
    if ok.any():
        weighted = batch.states * batch.probs[:, None]
        starts = batch.offsets[:-1][ok]
        out[ok] = np.add.reduceat(weighted, starts, axis=0)
    return out


def unroll_returns(
    dynamics: Dynamics,
    task: Task,
    state: NDArray,
    actions: NDArray,
    rng: np.random.Generator,
    *,
    successor: Successor = "mean",
    gamma: float = 1.0,
    failure_penalty: float = 0.0,
) -> tuple[NDArray, NDArray, NDArray]:
    """Roll sequences out and score them with a task (see the module docstring).

    Parameters
    ----------
    dynamics : Dynamics
        What to roll out through.
    task : casml.planning.tasks.Task
        Its vectorised ``reward(states, actions, next_states)`` and
        ``terminated(next_states)``.
    state : ndarray of shape (state_dim,)
        The start.
    actions : ndarray of shape (n, horizon, action_dim)
        The sequences.
    rng : numpy.random.Generator
        Source of any draw.
    successor : {"sample", "mean"}, default="mean"
        How a model's successors become one state.
    gamma : float, default=1.0
        Discount per step.
    failure_penalty : float, default=0.0
        Charged (subtracted) per step a sequence could not predict.

    Returns
    -------
    returns : ndarray of shape (n,)
        The discounted return of each sequence, in the task's reward units.
    states : ndarray of shape (n, horizon + 1, state_dim)
        The states each sequence visited (see :meth:`Dynamics.unroll`).
    ok : ndarray of bool, shape (n, horizon)
        False from a sequence's first failed prediction on.
    """
    n, horizon, _ = actions.shape
    unroll = getattr(dynamics, "unroll", None)
    if unroll is None:  # casml 0.1's name of the method
        warnings.warn(
            f"{type(dynamics).__name__}.rollout is Dynamics.unroll in casml 0.2; rename the method",
            DeprecationWarning,
            stacklevel=2,
        )
        unroll = dynamics.rollout  # type: ignore[attr-defined]
    states, ok = unroll(state, actions, rng, successor, task.terminated)
    s0 = states[:, :-1].reshape(n * horizon, -1)
    s1 = states[:, 1:].reshape(n * horizon, -1)
    a = actions.reshape(n * horizon, -1)
    rewards = np.asarray(task.reward(s0, a, s1), dtype=float).reshape(n, horizon)
    ended = np.asarray(task.terminated(s1), dtype=bool).reshape(n, horizon)
    # a step counts while the sequence runs: predicted, and no end before it
    before_end = np.concatenate([np.ones((n, 1), dtype=bool), ~ended[:, :-1]], axis=1)
    running = np.logical_and.accumulate(before_end, axis=1) & ok
    discount = gamma ** np.arange(horizon)
    rewards = np.where(running, rewards, 0.0)
    returns = rewards @ discount
    if failure_penalty:
        stopped_by_end = np.logical_and.accumulate(before_end, axis=1)
        failed = stopped_by_end & ~ok  # steps lost to a failed prediction (not to an end)
        returns -= failure_penalty * (failed * discount).sum(axis=1)
    return returns, states, ok


# --------------------------------------------------------------------------- planners
class PlannerParams(BaseModel):
    """Base of every planner's parameter model: frozen, unknown keys forbidden, numbers only."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    _numbers_only = field_validator("*", mode="before")(numbers_only)


class _CommonParams(PlannerParams):
    """The parameters every look-ahead planner shares."""

    successor: Successor = Field(
        "mean",
        description="How a model's successor distribution becomes the next state of a "
        "rollout: 'mean' (the probability-weighted mean of the candidates) or 'sample' (one "
        "candidate drawn per rollout and step).",
    )
    gamma: float = Field(
        1.0, gt=0, le=1, allow_inf_nan=False, description="Discount per step, in (0, 1]."
    )
    failure_penalty: float = Field(
        100.0,
        ge=0,
        allow_inf_nan=False,
        description="Charged per step a rollout could not predict (no candidate successor), "
        "in the task's reward units (>= 0).",
    )


def memory_problem(planner: Planner, state_dim: int, action_dim: int) -> str | None:
    """Why ``planner`` would need more than :data:`MEMORY_BOUND`, or None if it would not.

    Parameters
    ----------
    planner : Planner
        A built planner.
    state_dim, action_dim : int
        The robot's dimensions.

    Returns
    -------
    str or None
        The message, naming the parameters and the bytes, or None.
    """
    needed, fields = planner.planned_memory(state_dim, action_dim)
    if needed <= MEMORY_BOUND:
        return None
    return (
        f"{planner.name} would need about {needed / 1024**3:.3g} GiB of working memory "
        f"(set by {', '.join(fields)}, with state_dim={state_dim} and "
        f"action_dim={action_dim}); casml plans for at most {MEMORY_BOUND / 1024**3:g} GiB: "
        f"lower {' or '.join(fields)}"
    )


@dataclass(frozen=True, eq=False)
class PlanResult:
    """What one call of :meth:`Planner.plan` found.

    Attributes
    ----------
    action : ndarray of shape (action_dim,)
        The action to take now.
    plan : ndarray of shape (horizon, action_dim) or None
        The planned sequence that starts with it (None for a planner without one).
    predicted : ndarray of shape (horizon + 1, state_dim) or None
        The states the best sequence was predicted to visit.
    value : float
        The predicted return of the plan (NaN when there is none).
    n_calls : int
        Batch queries of the dynamics made by this plan.
    candidates : ndarray of shape (n_shown, horizon + 1, state_dim) or None
        Some candidate rollouts of the last iteration (for the recording):
        the ``n_shown`` with the highest predicted returns, best first
        (sampling MPC: ``min(16, n_candidates)``); None for a planner without
        rollouts.
    candidate_returns : ndarray of shape (n_shown,) or None
        Their predicted returns, in the task's reward units.
    best : int or None
        The index in ``candidates`` of the best rollout of the last iteration
        (0: they are sorted); None without candidates.
    extras : dict
        Planner-specific numbers (failed rollouts, iterations...).
    """

    action: NDArray
    plan: NDArray | None = None
    predicted: NDArray | None = None
    value: float = math.nan
    n_calls: int = 0
    candidates: NDArray | None = None
    candidate_returns: NDArray | None = None
    best: int | None = None
    extras: dict[str, Any] = field(default_factory=dict)


class Planner:
    """Base class of planners (kind ``planner``): validated parameters, one plan per step.

    Subclasses set ``name`` and ``Params`` (a :class:`PlannerParams`
    subclass) and implement :meth:`plan`; :meth:`reset` (a new episode) and
    :meth:`prepare` (before an episode, with the dynamics and the task: value
    iteration builds its MDP there) default to nothing.  Parameters are
    validated at construction, as a strategy's are.

    Parameters
    ----------
    params : PlannerParams, optional
        A ready parameter model, positional only; otherwise ``**kwargs``.
    **kwargs
        The fields of the subclass's ``Params``.

    Raises
    ------
    casml.ConfigError
        Naming ``planner.<field>`` for an invalid value.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type[PlannerParams]] = PlannerParams
    needs_markov: ClassVar[bool] = False
    """Whether the planner needs ``step`` (:class:`MarkovDynamics`), not only ``rollout``."""
    uses_dynamics: ClassVar[bool] = True
    """False for the baselines that ignore the dynamics (random, straight line)."""

    def __init__(self, params: BaseModel | None = None, /, **kwargs: Any) -> None:
        if params is not None and kwargs:
            raise TypeError("pass either a Params model or keyword parameters, not both")
        if params is None or not isinstance(params, self.Params):
            values = kwargs if params is None else params.model_dump()
            try:
                params = self.Params(**values)
            except ValidationError as exc:
                raise ConfigError(issues_from_validation_error(exc, prefix="planner")) from None
        self.params = params

    def get_config(self) -> dict[str, Any]:
        """The config section that rebuilds this planner: ``{"name": ..., **params}``.

        Returns
        -------
        dict
            JSON-able: ``name`` and every parameter.
        """
        return {"name": self.name, **self.params.model_dump(mode="json")}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.model_dump().items())
        return f"{type(self).__name__}({args})"

    def planned_memory(self, state_dim: int, action_dim: int) -> tuple[int, tuple[str, ...]]:
        """The working memory this planner's parameters plan for, and the fields that set it.

        Parameters
        ----------
        state_dim, action_dim : int
            The robot's dimensions.

        Returns
        -------
        (int, tuple of str)
            Bytes (an estimate from the array shapes; the default: 0, a
            planner without arrays of its own) and the parameters it grows with.
        """
        return 0, ()

    def reset(self) -> None:
        """Start an episode: forget the warm start (the default keeps nothing)."""

    def prepare(self, dynamics: Dynamics, task: Task, rng: np.random.Generator) -> None:
        """Get ready for an episode with these dynamics and this task (default: nothing).

        Parameters
        ----------
        dynamics : Dynamics
            What the episode's plans look ahead through.
        task : casml.planning.tasks.Task
            The episode's task (its target drawn).
        rng : numpy.random.Generator
            Source of any draw.
        """

    def plan(
        self, state: NDArray, dynamics: Dynamics, task: Task, rng: np.random.Generator
    ) -> PlanResult:
        """Choose the action for ``state``.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state.
        dynamics : Dynamics
            What to look ahead through.
        task : casml.planning.tasks.Task
            Reward and termination.
        rng : numpy.random.Generator
            The only source of randomness.

        Returns
        -------
        PlanResult
            The action to take, with the plan and what it predicts.
        """
        raise NotImplementedError(f"{type(self).__name__}.plan is not implemented")

    def policy(self, dynamics: Dynamics, task: Task, backend: Any = None) -> PlannerPolicy:
        """This planner as a :class:`casml.Policy` on fixed dynamics and task.

        Parameters
        ----------
        dynamics : Dynamics
            What the plans look ahead through (a model or an oracle).
        task : casml.planning.tasks.Task
            The episode's task: reward and termination.
        backend : casml.backends.Backend, optional
            Passed to ``dynamics.sync`` before each plan (an oracle's simulator).

        Returns
        -------
        PlannerPolicy
            A policy whose ``act`` plans with this planner.
        """
        return PlannerPolicy(self, dynamics, task, backend)


class PlannerPolicy:
    """A planner as a :class:`casml.Policy`: ``act`` plans and returns the first action.

    Parameters
    ----------
    planner : Planner
        The planner that chooses each action.
    dynamics : Dynamics
        What the plans look ahead through (a model or an oracle).
    task : casml.planning.tasks.Task
        The episode's task: reward and termination.
    backend : casml.backends.Backend or None
        Synced into the dynamics before each plan.

    Attributes
    ----------
    last : PlanResult or None
        The last plan.
    plan_seconds : list of float
        Wall time of each plan since :meth:`reset`.
    """

    n_steps = None

    def __init__(self, planner: Planner, dynamics: Dynamics, task: Task, backend: Any) -> None:
        self.planner, self.dynamics, self.task, self.backend = planner, dynamics, task, backend
        self.last: PlanResult | None = None
        self.plan_seconds: list[float] = []

    @property
    def action_dim(self) -> int:
        """Length of an action vector."""
        return self.dynamics.space.action_dim

    def reset(self) -> None:
        """Start an episode: the planner forgets its warm start."""
        self.planner.reset()
        self.last = None
        self.plan_seconds = []

    def act(self, state: NDArray, t: int, rng: np.random.Generator) -> NDArray:
        """Plan from ``state`` and return the action to take.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state, in the state's units.
        t : int
            The step (unused: the planner replans from the state).
        rng : numpy.random.Generator
            The source of every random draw.

        Returns
        -------
        ndarray of shape (action_dim,)
            The planned action to take now.
        """
        start = time.perf_counter()
        if self.backend is not None:
            self.dynamics.sync(self.backend)
        self.last = self.planner.plan(np.asarray(state, dtype=float), self.dynamics, self.task, rng)
        self.plan_seconds.append(time.perf_counter() - start)
        return self.last.action
