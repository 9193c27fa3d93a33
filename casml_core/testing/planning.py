"""Conformance checks for planners and tasks, and the small known systems they run on.

:func:`check_planner` yields named checks (:class:`casml.testing.Check`),
like :func:`casml.testing.check_strategy`: the parameters model (frozen,
unknown keys refused, every field described), construction with defaults,
a plan of the right shape inside the action box, determinism (one seed,
one plan), that a look-ahead planner queries the dynamics (and, on Markov
dynamics, with every candidate of an iteration in one batch per horizon
step), and that it reaches the target of a 2-D integrator.
:func:`check_task` checks a task's vectorised reward and termination.

The known systems: :class:`IntegratorDynamics` (``s' = s + a``, actions in
``[-0.1, 0.1]²``), :class:`TargetTask` (reward ``-‖s' - target‖``) and
:class:`GridMDP` (a small deterministic chain whose values are known in
closed form).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, Field

from casml.learner.protocols import SpaceInfo
from casml.planning.base import MAX_STEPS, MarkovDynamics, Planner, Successor
from casml.planning.tasks import Task, TaskParams

__all__ = [
    "GridMDP",
    "IntegratorDynamics",
    "TargetTask",
    "check_planner",
    "check_task",
]


class IntegratorDynamics(MarkovDynamics):
    """A 2-D integrator ``s' = s + a``, actions in ``[-max_step, max_step]²``.

    Its ``state_set`` (a 21 × 21 grid over ``[-0.4, 1]²``) and ``action_set``
    (the box's corners, edge midpoints and centre) are what value iteration
    builds its MDP from.

    Parameters
    ----------
    max_step : float, default=0.1
        Half-width of the action box.
    fail_outside : float or None, default=None
        States farther than this from the origin have no prediction (to test
        failure penalties); None: every state is predicted.
    """

    def __init__(self, max_step: float = 0.1, fail_outside: float | None = None) -> None:
        super().__init__(
            SpaceInfo(
                2,
                2,
                action_low=(-max_step, -max_step),
                action_high=(max_step, max_step),
                action_is_displacement=True,
            )
        )
        self.fail_outside = fail_outside
        self.batch_sizes: list[int] = []
        # sampled states and actions, for value iteration's MDP (a 21 x 21 grid, the box's corners)
        axis = np.linspace(-0.4, 1.0, 21)
        self.state_set = np.array([(x, y) for x in axis for y in axis])
        self.action_set = np.array(
            [(x, y) for x in (-max_step, 0.0, max_step) for y in (-max_step, 0.0, max_step)]
        )

    def step(
        self, states: NDArray, actions: NDArray, rng: np.random.Generator, successor: Successor
    ) -> tuple[NDArray, NDArray]:
        """``s + a`` for every row (failing outside ``fail_outside``).

        Parameters
        ----------
        states : ndarray of shape (n, 2)
            States, one per row, in the state's units.
        actions : ndarray of shape (n, 2)
            Actions, one per row, in the actions' units.
        rng : numpy.random.Generator
            Unused.
        successor : {"sample", "mean"}
            Unused.

        Returns
        -------
        next_states : ndarray of shape (n, 2)
            The states after one step of the integrator.
        ok : ndarray of bool, shape (n,)
            All True (the integrator always predicts).
        """
        self.n_calls += 1
        self.batch_sizes.append(len(states))
        nxt = states + actions
        ok = np.ones(len(states), dtype=bool)
        if self.fail_outside is not None:
            ok = np.linalg.norm(nxt, axis=1) <= self.fail_outside
            nxt[~ok] = np.nan
        return nxt, ok


class TargetTask(Task):
    """Reach a fixed point: reward ``-‖s' - target‖``, no termination.

    Parameters
    ----------
    params : TargetTask.Params, optional
        Or ``target`` (a list of floats, default ``(0.5, -0.3)``) and
        ``max_steps`` (50).

    Attributes
    ----------
    hand_index : ndarray of intp
        Every state dimension (the whole state is the "hand").
    """

    name = "target"

    class Params(TaskParams):
        target: tuple[float, ...] = Field((0.5, -0.3), description="The point to reach.")
        max_steps: int = Field(50, ge=1, le=MAX_STEPS, description="Episode cap, steps.")

    params: Params

    def __init__(self, params: BaseModel | None = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self.target = np.asarray(self.params.target, dtype=float)
        self.hand_index = np.arange(len(self.target))

    def reward(self, states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
        """``-‖s' - target‖``.

        Parameters
        ----------
        states : ndarray of shape (n, 2)
            The states before each step (unused).
        actions : ndarray of shape (n, 2)
            The actions (unused).
        next_states : ndarray of shape (n, 2)
            The states after each step.

        Returns
        -------
        ndarray of shape (n,)
            Minus the distance of each next state to the target.
        """
        return -np.linalg.norm(next_states - self.target, axis=1)

    def outcome(self, state: NDArray) -> dict[str, Any]:
        """The distance to the target; success within 0.02.

        Parameters
        ----------
        state : ndarray
            The current state, in the state's units.

        Returns
        -------
        dict
            ``success`` (within the tolerance) and ``final_distance``.
        """
        d = float(np.linalg.norm(state - self.target))
        return {"success": d <= 0.02, "final_distance": d}


class GridMDP(MarkovDynamics):
    """A deterministic chain of ``n`` cells on a line (1-D states ``0, 1, ..., n - 1``).

    Action ``a`` in ``[-1, 1]`` moves ``round(a)`` cells, clipped to the
    chain.  With the reward 1 for entering the last cell and 0 otherwise
    (:class:`ChainTask`), the optimal value of cell ``i`` under discount
    ``γ`` with an absorbing goal is ``γ^(n - 2 - i)`` for ``i < n - 1``: the
    goal is ``n - 1 - i`` moves away and the reward comes on the last.

    Parameters
    ----------
    n : int, default=5
        Cells.
    """

    def __init__(self, n: int = 5) -> None:
        super().__init__(SpaceInfo(1, 1, action_low=(-1.0,), action_high=(1.0,)))
        self.n = n

    def step(
        self, states: NDArray, actions: NDArray, rng: np.random.Generator, successor: Successor
    ) -> tuple[NDArray, NDArray]:
        """Move ``round(a)`` cells, within the chain.

        Parameters
        ----------
        states : ndarray of shape (m, 1)
            States, one per row, in the state's units.
        actions : ndarray of shape (m, 1)
            Actions, one per row, in the actions' units.
        rng : numpy.random.Generator
            The source of every random draw.
        successor : {"sample", "mean"}

        Returns
        -------
        next_states : ndarray of shape (m, 1)
            The next grid cells (the rows of a draw).
        ok : ndarray of bool, shape (m,)
            All True.
        """
        self.n_calls += 1
        nxt = np.clip(np.round(states + np.round(actions)), 0, self.n - 1)
        return nxt, np.ones(len(states), dtype=bool)


class ChainTask(Task):
    """Reward 1 for entering the last cell of a :class:`GridMDP`, which ends the episode.

    Parameters
    ----------
    params : ChainTask.Params, optional
        Or ``n`` (5), the chain's length.
    """

    name = "chain"

    class Params(TaskParams):
        n: int = Field(5, ge=2, le=1_000_000, description="Cells of the chain.")

    params: Params

    def reward(self, states: NDArray, actions: NDArray, next_states: NDArray) -> NDArray:
        """1 on entering the last cell from another, else 0.

        Parameters
        ----------
        states, actions, next_states : ndarray of shape (m, 1)

        Returns
        -------
        ndarray of shape (m,)
            The reward of each step.
        """
        goal = self.params.n - 1
        return ((next_states[:, 0] == goal) & (states[:, 0] != goal)).astype(float)

    def terminated(self, next_states: NDArray) -> NDArray:
        """The last cell is absorbing.

        Parameters
        ----------
        next_states : ndarray of shape (m, 1)
            The states after each step, one per row.

        Returns
        -------
        ndarray of bool, shape (m,)
            Whether each next state is the goal cell.
        """
        return next_states[:, 0] == self.params.n - 1


# --------------------------------------------------------------------------- checks
def _check_params(cls: type[Planner]) -> None:
    params = cls.Params
    config = params.model_config
    assert config.get("frozen"), f"{cls.__name__}.Params must be frozen"
    assert config.get("extra") == "forbid", f"{cls.__name__}.Params must forbid unknown keys"
    for field_name, info in params.model_fields.items():
        assert info.description, f"{cls.__name__}.Params.{field_name} has no description"
        assert not info.is_required(), f"{cls.__name__}.Params.{field_name} has no default"


def _check_unknown_rejected(cls: type[Planner]) -> None:
    from casml.errors import ConfigError

    try:
        cls(not_a_parameter=1)
    except ConfigError as exc:
        assert any("planner" in issue.path for issue in exc.errors), str(exc)
        return
    raise AssertionError(f"{cls.__name__}(not_a_parameter=1) did not raise casml.ConfigError")


def _check_config_round_trip(cls: type[Planner]) -> None:
    planner = cls()
    config = planner.get_config()
    assert config["name"] == cls.name, f"{cls.__name__}.get_config() names {config['name']!r}"
    rebuilt = cls(**{k: v for k, v in copy.deepcopy(config).items() if k != "name"})
    assert rebuilt.params == planner.params, f"{cls.__name__}: get_config() does not round-trip"


def _plan_once(planner: Planner, seed: int) -> Any:
    dynamics, task = IntegratorDynamics(), TargetTask()
    planner.reset()
    planner.prepare(dynamics, task, np.random.default_rng(seed))
    return planner.plan(np.zeros(2), dynamics, task, np.random.default_rng(seed)), dynamics


def _check_plan_output(planner: Planner) -> None:
    result, dynamics = _plan_once(planner, 0)
    action = np.asarray(result.action)
    name = type(planner).__name__
    assert action.shape == (2,), f"{name}.plan(...).action has shape {action.shape}, not (2,)"
    assert np.all(np.isfinite(action)), f"{name}.plan(...).action is not finite: {action}"
    low, high = dynamics.space.action_low, dynamics.space.action_high
    assert np.all(action >= np.asarray(low) - 1e-12) and np.all(
        action <= np.asarray(high) + 1e-12
    ), f"{name}.plan(...).action {action} leaves the action box [{low}, {high}]"
    if type(planner).uses_dynamics:
        assert result.n_calls >= 1 and dynamics.n_calls >= 1, f"{name} never queried the dynamics"


def _check_deterministic(planner: Planner) -> None:
    first, _ = _plan_once(copy.deepcopy(planner), 3)
    second, _ = _plan_once(copy.deepcopy(planner), 3)
    assert np.array_equal(first.action, second.action), (
        f"{type(planner).__name__}: two plans with generators of one seed differ "
        f"({first.action} and {second.action})"
    )


def _check_one_batch_per_step(planner: Planner) -> None:
    params = planner.params
    horizon, n_candidates = getattr(params, "horizon", None), getattr(params, "n_candidates", None)
    iterations = getattr(params, "iterations", None)
    if horizon is None or n_candidates is None or iterations is None:
        return
    _, dynamics = _plan_once(planner, 1)
    expected = int(horizon) * int(iterations)
    assert dynamics.n_calls == expected, (
        f"{type(planner).__name__}: {dynamics.n_calls} batch queries for one plan, expected "
        f"horizon × iterations = {expected}"
    )
    assert set(dynamics.batch_sizes) == {n_candidates}, (
        f"{type(planner).__name__}: batch sizes {sorted(set(dynamics.batch_sizes))}, expected "
        f"every one of the {n_candidates} candidates in each query"
    )


def _check_reaches_target(planner: Planner) -> None:
    if not type(planner).uses_dynamics:
        return
    dynamics, task = IntegratorDynamics(), TargetTask()
    state = np.zeros(2)
    planner.reset()
    rng = np.random.default_rng(0)
    planner.prepare(dynamics, task, rng)
    for _ in range(20):
        state = state + planner.plan(state, dynamics, task, rng).action
    distance = float(np.linalg.norm(state - task.target))
    assert distance < 0.05, (
        f"{type(planner).__name__}: 20 steps of the 2-D integrator end {distance:.3f} from the "
        "target (0.58 away, steps of at most 0.1 per axis), expected < 0.05"
    )


def check_planner(planner_cls: type[Planner], planner: Planner | None = None) -> Iterator[Any]:
    """Named conformance checks of a planner class (and, optionally, a configured instance).

    Parameters
    ----------
    planner_cls : type of Planner
        The class; its defaults must build.
    planner : Planner, optional
        An instance to run the behavioural checks on (default: ``planner_cls()``),
        e.g. a smaller, faster configuration.

    Yields
    ------
    casml.testing.Check
        ``check_params_model``, ``check_unknown_parameter_rejected``,
        ``check_config_round_trip``, ``check_plan_output``,
        ``check_deterministic``, ``check_one_batch_per_step`` (planners with
        ``n_candidates``, ``horizon`` and ``iterations``) and
        ``check_reaches_target``.
    """
    from casml.testing.base import Check

    instance = planner if planner is not None else planner_cls()
    subject = planner_cls.__name__
    yield Check("check_params_model", subject, lambda: _check_params(planner_cls))
    yield Check(
        "check_unknown_parameter_rejected", subject, lambda: _check_unknown_rejected(planner_cls)
    )
    yield Check("check_config_round_trip", subject, lambda: _check_config_round_trip(planner_cls))
    yield Check("check_plan_output", subject, lambda: _check_plan_output(copy.deepcopy(instance)))
    yield Check("check_deterministic", subject, lambda: _check_deterministic(instance))
    yield Check(
        "check_one_batch_per_step",
        subject,
        lambda: _check_one_batch_per_step(copy.deepcopy(instance)),
    )
    yield Check(
        "check_reaches_target", subject, lambda: _check_reaches_target(copy.deepcopy(instance))
    )


def check_task(task: Task, backend: Any, *, seed: int = 0) -> None:
    """Check a task's vectorised reward and termination against their one-row forms.

    Parameters
    ----------
    task : Task
        A task (bound to ``backend`` here when one is given).
    backend : casml.backends.Backend
        Bound to the task and reset with ``seed``; its states and actions
        from a few random steps are the rows checked.
    seed : int, default=0
        The backend's reset seed and the seed of the random steps.

    Raises
    ------
    AssertionError
        Naming the rule broken.
    """
    from casml.planning.base import action_box

    task.bind(backend)
    rng = np.random.default_rng(seed)
    state = backend.reset(seed=seed)
    task.reset(backend, rng)
    low, high = action_box(backend.metadata)
    rows_s, rows_a, rows_n = [], [], []
    for _ in range(8):
        action = rng.uniform(low, high)
        nxt = backend.step(action)
        rows_s.append(state)
        rows_a.append(backend.last_action)
        rows_n.append(nxt)
        state = nxt
        if getattr(backend, "done", False):
            break
    s, a, n = np.array(rows_s), np.array(rows_a), np.array(rows_n)
    name = type(task).__name__
    rewards = np.asarray(task.reward(s, a, n))
    assert rewards.shape == (len(s),), f"{name}.reward gives shape {rewards.shape}"
    assert np.all(np.isfinite(rewards)), f"{name}.reward is not finite: {rewards}"
    for i in range(len(s)):
        one = task.reward(s[i : i + 1], a[i : i + 1], n[i : i + 1])
        assert np.allclose(one, rewards[i], rtol=1e-12, atol=1e-12), (
            f"{name}.reward of row {i} alone is {one}, in the batch {rewards[i]}"
        )
    ended = np.asarray(task.terminated(n))
    assert ended.shape == (len(s),) and ended.dtype == bool, (
        f"{name}.terminated gives {ended.dtype} of shape {ended.shape}, expected bool ({len(s)},)"
    )
    assert task.max_steps >= 1, f"{name}.max_steps is {task.max_steps}"
