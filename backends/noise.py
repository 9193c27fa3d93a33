"""Actuation and sensing noise of the simulated arm, drawn from the episode generator.

Three sources, each switched off by a zero standard deviation:

* **servo drift**: at reset every joint draws a drift rate
  ``r_j ~ N(0, servo_drift_j²)`` (rad per cycle); the servo's offset from its
  command grows by ``r_j`` every cycle.  This is the slow, per-episode error
  of a geared servo under a changing load, and what makes whole trajectories
  of one policy fan out.
* **servo noise**: white noise ``N(0, servo_noise²)`` (rad) added to every
  joint's servo target each cycle; it is not accumulated into the command.
* **sensor noise**: white noise ``N(0, sensor_noise²)`` (m) per axis on the
  reported end-effector position.

All draws come from the generator passed in, in a fixed order (one draw of
five drift rates at reset, then one draw of 5 + 3 normals per cycle), so one
seed gives one trajectory.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["ArmNoise"]


class ArmNoise:
    """Per-episode servo drift, per-cycle servo noise and sensor noise.

    Parameters
    ----------
    servo_drift : array-like of shape (n_joints,)
        Standard deviation of each joint's drift rate, rad per cycle.
    servo_noise : float
        Standard deviation of the per-cycle servo target noise, rad.
    sensor_noise : float
        Standard deviation of the position sensor noise per axis, m.
    """

    def __init__(self, servo_drift: NDArray, servo_noise: float, sensor_noise: float) -> None:
        self.servo_drift = np.asarray(servo_drift, dtype=np.float64)
        self.n_joints = self.servo_drift.shape[0]
        self.scale = np.concatenate([np.full(self.n_joints, servo_noise), np.full(3, sensor_noise)])
        self.rate = np.zeros(self.n_joints)
        self.offset = np.zeros(self.n_joints)
        self.sensor = np.zeros(3)

    def reset(self, rng: np.random.Generator) -> None:
        """Draw the episode's drift rates and zero the offsets.

        Parameters
        ----------
        rng : numpy.random.Generator
            The episode generator.
        """
        self.rate = self.servo_drift * rng.standard_normal(self.n_joints)
        self.offset = np.zeros(self.n_joints)
        self.sensor = self.scale[self.n_joints :] * rng.standard_normal(3)

    def cycle(self, rng: np.random.Generator) -> NDArray:
        """Advance one cycle; return the servo target error to add to the command.

        Also draws this cycle's sensor error, read by :attr:`sensor`.

        Parameters
        ----------
        rng : numpy.random.Generator
            The episode generator.

        Returns
        -------
        ndarray of shape (n_joints,)
            Servo target error in radians.
        """
        draw = self.scale * rng.standard_normal(self.n_joints + 3)
        self.offset += self.rate
        self.sensor = draw[self.n_joints :]
        return self.offset + draw[: self.n_joints]
