"""An example casml plugin: ``kde``, a Gaussian kernel-density scorer.

CASML's default scorer weighs a candidate successor ``s + Δs_c`` by a
Gaussian HMM's likelihood of the two-step sequence ``⟨s, s + Δs_c⟩``.  This
scorer weighs it instead by how densely the observed states surround it: the
log of a Gaussian kernel density estimate over every state the model has
seen, with a bandwidth in metres.  Candidates that stay on the trajectories
the robot actually followed get the larger share of probability.

Use it in a run config::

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
from casml.strategies import Params, Strategy

__all__ = ["KernelDensityScorer", "casml_register"]

__version__ = "0.1.0"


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
    """Contribute the ``kde`` scorer."""
    registry.add_scoring(KernelDensityScorer)
