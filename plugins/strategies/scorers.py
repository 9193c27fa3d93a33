"""Alternative scoring strategies: ``uniform``, ``delta_kde`` and ``hmm_joint``.

The paper scores a candidate successor ``s'`` of ``s`` by the likelihood of
``⟨s, s'⟩`` under a Gaussian HMM over states (``hmm``,
:mod:`casml.plugins.strategies.hmm_scoring`).  The strategies here answer whether that
helps (docs/comparison.md, "Scorers compared"):

* ``uniform`` gives every candidate of a query the same score: the control.
  CASML's prediction is then the retrieved and reused cases alone.
* ``delta_kde`` weighs a candidate by how many other candidates of the same
  query predict about the same state change ``Δs = s' − s``: a Gaussian
  kernel density over the query's own candidate set.
* ``hmm_joint`` fits a Gaussian HMM to the pairs ``(s_t, s_{t+1} − s_t)``
  and scores a candidate by the density of ``(s, s' − s)``: unlike ``hmm``,
  whose emissions model where the states are, it models which change is
  made where.

Every ``log_likelihood`` takes a whole batch of queries at once and agrees
with single queries; scores are real log-densities (in the units of the
data), though the learner's softmax only uses their differences per query.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal, Self

import numpy as np
from hmmlearn.hmm import GaussianHMM
from numpy.typing import NDArray
from pydantic import Field

from casml.errors import NotFittedError
from casml.learner import strategies
from casml.learner.hmm import TwoStepForward, fit_gaussian_hmm, logsumexp
from casml.learner.strategies import Strategy
from casml.plugins.strategies.hmm_scoring import HMMScorer

__all__ = ["DeltaKDEScorer", "JointHMMScorer", "UniformScorer"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def _as_inputs(
    states: NDArray, candidates: NDArray, query_index: NDArray | None
) -> tuple[NDArray, NDArray, NDArray]:
    """Float arrays ``states`` (n_queries, d), ``candidates`` (n, d) and ``query_index`` (n,)."""
    states = np.asarray(states, dtype=np.float64)
    candidates = np.asarray(candidates, dtype=np.float64)
    if states.ndim != 2 or candidates.ndim != 2 or states.shape[1] != candidates.shape[1]:
        raise ValueError(
            "states must have shape (n_queries, state_dim) and candidates (n_candidates, "
            f"state_dim), got {states.shape} and {candidates.shape}"
        )
    if query_index is None:
        if len(candidates) and len(states) == 0:
            raise ValueError("candidates without a query state")
        qi = np.zeros(len(candidates), dtype=np.intp)
    else:
        qi = np.asarray(query_index, dtype=np.intp)
        if qi.shape != (len(candidates),):
            raise ValueError(f"query_index must have shape ({len(candidates)},), got {qi.shape}")
        if len(qi) and (qi.min() < 0 or qi.max() >= len(states)):
            raise ValueError(f"query_index must lie in [0, {len(states)}), got a value outside")
    return states, candidates, qi


def _transitions(states: NDArray, lengths: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Every within-episode pair ``(s_t, Δs_t = s_{t+1} − s_t)`` and the episodes' pair counts.

    Returns
    -------
    before : ndarray of shape (n_transitions, state_dim)
        ``s_t``.
    deltas : ndarray of shape (n_transitions, state_dim)
        ``s_{t+1} − s_t``, never across two episodes.
    pair_lengths : ndarray of int, shape (n_episodes,)
        Transitions per episode, ``lengths − 1`` (an episode of one state has none).
    """
    states = np.asarray(states, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.intp)
    ends = np.cumsum(lengths)
    follows = np.ones(len(states), dtype=bool)
    follows[ends[lengths > 0] - 1] = False  # an episode's last state has no successor
    rows = np.flatnonzero(follows)
    return states[rows], states[rows + 1] - states[rows], np.maximum(lengths - 1, 0)


