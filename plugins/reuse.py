"""Built-in reuse strategy: ``cosine`` similarity of actions."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml.strategies import Params, Strategy

__all__ = ["CosineReuse"]


class CosineReuse(Strategy):
    """Keep the retrieved cases whose action is cosine-similar to the query action.

    Similar means ``cos(a_c, a) >= rho``.  Two zero vectors are similar
    (cos = 1 by convention: doing nothing is like doing nothing); a zero and
    a non-zero vector are never similar, whatever ``rho``.

    Parameters
    ----------
    rho : float, default=0.97
        Threshold in [-1, 1] (the paper: 0.97, and 0.95 for unseen policies).
    """

    kind = "reuse"
    name = "cosine"

    class Params(Params):
        rho: float = Field(
            0.97, ge=-1.0, le=1.0, allow_inf_nan=False,
            description="Cosine-similarity threshold in [-1, 1] (unitless).",
        )

    def similar(self, case_actions: NDArray, actions: NDArray) -> NDArray:
        dots = np.einsum("ij,ij->i", case_actions, np.broadcast_to(actions, case_actions.shape))
        norm_c = np.sqrt(np.einsum("ij,ij->i", case_actions, case_actions))
        if actions.ndim == 1:
            norm_a = np.full(len(case_actions), np.sqrt(actions @ actions))
        else:
            norm_a = np.sqrt(np.einsum("ij,ij->i", actions, actions))
        zero_c, zero_a = norm_c == 0.0, norm_a == 0.0
        denom = np.where(zero_c | zero_a, 1.0, norm_c * norm_a)
        cos = np.clip(dots / denom, -1.0, 1.0)
        return np.where(zero_c | zero_a, zero_c & zero_a, cos >= self.params.rho)
