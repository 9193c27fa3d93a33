"""``knn_gaussian``: k-nearest-neighbour regression of ``Δs`` with a Gaussian per neighbourhood.

The kernel-based model class the paper cites (Ormoneit & Sen 2002, Jong &
Stone 2007), in its k-nearest-neighbour form: for a query ``(s, a)``,

1. find the ``k`` experiences ``⟨s_i, a_i, Δs_i⟩`` nearest to ``(s, a)`` in
   the standardised input space (each of the ``state_dim + action_dim``
   inputs divided by its standard deviation over the training data, so
   metres and radians, states and actions weigh alike), with a
   :class:`scipy.spatial.cKDTree`;
2. fit a Gaussian to their state changes: mean ``μ = (1/k) Σ Δs_i`` and
   covariance ``Σ = 1/(k − 1) Σ (Δs_i − μ)(Δs_i − μ)ᵀ + ridge · diag(v)``,
   ``v`` the per-dimension variance of every training ``Δs`` (the ridge is
   relative, so it means the same in metres and millimetres; a zero
   variance counts as 1);
3. the successors are ``n_candidates`` equally likely states
   ``s + μ + L z_j``, ``L`` the Cholesky factor of ``Σ`` and ``z_j`` fixed
   standard-normal offsets drawn once from ``random_state`` and
   moment-matched (:func:`~casml.plugins.models.baseline.gaussian_offsets`): the
   candidates have exactly the mean ``s + μ`` and covariance ``Σ``.

A query always gets candidates (there is no radius to fall outside of), and
the same query always the same ones; ``successors_batch(S, A)[q]`` equals
``successors(S[q], A[q])`` bit for bit (neighbour sums run over the ``k``
neighbours in order, for all queries at once).

Use it in a run config::

    model: {name: knn_gaussian, k: 10, n_candidates: 32}
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from casml.plugins.models.baseline import DeltaModel, gaussian_offsets

__all__ = ["KNNGaussian", "KNNGaussianParams"]


class KNNGaussianParams(BaseModel):
    """Parameters of the k-nearest-neighbour Gaussian model."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    k: int = Field(
        10,
        ge=1,
        le=10_000,
        description="Neighbours of a query in the standardised (state, action) space "
        "(1 to 10,000; fewer when fewer experiences are known).",
    )
    n_candidates: int = Field(
        32, ge=1, le=100_000, description="Candidate successors per query, K (1 to 100,000)."
    )
    ridge: float = Field(
        1e-4,
        gt=0,
        description="Added to the neighbourhood covariance, relative to each dimension's "
        "variance of the training state changes (> 0).",
    )


class KNNGaussian(DeltaModel):
    """K-nearest-neighbour Gaussian dynamics: ``s' ~ s + N(μ_k(s, a), Σ_k(s, a))``.

    Parameters
    ----------
    k : int, default=10
        Neighbours of a query (at most the number of experiences).
    n_candidates : int, default=32
        Candidate successors per query; each has probability ``1/n_candidates``.
    ridge : float, default=1e-4
        Covariance ridge, relative to the training state changes' variance.
    random_state : int or None, default=0
        Seed of the fixed candidate offsets; None: fresh entropy at each fit.

    Attributes
    ----------
    tree_ : scipy.spatial.cKDTree
        The standardised inputs of every experience.
    offsets_ : ndarray of shape (n_candidates, state_dim)
        The moment-matched standard-normal offsets ``z_j``.
    x_mean_, x_scale_ : ndarray of shape (state_dim + action_dim,)
        The inputs' standardisation.
    initial_states_ : ndarray of shape (n_episodes, state_dim)
        Every episode's first state.
    n_observations_ : int
        Experiences learned.
    n_cases_ : int
        Experiences kept (all of them).
    n_parameters_ : int
        Numbers kept: every experience's ``(s, a, Δs)``.
    state_dim_, action_dim_ : int
        Dimensions, fixed by the first experience.

    See Also
    --------
    casml.plugins.models.gp.GaussianProcess : A smooth regression with a predictive variance.

    Examples
    --------
    >>> import numpy as np, casml
    >>> from casml.plugins.models.knn_gaussian import KNNGaussian
    >>> from casml.testing.data import toy_trajectories
    >>> episodes = toy_trajectories()
    >>> model = KNNGaussian(k=5, n_candidates=8).fit(episodes)
    >>> model.successors(episodes[0].states[3], episodes[0].actions[3]).states.shape
    (8, 3)
    """

    name = "knn_gaussian"
    Params = KNNGaussianParams

    def __init__(
        self,
        *,
        k: int = 10,
        n_candidates: int = 32,
        ridge: float = 1e-4,
        random_state: int | None = 0,
    ) -> None:
        self.k = k
        self.n_candidates = n_candidates
        self.ridge = ridge
        self.random_state = random_state

    def _refit(self, x: NDArray, y: NDArray) -> None:
        self.tree_ = cKDTree(x)
        self._targets = y
        variance = y.var(axis=0)
        self._floor = self.params_.ridge * np.where(variance > 0, variance, 1.0)
        self.offsets_ = gaussian_offsets(self.params_.n_candidates, self.state_dim_, self._rng(0))

    def _gaussian(self, x: NDArray) -> tuple[NDArray, NDArray]:
        """Mean and covariance of the neighbours' ``Δs``, per standardised query."""
        k = min(self.params_.k, self.n_observations_)
        _, index = self.tree_.query(x, k=list(range(1, k + 1)))  # always (n_queries, k)
        y = self._targets
        total = y[index[:, 0]].copy()
        for j in range(1, k):  # in neighbour order: a row never depends on the others
            total += y[index[:, j]]
        mean = total / k
        d = self.state_dim_
        cov = np.zeros((len(x), d, d))
        for j in range(k):
            c = y[index[:, j]] - mean
            cov += c[:, :, None] * c[:, None, :]
        cov /= max(k - 1, 1)
        cov[:, np.arange(d), np.arange(d)] += self._floor
        return mean, cov

    def _deltas(self, x: NDArray) -> NDArray:
        mean, cov = self._gaussian(x)
        chol = np.linalg.cholesky(cov)
        spread = np.einsum("qed,jd->qje", chol, self.offsets_)
        out: NDArray = mean[:, None, :] + spread
        return out

    def _sizes(self) -> tuple[int, int]:
        n = self.n_observations_
        return n, n * (2 * self.state_dim_ + self.action_dim_)

    def predict_gaussian(self, states: ArrayLike, actions: ArrayLike) -> tuple[NDArray, NDArray]:
        """The Gaussian successor distribution of each query, before sampling candidates.

        Parameters
        ----------
        states : array-like of shape (n_queries, state_dim)
            The query states.
        actions : array-like of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        mean : ndarray of shape (n_queries, state_dim)
            ``s + μ``, the mean next state.
        covariance : ndarray of shape (n_queries, state_dim, state_dim)
            ``Σ``, ridge included.
        """
        s, a = self._queries(states, actions)
        mean, cov = self._gaussian((np.hstack([s, a]) - self.x_mean_) / self.x_scale_)
        return s + mean, cov
