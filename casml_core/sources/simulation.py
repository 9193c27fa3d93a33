"""Run a policy on a backend: one episode, many, or a trajectory source.

Simulator-agnostic: any object following :class:`casml.backends.Backend`.
A policy is a fixed action sequence (an array of shape ``(n_steps,
action_dim)``, or :class:`casml.policies.ActionSequence`) or any
:class:`casml.Policy`, called as ``act(state, t, rng)`` at each step.

An episode ends after the policy's last action, or earlier at the step after
which the backend's ``done`` is True (a Gymnasium environment that terminated
or truncated the episode; a backend without ``done`` never ends one): the
trajectory then holds the states up to and including that step's.

The policy's generator is independent of the backend's: for an episode reset
with ``seed``, it is ``numpy.random.default_rng(SeedSequence(seed,
spawn_key=(1,)))`` (:func:`policy_rng`), so one seed reproduces the episode,
policy draws included, and an open-loop sequence gives the same trajectory
as before policies existed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import Trajectory, as_finite_array
from casml.policies.objects import ActionSequence, as_policy

if TYPE_CHECKING:
    from collections.abc import Callable

    from casml.backends import Backend
    from casml.learner.protocols import Policy, SpaceInfo

__all__ = ["BackendSource", "episode_seeds", "policy_rng", "rollout", "sample_trajectories"]

_POLICY_STREAM = 1


def policy_rng(seed: int | None) -> np.random.Generator:
    """The generator a policy draws from in an episode reset with ``seed``.

    Parameters
    ----------
    seed : int or None
        The episode's ``backend.reset`` seed; None: an unseeded generator.

    Returns
    -------
    numpy.random.Generator
        ``default_rng(SeedSequence(seed, spawn_key=(1,)))``, a stream
        independent of the backend's ``default_rng(seed)``.
    """
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_POLICY_STREAM,)))


def rollout(
    backend: Backend,
    actions: ArrayLike | Policy,
    seed: int | None,
    *,
    n_steps: int | None = None,
    rng: np.random.Generator | None = None,
) -> Trajectory:
    """Reset the backend and run a policy once: one sampled trajectory.

    Parameters
    ----------
    backend : Backend
        The simulated robot.
    actions : array-like of shape (n_steps, action_dim) or Policy
        A fixed action sequence (bit for bit the same trajectory as an
        :class:`~casml.policies.ActionSequence` of it), or a policy called as
        ``act(state, t, rng)`` after ``reset()``.
    seed : int or None
        Passed to ``backend.reset``; None continues the backend's generator.
    n_steps : int or None, default=None
        Episode length for a policy whose ``n_steps`` is None (a backend
        never ends an episode itself); for any other policy it must be None
        or equal to ``policy.n_steps``.
    rng : numpy.random.Generator or None, default=None
        The policy's generator; default :func:`policy_rng(seed) <policy_rng>`.

    Returns
    -------
    Trajectory
        ``states`` of shape (n_steps + 1, state_dim) and the actions as the
        backend applied them (after clipping to its cap, when the backend
        reports them through ``last_action``, as every
        :class:`~casml.backends.BaseBackend` does); shorter when the
        backend ends the episode first (its ``done`` turns True after step
        ``t``: ``t + 1`` actions and ``t + 2`` states).

    Raises
    ------
    ValueError
        If ``actions`` is not a finite (n_steps >= 1, action_dim) array or a
        policy of the backend's action dimension, or ``n_steps`` is missing
        or contradicts the policy's; checked before the backend is reset.
    """
    if not _is_closed_loop(actions):
        return _run(backend, _check_actions(backend, _open_loop(actions)), seed)
    policy, steps = _check_policy(backend, actions, n_steps)  # type: ignore[arg-type]
    return _run_policy(backend, policy, steps, seed, rng)


def _is_closed_loop(actions: object) -> bool:
    """Whether ``actions`` is a policy other than an :class:`ActionSequence`."""
    from casml.learner.protocols import Policy

    return isinstance(actions, Policy) and not isinstance(actions, ActionSequence)


def _open_loop(actions: ArrayLike | Policy) -> ArrayLike:
    """The array of an open-loop policy (an array or an :class:`ActionSequence`)."""
    return actions.actions if isinstance(actions, ActionSequence) else actions  # type: ignore[return-value]


def _check_actions(backend: Backend, actions: ArrayLike) -> NDArray:
    """``actions`` as a finite float64 (n_steps >= 1, action_dim) array, or ValueError."""
    actions = as_finite_array(actions, "actions", 2, backend.action_dim)
    if actions.shape[0] < 1:
        raise ValueError("actions must hold at least one step, got shape (0, action_dim)")
    return actions


def _check_policy(backend: Backend, policy: Policy, n_steps: int | None) -> tuple[Policy, int]:
    """The policy and its episode length, checked against the backend."""
    if policy.action_dim != backend.action_dim:
        raise ValueError(
            f"the policy's action_dim {policy.action_dim} differs from the backend's "
            f"{backend.action_dim}"
        )
    return policy, _episode_length(policy, n_steps)


def _episode_length(policy: Policy, n_steps: int | None) -> int:
    """``n_steps`` or the policy's own, >= 1; ValueError when neither or both disagree."""
    own = policy.n_steps
    if n_steps is not None:
        if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
            raise ValueError(f"n_steps must be an int >= 1 or None, got {n_steps!r}")
        if own is not None and own != n_steps:
            raise ValueError(f"n_steps={n_steps} contradicts the policy's n_steps={own}")
        return int(n_steps)
    if own is None:
        raise ValueError(
            f"{policy!r} has no n_steps and nothing else ends the episode: pass n_steps"
        )
    return int(own)


