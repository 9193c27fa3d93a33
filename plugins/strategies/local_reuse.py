"""Built-in reuse strategy ``local_linear``: an action-distance threshold and a local linear fit.

For actions that are not state displacements (a torque, a joint increment)
the paper's cosine reuse has two problems: the direction of a 1-D torque
carries almost no information (every positive torque is "similar"), and a
case's own state change ``Δs_c`` says nothing about what a *different*
action would do in its state.  :class:`LocalLinearReuse` keeps the retrieved
cases whose action lies within ``max_distance`` of the query action (in
units of ``action_scale``) and adapts each case's state change to the query
action with a local Jacobian,

    Δs(a) = Δs_c + J_c (a - a_c),

and, with ``state_offset`` (the default when the fit has state features), at
the query state too,

    Δs(s, a) = Δs_c + J_c (a - a_c) + K_c (s - s_c),

where ``J_c`` (state_dim × action_dim) and ``K_c`` (state_dim ×
state_dim) are the action and state parts of a ridge
regression of ``Δs`` on ``(s, a)`` over the ``n_neighbors`` cases nearest to
case ``c`` in standardised ``(s, a)`` (CASSL's local regression, as a CBR
adaptation step).  Regressing on the state too keeps the action slope from
absorbing how ``Δs`` varies across the neighbourhood's states.

The Jacobians are computed from the case base and cached by the strategy:
all of them again whenever the case base has grown by ``refresh`` (a
fraction) since the last full fit, and those of cases added in between on
first use, against the case base of that moment.  A model therefore gets
the same predictions for the same sequence of experiences and queries, and
a batch query the same as its single queries.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, field_validator

from casml.errors import ConfigError, ConfigIssue
from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.strategies import Strategy

__all__ = ["LocalLinearReuse"]

_MIN_STD = 1e-12


class LocalLinearReuse(Strategy):
    """Reuse cases whose action is near the query's; adapt ``Δs`` by a local Jacobian.

    Similar means ``‖(a_c - a) / action_scale‖ <= max_distance`` (every
    retrieved case when ``max_distance`` is None).  A reused case ``c``
    predicts ``Δs_c + J_c (a - a_c) + K_c (s - s_c)``
    (``adaptation="local_linear"``; without the last term when
    ``state_offset`` is false or the local fit has no state features), or
    its own ``Δs_c`` (``"none"``), see the module docstring.

    Parameters
    ----------
    params : LocalLinearReuse.Params, optional
        The parameters as a ready model, positional only (or keywords, not both).
    **kwargs
        The fields of ``LocalLinearReuse.Params``, validated at construction;
        an invalid value raises ``casml.ConfigError`` naming ``reuse.<field>``.

        max_distance : float or None, default=None
            Largest scaled Euclidean distance between a case's action and the
            query action; None: no threshold.
        action_scale : None or list of float, default=None
            Divides each action dimension before the distance (one positive
            number per action dimension); None: the actions' own units.
        adaptation : {"local_linear", "none"}, default="local_linear"
            How a reused case's state change is adapted to the query action.
        state_offset : bool or None, default=None
            Also adapt it to the query state, ``+ K_c (s - s_c)`` with
            ``K_c`` the state part of the local fit (:meth:`adapt_at`); True
            needs ``features="state_action"``; None: whenever the features
            include the state.
        features : {"state_action", "action"}, default="state_action"
            The regressors of the local fit besides the intercept: the case
            states and actions, or the actions only.
        n_neighbors : int, default=12
            Cases in each local fit (the case itself included).
        ridge : float, default=1e-3
            Ridge penalty of the local fit per neighbour, on standardised
            regressors (the intercept is not penalised).
        refresh : float, default=0.1
            Refit every Jacobian when the case base has grown by this fraction
            since the last full fit.

    Attributes
    ----------
    n_refits_ : int
        Full fits of the Jacobians so far (after the first adapted query).

    Examples
    --------
    >>> import numpy as np, casml
    >>> from casml.plugins.strategies.local_reuse import LocalLinearReuse
    >>> rng = np.random.default_rng(0)
    >>> S = rng.uniform(-1, 1, (200, 2)); A = rng.uniform(-1, 1, (200, 1))
    >>> episodes = [casml.Trajectory(np.stack([s, s + 0.1 * a[0] * np.ones(2)]), a[None])
    ...             for s, a in zip(S, A)]
    >>> model = casml.CASML(retrieval={"name": "knn", "k": 5}, reuse=LocalLinearReuse(),
    ...                     retention={"name": "casml", "tau": 0.0, "sigma": 0.0}).fit(episodes)
    >>> succ = model.successors(np.zeros(2), np.array([0.5]))
    >>> np.allclose(succ.states, 0.05, atol=2e-4)  # Δs = 0.1 a; the ridge (1e-3) shrinks a little
    True
    """

    kind = "reuse"
    name = "local_linear"

    class Params(strategies.Params):
        max_distance: float | None = Field(
            None,
            gt=0,
            allow_inf_nan=False,
            description="Largest Euclidean distance between a case's action and the query "
            "action, in units of action_scale (> 0); null: every retrieved case is reused.",
        )
        action_scale: tuple[float, ...] | None = Field(
            None,
            description="Divides each action dimension before the distance: a list of "
            "positive numbers, one per action dimension; null: the actions' own units.",
        )
        adaptation: Literal["local_linear", "none"] = Field(
            "local_linear",
            description="'local_linear': a case predicts Δs_c + J_c (a - a_c), J_c the action "
            "Jacobian of a local ridge fit of Δs around the case; 'none': its own Δs_c.",
        )
        state_offset: bool | None = Field(
            None,
            description="Also adapt a case to the query state: Δs_c + J_c (a - a_c) + "
            "K_c (s - s_c), K_c the state part of the same local fit (the local regression "
            "evaluated at the query; true needs features: state_action); null: whenever "
            "features is state_action.",
        )
        features: Literal["state_action", "action"] = Field(
            "state_action",
            description="Regressors of the local fit besides the intercept: 'state_action' "
            "(the case states and actions) or 'action' (the actions only).",
        )
        n_neighbors: int = Field(
            12, ge=2, description="Cases in each local fit, the case itself included (>= 2)."
        )
        neighborhood: Literal["state", "state_action"] = Field(
            "state",
            description="Where a case's local fit finds its n_neighbors nearest cases: in "
            "standardised (s, a), or in standardised s only (neighbours that tried other "
            "actions in similar states, which identify the action's effect better when the "
            "data come from a policy).",
        )
        prior: Literal["zero", "global"] = Field(
            "zero",
            description="What the ridge penalty shrinks the local slopes towards: 'zero', or "
            "'global' (the slopes of one linear fit of Δs on (s, a) over the whole case base).",
        )
        ridge: float = Field(
            1e-3,
            ge=0,
            allow_inf_nan=False,
            description="Ridge penalty of the local fit per neighbour, on standardised "
            "regressors (>= 0; the intercept is not penalised).",
        )
        refresh: float = Field(
            0.1,
            ge=0,
            allow_inf_nan=False,
            description="Refit every Jacobian when the case base has grown by this fraction "
            "(>= 0) since the last full fit; new cases get theirs on first use in between.",
        )

        @field_validator("action_scale", mode="before")
        @classmethod
        def _scale_form(cls, value: Any) -> Any:
            if value is None:
                return None
            expected = "expected null or a list of positive numbers, one per action dimension"
            if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
                raise ValueError(expected)
            values = list(value)
            if not values:
                raise ValueError(f"{expected}, got an empty list")
            for i, item in enumerate(values):
                number = not isinstance(item, bool | np.bool_) and isinstance(
                    item, int | float | np.integer | np.floating
                )
                if not number or not math.isfinite(item) or item <= 0:
                    raise ValueError(f"{expected}; entry {i} is {item!r}")
            return tuple(float(item) for item in values)

    params: Params

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        self._cache: _JacobianCache | None = None
        self.n_refits_ = 0

    # -- dimensions ---------------------------------------------------------------------
    def validate_dimensions(self, state_dim: int, action_dim: int) -> None:
        """Refuse an ``action_scale`` of another length, a ``state_offset`` without state features.

        Parameters
        ----------
        state_dim : int
            Dimension of a state.
        action_dim : int
            Dimension of an action.

        Raises
        ------
        casml.ConfigError
            Naming ``reuse.action_scale`` and both lengths, or
            ``reuse.state_offset`` without ``features: state_action``.
        """
        if self.params.state_offset is True and self.params.features != "state_action":
            raise ConfigError(
                [
                    ConfigIssue(
                        "reuse.state_offset",
                        "needs features: state_action (the state slopes come from the local "
                        f"fit on states and actions), got features: {self.params.features}",
                    )
                ]
            )
        scale = self.params.action_scale
        if scale is not None and len(scale) != action_dim:
            raise ConfigError(
                [
                    ConfigIssue(
                        "reuse.action_scale",
                        f"expected one scale per action dimension ({action_dim}), got {len(scale)}",
                    )
                ]
            )

    # -- similarity ---------------------------------------------------------------------
    def _sq_distance(self, case_actions: NDArray, actions: NDArray) -> NDArray:
        """Scaled squared distances, summed dimension by dimension (one order on every path)."""
        scale = self.params.action_scale
        diff = case_actions - actions
        if scale is not None:
            diff = diff / np.asarray(scale)
        total = diff[..., 0] * diff[..., 0]
        for j in range(1, diff.shape[-1]):
            total = total + diff[..., j] * diff[..., j]
        return total

    def similar(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """Mask of the ``cases`` whose action is within ``max_distance`` of ``actions``.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.
        cases : ndarray of intp, shape (n,)
            Indices of the retrieved cases.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            One query action for all cases, or one per case.

        Returns
        -------
        ndarray of bool, shape (n,)
            True where the scaled distance is at most ``max_distance`` (every
            case when it is None).
        """
        limit = self.params.max_distance
        if limit is None:
            return np.ones(len(cases), dtype=bool)
        case_actions = case_base.take("actions", cases)
        query = np.asarray(actions, dtype=float)
        return self._sq_distance(case_actions, query) <= limit * limit

    def similar_mask(self, case_base: CaseBase, actions: NDArray) -> NDArray:
        """Dense form of :meth:`similar`: every query action against every case.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.
        actions : ndarray of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        ndarray of bool, shape (n_queries, n_cases)
            Entry ``[q, c]`` as :meth:`similar` judges case c for query q.
        """
        query = np.asarray(actions, dtype=float)
        n_cases = len(case_base)
        limit = self.params.max_distance
        if limit is None:
            return np.ones((len(query), n_cases), dtype=bool)
        case_actions = case_base.actions
        mask = np.empty((len(query), n_cases), dtype=bool)
        rows = max(1, (1 << 16) // max(n_cases, 1))
        for start in range(0, len(query), rows):
            block = query[start : start + rows, None, :]
            mask[start : start + rows] = self._sq_distance(case_actions[None], block) <= limit**2
        return mask

    # -- adaptation ---------------------------------------------------------------------
    def adapt(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """State changes the ``cases`` predict for ``actions``: ``Δs_c + J_c (a - a_c)``.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.
        cases : ndarray of intp, shape (n,)
            Indices of the reused cases.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            One query action for all cases, or one per case.

        Returns
        -------
        ndarray of shape (n, state_dim)
            In state units; ``Δs_c`` with ``adaptation="none"``.
        """
        deltas = case_base.take("deltas", cases)
        if self.params.adaptation == "none" or len(cases) == 0:
            return deltas
        jacobians = self._jacobians(case_base, cases)  # (n, state_dim, action_dim)
        _add_linear(deltas, jacobians, actions, case_base.take("actions", cases))
        return deltas

    def adapt_at(
        self, case_base: CaseBase, cases: NDArray, states: NDArray, actions: NDArray
    ) -> NDArray:
        """State changes the ``cases`` predict at query states and actions.

        ``Δs_c + J_c (a - a_c) + K_c (s - s_c)`` with ``state_offset``
        (the local regression evaluated at the query), else :meth:`adapt`.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.
        cases : ndarray of intp, shape (n,)
            Indices of the reused cases.
        states : ndarray of shape (state_dim,) or (n, state_dim)
            One query state for all cases, or one per case.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            One query action for all cases, or one per case.

        Returns
        -------
        ndarray of shape (n, state_dim)
            In state units.
        """
        deltas = self.adapt(case_base, cases, actions)
        if not self.offsets_state or self.params.adaptation == "none" or len(cases) == 0:
            return deltas
        state_jacobians = self._state_jacobians(case_base, cases)  # (n, state_dim, state_dim)
        _add_linear(deltas, state_jacobians, states, case_base.take("states", cases))
        return deltas

    @property
    def offsets_state(self) -> bool:
        """Whether :meth:`adapt_at` adds ``K_c (s - s_c)`` (``state_offset``, resolved)."""
        offset = self.params.state_offset
        return self.params.features == "state_action" if offset is None else offset

    def jacobians(self, case_base: CaseBase) -> NDArray:
        """The local action Jacobians of every case, as :meth:`adapt` uses them.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.

        Returns
        -------
        ndarray of shape (n_cases, state_dim, action_dim)
            ``J_c``, in state units per action unit.
        """
        return self._jacobians(case_base, np.arange(len(case_base), dtype=np.intp))

    def _jacobians(self, case_base: CaseBase, cases: NDArray) -> NDArray:
        cache = self._cache
        n = len(case_base)
        if cache is not None and cache.case_base is None and n >= cache.n_done:
            cache.case_base = weakref.ref(case_base)  # restored by set_state: bind it
        if (
            cache is None
            or cache.case_base is None
            or cache.case_base() is not case_base
            or n < cache.n_done
        ):
            cache = self._cache = self._full_fit(case_base)
        elif n > cache.n_done:
            if n >= cache.n_full * (1.0 + self.params.refresh):
                cache = self._cache = self._full_fit(case_base)
            else:
                cache.extend(case_base, self)
        return cache.values[cases]

    def _state_jacobians(self, case_base: CaseBase, cases: NDArray) -> NDArray:
        self._jacobians(case_base, cases[:0])  # bring the cache up to date
        assert self._cache is not None
        return self._cache.state_values[cases]

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The Jacobians fitted so far, for a saved model.

        They depend on when each case was fitted (a case fitted before a
        later full refit keeps the standardisation of its time), so they are
        saved rather than refitted: a loaded model adapts bit for bit as
        the saved one would.

        Returns
        -------
        meta : dict
            ``n_refits``, and ``n_full`` / ``n_done`` (cases at the last full
            fit, cases fitted) when Jacobians have been fitted.
        arrays : dict of str to ndarray
            ``jacobians`` (n_done, state_dim, action_dim), ``state_jacobians``
            (n_done, state_dim, state_dim), ``prior``
            (1 + n_regressors, state_dim) and the standardisation
            ``s_mean``, ``s_std`` (state_dim,), ``a_mean``, ``a_std``
            (action_dim,); empty before the first adapted query.
        """
        cache = self._cache
        meta: dict[str, Any] = {"n_refits": int(self.n_refits_)}
        if cache is None:
            return meta, {}
        meta.update(n_full=int(cache.n_full), n_done=int(cache.n_done))
        arrays = {
            "jacobians": cache.values[: cache.n_done],
            "state_jacobians": cache.state_values[: cache.n_done],
            "prior": cache.prior,
            "s_mean": cache.s_mean,
            "s_std": cache.s_std,
            "a_mean": cache.a_mean,
            "a_std": cache.a_std,
        }
        return meta, arrays

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore what :meth:`get_state` returned.

        The Jacobians are bound to the first case base they are used with
        (the loaded model's), provided it has at least ``n_done`` cases.

        Parameters
        ----------
        meta : dict
            As :meth:`get_state` returns it.
        arrays : dict of str to ndarray
            As :meth:`get_state` returns them.
        """
        self.n_refits_ = int(meta["n_refits"])
        if "n_done" not in meta:
            self._cache = None
            return
        cache = _JacobianCache(
            None, arrays["s_mean"], arrays["s_std"], arrays["a_mean"], arrays["a_std"]
        )
        cache.n_full, cache.n_done = int(meta["n_full"]), int(meta["n_done"])
        cache.values, cache.prior = arrays["jacobians"].copy(), arrays["prior"].copy()
        cache.state_values = arrays["state_jacobians"].copy()
        self._cache = cache

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = None  # fitted from a case base; refitted on first use
        return state

    def _full_fit(self, case_base: CaseBase) -> _JacobianCache:
        self.n_refits_ += 1
        states, actions = case_base.states, case_base.actions
        s_mean, a_mean = states.mean(axis=0), actions.mean(axis=0)
        s_std = np.maximum(states.std(axis=0), _MIN_STD)
        a_std = np.maximum(actions.std(axis=0), _MIN_STD)
        cache = _JacobianCache(case_base, s_mean, s_std, a_mean, a_std)
        n_regressors = (case_base.state_dim if self.params.features == "state_action" else 0) + (
            case_base.action_dim
        )
        cache.prior = np.zeros((1 + n_regressors, case_base.state_dim))
        if self.params.prior == "global" and len(case_base) > n_regressors + 1:
            x = cache.regressors(states, actions, self.params.features)
            design = np.concatenate([np.ones((len(x), 1)), x], axis=1)
            coef = np.linalg.lstsq(design, case_base.deltas, rcond=None)[0]
            cache.prior[1:] = coef[1:]
        cache.extend(case_base, self)
        return cache

    def _local_fit(
        self, case_base: CaseBase, cache: _JacobianCache, rows: NDArray
    ) -> tuple[NDArray, NDArray]:
        """Action and state Jacobians of the cases ``rows`` from their nearest cases.

        Shapes (len(rows), state_dim, action_dim) and (len(rows), state_dim,
        state_dim); the state part is zero without state features.
        """
        p = self.params
        states, actions = case_base.states, case_base.actions
        k = min(p.n_neighbors, len(states))
        ds, da = case_base.state_dim, case_base.action_dim
        if k < 2:
            return np.zeros((len(rows), ds, da)), np.zeros((len(rows), ds, ds))
        where = cache.regressors(
            states, actions, "state" if p.neighborhood == "state" else "state_action"
        )
        neighbours = _nearest(where, where[rows], k)  # (n_rows, k), the case itself among them
        z_all = cache.regressors(states, actions, p.features)
        x = z_all[neighbours] - z_all[rows][:, None, :]  # (n_rows, k, n_regressors)
        design = np.concatenate([np.ones((*x.shape[:2], 1)), x], axis=2)
        gram = np.einsum("rkf,rkg->rfg", design, design)
        penalty = p.ridge * k * np.eye(design.shape[2])
        penalty[0, 0] = 0.0
        gram += penalty + 1e-12 * np.eye(design.shape[2])
        rhs = np.einsum("rkf,rkd->rfd", design, case_base.deltas[neighbours])
        rhs += (penalty @ cache.prior)[None]  # shrink towards the prior slopes
        try:
            coef = np.linalg.solve(gram, rhs)  # (n_rows, n_regressors + 1, state_dim)
        except np.linalg.LinAlgError:
            pairs = zip(gram, rhs, strict=True)
            coef = np.stack([np.linalg.lstsq(g, r, rcond=None)[0] for g, r in pairs])
        slope = coef[:, 1 + (ds if p.features == "state_action" else 0) :, :]  # (r, da, ds)
        action_part = np.transpose(slope / cache.a_std[None, :, None], (0, 2, 1)).copy()
        if p.features != "state_action":
            return action_part, np.zeros((len(rows), ds, ds))
        state_slope = coef[:, 1 : 1 + ds, :] / cache.s_std[None, :, None]  # (r, ds_in, ds_out)
        return action_part, np.transpose(state_slope, (0, 2, 1)).copy()


class _JacobianCache:
    """Jacobians of one case base: the standardisation of the last full fit, rows done."""

    def __init__(
        self,
        case_base: CaseBase | None,
        s_mean: NDArray,
        s_std: NDArray,
        a_mean: NDArray,
        a_std: NDArray,
    ) -> None:
        # None: restored from a saved model, bound to the first case base it serves
        self.case_base = None if case_base is None else weakref.ref(case_base)
        self.s_mean, self.s_std, self.a_mean, self.a_std = s_mean, s_std, a_mean, a_std
        ds, da = len(s_mean), len(a_mean)
        self.n_full = 0 if case_base is None else len(case_base)
        self.n_done = 0
        self.values = np.zeros((0, ds, da))
        self.state_values = np.zeros((0, ds, ds))
        self.prior = np.zeros((0, ds))

    def regressors(self, states: NDArray, actions: NDArray, which: str) -> NDArray:
        """Standardised (s, a) ("state_action"), a ("action") or s ("state")."""
        if which == "state":
            return (states - self.s_mean) / self.s_std
        za = (actions - self.a_mean) / self.a_std
        if which == "action":
            return za
        return np.concatenate([(states - self.s_mean) / self.s_std, za], axis=1)

    def extend(self, case_base: CaseBase, owner: LocalLinearReuse) -> None:
        n = len(case_base)
        rows = np.arange(self.n_done, n, dtype=np.intp)
        new, new_state = owner._local_fit(case_base, self, rows)
        ds = case_base.state_dim
        values = np.empty((n, ds, case_base.action_dim))
        values[: self.n_done] = self.values[: self.n_done]
        values[self.n_done :] = new
        state_values = np.empty((n, ds, ds))
        state_values[: self.n_done] = self.state_values[: self.n_done]
        state_values[self.n_done :] = new_state
        self.values, self.state_values, self.n_done = values, state_values, n


def _add_linear(deltas: NDArray, jacobians: NDArray, query: NDArray, at_case: NDArray) -> None:
    """``deltas += J (query - at_case)`` per case, in place, summed in dimension order.

    ``jacobians`` (n, state_dim, m), ``at_case`` (n, m), ``query`` (m,) shared or (n, m);
    summing one input dimension at a time gives both forms the same bits.
    """
    diff = np.broadcast_to(np.asarray(query, dtype=float) - at_case, at_case.shape)
    for j in range(diff.shape[1]):
        deltas += jacobians[:, :, j] * diff[:, j, None]


def _nearest(points: NDArray, queries: NDArray, k: int) -> NDArray:
    """Indices of the ``k`` nearest ``points`` of each query, nearest first, ties by index."""
    if len(queries) * len(points) <= 4_000_000:
        d2 = ((queries[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
        part = np.argpartition(d2, k - 1, axis=1)[:, :k]
        order = np.lexsort((part, np.take_along_axis(d2, part, axis=1)), axis=1)
        return np.take_along_axis(part, order, axis=1)
    from scipy.spatial import cKDTree

    _, index = cKDTree(points).query(queries, k=k)
    return np.asarray(index, dtype=np.intp).reshape(len(queries), k)
