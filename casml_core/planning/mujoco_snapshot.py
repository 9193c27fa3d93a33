"""The state of a Gymnasium MuJoCo environment, taken and set back by ``set_state``.

Gymnasium's MuJoCo environments (``InvertedPendulum-v5``, ``Reacher-v5``,
...) expose their simulation state as joint positions and velocities:
``env.unwrapped.data.qpos`` and ``.qvel``, set back with
``env.unwrapped.set_state(qpos, qvel)`` (which also runs ``mj_forward``).
For the environments without actuator activations, mocap bodies or
time-dependent rewards — InvertedPendulum and Reacher among them — that
pair is the whole state the next step depends on, so a second environment
restored from a :class:`MujocoSnapshot` takes bit for bit the steps the
episode's would (``tests/test_benchmarks.py`` checks it for both).

:class:`casml.planning.oracle.MujocoStateOracle` does that before each
candidate sequence and steps the clone through it
with the environment's own ``step`` (its ``frame_skip`` MuJoCo steps and
its observation), one candidate after another, a sequence ending where the
environment terminates it: exact and general, and sequential, so its cost is
``n_candidates × horizon × iterations`` environment steps per control step
(``bench/bench_benchmarks.py`` measures it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["MujocoSnapshot", "is_mujoco_env"]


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