def _run(backend: Backend, actions: NDArray, seed: int | None) -> Trajectory:
    """:func:`rollout` for actions :func:`_check_actions` has accepted."""
    n_steps = actions.shape[0]
    states = np.empty((n_steps + 1, backend.state_dim))
    states[0] = backend.reset(seed=seed)
    step = backend.step
    ends = hasattr(backend, "done")  # a backend that can end an episode itself
    if not hasattr(backend, "last_action"):
        for t in range(n_steps):
            states[t + 1] = step(actions[t])
            if ends and backend.done:  # type: ignore[attr-defined]
                return Trajectory(states[: t + 2], actions[: t + 1])
        return Trajectory(states, actions.copy())
    applied = np.empty_like(actions)
    for t in range(n_steps):
        states[t + 1] = step(actions[t])
        applied[t] = backend.last_action
        if ends and backend.done:  # type: ignore[attr-defined]
            return Trajectory(states[: t + 2], applied[: t + 1])
    return Trajectory(states, applied)


def _run_policy(
    backend: Backend,
    policy: Policy,
    n_steps: int,
    seed: int | None,
    rng: np.random.Generator | None,
) -> Trajectory:
    """:func:`rollout` of a closed-loop policy: ``act`` on each state the backend returns."""
    generator = policy_rng(seed) if rng is None else rng
    states = np.empty((n_steps + 1, backend.state_dim))
    applied = np.empty((n_steps, backend.action_dim))
    reports = hasattr(backend, "last_action")
    ends = hasattr(backend, "done")
    states[0] = backend.reset(seed=seed)
    policy.reset()
    for t in range(n_steps):
        state = states[t]
        state.flags.writeable = False  # a read-only view: the policy cannot edit the record
        action = policy.act(state, t, generator)
        states[t + 1] = backend.step(action)
        applied[t] = backend.last_action if reports else action  # type: ignore[attr-defined]
        if ends and backend.done:  # type: ignore[attr-defined]
            return Trajectory(states[: t + 2], applied[: t + 1])
    return Trajectory(states, applied)


