"""Built-in retrieval strategies: ``radius`` and ``knn`` (Euclidean, over case states).

Both take ``state_scale``, which divides each state dimension before any
distance is measured, so that states mixing units (positions in metres and
velocities in m/s, say) can share one metric:

- ``None`` (the default): distances in the states' own units, as in the paper;
- a list of positive numbers, one per state dimension: distances between
  ``s / state_scale``; with scales in the states' units the distance (and
  ``radius``) is unitless, e.g. ``[0.01, 0.01, 0.01, 0.1, 0.1, 0.1]`` makes
  a radius of 1 mean 1 cm of position or 0.1 m/s of velocity;
- ``"standardize"``: the scale of each dimension is its standard deviation
  over the observed states, so distances are in standard deviations.  It is
  estimated from every state the model has observed before its first query
  (``successors``, ``successors_batch``, ``sample``) and then fixed;
  ``fit(trajectories)`` fixes it from all of the trajectories before
  learning them.  While an ``observe`` stream learns before its first query,
  retrieval (for the retention decisions) uses a provisional estimate from
  the states observed so far, re-estimated each time their number doubles.
  A dimension that does not vary gets scale 1; a new ``fit`` estimates anew.

Only retrieval is scaled: retention's ``tau`` and ``sigma`` stay in the
states' units.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, SerializerFunctionWrapHandler, field_validator, model_serializer

from casml.errors import ConfigError, ConfigIssue
from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.distances import PositiveDistance
from casml.learner.strategies import Strategy

__all__ = ["MAX_SCALE", "MIN_SCALE", "KNNRetrieval", "RadiusRetrieval"]

StateScale = (
    None | Literal["standardize"] | tuple[Annotated[float, Field(gt=0, allow_inf_nan=False)], ...]
)
"""The type of ``state_scale``; the values are checked by :class:`_StateScaleParams`."""

MIN_SCALE, MAX_SCALE = 1e-30, 1e30
"""The range of each given ``state_scale`` value, in state units.

