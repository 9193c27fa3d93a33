"""Built-in retrieval strategies: ``radius`` and ``knn`` (Euclidean, over case states)."""

from __future__ import annotations

from numpy.typing import NDArray
from pydantic import Field

from casml.case_base import CaseBase
from casml.strategies import Params, Strategy

__all__ = ["KNNRetrieval", "RadiusRetrieval"]


class RadiusRetrieval(Strategy):
    """Retrieve every case whose state lies within ``radius`` of the query (inclusive).

    The paper's default: a radius lets the model reproduce joint limits (no
    case beyond the limit is ever near), at the price of failing where no case
    is near.

    Parameters
    ----------
    radius : float, default=0.001
        Euclidean radius in state units (metres for the Nao arm); > 0.
        The paper uses 1 mm (Figure 4) and 15 mm (Figures 6-7).
    """

    kind = "retrieval"
    name = "radius"

    class Params(Params):
        radius: float = Field(
            0.001, gt=0, allow_inf_nan=False, description="Retrieval radius in metres (> 0)."
        )

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        return case_base.index.within(state, self.params.radius)

    def retrieve_batch(self, case_base: CaseBase, states: NDArray) -> tuple[NDArray, NDArray]:
        return case_base.index.within_batch(states, self.params.radius)

    def retrieve_mask(self, case_base: CaseBase, states: NDArray) -> NDArray:
        """Dense form of :meth:`retrieve_batch`: a (n_queries, n_cases) boolean mask."""
        return case_base.index.within_mask(states, self.params.radius)


class KNNRetrieval(Strategy):
    """Retrieve the ``k`` cases whose states are nearest the query (all if fewer).

    Never empty once the case base holds a case, so approximations never fail
    for lack of neighbours (reuse may still reject them all).

    Parameters
    ----------
    k : int, default=5
        Number of neighbours; >= 1.
    """

    kind = "retrieval"
    name = "knn"

    class Params(Params):
        k: int = Field(5, ge=1, description="Number of nearest cases to retrieve (>= 1).")

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        return case_base.index.nearest(state, self.params.k)

    def retrieve_batch(self, case_base: CaseBase, states: NDArray) -> tuple[NDArray, NDArray]:
        return case_base.index.nearest_batch(states, self.params.k)
