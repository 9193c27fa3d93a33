"""Built-in reuse strategy ``local_regression``: adapt cases by a local fit near the query.

Every case ``a`` of the case base carries a local fit: a tricube-weighted
ridge regression of ``Δs`` on ``φ(z − z_a)`` over the ``n_neighbors``
cases nearest ``a`` in standardised states, ``z`` the standardised
``(s, a)`` and ``φ`` its terms (``degree`` 1) or also their pairwise
products (``degree`` 2, a local quadratic); call the fitted polynomial
``f_a``.  A query ``(s, a)`` is served by its anchor, the case nearest it
in standardised states, and every retrieved case ``c`` predicts

    Δs_c + f_a(z_q) − f_a(z_c),

the case's own change moved to the query along the anchor's fit.  The
candidates' mean is the local regression's prediction at the query and
their spread the neighbourhood's residuals, so the reuse keeps what CBR
keeps (every candidate is an observed outcome) and adds what a regression
adds (no bias from the distance between the query and the case).  The
fits are computed once per case base, so a query costs two nearest-case
searches and small matrix products, all vectorised over the queries.
Between two preparations, while experiences are learned, the last fit
(standardisation, fits, width) serves until the case base has grown by a
tenth.

**Calibrated width.**  With ``width`` other than ``"none"`` each candidate
becomes a Gaussian kernel: ``successors`` is a mixture.  The kernels'
covariance comes from the case base's own left-out prediction residuals
``r_i = Δs_i − mean_c(pred_c(i))``, case ``i``'s episode left out of its
candidates and of its fit (a query from a new episode finds none of its
own; the episodes are recovered from the data, as chains of cases whose
next state is another's state): their covariance over the
``width_neighbors`` cases nearest in standardised ``(s, a)`` (``"local"``;
shrunk towards the global one with the weight of ``width_prior`` cases) or
over all cases (``"global"``), minus the spread the candidates already
have (clipped to be positive semi-definite), times ``width_scale²``.  A
query takes the kernel computed at its anchor.

**Choices made from the data.**  ``n_neighbors``, ``degree``, ``ridge``
and ``width_scale`` may be ``"auto"``.  The first three are chosen
together by the left-out energy score of the candidate points (exact),
from sizes ``{32, 64}``, degrees ``{1, 2}`` (2 only with at least two
neighbours per term: not for 13 regressors, whose quadratic has 104) and
ridges ``{1e-5, 1e-3, 1e-1}``, on at most 1,000 cases (a fixed stride),
which then give the residuals.  The scale is chosen from 0, 0.125, ..., 2 as the one whose
left-out coverage of the central 90 % region (exact, from the mixtures'
marginal distribution functions) is nearest 0.9.  The fits' neighbours
are the cases nearest in standardised states, as the candidates are
(``knn`` retrieval with ``state_scale: standardize``): a fit on neighbours
in ``(s, a)`` would be extrapolated to candidates far from it in the
action.  The learner calls :meth:`LocalRegressionReuse.prepare` whenever
the case base changed before the next query (as it refits its scorer), so
one sequence of experiences and queries gives one model.

Every distance here is relative to the data: the regressors and the
neighbourhoods are in standard deviations of the case base's states and
actions, the ridge is per neighbour on standardised regressors, and the
width comes from the residuals in state units.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.special import ndtr

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.strategies import Strategy

__all__ = ["LocalRegressionReuse"]

_MIN_STD = 1e-12
_SIZES = (32, 64)
_DEGREES = (1, 2)
_PER_TERM = 2  # neighbours per term at least, for an automatic degree 2
_ANCHORS = 4  # cases whose fits, averaged, serve a query
_RIDGES = (1e-5, 1e-3, 1e-1)
_DEFAULT_SIZE, _DEFAULT_DEGREE, _DEFAULT_RIDGE = 32, 1, 1e-3  # for "auto" before a preparation
_SCALES = np.linspace(0.0, 2.0, 17)  # kernel scales tried: 0, 0.125, ..., 2
_LEVEL = 0.9  # the central region the kernel scale calibrates
_BLOCK_FLOATS = 1 << 18  # floats in a block's largest temporary (2 MiB: in cache)
_LOO_MAX = 1000  # cases scored when choosing n_neighbors (a fixed stride of them)
_REFRESH = 0.1  # growth of the case base, as a fraction, that refreshes the fit while learning
_FLOOR = 1e-6  # kernel variance floor, relative to each dimension's variance of Δs


class LocalRegressionReuse(Strategy):
    """Reuse every retrieved case, adapted by the local regression of the query's anchor.

    A retrieved case ``c`` predicts ``Δs_c + f_a(z_q) − f_a(z_c)``, ``z``
    the standardised ``(s, a)`` and ``f_a`` the tricube-weighted ridge
    regression (linear or quadratic) of ``Δs`` over the ``n_neighbors``
    cases nearest the anchor ``a``, the case nearest the query; with a
    ``width``, each prediction is the centre of a Gaussian kernel
    (:meth:`kernel_scales`).  See :mod:`casml.plugins.strategies.local_regression`.

    Parameters
    ----------
    params : LocalRegressionReuse.Params, optional
        The parameters as a ready model, positional only (or keywords, not both).
    **kwargs
        The fields of ``LocalRegressionReuse.Params``, validated at
        construction; an invalid value raises ``casml.ConfigError`` naming
        ``reuse.<field>``.

        n_neighbors : int or "auto", default="auto"
            Cases in a case's fit, the nearest in standardised states
            (>= 2); "auto": 32 or 64, by left-out score.
        degree : {1, 2, "auto"}, default="auto"
            The fit's terms: linear, or also quadratic; "auto": by
            left-out score.
        ridge : float or "auto", default="auto"
            Ridge penalty per neighbour on standardised regressors
            (relative, >= 0; the intercept is not penalised); "auto":
            1e-5, 1e-3 or 1e-1, by left-out score.
        width : {"local", "global", "none"}, default="local"
            The kernels' covariance (see the module docstring); "none":
            point candidates, as the paper's reuse.
        width_neighbors : int, default=32
            Cases whose leave-one-out residuals give a local width.
        width_prior : float, default=8.0
            Weight, in cases, of the global residual covariance in a local one.
        width_scale : float or "auto", default="auto"
            Multiplies the kernels' standard deviations (>= 0, unitless);
            "auto": the one whose left-out coverage of the central 90 %
            region is nearest 0.9.

    Attributes
    ----------
    selected_ : dict
        After :meth:`prepare`: the n_neighbors, degree, ridge and width scale in use.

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
            description="Cases in each case's local fit, the nearest to it in standardised "
            "states (>= 2, a count: relative to nothing); 'auto': 32 or 64, the one with the "
            "better left-out energy score (each case's episode left out).",
        )
        degree: Literal[1, 2, "auto"] = Field(
            "auto",
            description="The local fit's regressors: 1, the standardised (s, a) relative to the "
            "case it is centred at; 2, also their pairwise products (a local quadratic); "
            "'auto': the one with the better left-out energy score.",
        )
        ridge: float | Literal["auto"] = Field(
            "auto",
            description="Ridge penalty of the local fit per neighbour, on standardised "
            "regressors (relative units, >= 0; the intercept is not penalised); 'auto': "
            "1e-5, 1e-3 or 1e-1, the one with the better left-out energy score.",
        )
        width: Literal["local", "global", "none"] = Field(
            "local",
            description="Each candidate's Gaussian kernel: covariance of the left-out "
            "residuals (each case's episode left out) of the width_neighbors cases nearest the "
            "query's anchor ('local') or of all cases "
            "('global'), less the candidates' own spread (state units, from the data); 'none': "
            "point candidates.",
        )
        width_neighbors: int = Field(
            32, ge=2, description="Cases whose left-out residuals give a local width (>= 2)."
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
            "chosen from 0, 0.125, ..., 2 as the one whose left-out coverage of the central 90 % "
            "region is nearest 0.9.",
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
        ridge = self.params.ridge
        if isinstance(ridge, float) and not (math.isfinite(ridge) and ridge >= 0):
            from casml.errors import ConfigError, ConfigIssue

            raise ConfigError(
                [
                    ConfigIssue(
                        "reuse.ridge", f"expected a finite number >= 0 or 'auto', got {ridge}"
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
        x_cases = np.hstack([case_base.take("states", cases), case_base.take("actions", cases)])
        return fit.adapt(queries, owner, x_cases, case_base.take("deltas", cases))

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
        self._set_fixed(fit)
        fit.scale = 0.0
        if n < 3:
            self.selected_ = fit.summary()
            return
        sizes = _SIZES if p.n_neighbors == "auto" else (p.n_neighbors,)
        degrees = _DEGREES if p.degree == "auto" else (p.degree,)
        ridges = _RIDGES if p.ridge == "auto" else (float(p.ridge),)
        grid = len(sizes) * len(degrees) * len(ridges) > 1
        if grid or p.width != "none":
            self._validate(fit, reused, sizes, degrees, ridges, p.width != "none")
        fit.coefficients()  # every case's fit, with the settings chosen
        if fit.degree == 2:
            fit.curvatures()
        self.selected_ = fit.summary()

    def _validate(
        self,
        fit: _Fit,
        reused: Any,
        sizes: tuple[int, ...],
        degrees: tuple[int, ...],
        ridges: tuple[float, ...],
        width: bool,
    ) -> None:
        """Choose the fit's settings and fit the width by leaving each episode out.

        Case ``i``'s candidates and fit leave out every case of its episode
        (:meth:`_Fit.episodes`), as a query from a new episode finds none
        of its own; scored on at most ``_LOO_MAX`` cases (a fixed stride).
        """
        p = self.params
        n = fit.n
        states, actions = fit.x[:, : fit.state_dim], fit.x[:, fit.state_dim :]
        qi, ci = reused(states, actions)
        groups = fit.episodes()
        other = groups[qi] != groups[ci]  # leave each case's episode out of its candidates
        qi, ci = qi[other], ci[other]
        if len(qi) == 0:  # no case has a candidate of another episode: nothing to score
            return
        rows = np.arange(n, dtype=np.intp)
        if n > _LOO_MAX:
            rows = np.unique(np.linspace(0, n - 1, _LOO_MAX).astype(np.intp))
        chosen = np.zeros(n, dtype=bool)
        chosen[rows] = True
        keep = chosen[qi]
        qi, ci = qi[keep], ci[keep]
        if len(qi) == 0:
            return
        n_regressors = fit.z.shape[1]
        per_size = {
            size: tuple(
                g
                for g in degrees
                if p.degree != "auto" or g == 1 or size >= _PER_TERM * _n_features(n_regressors, g)
            )
            for size in sizes
        }
        scored = sum(len(g) for g in per_size.values()) * len(ridges) > 1
        near = fit.neighbours(rows, max(sizes), groups)
        phi = _features(fit.z[ci] - fit.z[qi], max(degrees))
        best: tuple[float, int, int, float, NDArray] | None = None
        for size, allowed in per_size.items():
            fits = fit.local_fits(rows, size, allowed, ridges, near)
            for (degree, ridge), coefficients in fits.items():
                pred = fit.loo_candidates(qi, ci, coefficients, rows, phi)
                score = _points_energy(pred, fit.deltas, qi, rows, n) if scored else 0.0
                if best is None or score < best[0]:
                    best = (score, size, degree, ridge, pred)
        assert best is not None
        _, fit.n_neighbors, fit.degree, fit.ridge, pred = best
        if not width:
            return
        fit.fit_width(pred, qi)
        if p.width_scale == "auto":
            coverage = fit.loo_coverages(pred, qi, _SCALES, p, _LEVEL)
            fit.scale = float(_SCALES[int(np.argmin(np.abs(coverage - _LEVEL)))])
        else:
            fit.scale = float(p.width_scale)

    def _set_fixed(self, fit: _Fit) -> None:
        """The fit's settings from the parameters (the defaults for an "auto" one)."""
        p = self.params
        fit.n_neighbors = _DEFAULT_SIZE if p.n_neighbors == "auto" else p.n_neighbors
        fit.degree = _DEFAULT_DEGREE if p.degree == "auto" else p.degree
        fit.ridge = _DEFAULT_RIDGE if p.ridge == "auto" else float(p.ridge)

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
                self._set_fixed(fit)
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
        self._set_fixed(fit)  # a model saved before the degree and the ridge were chosen
        fit.n_neighbors = int(sel["n_neighbors"])
        fit.degree = int(sel.get("degree", fit.degree))
        fit.ridge = float(sel.get("ridge", fit.ridge))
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
    """One case base's standardisation, settings in use, per-case fits and width."""

    def __init__(self, case_base: CaseBase | None) -> None:
        self.case_base: CaseBase | None = None
        self.n = 0
        self.n_neighbors = _DEFAULT_SIZE
        self.degree = _DEFAULT_DEGREE
        self.ridge = _DEFAULT_RIDGE
        self.scale = 0.0
        self.residuals: NDArray | None = None
        self.spread: NDArray | None = None
        self.global_cov: NDArray | None = None
        self.global_spread: NDArray | None = None
        self.width_x: NDArray | None = None
        self._coefficients: NDArray | None = None
        self._curvatures: NDArray | None = None
        self._factors: NDArray | None = None
        self._tree: cKDTree | None = None
        self._width_tree: cKDTree | None = None
        if case_base is not None:
            self.bind(case_base)

    def adopt(self, other: _Fit) -> None:
        """Take over another fit's settings and width (not its case base)."""
        self.n_neighbors, self.degree, self.ridge = other.n_neighbors, other.degree, other.ridge
        self.scale = other.scale
        if other.residuals is not None:
            assert other.spread is not None and other.width_x is not None
            self.set_width(other.residuals, other.spread, other.width_x)

    def bind(self, case_base: CaseBase) -> None:
        """Standardise on ``case_base``'s cases and search them."""
        self.case_base, self.n = case_base, len(case_base)
        self._tree = None
        self._coefficients = None
        self._curvatures = None
        self._factors = None
        x = np.hstack([case_base.states, case_base.actions])
        self.mean = x.mean(axis=0) if len(x) else np.zeros(x.shape[1])
        std = x.std(axis=0) if len(x) else np.ones(x.shape[1])
        self.std = np.maximum(std, _MIN_STD)
        self.x = x
        self.z = (x - self.mean) / self.std
        self.deltas = case_base.deltas
        self.state_dim = case_base.state_dim
        variance = self.deltas.var(axis=0) if len(x) else np.ones(self.state_dim)
        self.floor = _FLOOR * np.where(variance > 0, variance, 1.0)

    def summary(self) -> dict[str, Any]:
        return {
            "n_neighbors": int(self.n_neighbors),
            "degree": int(self.degree),
            "ridge": float(self.ridge),
            "width_scale": float(self.scale),
        }

    def standardise(self, x: NDArray) -> NDArray:
        return (x - self.mean) / self.std

    # -- the local fits ------------------------------------------------------------------
    def _state_tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.z[:, : self.state_dim])
        return self._tree

    def episodes(self) -> NDArray:
        """A label per case: its episode, recovered from the data, shape (n,).

        Case ``j`` follows case ``i`` when ``j``'s state is ``i``'s next
        state ``s_i + Δs_i`` (to 1e-9 standard deviations); the episodes are
        the chains so linked.  With a single chain, every case is its own
        label (leave-one-out).
        """
        d = self.state_dim
        following = (self.x[:, :d] + self.deltas - self.mean[:d]) / self.std[:d]
        dist, nearest = self._state_tree().query(following)
        linked = np.flatnonzero(dist <= 1e-9 * math.sqrt(d))
        graph = coo_matrix(
            (np.ones(len(linked)), (linked, np.asarray(nearest)[linked])), shape=(self.n, self.n)
        )
        count, labels = connected_components(graph, directed=False)
        if count < 2:
            return np.arange(self.n, dtype=np.intp)
        return np.asarray(labels, dtype=np.intp)

    def neighbours(
        self, rows: NDArray, size: int, groups: NDArray | None = None
    ) -> tuple[NDArray, NDArray, NDArray]:
        """The ``size`` cases nearest each case of ``rows`` in standardised states.

        With ``groups``, the cases of a row's own group (its episode, or
        itself) are left out.  Returns distances, indices and a validity
        mask, each (len(rows), k), nearest first; a row with fewer than
        ``k`` cases outside its group has invalid entries at the end.
        """
        width = min(size, self.n)
        if groups is None:
            if width < 1 or len(rows) == 0:
                empty = np.empty((len(rows), 0))
                return empty, empty.astype(np.intp), empty.astype(bool)
            dist, index = self._state_tree().query(self.z[rows, : self.state_dim], k=width)
            dist, index = dist.reshape(len(rows), width), index.reshape(len(rows), width)
            return dist, index, np.ones(dist.shape, dtype=bool)
        dist = np.zeros((len(rows), width))
        index = np.zeros((len(rows), width), dtype=np.intp)
        valid = np.zeros((len(rows), width), dtype=bool)
        todo = np.arange(len(rows))
        k = min(2 * width + 1, self.n)
        while len(todo) and width > 0:
            r = rows[todo]
            d, i = self._state_tree().query(self.z[r, : self.state_dim], k=k)
            d, i = d.reshape(len(r), k), i.reshape(len(r), k)
            outside = groups[i] != groups[r][:, None]
            enough = (outside.sum(axis=1) >= width) | (k == self.n)
            done = todo[enough]
            # the first `width` cases outside the group, nearest first (a stable sort on "inside")
            order = np.argsort(~outside[enough], axis=1, kind="stable")[:, :width]
            dist[done] = np.take_along_axis(d[enough], order, axis=1)
            index[done] = np.take_along_axis(i[enough], order, axis=1)
            valid[done] = np.take_along_axis(outside[enough], order, axis=1)
            todo = todo[~enough]
            k = min(2 * k, self.n)
        return dist, index, valid

    def local_fits(
        self,
        rows: NDArray,
        size: int,
        degrees: tuple[int, ...],
        ridges: tuple[float, ...],
        near: tuple[NDArray, NDArray, NDArray] | None = None,
    ) -> dict[tuple[int, float], NDArray]:
        """Coefficients of the fit centred at each case of ``rows``, per (degree, ridge).

        Case ``i``'s fit: a tricube-weighted ridge regression of ``Δs`` on
        ``φ(z − z_i)`` (:func:`_features`) over the ``size`` cases nearest
        ``i`` in standardised states (:meth:`neighbours`, or ``near``: at
        least ``size`` of them per row, with their validity), with an
        unpenalised intercept.  One set of products serves every
        degree (degree 1's system is the leading block of degree 2's).
        Returns arrays of shape (len(rows), n_features, state_dim), computed
        in blocks of rows that bound the temporaries.
        """
        d, p = self.state_dim, self.z.shape[1]
        out = {(g, r): np.zeros((len(rows), _n_features(p, g), d)) for g in degrees for r in ridges}
        dist_all, index_all, valid_all = self.neighbours(rows, size) if near is None else near
        k = min(size, dist_all.shape[1])
        if k < 2:
            return out
        top = max(degrees)
        n_features = _n_features(p, top)
        block = max(1, _BLOCK_FLOATS // (k * n_features))
        for start in range(0, len(rows), block):
            r = rows[start : start + block]
            dist = dist_all[start : start + block, :k]
            index = index_all[start : start + block, :k]
            valid = valid_all[start : start + block, :k]
            reach = np.max(np.where(valid, dist, 0.0), axis=1, keepdims=True) * (1.0 + 1e-9) + 1e-12
            weight = ((1.0 - np.clip(dist / reach, 0.0, 1.0) ** 3) ** 3 + 1e-3) * valid
            total = np.maximum(weight.sum(axis=1), 1e-300)
            weight /= total[:, None]
            # the unpenalised intercept is the same as centring on the weighted means
            phi = _features(self.z[index] - self.z[r][:, None, :], top)
            targets = self.deltas[index]
            centred = phi - np.matmul(weight[:, None, :], phi)
            centred_y = targets - np.matmul(weight[:, None, :], targets)
            weighted = np.swapaxes(centred * weight[:, :, None], 1, 2)  # (r, F, k)
            gram = np.matmul(weighted, centred)
            rhs = np.matmul(weighted, centred_y)
            penalty = valid.sum(axis=1) / total
            for g in degrees:
                m = _n_features(p, g)
                diagonal = np.arange(m)
                for ridge in ridges:
                    system = np.array(gram[:, :m, :m])
                    system[:, diagonal, diagonal] += (ridge * penalty + 1e-12)[:, None]
                    try:
                        coef = np.linalg.solve(system, rhs[:, :m])
                    except np.linalg.LinAlgError:
                        coef = np.matmul(np.linalg.pinv(system, hermitian=True), rhs[:, :m])
                    out[g, ridge][start : start + block] = coef
        return out

    def loo_candidates(
        self,
        qi: NDArray,
        ci: NDArray,
        coefficients: NDArray,
        rows: NDArray,
        phi: NDArray | None = None,
    ) -> NDArray:
        """Left-out predictions ``Δs_c − φ(z_c − z_q) C_q`` of the pairs of queries in ``rows``.

        ``coefficients[j]``: the fit of case ``rows[j]`` (its episode left out);
        ``phi``: the features of those pairs, in order, at least as many
        columns as the coefficients have rows (computed when None).
        Returns (n_pairs, state_dim), NaN for pairs of other queries.
        """
        out = np.full((len(qi), self.state_dim), np.nan)
        position = np.full(self.n, -1, dtype=np.intp)
        position[rows] = np.arange(len(rows))
        pairs = np.flatnonzero(position[qi] >= 0)
        q, c = qi[pairs], ci[pairs]
        m = coefficients.shape[1]
        if phi is None:
            phi = _features(self.z[c] - self.z[q], 1 if m == self.z.shape[1] else 2)
        out[pairs] = self.deltas[c] - _apply(phi[:, :m], coefficients, position[q])
        return out

    def coefficients(self) -> NDArray:
        """Every case's fit at the settings in use, fitted on first use."""
        if self._coefficients is None:
            rows = np.arange(self.n, dtype=np.intp)
            fits = self.local_fits(rows, self.n_neighbors, (self.degree,), (self.ridge,))
            self._coefficients = fits[self.degree, self.ridge]
        return self._coefficients

    def anchors(self, z_query: NDArray) -> NDArray:
        """The case nearest each standardised query in standardised states, shape (n_queries,)."""
        _, nearest = self._state_tree().query(z_query[:, : self.state_dim])
        return np.asarray(nearest, dtype=np.intp).reshape(len(z_query))

    def adapt(self, queries: NDArray, owner: NDArray, x_cases: NDArray, deltas: NDArray) -> NDArray:
        """``Δs_c − φ(z_c − z_q) C_q``, ``C_q`` the query's polynomial (:meth:`query_fits`).

        ``queries`` (r, n_regressors) in data units, ``owner`` (n,) each
        case's query row, ``x_cases`` (n, n_regressors) and ``deltas`` (n,
        state_dim) the cases'.
        """
        if self.n < 3:
            return deltas
        z_query = self.standardise(queries)
        phi = _features(self.standardise(x_cases) - z_query[owner], self.degree)
        return deltas - _apply(phi, self.query_fits(z_query), owner)

    def query_fits(self, z_query: NDArray) -> NDArray:
        """The fits of the ``_ANCHORS`` cases nearest each query, centred at it and averaged.

        A fit centred at case ``a``, ``f_a(z) = φ(z − z_a) C_a``, is the
        same polynomial as ``φ(z − z_q) C'_a`` plus a constant: the
        quadratic terms stay, the linear ones move by ``2 S_a δ`` (``δ =
        z_q − z_a``, ``S_a`` the symmetric matrix of the quadratic terms,
        :meth:`curvatures`).  Returns (n_queries, n_features, state_dim).
        """
        k = min(_ANCHORS, self.n)
        _, near = self._state_tree().query(z_query[:, : self.state_dim], k=k)
        near = np.asarray(near, dtype=np.intp).reshape(len(z_query), k)
        out = np.asarray(self.coefficients()[near].mean(axis=1))
        if self.degree == 2:
            p, d = self.z.shape[1], self.state_dim
            delta = z_query[:, None, :] - self.z[near]  # (r, k, p)
            moved = np.matmul(
                self.curvatures()[near].reshape(-1, p * d, p), delta.reshape(-1, p, 1)
            )
            out[:, :p] += moved.reshape(len(z_query), k, p, d).sum(axis=1) / k
        return out

    def curvatures(self) -> NDArray:
        """``2 S_a`` of every case's quadratic fit, on first use.

        Shape (n, p * state_dim, p), row ``(i, k)`` and column ``j`` the
        entry ``(i, j)`` for output ``k``: laid out for one stacked product.
        """
        if self._curvatures is None:
            p = self.z.shape[1]
            first, second = np.triu_indices(p)
            term = np.zeros((p, p), dtype=np.intp)
            term[first, second] = term[second, first] = np.arange(len(first))
            double = np.where(np.eye(p, dtype=bool), 2.0, 1.0)[None, :, :, None]
            quadratic = self.coefficients()[:, p + term.ravel()]
            curvatures = quadratic.reshape(self.n, p, p, self.state_dim) * double
            self._curvatures = np.ascontiguousarray(curvatures.transpose(0, 1, 3, 2)).reshape(
                self.n, p * self.state_dim, p
            )
        return self._curvatures

    # -- the width --------------------------------------------------------------------------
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
        self.set_width(residuals[has], spread[has], self.x[has])

    def set_width(self, residuals: NDArray, spread: NDArray, width_x: NDArray) -> None:
        self.residuals, self.spread, self.width_x = residuals, spread, width_x
        m = max(len(residuals), 1)
        self.global_cov = residuals.T @ residuals / m
        self.global_spread = spread.sum(axis=0) / m
        self._width_tree = None
        self._factors = None

    def _width_search(self) -> cKDTree:
        if self._width_tree is None:
            assert self.width_x is not None
            self._width_tree = cKDTree(self.standardise(self.width_x))
        return self._width_tree

    def kernel_covariances(self, x: NDArray, params: Any, exclude_self: bool = False) -> NDArray:
        """The kernel covariance at each row of ``x`` (unscaled), (len(x), d, d)."""
        assert self.residuals is not None and self.spread is not None
        assert self.global_cov is not None and self.global_spread is not None
        if params.width == "global" or len(self.residuals) < 2:
            cov = np.broadcast_to(
                self.global_cov - self.global_spread, (len(x), *self.global_cov.shape)
            )
        else:
            m = min(params.width_neighbors, len(self.residuals) - int(exclude_self))
            extra = int(exclude_self)
            _, index = self._width_search().query(self.standardise(x), k=m + extra)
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

    def kernel_factors(
        self, x: NDArray, params: Any, exclude_self: bool = False, scale: float | None = None
    ) -> NDArray:
        """Cholesky factors of the scaled kernels at each row of ``x``, (len(x), d, d)."""
        factor = self.scale if scale is None else scale
        cov = factor**2 * self.kernel_covariances(x, params, exclude_self)
        cov = cov + np.diag(self.floor)
        return np.asarray(np.linalg.cholesky(cov))

    def kernel_scales(self, x: NDArray, params: Any) -> NDArray:
        """The kernels of queries ``x``: each that of its anchor (:meth:`anchors`).

        Every case's kernel (the width at its own ``(s, a)``) is computed
        once, on first use, and looked up.
        """
        if self._factors is None:
            self._factors = self.kernel_factors(self.x, params)
        return np.asarray(self._factors[self.anchors(self.standardise(x))])

    def loo_coverages(
        self, pred: NDArray, qi: NDArray, scales: NDArray, params: Any, level: float
    ) -> NDArray:
        """Left-out coverage of the central ``level`` region for each kernel scale, (len(scales),).

        Case ``q``'s mixture: its left-out candidates ``pred`` (equal
        weights) with the kernel at ``q`` (its own residual left out),
        scaled; it covers ``Δs_q`` along a dimension when the marginal
        distribution function there lies within ``(1 ± level) / 2``.
        Averaged over dimensions and cases.
        """
        cases, owner, counts = np.unique(qi, return_inverse=True, return_counts=True)
        cov = self.kernel_covariances(self.x[cases], params, exclude_self=True)
        variance = np.diagonal(cov, axis1=1, axis2=2)  # (cases, d)
        gap = self.deltas[qi] - pred  # (pairs, d)
        weight = 1.0 / counts[owner]
        low, high = 0.5 * (1.0 - level), 0.5 * (1.0 + level)
        out = np.empty(len(scales))
        for i, scale in enumerate(scales):
            sd = np.sqrt(scale**2 * variance + self.floor)[owner]
            cdf = np.zeros((len(cases), self.state_dim))
            np.add.at(cdf, owner, weight[:, None] * ndtr(gap / sd))
            out[i] = float(((cdf >= low) & (cdf <= high)).mean())
        return out


def _n_features(n_regressors: int, degree: int) -> int:
    """Columns of :func:`_features`: the regressors, and with degree 2 their products."""
    return n_regressors if degree == 1 else n_regressors + n_regressors * (n_regressors + 1) // 2


def _features(z: NDArray, degree: int) -> NDArray:
    """``φ(z)``: ``z`` (degree 1), or ``z`` and its products ``z_i z_j`` (i <= j) (degree 2).

    ``z`` of shape (..., n_regressors); returns (..., :func:`_n_features`).
    """
    if degree == 1:
        return z
    p = z.shape[-1]
    out = np.empty((*z.shape[:-1], _n_features(p, degree)))
    out[..., :p] = z
    column = p
    for i in range(p):
        np.multiply(z[..., i : i + 1], z[..., i:], out=out[..., column : column + p - i])
        column += p - i
    return out


def _apply(phi: NDArray, coefficients: NDArray, group: NDArray) -> NDArray:
    """``phi[n] @ coefficients[group[n]]`` for every row n.

    The rows of one group go through one matrix product, the groups of one
    size through one stacked product (in blocks bounding the temporaries),
    so a row's value depends on its group alone: a query's candidates get
    the same numbers in a batch as on their own.

    Parameters
    ----------
    phi : ndarray of shape (n, n_features)
    coefficients : ndarray of shape (n_groups, n_features, state_dim)
    group : ndarray of intp, shape (n,)

    Returns
    -------
    ndarray of shape (n, state_dim)
    """
    n, n_features = phi.shape
    out = np.empty((n, coefficients.shape[2]))
    if n == 0:
        return out
    in_order = bool(np.all(group[1:] >= group[:-1]))
    order = np.arange(n) if in_order else np.argsort(group, kind="stable")
    ordered = group if in_order else group[order]
    starts = np.flatnonzero(np.concatenate([[True], ordered[1:] != ordered[:-1]]))
    sizes = np.diff(np.append(starts, n))
    if in_order and np.all(sizes == sizes[0]):  # one size, in order: a view, no gather
        size = int(sizes[0])
        stacked = phi.reshape(len(starts), size, n_features)
        block = max(1, _BLOCK_FLOATS // (size * n_features))
        for first in range(0, len(starts), block):
            last = first + block
            out[first * size : last * size] = np.matmul(
                stacked[first:last], coefficients[ordered[starts[first:last]]]
            ).reshape(-1, out.shape[1])
        return out
    for size in np.unique(sizes):
        runs = starts[sizes == size]
        block = max(1, _BLOCK_FLOATS // (int(size) * n_features))
        for first in range(0, len(runs), block):
            run = runs[first : first + block]
            rows = order[run[:, None] + np.arange(size)]  # (runs, size)
            out[rows] = np.matmul(phi[rows], coefficients[ordered[run]])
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
