"""Built-in retrieval strategies: ``radius`` and ``knn`` (Euclidean, over case states)."""

from __future__ import annotations

from numpy.typing import NDArray
from pydantic import Field

from casml import strategies
from casml.case_base import CaseBase
from casml.strategies import Strategy

__all__ = ["KNNRetrieval", "RadiusRetrieval"]


class RadiusRetrieval(Strategy):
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

        radius : float, default=0.001
            Euclidean radius in state units (metres for the Nao arm); > 0.
            The paper uses 1 mm (Figure 4) and 15 mm (Figures 6-7).
    """

    kind = "retrieval"
    name = "radius"

    class Params(strategies.Params):
        radius: float = Field(
            0.001, gt=0, allow_inf_nan=False, description="Retrieval radius in metres (> 0)."
        )

    params: Params  # the model above, so that type checkers know its fields

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        """Indices of the cases within ``radius`` of one query state.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases to search.
        state : ndarray of shape (state_dim,)
            The query state, metres for the Nao arm.

        Returns
        -------
        ndarray of intp, shape (n_retrieved,)
            Case indices, ascending; empty when no case is that near, which
            makes the prediction fail.
        """
        return case_base.index.within(state, self.params.radius)

    def retrieve_batch(self, case_base: CaseBase, states: NDArray) -> tuple[NDArray, NDArray]:
        """The cases within ``radius`` of each of many query states, as pairs.

        Query ``i``'s cases are exactly ``retrieve(case_base, states[i])``,
        whether the index scans or uses its KD-tree (one vectorised ball query
        for all the states then).

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states.

        Returns
        -------
        query_index, case_index : ndarray of intp, each of shape (n_pairs,)
            The pairs, sorted by query, then case.
        """
        return case_base.index.within_batch(states, self.params.radius)

    def retrieve_mask(self, case_base: CaseBase, states: NDArray) -> NDArray:
        """Dense form of :meth:`retrieve_batch`: a (n_queries, n_cases) boolean mask.

        The learner uses it for blocks of queries while the index scans
        (``not case_base.index.uses_tree``), where a dense mask is cheaper to
        combine with :meth:`CosineReuse.similar_mask
        <casml.plugins.reuse.CosineReuse.similar_mask>` than index pairs; the
        mask scans every case, so with a KD-tree :meth:`retrieve_batch` is
        faster.  Row ``q`` is True exactly at ``retrieve(case_base, states[q])``.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states; at most ``case_base.index.block_rows`` of them,
            to bound the mask's memory.

        Returns
        -------
        ndarray of bool, shape (n_queries, n_cases)
            Entry ``[q, c]`` is True when case c lies within ``radius`` of query q.
        """
        return case_base.index.within_mask(states, self.params.radius)


class KNNRetrieval(Strategy):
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
    """

    kind = "retrieval"
    name = "knn"

    class Params(strategies.Params):
        k: int = Field(5, ge=1, description="Number of nearest cases to retrieve (>= 1).")

    params: Params  # the model above, so that type checkers know its fields

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        """Indices of the ``k`` cases nearest one query state, nearest first.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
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
        case_base : casml.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states.

        Returns
        -------
        query_index, case_index : ndarray of intp, each of shape (n_queries * min(k, n_cases),)
            The pairs, sorted by query, each query's cases nearest first.
        """
        return case_base.index.nearest_batch(states, self.params.k)
