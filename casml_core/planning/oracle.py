"""Oracles: the simulator itself as dynamics, so a planner can be run on the true dynamics.

The same planner on a learned model and on an oracle measures what the
model costs ("CASML vs true dynamics").  :func:`make_oracle` picks one for
a backend:

``PendulumDynamics`` (Gymnasium ``Pendulum-v1``)
    Pendulum's equations (Gymnasium's ``PendulumEnv.step``), vectorised over
    the rollouts, with the environment's own ``g, m, l, dt``, speed and
    torque limits.  :meth:`~PendulumDynamics.sync` reads the environment's
    exact internal state ``env.unwrapped.state = (θ, θ̇)`` so that rollouts
    from the current observation start from the float64 state, not its
    float32 observation.  Markov, so value iteration can use it too.
``GymStateOracle`` (other Gymnasium classic-control environments)
    A second copy of the environment whose ``unwrapped.state`` is set to the
    episode's before each rollout, stepped one candidate after another (no
    vectorised equations): general and slow.
``MujocoStateOracle`` (Gymnasium MuJoCo environments: InvertedPendulum-v5, Reacher-v5, ...)
    A second copy of the environment restored before each candidate
    sequence from a :class:`~casml.planning.mujoco_snapshot.MujocoSnapshot`
    (``qpos``, ``qvel``) by ``set_state``, then stepped by the environment's
    own ``step``: bit for bit the episode's steps, sequential too.
``NaoSnapshotOracle`` (the MuJoCo or PyBullet Nao arm, Cartesian or joint control)
    A second backend with the same parameters, its simulation (MuJoCo:
    ``MjData`` copied by ``mujoco.mj_copyData``; PyBullet: every arm joint's
    position and velocity, set with ``resetJointState``), joint command,
    servo noise state and random generator set to the episode's before each
    candidate sequence, which it then steps; sequential too.  It needs the
    backend's ``snapshot()`` / ``restore()``; see :func:`make_oracle`.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from casml.planning.base import MarkovDynamics, Successor
from casml.planning.mujoco_snapshot import MujocoSnapshot, is_mujoco_env

if TYPE_CHECKING:
    from collections.abc import Callable

    from casml.learner.protocols import SpaceInfo

__all__ = [
    "CloneOracle",
    "GymStateOracle",
    "MujocoStateOracle",
    "NaoSnapshotOracle",
    "PendulumDynamics",
    "make_oracle",
]


class PendulumDynamics(MarkovDynamics):
    """Pendulum-v1's equations in numpy, vectorised over rows (the true dynamics).

    With ``θ = atan2(sin θ, cos θ)`` and ``u`` clipped to ``±max_torque``:
    ``θ̇' = clip(θ̇ + (3g/(2l) sin θ + 3/(m l²) u) dt, ±max_speed)``,
    ``θ' = θ + θ̇' dt``; the state is ``(cos θ', sin θ', θ̇')``.

    Parameters
    ----------
    space : casml.SpaceInfo
        The environment's spaces.
    g, m, l, dt, max_speed, max_torque : float
        Gymnasium's defaults: 10.0, 1.0, 1.0, 0.05, 8.0, 2.0.

    Attributes
    ----------
    exact : tuple of (ndarray, ndarray) or None
        The last synced observation and the exact ``(θ, θ̇)`` behind it.
    """

    def __init__(
        self,
        space: SpaceInfo,
        *,
        g: float = 10.0,
        m: float = 1.0,
        l: float = 1.0,  # noqa: E741 - Gymnasium's name
        dt: float = 0.05,
        max_speed: float = 8.0,
        max_torque: float = 2.0,
    ) -> None:
        super().__init__(space)
        self.g, self.m, self.l, self.dt = g, m, l, dt
        self.max_speed, self.max_torque = max_speed, max_torque
        self.exact: tuple[NDArray, NDArray] | None = None

    @classmethod
    def from_env(cls, env: Any, space: SpaceInfo) -> PendulumDynamics:
        """The dynamics of a Gymnasium ``PendulumEnv`` (its parameters read from it).

        Parameters
        ----------
        env : gymnasium.Env
            ``Pendulum-v1`` (wrapped or not).
        space : casml.SpaceInfo

        Returns
        -------
        PendulumDynamics
            The dynamics with the environment's parameters.
        """
        u = env.unwrapped
        return cls(
            space,
            g=float(u.g),
            m=float(u.m),
            l=float(u.l),
            dt=float(u.dt),
            max_speed=float(u.max_speed),
            max_torque=float(u.max_torque),
        )

    def sync(self, backend: Any) -> None:
        """Remember the environment's exact ``(θ, θ̇)`` behind its current observation.

        Parameters
        ----------
        backend : casml.backends.gymnasium_env.GymnasiumBackend
            The simulator the episode runs on.
        """
        env = backend.env.unwrapped
        th, thdot = (float(x) for x in env.state)
        obs = np.array([np.cos(th), np.sin(th), thdot], dtype=np.float32).astype(np.float64)
        self.exact = (obs, np.array([th, thdot]))

    def _angles(self, states: NDArray) -> tuple[NDArray, NDArray]:
        th = np.arctan2(states[:, 1], states[:, 0])
        thdot = states[:, 2].copy()
        if self.exact is not None:
            obs, exact = self.exact
            same = np.all(states == obs, axis=1)
            th[same], thdot[same] = exact[0], exact[1]
        return th, thdot

    def step(
        self, states: NDArray, actions: NDArray, rng: np.random.Generator, successor: Successor
    ) -> tuple[NDArray, NDArray]:
        """One Pendulum step of every row (``rng`` and ``successor`` unused: deterministic).

        Parameters
        ----------
        states : ndarray of shape (n, 3)
            States, one per row, in the state's units.
        actions : ndarray of shape (n, 1)
            Actions, one per row, in the actions' units.
        rng : numpy.random.Generator
            The source of every random draw.
        successor : {"sample", "mean"}

        Returns
        -------
        next_states : ndarray of shape (n, 3)
            The true next states ``(cos θ', sin θ', θ̇')``.
        ok : ndarray of bool, shape (n,)
            All True.
        """
        self.n_calls += 1
        th, thdot = self._angles(states)
        u = np.clip(actions[:, 0], -self.max_torque, self.max_torque)
        accel = 3.0 * self.g / (2.0 * self.l) * np.sin(th) + 3.0 / (self.m * self.l**2) * u
        new_thdot = np.clip(thdot + accel * self.dt, -self.max_speed, self.max_speed)
        new_th = th + new_thdot * self.dt
        out = np.stack([np.cos(new_th), np.sin(new_th), new_thdot], axis=1)
        return out, np.ones(len(states), dtype=bool)


class CloneOracle:
    """Dynamics that step a clone of the simulator, restored to the episode's state.

    What every oracle shares: :meth:`sync` keeps the episode's current state
    (a subclass's :meth:`_capture`), and :meth:`unroll` restores it into the
    clone before each action sequence (:meth:`_restore`) and steps the
    clone through it (:meth:`_step`), until the sequence ends.

    Attributes
    ----------
    space : casml.SpaceInfo
        The simulator's spaces.
    n_calls : int
        Unroll calls (each steps every candidate through the horizon).
    """

    space: SpaceInfo
    n_calls: int = 0
    ends_at_until: ClassVar[bool] = True
    """Whether ``until`` ends a sequence (else only the simulator's own end does)."""
    _saved: Any = None

    def _capture(self, backend: Any) -> Any:
        raise NotImplementedError(f"{type(self).__name__}._capture")

    def _restore(self, saved: Any) -> None:
        raise NotImplementedError(f"{type(self).__name__}._restore")

    def _step(self, action: NDArray) -> tuple[NDArray, bool]:
        raise NotImplementedError(f"{type(self).__name__}._step")

    def sync(self, backend: Any) -> None:
        """Keep the episode's current state, which every sequence starts from.

        Parameters
        ----------
        backend : casml.backends.Backend
            The simulator the episode runs on.
        """
        self._saved = self._capture(backend)

    def unroll(
        self,
        state: NDArray,
        actions: NDArray,
        rng: np.random.Generator,
        successor: Successor,
        until: Callable[[NDArray], NDArray] | None = None,
    ) -> tuple[NDArray, NDArray]:
        """Restore the synced state into the clone and step it through each sequence.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current observation (the synced state is what starts each sequence).
        actions : ndarray of shape (n, horizon, action_dim)
            The candidate action sequences, one per row, in the actions' units.
        rng : numpy.random.Generator
            Unused (the clone's own noise, if any, continues its generator).
        successor : {"sample", "mean"}
            Unused.
        until : callable, optional
            ``until(states) -> bool``: a sequence ends there (not stepped
            further), as it does where the simulator itself says it ended.

        Returns
        -------
        states : ndarray of shape (n, horizon + 1, state_dim)
            The states each sequence visited, the current one first; after its
            end, the last one repeats.
        ok : ndarray of bool, shape (n, horizon)
            All True.
        """
        if self._saved is None:
            raise RuntimeError(f"{type(self).__name__}.sync(backend) must come before unroll")
        self.n_calls += 1
        n, horizon, _ = actions.shape
        out = np.empty((n, horizon + 1, len(state)))
        out[:, 0] = state
        for i in range(n):
            self._restore(self._saved)
            for t in range(horizon):
                out[i, t + 1], ended = self._step(actions[i, t])
                if ended or (
                    self.ends_at_until and until is not None and until(out[i, t + 1][None])[0]
                ):
                    out[i, t + 2 :] = out[i, t + 1]
                    break
        return out, np.ones((n, horizon), dtype=bool)


class GymStateOracle(CloneOracle):
    """A Gymnasium classic-control environment cloned through ``unwrapped.state``.

    Parameters
    ----------
    backend : casml.backends.gymnasium_env.GymnasiumBackend
        The episode's backend; a second environment of the same id and
        ``kwargs`` is made for the unrolls.

    Attributes
    ----------
    space : casml.SpaceInfo
    n_calls : int
        Unroll calls (each steps every candidate through the horizon).
    """

    ends_at_until = False  # the environment's own termination ends a sequence

    def __init__(self, backend: Any) -> None:
        import gymnasium

        self.space = backend.metadata
        self.n_calls = 0
        params = backend.params
        self._env: Any = gymnasium.make(params.id, **params.kwargs).unwrapped
        self._env.reset(seed=0)
        self._dtype = backend.env.action_space.dtype
        self._shape = backend.env.action_space.shape

    def _capture(self, backend: Any) -> Any:
        return copy.deepcopy(backend.env.unwrapped.state)

    def _restore(self, saved: Any) -> None:
        self._env.state = copy.deepcopy(saved)

    def _step(self, action: NDArray) -> tuple[NDArray, bool]:
        obs, _, terminated, _, _ = self._env.step(action.astype(self._dtype).reshape(self._shape))
        return np.asarray(obs, dtype=float).reshape(-1), bool(terminated)


class NaoSnapshotOracle(CloneOracle):
    """The Nao arm cloned by snapshots: a second backend, restored per sequence.

    Parameters
    ----------
    backend : casml.backends.nao_arm.NaoArmBackend
        The episode's backend (MuJoCo or PyBullet); it must offer
        ``snapshot()`` and ``restore()``.
    factory : callable
        Builds the second backend (same parameters).

    Attributes
    ----------
    space : casml.SpaceInfo
    n_calls : int
        Unroll calls (each steps every candidate through the horizon).
    """

    def __init__(self, backend: Any, factory: Callable[[], Any]) -> None:
        self.space = backend.metadata
        self.n_calls = 0
        self._clone = factory()
        self._clone.reset(seed=0)

    def _capture(self, backend: Any) -> Any:
        return backend.snapshot()

    def _restore(self, saved: Any) -> None:
        self._clone.restore(saved)

    def _step(self, action: NDArray) -> tuple[NDArray, bool]:
        return self._clone.step(action), False

    def close(self) -> None:
        """Close the clone."""
        self._clone.close()


class MujocoStateOracle(CloneOracle):
    """A Gymnasium MuJoCo environment cloned by ``set_state``, stepped per candidate.

    Parameters
    ----------
    backend : casml.backends.gymnasium_env.GymnasiumBackend
        The episode's backend; a second environment of the same id and
        ``kwargs`` is made for the unrolls.

    Attributes
    ----------
    space : casml.SpaceInfo
    n_calls : int
        Unroll calls (each steps every candidate through the horizon).

    Raises
    ------
    ValueError
        For an environment :func:`is_mujoco_env` refuses, naming it.
    """

    def __init__(self, backend: Any) -> None:
        import gymnasium

        if not is_mujoco_env(backend.env):
            raise ValueError(
                f"{type(backend.env.unwrapped).__name__} is no MuJoCo environment whose "
                "state set_state(qpos, qvel) sets (it needs MuJoCo data and no actuator "
                "activations)"
            )
        self.space = backend.metadata
        self.n_calls = 0
        params = backend.params
        self._env: Any = gymnasium.make(params.id, **params.kwargs).unwrapped
        self._env.reset(seed=0)
        self._dtype = backend.env.action_space.dtype
        self._shape = backend.env.action_space.shape

    def _capture(self, backend: Any) -> MujocoSnapshot:
        return MujocoSnapshot.take(backend.env)

    def _restore(self, saved: MujocoSnapshot) -> None:
        saved.restore(self._env)

    def _step(self, action: NDArray) -> tuple[NDArray, bool]:
        command = action.astype(self._dtype).reshape(self._shape)  # as the backend applies it
        obs, _, terminated, _, _ = self._env.step(command)
        return np.asarray(obs, dtype=float).reshape(-1), bool(terminated)

    def close(self) -> None:
        """Close the clone."""
        self._env.close()


def make_oracle(backend: Any, factory: Callable[[], Any] | None = None) -> Any:
    """The oracle of a backend (see the module docstring).

    Parameters
    ----------
    backend : casml.backends.Backend
        The episode's backend.
    factory : callable, optional
        Builds a second backend with the same parameters (for the Nao).

    Returns
    -------
    PendulumDynamics, GymStateOracle, MujocoStateOracle or NaoSnapshotOracle
        The oracle that fits the backend (Gymnasium MuJoCo environments:
        :class:`MujocoStateOracle`).

    Raises
    ------
    ValueError
        For a backend whose simulator cannot be cloned here, saying why.
    """
    env = getattr(backend, "env", None)
    if env is not None:
        unwrapped = env.unwrapped
        if type(unwrapped).__name__ == "PendulumEnv":
            return PendulumDynamics.from_env(env, backend.metadata)
        if hasattr(unwrapped, "state"):
            return GymStateOracle(backend)
        if is_mujoco_env(env):
            return MujocoStateOracle(backend)
        raise ValueError(
            f"no oracle for {type(unwrapped).__name__}: its state cannot be set through "
            "env.unwrapped.state (classic control) or set_state(qpos, qvel) (MuJoCo)"
        )
    if hasattr(backend, "snapshot") and hasattr(backend, "restore") and factory is not None:
        return NaoSnapshotOracle(backend, factory)
    raise ValueError(
        f"no oracle for {type(backend).__name__}: it offers no snapshot()/restore() of its "
        "simulation"
    )
