"""``mlp_ensemble``: a bootstrapped ensemble of neural networks (the PETS model class).

Chua et al. (2018) model the dynamics with an ensemble of networks, each
trained on its own bootstrap of the data, and let the members' disagreement
stand for the model's uncertainty.  This is that model class with
scikit-learn's :class:`~sklearn.neural_network.MLPRegressor` and no
deep-learning dependency:

* ``n_members`` networks regress ``Δs`` (standardised per dimension) on
  ``(s, a)`` (standardised by the training data); member ``m`` is trained
  on ``n`` experiences drawn with replacement (``bootstrap: true``; else on
  all of them, so only the initial weights differ), with Adam for at most
  ``max_iter`` epochs or until the loss stops improving (scikit-learn's
  ``tol`` and ``n_iter_no_change``; stopping at ``max_iter`` is not
  reported), L2 penalty ``alpha``;
* a query's successors are the members' predictions ``s + f_m(s, a)``, one
  equally likely candidate each, so the distribution's spread is the
  ensemble's disagreement only (epistemic; it shrinks with data);
* with ``residual_samples: r > 0`` each member contributes ``r`` candidates
  ``s + f_m(s, a) + σ_m ⊙ z_j`` instead, ``σ_m²`` the per-dimension
  variance of member ``m``'s residuals on the experiences its bootstrap
  left out (on all of them when it left out fewer than 2), ``z_j`` fixed
  moment-matched standard-normal offsets drawn once from ``random_state``:
  a homoscedastic Gaussian observation noise per member (the aleatoric
  part that PETS's probabilistic networks predict).

The forward pass is computed with :func:`numpy.einsum` from the fitted
``coefs_`` and ``intercepts_``, so ``successors_batch(S, A)[q]`` equals
``successors(S[q], A[q])`` bit for bit.

Use it in a run config::

    model: {name: mlp_ensemble, n_members: 5, hidden_layer_sizes: [64, 64]}
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from sklearn.exceptions import ConvergenceWarning as SklearnConvergenceWarning
from sklearn.neural_network import MLPRegressor

from casml.plugins.models.baseline import DeltaModel, gaussian_offsets

__all__ = ["MLPEnsemble", "MLPEnsembleParams"]


class MLPEnsembleParams(BaseModel):
    """Parameters of the bootstrapped MLP ensemble."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    n_members: int = Field(
        5, ge=1, le=100, description="Networks in the ensemble, one candidate each (1 to 100)."
    )
    hidden_layer_sizes: tuple[Annotated[int, Field(ge=1, le=4096)], ...] = Field(
        (64, 64),
        min_length=1,
        max_length=8,
        description="Units of each hidden layer (1 to 8 layers of 1 to 4,096 units).",
    )
    activation: Literal["relu", "tanh"] = Field(
        "relu", description="Hidden units' activation: 'relu' or 'tanh'."
    )
    alpha: float = Field(1e-4, ge=0, description="L2 penalty of the weights (>= 0).")
    learning_rate_init: float = Field(
        1e-3, gt=0, le=1, description="Adam's initial step size (0 to 1]."
    )
    max_iter: int = Field(
        300, ge=1, le=100_000, description="Training epochs at most, per member (1 to 100,000)."
    )
    bootstrap: bool = Field(
        True,
        description="Train each member on a bootstrap resample (else on all the data, so "
        "only the initial weights differ).",
    )
    residual_samples: int = Field(
        0,
        ge=0,
        le=10_000,
        description="Candidates per member drawn from its Gaussian residual noise "
        "(0 to 10,000); 0: one candidate per member, its prediction.",
    )


