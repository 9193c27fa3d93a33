"""Built-in revision strategies: ``competence``, ``merge`` and ``replace``.

Case revision is the paper's first item of future work (§7): "a policy for
revising cases in the model's case base to account for the innate bias
towards the initially seen instances", so that "fewer cases will be required
to achieve good generalization".  The learner calls a revision strategy
after each learned batch of experiences (:class:`casml.learner.strategies.Revision`);
each strategy here works on the whole batch with vectorised numpy and edits
the case base once (:meth:`casml.learner.case_base.CaseBase.edit`, one rebuild of the
neighbour index).

``competence``
    Competence-preserving deletion under a case budget (Smyth & Keane 1995,
    "Remembering to forget"; the relative-coverage ordering of Smyth &
    McKenna 2001): the problems are the experiences seen (a seeded
    reservoir sample), a case *solves* a problem when the learner retrieves
    and reuses it for the problem and it predicts the problem's change
    within ``tolerance``; the cases that contribute least to covering the
    problems are deleted first.
``merge``
    Merging of near-duplicate cases (states within ``radius``, actions
    cosine-similar, changes within ``tolerance``) into their count-weighted
    mean, mutual nearest neighbours only (no chaining).
``replace``
    Replacement by prediction error: a case whose prediction error on the
    experiences it was reused for exceeds that of one of those experiences
    (as a predictor of the others) is replaced by that experience.

``docs/revision.md`` gives the definitions, costs and measurements.

References
----------
B. Smyth and M. T. Keane, "Remembering to forget: a competence-preserving
case deletion policy for case-based reasoning systems", IJCAI 1995,
pp. 377-382.

B. Smyth and E. McKenna, "Competence models and the maintenance problem",
Computational Intelligence 17(2), 2001, pp. 235-249.

J. Zhu and Q. Yang, "Remembering to add: competence-preserving case-addition
policies for case base maintenance", IJCAI 1999, pp. 234-241.
"""

from __future__ import annotations

from casml.plugins.strategies.revision.competence import CompetenceRevision
from casml.plugins.strategies.revision.merge import MergeRevision
from casml.plugins.strategies.revision.replace import ReplaceRevision

__all__ = ["CompetenceRevision", "MergeRevision", "ReplaceRevision"]
