"""The conformance suite of learner strategies: :func:`check_strategy`.

The declarative rules every strategy follows (kind and name, a frozen
pydantic ``Params``, value semantics, its protocol, a config round trip);
the behaviour checks of each kind are in :mod:`casml.testing.strategy_behaviour`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ValidationError

from casml.errors import ConfigError
from casml.learner.strategies import (
    ALL_STRATEGY_KINDS,
    Retention,
    Retrieval,
    Reuse,
    Revision,
    Scorer,
    Strategy,
)

if TYPE_CHECKING:
    pass

from casml.testing.base import Check, _bind, _data
from casml.testing.revision import (
    _check_model_batch_matches_single,
    _check_revised_case_base_valid,
    _check_revision_deterministic,
    _check_revision_fit_matches_observe,
    _check_revision_state_round_trip,
)
from casml.testing.strategy_behaviour import (
    _check_adapt_at_batch_matches_single,
    _check_adapt_batch_matches_single,
    _check_log_likelihood_batch,
    _check_retrieve_batch_empty,
    _check_retrieve_batch_matches_retrieve,
    _check_retrieve_mask_matches_retrieve,
    _check_retrieve_output,
    _check_scorer_fit,
    _check_scorer_fit_reproducible,
    _check_should_retain_output,
    _check_similar_batch_matches_single,
    _check_similar_mask_matches_similar,
    _check_similar_output,
)
from casml.testing.tags import StrategyTags, strategy_tags

__all__ = ["PROTOCOLS", "check_strategy"]

PROTOCOLS = {
    "retrieval": Retrieval,
    "reuse": Reuse,
    "retention": Retention,
    "scoring": Scorer,
    "revision": Revision,
}
"""The protocol a strategy of each kind must satisfy."""


_StrategyCheck = Callable[[type[Strategy], int], None]


def _strategy_checks(tags: StrategyTags) -> Iterator[tuple[str, _StrategyCheck]]:
    def plain(func: Callable[[type[Strategy]], None]) -> _StrategyCheck:
        return lambda cls, random_state: func(cls)

    yield "check_kind_and_name", plain(_check_kind_and_name)
    yield "check_params_model", plain(_check_params_model)
    yield "check_constructs_with_defaults", plain(_check_constructs_with_defaults)
    yield "check_params_frozen", plain(_check_params_frozen)
    yield "check_unknown_parameter_rejected", plain(_check_unknown_parameter_rejected)
    yield "check_value_semantics", plain(_check_value_semantics)
    yield "check_get_config_round_trip", plain(_check_get_config_round_trip)
    yield "check_in_model", plain(_check_in_model)
    if tags.chosen_at_fit:  # replaced by the strategy it chooses: no protocol of its own
        return
    yield "check_protocol", plain(_check_protocol)
    if tags.kind == "retrieval":
        yield "check_retrieve_output", _check_retrieve_output
    if tags.retrieve_batch:
        yield "check_retrieve_batch_matches_retrieve", _check_retrieve_batch_matches_retrieve
        yield "check_retrieve_batch_empty", _check_retrieve_batch_empty
    if tags.retrieve_mask:
        yield "check_retrieve_mask_matches_retrieve", _check_retrieve_mask_matches_retrieve
    if tags.kind == "reuse":
        yield "check_similar_output", _check_similar_output
        yield "check_similar_batch_matches_single", _check_similar_batch_matches_single
    if tags.similar_mask:
        yield "check_similar_mask_matches_similar", _check_similar_mask_matches_similar
    if tags.adapt:
        yield "check_adapt_batch_matches_single", _check_adapt_batch_matches_single
    if tags.adapt_at:
        yield "check_adapt_at_batch_matches_single", _check_adapt_at_batch_matches_single
    if tags.kind == "retention":
        yield "check_should_retain_output", _check_should_retain_output
    if tags.kind == "scoring":
        yield "check_scorer_fit", _check_scorer_fit
        yield "check_scorer_fit_reproducible", _check_scorer_fit_reproducible
    if tags.batch_scoring:
        yield "check_log_likelihood_batch_matches_single", _check_log_likelihood_batch
    if tags.kind == "revision":
        yield "check_revised_case_base_valid", _check_revised_case_base_valid
        yield "check_revision_deterministic", _check_revision_deterministic
        yield "check_revision_fit_matches_observe", _check_revision_fit_matches_observe
        yield "check_revision_state_round_trip", _check_revision_state_round_trip
    if tags.kind in ALL_STRATEGY_KINDS:
        yield "check_model_batch_matches_single", _check_model_batch_matches_single


def check_strategy(strategy_cls: type[Strategy], *, random_state: int = 0) -> Iterator[Check]:
    """The conformance checks of a strategy class, chosen by its tags.

    Every class gets the rules of a strategy: ``kind`` is one of
    ``STRATEGY_KINDS`` and ``name`` is set; the ``Params`` model is a pydantic
    model, frozen, forbidding unknown keys, with a default and a description
    (with units) for every field; the class builds with no arguments; its
    parameters cannot be changed after construction; an unknown parameter
    raises ``casml.ConfigError`` naming it; equal parameters make equal,
    hashable objects; an instance satisfies the kind's protocol;
    ``get_config()`` rebuilds an equal object through a
    :class:`~casml.registry.Registry`; and a CASML model with
    the strategy fits and predicts (probabilities summing to 1).

    Then the rules of its kind and of the optional methods it defines
    (:func:`strategy_tags`), on random data (a seeded
    :class:`numpy.random.Generator`) of state and action dimensions
    (1, 2), (2, 1), (3, 3) and (7, 4) (those the strategy's
    ``validate_dimensions`` accepts), with case bases that are empty,
    scanned, or served by a KD-tree and a scanned tail:

    - retrieval: ``retrieve`` gives distinct ``intp`` case indices;
      ``retrieve_batch`` gives ``intp`` pairs sorted by query, each query's
      cases exactly ``retrieve``'s, in ``retrieve``'s order, including for an
      empty case base and an empty batch; ``retrieve_mask`` is a fresh
      ``bool`` array whose row q is True exactly at ``retrieve``'s cases,
      which ``retrieve`` then lists in ascending order.
    - reuse: ``similar`` gives a ``bool`` array, the same for one query
      action per case as for each query's shared action; ``similar_mask``
      row q equals ``similar`` of every case with action q; ``adapt`` with one
      action per case equals it with each query's shared action.
    - retention: ``should_retain`` gives the same ``bool`` twice.
    - revision: a model that revises after each episode has a valid case
      base (finite columns, the cached action norms and unit actions of its
      actions, a neighbour index that finds every case at its own state, no
      more cases than experiences, :meth:`casml.CASML.revise` with nothing
      pending changes nothing); one ``random_state`` gives one case base, bit
      for bit; ``fit`` equals ``observe`` of the same episodes followed by
      ``revise()``; a saved and loaded model (the strategy's
      ``get_state``/``set_state``) learns a further episode exactly as the
      original.
    - scoring: ``fit`` returns ``self``; one seed gives one fitted scorer;
      ``log_likelihood`` gives one float (not NaN) per candidate, and with
      ``query_index`` the same values as query by query.
    - every kind: ``CASML.paper(<kind>=strategy)``, fitted on random episodes,
      gives ``successors_batch(states, actions)[q]`` equal to
      ``successors(states[q], actions[q])``, with the case base scanned and
      with a KD-tree.

    Integer and boolean results must be equal; float results equal to a
    relative and absolute 1e-10.

    Parameters
    ----------
    strategy_cls : type of Strategy
        The class to check.
    random_state : int, default=0
        Seed of the random data; a failure message names it.

    Yields
    ------
    Check
        One per rule.

    See Also
    --------
    strategy_tags : What decides which checks run.
    """
    subject = getattr(strategy_cls, "__name__", repr(strategy_cls))
    for name, func in _strategy_checks(strategy_tags(strategy_cls)):
        yield Check(name, subject, _bind(func, strategy_cls, random_state, name=name))


def _check_kind_and_name(cls: type[Strategy]) -> None:
    assert isinstance(cls, type) and issubclass(cls, Strategy), (
        f"{cls!r} is not a casml.learner.strategies.Strategy subclass"
    )
    assert cls.kind in ALL_STRATEGY_KINDS, (
        f"{cls.__name__}.kind is {cls.kind!r}; expected one of {', '.join(ALL_STRATEGY_KINDS)}"
    )
    assert isinstance(cls.name, str) and cls.name, f"{cls.__name__}.name must be a non-empty str"


def _check_params_model(cls: type[Strategy]) -> None:
    params = cls.Params
    assert isinstance(params, type) and issubclass(params, BaseModel), (
        f"{cls.__name__}.Params must be a pydantic model class, got {params!r}"
    )
    config = params.model_config
    assert config.get("frozen") is True, f"{cls.__name__}.Params must be frozen"
    assert config.get("extra") == "forbid", f"{cls.__name__}.Params must set extra='forbid'"
    assert "name" not in params.model_fields, (
        f"{cls.__name__}.Params may not have a field 'name' (it selects the strategy in a config)"
    )
    for field, info in params.model_fields.items():
        assert not info.is_required(), (
            f"{cls.__name__}.Params.{field} needs a default (a config may omit it)"
        )
        assert info.description, (
            f"{cls.__name__}.Params.{field} needs a description, with its units"
        )
    params.model_json_schema()


def _check_constructs_with_defaults(cls: type[Strategy]) -> None:
    strategy = cls()
    assert isinstance(strategy.params, cls.Params), (
        f"{cls.__name__}().params is a {type(strategy.params).__name__}, not {cls.__name__}.Params"
    )


def _check_params_frozen(cls: type[Strategy]) -> None:
    strategy = cls()
    for field in cls.Params.model_fields:
        value = getattr(strategy.params, field)
        try:
            setattr(strategy.params, field, value)
        except (ValidationError, TypeError, AttributeError):
            continue
        raise AssertionError(
            f"{cls.__name__}.params.{field} can be assigned; Params must be frozen"
        )


def _check_unknown_parameter_rejected(cls: type[Strategy]) -> None:
    try:
        cls(not_a_parameter=1)
    except ConfigError as exc:
        paths = [issue.path for issue in exc.errors]
        assert any(p.endswith("not_a_parameter") for p in paths), (
            f"{cls.__name__}(not_a_parameter=1) raised ConfigError without naming the "
            f"parameter: {paths}"
        )
        return
    raise AssertionError(f"{cls.__name__}(not_a_parameter=1) did not raise casml.ConfigError")


def _check_value_semantics(cls: type[Strategy]) -> None:
    a, b = cls(), cls()
    assert a == b, f"two {cls.__name__}() with equal parameters are not equal"
    assert hash(a) == hash(b), f"two equal {cls.__name__}() have different hashes"
    assert cls.__name__ in repr(a), f"repr of a {cls.__name__} does not name its class"


def _check_protocol(cls: type[Strategy]) -> None:
    protocol = PROTOCOLS[cls.kind]
    assert isinstance(cls(), protocol), (
        f"{cls.__name__} (kind {cls.kind!r}) lacks a method of "
        f"casml.learner.strategies.{protocol.__name__}"
    )


def _check_get_config_round_trip(cls: type[Strategy]) -> None:
    from casml.registry import Registry

    registry = Registry()
    registry.add(cls.kind, cls.name, cls, plugin="casml.testing")
    strategy = cls()
    config = strategy.get_config()
    assert config.get("name") == cls.name, (
        f"{cls.__name__}().get_config()['name'] is {config.get('name')!r}, not {cls.name!r}"
    )
    rebuilt = registry.create_strategy(cls.kind, copy.deepcopy(config))
    assert rebuilt == strategy, f"{cls.__name__}: create(kind, get_config()) gave {rebuilt!r}"
    assert rebuilt.get_config() == config, f"{cls.__name__}: get_config() does not round-trip"


def _check_in_model(cls: type[Strategy]) -> None:
    from casml.learner.model import CASML

    train = _data()
    model = CASML.paper(**{cls.kind: cls()}).fit(train)
    episode = train[0]
    succ = model.successors(episode.states[3], episode.actions[3])
    probs = np.asarray(succ.probs)
    assert probs.ndim == 1 and len(probs) == len(succ.states), (
        f"a CASML model with {cls.__name__}: successors probs/states lengths differ"
    )
    if len(probs):
        assert np.isfinite(probs).all() and np.all(probs >= 0), (
            f"a CASML model with {cls.__name__}: probabilities {probs} are not finite and >= 0"
        )
        assert abs(probs.sum() - 1.0) < 1e-9, (
            f"a CASML model with {cls.__name__}: probabilities sum to {probs.sum()}, not 1"
        )
