"""``gp``: Gaussian-process regression of ``Δs`` on ``(s, a)`` (PILCO's model class).

A scikit-learn :class:`~sklearn.gaussian_process.GaussianProcessRegressor`
per state dimension (Deisenroth & Rasmussen 2011: one GP per output, each
with its own hyperparameters), or one shared by all of them
(``shared_kernel: true``: one kernel and one O(n³) factorisation, all outputs
alike), on

* inputs ``(s, a)`` standardised by the training data (each divided by its
  standard deviation);
* targets ``Δs`` standardised per dimension (what ``normalize_y`` does; the
  model does it itself so that it can predict from the fitted ``alpha_`` and
  ``L_`` below);
* the kernel ``C · RBF(ℓ) + WhiteKernel(σ²)``: a squared exponential with one
  length scale per input (``ard: true``, automatic relevance determination)
  or one for all, a signal variance ``C`` and a noise variance ``σ²``, all
  fitted by maximising the log marginal likelihood (L-BFGS-B, from
  ``ℓ = 1, C = 1, σ² = 0.01`` and ``n_restarts`` random starts; a failed
  optimisation is a :class:`casml.ConvergenceWarning`, a hyperparameter at
  a bound is not: a length scale at its upper bound is an input that does
  not matter, a noise variance at its lower bound noise-free data);
* at most ``max_train`` experiences (a random subset, drawn from
  ``random_state``, when there are more: exact GP inference costs O(n³)).

A query's predictive distribution is Gaussian with mean ``m(s, a)`` and, per
dimension, variance ``v(s, a) = k(x, x) + σ² − k_xᵀ K⁻¹ k_x`` (the noise
included: it is the distribution of the observed next state); the
successors are ``n_candidates`` equally likely states ``s + m + √v ⊙ z_j``
with the moment-matched offsets ``z_j`` drawn once from ``random_state``
(:func:`~casml.plugins.models.baseline.gaussian_offsets`).  With a shared kernel
the outputs' variances differ only by their scale.  The prediction uses
:func:`numpy.einsum` with the factor's inverse, so ``successors_batch(S,
A)[q]`` equals ``successors(S[q], A[q])`` bit for bit.

Use it in a run config::

    model: {name: gp, max_train: 500, n_candidates: 32}
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg import solve_triangular
from sklearn.exceptions import ConvergenceWarning as SklearnConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, WhiteKernel

from casml.errors import ConvergenceWarning
from casml.plugins.models.baseline import DeltaModel, gaussian_offsets

__all__ = ["GaussianProcess", "GaussianProcessParams"]


def _json_value(value: Any) -> Any:
    """A hyperparameter's value as JSON: a float, or a list of floats (an ARD length scale)."""
    array = np.asarray(value, dtype=float)
    return array.tolist() if array.ndim else float(array)


