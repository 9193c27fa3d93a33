"""The paper's four error metrics (§4), in state units (metres for the Nao arm).

Every metric compares one approximated trajectory with the trajectories the
simulator sampled under the same policy.  ``action``, ``delta`` and
``position`` compare against the per-step *mean* of the sampled trajectories;
``minmax`` against their per-step min/max box.

Notation: the approximated states are ``s_a,t`` for ``t = 0..T``, the mean
sampled states ``s_s,t``, the policy's actions ``a_t`` (``t = 0..T-1``), and
the effects ``Δs_t = s_{t+1} - s_t``.

The paper writes every average as ``1/(n-1) Σ_{t=0}^{n}`` over an ``n``-length
trajectory, which counts ``n + 1`` terms and uses an undefined ``Δs_0``.  Here
each is the plain mean over its terms: over the ``T`` steps for the
step-based metrics (``action``, ``delta``), over the ``T + 1`` states for the
state-based ones (``minmax``, ``position``).

**Any dimension.**  States may have any dimension.  The ``action`` metric
compares actions with state changes, so it means something only when an
action is a commanded state displacement (``metadata.action_is_displacement``,
true for the Nao arm); :func:`evaluate` leaves it out otherwise.

**Episodes of different lengths.**  The sampled trajectories may differ in
length (an environment that ends episodes early), and from the approximated
one.  The comparison runs over the steps both sides have: states
``t = 0..T`` with ``T = min(T_a, max_i T_i)``, the approximated
trajectory's ``T_a`` steps cut to the longest sampled one, or the other way
round.  At each state ``t`` the reference (mean, box) is taken over the
sampled trajectories that reach ``t``; at each step ``t`` the mean effect
``Δs_s,t`` over those that take step ``t`` (the mean of their effects, not
the difference of two means over different trajectories).  With equal
lengths this is the paper's formula, computed exactly as before.

**Successor distributions.**  None of the four scores the *distribution* a
model predicts.  :func:`energy_score` (a strictly proper scoring rule, in
state units) and :func:`coverage` (is the true next state inside the
central 90 % region, per dimension) do, for one query; their ``_batch``
forms take a :class:`casml.SuccessorsBatch`, and :func:`heldout_scores`
queries a fitted model at every transition of held-out trajectories and
returns ``energy_score``, ``coverage`` and ``heldout_predicted``.
"""

from __future__ import annotations

from casml.metrics.paper import (
    METRICS,
    STATE_METRICS,
    action,
    delta,
    evaluate,
    metric_names,
    minmax,
    position,
)
from casml.metrics.scores import (
    COVERAGE_LEVEL,
    FRACTION_METRICS,
    SUCCESSOR_METRICS,
    BatchScore,
    coverage,
    coverage_batch,
    energy_score,
    energy_score_batch,
    heldout_scores,
    heldout_transitions,
)

__all__ = [
    "COVERAGE_LEVEL",
    "FRACTION_METRICS",
    "METRICS",
    "STATE_METRICS",
    "SUCCESSOR_METRICS",
    "BatchScore",
    "action",
    "coverage",
    "coverage_batch",
    "delta",
    "energy_score",
    "energy_score_batch",
    "evaluate",
    "heldout_scores",
    "heldout_transitions",
    "metric_names",
    "minmax",
    "position",
]
