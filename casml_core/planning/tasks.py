"""Tasks (kind ``task``): what a planner optimises and how an episode is judged.

A task gives the planners a vectorised ``reward(states, actions,
next_states)`` and ``terminated(next_states)`` over batches of rows, and
the planning experiment the episode's own reward, end, cap and outcome.

``reach`` (:class:`ReachTask`)
    The Nao arm (either control): reach a target hand position drawn, per
    episode, from the reachable workspace (the forward kinematics of joint
    angles drawn around the start pose).  Reward ``-‖hand' - target‖`` (m)
    per step; success when the hand is within ``tolerance`` (10 mm), which
    ends the episode; at most ``max_steps`` steps.
``gym`` (:class:`GymTask`)
    A Gymnasium environment's own reward and termination for the episode,
    and the same reward computed in numpy from the state for planning
    (:data:`GYM_REWARDS`: Pendulum-v1's ``-(θ² + 0.1 θ̇² + 0.001 u²)``, θ
    from cos θ and sin θ; MountainCarContinuous-v0's; the MuJoCo
    InvertedPendulum-v5's and Reacher-v5's).  An optional, declared
    ``state_cost`` shapes what the planners score (never the episode's
    return): ``Σ_i w_i s'_i²`` of the next state is subtracted.

A task is bound to a backend once (:meth:`Task.bind`: where the hand is in
the state, which environment) and reset at each episode with a generator
(:meth:`Task.reset`: the reach target), so one seed draws the same targets
for every planner.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, Field, ValidationError, model_validator

from casml.errors import ConfigError
from casml.planning.base import MAX_STEPS, PlannerParams
from casml.utils.validation import issues_from_validation_error

__all__ = [
    "GYM_REWARDS",
    "GymReward",
    "GymTask",
    "ReachTask",
    "Task",
    "TaskParams",
    "inverted_pendulum_reward",
    "mountain_car_reward",
    "pendulum_reward",
    "reacher_reward",
]


class TaskParams(PlannerParams):
    """Base of every task's parameter model: frozen, unknown keys forbidden, numbers only."""


