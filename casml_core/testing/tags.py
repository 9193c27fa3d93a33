"""Tags: what an object declares about itself, which decides the checks it gets.

As scikit-learn's estimator tags choose the checks of ``estimator_checks``,
casml's checks ask a strategy or a model what it offers (a batch form, a
dense mask, revision, online learning, the dimensions it accepts).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

from casml.learner.strategies import (
    Strategy,
)

if TYPE_CHECKING:
    pass

__all__ = ["ModelTags", "StrategyTags", "model_tags", "strategy_tags"]


@dataclass(frozen=True)
class StrategyTags:
    """What a strategy class declares: the optional methods that decide which checks run.

    Like scikit-learn's estimator tags, the tags are read from the class, never
    assumed from its kind's built-in: a retrieval that defines
    ``retrieve_mask`` gets the mask checks, one that does not is not asked
    for it.  :func:`strategy_tags` reads them.

    Parameters
    ----------
    kind : str
        The strategy's ``kind`` (one of ``STRATEGY_KINDS``, or whatever the
        class says, which ``check_kind_and_name`` then rejects).
    retrieve_batch : bool, default=False
        A retrieval with ``retrieve_batch(case_base, states)`` (the
        ``Retrieval`` protocol requires it; the learner's batch path calls it).
    retrieve_mask : bool, default=False
        A retrieval with the dense ``retrieve_mask(case_base, states)``.
    similar_mask : bool, default=False
        A reuse with the dense ``similar_mask(case_base, actions)``.
    adapt : bool, default=False
        A reuse with ``adapt(case_base, cases, actions)``.
    adapt_at : bool, default=False
        A reuse with ``adapt_at(case_base, cases, states, actions)``.
    batch_scoring : bool, default=False
        A scorer whose ``log_likelihood`` takes ``query_index`` (the ``Scorer``
        protocol requires it; the learner's batch path passes it).
    chosen_at_fit : bool, default=False
        A strategy with ``choose(data)``, which ``CASML.fit`` replaces by the
        strategy of the section it chooses (``reuse: auto``): only the checks
        of its parameters and of a model with it run, not its kind's protocol.
    """

    kind: str
    retrieve_batch: bool = False
    retrieve_mask: bool = False
    similar_mask: bool = False
    adapt: bool = False
    adapt_at: bool = False
    batch_scoring: bool = False
    chosen_at_fit: bool = False


def strategy_tags(strategy_cls: type[Strategy]) -> StrategyTags:
    """Read the tags of a strategy class from the methods it defines.

    Parameters
    ----------
    strategy_cls : type of Strategy
        The class; it is not instantiated.

    Returns
    -------
    StrategyTags
        A method counts only for the kind that uses it (a ``similar_mask`` on a
        retrieval is no reuse tag).

    Examples
    --------
    >>> from casml.plugins.strategies.retrieval import KNNRetrieval
    >>> from casml.testing import strategy_tags
    >>> tags = strategy_tags(KNNRetrieval)
    >>> tags.retrieve_batch, tags.retrieve_mask
    (True, False)
    """
    kind = getattr(strategy_cls, "kind", "")

    def has(method: str) -> bool:
        return callable(getattr(strategy_cls, method, None))

    batch_scoring = False
    if kind == "scoring" and has("log_likelihood"):
        try:
            signature = inspect.signature(strategy_cls.log_likelihood)  # type: ignore[attr-defined]
        except (TypeError, ValueError):  # no signature to read: let the check find out
            batch_scoring = True
        else:
            batch_scoring = "query_index" in signature.parameters or any(
                p.kind is inspect.Parameter.VAR_POSITIONAL for p in signature.parameters.values()
            )
    return StrategyTags(
        kind=kind if isinstance(kind, str) else repr(kind),
        retrieve_batch=kind == "retrieval" and has("retrieve_batch"),
        retrieve_mask=kind == "retrieval" and has("retrieve_mask"),
        similar_mask=kind == "reuse" and has("similar_mask"),
        adapt=kind == "reuse" and has("adapt"),
        adapt_at=kind == "reuse" and has("adapt_at"),
        batch_scoring=batch_scoring,
        chosen_at_fit=has("choose"),
    )


@dataclass(frozen=True)
class ModelTags:
    """What a transition model declares about itself; decides which checks run.

    A model declares its tags with a method ``__casml_tags__()`` returning a
    :class:`ModelTags` (or a dict of the fields that differ); without one,
    the defaults below, which CASML satisfies, apply.

    Parameters
    ----------
    batch : bool, default=True
        ``successors_batch(S, A)[q]`` equals ``successors(S[q], A[q])``.
    online : bool, default=True
        ``observe`` learns one experience at a time.
    observe_matches_fit : bool, default=True
        Observing every experience of some episodes, in order, predicts what
        fitting them does.
    initial_from_data : bool, default=True
        ``sample_initial`` returns one of the episodes' first states.
    any_dimensions : bool, default=True
        Fits states and actions of any dimensions (checked on 5-D states
        with 2-D actions).
    deterministic : bool, default=True
        Two fits of one data set predict the same (``fit`` is idempotent).
    """

    batch: bool = True
    online: bool = True
    observe_matches_fit: bool = True
    initial_from_data: bool = True
    any_dimensions: bool = True
    deterministic: bool = True


def model_tags(model: Any) -> ModelTags:
    """The tags a model declares through ``__casml_tags__``, or the defaults.

    Parameters
    ----------
    model : object
        A model or a model class.

    Returns
    -------
    ModelTags
        The declared tags.
    """
    declare = getattr(model, "__casml_tags__", None)
    if declare is None:
        return ModelTags()
    declared = declare()
    if isinstance(declared, ModelTags):
        return declared
    known = {f.name for f in fields(ModelTags)}
    unknown = sorted(set(declared) - known)
    assert not unknown, f"__casml_tags__ returned unknown tags {unknown}; known: {sorted(known)}"
    return replace(ModelTags(), **declared)
