"""A learned transition model as a Gymnasium environment, single or vectorised.

:class:`ModelEnv` follows mbrl-lib's ``ModelEnv``: ``reset`` draws a start
state from the model's initial states, ``step`` draws the next state from
``model.successors(state, action)``, and the task comes from outside, as a
``reward_fn`` and a ``termination_fn``.  :class:`ModelVectorEnv` runs
``num_envs`` copies as one ``gymnasium.vector.VectorEnv`` with one
``model.successors_batch`` call per step.

Both draw every random number from the environment's ``np_random`` (seeded
by ``reset(seed=...)``), so a seed reproduces an episode.

Episode ends, in both:

* ``termination_fn(state, action, next_state)`` says True: ``terminated``;
* the model has no candidate successor (no similar case, a
  :class:`casml.NoPrediction`): ``truncated``, the state stays where it was,
  the reward is 0.0 and ``info["no_prediction"]`` is True;
* the drawn successor leaves the observation space (the model extrapolated
  beyond its data by more than the padding): ``truncated``, the observation
  is clipped into the space and ``info["out_of_bounds"]`` is True;
* ``max_episode_steps`` steps were taken: ``truncated``.

Needs Gymnasium (``pip install 'casml[gym]'``).

Examples
--------
>>> import numpy as np, casml
>>> from casml.envs import ModelEnv
>>> actions = np.full((20, 2), 0.1)
>>> states = np.vstack([np.zeros(2), np.cumsum(actions, axis=0)])
>>> model = casml.CASML.paper(retrieval={"name": "knn", "k": 3})
>>> model = model.fit([casml.Trajectory(states, actions)])
>>> env = ModelEnv(model, reward_fn=lambda s, a, s2: -np.linalg.norm(s2, axis=-1),
...                max_episode_steps=10)
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(np.array([0.1, 0.1]))
>>> obs.round(2), round(reward, 3), terminated, truncated
(array([0.1, 0.1]), -0.141, False, False)
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from itertools import accumulate
from typing import Any, SupportsFloat

import numpy as np
from numpy.typing import ArrayLike, NDArray

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as exc:  # pragma: no cover - the extra is installed in the tests
    raise ImportError(
        "casml.envs needs Gymnasium: pip install 'casml[gym]'", name="gymnasium"
    ) from exc

from casml.errors import NoPrediction
from casml.learner.protocols import SpaceInfo, TransitionModel
from casml.learner.trajectory import real_dtype_problem

__all__ = ["ModelEnv", "ModelVectorEnv", "data_bounds", "spaces_from_metadata"]

RewardFn = Callable[[NDArray, NDArray, NDArray], Any]
"""``reward_fn(state, action, next_state)``: a float; on batches (rows), an array of floats."""

TerminationFn = Callable[[NDArray, NDArray, NDArray], Any]
"""``termination_fn(state, action, next_state)``: a bool; on batches (rows), an array of bools."""

DEFAULT_PAD = 0.1
"""Fraction of each dimension's observed range added on both sides of the default
observation space."""


# --------------------------------------------------------------------------- spaces
def data_bounds(model: Any) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """The smallest boxes around a model's data: its states and its actions.

    Read from what the model exposes: a CASML model's case base (every
    retained state ``s``, and its successor ``s + Δs``) and its initial
    states; the states it did not retain were predicted by a retained case
    within ``tau`` of them.

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model with a ``case_base`` (``states``, ``deltas``,
        ``actions``), as :class:`casml.CASML` has.

    Returns
    -------
    state_low, state_high : ndarray of shape (state_dim,)
    action_low, action_high : ndarray of shape (action_dim,)

    Raises
    ------
    ValueError
        When the model exposes no data (pass the spaces explicitly then).
    """
    case_base = getattr(model, "case_base", None)
    if case_base is None or len(case_base) == 0:
        raise ValueError(
            f"{type(model).__name__} exposes no case base to take the spaces' bounds from: "
            "pass observation_space and action_space (casml.envs.spaces_from_metadata "
            "builds them from a backend's metadata)"
        )
    states = np.asarray(case_base.states, dtype=np.float64)
    seen = [states, states + np.asarray(case_base.deltas, dtype=np.float64)]
    initial = getattr(model, "initial_states", None)
    if initial is not None and len(initial):
        seen.append(np.asarray(initial, dtype=np.float64))
    stacked = np.concatenate(seen)
    actions = np.asarray(case_base.actions, dtype=np.float64)
    return stacked.min(0), stacked.max(0), actions.min(0), actions.max(0)


def spaces_from_metadata(metadata: SpaceInfo) -> tuple[spaces.Box, spaces.Box]:
    """The observation and action ``Box`` spaces of a backend's metadata.

    Parameters
    ----------
    metadata : casml.SpaceInfo
        Dimensions and bounds (infinite bounds stay infinite).

    Returns
    -------
    observation_space, action_space : gymnasium.spaces.Box
        float64 boxes of shape ``(state_dim,)`` and ``(action_dim,)``.
    """
    observation = spaces.Box(
        np.asarray(metadata.state_low, dtype=np.float64),
        np.asarray(metadata.state_high, dtype=np.float64),
        dtype=np.float64,
    )
    action = spaces.Box(
        np.asarray(metadata.action_low, dtype=np.float64),
        np.asarray(metadata.action_high, dtype=np.float64),
        dtype=np.float64,
    )
    return observation, action


def _check_model(model: Any) -> None:
    if not isinstance(model, TransitionModel):
        raise ValueError(
            f"model must be a fitted casml.TransitionModel (state_dim_, successors, "
            f"sample_initial, ...), got {type(model).__name__}; fit it first"
        )


def _spaces(
    model: Any, observation_space: Any, action_space: Any, pad: float
) -> tuple[spaces.Box, spaces.Box]:
    """The given spaces, checked against the model, or the padded data box."""
    if not (isinstance(pad, int | float) and not isinstance(pad, bool) and 0 <= pad < np.inf):
        raise ValueError(f"pad must be a finite number >= 0, got {pad!r}")
    if observation_space is None or action_space is None:
        s_low, s_high, a_low, a_high = data_bounds(model)
        if observation_space is None:
            margin = pad * (s_high - s_low)
            observation_space = spaces.Box(s_low - margin, s_high + margin, dtype=np.float64)
        if action_space is None:
            action_space = spaces.Box(a_low, a_high, dtype=np.float64)
    for name, space, dim in (
        ("observation_space", observation_space, model.state_dim_),
        ("action_space", action_space, model.action_dim_),
    ):
        if not isinstance(space, spaces.Box) or space.shape != (dim,):
            raise ValueError(
                f"{name} must be a gymnasium.spaces.Box of shape ({dim},) (the model's), "
                f"got {space!r}"
            )
    return observation_space, action_space


class _Bounds:
    """A Box's bounds as float64 arrays, with the clip and the containment test."""

    def __init__(self, space: spaces.Box) -> None:
        self.low = np.asarray(space.low, dtype=np.float64)
        self.high = np.asarray(space.high, dtype=np.float64)
        self.bounded = bool(np.isfinite(self.low).any() or np.isfinite(self.high).any())
        self._pairs = list(zip(self.low.tolist(), self.high.tolist(), strict=True))

    def clip(self, x: NDArray) -> NDArray:
        return np.minimum(np.maximum(x, self.low), self.high) if self.bounded else x

    def outside_one(self, x: list[float]) -> bool:
        """Whether one vector, as plain floats, is not inside the box."""
        return any(not lo <= v <= hi for v, (lo, hi) in zip(x, self._pairs, strict=True))

    def outside(self, x: NDArray) -> NDArray:
        """True for each row (or the one vector) not inside the box."""
        if not self.bounded:
            return np.zeros(x.shape[:-1], dtype=bool)
        return np.asarray(((x < self.low) | (x > self.high)).any(axis=-1))