def episode_seeds(seed: int, n: int) -> list[int]:
    """The per-episode seeds :func:`sample_trajectories` uses.

    Episode ``i`` gets ``SeedSequence(seed).spawn(n)[i].generate_state(1, uint64)[0]``:
    independent streams, and the first ``k`` seeds are the same for every
    ``n >= k`` (asking for more episodes keeps the earlier ones).

    Parameters
    ----------
    seed : int
        Root seed, >= 0.
    n : int
        Number of episodes.

    Returns
    -------
    list of int
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    children = np.random.SeedSequence(int(seed)).spawn(int(n))
    return [int(child.generate_state(1, np.uint64)[0]) for child in children]


def sample_trajectories(
    backend: Backend,
    actions: ArrayLike | Policy,
    n: int,
    seed: int,
    *,
    n_steps: int | None = None,
) -> list[Trajectory]:
    """Sample ``n`` episodes of one policy, each from its own seed.

    Parameters
    ----------
    backend : Backend
        The simulated robot; reused for every episode.
    actions : array-like of shape (n_steps, action_dim) or Policy
        A fixed action sequence, or a policy (``reset()`` before each
        episode; its generator is :func:`policy_rng` of the episode's seed).
    n : int
        Number of episodes.
    seed : int
        Root seed; episode ``i`` is reset with ``episode_seeds(seed, n)[i]``,
        so it equals ``rollout(backend, actions, episode_seeds(seed, n)[i])``.
    n_steps : int or None, default=None
        Episode length for a policy without ``n_steps``.

    Returns
    -------
    list of Trajectory
        One per episode, in order; an episode the backend ended early
        (``done``) is shorter, as in :func:`rollout`.

    Raises
    ------
    ValueError
        If ``actions`` is not a finite (n_steps >= 1, action_dim) array or a
        policy of the backend's action dimension, or ``n_steps`` is missing
        (checked once, before the first episode), or for a negative seed or n.
    """
    if not _is_closed_loop(actions):
        checked = _check_actions(backend, _open_loop(actions))
        # checked once, not once per episode
        return [_run(backend, checked, s) for s in episode_seeds(seed, n)]
    policy, steps = _check_policy(backend, actions, n_steps)  # type: ignore[arg-type]
    return [_run_policy(backend, policy, steps, s, None) for s in episode_seeds(seed, n)]


class BackendSource:
    """A :class:`~casml.TrajectorySource`: a simulator backend driven by a policy.

    Parameters
    ----------
    backend : Backend or callable
        The backend, or a callable with no argument that builds one (for
        example ``functools.partial(casml.make_backend, "mujoco")``), called
        on first use.  The source owns it: :meth:`close` closes it.
    policy : Policy or array-like of shape (n_steps, action_dim)
        The policy every episode runs.
    n_steps : int or None, default=None
        Episode length for a policy without ``n_steps``.

    Attributes
    ----------
    metadata : SpaceInfo
        The backend's ``metadata`` (property; builds the backend).
    backend : Backend
        The backend (property; builds it on first use).
    policy : Policy
        The policy (an array is wrapped in an :class:`~casml.policies.ActionSequence`).

    Examples
    --------
    >>> import functools, casml
    >>> from casml.policies.nao import scripted
    >>> with casml.BackendSource(functools.partial(casml.make_backend, "mujoco"),
    ...                          scripted("lift")) as source:
    ...     episodes = source.sample(2, seed=0)
    ...     names = source.metadata.state_names
    >>> [e.n_steps for e in episodes], names
    ([74, 74], ('x', 'y', 'z'))
    """

    def __init__(
        self,
        backend: Backend | Callable[[], Backend],
        policy: Policy | ArrayLike,
        *,
        n_steps: int | None = None,
    ) -> None:
        self.policy: Policy = as_policy(policy)
        _episode_length(self.policy, n_steps)  # validated now, not at the first sample
        self.n_steps = n_steps
        self._backend: Backend | None = None
        self._factory: Callable[[], Backend] | None = None
        if isinstance(backend, type) or (callable(backend) and not hasattr(backend, "step")):
            self._factory = backend  # a class or a function: built on first use
        elif hasattr(backend, "reset") and hasattr(backend, "step"):
            self._backend = backend  # type: ignore[assignment]
        else:
            raise ValueError(
                f"backend must be a Backend or a callable that builds one, got {backend!r}"
            )
        self._closed = False
        self._metadata: SpaceInfo | None = None

    @property
    def backend(self) -> Backend:
        """The backend, built by the factory on first use."""
        if self._closed:
            raise RuntimeError("BackendSource: the source is closed (close() was called)")
        if self._backend is None:
            assert self._factory is not None
            self._backend = self._factory()
        return self._backend

    @property
    def metadata(self) -> SpaceInfo:
        """The backend's state and action spaces."""
        if self._metadata is None:
            metadata = getattr(self.backend, "metadata", None)
            if metadata is None:
                raise ValueError(
                    f"{type(self.backend).__name__} declares no metadata; a backend must "
                    "(casml.backends.Backend)"
                )
            self._metadata = metadata
        return self._metadata

    def sample(self, n: int, seed: int) -> list[Trajectory]:
        """Sample ``n`` episodes: :func:`sample_trajectories` of the backend and policy.

        Parameters
        ----------
        n : int
            Number of episodes, >= 0.
        seed : int
            Root seed, >= 0; one seed, one list of episodes, bit for bit.

        Returns
        -------
        list of Trajectory
            ``n`` episodes, in order.
        """
        return sample_trajectories(self.backend, self.policy, n, seed, n_steps=self.n_steps)

    def close(self) -> None:
        """Close the backend (if it was built); calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        if self._backend is not None:
            self._backend.close()

    def __enter__(self) -> BackendSource:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        what = type(self._backend).__name__ if self._backend is not None else repr(self._factory)
        return f"BackendSource({what}, {self.policy!r})"
