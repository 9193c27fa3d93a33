"""Gaussian HMM over states: fitting (GMM-initialised) and a vectorised two-step forward pass.

CASML scores a candidate successor ``s'`` of a state ``s`` by the HMM
log-likelihood of the two-observation sequence ``⟨s, s'⟩``.  By the forward
algorithm,

    log p(s, s') = logsumexp_j [ t_j(s) + log b_j(s') ],
    t_j(s)       = logsumexp_i [ log π_i + log b_i(s) + log A_ij ],

so ``t(s)`` is computed once per query and every candidate costs one
emission evaluation: the whole candidate set is scored in one vectorised
pass (:class:`TwoStepForward`), equal to hmmlearn's ``score`` of each
sequence.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from hmmlearn.hmm import GaussianHMM
from numpy.typing import NDArray
from scipy.linalg import solve_triangular
from sklearn.mixture import GaussianMixture

from casml.errors import ConvergenceWarning

__all__ = [
    "RegularizedGaussianHMM",
    "TwoStepForward",
    "fit_gaussian_hmm",
    "logsumexp",
    "variance_scale",
]

COVARIANCE_TYPES = ("full", "diag", "spherical", "tied")


def logsumexp(a: NDArray, axis: int) -> NDArray:
    """Compute ``log Σ exp(a)`` along ``axis`` stably; rows of all ``-inf`` give ``-inf``.

    A lean replacement for :func:`scipy.special.logsumexp`, whose per-call
    overhead dominates the tiny arrays of a successor query.  One ``exp``
    per entry and one ``log`` per result: about three times faster than
    ``np.logaddexp.reduce`` (a ``log1p(exp)`` per pair) on the
    (n_candidates, n_states) emissions of a batch, though slower on one
    query's few candidates, where its extra numpy calls dominate.

    Parameters
    ----------
    a : ndarray
        Log-values, e.g. per-state log-probabilities.
    axis : int
        The axis to reduce.

    Returns
    -------
    ndarray
        ``a``'s shape without ``axis``.
    """
    peak = a.max(axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.exp(a - peak).sum(axis=axis, keepdims=True)) + peak
    return np.squeeze(out, axis=axis)


def variance_scale(states: NDArray) -> float:
    """The data's variance scale: mean per-axis variance of ``states`` (units²).

    Regularisation is a fraction of this, so it adapts to states in metres
    and steps in millimetres alike.  Falls back to the mean squared state
    (then 1) when the states do not vary, so the scale is always > 0.

    Parameters
    ----------
    states : ndarray of shape (n_observations, state_dim)
        Observed states, in any unit.

    Returns
    -------
    float
        The scale, in squared state units (m² for the Nao arm); > 0.
    """
    scale = float(np.var(states, axis=0).mean())
    if scale > 0:
        return scale
    scale = float(np.mean(states**2))
    return scale if scale > 0 else 1.0


class RegularizedGaussianHMM(GaussianHMM):
    """A :class:`~hmmlearn.hmm.GaussianHMM` with a covariance floor in every M-step.

    hmmlearn regularises Baum–Welch only through ``covars_prior`` (default
    0.01, added to *every* entry of a full covariance and then divided by the
    state's occupancy), a fixed floor far above the millimetre scale of
    robot-arm steps.  This subclass sets that prior to zero and instead adds
    ``covars_floor`` to the diagonal after each M-step, as
    :class:`sklearn.mixture.GaussianMixture` does with ``reg_covar``.  It
    also keeps spherical variances in hmmlearn's documented shape
    ``(n_states,)`` after an M-step (hmmlearn 0.3.3 leaves them tiled).

    Every parameter but ``covars_floor`` is hmmlearn's; only the defaults of
    ``covars_prior`` (0, the floor replaces it) and ``implementation``
    (``"scaling"``, 3x faster than ``"log"`` here) differ.

    Parameters
    ----------
    n_components : int, default=1
        Number of hidden states.
    covariance_type : {"full", "diag", "spherical", "tied"}, default="full"
        Form of each state's emission covariance.
    covars_floor : float, default=0.0
        Variance added to each covariance's diagonal after every M-step, in
        squared state units (m² for the Nao arm).
    min_covar : float, default=1e-3
        hmmlearn's floor on the diagonal of initial covariances.
    startprob_prior : float, default=1.0
        Dirichlet prior of the start probabilities.
    transmat_prior : float, default=1.0
        Dirichlet prior of each row of the transition matrix.
    means_prior, means_weight : float, default=0
        Mean and precision of the Normal prior of the means.
    covars_prior : float, default=0.0
        hmmlearn's covariance prior; 0 because ``covars_floor`` regularises instead.
    covars_weight : float, default=1
        Weight of the covariance prior.
    algorithm : {"viterbi", "map"}, default="viterbi"
        Decoder algorithm (unused by casml, which only scores).
    random_state : int, optional
        Seed of hmmlearn's initialisation.
    n_iter : int, default=10
        Maximum number of Baum–Welch iterations.
    tol : float, default=1e-2
        Stop when the log-likelihood gains less than this.
    verbose : bool, default=False
        Print per-iteration convergence reports to stderr.
    params, init_params : str, default="stmc"
        Parameters updated in training / initialised before it: any of
        ``s`` (start probabilities), ``t`` (transitions), ``m`` (means) and
        ``c`` (covariances).
    implementation : {"scaling", "log"}, default="scaling"
        How the forward-backward pass avoids underflow.
    """

    # hmmlearn (untyped) stores the covariances here, in the compact shape of
    # ``covariance_type``: (n_states,) spherical (hmmlearn's M-step tiles it to
    # (n_states, state_dim); _do_mstep undoes that), (n_states, state_dim) diag,
    # (state_dim, state_dim) tied, (n_states, state_dim, state_dim) full.
    _covars_: NDArray

    def __init__(
        self,
        n_components: int = 1,
        covariance_type: str = "full",
        covars_floor: float = 0.0,
        min_covar: float = 1e-3,
        startprob_prior: float = 1.0,
        transmat_prior: float = 1.0,
        means_prior: float = 0,
        means_weight: float = 0,
        covars_prior: float = 0.0,
        covars_weight: float = 1,
        algorithm: str = "viterbi",
        random_state: int | None = None,
        n_iter: int = 10,
        tol: float = 1e-2,
        verbose: bool = False,
        params: str = "stmc",
        init_params: str = "stmc",
        implementation: str = "scaling",
    ) -> None:
        super().__init__(
            n_components=n_components,
            covariance_type=covariance_type,
            min_covar=min_covar,
            startprob_prior=startprob_prior,
            transmat_prior=transmat_prior,
            means_prior=means_prior,
            means_weight=means_weight,
            covars_prior=covars_prior,
            covars_weight=covars_weight,
            algorithm=algorithm,
            random_state=random_state,
            n_iter=n_iter,
            tol=tol,
            verbose=verbose,
            params=params,
            init_params=init_params,
            implementation=implementation,
        )
        self.covars_floor = covars_floor

    def _do_mstep(self, stats: dict) -> None:
        super()._do_mstep(stats)
        if "c" in self.params and self.covariance_type == "spherical" and self._covars_.ndim == 2:
            # hmmlearn 0.3.3 leaves spherical variances tiled to (n_states, state_dim),
            # which its covars_ property then expands to a wrong shape; keep (n_states,)
            self._covars_ = self._covars_[:, 0].copy()
        if "c" in self.params and self.covars_floor > 0:
            if self.covariance_type in ("full", "tied"):
                d = self._covars_.shape[-1]
                self._covars_ = self._covars_ + self.covars_floor * np.eye(d)
            else:
                self._covars_ = self._covars_ + self.covars_floor


def _start_and_transitions(posteriors: NDArray, lengths: NDArray) -> tuple[NDArray, NDArray]:
    """Start probabilities and transition matrix from per-observation posteriors.

    ``startprob ∝ Σ_episodes γ(first state)``; ``A_ij ∝ Σ_t γ_i(x_t) γ_j(x_{t+1})``
    over consecutive observations of one episode.  A state never left gets a
    uniform row.
    """
    ends = np.cumsum(lengths)
    starts = ends - lengths
    startprob = posteriors[starts].sum(axis=0)
    startprob /= startprob.sum()
    follows = np.ones(len(posteriors), dtype=bool)
    follows[ends - 1] = False  # the last observation of an episode has no successor
    prev = posteriors[follows]
    nxt = posteriors[np.flatnonzero(follows) + 1]
    counts = prev.T @ nxt
    rows = counts.sum(axis=1, keepdims=True)
    k = posteriors.shape[1]
    transmat = np.where(rows > 0, counts / np.where(rows > 0, rows, 1.0), 1.0 / k)
    return startprob, transmat


def _is_valid(hmm: GaussianHMM) -> bool:
    try:
        covars = hmm.covars_
        np.linalg.cholesky(covars)
    except np.linalg.LinAlgError:
        return False
    arrays = (hmm.startprob_, hmm.transmat_, hmm.means_, covars)
    return all(np.isfinite(a).all() for a in arrays)


def fit_gaussian_hmm(
    states: NDArray,
    lengths: NDArray,
    *,
    n_states: int,
    covariance_type: str = "full",
    n_iter: int = 0,
    regularization: float = 1e-6,
    random_state: int = 0,
) -> GaussianHMM:
    """Fit a :class:`hmmlearn.hmm.GaussianHMM`, initialised from a Gaussian mixture.

    A :class:`sklearn.mixture.GaussianMixture` is fitted to all observed
    states; its posteriors give the start probabilities (episodes' first
    states) and the transition matrix (consecutive states), its means and
    covariances the emissions.  ``n_iter`` Baum–Welch iterations refine it.

    Never raises for degenerate data: with fewer distinct states than
    ``n_states`` the number of states is reduced, and a Baum–Welch run that
    fails or ends with an invalid covariance is replaced by the mixture
    initialisation; both emit a :class:`casml.ConvergenceWarning`.

    Parameters
    ----------
    states : ndarray of shape (n_observations, state_dim)
        Every observed state, episodes concatenated.
    lengths : ndarray of int, shape (n_episodes,)
        Number of observations in each episode; sums to ``n_observations``.
    n_states : int
        Hidden states requested.
    covariance_type : {"full", "diag", "spherical", "tied"}, default="full"
        Form of each hidden state's emission covariance.
    n_iter : int, default=0
        Baum–Welch iterations after initialisation (0: the mixture alone).
    regularization : float, default=1e-6
        Variance added to every covariance's diagonal, in the mixture and in
        every Baum–Welch M-step, as a fraction of :func:`variance_scale` of
        the states.
    random_state : int, default=0
        Seed of the mixture's k-means initialisation.

    Returns
    -------
    RegularizedGaussianHMM
        A :class:`hmmlearn.hmm.GaussianHMM`.
    """
    reg = regularization * variance_scale(states)
    n_distinct = len(np.unique(states, axis=0))
    k = min(n_states, n_distinct)
    if k < n_states:
        warnings.warn(
            f"only {n_distinct} distinct states observed: fitting {k} HMM states "
            f"instead of n_states={n_states}",
            ConvergenceWarning,
            stacklevel=3,
        )
    # Centred, so that states far from the origin (1e4 m with millimetre steps)
    # do not lose their variance to cancellation in the mixture's covariances.
    centre = states.mean(axis=0)
    centred = states - centre
    gmm = _fit_mixture(centred, k, covariance_type, reg, random_state)
    k = gmm.n_components
    startprob, transmat = _start_and_transitions(gmm.predict_proba(centred), lengths)

    def initialised(iterations: int) -> GaussianHMM:
        hmm = RegularizedGaussianHMM(
            n_components=k,
            covariance_type=covariance_type,
            covars_floor=reg,
            min_covar=reg,
            n_iter=max(iterations, 1),
            init_params="",
            params="stmc",
            random_state=random_state,
        )
        hmm.n_features = states.shape[1]
        hmm.startprob_ = startprob
        hmm.transmat_ = transmat
        hmm.means_ = gmm.means_ + centre
        hmm.covars_ = gmm.covariances_
        return hmm

    hmm = initialised(n_iter)
    if n_iter > 0:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                hmm.fit(states, lengths)
            if not _is_valid(hmm):
                raise ValueError("Baum-Welch produced a non-finite or singular parameter")
        except ValueError as exc:
            warnings.warn(
                f"Baum-Welch refinement failed ({exc}); using the Gaussian-mixture "
                "initialisation of the HMM instead",
                ConvergenceWarning,
                stacklevel=3,
            )
            hmm = initialised(0)
    return hmm


def _fit_mixture(
    states: NDArray, k: int, covariance_type: str, reg: float, random_state: int
) -> GaussianMixture:
    """Fit the initialising mixture; never raise for valid, finite data.

    sklearn raises when a covariance is not positive definite despite
    ``reg_covar``; the fit is then retried with 1,000 and 10⁶ times the
    regularisation, and finally with a single component, each with a
    :class:`casml.ConvergenceWarning`.
    """
    attempts = [(k, reg), (k, 1e3 * reg), (k, 1e6 * reg), (1, 1e6 * reg)]
    for (n_components, reg_covar), (n_next, reg_next) in itertools.pairwise(attempts):
        try:
            return _mixture(states, n_components, covariance_type, reg_covar, random_state)
        except ValueError as exc:
            warnings.warn(
                f"the Gaussian-mixture initialisation of the HMM failed ({exc}); retrying "
                f"with {n_next} state(s) and covariance regularisation {reg_next:.3g}",
                ConvergenceWarning,
                stacklevel=4,
            )
    n_last, reg_last = attempts[-1]
    return _mixture(states, n_last, covariance_type, reg_last, random_state)


def _mixture(
    states: NDArray, n_components: int, covariance_type: str, reg_covar: float, random_state: int
) -> GaussianMixture:
    gmm = GaussianMixture(
        n_components=n_components,
        covariance_type=covariance_type,
        reg_covar=reg_covar,
        random_state=random_state,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sklearn's own convergence chatter
        return gmm.fit(states)


@dataclass(frozen=True)
class TwoStepForward:
    """Precomputed quantities of a fitted HMM for scoring two-step sequences.

    Attributes
    ----------
    log_startprob : ndarray of shape (n_states,)
        ``log π``; ``-inf`` for a state that never starts an episode.
    log_transmat : ndarray of shape (n_states, n_states)
        ``log A``; ``-inf`` for a transition never observed.
    precision_chol : ndarray of shape (state_dim, n_states * state_dim)
        Column block j is ``P_j / sqrt(2)`` with ``Σ_j^{-1} = P_j P_j^T``.
    mean_proj : ndarray of shape (n_states * state_dim,)
        ``μ_j P_j / sqrt(2)`` for every j, concatenated.
    block_sum : ndarray of shape (n_states * state_dim, n_states)
        Sums the squared entries of each block: ``y² @ block_sum`` gives
        ``½ (x - μ_j)^T Σ_j^{-1} (x - μ_j)``.
    log_norm : ndarray of shape (n_states,)
        ``log det P_j - d/2 log 2π``.
    """

    log_startprob: NDArray
    log_transmat: NDArray
    precision_chol: NDArray
    mean_proj: NDArray
    block_sum: NDArray
    log_norm: NDArray
    # with two hidden states: (log π, log A) as Python floats, for one query's first step
    _two_states: tuple[tuple[float, ...], tuple[tuple[float, ...], ...]] | None = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        two = None
        if len(self.log_startprob) == 2:
            two = (
                tuple(self.log_startprob.tolist()),
                tuple(map(tuple, self.log_transmat.tolist())),
            )
        object.__setattr__(self, "_two_states", two)

    @classmethod
    def from_hmm(cls, hmm: GaussianHMM) -> TwoStepForward:
        """Extract the scoring quantities of ``hmm`` (any covariance type)."""
        covars = np.asarray(hmm.covars_)  # hmmlearn returns (n_states, d, d) for every type
        k, d, _ = covars.shape
        blocks = np.empty((k, d, d))
        log_det = np.empty(k)
        for j in range(k):  # n_states is small: one Cholesky per hidden state
            chol = np.linalg.cholesky(covars[j])
            blocks[j] = solve_triangular(chol, np.eye(d), lower=True).T
            log_det[j] = -np.log(np.diag(chol)).sum()
        blocks *= np.sqrt(0.5)  # fold the ½ of the quadratic form into the projection
        precision_chol = blocks.transpose(1, 0, 2).reshape(d, k * d)
        mean_proj = np.einsum("kd,kde->ke", hmm.means_, blocks).ravel()
        with np.errstate(divide="ignore"):
            log_startprob = np.log(hmm.startprob_)
            log_transmat = np.log(hmm.transmat_)
        return cls(
            log_startprob=log_startprob,
            log_transmat=log_transmat,
            precision_chol=np.ascontiguousarray(precision_chol),
            mean_proj=mean_proj,
            block_sum=np.repeat(np.eye(k), d, axis=0),
            log_norm=log_det - 0.5 * d * np.log(2 * np.pi),
        )

    def log_emission(self, x: NDArray) -> NDArray:
        """Emission log-densities ``log b_j(x)`` of every observation under every state.

        Parameters
        ----------
        x : ndarray of shape (n_observations, state_dim)
            Observations, in the units the HMM was fitted in.

        Returns
        -------
        ndarray of shape (n_observations, n_states)
            ``log b_j(x_i)`` in row i, column j.
        """
        y = x @ self.precision_chol - self.mean_proj
        y *= y
        return self.log_norm - y @ self.block_sum

    def first_step(self, states: NDArray) -> NDArray:
        """Compute the first forward step ``t_j(s)`` of each query state.

        ``t_j(s) = logsumexp_i [log π_i + log b_i(s) + log A_ij]`` is shared
        by every candidate successor of ``s``, so it is computed once per query.

        Parameters
        ----------
        states : ndarray of shape (n_queries, state_dim)
            The query states ``s``.

        Returns
        -------
        ndarray of shape (n_queries, n_states)
            ``t_j(s_q)`` in row q, column j.
        """
        alpha = self.log_startprob + self.log_emission(states)
        return logsumexp(alpha[:, :, None] + self.log_transmat, axis=1)

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """Log-likelihood of ⟨states[query_index[c]], candidates[c]⟩ for every candidate c.

        Parameters
        ----------
        states : ndarray of shape (n_queries, state_dim)
            The query states.
        candidates : ndarray of shape (n_candidates, state_dim)
            The candidate successors, of all queries.
        query_index : ndarray of intp, shape (n_candidates,), optional
            The query of each candidate; None when there is one query.

        Returns
        -------
        ndarray of shape (n_candidates,)
            ``log p(s, s')`` of each candidate ``s'`` with its query ``s``.
        """
        if query_index is None:
            # One query's few candidates: log_emission of the query state and the
            # candidates as one (1 + n_candidates)-row array, then the forward step.
            # Every operation is the one of the batch form's first version, in the
            # same order (ndarray.dot is matmul's BLAS call with less overhead; the
            # log-sum-exps reduce in order, as np.logaddexp.reduce does), so the bits
            # are those of the single-query scores before this fast path.
            y = np.concatenate([states[:1], candidates]).dot(self.precision_chol)
            y -= self.mean_proj
            y *= y
            emission = y.dot(self.block_sum)
            np.subtract(self.log_norm, emission, out=emission)
            query = emission[0]
            emission = emission[1:]
            if self._two_states is not None:  # the first step in Python floats
                (start0, start1), ((a00, a01), (a10, a11)) = self._two_states
                alpha0, alpha1 = query.tolist()
                alpha0 += start0
                alpha1 += start1
                emission += (
                    _logaddexp(a00 + alpha0, a10 + alpha1),
                    _logaddexp(a01 + alpha0, a11 + alpha1),
                )
                return np.logaddexp(emission[:, 0], emission[:, 1])
            alpha = self.log_startprob + query
            emission += np.logaddexp.reduce(self.log_transmat + alpha[:, None], axis=0)
            return np.logaddexp.reduce(emission, axis=1)
        first = self.first_step(states)
        out = np.empty(len(candidates))
        # Blocks of candidates bound the (block, n_states * state_dim) temporaries
        # of a large batch to a few MB instead of hundreds.
        for start in range(0, len(candidates), _SCORING_BLOCK):
            block = slice(start, start + _SCORING_BLOCK)
            emission = self.log_emission(candidates[block])
            emission += first[query_index[block]]
            out[block] = logsumexp(emission, axis=1)
        return out


def _logaddexp(x: float, y: float) -> float:
    """numpy's ``logaddexp`` of two Python floats: the same operations, the same bits.

    numpy computes ``max + log1p(exp(-|x - y|))`` element by element with the C
    library's ``exp`` and ``log1p``, which :mod:`math` calls too (checked bit for
    bit on a million pairs, ``tests/test_hmm_scoring.py``).
    """
    if x == y:  # equal infinities too
        return x + _LOGE2
    diff = x - y
    if diff > 0:
        return x + math.log1p(math.exp(-diff))
    if diff <= 0:
        return y + math.log1p(math.exp(diff))
    return diff  # NaN


_LOGE2 = 0.693147180559945309417232121458176568  # numpy's NPY_LOGE2

_SCORING_BLOCK = 16384
"""Candidates scored per block by :meth:`TwoStepForward.log_likelihood` in a batch."""