def _refuse_non_real(value: Any, name: str) -> NDArray:
    """``value`` as an array, refused (naming ``name``) unless it holds real numbers.

    Booleans, numeric strings and complex numbers would convert to floats
    (the last with only a warning); the learner refuses them, and so does
    the environment (:func:`casml.learner.trajectory.real_dtype_problem`).

    Parameters
    ----------
    value : array-like
        An action, actions or a start state, as given.
    name : str
        The argument, for the message.

    Returns
    -------
    ndarray
        ``numpy.asarray(value)``, of a real dtype.

    Raises
    ------
    ValueError
        Naming ``name`` and the dtype.
    """
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    problem = real_dtype_problem(array.dtype, name)
    if problem is not None:
        raise ValueError(problem)
    return array


def _check_steps(max_episode_steps: Any) -> int | None:
    if max_episode_steps is None:
        return None
    if (
        isinstance(max_episode_steps, bool)
        or not isinstance(max_episode_steps, int | np.integer)
        or max_episode_steps < 1
    ):
        raise ValueError(
            f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps!r}"
        )
    return int(max_episode_steps)


# --------------------------------------------------------------------------- one env
class ModelEnv(gym.Env[NDArray[np.float64], NDArray[np.float64]]):
    """A fitted transition model as a Gymnasium environment.

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model (:class:`casml.CASML`, or any other).
    reward_fn : callable or None, default=None
        ``reward_fn(state, action, next_state) -> float``; None: every reward
        is 0.0.
    termination_fn : callable or None, default=None
        ``termination_fn(state, action, next_state) -> bool``; None: the
        model never terminates an episode.
    max_episode_steps : int or None, default=None
        Steps after which an episode is truncated; None: no time limit (an
        episode then ends only by termination or a failed prediction).
    observation_space : gymnasium.spaces.Box or None, default=None
        Default: the box around the model's data (:func:`data_bounds`),
        widened on both sides by ``pad`` times each dimension's range.  A
        successor outside it ends the episode (``info["out_of_bounds"]``);
        give infinite bounds for no such check.
    action_space : gymnasium.spaces.Box or None, default=None
        Default: the box around the model's actions.  Actions are clipped to
        it.
    pad : float, default=0.1
        Padding of the default observation space, as a fraction of each
        dimension's observed range.

    Attributes
    ----------
    model : casml.TransitionModel
    state : ndarray of shape (state_dim,) or None
        The current state (a copy is what ``reset`` and ``step`` return).
    elapsed_steps : int
        Steps taken in the current episode.

    Notes
    -----
    ``info`` of a step holds ``no_prediction`` (bool), ``out_of_bounds``
    (bool) and ``n_candidates`` (the number of successors the model
    proposed).  After the step that ended an episode, ``step`` raises
    ``RuntimeError`` until ``reset``.  ``reset(options={"state": s})``
    starts from ``s`` instead of a drawn start state.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's class attribute)

    def __init__(
        self,
        model: TransitionModel,
        reward_fn: RewardFn | None = None,
        termination_fn: TerminationFn | None = None,
        *,
        max_episode_steps: int | None = None,
        observation_space: spaces.Box | None = None,
        action_space: spaces.Box | None = None,
        pad: float = DEFAULT_PAD,
    ) -> None:
        _check_model(model)
        self.model = model
        self.reward_fn = reward_fn
        self.termination_fn = termination_fn
        self.max_episode_steps = _check_steps(max_episode_steps)
        observation, act = _spaces(model, observation_space, action_space, pad)
        self.observation_space = observation  # type: ignore[assignment]
        self.action_space = act  # type: ignore[assignment]
        self._obs = _Bounds(observation)
        self._act = _Bounds(act)
        self._action_shape = (int(model.action_dim_),)
        self.state: NDArray | None = None
        self.elapsed_steps = 0
        self._ended = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode from a start state drawn from the model's initial states.

        Parameters
        ----------
        seed : int or None, default=None
            Reseeds ``np_random`` (Gymnasium's rule); None keeps it.
        options : dict or None, default=None
            ``{"state": s}`` starts from ``s`` (shape ``(state_dim,)``).

        Returns
        -------
        observation : ndarray of shape (state_dim,)
        info : dict
            Empty.
        """
        super().reset(seed=seed)
        given = (options or {}).get("state")
        if given is not None:
            _refuse_non_real(given, "options['state']")
            state = np.array(given, dtype=np.float64)
            if state.shape != self.observation_space.shape or not np.isfinite(state).all():
                raise ValueError(
                    f"options['state'] must be a finite array of shape "
                    f"{self.observation_space.shape}, got {given!r}"
                )
        else:
            state = np.array(self.model.sample_initial(self.np_random), dtype=np.float64)
        self.state = state
        self.elapsed_steps = 0
        self._ended = False
        return state.copy(), {}

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float64], SupportsFloat, bool, bool, dict[str, Any]]:
        """Draw the next state from the model's successors of (state, action).

        Parameters
        ----------
        action : array-like of shape (action_dim,)
            Clipped to the action space.

        Returns
        -------
        observation : ndarray of shape (state_dim,)
        reward : float
        terminated : bool
        truncated : bool
        info : dict
            ``no_prediction``, ``out_of_bounds`` (bools) and ``n_candidates``.

        Raises
        ------
        RuntimeError
            Before ``reset``, or after the step that ended the episode.
        ValueError
            For an action of the wrong shape or with NaN/inf.
        """
        state = self.state
        if state is None or self._ended:
            raise RuntimeError(
                "ModelEnv.step: call reset() first"
                if state is None
                else "ModelEnv.step: the episode has ended (terminated or truncated); call reset()"
            )
        a = np.asarray(_refuse_non_real(action, "action"), dtype=np.float64)
        if a.shape != self._action_shape:
            raise ValueError(f"action must have shape {self._action_shape}, got {a.shape}")
        values = a.tolist()  # plain floats: the checks below cost less than numpy's on a vector
        if not all(map(math.isfinite, values)):
            raise ValueError(f"action must be finite, got {values}")
        if self._act.bounded and self._act.outside_one(values):
            a = np.minimum(np.maximum(a, self._act.low), self._act.high)
        try:
            successors = self.model.successors(state, a)
            probs = successors.probs
            n_candidates = len(probs)
        except NoPrediction:
            n_candidates = 0
        self.elapsed_steps += 1
        limit = self.max_episode_steps
        timed_out = limit is not None and self.elapsed_steps >= limit
        if n_candidates == 0:
            self._ended = True
            info = {"no_prediction": True, "out_of_bounds": False, "n_candidates": 0}
            return state.copy(), 0.0, False, True, info
        # one uniform per step, drawn as Successors.sample draws it (the same
        # sequential cumulative sums and right-side search, on plain floats)
        u = self.np_random.random()
        if n_candidates == 1:
            next_state = successors.states[0].copy()
        else:
            cum = list(accumulate(probs.tolist()))
            i = bisect_right(cum, u * cum[-1])
            next_state = successors.states[min(i, n_candidates - 1)].copy()
        out = self._obs.bounded and self._obs.outside_one(next_state.tolist())
        if out:
            next_state = self._obs.clip(next_state)
        reward = 0.0 if self.reward_fn is None else float(self.reward_fn(state, a, next_state))
        terminated = (
            False
            if self.termination_fn is None
            else bool(self.termination_fn(state, a, next_state))
        )
        truncated = out or timed_out
        self.state = next_state
        self._ended = terminated or truncated
        info = {"no_prediction": False, "out_of_bounds": out, "n_candidates": n_candidates}
        return next_state.copy(), reward, terminated, truncated, info

    def __repr__(self) -> str:
        return f"ModelEnv({type(self.model).__name__}, max_episode_steps={self.max_episode_steps})"