class UniformScorer(Strategy):
    """Score every candidate of a query alike: the control that ignores scoring.

    ``log_likelihood`` is 0 for every candidate, so the learner's softmax
    gives each of a query's ``n_candidates`` candidates probability
    ``1 / n_candidates``.  A CASML model with this scorer predicts by
    retrieval and reuse alone: comparing it with ``hmm`` measures what the
    paper's HMM adds.  It fits nothing (``stateless``): a saved model holds
    no state for it.

    Parameters
    ----------
    params : UniformScorer.Params, optional
        The (empty) parameter model, positional only.
    **kwargs
        None are accepted: ``UniformScorer.Params`` has no fields, and any
        keyword raises ``casml.ConfigError`` naming ``scoring.<keyword>``.

    See Also
    --------
    casml.plugins.strategies.hmm_scoring.HMMScorer : The paper's scorer.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.plugins.strategies.scorers import UniformScorer
    >>> scorer = UniformScorer().fit(np.zeros((3, 2)), np.array([3]), np.random.default_rng(0))
    >>> scorer.log_likelihood(np.zeros((1, 2)), np.ones((3, 2))).tolist()
    [0.0, 0.0, 0.0]
    """

    kind = "scoring"
    name = "uniform"
    stateless: ClassVar[bool] = True

    class Params(strategies.Params):
        pass

    params: Params  # the model above, so that type checkers know its fields

    def fit(self, states: NDArray, lengths: NDArray, rng: np.random.Generator) -> Self:
        """Fit nothing: uniform scores need no data.

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            Every observed state (unused).
        lengths : ndarray of int, shape (n_episodes,)
            Observations per episode (unused).
        rng : numpy.random.Generator
            Unused; no draw is taken from it.

        Returns
        -------
        UniformScorer
            ``self``.
        """
        return self

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """Zero for every candidate.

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
            Zeros.
        """
        _, candidates, _ = _as_inputs(states, candidates, query_index)
        return np.zeros(len(candidates))


