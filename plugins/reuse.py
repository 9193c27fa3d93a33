"""Built-in reuse strategy: ``cosine`` similarity of actions."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml import strategies
from casml.case_base import CaseBase
from casml.errors import ConfigError, ConfigIssue
from casml.strategies import Strategy

__all__ = ["CosineReuse"]


class CosineReuse(Strategy):
    """Keep the retrieved cases whose action is cosine-similar to the query action.

    Similar means ``cos(a_c, a) >= rho``.  Two zero vectors are similar
    (cos = 1 by convention: doing nothing is like doing nothing); a zero and
    a non-zero vector are never similar, whatever ``rho``.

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
        case_base : casml.case_base.CaseBase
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
        if self.params.adaptation == "none":
            return case_base.deltas[cases]
        return case_base.deltas[cases] + (actions - case_base.actions[cases])

    def similar(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """Mask of the ``cases`` whose action is cosine-similar to ``actions``.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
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
        rho = self.params.rho
        units = case_base.action_units[cases]
        if actions.ndim == 1:
            query_norm = np.sqrt(actions @ actions)
            if query_norm == 0.0:
                return case_base.action_norms[cases] == 0.0
            similar = (units @ actions) / query_norm >= rho
            if rho <= 0.0:  # a zero case action has cos 0 here, but is never similar
                similar &= case_base.action_norms[cases] > 0.0
            return similar
        query_norms = np.sqrt(np.einsum("ij,ij->i", actions, actions))
        nonzero = query_norms > 0.0
        cos = np.einsum("ij,ij->i", units, actions) / np.where(nonzero, query_norms, 1.0)
        case_nonzero = case_base.action_norms[cases] > 0.0
        # a zero against a zero is similar; a zero against a non-zero never is
        return np.where(nonzero & case_nonzero, cos >= rho, ~nonzero & ~case_nonzero)

    def similar_mask(self, case_base: CaseBase, actions: NDArray) -> NDArray:
        """Dense form of :meth:`similar`: every query action against every case.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases.
        actions : ndarray of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        ndarray of bool, shape (n_queries, n_cases)
            Entry ``[q, c]`` is True when case c's action is similar to query q's.
        """
        query_norms = np.sqrt(np.einsum("ij,ij->i", actions, actions))
        nonzero = query_norms > 0.0
        units = actions / np.where(nonzero, query_norms, 1.0)[:, None]
        cos = units @ case_base.action_units.T
        mask = cos >= self.params.rho
        case_zero = case_base.action_norms == 0.0
        if case_zero.any() or not nonzero.all() or self.params.rho <= 0.0:
            # zero against zero is similar; zero against non-zero never is
            mask &= nonzero[:, None] & ~case_zero[None, :]
            mask |= ~nonzero[:, None] & case_zero[None, :]
        return mask