class MLPEnsemble(DeltaModel):
    """Ensemble-of-networks dynamics: ``s' ∈ {s + f_m(s, a)}``, equally likely.

    Parameters
    ----------
    n_members : int, default=5
        Networks in the ensemble.
    hidden_layer_sizes : tuple of int, default=(64, 64)
        Units of each hidden layer.
    activation : {"relu", "tanh"}, default="relu"
        Hidden units' activation.
    alpha : float, default=1e-4
        L2 penalty.
    learning_rate_init : float, default=1e-3
        Adam's initial step size.
    max_iter : int, default=300
        Training epochs at most.
    bootstrap : bool, default=True
        Train each member on a bootstrap resample.
    residual_samples : int, default=0
        Candidates per member from its residual noise; 0: its prediction alone.
    random_state : int or None, default=0
        Seed of the bootstraps, the initial weights and the offsets; None:
        fresh entropy at each fit.

    Attributes
    ----------
    members_ : list of sklearn.neural_network.MLPRegressor
        The fitted networks; only after a fit in this process (a loaded
        model predicts from ``layers_``).
    layers_ : list of list of (ndarray, ndarray)
        Per member, each layer's weights (n_in, n_out) and biases (n_out,):
        what the model predicts from.
    residual_std_ : ndarray of shape (n_members, state_dim)
        Each member's residual standard deviation ``σ_m``, state units.
    y_mean_, y_scale_ : ndarray of shape (state_dim,)
        The targets' standardisation.
    offsets_ : ndarray of shape (max(residual_samples, 1), state_dim)
        The fixed offsets ``z_j`` (zero without residual samples).
    x_mean_, x_scale_ : ndarray of shape (state_dim + action_dim,)
        The inputs' standardisation.
    initial_states_ : ndarray of shape (n_episodes, state_dim)
        Every episode's first state.
    n_observations_ : int
        Experiences learned.
    n_cases_ : int
        0: the networks keep no experience.
    n_parameters_ : int
        Weights and biases of every member, plus the residual deviations.
    state_dim_, action_dim_ : int
        Dimensions, fixed by the first experience.

    See Also
    --------
    casml.plugins.models.gp.GaussianProcess : A Bayesian regression with a predictive variance.

    Examples
    --------
    >>> from casml.plugins.models.mlp_ensemble import MLPEnsemble
    >>> from casml.testing.data import toy_trajectories
    >>> episodes = toy_trajectories()
    >>> model = MLPEnsemble(n_members=3, hidden_layer_sizes=(16,), max_iter=50).fit(episodes)
    >>> model.successors(episodes[0].states[3], episodes[0].actions[3]).states.shape
    (3, 3)
    """

    name = "mlp_ensemble"
    Params = MLPEnsembleParams

    def __init__(
        self,
        *,
        n_members: int = 5,
        hidden_layer_sizes: tuple[int, ...] = (64, 64),
        activation: str = "relu",
        alpha: float = 1e-4,
        learning_rate_init: float = 1e-3,
        max_iter: int = 300,
        bootstrap: bool = True,
        residual_samples: int = 0,
        random_state: int | None = 0,
    ) -> None:
        self.n_members = n_members
        self.hidden_layer_sizes = hidden_layer_sizes
        self.activation = activation
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.bootstrap = bootstrap
        self.residual_samples = residual_samples
        self.random_state = random_state

    def _refit(self, x: NDArray, y: NDArray) -> None:
        params = self.params_
        rng = self._rng(1)
        self.y_mean_ = y.mean(axis=0)
        std = y.std(axis=0)
        self.y_scale_ = np.where(std > 0, std, 1.0)
        targets = (y - self.y_mean_) / self.y_scale_
        n = len(x)
        members, residual = [], []
        for _ in range(params.n_members):
            sample = rng.integers(n, size=n) if params.bootstrap else np.arange(n)
            net = MLPRegressor(
                hidden_layer_sizes=params.hidden_layer_sizes,
                activation=params.activation,
                alpha=params.alpha,
                learning_rate_init=params.learning_rate_init,
                max_iter=params.max_iter,
                random_state=int(rng.integers(2**31)),
            )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", SklearnConvergenceWarning)
                net.fit(x[sample], targets[sample])
            members.append(net)
            left_out = np.setdiff1d(np.arange(n), sample)
            rows = left_out if len(left_out) >= 2 else np.arange(n)
            layers = list(zip(net.coefs_, net.intercepts_, strict=True))
            error = self._forward(layers, x[rows]) - targets[rows]
            residual.append(np.sqrt((error * error).mean(axis=0)) * self.y_scale_)
        self.members_ = members
        self.layers_ = [
            [(w, b) for w, b in zip(net.coefs_, net.intercepts_, strict=True)] for net in members
        ]
        self.residual_std_ = np.array(residual)
        r = params.residual_samples
        self.offsets_ = (
            gaussian_offsets(r, self.state_dim_, self._rng(0))
            if r
            else np.zeros((1, self.state_dim_))
        )

    def _forward(self, layers: list[tuple[NDArray, NDArray]], x: NDArray) -> NDArray:
        """A member's standardised prediction, row by row independent (no BLAS product)."""
        h = x
        last = len(layers) - 1
        relu = self.params_.activation == "relu"
        for i, (w, b) in enumerate(layers):
            h = np.einsum("qi,ij->qj", h, w) + b
            if i < last:
                h = np.maximum(h, 0.0) if relu else np.tanh(h)
        return h.reshape(len(x), -1)

    def _member_means(self, x: NDArray) -> NDArray:
        """Each member's ``Δs`` in state units, shape (n_queries, n_members, state_dim)."""
        out = np.stack([self._forward(layers, x) for layers in self.layers_], axis=1)
        return self.y_mean_ + out * self.y_scale_

    def _fitted_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted members as data: every layer's weights and biases, the residuals."""
        arrays: dict[str, NDArray] = {
            "y_mean": self.y_mean_,
            "y_scale": self.y_scale_,
            "residual_std": self.residual_std_,
            "offsets": self.offsets_,
        }
        for m, layers in enumerate(self.layers_):
            for i, (w, b) in enumerate(layers):
                arrays[f"member{m}.weights{i}"] = w
                arrays[f"member{m}.biases{i}"] = b
        return {"n_layers": [len(layers) for layers in self.layers_]}, arrays

    def _restore_fitted(
        self, x: NDArray, meta: Mapping[str, Any], arrays: Mapping[str, NDArray]
    ) -> None:
        """Rebuild the members from :meth:`_fitted_state` (no training)."""
        self.y_mean_, self.y_scale_ = arrays["y_mean"], arrays["y_scale"]
        self.residual_std_, self.offsets_ = arrays["residual_std"], arrays["offsets"]
        self.layers_ = [
            [(arrays[f"member{m}.weights{i}"], arrays[f"member{m}.biases{i}"]) for i in range(n)]
            for m, n in enumerate(meta["n_layers"])
        ]

    def _deltas(self, x: NDArray) -> NDArray:
        means = self._member_means(x)
        if not self.params_.residual_samples:
            return means
        noise = self.residual_std_[:, None, :] * self.offsets_[None, :, :]  # (m, r, d)
        out: NDArray = (means[:, :, None, :] + noise[None]).reshape(len(x), -1, self.state_dim_)
        return out

    def _sizes(self) -> tuple[int, int]:
        weights = sum(w.size + b.size for layers in self.layers_ for w, b in layers)
        return 0, int(weights + self.residual_std_.size)

    def predict_members(self, states: ArrayLike, actions: ArrayLike) -> NDArray:
        """Every member's predicted next state, per query.

        Parameters
        ----------
        states : array-like of shape (n_queries, state_dim)
            The query states.
        actions : array-like of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        ndarray of shape (n_queries, n_members, state_dim)
            ``s + f_m(s, a)``.
        """
        s, a = self._queries(states, actions)
        x = (np.hstack([s, a]) - self.x_mean_) / self.x_scale_
        out: NDArray = s[:, None, :] + self._member_means(x)
        return out