# --------------------------------------------------------------------------- many envs
class ModelVectorEnv(VectorEnv[NDArray[np.float64], NDArray[np.float64], NDArray[Any]]):
    """``num_envs`` copies of :class:`ModelEnv`, stepped with one ``successors_batch`` call.

    Each copy's successor is drawn from its own candidates with one uniform
    per copy (cumulative probabilities, vectorised:
    :meth:`casml.SuccessorsBatch.sample`); start states are drawn for all
    copies at once.  The copies share one generator, ``np_random``, so a
    seeded ``reset`` reproduces the whole batch (the copies are not seeded
    one by one as ``SyncVectorEnv``'s are).

    Parameters
    ----------
    model : casml.TransitionModel
        A fitted model.
    num_envs : int
        Number of copies, >= 1.
    reward_fn : callable or None, default=None
        ``reward_fn(states, actions, next_states) -> rewards``, called on
        the rows of the copies that stepped (2-D arrays; written with
        ``x[..., i]`` indexing, one function serves :class:`ModelEnv` too);
        None: rewards 0.0.
    termination_fn : callable or None, default=None
        The same, returning one bool per row.
    max_episode_steps : int or None, default=None
        Per-copy time limit; None: none.
    observation_space, action_space : gymnasium.spaces.Box or None, default=None
        One copy's spaces (as :class:`ModelEnv`'s); the batched spaces are
        ``observation_space`` and ``action_space``.
    pad : float, default=0.1
        As :class:`ModelEnv`'s.
    autoreset_mode : gymnasium.vector.AutoresetMode or str, default=NEXT_STEP
        Gymnasium 1.x's modes: ``NEXT_STEP`` (a copy that ended is reset by
        the next ``step``, which ignores its action and returns its start
        state with reward 0 and both flags False), ``SAME_STEP`` (reset in
        the step that ended it; the last observation and info are in
        ``info["final_obs"]`` and ``info["final_info"]``) or ``DISABLED``
        (reset them yourself with ``reset(options={"reset_mask": mask})``).

    Attributes
    ----------
    model : casml.TransitionModel
    num_envs : int
    single_observation_space, single_action_space : gymnasium.spaces.Box
    states : ndarray of shape (num_envs, state_dim)
        The current states.
    elapsed_steps : ndarray of int, shape (num_envs,)

    Notes
    -----
    ``info`` of a step holds ``no_prediction``, ``out_of_bounds`` (bool
    arrays) and ``n_candidates`` (int array), each with Gymnasium's mask
    ``_<key>`` of the copies that stepped (not those that were reset).
    """

    def __init__(
        self,
        model: TransitionModel,
        num_envs: int,
        reward_fn: RewardFn | None = None,
        termination_fn: TerminationFn | None = None,
        *,
        max_episode_steps: int | None = None,
        observation_space: spaces.Box | None = None,
        action_space: spaces.Box | None = None,
        pad: float = DEFAULT_PAD,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        _check_model(model)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.model = model
        self.num_envs = int(num_envs)
        self.reward_fn = reward_fn
        self.termination_fn = termination_fn
        self.max_episode_steps = _check_steps(max_episode_steps)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.single_observation_space, self.single_action_space = _spaces(
            model, observation_space, action_space, pad
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs = _Bounds(self.single_observation_space)
        self._act = _Bounds(self.single_action_space)
        n, d = self.num_envs, int(model.state_dim_)
        self._action_shape = (n, int(model.action_dim_))
        initial = getattr(model, "initial_states", None)
        self._initial = None if initial is None else np.asarray(initial, dtype=np.float64)
        self.states = np.zeros((n, d))
        self.elapsed_steps = np.zeros(n, dtype=np.int64)
        self._needs_reset = np.zeros(n, dtype=bool)  # ended: reset by the next step
        self._started = False

    def _draw_initial(self, k: int) -> NDArray:
        """``k`` start states, uniform over the model's initial states (one vectorised draw)."""
        rng = self.np_random
        if self._initial is not None and len(self._initial):
            return self._initial[rng.integers(len(self._initial), size=k)]
        return np.array([self.model.sample_initial(rng) for _ in range(k)], dtype=np.float64)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Reset every copy, or those of ``options["reset_mask"]``.

        Parameters
        ----------
        seed : int or None, default=None
            Reseeds ``np_random``, the one generator of all copies; None
            keeps it.
        options : dict or None, default=None
            ``{"reset_mask": mask}``: a bool array of shape ``(num_envs,)``;
            only those copies restart (the others keep their states).

        Returns
        -------
        observations : ndarray of shape (num_envs, state_dim)
        infos : dict
            Empty.
        """
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
        ):
            raise ValueError(
                f"seed must be a non-negative int or None (one generator serves every copy), "
                f"got {seed!r}"
            )
        super().reset(seed=None if seed is None else int(seed))
        mask = (options or {}).get("reset_mask")
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) "
                    f"with at least one True, got {mask!r}"
                )
        self.states[mask] = self._draw_initial(int(mask.sum()))
        self.elapsed_steps[mask] = 0
        self._needs_reset[mask] = False
        self._started = True
        return self.states.copy(), {}

    def step(
        self, actions: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[Any], NDArray[Any], NDArray[Any], dict[str, Any]]:
        """Step every copy with one batch query of the model.

        Parameters
        ----------
        actions : array-like of shape (num_envs, action_dim)
            One action per copy, clipped to the action space (ignored for a
            copy that this step resets, in ``NEXT_STEP`` mode).

        Returns
        -------
        observations : ndarray of shape (num_envs, state_dim)
        rewards : ndarray of float64, shape (num_envs,)
        terminations, truncations : ndarray of bool, shape (num_envs,)
        infos : dict
            ``no_prediction``, ``out_of_bounds``, ``n_candidates`` and their
            masks; in ``SAME_STEP`` mode also ``final_obs`` and ``final_info``.

        Raises
        ------
        RuntimeError
            Before ``reset``; in ``DISABLED`` mode, when a copy that ended was
            not reset.
        ValueError
            For actions of the wrong shape or with NaN/inf.
        """
        if not self._started:
            raise RuntimeError("ModelVectorEnv.step: call reset() first")
        A = np.asarray(_refuse_non_real(actions, "actions"), dtype=np.float64)
        if A.shape != self._action_shape:
            raise ValueError(f"actions must have shape {self._action_shape}, got {A.shape}")
        if not np.isfinite(A).all():
            bad = np.flatnonzero(~np.isfinite(A).all(axis=1)).tolist()
            raise ValueError(f"actions must be finite; the rows of copies {bad} are not")
        A = self._act.clip(A)
        mode = self.autoreset_mode
        n = self.num_envs
        if mode is AutoresetMode.NEXT_STEP:
            resetting = self._needs_reset.copy()
        else:
            if mode is AutoresetMode.DISABLED and self._needs_reset.any():
                pending = np.flatnonzero(self._needs_reset).tolist()
                raise RuntimeError(
                    f"ModelVectorEnv.step: copies {pending} ended and autoreset_mode is DISABLED: "
                    "reset them with reset(options={'reset_mask': mask})"
                )
            resetting = np.zeros(n, dtype=bool)
        stepping = ~resetting

        rewards = np.zeros(n)
        terminations = np.zeros(n, dtype=bool)
        truncations = np.zeros(n, dtype=bool)
        no_prediction = np.zeros(n, dtype=bool)
        out_of_bounds = np.zeros(n, dtype=bool)
        n_candidates = np.zeros(n, dtype=np.int64)
        rows = np.flatnonzero(stepping) if resetting.any() else np.arange(n)
        if len(rows):
            S, a = self.states[rows], A[rows]
            batch = self.model.successors_batch(S, a)
            nxt = batch.sample(self.np_random)  # one uniform per copy; NaN where none
            counts = batch.counts
            failed = counts == 0
            nxt[failed] = S[failed]
            out = self._obs.outside(nxt) & ~failed
            if out.any():
                nxt[out] = self._obs.clip(nxt[out])
            ok = np.flatnonzero(~failed)
            if self.reward_fn is not None and len(ok):
                r = self.reward_fn(S[ok], a[ok], nxt[ok])
                rewards[rows[ok]] = np.broadcast_to(np.asarray(r, dtype=np.float64), (len(ok),))
            if self.termination_fn is not None and len(ok):
                done = self.termination_fn(S[ok], a[ok], nxt[ok])
                terminations[rows[ok]] = np.broadcast_to(np.asarray(done, dtype=bool), (len(ok),))
            self.elapsed_steps[rows] += 1
            timed_out = (
                self.elapsed_steps[rows] >= self.max_episode_steps
                if self.max_episode_steps is not None
                else False
            )
            truncations[rows] = failed | out | timed_out
            no_prediction[rows] = failed
            out_of_bounds[rows] = out
            n_candidates[rows] = counts
            self.states[rows] = nxt
        if resetting.any():
            self.states[resetting] = self._draw_initial(int(resetting.sum()))
            self.elapsed_steps[resetting] = 0
        ended = terminations | truncations
        infos: dict[str, Any] = {}
        reported = stepping.copy()
        if mode is AutoresetMode.SAME_STEP and ended.any():
            final_obs = np.full(n, None, dtype=object)
            for i in np.flatnonzero(ended):  # Gymnasium's layout: one array per ended copy
                final_obs[i] = self.states[i].copy()
            infos["final_obs"], infos["_final_obs"] = final_obs, ended.copy()
            infos["final_info"] = _step_infos(no_prediction, out_of_bounds, n_candidates, ended)
            infos["_final_info"] = ended.copy()
            self.states[ended] = self._draw_initial(int(ended.sum()))
            self.elapsed_steps[ended] = 0
            reported &= ~ended
        if reported.any():
            infos.update(_step_infos(no_prediction, out_of_bounds, n_candidates, reported))
        self._needs_reset = ended if mode is not AutoresetMode.SAME_STEP else np.zeros(n, bool)
        return self.states.copy(), rewards, terminations, truncations, infos

    def __repr__(self) -> str:
        return f"ModelVectorEnv({type(self.model).__name__}, num_envs={self.num_envs})"


def _step_infos(
    no_prediction: NDArray, out_of_bounds: NDArray, n_candidates: NDArray, mask: NDArray
) -> dict[str, NDArray]:
    """The step keys of a vector info, with Gymnasium's ``_key`` masks."""
    masked = np.asarray(mask, dtype=bool)
    return {
        "no_prediction": np.where(masked, no_prediction, False),
        "_no_prediction": masked.copy(),
        "out_of_bounds": np.where(masked, out_of_bounds, False),
        "_out_of_bounds": masked.copy(),
        "n_candidates": np.where(masked, n_candidates, 0),
        "_n_candidates": masked.copy(),
    }
