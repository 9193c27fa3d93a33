"""Built-in scoring strategy: ``hmm``, the paper's Gaussian-HMM forward scorer."""

from __future__ import annotations

from typing import Literal, Self

import numpy as np
from hmmlearn.hmm import GaussianHMM
from numpy.typing import NDArray
from pydantic import Field

from casml import strategies
from casml.errors import NotFittedError
from casml.hmm import TwoStepForward, fit_gaussian_hmm
from casml.strategies import Strategy

__all__ = ["HMMScorer"]


class HMMScorer(Strategy):
    """Score a candidate ``s'`` of ``s`` by the Gaussian-HMM log-likelihood of ``⟨s, s'⟩``.

    The HMM is fitted to every observed state (not only the retained cases),
    initialised from a Gaussian mixture and refined by Baum–Welch; see
    :func:`casml.hmm.fit_gaussian_hmm`.  Scoring is one vectorised forward
    pass over all candidates (:class:`casml.hmm.TwoStepForward`).

    Parameters
    ----------
    params : HMMScorer.Params, optional
        The parameters as a ready model, positional only.  Another
        model is re-validated from its fields; leave it out to pass the
        parameters by keyword instead (not both: ``TypeError``).
    **kwargs
        The fields of ``HMMScorer.Params``, validated at construction; an
        invalid value raises ``casml.ConfigError`` naming ``scoring.<field>``.

        n_states : int, default=2
            Hidden states; >= 1.  (The authors' code defaults to 10 but crashes
            above 2; 2 is what their published runs could use.)
        covariance_type : {"full", "diag", "spherical", "tied"}, default="full"
            Form of each hidden state's emission covariance.
        n_iter : int, default=0
            Baum–Welch iterations after the mixture initialisation; >= 0.  The
            paper sets the HMM from the mixture alone (0); refinement raises the
            training likelihood but barely changes the candidates' weights.
        regularization : float, default=1e-6
            Variance floor as a fraction of the states' variance scale; > 0.

    Attributes
    ----------
    hmm_ : hmmlearn.hmm.GaussianHMM
        The fitted HMM.
    """

    kind = "scoring"
    name = "hmm"

    class Params(strategies.Params):
        n_states: int = Field(2, ge=1, description="Number of hidden states (>= 1).")
        covariance_type: Literal["full", "diag", "spherical", "tied"] = Field(
            "full", description="Shape of each state's emission covariance."
        )
        n_iter: int = Field(
            0,
            ge=0,
            description="Baum-Welch iterations after the GMM initialisation (>= 0; 0 is the "
            "paper's GMM-only initialisation).",
        )
        regularization: float = Field(
            1e-6,
            gt=0,
            allow_inf_nan=False,
            description="Covariance floor as a fraction of the states' mean per-axis variance "
            "(unitless, > 0).",
        )

    params: Params  # the model above, so that type checkers know its fields

    def fit(self, states: NDArray, lengths: NDArray, rng: np.random.Generator) -> Self:
        """Fit the HMM to every observed state, episode by episode.

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            Every observed state, episodes concatenated.
        lengths : ndarray of int, shape (n_episodes,)
            Number of observations in each episode, so that no transition is
            counted across two episodes.
        rng : numpy.random.Generator
            Draws the seed of the mixture's k-means initialisation.

        Returns
        -------
        HMMScorer
            ``self``, fitted.
        """
        p = self.params
        self.hmm_ = fit_gaussian_hmm(
            states,
            lengths,
            n_states=p.n_states,
            covariance_type=p.covariance_type,
            n_iter=p.n_iter,
            regularization=p.regularization,
            random_state=int(rng.integers(2**31 - 1)),
        )
        self._forward = TwoStepForward.from_hmm(self.hmm_)
        return self

    @property
    def hmm(self) -> GaussianHMM:
        """The fitted HMM; raises :class:`casml.NotFittedError` before :meth:`fit`."""
        if "hmm_" not in self.__dict__:
            raise NotFittedError("this HMMScorer is not fitted yet; call fit first")
        return self.hmm_

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """HMM log-likelihood of each two-step sequence ⟨query state, candidate⟩.

        Parameters
        ----------
        states : ndarray of shape (n_queries, state_dim)
            The query states.
        candidates : ndarray of shape (n_candidates, state_dim)
            The candidate successors of all queries.
        query_index : ndarray of intp, shape (n_candidates,), optional
            The query of each candidate; None means every candidate belongs to query 0.

        Returns
        -------
        ndarray of shape (n_candidates,)
            ``log p(s, s')`` by the two-step forward pass.

        Raises
        ------
        casml.NotFittedError
            Before :meth:`fit`.
        """
        if "_forward" not in self.__dict__:
            raise NotFittedError("this HMMScorer is not fitted yet; call fit first")
        return self._forward.log_likelihood(states, candidates, query_index)