class Task:
    """Base class of tasks (kind ``task``).

    Subclasses set ``name`` and ``Params`` and implement :meth:`reward`;
    the other methods have defaults (no termination, no outcome, the
    reward of a step computed like the planners').

    Parameters
    ----------
    params : TaskParams, optional
        A ready parameter model, positional only; otherwise ``**kwargs``.
    **kwargs
        The fields of the subclass's ``Params``.

    Raises
    ------
    casml.ConfigError
        Naming ``task.<field>``.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type[TaskParams]] = TaskParams

    def __init__(self, params: BaseModel | None = None, /, **kwargs: Any) -> None:
        if params is not None and kwargs:
            raise TypeError("pass either a Params model or keyword parameters, not both")
        if params is None or not isinstance(params, self.Params):
            values = kwargs if params is None else params.model_dump()
            try:
                params = self.Params(**values)
            except ValidationError as exc:
                raise ConfigError(issues_from_validation_error(exc, prefix="task")) from None
        self.params = params

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.model_dump().items())
        return f"{type(self).__name__}({args})"

    # -- set-up ---------------------------------------------------------------------
    def bind(self, backend: Any) -> None:
        """Read what the task needs from the backend, once (default: nothing).

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator the episode runs on.

        Raises
        ------
        ValueError
            When the task cannot run on this backend, saying why.
        """

    def reset(self, backend: Any, rng: np.random.Generator) -> None:
        """Start an episode (default: nothing to draw).

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator (already reset).
        rng : numpy.random.Generator
            Source of the episode's draws (the reach target).
        """

    @property
    def max_steps(self) -> int:
        """The episode cap, steps."""
        return int(getattr(self.params, "max_steps", None) or 200)

    # -- what planners see -----------------------------------------------------------
    def reward(self, states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
        """Rewards of many steps at once.

        Parameters
        ----------
        states : ndarray of shape (n, state_dim)
            The states before each step, one per row, in the state's units.
        actions : ndarray of shape (n, action_dim)
            The action of each step, in the actions' units.
        next_states : ndarray of shape (n, state_dim)
            The states after each step, one per row.

        Returns
        -------
        ndarray of shape (n,)
            The reward of each step, in the task's reward units.
        """
        raise NotImplementedError(f"{type(self).__name__}.reward is not implemented")

    def terminated(self, next_states: NDArray) -> NDArray:
        """Which steps end the episode (default: none).

        Parameters
        ----------
        next_states : ndarray of shape (n, state_dim)
            The states after each step, one per row.

        Returns
        -------
        ndarray of bool, shape (n,)
            Whether each next state ends the episode.
        """
        return np.zeros(len(next_states), dtype=bool)

    # -- the real episode ----------------------------------------------------------------
    def step_reward(
        self, backend: Any, state: NDArray, action: NDArray, next_state: NDArray
    ) -> float:
        """The reward of a step taken in the simulator (default: :meth:`reward` of it).

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator the episode runs on.
        state : ndarray of shape (state_dim,)
            The state before the step.
        action : ndarray of shape (action_dim,)
            The action, as the backend applied it.
        next_state : ndarray of shape (state_dim,)
            The state after the step.

        Returns
        -------
        float
            The step's reward, in the task's reward units.
        """
        return float(self.reward(state[None], action[None], next_state[None])[0])

    def step_done(self, backend: Any, next_state: NDArray) -> bool:
        """Whether the step taken in the simulator ended the episode (default: :meth:`terminated`).

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator the episode runs on.
        next_state : ndarray of shape (state_dim,)
            The state after the step.

        Returns
        -------
        bool
            Whether the episode ends here.
        """
        return bool(self.terminated(next_state[None])[0])

    def outcome(self, state: NDArray) -> dict[str, Any]:
        """How an episode that ended in ``state`` went (default: nothing to judge).

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The last state.

        Returns
        -------
        dict
            ``success`` (bool or None) and ``final_distance`` (float or None).
        """
        return {"success": None, "final_distance": None}


# --------------------------------------------------------------------------- reach
class ReachTask(Task):
    """Reach a target hand position with the Nao arm (Cartesian or joint control).

    The target of each episode: joint angles drawn uniformly within
    ``target_spread`` of the backend's ``start_pose`` (clipped to the joint
    limits), mapped to the hand by the simulator's forward kinematics, and
    redrawn until it lies between ``min_distance`` and ``max_distance`` of
    the start pose's hand.

    Parameters
    ----------
    params : ReachTask.Params, optional
        Or keywords:

        tolerance : float, default=0.01
            Success radius, m.
        max_steps : int, default=100
            Episode cap, steps.
        target_spread : float, default=0.35
            Half-width of the joint-angle box targets are drawn in, rad.
        min_distance : float, default=0.02
            Smallest distance of a target from the start hand position, m.
        max_distance : float or None, default=None
            Largest one, m; None: no bound.
        terminate_on_success : bool, default=True
            End the episode when the hand is within ``tolerance``.

    Attributes
    ----------
    target : ndarray of shape (3,)
        The episode's target (after :meth:`reset`), torso frame, m.
    hand_index : ndarray of intp, shape (3,)
        Where ``x, y, z`` are in the state (after :meth:`bind`).
    """

    name = "reach"

    class Params(TaskParams):
        tolerance: float = Field(
            0.01, gt=0, allow_inf_nan=False, description="Success radius around the target, m."
        )
        max_steps: int = Field(
            100, ge=1, le=MAX_STEPS, description="Episode cap, steps (1 to 100,000)."
        )
        target_spread: float = Field(
            0.35,
            gt=0,
            allow_inf_nan=False,
            description="Half-width of the box around the start pose that target joint "
            "angles are drawn from, rad; the target is their hand position.",
        )
        min_distance: float = Field(
            0.02,
            ge=0,
            allow_inf_nan=False,
            description="Smallest distance of a target from the start pose's hand, m.",
        )
        max_distance: float | None = Field(
            None,
            gt=0,
            allow_inf_nan=False,
            description="Largest distance of a target from the start pose's hand, m; null: "
            "no bound.",
        )
        terminate_on_success: bool = Field(
            True, description="End the episode when the hand is within tolerance."
        )

        @model_validator(mode="after")
        def _distances_ordered(self) -> ReachTask.Params:
            if self.max_distance is not None and self.min_distance > self.max_distance:
                raise ValueError(
                    f"min_distance ({self.min_distance} m) must not exceed max_distance "
                    f"({self.max_distance} m): no target could be drawn"
                )
            return self

    params: Params

    def __init__(self, params: BaseModel | None = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self.target = np.full(3, np.nan)
        self.hand_index = np.arange(3)
        self._fk: Callable[[NDArray], NDArray] | None = None
        self._pose: NDArray | None = None
        self._limits: tuple[NDArray, NDArray] | None = None

    def bind(self, backend: Any) -> None:
        """Find ``x, y, z`` in the state and the backend's forward kinematics.

        Parameters
        ----------
        backend : casml.backends.Backend
            A Nao arm (anything with ``forward_kinematics(q)``, ``params.start_pose``
            and ``model.lower`` / ``model.upper``, and states naming ``x, y, z``).

        Raises
        ------
        ValueError
            For a backend without these.
        """
        names = [n.lower() for n in backend.metadata.state_names]
        missing = [axis for axis in "xyz" if axis not in names]
        fk = getattr(backend, "forward_kinematics", None)
        if missing or fk is None:
            raise ValueError(
                f"the reach task needs a state with x, y, z (got {tuple(names)}) and a backend "
                f"with forward_kinematics (the Nao arms), got {type(backend).__name__}"
            )
        self.hand_index = np.array([names.index(axis) for axis in "xyz"], dtype=np.intp)
        self._fk = fk
        self._pose = np.asarray(backend.params.start_pose, dtype=float)
        self._limits = (np.asarray(backend.model.lower), np.asarray(backend.model.upper))

    def draw_target(self, rng: np.random.Generator) -> NDArray:
        """A target hand position from the reachable workspace (see the class docstring).

        Parameters
        ----------
        rng : numpy.random.Generator
            The source of every random draw.

        Returns
        -------
        ndarray of shape (3,)
            Torso frame, m.

        Raises
        ------
        RuntimeError
            Before :meth:`bind`, or when 1,000 draws found no target within
            the distance bounds.
        """
        if self._fk is None or self._pose is None or self._limits is None:
            raise RuntimeError("ReachTask.bind(backend) must come before drawing a target")
        p = self.params
        home = np.asarray(self._fk(self._pose), dtype=float)
        low, high = self._limits
        for _ in range(1000):
            q = self._pose + rng.uniform(-p.target_spread, p.target_spread, len(self._pose))
            target = np.asarray(self._fk(np.clip(q, low, high)), dtype=float)
            d = float(np.linalg.norm(target - home))
            if d >= p.min_distance and (p.max_distance is None or d <= p.max_distance):
                return target
        raise RuntimeError(
            f"no reach target between min_distance {p.min_distance} and max_distance "
            f"{p.max_distance} m in 1,000 draws with target_spread {p.target_spread} rad"
        )

    def reset(self, backend: Any, rng: np.random.Generator) -> None:
        """Draw the episode's target.

        Parameters
        ----------
        backend : casml.backends.Backend
            The arm (bound before).
        rng : numpy.random.Generator
            The source of every random draw.
        """
        self.target = self.draw_target(rng)

    @property
    def max_steps(self) -> int:
        """The episode cap, steps."""
        return self.params.max_steps

    def distance(self, states: NDArray) -> NDArray:
        """Distances of the hand from the target, m.

        Parameters
        ----------
        states : ndarray of shape (n, state_dim)
            States, one per row, in the state's units.

        Returns
        -------
        ndarray of shape (n,)
            The distance of each state's hand to the target, m.
        """
        gap = states[:, self.hand_index] - self.target
        return np.sqrt(np.einsum("ij,ij->i", gap, gap))

    def reward(self, states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
        """``-‖hand' - target‖`` per step, m.

        Parameters
        ----------
        states : ndarray of shape (n, state_dim)
            The states before each step, one per row, in the state's units.
        actions : ndarray of shape (n, action_dim)
            The action of each step, in the actions' units.
        next_states : ndarray of shape (n, state_dim)
            The states after each step, one per row.

        Returns
        -------
        ndarray of shape (n,)
            Minus the distance of each next state's hand to the target, m.
        """
        return -self.distance(next_states)

    def terminated(self, next_states: NDArray) -> NDArray:
        """Within ``tolerance`` of the target (when ``terminate_on_success``).

        Parameters
        ----------
        next_states : ndarray of shape (n, state_dim)
            The states after each step, one per row.

        Returns
        -------
        ndarray of bool, shape (n,)
            Whether each next state's hand is within the tolerance of the target.
        """
        if not self.params.terminate_on_success:
            return np.zeros(len(next_states), dtype=bool)
        return self.distance(next_states) <= self.params.tolerance

    def outcome(self, state: NDArray) -> dict[str, Any]:
        """Success (within ``tolerance``) and the final distance, m.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state, in the state's units.

        Returns
        -------
        dict
            ``success`` (the hand within the tolerance) and ``final_distance`` (m).
        """
        d = float(self.distance(state[None])[0])
        return {"success": d <= self.params.tolerance, "final_distance": d}


# --------------------------------------------------------------------------- gymnasium
def pendulum_reward(states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
    """Pendulum-v1's reward in numpy: ``-(θ² + 0.1 θ̇² + 0.001 u²)`` of the state before the step.

    θ is ``atan2(sin θ, cos θ)`` in ``[-π, π]`` (Gymnasium's
    ``angle_normalize``), ``u`` the torque clipped to ``±2``.

    Parameters
    ----------
    states : ndarray of shape (n, 3)
        ``cos θ, sin θ, θ̇``.
    actions : ndarray of shape (n, 1)
        Actions, one per row, in the actions' units.
    next_states : ndarray of shape (n, 3)
        Unused: the reward is the state's before the step.

    Returns
    -------
    ndarray of shape (n,)
        Pendulum-v1's reward of each step.
    """
    theta = np.arctan2(states[:, 1], states[:, 0])
    u = np.clip(actions[:, 0], -2.0, 2.0)
    return -(theta**2 + 0.1 * states[:, 2] ** 2 + 0.001 * u**2)


def mountain_car_reward(states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
    """MountainCarContinuous-v0's reward: ``-0.1 u²``, plus 100 on reaching the goal.

    Parameters
    ----------
    states : ndarray of shape (n, 2)
        Position, velocity (unused).
    actions : ndarray of shape (n, 1)
        Actions, one per row, in the actions' units.
    next_states : ndarray of shape (n, 2)
        The states after each step, one per row.

    Returns
    -------
    ndarray of shape (n,)
        MountainCarContinuous-v0's reward of each step.
    """
    u = np.clip(actions[:, 0], -1.0, 1.0)
    return -0.1 * u**2 + 100.0 * _mountain_car_goal(next_states)


def _mountain_car_goal(next_states: NDArray) -> NDArray:
    return (next_states[:, 0] >= 0.45) & (next_states[:, 1] >= 0.0)


def inverted_pendulum_reward(states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
    """InvertedPendulum-v5's reward: 1 for a step after which the pole is still up, else 0.

    Parameters
    ----------
    states : ndarray of shape (n, 4)
        Cart position (m), pole angle (rad), their velocities (unused).
    actions : ndarray of shape (n, 1)
        The force (unused).
    next_states : ndarray of shape (n, 4)
        The states after each step, one per row.

    Returns
    -------
    ndarray of shape (n,)
        ``1.0`` where the step does not end the episode, ``0.0`` where it does.
    """
    return (~_pole_fallen(next_states)).astype(float)


def _pole_fallen(next_states: NDArray) -> NDArray:
    """InvertedPendulum-v5's termination: a non-finite state or ``|pole angle| > 0.2`` rad."""
    finite = np.isfinite(next_states).all(axis=1)
    return ~finite | (np.abs(next_states[:, 1]) > 0.2)


