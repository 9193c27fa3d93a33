"""Built-in reuse strategy ``local_regression``: adapt cases by the query's own local fit.

For a query ``(s, a)`` a ridge regression of ``Δs`` on the standardised
``z = (s, a)`` is fitted over the ``n_neighbors`` cases nearest the query
(in standardised ``s`` or ``(s, a)``, tricube-weighted by distance), and
every retrieved case ``c`` predicts

    Δs_c + B_q (z_q - z_c),

``B_q`` the fit's slopes: the case's own change moved to the query along
the local regression.  The candidates' mean is then the local regression's
prediction at the query and their spread the neighbourhood's residuals, so
the reuse keeps what CBR keeps (every candidate is an observed outcome)
and adds what a regression adds (no bias from the distance between the
query and the case).  Between two queries, while experiences are learned,
the fit of the last query (its standardisation and neighbours) serves
until the case base has grown by a tenth.

**Calibrated width.**  With ``width`` other than ``"none"`` each candidate
becomes a Gaussian kernel: ``successors`` is a mixture.  The kernels'
covariance comes from the case base's own leave-one-out prediction
residuals ``r_i = Δs_i − mean_c(pred_c(i))`` (case ``i`` left out of its
own candidates and of its own fit): their covariance over the
``width_neighbors`` cases nearest the query in standardised ``(s, a)``
(``"local"``; shrunk towards the global one with the weight of
``width_prior`` cases) or over all cases (``"global"``), minus the spread
the candidates already have (clipped to be positive semi-definite), times
``width_scale²``.

**Choices made from the data.**  ``n_neighbors`` and ``width_scale`` may
be ``"auto"``: each is chosen by the leave-one-out energy score of the
case base (exact for the candidate points; with 32 seeded draws per case
for the width), the size from ``{32, 64}`` (scored on at most 1,000 cases,
a fixed stride), the scale from ``{0, 0.25, 0.5, 0.75, 1, 1.5}`` (on at
most 500).  The fit's neighbours are the cases nearest the query in
standardised states, as the candidates are (``knn`` retrieval with
``state_scale: standardize``): a fit on neighbours in ``(s, a)`` would be
extrapolated to candidates far from it in the action.  The learner calls
:meth:`LocalRegressionReuse.prepare` whenever the case base changed before
the next query (as it refits its scorer), so one sequence of experiences and
queries gives one model.

Every distance here is relative to the data: the regressors and the
neighbourhoods are in standard deviations of the case base's states and
actions, the ridge is per neighbour on standardised regressors, and the
width comes from the residuals in state units.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial import cKDTree

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.strategies import Strategy

__all__ = ["LocalRegressionReuse"]

_MIN_STD = 1e-12
_SIZES = (32, 64)
_SCALES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5)
_LOO_DRAWS = 32
_LOO_MAX = 1000  # cases scored when choosing n_neighbors (a fixed stride of them)
_WIDTH_MAX = 500  # cases scored when choosing the width scale
_REFRESH = 0.1  # growth of the case base, as a fraction, that refreshes the fit while learning
_FLOOR = 1e-6  # kernel variance floor, relative to each dimension's variance of Δs


class LocalRegressionReuse(Strategy):
    """Reuse every retrieved case, adapted by a local regression fitted at the query.

    A retrieved case ``c`` predicts ``Δs_c + B_q (z_q - z_c)``, ``z`` the
    standardised ``(s, a)`` and ``B_q`` the slopes of a tricube-weighted
    ridge regression of ``Δs`` over the query's ``n_neighbors`` nearest
    cases; with a ``width``, each prediction is the centre of a Gaussian
    kernel (:meth:`kernel_scales`).  See :mod:`casml.plugins.strategies.local_regression`.

    Parameters
    ----------
    params : LocalRegressionReuse.Params, optional
        The parameters as a ready model, positional only (or keywords, not both).
    **kwargs
        The fields of ``LocalRegressionReuse.Params``, validated at
        construction; an invalid value raises ``casml.ConfigError`` naming
        ``reuse.<field>``.

        n_neighbors : int or "auto", default="auto"
            Cases in the query's fit, the nearest in standardised states
            (>= 2); "auto": 32 or 64, by leave-one-out score.
        ridge : float, default=1e-3
            Ridge penalty per neighbour on standardised regressors
            (relative; the intercept is not penalised).
        width : {"local", "global", "none"}, default="local"
            The kernels' covariance (see the module docstring); "none":
            point candidates, as the paper's reuse.
        width_neighbors : int, default=32
            Cases whose leave-one-out residuals give a local width.
        width_prior : float, default=8.0
            Weight, in cases, of the global residual covariance in a local one.
        width_scale : float or "auto", default="auto"
            Multiplies the kernels' standard deviations (>= 0, unitless);
            "auto": by leave-one-out score.

    Attributes
    ----------
    selected_ : dict
        After :meth:`prepare`: the n_neighbors and width scale in use.

    Examples
    --------
    >>> import numpy as np, casml
    >>> rng = np.random.default_rng(0)
    >>> S = rng.uniform(-1, 1, (300, 2)); A = rng.uniform(-1, 1, (300, 1))
    >>> episodes = [casml.Trajectory(np.stack([s, s + 0.1 * a[0] * np.ones(2)]), a[None])
    ...             for s, a in zip(S, A)]
    >>> model = casml.CASML(retrieval={"name": "knn", "k": 4, "state_scale": "standardize"},
    ...                     reuse={"name": "local_regression", "width": "none"},
    ...                     retention={"name": "casml", "tau": 0.0, "sigma": 0.0},
    ...                     scoring="uniform").fit(episodes)
    >>> succ = model.successors(np.zeros(2), np.array([0.5]))
    >>> bool(np.allclose(succ.states, 0.05, atol=1e-3))
    True
    """

    kind = "reuse"
    name = "local_regression"

    class Params(strategies.Params):
        n_neighbors: int | Literal["auto"] = Field(
            "auto",
            description="Cases in the query's local fit, the nearest to the query in standardised "
            "states (>= 2, a count: relative to nothing); 'auto': 32 or 64, the one with the "
            "better leave-one-out energy score.",
        )
        ridge: float = Field(
            1e-3,
            ge=0,
            allow_inf_nan=False,
            description="Ridge penalty of the local fit per neighbour, on standardised "
            "regressors (relative units, >= 0; the intercept is not penalised).",
        )
        width: Literal["local", "global", "none"] = Field(
            "local",
            description="Each candidate's Gaussian kernel: covariance of the leave-one-out "
            "residuals of the width_neighbors cases nearest the query ('local') or of all cases "
            "('global'), less the candidates' own spread (state units, from the data); 'none': "
            "point candidates.",
        )
        width_neighbors: int = Field(
            32, ge=2, description="Cases whose leave-one-out residuals give a local width (>= 2)."
        )
        width_prior: float = Field(
            8.0,
            ge=0,
            allow_inf_nan=False,
            description="Weight, in cases, of the global residual covariance in a local one "
            "(>= 0).",
        )
        width_scale: float | Literal["auto"] = Field(
            "auto",
            description="Multiplies the kernels' standard deviations (unitless, >= 0); 'auto': "
            "chosen from 0, 0.25, 0.5, 0.75, 1, 1.5 by the leave-one-out energy score.",
        )

    params: Params

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        if isinstance(self.params.n_neighbors, int) and self.params.n_neighbors < 2:
            from casml.errors import ConfigError, ConfigIssue

            raise ConfigError(
                [
                    ConfigIssue(
                        "reuse.n_neighbors", f"expected >= 2 or 'auto', got {self.n_neighbors}"
                    )
                ]
            )
        if isinstance(self.params.width_scale, float) and self.params.width_scale < 0:
            from casml.errors import ConfigError, ConfigIssue

            raise ConfigError(
                [
                    ConfigIssue(
                        "reuse.width_scale", f"expected >= 0 or 'auto', got {self.width_scale}"
                    )
                ]
            )
        self._fit: _Fit | None = None
        self.selected_: dict[str, Any] = {}

    # -- similarity ---------------------------------------------------------------------
    def similar(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """Every retrieved case is reused: a mask of True, shape (len(cases),).

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases (unused).
        cases : ndarray of intp, shape (n,)
            Indices of the retrieved cases.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            The query action(s) (unused: the adaptation accounts for them).

        Returns
        -------
        ndarray of bool, shape (n,)
        """
        return np.ones(len(cases), dtype=bool)

    # -- adaptation ---------------------------------------------------------------------
    def adapt_at(
        self, case_base: CaseBase, cases: NDArray, states: NDArray, actions: NDArray
    ) -> NDArray:
        """State changes the ``cases`` predict at their query states and actions.

        Pairs with the same query row share one local fit.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases.
        cases : ndarray of intp, shape (n,)
            Indices of the reused cases.
        states : ndarray of shape (state_dim,) or (n, state_dim)
            The query state of all cases, or of each.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            The query action of all cases, or of each.

        Returns
        -------
        ndarray of shape (n, state_dim)
            ``Δs_c + B_q (z_q - z_c)`` in state units.
        """
        n = len(cases)
        ds = case_base.state_dim
        if n == 0:
            return np.empty((0, ds))
        fit = self._current(case_base)
        s = np.broadcast_to(np.asarray(states, dtype=float), (n, ds))
        a = np.broadcast_to(np.asarray(actions, dtype=float), (n, case_base.action_dim))
        queries, owner = _unique_rows(np.hstack([s, a]))
        slopes = fit.slopes(queries, fit.n_neighbors, None, self.params.ridge)
        z_query = fit.standardise(queries)[owner]
        z_case = fit.standardise(
            np.hstack([case_base.take("states", cases), case_base.take("actions", cases)])
        )
        deltas = case_base.take("deltas", cases)
        deltas += np.einsum("nf,nfd->nd", z_query - z_case, slopes[owner])
        return deltas

    # -- fitting on the case base ---------------------------------------------------------
    def prepare(self, case_base: CaseBase, reused: Any) -> None:
        """Choose the automatic settings and fit the width from the case base.

        Called by the learner before a query whenever experiences arrived
        since the last call.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases.
        reused : callable
            ``reused(states, actions) -> (query_index, case_index)``: the
            learner's retrieved-and-reused pairs of many queries (its C_A),
            used for the leave-one-out candidates of every case.
        """
        n = len(case_base)
        p = self.params
        fit = _Fit(case_base)
        self._fit = fit
        if n < 3:
            fit.n_neighbors = 32 if p.n_neighbors == "auto" else p.n_neighbors
            fit.scale = 0.0
            self.selected_ = fit.summary()
            return
        x = np.hstack([case_base.states, case_base.actions])
        qi, ci = reused(case_base.states, case_base.actions)
        other = qi != ci  # leave each case out of its own candidates
        qi, ci = qi[other], ci[other]
        if len(qi) == 0:  # no case has another candidate (k = 1): nothing to score
            fit.n_neighbors = 32 if p.n_neighbors == "auto" else p.n_neighbors
            fit.scale = 0.0
            self.selected_ = fit.summary()
            return
        deltas = case_base.deltas
        sizes = _SIZES if p.n_neighbors == "auto" else (p.n_neighbors,)
        rows = np.arange(n, dtype=np.intp)
        if len(sizes) > 1 and n > _LOO_MAX:
            rows = np.unique(np.linspace(0, n - 1, _LOO_MAX).astype(np.intp))
        best: tuple[float, int] = (0.0, sizes[0])
        for i, size in enumerate(sizes if len(sizes) > 1 else ()):
            pred = fit.loo_candidates(x, qi, ci, size, rows, p.ridge)
            score = _points_energy(pred, deltas, qi, rows, n)
            if i == 0 or score < best[0]:
                best = (score, size)
        fit.n_neighbors = best[1]
        if p.width == "none":
            fit.scale = 0.0
            self.selected_ = fit.summary()
            return
        all_rows = np.arange(n, dtype=np.intp)
        pred = fit.loo_candidates(x, qi, ci, fit.n_neighbors, all_rows, p.ridge)
        fit.fit_width(pred, qi)
        if p.width_scale == "auto":
            scores = fit.loo_mixture_energies(pred, qi, _SCALES, p)
            fit.scale = _SCALES[int(np.argmin(scores))]
        else:
            fit.scale = float(p.width_scale)
        self.selected_ = fit.summary()

    def kernel_scales(
        self, case_base: CaseBase, states: NDArray, actions: NDArray
    ) -> NDArray | None:
        """Cholesky factors of the kernels of many queries, or None without a width.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases.
        states : ndarray of shape (n_queries, state_dim)
            The query states.
        actions : ndarray of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        ndarray of shape (n_queries, state_dim, state_dim) or None
            Lower-triangular ``L_q`` with ``L_q L_qᵀ`` the kernel covariance
            of query q's candidates, in state units; None when the width is
            ``"none"`` or its scale is 0.
        """
        fit = self._current(case_base)
        if self.params.width == "none" or fit.scale == 0.0 or fit.residuals is None:
            return None
        return fit.kernel_scales(np.hstack([states, actions]), self.params)

    def _current(self, case_base: CaseBase) -> _Fit:
        """The fit in use: the last one while the case base grew by less than a tenth."""
        fit = self._fit
        n = len(case_base)
        if fit is not None and fit.case_base is None and fit.n == n:  # restored from a file
            fit.bind(case_base)
        stale = fit is None or fit.case_base is not case_base or fit.n == 0
        if stale or (fit is not None and n >= fit.n * (1.0 + _REFRESH) and n != fit.n):
            previous = fit
            fit = _Fit(case_base)
            if previous is not None:  # keep the settings (and width) of the last preparation
                fit.adopt(previous)
            else:
                p = self.params
                fit.n_neighbors = 32 if p.n_neighbors == "auto" else p.n_neighbors
            self._fit = fit
        assert fit is not None
        return fit

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The settings chosen and the width's residuals, for a saved model.

        Returns
        -------
        meta : dict
            ``selected`` (n_neighbors, width scale) and ``n``,
            the cases they were fitted on; empty before :meth:`prepare`.
        arrays : dict of str to ndarray
            ``residuals`` (n, state_dim), ``spread`` (n, state_dim,
            state_dim), ``width_x`` (n, state_dim + action_dim) when a width
            was fitted.
        """
        fit = self._fit
        if fit is None:
            return {}, {}
        meta = {"selected": fit.summary(), "n": int(fit.n)}
        arrays: dict[str, NDArray] = {}
        if fit.residuals is not None:
            assert fit.spread is not None and fit.width_x is not None
            arrays = {"residuals": fit.residuals, "spread": fit.spread, "width_x": fit.width_x}
        return meta, arrays

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore what :meth:`get_state` returned (bound to the first case base used).

        Parameters
        ----------
        meta : dict
            As :meth:`get_state` returns it.
        arrays : dict of str to ndarray
            As :meth:`get_state` returns them.
        """
        if not meta:
            self._fit = None
            return
        fit = _Fit(None)
        sel = meta["selected"]
        fit.n = int(meta["n"])
        fit.n_neighbors = int(sel["n_neighbors"])
        fit.scale = float(sel["width_scale"])
        if "residuals" in arrays:
            fit.set_width(arrays["residuals"], arrays["spread"], arrays["width_x"])
        self._fit = fit
        self.selected_ = fit.summary()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_fit"] = None  # refitted on the next query
        return state


class _Fit:
    """The standardisation, the settings in use and the width of one case base."""

    def __init__(self, case_base: CaseBase | None) -> None:
        self.case_base: CaseBase | None = None
        self.n = 0
        self.n_neighbors = 32
        self.scale = 0.0
        self.residuals: NDArray | None = None
        self.spread: NDArray | None = None
        self.global_cov: NDArray | None = None
        self.global_spread: NDArray | None = None
        self.width_x: NDArray | None = None
        self._tree: cKDTree | None = None
        self._width_tree: cKDTree | None = None
        if case_base is not None:
            self.bind(case_base)

    def adopt(self, other: _Fit) -> None:
        """Take over another fit's settings and width (not its case base)."""
        self.n_neighbors, self.scale = other.n_neighbors, other.scale
        if other.residuals is not None:
            assert other.spread is not None and other.width_x is not None
            self.set_width(other.residuals, other.spread, other.width_x)

    def bind(self, case_base: CaseBase) -> None:
        """Standardise on ``case_base``'s cases and search them."""
        self.case_base, self.n = case_base, len(case_base)
        self._tree = None
        x = np.hstack([case_base.states, case_base.actions])
        self.mean = x.mean(axis=0) if len(x) else np.zeros(x.shape[1])
        std = x.std(axis=0) if len(x) else np.ones(x.shape[1])
        self.std = np.maximum(std, _MIN_STD)
        self.z = (x - self.mean) / self.std
        self.deltas = case_base.deltas
        self.state_dim = case_base.state_dim
        variance = self.deltas.var(axis=0) if len(x) else np.ones(self.state_dim)
        self.floor = _FLOOR * np.where(variance > 0, variance, 1.0)

    def summary(self) -> dict[str, Any]:
        return {
            "n_neighbors": int(self.n_neighbors),
            "width_scale": float(self.scale),
        }

    def standardise(self, x: NDArray) -> NDArray:
        return (x - self.mean) / self.std

    def slopes(self, x: NDArray, size: int, exclude: NDArray | None, ridge: float) -> NDArray:
        """Slopes (n_queries, n_regressors, state_dim) of each query's local fit.

        ``exclude[q]``: a case left out of query q's fit (its own row, for
        leave-one-out), or None.
        """
        z_query = self.standardise(x)
        n_cases = len(self.z)
        k = min(size, n_cases - (exclude is not None))
        n_regressors = self.z.shape[1]
        if k < 2:
            return np.zeros((len(x), n_regressors, self.state_dim))
        extra = 1 if exclude is not None else 0
        if self._tree is None:
            self._tree = cKDTree(self.z[:, : self.state_dim])
        dist, index = self._tree.query(z_query[:, : self.state_dim], k=k + extra)
        dist = dist.reshape(len(x), k + extra)
        index = index.reshape(len(x), k + extra)
        if exclude is not None:
            keep = index != exclude[:, None]
            keep[keep.all(axis=1), -1] = False  # the case was not among them: drop the farthest
            index = index[keep].reshape(len(x), k)
            dist = dist[keep].reshape(len(x), k)
        reach = dist[:, -1:] * (1.0 + 1e-9) + 1e-12
        weight = (1.0 - np.clip(dist / reach, 0.0, 1.0) ** 3) ** 3 + 1e-3
        total = weight.sum(axis=1)
        weight /= total[:, None]
        # the unpenalised intercept is the same as centring on the weighted means
        regressors = self.z[index]
        targets = self.deltas[index]
        centred = regressors - np.matmul(weight[:, None, :], regressors)
        centred_y = targets - np.matmul(weight[:, None, :], targets)
        weighted = np.swapaxes(centred * weight[:, :, None], 1, 2)  # (q, p, k)
        gram = np.matmul(weighted, centred)
        diagonal = np.arange(n_regressors)
        gram[:, diagonal, diagonal] += (ridge * k / total + 1e-12)[:, None]
        rhs = np.matmul(weighted, centred_y)
        try:
            coef = np.linalg.solve(gram, rhs)
        except np.linalg.LinAlgError:
            coef = np.stack(
                [np.linalg.lstsq(g, r, rcond=None)[0] for g, r in zip(gram, rhs, strict=True)]
            )
        return np.asarray(coef)

    def loo_candidates(
        self, x: NDArray, qi: NDArray, ci: NDArray, size: int, rows: NDArray, ridge: float
    ) -> NDArray:
        """Leave-one-out predictions of the pairs whose query is one of ``rows``.

        Returns (n_pairs,) rows of predicted Δs, NaN for pairs of other queries.
        """
        out = np.full((len(qi), self.state_dim), np.nan)
        chosen = np.zeros(len(x), dtype=bool)
        chosen[rows] = True
        pairs = np.flatnonzero(chosen[qi])
        slopes = self.slopes(x[rows], size, rows, ridge)
        position = np.full(len(x), -1, dtype=np.intp)
        position[rows] = np.arange(len(rows))
        q = qi[pairs]
        diff = self.z[q] - self.z[ci[pairs]]
        out[pairs] = self.deltas[ci[pairs]] + np.einsum("nf,nfd->nd", diff, slopes[position[q]])
        return out

    def fit_width(self, pred: NDArray, qi: NDArray) -> None:
        """Leave-one-out residuals and candidate spreads of every case."""
        n, d = len(self.z), self.state_dim
        counts = np.bincount(qi, minlength=n).astype(float)
        has = counts > 0
        sums = np.zeros((n, d))
        np.add.at(sums, qi, pred)
        mean = np.where(has[:, None], sums / np.maximum(counts, 1.0)[:, None], 0.0)
        residuals = np.where(has[:, None], self.deltas - mean, 0.0)
        centred = pred - mean[qi]
        spread = np.zeros((n, d, d))
        np.add.at(spread, qi, centred[:, :, None] * centred[:, None, :])
        spread /= np.maximum(counts, 1.0)[:, None, None]
        x = self.z * self.std + self.mean
        self.set_width(residuals[has], spread[has], x[has])

    def set_width(self, residuals: NDArray, spread: NDArray, width_x: NDArray) -> None:
        self.residuals, self.spread, self.width_x = residuals, spread, width_x
        m = max(len(residuals), 1)
        self.global_cov = residuals.T @ residuals / m
        self.global_spread = spread.sum(axis=0) / m
        self._width_tree = None

    def kernel_covariances(self, x: NDArray, params: Any, exclude_self: bool = False) -> NDArray:
        assert self.residuals is not None and self.spread is not None
        assert self.global_cov is not None and self.global_spread is not None
        if params.width == "global" or len(self.residuals) < 2:
            cov = np.broadcast_to(
                self.global_cov - self.global_spread, (len(x), *self.global_cov.shape)
            )
        else:
            if self._width_tree is None:
                assert self.width_x is not None
                self._width_tree = cKDTree(self.standardise(self.width_x))
            m = min(params.width_neighbors, len(self.residuals) - int(exclude_self))
            extra = int(exclude_self)
            _, index = self._width_tree.query(self.standardise(x), k=m + extra)
            index = index.reshape(len(x), m + extra)[:, extra:]
            r = self.residuals[index]
            local = np.einsum("qmd,qme->qde", r, r) / m
            local_spread = self.spread[index].mean(axis=1)
            nu = params.width_prior
            cov = (m * (local - local_spread) + nu * (self.global_cov - self.global_spread)) / (
                m + nu
            )
        values, vectors = np.linalg.eigh(cov)
        values = np.maximum(values, 0.0)
        return np.asarray((vectors * values[..., None, :]) @ np.swapaxes(vectors, -1, -2))

    def kernel_scales(
        self, x: NDArray, params: Any, exclude_self: bool = False, scale: float | None = None
    ) -> NDArray:
        factor = self.scale if scale is None else scale
        cov = factor**2 * self.kernel_covariances(x, params, exclude_self)
        cov = cov + np.diag(self.floor)
        return np.asarray(np.linalg.cholesky(cov))

    def loo_mixture_energies(
        self, pred: NDArray, qi: NDArray, scales: tuple[float, ...], params: Any
    ) -> NDArray:
        """Mean leave-one-out energy score of the mixture for each kernel scale.

        Over at most ``_WIDTH_MAX`` cases (a fixed stride), with ``_LOO_DRAWS``
        draws each from a generator seeded 0; the same draws serve every
        scale (component picks and normal vectors shared, the kernel's
        offset scaled), so the scores differ by the scale only.
        """
        n = len(self.z)
        d = self.state_dim
        x = self.z * self.std + self.mean
        cases = np.flatnonzero(np.bincount(qi, minlength=n) > 0)
        if len(cases) > _WIDTH_MAX:
            cases = cases[np.unique(np.linspace(0, len(cases) - 1, _WIDTH_MAX).astype(np.intp))]
        unit = self.kernel_scales(x[cases], params, exclude_self=True, scale=1.0)
        order = np.argsort(qi, kind="stable")
        q_sorted = qi[order]
        bounds = np.searchsorted(q_sorted, np.stack([cases, cases + 1]))
        counts = bounds[1] - bounds[0]
        rng = np.random.default_rng(0)
        pick = bounds[0][:, None] + (rng.random((len(cases), _LOO_DRAWS)) * counts[:, None]).astype(
            np.intp
        )
        z = rng.standard_normal((len(cases), _LOO_DRAWS, d))
        centre = x[q_sorted[pick], :d] + pred[order][pick]  # (c, m, d)
        offset = np.einsum("ced,cmd->cme", unit, z)
        observed = x[cases, :d] + self.deltas[cases]
        m = _LOO_DRAWS
        out = np.empty(len(scales))
        for i, scale in enumerate(scales):
            draws = centre + scale * offset
            gap = draws - observed[:, None, :]
            first = np.sqrt(np.einsum("cmd,cmd->cm", gap, gap)).mean(axis=1)
            diff = draws[:, :, None, :] - draws[:, None, :, :]
            pair = np.sqrt(np.einsum("cmld,cmld->cml", diff, diff)).sum(axis=(1, 2))
            out[i] = float((first - pair / (2.0 * m * (m - 1))).mean())
        return out