class GaussianProcessParams(BaseModel):
    """Parameters of the Gaussian-process model."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    n_candidates: int = Field(
        32, ge=1, le=100_000, description="Candidate successors per query, K (1 to 100,000)."
    )
    max_train: int = Field(
        500,
        ge=2,
        le=20_000,
        description="Experiences the GPs are trained on at most; a random subset of this size "
        "when there are more (2 to 20,000; the cost grows as its cube).",
    )
    shared_kernel: bool = Field(
        False,
        description="One GP (one kernel) for every state dimension instead of one GP per "
        "dimension (PILCO's choice, the default).",
    )
    ard: bool = Field(
        True, description="One RBF length scale per input (automatic relevance determination)."
    )
    n_restarts: int = Field(
        0,
        ge=0,
        le=100,
        description="Random restarts of the hyperparameters' optimiser (0 to 100).",
    )


class GaussianProcess(DeltaModel):
    """Gaussian-process dynamics: ``s' ~ s + N(m(s, a), diag v(s, a))``.

    Parameters
    ----------
    n_candidates : int, default=32
        Candidate successors per query; each has probability ``1/n_candidates``.
    max_train : int, default=500
        Experiences the GPs are trained on at most (a random subset beyond).
    shared_kernel : bool, default=False
        One GP for all state dimensions instead of one per dimension.
    ard : bool, default=True
        One length scale per input.
    n_restarts : int, default=0
        Random restarts of the hyperparameter optimiser.
    random_state : int or None, default=0
        Seed of the subset, the restarts and the fixed candidate offsets;
        None: fresh entropy at each fit.

    Attributes
    ----------
    regressors_ : list of sklearn.gaussian_process.GaussianProcessRegressor
        The fitted GPs: one per state dimension, or one (``shared_kernel``);
        only after a fit in this process (a loaded model predicts from
        ``kernels_`` and the saved weights).
    kernels_ : list of sklearn.gaussian_process.kernels.Kernel
        Their kernels with the fitted hyperparameters.
    train_index_ : ndarray of intp
        Which experiences the GPs were trained on.
    y_mean_, y_scale_ : ndarray of shape (state_dim,)
        The targets' standardisation.
    offsets_ : ndarray of shape (n_candidates, state_dim)
        The moment-matched standard-normal offsets ``z_j``.
    x_mean_, x_scale_ : ndarray of shape (state_dim + action_dim,)
        The inputs' standardisation.
    initial_states_ : ndarray of shape (n_episodes, state_dim)
        Every episode's first state.
    n_observations_ : int
        Experiences learned.
    n_cases_ : int
        Experiences the GPs keep (the training subset).
    n_parameters_ : int
        Numbers kept to predict: the subset's inputs, the weights ``K⁻¹ y``
        and the factors ``L⁻¹`` of each GP, and the hyperparameters.
    state_dim_, action_dim_ : int
        Dimensions, fixed by the first experience.

    See Also
    --------
    casml.plugins.models.knn_gaussian.KNNGaussian : A local, non-parametric Gaussian.

    Examples
    --------
    >>> from casml.plugins.models.gp import GaussianProcess
    >>> from casml.testing.data import toy_trajectories
    >>> episodes = toy_trajectories()
    >>> model = GaussianProcess(n_candidates=8).fit(episodes)
    >>> model.successors(episodes[0].states[3], episodes[0].actions[3]).states.shape
    (8, 3)
    """

    name = "gp"
    Params = GaussianProcessParams

    def __init__(
        self,
        *,
        n_candidates: int = 32,
        max_train: int = 500,
        shared_kernel: bool = False,
        ard: bool = True,
        n_restarts: int = 0,
        random_state: int | None = 0,
    ) -> None:
        self.n_candidates = n_candidates
        self.max_train = max_train
        self.shared_kernel = shared_kernel
        self.ard = ard
        self.n_restarts = n_restarts
        self.random_state = random_state

    def _kernel(self, n_inputs: int) -> Kernel:
        scale = np.ones(n_inputs) if self.params_.ard else 1.0
        return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(scale, (1e-2, 1e3)) + WhiteKernel(
            1e-2, (1e-10, 1e1)
        )

    def _refit(self, x: NDArray, y: NDArray) -> None:
        params = self.params_
        rng = self._rng(1)
        n = len(x)
        index = np.arange(n)
        if n > params.max_train:
            index = np.sort(rng.choice(n, params.max_train, replace=False))
        x, y = x[index], y[index]
        self.y_mean_ = y.mean(axis=0)
        std = y.std(axis=0)
        self.y_scale_ = np.where(std > 0, std, 1.0)
        targets = (y - self.y_mean_) / self.y_scale_
        columns = (
            [targets] if params.shared_kernel else [targets[:, [k]] for k in range(y.shape[1])]
        )
        regressors, inverse_factors, caught = [], [], []
        for column in columns:
            gp = GaussianProcessRegressor(
                kernel=self._kernel(x.shape[1]),
                normalize_y=False,  # standardised above
                n_restarts_optimizer=params.n_restarts,
                random_state=int(rng.integers(2**31)),
                copy_X_train=True,
            )
            with warnings.catch_warnings(record=True) as found:
                warnings.simplefilter("always", SklearnConvergenceWarning)
                gp.fit(x, column)
            caught += [
                str(w.message)
                for w in found
                if issubclass(w.category, SklearnConvergenceWarning)
                # a length scale at its upper bound is an irrelevant input, a noise at its
                # lower bound noise-free data: answers, not failures
                and "close to the specified" not in str(w.message)
            ]
            regressors.append(gp)
            # C order, as a loaded model holds it: einsum sums in an order that follows the layout
            inverse_factors.append(
                np.ascontiguousarray(solve_triangular(gp.L_, np.eye(len(x)), lower=True))
            )
        if caught:
            warnings.warn(
                f"gp: the hyperparameter fit of {len(caught)} GP(s) reported: {caught[0]}",
                ConvergenceWarning,
                stacklevel=4,
            )
        self.regressors_ = regressors
        self.train_index_ = index
        self.kernels_ = [gp.kernel_ for gp in regressors]
        self._train_x = x
        self._alphas = [np.ascontiguousarray(gp.alpha_.reshape(len(x), -1)) for gp in regressors]
        self._inverse_factors = inverse_factors
        self.offsets_ = gaussian_offsets(params.n_candidates, self.state_dim_, self._rng(0))

    def _fitted_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted GPs as data: hyperparameters, weights, inverse factors, offsets.

        The kernels' hyperparameters are kept as their values (not as
        ``theta``, their logarithms, whose round trip could change a bit).
        """
        meta = {
            "hyperparameters": [
                {h.name: _json_value(kernel.get_params()[h.name]) for h in kernel.hyperparameters}
                for kernel in self.kernels_
            ]
        }
        arrays: dict[str, NDArray] = {
            "train_index": self.train_index_,
            "y_mean": self.y_mean_,
            "y_scale": self.y_scale_,
            "offsets": self.offsets_,
        }
        for k, (alpha, inverse) in enumerate(zip(self._alphas, self._inverse_factors, strict=True)):
            arrays[f"alpha{k}"] = alpha
            arrays[f"inverse_factor{k}"] = inverse
        return meta, arrays

    def _restore_fitted(
        self, x: NDArray, meta: Mapping[str, Any], arrays: Mapping[str, NDArray]
    ) -> None:
        """Rebuild the predictor from :meth:`_fitted_state` (no hyperparameter fit)."""
        self.train_index_ = arrays["train_index"].astype(np.intp)
        self.y_mean_, self.y_scale_ = arrays["y_mean"], arrays["y_scale"]
        self.offsets_ = arrays["offsets"]
        self._train_x = x[self.train_index_]
        self.kernels_, self._alphas, self._inverse_factors = [], [], []
        for k, values in enumerate(meta["hyperparameters"]):
            kernel = self._kernel(x.shape[1])
            kernel.set_params(
                **{name: v if isinstance(v, float) else np.asarray(v) for name, v in values.items()}
            )
            self.kernels_.append(kernel)
            self._alphas.append(arrays[f"alpha{k}"])
            self._inverse_factors.append(arrays[f"inverse_factor{k}"])

    def _moments(self, x: NDArray) -> tuple[NDArray, NDArray]:
        """Predictive mean and variance of ``Δs`` (state units), per standardised query."""
        means, variances = [], []
        for kernel, alpha, inverse in zip(
            self.kernels_, self._alphas, self._inverse_factors, strict=True
        ):
            k_x = kernel(x, self._train_x)  # (n_queries, n_train); the white term is 0 here
            means.append(np.einsum("qn,nk->qk", k_x, alpha))
            v = np.einsum("qn,mn->qm", k_x, inverse)
            variance = kernel.diag(x) - np.einsum("qm,qm->q", v, v)
            variances.append(np.clip(variance, 0.0, None)[:, None])
        mean = np.hstack(means) if len(means) > 1 else means[0]
        var = np.hstack(variances) if len(variances) > 1 else variances[0]
        return self.y_mean_ + mean * self.y_scale_, var * self.y_scale_**2

    def _deltas(self, x: NDArray) -> NDArray:
        mean, var = self._moments(x)
        out: NDArray = mean[:, None, :] + np.sqrt(var)[:, None, :] * self.offsets_[None, :, :]
        return out

    def _sizes(self) -> tuple[int, int]:
        n = len(self.train_index_)
        p = self.state_dim_ + self.action_dim_
        per_gp = [
            n * n + alpha.size + len(kernel.theta)
            for kernel, alpha in zip(self.kernels_, self._alphas, strict=True)
        ]
        return n, n * p + sum(per_gp)

    def predict_gaussian(self, states: ArrayLike, actions: ArrayLike) -> tuple[NDArray, NDArray]:
        """The predictive mean and standard deviation of the next state, per query.

        Parameters
        ----------
        states : array-like of shape (n_queries, state_dim)
            The query states.
        actions : array-like of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        mean : ndarray of shape (n_queries, state_dim)
            ``s + m(s, a)``.
        std : ndarray of shape (n_queries, state_dim)
            ``√v(s, a)``, observation noise included.
        """
        s, a = self._queries(states, actions)
        mean, var = self._moments((np.hstack([s, a]) - self.x_mean_) / self.x_scale_)
        return s + mean, np.sqrt(var)