class DeltaKDEScorer(Strategy):
    """Score a candidate by a Gaussian kernel density over its query's candidates' ``Δs``.

    For a query ``s`` with candidates ``s'_1 … s'_m`` and state changes
    ``Δ_i = s'_i − s``, the score of candidate i is the kernel density
    estimate of the candidate set's ``Δs`` at ``Δ_i``, with a product
    Gaussian kernel of per-dimension bandwidths ``h``::

        log p̂(Δ_i) = log( (1/m) Σ_j Π_k φ((Δ_ik − Δ_jk) / h_k) / h_k ),

    the sum including ``j = i`` (so a candidate alone in its set still
    scores ``log Π_k 1 / (√(2π) h_k)``, never ``-inf``).  A change that many
    of the retrieved cases agree on gets a higher probability than an
    outlier, e.g. a case recorded while the arm hit a joint limit.  Two
    candidates always score alike (the kernel is symmetric): the weights
    differ from ``uniform`` only from three candidates on.  Because
    the query state cancels in ``Δ_i − Δ_j``, this is also the density of
    the candidate states themselves; the difference from the paper's HMM is
    that the evidence comes from the query's own neighbourhood, not from a
    global model of where states lie.

    The bandwidth is fitted once, in :meth:`fit`, by Scott's rule on the
    observed state changes (every within-episode ``s_{t+1} − s_t``, ``n`` of
    them, ``d = state_dim``): ``h_k = bandwidth_factor · max(σ_k ·
    n^(-1/(d+4)), floor)``, with ``σ_k`` the standard deviation of the
    changes along axis k.  A candidate set is far smaller than ``n``, but the
    rule on all changes gives a scale that adapts to the data's units
    (millimetre steps of an arm, rad/s of a pendulum) and that the factor
    tunes.  The floor, ``1e-3`` times the mean of the per-axis
    ``σ_k · n^(-1/(d+4))``, keeps an axis that never changes from getting a
    zero bandwidth; when no axis changes (or there are fewer than two
    changes), the scale is the root mean square of the changes, then 1.

    Parameters
    ----------
    params : DeltaKDEScorer.Params, optional
        The parameters as a ready model, positional only; otherwise pass
        them by keyword (not both: ``TypeError``).
    **kwargs
        The fields of ``DeltaKDEScorer.Params``, validated at construction;
        an invalid value raises ``casml.ConfigError`` naming ``scoring.<field>``.

        bandwidth_factor : float, default=1.0
            Multiplies Scott's-rule bandwidth; > 0 (smaller: sharper
            weights, larger: closer to ``uniform``).

    Attributes
    ----------
    bandwidth_ : ndarray of shape (state_dim,)
        The kernel's standard deviation per state axis, in state units.
    n_transitions_ : int
        The number of observed state changes the bandwidth was fitted on.

    See Also
    --------
    UniformScorer : The same candidates, equally weighted.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.plugins.strategies.scorers import DeltaKDEScorer
    >>> scorer = DeltaKDEScorer()
    >>> scorer.set_state({"fitted": True, "n_transitions": 1}, {"bandwidth": np.array([1.0])})
    >>> ll = scorer.log_likelihood(np.zeros((1, 1)), np.array([[0.0], [0.0], [3.0]]))
    >>> bool(ll[0] == ll[1] > ll[2])
    True
    """

    kind = "scoring"
    name = "delta_kde"

    class Params(strategies.Params):
        bandwidth_factor: float = Field(
            1.0,
            gt=0,
            allow_inf_nan=False,
            description="Factor on Scott's-rule kernel bandwidth of the observed state changes "
            "(unitless, > 0; smaller is sharper, larger is closer to uniform).",
        )

    params: Params  # the model above, so that type checkers know its fields

    _FLOOR: ClassVar[float] = 1e-3
    """The bandwidth floor as a fraction of the mean per-axis raw bandwidth."""

    _PAIRS_PER_BLOCK: ClassVar[int] = 1 << 18
    """(candidate, candidate) pairs evaluated at once: bounds a batch's temporaries to a few MB."""

    def fit(self, states: NDArray, lengths: NDArray, rng: np.random.Generator) -> Self:
        """Fit the kernel bandwidth to the observed state changes (Scott's rule).

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            Every observed state, episodes concatenated.
        lengths : ndarray of int, shape (n_episodes,)
            Observations per episode: changes are taken within episodes only.
        rng : numpy.random.Generator
            Unused: the fit is deterministic.

        Returns
        -------
        DeltaKDEScorer
            ``self``, fitted.
        """
        _, deltas, _ = _transitions(states, lengths)
        n, d = deltas.shape
        raw = np.zeros(d)
        if n >= 2:
            raw = deltas.std(axis=0) * float(n) ** (-1.0 / (d + 4))
        scale = float(raw.mean())
        if not scale > 0:
            scale = float(np.sqrt(np.mean(deltas**2))) if n else 0.0
            scale = scale if scale > 0 else 1.0
        self.bandwidth_ = self.params.bandwidth_factor * np.maximum(raw, self._FLOOR * scale)
        self.n_transitions_ = int(n)
        return self

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """Kernel density of each candidate's ``Δs`` among its query's candidates.

        Vectorised over all (candidate, candidate of the same query) pairs,
        in blocks of at most ``2**18`` pairs (plus one candidate's row); a
        single query (``query_index`` None) takes its pairs as one matrix.
        Each candidate's sum runs over its query's candidates in their
        order, so a batch gives the bits of its queries scored one by one.

        Parameters
        ----------
        states : ndarray of shape (n_queries, state_dim)
            The query states.
        candidates : ndarray of shape (n_candidates, state_dim)
            The candidate successors of all queries.
        query_index : ndarray of intp, shape (n_candidates,), optional
            The query of each candidate, in any order; None means every
            candidate belongs to query 0.

        Returns
        -------
        ndarray of shape (n_candidates,)
            ``log p̂(Δ_i)``, a log-density in 1 / state units^state_dim.

        Raises
        ------
        casml.NotFittedError
            Before :meth:`fit`.
        ValueError
            For inputs of inconsistent shapes or a ``state_dim`` other than
            the fitted one.
        """
        if "bandwidth_" not in self.__dict__:
            raise NotFittedError("this DeltaKDEScorer is not fitted yet; call fit first")
        states, candidates, qi = _as_inputs(states, candidates, query_index)
        h = self.bandwidth_
        if candidates.shape[1] != len(h):
            raise ValueError(
                f"candidates have {candidates.shape[1]} dimensions, the bandwidth was fitted "
                f"for {len(h)}"
            )
        n = len(candidates)
        out = np.empty(n)
        if n == 0:
            return out
        constant = -np.log(h).sum() - 0.5 * len(h) * _LOG_2PI
        if query_index is None and n * n <= self._PAIRS_PER_BLOCK:
            # One query: its (n, n) pairs as a matrix, with the batch form's operations
            # in the batch form's order (so the same bits), in fewer numpy calls.
            scaled = (candidates - states[0]) / h
            square = np.zeros((n, n))
            for k in range(scaled.shape[1]):
                diff = scaled[:, None, k] - scaled[None, :, k]
                square += diff * diff
            rows = np.repeat(np.arange(n), n)
            kernel_sum = np.bincount(rows, weights=np.exp(-0.5 * square).ravel(), minlength=n)
            return np.log(kernel_sum / n) + constant
        # group the candidates by query (stable: each group keeps its order)
        order = np.argsort(qi, kind="stable")
        scaled = (candidates[order] - states[qi[order]]) / h  # Δs in bandwidths
        counts = np.bincount(qi, minlength=len(states))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        group = qi[order]
        size = counts[group]  # per sorted candidate: its query's number of candidates
        first = starts[group]  # and the row of that query's first candidate
        pair_ends = np.cumsum(size)
        begin = 0
        while begin < n:
            # the candidates [begin, end) whose pairs fit in one block (at least one)
            limit = (pair_ends[begin - 1] if begin else 0) + self._PAIRS_PER_BLOCK
            end = max(int(np.searchsorted(pair_ends, limit, side="right")), begin + 1)
            rows = np.arange(begin, end)
            i = np.repeat(rows, size[rows])
            offset = np.arange(len(i)) - np.repeat(np.cumsum(size[rows]) - size[rows], size[rows])
            j = first[i] + offset
            sq = np.zeros(len(i))
            for k in range(scaled.shape[1]):  # state_dim terms, each vectorised over pairs
                diff = scaled[i, k] - scaled[j, k]
                sq += diff * diff
            kernel_sum = np.bincount(i - begin, weights=np.exp(-0.5 * sq), minlength=end - begin)
            out[order[begin:end]] = np.log(kernel_sum / size[rows]) + constant
            begin = end
        return out

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted bandwidth as plain data, for a saved model (:meth:`casml.CASML.save`).

        Returns
        -------
        meta : dict
            ``{"fitted": False}`` before :meth:`fit`, else ``{"fitted": True,
            "n_transitions": n_transitions_}``.
        arrays : dict of str to ndarray
            ``bandwidth`` of shape (state_dim,) once fitted; else empty.
        """
        if "bandwidth_" not in self.__dict__:
            return {"fitted": False}, {}
        meta = {"fitted": True, "n_transitions": int(self.n_transitions_)}
        return meta, {"bandwidth": np.asarray(self.bandwidth_, dtype=np.float64)}

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore what :meth:`get_state` gave; scores are then bit for bit equal.

        Parameters
        ----------
        meta : dict
            :meth:`get_state`'s first value.
        arrays : dict of str to ndarray
            Its second value.

        Raises
        ------
        ValueError
            For a missing, non-float, non-1-D, non-finite or non-positive
            ``bandwidth``, or a negative ``n_transitions``.
        """
        if meta.get("fitted") is False and not arrays:
            for name in ("bandwidth_", "n_transitions_"):
                self.__dict__.pop(name, None)
            return
        h = arrays.get("bandwidth")
        if h is None or h.ndim != 1 or len(h) == 0 or h.dtype.kind != "f":
            got = "missing" if h is None else f"{h.dtype} of shape {h.shape}"
            raise ValueError(f"array 'bandwidth': expected float of shape (state_dim,), got {got}")
        if not (np.isfinite(h).all() and (h > 0).all()):
            raise ValueError(f"array 'bandwidth': must be finite and > 0, got {h.tolist()}")
        n = meta.get("n_transitions")
        if not (isinstance(n, int) and n >= 0):
            raise ValueError(f"n_transitions must be an integer >= 0, got {n!r}")
        self.bandwidth_ = np.array(h, dtype=np.float64)
        self.n_transitions_ = n