def _points_energy(pred: NDArray, deltas: NDArray, qi: NDArray, rows: NDArray, n: int) -> float:
    """Mean exact energy score of the leave-one-out point candidates of ``rows``."""
    chosen = np.zeros(n, dtype=bool)
    chosen[rows] = True
    pairs = np.flatnonzero(chosen[qi])
    q = qi[pairs]
    err = np.linalg.norm(pred[pairs] - deltas[q], axis=1)
    counts = np.bincount(q, minlength=n).astype(float)
    first = np.bincount(q, weights=err, minlength=n)
    # pairwise term per query over its candidates
    order = np.argsort(q, kind="stable")
    q_sorted, p_sorted = q[order], pred[pairs][order]
    bounds = np.concatenate([[0], np.cumsum(np.bincount(q_sorted, minlength=n))])
    pairwise = np.zeros(n)
    for size in np.unique(np.diff(bounds)):
        if size < 2:
            continue
        which = np.flatnonzero(np.diff(bounds) == size)
        block = p_sorted[bounds[which][:, None] + np.arange(size)]
        dist = np.linalg.norm(block[:, :, None, :] - block[:, None, :, :], axis=3)
        pairwise[which] = dist.sum(axis=(1, 2)) / (size * size)
    has = counts > 0
    scores = first[has] / counts[has] - 0.5 * pairwise[has]
    return float(scores.mean())


def _unique_rows(x: NDArray) -> tuple[NDArray, NDArray]:
    """Runs of equal consecutive rows of ``x``: one row per run, and each row's run.

    The learner's pairs come sorted by query, so each query is one run (two
    equal queries side by side share one, which changes nothing: a fit
    depends on the query row only).
    """
    if len(x) == 1:
        return x, np.zeros(1, dtype=np.intp)
    starts = np.empty(len(x), dtype=bool)
    starts[0] = True
    np.any(x[1:] != x[:-1], axis=1, out=starts[1:])
    owner = np.cumsum(starts) - 1
    return x[starts], owner.astype(np.intp)
