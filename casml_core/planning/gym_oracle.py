"""The oracle of a Gymnasium MuJoCo environment: a clone restored by ``set_state``.

Gymnasium's MuJoCo environments (``InvertedPendulum-v5``, ``Reacher-v5``,
...) expose their simulation state as joint positions and velocities:
``env.unwrapped.data.qpos`` and ``.qvel``, set back with
``env.unwrapped.set_state(qpos, qvel)`` (which also runs ``mj_forward``).
For the environments without actuator activations, mocap bodies or
time-dependent rewards — InvertedPendulum and Reacher among them — that
pair is the whole state the next step depends on, so a second environment
restored from a :class:`MujocoSnapshot` takes bit for bit the steps the
episode's would (``tests/test_benchmarks.py`` checks it for both).

:class:`MujocoStateOracle` does that before each candidate sequence and
steps the clone through it with the environment's own ``step`` (its
``frame_skip`` MuJoCo steps and its observation), one candidate after
another: exact and general, and sequential, so its cost is
``n_candidates × horizon × iterations`` environment steps per control step
(``bench/bench_benchmarks.py`` measures it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from collections.abc import Callable

    from casml.planning.base import Successor

__all__ = ["MujocoSnapshot", "MujocoStateOracle", "is_mujoco_env"]


@dataclass(frozen=True, eq=False)
class MujocoSnapshot:
    """Joint positions and velocities of a MuJoCo environment at one instant.

    Attributes
    ----------
    qpos : ndarray of shape (nq,)
        Generalised positions (``data.qpos``, a copy).
    qvel : ndarray of shape (nv,)
        Generalised velocities (``data.qvel``, a copy).
    """

    qpos: NDArray
    qvel: NDArray

    @classmethod
    def take(cls, env: Any) -> MujocoSnapshot:
        """Copy the state of an environment.

        Parameters
        ----------
        env : gymnasium.envs.mujoco.MujocoEnv
            The environment (wrapped or not).

        Returns
        -------
        MujocoSnapshot
            Copies of its ``qpos`` and ``qvel``.
        """
        data = env.unwrapped.data
        return cls(np.array(data.qpos, dtype=np.float64), np.array(data.qvel, dtype=np.float64))

    def restore(self, env: Any) -> None:
        """Set an environment of the same model to this state (``set_state``).

        Parameters
        ----------
        env : gymnasium.envs.mujoco.MujocoEnv
            The environment (wrapped or not).
        """
        env.unwrapped.set_state(self.qpos, self.qvel)


def is_mujoco_env(env: Any) -> bool:
    """Whether a Gymnasium environment is a MuJoCo one whose state ``set_state`` sets.

    Parameters
    ----------
    env : gymnasium.Env
        The environment (wrapped or not).

    Returns
    -------
    bool
        True when its unwrapped environment has ``set_state`` and MuJoCo ``data``
        with ``qpos`` and ``qvel``, and no actuator activations (``model.na == 0``:
        then ``qpos`` and ``qvel`` are its whole dynamic state).
    """
    u = env.unwrapped
    data, model = getattr(u, "data", None), getattr(u, "model", None)
    return (
        callable(getattr(u, "set_state", None))
        and hasattr(data, "qpos")
        and hasattr(data, "qvel")
        and int(getattr(model, "na", 1)) == 0
    )


class MujocoStateOracle:
    """A Gymnasium MuJoCo environment cloned by ``set_state``, stepped per candidate.

    Parameters
    ----------
    backend : casml.backends.gymnasium_env.GymnasiumBackend
        The episode's backend; a second environment of the same id and
        ``kwargs`` is made for the rollouts.

    Attributes
    ----------
    space : casml.SpaceInfo
    n_calls : int
        Rollout calls (each steps every candidate through the horizon).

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
        self._snapshot: MujocoSnapshot | None = None
        self._dtype = backend.env.action_space.dtype
        self._shape = backend.env.action_space.shape

    def sync(self, backend: Any) -> None:
        """Take a snapshot of the episode's simulation.

        Parameters
        ----------
        backend : casml.backends.gymnasium_env.GymnasiumBackend
            The simulator the episode runs on.
        """
        self._snapshot = MujocoSnapshot.take(backend.env)

    def rollout(
        self,
        state: NDArray,
        actions: NDArray,
        rng: np.random.Generator,
        successor: Successor,
        until: Callable[[NDArray], NDArray] | None = None,
    ) -> tuple[NDArray, NDArray]:
        """Restore the snapshot into the clone and step it through each sequence.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current observation (the snapshot is what starts each sequence).
        actions : ndarray of shape (n, horizon, action_dim)
            The candidate action sequences, one per row, in the actions' units
            (cast to the action space's dtype, as the backend does).
        rng : numpy.random.Generator
            Unused (the simulation is deterministic).
        successor : {"sample", "mean"}
            Unused.
        until : callable, optional
            ``until(states) -> bool``: a sequence ends there (not stepped
            further); the environment's own termination ends one too.

        Returns
        -------
        states : ndarray of shape (n, horizon + 1, state_dim)
            The observations each sequence visited, the current one first;
            after a sequence's end, its last observation repeated.
        ok : ndarray of bool, shape (n, horizon)
            All True.

        Raises
        ------
        RuntimeError
            Before the first :meth:`sync`.
        """
        if self._snapshot is None:
            raise RuntimeError("MujocoStateOracle.sync(backend) must come before a rollout")
        self.n_calls += 1
        n, horizon, _ = actions.shape
        out = np.empty((n, horizon + 1, len(state)))
        out[:, 0] = state
        env, snapshot = self._env, self._snapshot
        commands = actions.astype(self._dtype)
        for i in range(n):
            snapshot.restore(env)
            for t in range(horizon):
                obs, _, terminated, _, _ = env.step(commands[i, t].reshape(self._shape))
                out[i, t + 1] = obs
                if terminated or (until is not None and until(out[i, t + 1][None])[0]):
                    out[i, t + 2 :] = out[i, t + 1]
                    break
        return out, np.ones((n, horizon), dtype=bool)

    def close(self) -> None:
        """Close the clone."""
        self._env.close()
