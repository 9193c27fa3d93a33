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

    Nothing is allocated per cycle: the draws land in a preallocated buffer
    (:attr:`sensor` is a view into it) and :meth:`cycle` returns a buffer of
    its own; the next cycle overwrites both (copy them to keep them).

    Parameters
    ----------
    servo_drift : array-like of shape (n_joints,)
        Standard deviation of each joint's drift rate, rad per cycle.
    servo_noise : float
        Standard deviation of the per-cycle servo target noise, rad.
    sensor_noise : float
        Standard deviation of the position sensor noise per axis, m.

    Attributes
    ----------
    rate : ndarray of shape (n_joints,)
        This episode's drift rates, rad per cycle.
    offset : ndarray of shape (n_joints,)
        The accumulated drift (the servo offset), rad.
    sensor : ndarray of shape (3,)
        This cycle's sensor error, m.
    """

    def __init__(self, servo_drift: NDArray, servo_noise: float, sensor_noise: float) -> None:
        self.servo_drift = np.asarray(servo_drift, dtype=np.float64)
        n = self.n_joints = self.servo_drift.shape[0]
        self.scale = np.concatenate([np.full(n, servo_noise), np.full(3, sensor_noise)])
        self.rate = np.zeros(n)
        self.offset = np.zeros(n)
        self._draw = np.zeros(n + 3)
        self._servo_draw = self._draw[:n]
        self._sensor_scale = self.scale[n:]
        self.sensor = self._draw[n:]
        self._error = np.zeros(n)

    def reset(self, rng: np.random.Generator) -> None:
        """Draw the episode's drift rates and first sensor error; zero the offsets.

        Parameters
        ----------
        rng : numpy.random.Generator
            The episode generator.
        """
        self.rate = self.servo_drift * rng.standard_normal(self.n_joints)
        self.offset[:] = 0.0
        rng.standard_normal(out=self.sensor)
        np.multiply(self.sensor, self._sensor_scale, out=self.sensor)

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
            Servo target error in radians: a buffer that the next call
            overwrites.
        """
        draw = self._draw
        rng.standard_normal(out=draw)
        np.multiply(draw, self.scale, out=draw)
        offset = self.offset
        np.add(offset, self.rate, out=offset)
        return np.add(offset, self._servo_draw, out=self._error)