class JointHMMScorer(Strategy):
    """Score a candidate ``s'`` of ``s`` by a Gaussian HMM's density of ``(s, s' − s)``.

    The HMM is fitted (:func:`casml.learner.hmm.fit_gaussian_hmm`: Gaussian-mixture
    initialisation, optional Baum–Welch) to each episode's sequence of
    pairs ``x_t = (s_t, Δs_t)``, ``Δs_t = s_{t+1} − s_t``, a ``2 ·
    state_dim`` observation.  The features are standardised first (each
    axis centred on its mean and divided by its standard deviation over the
    pairs, 1 for an axis that never varies), since a state's spread (cm) and
    a step's (mm) differ by an order of magnitude and the mixture's k-means
    initialisation would otherwise cluster by state alone.

    A candidate scores the log-density of its pair under the HMM's marginal
    mixture: ``log p(x) = log Σ_j w_j N(x; μ_j, Σ_j) − Σ_k log scale_k``,
    where ``w_j`` is the mean posterior occupancy of hidden state j over
    the training pairs (forward–backward, ``hmmlearn``'s ``predict_proba``)
    and the last term the standardisation's Jacobian (so the score is a
    density in the data's units).  That is hmmlearn's ``score`` of the
    one-observation sequence ``x`` with ``startprob = w``.  The occupancy,
    not the transition matrix's stationary distribution, because a policy's
    episodes run one way through the states, so the stationary distribution
    of the fitted chain piles up on the last state.  The transitions still
    shape the fit through Baum–Welch (``n_iter`` > 0) and the posteriors.

    Parameters
    ----------
    params : JointHMMScorer.Params, optional
        The parameters as a ready model, positional only; otherwise pass
        them by keyword (not both: ``TypeError``).
    **kwargs
        The fields of ``JointHMMScorer.Params``, validated at construction;
        an invalid value raises ``casml.ConfigError`` naming ``scoring.<field>``.

        n_states : int, default=2
            Hidden states; >= 1.
        covariance_type : {"full", "diag", "spherical", "tied"}, default="full"
            Form of each hidden state's emission covariance over the
            standardised ``(s, Δs)``.
        n_iter : int, default=0
            Baum–Welch iterations after the mixture initialisation; >= 0.
        regularization : float, default=1e-6
            Variance floor as a fraction of the standardised features'
            variance scale (1); > 0.

    Attributes
    ----------
    hmm_ : hmmlearn.hmm.GaussianHMM
        The HMM over standardised ``(s, Δs)``, of ``2 · state_dim`` features.
    weights_ : ndarray of shape (n_components,)
        ``w``: the mixture weights of the score.
    center_ : ndarray of shape (2 * state_dim,)
        The standardisation's offsets (state units).
    scale_ : ndarray of shape (2 * state_dim,)
        Its divisors (state units).

    See Also
    --------
    casml.plugins.strategies.hmm_scoring.HMMScorer : The paper's HMM over states.
    """

    kind = "scoring"
    name = "hmm_joint"

    class Params(strategies.Params):
        n_states: int = Field(2, ge=1, description="Number of hidden states (>= 1).")
        covariance_type: Literal["full", "diag", "spherical", "tied"] = Field(
            "full", description="Shape of each state's emission covariance over (s, ds)."
        )
        n_iter: int = Field(
            0,
            ge=0,
            description="Baum-Welch iterations after the GMM initialisation (>= 0).",
        )
        regularization: float = Field(
            1e-6,
            gt=0,
            allow_inf_nan=False,
            description="Covariance floor as a fraction of the standardised (s, ds) features' "
            "variance (unitless, > 0).",
        )

    params: Params  # the model above, so that type checkers know its fields

    def fit(self, states: NDArray, lengths: NDArray, rng: np.random.Generator) -> Self:
        """Fit the HMM to each episode's pairs ``(s_t, s_{t+1} − s_t)``.

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            Every observed state, episodes concatenated.
        lengths : ndarray of int, shape (n_episodes,)
            Observations per episode; an episode of ``L`` states gives ``L − 1`` pairs.
        rng : numpy.random.Generator
            Draws the seed of the mixture's k-means initialisation.

        Returns
        -------
        JointHMMScorer
            ``self``, fitted.

        Raises
        ------
        ValueError
            When no episode has two states (no pair to fit).
        """
        before, deltas, pair_lengths = _transitions(states, lengths)
        if len(before) == 0:
            raise ValueError("hmm_joint needs at least one episode of two or more states")
        x = np.hstack([before, deltas])
        center = x.mean(axis=0)
        scale = x.std(axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        z = (x - center) / scale
        pair_lengths = pair_lengths[pair_lengths > 0]
        p = self.params
        hmm = fit_gaussian_hmm(
            z,
            pair_lengths,
            n_states=p.n_states,
            covariance_type=p.covariance_type,
            n_iter=p.n_iter,
            regularization=p.regularization,
            random_state=int(rng.integers(2**31 - 1)),
        )
        weights = hmm.predict_proba(z, pair_lengths).mean(axis=0)
        self._set(hmm, weights / weights.sum(), center, scale)
        return self

    def _set(self, hmm: GaussianHMM, weights: NDArray, center: NDArray, scale: NDArray) -> None:
        self.hmm_ = hmm
        self.weights_ = weights
        self.center_ = center
        self.scale_ = scale
        self._forward = TwoStepForward.from_hmm(hmm)
        with np.errstate(divide="ignore"):
            self._log_weights = np.log(weights)
        self._log_jacobian = float(np.log(scale).sum())

    @property
    def hmm(self) -> GaussianHMM:
        """The HMM over standardised ``(s, Δs)``; :class:`casml.NotFittedError` before fit."""
        if "hmm_" not in self.__dict__:
            raise NotFittedError("this JointHMMScorer is not fitted yet; call fit first")
        return self.hmm_

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """Log-density of each ``(s, s' − s)`` under the HMM's marginal mixture.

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
            ``log p(s, s' − s)``, a log-density in 1 / state units^(2 · state_dim).

        Raises
        ------
        casml.NotFittedError
            Before :meth:`fit`.
        ValueError
            For inputs of inconsistent shapes or a ``state_dim`` other than
            the fitted one.
        """
        if "_forward" not in self.__dict__:
            raise NotFittedError("this JointHMMScorer is not fitted yet; call fit first")
        states, candidates, qi = _as_inputs(states, candidates, query_index)
        if 2 * candidates.shape[1] != len(self.center_):
            raise ValueError(
                f"candidates have {candidates.shape[1]} dimensions, the HMM was fitted for "
                f"{len(self.center_) // 2}"
            )
        out = np.empty(len(candidates))
        for begin in range(0, len(candidates), _HMM_BLOCK):
            block = slice(begin, begin + _HMM_BLOCK)
            s = states[qi[block]]
            z = (np.hstack([s, candidates[block] - s]) - self.center_) / self.scale_
            emission = self._forward.log_emission(z)
            emission += self._log_weights
            out[block] = logsumexp(emission, axis=1) - self._log_jacobian
        return out

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted HMM and standardisation as plain data, for a saved model.

        Returns
        -------
        meta : dict
            ``{"fitted": False}`` before :meth:`fit`; else the HMM's settings
            as :meth:`casml.plugins.strategies.hmm_scoring.HMMScorer.get_state` gives them.
        arrays : dict of str to ndarray
            The HMM's arrays as ``HMMScorer.get_state`` names them
            (``startprob``, ``transmat``, ``means``, ``covars``), plus
            ``weights`` (n_components,), ``center`` and ``scale`` (2 · state_dim,).
        """
        if "hmm_" not in self.__dict__:
            return {"fitted": False}, {}
        helper = HMMScorer()
        helper.hmm_ = self.hmm_
        meta, arrays = helper.get_state()
        arrays = {
            **arrays,
            "weights": np.asarray(self.weights_, dtype=np.float64),
            "center": np.asarray(self.center_, dtype=np.float64),
            "scale": np.asarray(self.scale_, dtype=np.float64),
        }
        return meta, arrays

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore what :meth:`get_state` gave; scores are then bit for bit equal.

        Parameters
        ----------
        meta : dict
            :meth:`get_state`'s first value.
        arrays : dict of str to ndarray
            Its second value.

        Raises
        ------
        ValueError
            Naming the setting or array that is missing, of the wrong shape,
            or invalid (as ``HMMScorer.set_state`` checks the HMM; weights
            must be >= 0 and sum to 1, scales > 0).
        """
        if meta.get("fitted") is False and not arrays:
            for name in (
                "hmm_",
                "weights_",
                "center_",
                "scale_",
                "_forward",
                "_log_weights",
                "_log_jacobian",
            ):
                self.__dict__.pop(name, None)
            return
        helper = HMMScorer()
        helper.set_state(meta, {k: v for k, v in arrays.items() if k not in _OWN_ARRAYS})
        hmm = helper.hmm_
        k, d = int(hmm.n_components), int(hmm.n_features)
        own = {}
        for name, shape in (("weights", (k,)), ("center", (d,)), ("scale", (d,))):
            value = arrays.get(name)
            if value is None or value.shape != shape or value.dtype.kind != "f":
                got = "missing" if value is None else f"{value.dtype} of shape {value.shape}"
                raise ValueError(f"array {name!r}: expected float of shape {shape}, got {got}")
            if not np.isfinite(value).all():
                raise ValueError(f"array {name!r}: not finite")
            own[name] = np.array(value, dtype=np.float64)
        if d % 2:
            raise ValueError(f"n_features must be even (state and change), got {d}")
        if (own["weights"] < 0).any() or abs(own["weights"].sum() - 1.0) > 1e-9:
            raise ValueError("array 'weights': must be >= 0 and sum to 1")
        if (own["scale"] <= 0).any():
            raise ValueError("array 'scale': must be > 0")
        self._set(hmm, own["weights"], own["center"], own["scale"])


_OWN_ARRAYS = ("weights", "center", "scale")

_HMM_BLOCK = 16384
"""Candidates scored per block by :meth:`JointHMMScorer.log_likelihood`."""
