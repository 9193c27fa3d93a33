"""How much of its own data a fitted CASML model can predict, and what to change if little.

A model whose retrieval radius is in the wrong units (the paper's 1 mm on a
robot whose states are radians and rad/s) retains every experience and then
predicts nothing but the experiences themselves.  :func:`self_prediction`
asks the model for each case's successors at the case's own state and
action with the case itself left out: the fraction that still gets a
candidate is what a held-out transition from the same data may expect.
``casml fit`` and ``casml inspect`` warn below :data:`SELF_PREDICTION_WARN`
and name the parameter to change (:func:`advice`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SELF_PREDICTION_WARN", "advice", "self_prediction"]

SELF_PREDICTION_WARN = 0.9
"""Below this fraction of its own cases predicted, the commands warn."""


def self_prediction(model: Any) -> float | None:
    """The fraction of the case base's cases predicted by the other cases.

    Parameters
    ----------
    model : casml.CASML
        A fitted model.

    Returns
    -------
    float or None
        In [0, 1]; None for a model without a case base or with fewer than
        two cases.
    """
    case_base = getattr(model, "case_base_", None)
    if case_base is None or len(case_base) < 2:
        return None
    qi, ci = model._revision_reused(case_base.states, case_base.actions)
    others = qi[qi != ci]
    return float(len(np.unique(others)) / len(case_base))


def advice(model: Any) -> str:
    """Which parameters of ``model`` let more of its queries find a candidate.

    Parameters
    ----------
    model : casml.CASML
        A fitted model.

    Returns
    -------
    str
        One sentence naming config keys (``model.retrieval.radius``, ...) and
        their current values.
    """
    hints = []
    retrieval = model.retrieval_
    params = retrieval.params
    if retrieval.name == "radius":
        hints.append(
            f"raise model.retrieval.radius (now {params.radius:g}, in "
            + ("standard deviations" if params.state_scale == "standardize" else "state units")
            + "), give it relative to the data (e.g. '2 nn'), set model.retrieval.fallback_k, "
            "or use the default model (no model section; casml.CASML()), which has no "
            "distance in the robot's units"
        )
    reuse = model.reuse_
    if reuse.name == "cosine":
        hints.append(f"lower model.reuse.rho (now {reuse.params.rho:g})")
    elif getattr(reuse.params, "max_distance", None) is not None:
        hints.append(f"raise model.reuse.max_distance (now {reuse.params.max_distance:g})")
    if not hints:
        hints.append("retrieve more cases (model.retrieval.k)")
    return "; ".join(hints)