def reacher_reward(states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
    """Reacher-v5's reward with its default weights: ``-‖tip − target‖ − ‖u‖²`` after the step.

    Reacher-v5 computes the distance after the simulation step, from the
    fingertip and target bodies (their heights are equal, so the observed
    ``tip_to_target`` x, y is the whole vector); ``reward_dist_weight`` and
    ``reward_control_weight`` are both 1 by default, which this assumes.

    Parameters
    ----------
    states : ndarray of shape (n, 10)
        The states before each step (unused).
    actions : ndarray of shape (n, 2)
        The torques, clipped to ``±1`` as the environment's box does.
    next_states : ndarray of shape (n, 10)
        The states after each step; columns 8, 9 are ``tip_to_target`` (m).

    Returns
    -------
    ndarray of shape (n,)
        Reacher-v5's reward of each step.
    """
    u = np.clip(actions, -1.0, 1.0)
    return -np.hypot(next_states[:, 8], next_states[:, 9]) - np.square(u).sum(axis=1)


def _never(next_states: NDArray) -> NDArray:
    return np.zeros(len(next_states), dtype=bool)


@dataclass(frozen=True)
class GymReward:
    """An environment's reward and termination in numpy, for planning.

    Attributes
    ----------
    reward : callable
        ``reward(states, actions, next_states) -> (n,)``.
    terminated : callable
        ``terminated(next_states) -> (n,) bool``.
    """

    reward: Callable[[NDArray, NDArray, NDArray], NDArray]
    terminated: Callable[[NDArray], NDArray]


GYM_REWARDS: dict[str, GymReward] = {
    "Pendulum-v1": GymReward(pendulum_reward, _never),
    "MountainCarContinuous-v0": GymReward(mountain_car_reward, _mountain_car_goal),
    "InvertedPendulum-v5": GymReward(inverted_pendulum_reward, _pole_fallen),
    "Reacher-v5": GymReward(reacher_reward, _never),
}
"""Environments whose reward and termination the planners can compute, by id."""


class GymTask(Task):
    """A Gymnasium environment's own task: its reward and its termination.

    The episode's return sums the environment's rewards
    (``backend.last_reward``) and ends where the environment ends it
    (``backend.done``: terminated or truncated by its time limit); planners
    use the same reward and termination in numpy (:data:`GYM_REWARDS`).

    Parameters
    ----------
    params : GymTask.Params, optional
        Or keywords:

        max_steps : int or None, default=None
            Episode cap, steps; None: the environment's time limit.
        state_cost : list of float or None, default=None
            Cost shaping for the planners only: weights ``w`` (one per state
            dimension, ``>= 0``); ``Σ_i w_i s'_i²`` of each next state is
            subtracted from the reward the planners score.  The episode's
            return is always the environment's own reward.  None: no shaping.
    """

    name = "gym"

    class Params(TaskParams):
        max_steps: int | None = Field(
            None,
            ge=1,
            le=MAX_STEPS,
            description="Episode cap, steps (1 to 100,000); null: the environment's time limit "
            "(Pendulum-v1: 200).",
        )
        state_cost: list[float] | None = Field(
            None,
            max_length=10_000,
            description="Cost shaping for planning only: one weight >= 0 per state dimension; "
            "sum_i w_i s'_i^2 of the next state is subtracted from the reward the planners "
            "score (the episode's return stays the environment's reward); null: none.",
        )

        @model_validator(mode="after")
        def _costs_are_weights(self) -> GymTask.Params:
            if self.state_cost is not None and not all(
                math.isfinite(w) and w >= 0 for w in self.state_cost
            ):
                raise ValueError(
                    f"state_cost weights must be finite and >= 0, got {self.state_cost}"
                )
            return self

    params: Params

    def __init__(self, params: BaseModel | None = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self._numpy: GymReward | None = None
        self._limit: int | None = None

    def bind(self, backend: Any) -> None:
        """Find the environment's numpy reward by its id.

        Parameters
        ----------
        backend : casml.backends.gymnasium_env.GymnasiumBackend
            The simulator the episode runs on.

        Raises
        ------
        ValueError
            For another backend, or an environment without a numpy reward.
        """
        env_id = getattr(getattr(backend, "params", None), "id", None)
        if env_id is None or not hasattr(backend, "last_reward"):
            raise ValueError(
                f"the gym task needs the gymnasium backend, got {type(backend).__name__}"
            )
        numpy_reward = GYM_REWARDS.get(env_id)
        if numpy_reward is None:
            raise ValueError(
                f"no numpy reward for {env_id!r}: the planners need one "
                f"(casml.planning.tasks.GYM_REWARDS has {', '.join(GYM_REWARDS)})"
            )
        cost = self.params.state_cost
        state_dim = getattr(getattr(backend, "metadata", None), "state_dim", None)
        if cost is not None and state_dim is not None and len(cost) != state_dim:
            raise ValueError(
                f"task.state_cost has {len(cost)} weights, but {env_id}'s state has "
                f"{state_dim} dimensions: give one weight per dimension"
            )
        self._numpy = numpy_reward
        self._limit = getattr(backend, "max_episode_steps", None)

    @property
    def max_steps(self) -> int:
        """The episode cap: ``max_steps``, else the environment's time limit, else 1000."""
        limits = [m for m in (self.params.max_steps, self._limit) if m is not None]
        return min(limits) if limits else 1000

    def _bound(self) -> GymReward:
        if self._numpy is None:
            raise RuntimeError("GymTask.bind(backend) must come before the rewards")
        return self._numpy

    def reward(self, states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
        """The environment's reward, computed from the states in numpy.

        Parameters
        ----------
        states : ndarray of shape (n, state_dim)
            The states before each step, one per row, in the state's units.
        actions : ndarray of shape (n, action_dim)
            The action of each step, in the actions' units.
        next_states : ndarray of shape (n, state_dim)
            The states after each step, one per row.

        Returns
        -------
        ndarray of shape (n,)
            The environment's reward of each step, computed in numpy, less
            ``Σ_i w_i s'_i²`` when ``state_cost`` is set.
        """
        reward = self._bound().reward(states, actions, next_states)
        cost = self.params.state_cost
        if cost is None:
            return reward
        return reward - np.square(next_states) @ np.asarray(cost, dtype=float)

    def terminated(self, next_states: NDArray) -> NDArray:
        """The environment's termination, in numpy.

        Parameters
        ----------
        next_states : ndarray of shape (n, state_dim)
            The states after each step, one per row.

        Returns
        -------
        ndarray of bool, shape (n,)
            Whether each next state ends the episode (the environment's rule).
        """
        return self._bound().terminated(next_states)

    def step_reward(
        self, backend: Any, state: NDArray, action: NDArray, next_state: NDArray
    ) -> float:
        """The environment's own reward of the step (``backend.last_reward``).

        Parameters
        ----------
        backend : casml.backends.gymnasium_env.GymnasiumBackend
            The simulator the episode runs on.
        state : ndarray of shape (state_dim,)
            The state before the step (unused: the environment's reward is read).
        action : ndarray of shape (action_dim,)
            The action as applied (unused).
        next_state : ndarray of shape (state_dim,)
            The state after the step (unused).

        Returns
        -------
        float
            The reward the environment returned for the step.
        """
        reward = backend.last_reward
        return math.nan if reward is None else float(reward)

    def step_done(self, backend: Any, next_state: NDArray) -> bool:
        """Whether the environment ended the episode (terminated or truncated).

        Parameters
        ----------
        backend : casml.backends.gymnasium_env.GymnasiumBackend
            The simulator the episode runs on.
        next_state : ndarray
            The state after the step.

        Returns
        -------
        bool
            Whether the environment terminated or truncated the episode.
        """
        return bool(getattr(backend, "done", False))