Wide enough for any unit (a scale of 1e-30 m is far below an atom), narrow
enough that subnormal or absurd scales (1e-160, 1e-320) are a config error
rather than an overflow in the distances; the index also checks the scaled
coordinates themselves (:class:`casml.learner.neighbors.NeighborIndex`).
"""

_STATE_SCALE_DESCRIPTION = (
    "Divides each state dimension before distances are measured: null (none: distances in "
    "state units), 'standardize' (by each dimension's standard deviation over the observed "
    "states: distances in standard deviations) or a list of positive numbers in [1e-30, "
    "1e30], one per state dimension (distances in units of the scales)."
)


class _StateScaleParams(strategies.Params):
    """Base of the built-in retrieval parameters: checks and serialises ``state_scale``.

    Each subclass declares ``state_scale: StateScale`` after its own fields,
    so that it comes last in configs and reprs.
    """

    @field_validator("state_scale", mode="before", check_fields=False)
    @classmethod
    def _scale_form(cls, value: Any) -> Any:
        if value is None or (isinstance(value, str) and value == "standardize"):
            return value
        expected = (
            "expected null, 'standardize' or a list of positive numbers, one per state dimension"
        )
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
            if not MIN_SCALE <= item <= MAX_SCALE:
                raise ValueError(
                    f"each scale must lie in [{MIN_SCALE:g}, {MAX_SCALE:g}] (in state units); "
                    f"entry {i} is {item!r}: coordinates divided by it would overflow (or "
                    "vanish in) the squared distances"
                )
        return tuple(float(item) for item in values)

    @model_serializer(mode="wrap")
    def _omit_unset_scale(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # null is the default and the paper's metric: leaving it out keeps the resolved
        # configs (and the result hashes) of runs without a scale as they were
        data = handler(self)
        if "state_scale" in data and data["state_scale"] is None:
            del data["state_scale"]
        return data


class _ScaledRetrieval(Strategy):
    """Base of the built-in retrieval strategies: the ``state_scale`` option."""

    params: Any  # a _StateScaleParams subclass with a state_scale field

    def validate_dimensions(self, state_dim: int, action_dim: int) -> None:
        """Refuse a ``state_scale`` list whose length is not ``state_dim``.

        Parameters
        ----------
        state_dim : int
            Dimension of a state.
        action_dim : int
            Dimension of an action (unused).

        Raises
        ------
        casml.ConfigError
            Naming ``retrieval.state_scale`` and both lengths.
        """
        scale = self.params.state_scale
        if isinstance(scale, tuple) and len(scale) != state_dim:
            raise ConfigError(
                [
                    ConfigIssue(
                        "retrieval.state_scale",
                        f"expected one scale per state dimension: {state_dim} scales for "
                        f"state_dim={state_dim}, got {len(scale)}: {list(scale)!r}",
                    )
                ]
            )

    def distance_scale(self, states: NDArray) -> NDArray | None:
        """The divisor of states before distances are measured (:meth:`state_scale_for`).

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            The fit's states.

        Returns
        -------
        ndarray of shape (state_dim,) or None
            As :meth:`state_scale_for`: a relative radius is resolved in
            the scaled units.
        """
        return self.state_scale_for(states)

    @property
    def state_scale_needs_data(self) -> bool:
        """Whether the scale is estimated from the observed states (``"standardize"``)."""
        return self.params.state_scale == "standardize"

    def state_scale_for(self, states: NDArray) -> NDArray | None:
        """The per-dimension divisor of states for these observed states.

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            The states observed so far (used by ``"standardize"`` only).

        Returns
        -------
        ndarray of shape (state_dim,) or None
            None without a ``state_scale``; the given list; or each
            dimension's standard deviation over ``states`` (population, ddof
            0), with 1 for a dimension that does not vary (or for no states).
        """
        scale = self.params.state_scale
        if scale is None:
            return None
        if scale != "standardize":
            return np.array(scale, dtype=float)
        if len(states) == 0:
            return np.ones(states.shape[1])
        std = np.std(states, axis=0)
        return np.where(std > 0.0, std, 1.0)


class RadiusRetrieval(_ScaledRetrieval):
    """Retrieve every case whose state lies within ``radius`` of the query (inclusive).

    The paper's default: a radius lets the model reproduce joint limits (no
    case beyond the limit is ever near), at the price of failing where no case
    is near.

    Parameters
    ----------
    params : RadiusRetrieval.Params, optional
        The parameters as a ready model, positional only.  Another
        model is re-validated from its fields; leave it out to pass the
        parameters by keyword instead (not both: ``TypeError``).
    **kwargs
        The fields of ``RadiusRetrieval.Params``, validated at construction; an
        invalid value raises ``casml.ConfigError`` naming ``retrieval.<field>``.

        radius : float or relative distance, default=0.001
            Euclidean radius, > 0: absolute, in state units (metres for the
            Nao arm), or in the scaled units with a ``state_scale``; or
            relative to the data (:data:`casml.learner.distances.Distance`,
            e.g. ``"2 nn"``: twice the median distance between a state and
            its nearest observed neighbour), resolved by ``fit``.  The
            paper uses 1 mm (Figure 4) and 15 mm (Figures 6-7).
        state_scale : None, "standardize" or list of float, default=None
            Divides each state dimension before distances are measured (see
            :mod:`casml.plugins.strategies.retrieval`).
        fallback_k : int or None, default=None
            When no case lies within ``radius``, retrieve the ``fallback_k``
            nearest cases instead, so that a query is never left empty; the
            successor object reports such a query (``Successors.fallback``),
            so prediction failures in the paper's sense stay countable.
            None: no fallback (the paper's retrieval).
    """

    kind = "retrieval"
    name = "radius"
    distances = (("radius", "states"),)

    class Params(_StateScaleParams):
        radius: PositiveDistance = Field(
            0.001,
            description="Retrieval radius (> 0). A number is absolute: in state units (metres "
            "for the Nao arm; the paper's 1 mm is 0.001), in standard deviations of each state "
            "dimension with state_scale 'standardize', or in the units of a state_scale list. "
            "Relative to the fitted data: '2 nn' (twice the median nearest-neighbour distance "
            "of the observed states), '0.1 sd' (a tenth of their root-mean-square distance "
            "from their mean) or {relative: 2, statistic: nn, quantile: 0.9}; measured after "
            "state_scale, resolved once by fit.",
        )
        state_scale: StateScale = Field(None, description=_STATE_SCALE_DESCRIPTION)
        fallback_k: int | None = Field(
            None,
            ge=1,
            description="When no case lies within radius: the number of nearest cases to "
            "retrieve instead (a count, >= 1), reported as a fallback by the successors; null: "
            "none, the query fails (the paper).",
        )

        @model_serializer(mode="wrap")
        def _omit_unset(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
            # null is the default and the paper's retrieval: leaving it out keeps the resolved
            # configs (and the result hashes) of runs without a fallback as they were
            data = handler(self)
            if data.get("state_scale", 0) is None:
                del data["state_scale"]
            if "fallback_k" in data and data["fallback_k"] is None:
                del data["fallback_k"]
            return data

    params: Params  # the model above, so that type checkers know its fields

    @property
    def neighbourhood(self) -> tuple[str, float] | None:
        """``("radius", radius)``, the form batch retention knows; None with a ``fallback_k``.

        A tag (:mod:`casml.learner.retention_batch`): the cases retrieved are
        exactly the index's cases within the radius, ascending.
        """
        if self.params.fallback_k is not None:
            return None
        return ("radius", self.distance("radius"))

    def fallback_queries(self, case_base: CaseBase, states: NDArray) -> NDArray | None:
        """Which queries have no case within ``radius`` (and so get the fallback).

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states.

        Returns
        -------
        ndarray of bool, shape (n_queries,), or None
            True where the query's cases come from the ``fallback_k``
            nearest; None without a ``fallback_k``.
        """
        if self.params.fallback_k is None:
            return None
        qi, _ = case_base.index.within_batch(states, self.distance("radius"))
        return np.bincount(qi, minlength=len(states)) == 0

    def _with_fallback(
        self, case_base: CaseBase, states: NDArray, qi: NDArray, ci: NDArray
    ) -> tuple[NDArray, NDArray]:
        k = self.params.fallback_k
        if k is None or len(case_base) == 0:
            return qi, ci
        empty = np.flatnonzero(np.bincount(qi, minlength=len(states)) == 0)
        if len(empty) == 0:
            return qi, ci
        fq, fc = case_base.index.nearest_batch(states[empty], k)
        qi = np.concatenate([qi, empty[fq]])
        ci = np.concatenate([ci, fc])
        order = np.lexsort((ci, qi))  # by query, then case, as within_batch sorts
        return qi[order], ci[order]

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        """Indices of the cases within ``radius`` of one query state.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search.
        state : ndarray of shape (state_dim,)
            The query state, metres for the Nao arm.

        Returns
        -------
        ndarray of intp, shape (n_retrieved,)
            Case indices, ascending; empty when no case is that near, which
            makes the prediction fail (without a ``fallback_k``), else the
            ``fallback_k`` nearest, ascending.
        """
        found = case_base.index.within(state, self.distance("radius"))
        if len(found) or self.params.fallback_k is None or len(case_base) == 0:
            return found
        return np.sort(case_base.index.nearest(state, self.params.fallback_k))

    def retrieve_batch(self, case_base: CaseBase, states: NDArray) -> tuple[NDArray, NDArray]:
        """The cases within ``radius`` of each of many query states, as pairs.

        Query ``i``'s cases are exactly ``retrieve(case_base, states[i])``,
        whether the index scans or uses its KD-tree (one vectorised ball query
        for all the states then).

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states.

        Returns
        -------
        query_index, case_index : ndarray of intp, each of shape (n_pairs,)
            The pairs, sorted by query, then case.
        """
        qi, ci = case_base.index.within_batch(states, self.distance("radius"))
        return self._with_fallback(case_base, states, qi, ci)

    def retrieve_mask(self, case_base: CaseBase, states: NDArray) -> NDArray:
        """Dense form of :meth:`retrieve_batch`: a (n_queries, n_cases) boolean mask.

        The learner uses it for blocks of queries while the index scans
        (``not case_base.index.uses_tree``), where a dense mask is cheaper to
        combine with :meth:`CosineReuse.similar_mask
        <casml.plugins.strategies.reuse.CosineReuse.similar_mask>` than index pairs; the
        mask scans every case, so with a KD-tree :meth:`retrieve_batch` is
        faster.  Row ``q`` is True exactly at ``retrieve(case_base, states[q])``.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states; at most ``case_base.index.block_rows`` of them,
            to bound the mask's memory.

        Returns
        -------
        ndarray of bool, shape (n_queries, n_cases)
            Entry ``[q, c]`` is True when case c lies within ``radius`` of query q.
        """
        mask = case_base.index.within_mask(states, self.distance("radius"))
        if self.params.fallback_k is not None and len(case_base):
            empty = np.flatnonzero(~mask.any(axis=1))
            if len(empty):
                fq, fc = case_base.index.nearest_batch(states[empty], self.params.fallback_k)
                mask[empty[fq], fc] = True
        return mask


class KNNRetrieval(_ScaledRetrieval):
    """Retrieve the ``k`` cases whose states are nearest the query (all if fewer).

    Never empty once the case base holds a case, so approximations never fail
    for lack of neighbours (reuse may still reject them all).

    Parameters
    ----------
    params : KNNRetrieval.Params, optional
        The parameters as a ready model, positional only.  Another
        model is re-validated from its fields; leave it out to pass the
        parameters by keyword instead (not both: ``TypeError``).
    **kwargs
        The fields of ``KNNRetrieval.Params``, validated at construction; an
        invalid value raises ``casml.ConfigError`` naming ``retrieval.<field>``.

        k : int, default=5
            Number of neighbours; >= 1.
        state_scale : None, "standardize" or list of float, default=None
            Divides each state dimension before distances are measured (see
            :mod:`casml.plugins.strategies.retrieval`).
    """

    kind = "retrieval"
    name = "knn"

    class Params(_StateScaleParams):
        k: int = Field(5, ge=1, description="Number of nearest cases to retrieve (a count, >= 1).")
        state_scale: StateScale = Field(None, description=_STATE_SCALE_DESCRIPTION)

    params: Params  # the model above, so that type checkers know its fields

    @property
    def neighbourhood(self) -> tuple[str, float]:
        """``("knn", k)``, the form batch retention knows.

        A tag (:mod:`casml.learner.retention_batch`): the cases retrieved are
        exactly the index's ``k`` nearest, ranked by (distance, index).
        """
        return ("knn", float(self.params.k))

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        """Indices of the ``k`` cases nearest one query state, nearest first.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search.
        state : ndarray of shape (state_dim,)
            The query state, metres for the Nao arm.

        Returns
        -------
        ndarray of intp, shape (min(k, n_cases),)
            Case indices; ties in distance go to the lower index.
        """
        return case_base.index.nearest(state, self.params.k)

    def retrieve_batch(self, case_base: CaseBase, states: NDArray) -> tuple[NDArray, NDArray]:
        """The ``k`` cases nearest each of many query states, as pairs.

        Query ``i``'s cases are exactly ``retrieve(case_base, states[i])``, in
        the same order (ties in distance to the lower index), whether the
        index scans or uses its KD-tree (one vectorised tree query for all the
        states then).

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states.

        Returns
        -------
        query_index, case_index : ndarray of intp, each of shape (n_queries * min(k, n_cases),)
            The pairs, sorted by query, each query's cases nearest first.
        """
        return case_base.index.nearest_batch(states, self.params.k)
