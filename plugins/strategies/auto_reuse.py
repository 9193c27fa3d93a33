"""``reuse: auto``: the reuse strategy chosen from the action type of the fitted data.

Displacement actions (``action_dim == state_dim`` and the state changes are
mostly the actions themselves: ``1 - Σ‖Δs - a‖² / Σ‖Δs‖² >= threshold``, the
share of the changes' energy the actions explain) get the ``displacement``
section (default: the paper's ``cosine``); any other action the ``other``
section (default: ``local_regression``).  :meth:`casml.CASML.fit` makes the
choice once, from all its trajectories, before it learns any; the fitted
model's ``reuse_`` is the chosen strategy, and a saved model keeps it.

Measured on the Nao arm's Cartesian compare data (docs/comparison.md,
"Reuse by action type"), the paper's cosine loses to ``local_regression``
on the one-step scores even for displacement actions, so ``casml.CASML()``
uses ``local_regression`` for every action type; ``auto`` is the option for
whom the paper's reuse of displacements matters (its rollouts).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from casml.learner import strategies
from casml.learner.distances import FitData
from casml.learner.strategies import Strategy

__all__ = ["AutoReuse", "displacement_share"]


def displacement_share(data: FitData) -> float:
    """The share of the state changes' energy the actions explain, ``1 - Σ‖Δs-a‖²/Σ‖Δs‖²``.

    Parameters
    ----------
    data : FitData
        The fit's actions and state changes.

    Returns
    -------
    float
        At most 1 (every change is its action); -inf when the actions and
        states differ in dimension; 0 when nothing changes.
    """
    if data.actions.shape[1] != data.deltas.shape[1]:
        return -np.inf
    energy = float(np.einsum("ij,ij->", data.deltas, data.deltas))
    if energy == 0.0:
        return 0.0
    error = data.deltas - data.actions
    return 1.0 - float(np.einsum("ij,ij->", error, error)) / energy


class AutoReuse(Strategy):
    """Choose the reuse strategy from the action type at fit (``reuse: auto``).

    Not a reuse itself: :meth:`casml.CASML.fit` replaces it by the strategy
    of the section it chooses (:meth:`choose`; any strategy with a
    ``choose(data)`` method is resolved so), so an ``observe`` stream must
    begin with a ``fit``.

    Parameters
    ----------
    params : AutoReuse.Params, optional
        The parameters as a ready model, positional only.
    **kwargs
        The fields of ``AutoReuse.Params``.

        displacement : dict, default={"name": "cosine"}
            The reuse section for displacement actions.
        other : dict, default={"name": "local_regression"}
            The reuse section for any other action.
        threshold : float, default=0.75
            The share of the state changes' energy the actions must explain
            for them to count as displacements, in (0, 1].
    """

    kind = "reuse"
    name = "auto"

    class Params(strategies.Params):
        displacement: dict[str, Any] = Field(
            default_factory=lambda: {"name": "cosine"},
            description="The reuse section for displacement actions (action_dim == state_dim "
            "and the state changes are mostly the actions); default the paper's cosine.",
        )
        other: dict[str, Any] = Field(
            default_factory=lambda: {"name": "local_regression"},
            description="The reuse section for any other action; default local_regression.",
        )
        threshold: float = Field(
            0.75,
            gt=0,
            le=1,
            allow_inf_nan=False,
            description="Smallest share of the state changes' energy, 1 - sum|ds - a|^2 / "
            "sum|ds|^2, the actions explain for them to be displacements, in (0, 1].",
        )

    params: Params

    def __hash__(self) -> int:
        return hash((type(self), repr(self.params)))

    def choose(self, data: FitData) -> dict[str, Any]:
        """The reuse section for this data.

        Parameters
        ----------
        data : FitData
            The fit's actions and state changes.

        Returns
        -------
        dict
            A copy of ``displacement`` or ``other``.
        """
        share = displacement_share(data)
        chosen = self.params.displacement if share >= self.params.threshold else self.params.other
        return dict(chosen)
