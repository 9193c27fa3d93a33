"""An example casml plugin: a scorer, a backend, a transition model and an experiment kind.

Four contributions, each in the place a real plugin would put it:

* ``kde`` (scoring strategy, this module): weighs CASML's candidate
  successors by a Gaussian kernel density of the observed states, instead of
  the default HMM likelihood;
* ``two_link_arm`` (backend, :mod:`casml_example_plugin.arm`): a planar
  shoulder-elbow arm under joint-torque control, 7-D state (angles rad,
  velocities rad/s, hand position and reach m), 2-D action (N m);
* ``linear_gaussian`` (transition model, :mod:`casml_example_plugin.linear`):
  ridge regression of ``Δs`` on ``[s, a, 1]`` with a Gaussian residual;
* ``one_step`` (experiment kind, :mod:`casml_example_plugin.one_step`): the
  one-step prediction error of any model against the "no change" baseline.

casml finds the plugin through the entry point ``example`` in the group
``casml`` (see ``pyproject.toml``) and calls :func:`casml_register`.  The
backend, model and kind are registered as lazy ``"module:Class"`` strings,
imported the first time a config or a run needs them.

Use the scorer in a run config::

    model:
      scoring: {name: kde, bandwidth: 0.002}
"""

from __future__ import annotations

from typing import Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.special import logsumexp

import casml
from casml.errors import NotFittedError
from casml.learner.strategies import Params, Strategy

__all__ = ["KernelDensityScorer", "casml_register"]

__version__ = "0.2.0"


class KernelDensityScorer(Strategy):
    """Score a candidate by the Gaussian kernel density of the observed states at it.

    ``score(c) = log Σ_i exp(-‖c - x_i‖² / (2 h²))`` over the observed states
    ``x_i`` (up to a constant, which the softmax of the scores cancels).

    Parameters
    ----------
    bandwidth : float, default=0.002
        Kernel standard deviation ``h``, metres; > 0.
    max_points : int, default=5000
        Observed states kept for the estimate (an evenly spaced subset when
        there are more); >= 1.

    Attributes
    ----------
    points_ : ndarray of shape (n_points, state_dim)
        The states the density is estimated from.
    """

    kind = "scoring"
    name = "kde"

    class Params(Params):
        bandwidth: float = Field(
            0.002, gt=0, allow_inf_nan=False, description="Kernel standard deviation, metres (> 0)."
        )
        max_points: int = Field(
            5000, ge=1, description="Observed states kept for the density estimate (>= 1)."
        )

    params: Params  # the model above, so that type checkers know its fields

    def fit(self, states: NDArray, lengths: NDArray, rng: np.random.Generator) -> Self:
        """Keep (a subset of) the observed states of shape (n_observations, state_dim)."""
        states = np.asarray(states, dtype=float)
        if len(states) > self.params.max_points:
            keep = np.linspace(0, len(states) - 1, self.params.max_points).round().astype(int)
            states = states[keep]
        self.points_ = states
        return self

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """The log density at each candidate, of shape (n_candidates,)."""
        if "points_" not in self.__dict__:
            raise NotFittedError("this KernelDensityScorer is not fitted yet; call fit first")
        candidates = np.atleast_2d(np.asarray(candidates, dtype=float))
        diff = candidates[:, None, :] - self.points_[None, :, :]
        sq = np.einsum("ijk,ijk->ij", diff, diff)
        return logsumexp(-sq / (2.0 * self.params.bandwidth**2), axis=1)


@casml.hookimpl
def casml_register(registry):
    """Contribute the scorer, the backend, the model and the experiment kind.

    ``kde`` (scoring), ``two_link_arm`` (backend), ``linear_gaussian``
    (model) and ``one_step`` (experiment); the last three as lazy
    ``"module:Class"`` strings.
    """
    registry.add_scoring(KernelDensityScorer)
    registry.add_backend("two_link_arm", "casml_example_plugin.arm:TwoLinkArm")
    registry.add("model", "casml_example_plugin.linear:LinearGaussian", "linear_gaussian")
    registry.add("experiment", "casml_example_plugin.one_step:OneStep", "one_step")
