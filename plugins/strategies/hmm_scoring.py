"""Built-in scoring strategy: ``hmm``, the paper's Gaussian-HMM forward scorer."""

from __future__ import annotations

from typing import Any, Literal, Self

import numpy as np
from hmmlearn.hmm import GaussianHMM
from numpy.typing import NDArray
from pydantic import Field

from casml.errors import NotFittedError
from casml.learner import strategies
from casml.learner.hmm import TwoStepForward, fit_gaussian_hmm
from casml.learner.strategies import Strategy

__all__ = ["HMMScorer"]


class HMMScorer(Strategy):
    """Score a candidate ``s'`` of ``s`` by the Gaussian-HMM log-likelihood of ``⟨s, s'⟩``.

    The HMM is fitted to every observed state (not only the retained cases),
    initialised from a Gaussian mixture and refined by Baum–Welch; see
    :func:`casml.learner.hmm.fit_gaussian_hmm`.  Scoring is one vectorised forward
    pass over all candidates (:class:`casml.learner.hmm.TwoStepForward`).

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

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted HMM as plain data, for a saved model (:meth:`casml.CASML.save`).

        Returns
        -------
        meta : dict
            ``{"fitted": False}`` before :meth:`fit`; else the HMM's
            settings: ``n_components`` (may be fewer than ``n_states`` for
            degenerate data), ``n_features``, ``covariance_type``,
            ``covars_floor``, ``min_covar``, ``n_iter``, ``random_state``.
        arrays : dict of str to ndarray
            ``startprob`` (n_components,), ``transmat`` (n_components,
            n_components), ``means`` (n_components, state_dim) and
            ``covars`` in hmmlearn's compact form of ``covariance_type``.
        """
        hmm = self.__dict__.get("hmm_")
        if hmm is None:
            return {"fitted": False}, {}
        meta = {
            "fitted": True,
            "n_components": int(hmm.n_components),
            "n_features": int(hmm.n_features),
            "covariance_type": str(hmm.covariance_type),
            "covars_floor": float(getattr(hmm, "covars_floor", 0.0)),
            "min_covar": float(hmm.min_covar),
            "n_iter": int(hmm.n_iter),
            "random_state": None if hmm.random_state is None else int(hmm.random_state),
        }
        arrays = {
            "startprob": np.asarray(hmm.startprob_, dtype=np.float64),
            "transmat": np.asarray(hmm.transmat_, dtype=np.float64),
            "means": np.asarray(hmm.means_, dtype=np.float64),
            "covars": np.asarray(hmm._covars_, dtype=np.float64),
        }
        return meta, arrays

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore the fitted HMM that :meth:`get_state` gave; scores are then bit for bit equal.

        Parameters
        ----------
        meta : dict
            :meth:`get_state`'s first value.
        arrays : dict of str to ndarray
            Its second value.

        Raises
        ------
        ValueError
            Naming the setting or array that is missing, of another shape
            than ``n_components`` and ``n_features`` imply, or not a valid
            HMM parameter (probabilities, positive-definite covariances).
        """
        from casml.learner.hmm import COVARIANCE_TYPES, RegularizedGaussianHMM

        if meta.get("fitted") is False and not arrays:
            for name in ("hmm_", "_forward"):
                self.__dict__.pop(name, None)
            return
        k, d = meta.get("n_components"), meta.get("n_features")
        kind = meta.get("covariance_type")
        if not (isinstance(k, int) and k >= 1 and isinstance(d, int) and d >= 1):
            raise ValueError(f"n_components and n_features must be integers >= 1, got {k!r}, {d!r}")
        if kind not in COVARIANCE_TYPES:
            raise ValueError(f"covariance_type must be one of {COVARIANCE_TYPES}, got {kind!r}")
        compact = {"full": (k, d, d), "diag": (k, d), "spherical": (k,), "tied": (d, d)}[kind]
        for name, shape in (
            ("startprob", (k,)),
            ("transmat", (k, k)),
            ("means", (k, d)),
            ("covars", compact),
        ):
            value = arrays.get(name)
            if value is None or value.shape != shape or value.dtype.kind != "f":
                got = "missing" if value is None else f"{value.dtype} of shape {value.shape}"
                raise ValueError(f"array {name!r}: expected float of shape {shape}, got {got}")
            if not np.isfinite(value).all():
                raise ValueError(f"array {name!r}: not finite")
        for name in ("startprob", "transmat"):  # hmmlearn checks the sums, not the signs
            value = arrays[name]
            if not ((value >= 0.0) & (value <= 1.0)).all():
                raise ValueError(
                    f"array {name!r}: probabilities must lie in [0, 1], got {value.tolist()}"
                )
        hmm = RegularizedGaussianHMM(
            n_components=k,
            covariance_type=kind,
            covars_floor=float(meta.get("covars_floor", 0.0)),
            min_covar=float(meta.get("min_covar", 1e-3)),
            n_iter=int(meta.get("n_iter", 1)),
            init_params="",
            params="stmc",
            random_state=meta.get("random_state"),
        )
        hmm.n_features = d
        hmm.startprob_ = arrays["startprob"].copy()
        hmm.transmat_ = arrays["transmat"].copy()
        hmm.means_ = arrays["means"].copy()
        hmm.covars_ = arrays["covars"]  # hmmlearn's setter copies and checks it
        try:
            hmm._check()
        except ValueError as exc:
            raise ValueError(f"not a valid HMM: {exc}") from None
        self.hmm_ = hmm
        self._forward = TwoStepForward.from_hmm(hmm)
