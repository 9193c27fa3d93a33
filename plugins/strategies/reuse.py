"""Built-in reuse strategy: ``cosine`` similarity of actions."""

from __future__ import annotations

import functools
import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml.errors import ConfigError, ConfigIssue
from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.strategies import Strategy

__all__ = ["CosineReuse"]


class CosineReuse(Strategy):
    """Keep the retrieved cases whose action is cosine-similar to the query action.

    Similar means ``cos(a_c, a) >= rho``.  Two zero vectors are similar
    (cos = 1 by convention: doing nothing is like doing nothing); a zero and
    a non-zero vector are never similar, whatever ``rho``.  The cosine is the
    dot product of the two unit vectors, set to exactly ``±1`` within
    rounding (about 1e-14) of ``±1``: an identical action (of norm 1e-150 to
    1e150, where its squared norm neither underflows nor overflows) has
    cosine 1, so ``rho = 1`` accepts it, and an opposite one has cosine -1.
    Every path judges a pair by the same cosine, bit for bit: the case's
    cached unit action against the query's, one function computing the
    query's, one summation order for the dot product (:meth:`similar_mask`
    takes a BLAS shortcut only for the pairs clearly on one side of ``rho``).

    A reused case predicts its own state change ``Δs_c`` (the paper).  With
    ``adaptation="action_offset"`` it predicts ``Δs_c + (a - a_c)`` instead:
    the case's deviation from its command, ``Δs_c - a_c``, carried over to the
    new command.  That is the CBR *reuse* step proper (adapting a retrieved
    solution to the new problem), and it is meaningful where an action is a
    commanded state change in the state's units, as the Nao arm's Cartesian
    displacements are; it then needs ``action_dim == state_dim``.

    Parameters
    ----------
    params : CosineReuse.Params, optional
        The parameters as a ready model, positional only.  Another
        model is re-validated from its fields; leave it out to pass the
        parameters by keyword instead (not both: ``TypeError``).
    **kwargs
        The fields of ``CosineReuse.Params``, validated at construction; an
        invalid value raises ``casml.ConfigError`` naming ``reuse.<field>``.

        rho : float, default=0.97
            Threshold in [-1, 1] (the paper: 0.97, and 0.95 for unseen policies).
        adaptation : {"none", "action_offset"}, default="none"
            How a reused case's state change is adapted to the query action.
    """

    kind = "reuse"
    name = "cosine"
    # a tag (casml.learner.retention_batch): whether a case is similar and what it predicts
    # depend on that case and the query alone
    pairwise = True

    class Params(strategies.Params):
        rho: float = Field(
            0.97,
            ge=-1.0,
            le=1.0,
            allow_inf_nan=False,
            description="Cosine-similarity threshold in [-1, 1] (unitless).",
        )
        adaptation: Literal["none", "action_offset"] = Field(
            "none",
            description="'none': a case predicts its own state change (the paper); "
            "'action_offset': Δs_c + (a - a_c), for actions that are commanded state "
            "changes (needs action_dim == state_dim).",
        )

    params: Params  # the model above, so that type checkers know its fields

    def validate_dimensions(self, state_dim: int, action_dim: int) -> None:
        """Refuse ``action_offset`` when actions and states differ in dimension.

        ``action_offset`` adds action differences to state changes, which only
        makes sense when both live in one space.

        Parameters
        ----------
        state_dim : int
            Dimension of a state.
        action_dim : int
            Dimension of an action.

        Raises
        ------
        casml.ConfigError
            Naming ``reuse.adaptation``, for ``action_offset`` with
            ``action_dim != state_dim``.
        """
        if self.params.adaptation == "action_offset" and state_dim != action_dim:
            raise ConfigError(
                [
                    ConfigIssue(
                        "reuse.adaptation",
                        "'action_offset' adds action differences to state changes, so it "
                        f"needs action_dim == state_dim; got {action_dim} and {state_dim}",
                    )
                ]
            )

    def adapt(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """State changes the ``cases`` predict for ``actions``.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases.
        cases : ndarray of intp, shape (n,)
            Indices of the reused cases.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            One query action for all cases, or one per case.  Unused with
            ``adaptation="none"``.

        Returns
        -------
        ndarray of shape (n, state_dim)
            ``Δs_c`` (``"none"``) or ``Δs_c + (a - a_c)`` (``"action_offset"``),
            in state units.
        """
        deltas = case_base.take("deltas", cases)
        if self.params.adaptation == "none":
            return deltas
        return deltas + (actions - case_base.take("actions", cases))

    def similar(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """Mask of the ``cases`` whose action is cosine-similar to ``actions``.

        A (case, query) pair is judged the same way, from the same cosine, in
        this method's two forms and in :meth:`similar_mask`.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases; their cached unit actions make each cosine one dot product.
        cases : ndarray of intp, shape (n,)
            Indices of the retrieved cases.
        actions : ndarray of shape (action_dim,) or (n, action_dim)
            One query action for all cases, or one per case.

        Returns
        -------
        ndarray of bool, shape (n,)
            True where ``cos(a_c, a) >= rho`` (zero against zero counts as similar).
        """
        if type(actions) is not np.ndarray or actions.dtype != np.float64:
            actions = np.asarray(actions, dtype=float)
        threshold = _threshold(self.params.rho, case_base.action_dim)
        if actions.ndim == 1:
            unit = _unit_action(actions)
            if unit is None:  # a zero query: only the zero cases are similar
                return case_base.take("action_norms", cases) == 0.0
            case_rows = case_base.take("action_units", cases)
            if len(cases) <= _FEW_CASES:  # Python floats: less overhead than numpy calls
                rows = case_rows.tolist()
                if len(unit) == 3:  # _dot_one written out for 3-D actions (the Nao arm's)
                    u0, u1, u2 = unit
                    flags = [r0 * u0 + r1 * u1 + r2 * u2 >= threshold for r0, r1, r2 in rows]
                else:
                    flags = [_dot_one(row, unit) >= threshold for row in rows]
                similar = np.array(flags, dtype=bool)
            else:
                similar = _dot(case_rows.T, unit) >= threshold
            if threshold <= 0.0:  # a zero case has a raw cosine of 0: never similar
                similar &= case_base.take("action_norms", cases) > 0.0
            return similar
        case_units = case_base.take("action_units", cases).T  # (action_dim, n)
        case_nonzero = case_base.take("action_norms", cases) > 0.0
        units, nonzero = _unit_actions(actions)
        similar = _dot(case_units, units.T) >= threshold
        return _zero_rule(similar, case_nonzero, nonzero, threshold)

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
            Entry ``[q, c]`` is True when case c's action is similar to query
            q's, exactly as :meth:`similar` judges the pair.
        """
        units, nonzero = _unit_actions(np.asarray(actions, dtype=float))
        case_units = case_base.action_units
        n_queries, n_cases = len(units), len(case_units)
        threshold = _threshold(self.params.rho, case_base.action_dim)
        margin = _blas_margin(case_base.action_dim)
        case_columns = np.ascontiguousarray(case_units.T)  # (action_dim, n_cases)
        mask = np.empty((n_queries, n_cases), dtype=bool)
        # Tiles of query rows that stay in the cache.  A BLAS product decides every
        # entry farther than `margin` from the threshold, as _dot would; the
        # others are recomputed with _dot, so each entry is what similar() says.
        rows = max(1, _TILE_ENTRIES // max(n_cases, 1))
        cos = np.empty((min(rows, n_queries), n_cases))
        maybe = np.empty(cos.shape, dtype=bool)
        for start in range(0, n_queries, rows):
            tile = units[start : start + rows]
            n_tile = len(tile)
            np.matmul(tile, case_columns, out=cos[:n_tile])
            sure = mask[start : start + n_tile]
            np.greater_equal(cos[:n_tile], threshold + margin, out=sure)
            np.greater_equal(cos[:n_tile], threshold - margin, out=maybe[:n_tile])
            np.not_equal(sure, maybe[:n_tile], out=maybe[:n_tile])
            unsure = np.flatnonzero(maybe[:n_tile])
            if len(unsure):
                qi, ci = np.divmod(unsure, n_cases)
                sure[qi, ci] = _dot(case_columns[:, ci], tile[qi].T) >= threshold
        case_nonzero = case_base.action_norms > 0.0
        return _zero_rule(mask, case_nonzero[None, :], nonzero[:, None], threshold)


# Entries of one tile of the dense cosine matrix (512 KB of float64).
_TILE_ENTRIES = 1 << 16
# Up to this many cases, one query's cosines are computed in Python floats (same bits).
_FEW_CASES = 16
_EPS = float(np.finfo(float).eps)


def _unit_actions(actions: NDArray) -> tuple[NDArray, NDArray]:
    """Scale actions to unit Euclidean norm, as :class:`CosineReuse` compares them.

    The one function every path of :class:`CosineReuse` computes a query's
    unit vector with, so one action has one unit vector, bit for bit.  The
    squares are summed in dimension order by elementwise operations, so a row's
    result does not depend on the other rows.

    Parameters
    ----------
    actions : ndarray of shape (n, action_dim)
        The actions, one per row.

    Returns
    -------
    units : ndarray of shape (n, action_dim)
        ``a / ‖a‖``; a zero row stays zero.
    nonzero : ndarray of bool, shape (n,)
        False for the zero rows.

    Examples
    --------
    >>> import numpy as np
    >>> units, nonzero = _unit_actions(np.array([[3.0, 4.0], [0.0, 0.0]]))
    >>> units.tolist(), nonzero.tolist()
    ([[0.6, 0.8], [0.0, 0.0]], [True, False])
    """
    squares = actions[:, 0] * actions[:, 0]
    for j in range(1, actions.shape[1]):
        squares += actions[:, j] * actions[:, j]
    norms = np.sqrt(squares)
    nonzero = norms > 0.0
    return actions / np.where(nonzero, norms, 1.0)[:, None], nonzero


def _unit_action(action: NDArray) -> list[float] | None:
    """:func:`_unit_actions` of one action, in Python floats; None for a zero action.

    The same IEEE operations in the same order (Python floats are doubles, and
    ``math.sqrt`` is correctly rounded like ``np.sqrt``), so the result equals
    ``_unit_actions(action[None])[0]`` bit for bit, without the array overhead
    of a one-row batch.
    """
    values = action.tolist()
    squares = values[0] * values[0]
    for value in values[1:]:
        squares += value * value
    norm = math.sqrt(squares)
    if norm == 0.0:
        return None
    return [value / norm for value in values]


def _dot(case_units: NDArray, query_units: NDArray | list[float]) -> NDArray:
    """Raw cosines ``sum_j case_units[j] * query_units[j]`` of unit vectors, dimension first.

    ``case_units[j]`` and ``query_units[j]`` broadcast against each other
    (one query against many cases, or one query per case).  The products are
    summed in dimension order by elementwise operations, never by BLAS, whose
    summation order depends on the shapes: so one (case, query) pair has one
    value, bit for bit, whatever the path.
    """
    cos = case_units[0] * query_units[0]
    for j in range(1, len(case_units)):
        cos += case_units[j] * query_units[j]
    return cos


def _dot_one(case_unit: list[float], query_unit: list[float]) -> float:
    """:func:`_dot` of one case and one query, in Python floats: the same bits.

    The same products summed in the same order, each operation rounded once
    as numpy's elementwise ones are.
    """
    cos = case_unit[0] * query_unit[0]
    for j in range(1, len(case_unit)):
        cos += case_unit[j] * query_unit[j]
    return cos


def _blas_margin(dim: int) -> float:
    """Bound on how far a BLAS dot product of two unit vectors is from :func:`_dot`'s.

    Each is within ``dim`` roundings of ``sum_j |x_j y_j| <= 1`` of the exact
    value (with or without fused multiply-adds); ``4 (dim + 1)`` ulps bounds
    their difference with margin.
    """
    return 4 * (dim + 1) * _EPS


def _cosine(case_units: NDArray, query_units: NDArray) -> NDArray:
    """The cosines :class:`CosineReuse` judges: :func:`_dot`, clipped and snapped to ``±1``.

    The dot product of two computed unit vectors is a few ulps off: beyond
    ``[-1, 1]``, or below the exact 1 of an action and itself.  Values within
    :func:`_tolerance` of ``±1`` are therefore set to ``±1`` (which also
    clips).  The paths compare :func:`_dot` with :func:`_threshold` instead,
    which decides exactly as ``_cosine(...) >= rho`` without the extra passes.
    """
    cos = _dot(case_units, query_units)
    tol = _tolerance(len(case_units))
    np.copyto(cos, 1.0, where=cos >= 1.0 - tol)
    np.copyto(cos, -1.0, where=cos <= tol - 1.0)
    return cos


@functools.cache
def _threshold(rho: float, dim: int) -> float:
    """The ``t`` such that ``_dot(...) >= t`` exactly when ``_cosine(...) >= rho``.

    The snapped cosine is non-decreasing in the raw one: raw values up to
    ``-1 + tol`` become -1, from ``1 - tol`` on they become 1, and the others
    stay.  So ``rho = -1`` accepts everything, ``rho`` in ``(-1, -1 + tol]``
    needs a raw value above ``-1 + tol``, ``rho`` in ``[1 - tol, 1]`` needs
    one of at least ``1 - tol``, and any other ``rho`` is its own threshold.
    """
    tol = _tolerance(dim)
    if rho <= -1.0:
        return -math.inf
    if rho <= tol - 1.0:
        return math.nextafter(tol - 1.0, math.inf)
    return min(rho, 1.0 - tol)


def _tolerance(dim: int) -> float:
    """Bound on the rounding of the dot product of two computed unit vectors.

    Each unit component is off by at most about ``(dim / 2 + 2)`` ulps (the
    norm's sum of squares, its square root, the division) and the dot product
    adds ``dim`` roundings: ``8 (dim + 2)`` ulps bounds the total with margin,
    about 9e-15 for 3-D actions (an angle of 1.3e-7 rad).
    """
    return 8 * (dim + 2) * _EPS


def _zero_rule(
    similar: NDArray, case_nonzero: NDArray, query_nonzero: NDArray, threshold: float
) -> NDArray:
    """Apply the zero-vector rule to ``similar``: zero ~ zero, zero !~ non-zero.

    A zero unit vector has a raw cosine of exactly 0, which is rejected when
    ``threshold > 0``, so only a pair of zeros then needs changing; otherwise
    every pair with a zero is decided by the rule.
    """
    cases_nonzero, queries_nonzero = bool(case_nonzero.all()), bool(query_nonzero.all())
    if cases_nonzero and queries_nonzero:
        return similar
    if threshold > 0.0 and (cases_nonzero or queries_nonzero):
        return similar
    return np.where(case_nonzero & query_nonzero, similar, ~case_nonzero & ~query_nonzero)
