"""Built-in retention strategies: ``casml`` (the paper's τ/σ rule) and ``all``."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from casml.learner import strategies
from casml.learner.case_base import CaseBase
from casml.learner.distances import Distance
from casml.learner.strategies import Strategy

__all__ = ["CASMLRetention", "KeepAllRetention"]


class CASMLRetention(Strategy):
    """Retain a new case unless the case base already predicts it.

    With ``C_A`` the cases retrieved for the new case's state and reused for
    its action, the case is *not* retained only when all of these hold:

    * ``C_A`` is non-empty;
    * the nearest state in ``C_A`` is within ``tau`` of the new state
      (``min ‖s_c - s‖ <= tau``);
    * some case in ``C_A`` predicts the change: ``‖Δs_c - Δs‖ <= sigma``,
      with ``Δs_c`` the change the case predicts (its own, unless reuse
      adapts it).

    So a tie at exactly ``tau`` or ``sigma`` counts as predicted (not
    retained), matching the paper's "retained if d > τ / d > σ".  An empty
    case base always retains.

    Parameters
    ----------
    params : CASMLRetention.Params, optional
        The parameters as a ready model, positional only.  Another
        model is re-validated from its fields; leave it out to pass the
        parameters by keyword instead (not both: ``TypeError``).
    **kwargs
        The fields of ``CASMLRetention.Params``, validated at construction; an
        invalid value raises ``casml.ConfigError`` naming ``retention.<field>``.

        tau : float or relative distance, default=0.005
            State-distance threshold, >= 0: absolute in state units (metres
            for the Nao arm), or relative to the fitted states
            (:data:`casml.learner.distances.Distance`, e.g. ``"1 nn"``).
        sigma : float or relative distance, default=0.001
            Transition-error threshold, >= 0: absolute in state units, or
            relative to the fitted state changes (e.g. ``"0.2 sd"``).
    """

    kind = "retention"
    name = "casml"
    distances = (("tau", "states"), ("sigma", "state_changes"))

    class Params(strategies.Params):
        tau: Distance = Field(
            0.005,
            description="Distance within which the nearest reused case counts as the same "
            "state (>= 0): a number is absolute, in state units (metres for the Nao arm; the "
            "paper's 5 mm is 0.005); '1 nn' or {relative: 1, statistic: nn} is relative to the "
            "observed states, resolved once by fit.",
        )
        sigma: Distance = Field(
            0.001,
            description="Error within which a reused case's state change predicts the new "
            "one (>= 0): a number is absolute, in state units (metres for the Nao arm; the "
            "paper's 1 mm is 0.001); '0.2 sd' or {relative: 0.2} is relative to the observed "
            "state changes (their root-mean-square distance from their mean), resolved once "
            "by fit.",
        )

    params: Params  # the model above, so that type checkers know its fields

    @property
    def thresholds(self) -> tuple[float, float]:
        """``(tau, sigma)``: a tag (:mod:`casml.learner.retention_batch`) for this rule."""
        return (self.distance("tau"), self.distance("sigma"))

    def should_retain(
        self,
        case_base: CaseBase,
        reused: NDArray,
        state: NDArray,
        delta: NDArray,
        predicted: NDArray,
    ) -> bool:
        """Return True unless ``C_A`` already predicts ``delta`` near ``state``.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases before the new one.
        reused : ndarray of intp, shape (n_reused,)
            ``C_A``: the cases retrieved and reused for the new experience.
        state : ndarray of shape (state_dim,)
            The experience's state, metres for the Nao arm.
        delta : ndarray of shape (state_dim,)
            Its observed state change ``s' - s``.
        predicted : ndarray of shape (n_reused, state_dim)
            The state changes the reused cases predict for it (their own
            ``Δs_c`` unless reuse adapts them).

        Returns
        -------
        bool
            True to add the experience as a new case.
        """
        if len(reused) == 0:
            return True
        gap = case_base.take("states", reused) - state
        if math.sqrt(np.einsum("ij,ij->i", gap, gap).min()) > self.distance("tau"):
            return True
        error = predicted - delta
        return math.sqrt(np.einsum("ij,ij->i", error, error).min()) > self.distance("sigma")


class KeepAllRetention(Strategy):
    """Retain every experience as a case: the case base is the data.

    For a reuse that adapts cases by a regression (``local_regression``),
    whose predictions improve with every experience and whose width comes
    from the case base's own leave-one-out residuals, so that dropping the
    experiences the case base already predicts would bias the width low.
    The learner does not compute ``C_A`` for a new experience under this
    strategy (``keeps_all``), except for a revision strategy that needs it.

    Parameters
    ----------
    params : KeepAllRetention.Params, optional
        The (empty) parameter model, positional only.
    **kwargs
        None are accepted.
    """

    kind = "retention"
    name = "all"
    keeps_all = True

    class Params(strategies.Params):
        pass

    params: Params

    def should_retain(
        self,
        case_base: CaseBase,
        reused: NDArray,
        state: NDArray,
        delta: NDArray,
        predicted: NDArray,
    ) -> bool:
        """Return True: every experience joins the case base.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
            The cases before the new one (unused).
        reused : ndarray of intp, shape (n_reused,)
            ``C_A`` of the new experience (unused).
        state : ndarray of shape (state_dim,)
            The experience's state (unused).
        delta : ndarray of shape (state_dim,)
            Its observed state change (unused).
        predicted : ndarray of shape (n_reused, state_dim)
            The reused cases' predictions (unused).

        Returns
        -------
        bool
            True.
        """
        return True
