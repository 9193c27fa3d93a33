"""Conformance suites for strategies, learners and backends, as library code.

Plugin authors run them on their own classes, the way scikit-learn's
``estimator_checks`` are run on third-party estimators::

    from casml.testing import parametrize_with_checks
    from my_plugin import GaussianKernelScorer

    @parametrize_with_checks([GaussianKernelScorer])
    def test_conformance(check):
        check()

:func:`check_strategy` and :func:`check_learner` yield named checks
(:class:`Check`); calling a check raises ``AssertionError`` saying which rule
is broken.  :func:`check_backend` (from :mod:`casml.backends.checks`) checks
a backend object; :func:`check_model`, :func:`check_policy` and
:func:`check_source` (from :mod:`casml.protocol_checks`) check any
``casml.TransitionModel``, ``casml.Policy`` and ``casml.TrajectorySource``.
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ValidationError

from casml.errors import ConfigError, NotFittedError
from casml.learner.strategies import (
    ALL_STRATEGY_KINDS,
    Retention,
    Retrieval,
    Reuse,
    Revision,
    Scorer,
    Strategy,
)
from casml.protocol_checks import check_model, check_policy, check_source, model_tags

if TYPE_CHECKING:
    from casml.learner.case_base import CaseBase
    from casml.learner.trajectory import Trajectory

__all__ = [
    "Check",
    "StrategyTags",
    "check_backend",
    "check_learner",
    "check_model",
    "check_policy",
    "check_source",
    "check_strategy",
    "model_tags",
    "parametrize_with_checks",
    "strategy_tags",
]

PROTOCOLS = {
    "retrieval": Retrieval,
    "reuse": Reuse,
    "retention": Retention,
    "scoring": Scorer,
    "revision": Revision,
}
"""The protocol a strategy of each kind must satisfy."""


@dataclass(frozen=True)
class Check:
    """One named conformance check; call it to run it.

    Parameters
    ----------
    name : str
        The rule, e.g. ``"check_params_frozen"``.
    subject : str
        What is checked (a class or model name), for test ids.
    func : callable
        Runs the check; raises ``AssertionError`` if the rule is broken.
    """

    name: str
    subject: str
    func: Callable[[], None]

    def __call__(self) -> None:
        self.func()

    @property
    def id(self) -> str:
        """``"<subject>-<name>"``, a pytest id."""
        return f"{self.subject}-{self.name}"


def check_backend(backend: Any, **kwargs: Any) -> None:
    """Check that a backend object follows the :class:`~casml.backends.Backend` rules.

    A re-export that imports the backends package only when called, so that
    strategy authors can use :mod:`casml.testing` without the simulators.

    Parameters
    ----------
    backend : Backend
        The backend to check; it is reset several times and, by default,
        closed at the end.
    **kwargs
        ``actions``, ``seed`` and ``close``, as
        :func:`casml.backends.checks.check_backend` documents them.

    Raises
    ------
    AssertionError
        Naming the first rule broken.

    See Also
    --------
    casml.backends.checks.check_backend : The checks, listed in order.
    """
    from casml.backends.checks import check_backend as _check_backend

    _check_backend(backend, **kwargs)


def _data(n_train: int = 4, n_states: int = 25, seed: int = 0) -> list[Any]:
    from casml.datasets import synthetic_benchmark

    train, _ = synthetic_benchmark(n_train=n_train, n_states=n_states, seed=seed)
    return train


# -- strategies ----------------------------------------------------------------------------------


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
    """

    kind: str
    retrieve_batch: bool = False
    retrieve_mask: bool = False
    similar_mask: bool = False
    adapt: bool = False
    adapt_at: bool = False
    batch_scoring: bool = False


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
    )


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
    yield "check_protocol", plain(_check_protocol)
    yield "check_get_config_round_trip", plain(_check_get_config_round_trip)
    yield "check_in_model", plain(_check_in_model)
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
    - every kind: ``CASML(<kind>=strategy)``, fitted on random episodes,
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


def _bind(func: Callable[..., None], *args: Any, name: str | None = None) -> Callable[[], None]:
    def run() -> None:
        func(*args)

    run.__name__ = name or func.__name__.lstrip("_")
    return run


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
    model = CASML(**{cls.kind: cls()}).fit(train)  # type: ignore[arg-type]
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


# -- the kinds' methods, on random data ----------------------------------------------------------

_DIMS = ((1, 2), (2, 1), (3, 3), (7, 4))
"""(state_dim, action_dim) of the random data; actions mostly of another dimension."""

_N_CASES = 60
_N_QUERIES = 80  # a large batch: at least 64, where the built-in index builds a tail tree
_N_SMALL = 7  # a small batch: the tail is scanned
_TREE_THRESHOLD = 16  # brute_force_threshold of the tree-served case bases
_MODEL_TREE_THRESHOLD = 8  # and of the tree-served model
_RTOL = _ATOL = 1e-10  # float results of a batch form against its single form


@dataclass(frozen=True)
class _Setting:
    """One random data set: a case base and a batch of queries (read-only arrays)."""

    state_dim: int
    action_dim: int
    case_base: CaseBase
    states: NDArray
    actions: NDArray
    random_state: int

    @property
    def n_cases(self) -> int:
        return len(self.case_base)

    def label(self, n_queries: int | None = None) -> str:
        n = len(self.states) if n_queries is None else n_queries
        if self.n_cases == 0:
            served = "empty case base"
        elif self.case_base.index.uses_tree:
            served = f"{self.n_cases} cases, KD-tree and scanned tail"
        else:
            served = f"{self.n_cases} cases, scanned"
        return (
            f"[state_dim={self.state_dim}, action_dim={self.action_dim}, {served}, "
            f"{n} queries, random_state={self.random_state}]"
        )


def _readonly(array: NDArray) -> NDArray:
    """A read-only float copy: a strategy must not write into its inputs."""
    array = np.array(array, dtype=float)
    array.flags.writeable = False
    return array


def _accepts(strategy: Strategy, state_dim: int, action_dim: int) -> bool:
    """Whether the strategy's ``validate_dimensions`` accepts these dimensions."""
    check = getattr(strategy, "validate_dimensions", None)
    if check is None:
        return True
    try:
        check(state_dim, action_dim)
    except ConfigError:
        return False
    return True


def _accepted_dims(cls: type[Strategy]) -> list[tuple[int, int]]:
    dims = [(d, a) for d, a in _DIMS if _accepts(cls(), d, a)]
    assert dims, (
        f"{cls.__name__}.validate_dimensions refuses every (state_dim, action_dim) of the "
        f"checks, {list(_DIMS)}, so none of its methods can be checked"
    )
    return dims


def _random_case_base(
    rng: np.random.Generator, state_dim: int, action_dim: int, n_cases: int, threshold: int
) -> CaseBase:
    """Clustered case states on a grid (exact ties and duplicates), varied actions.

    The states lie within a few millimetres of four centres, on a grid of
    2**-13 m so that equal distances occur; some states repeat.  The actions
    include zeros and parallel, opposite and repeated copies of each other.
    """
    from casml.learner.case_base import CaseBase

    case_base = CaseBase(state_dim, action_dim, brute_force_threshold=threshold)
    centres = rng.uniform(-0.004, 0.004, (4, state_dim))
    states = centres[rng.integers(4, size=n_cases)]
    states = states + rng.normal(0.0, 0.0006, (n_cases, state_dim))
    states = np.round(states * 8192.0) / 8192.0
    repeat = rng.random(n_cases) < 0.15
    states[repeat] = states[rng.integers(n_cases, size=int(repeat.sum()))]
    actions = rng.normal(0.0, 0.001, (n_cases, action_dim))
    copied = rng.random(n_cases) < 0.25
    factors = rng.choice([1.0, 2.0, -1.0], size=int(copied.sum()))
    actions[copied] = actions[rng.integers(n_cases, size=int(copied.sum()))] * factors[:, None]
    actions[rng.random(n_cases) < 0.1] = 0.0
    deltas = rng.normal(0.0, 0.001, (n_cases, state_dim))
    for s, a, d in zip(states, actions, deltas, strict=True):
        case_base.append(s, a, d)
    return case_base


def _random_queries(
    rng: np.random.Generator, case_base: CaseBase, n_queries: int
) -> tuple[NDArray, NDArray]:
    """Query states at 0 to 10 mm of case states, query actions like theirs or not."""
    n, state_dim, action_dim = len(case_base), case_base.state_dim, case_base.action_dim
    if n:
        rows = rng.integers(n, size=n_queries)
        states, actions = case_base.states[rows].copy(), case_base.actions[rows].copy()
    else:
        states = rng.uniform(-0.004, 0.004, (n_queries, state_dim))
        actions = rng.normal(0.0, 0.001, (n_queries, action_dim))
    scale = rng.choice([0.0, 1e-4, 5e-4, 1e-3, 2e-3, 1e-2], size=n_queries)
    states += rng.normal(0.0, 1.0, states.shape) * (scale / np.sqrt(state_dim))[:, None]
    mode = rng.integers(6, size=n_queries)
    actions[mode == 1] *= 2.5  # parallel: cosine 1
    actions[mode == 2] *= -1.0  # opposite: cosine -1
    actions[mode == 3] = 0.0
    near = mode == 4  # a little off: cosines about the usual thresholds
    actions[near] += rng.normal(0.0, 0.0003, (int(near.sum()), action_dim))
    other = mode == 5
    actions[other] = rng.normal(0.0, 0.001, (int(other.sum()), action_dim))
    states[-1], actions[-1] = states[0], actions[0]  # one query twice
    return _readonly(states), _readonly(actions)


def _settings(
    cls: type[Strategy], random_state: int, *, empty: bool = False
) -> Iterator[tuple[Strategy, _Setting]]:
    """A fresh strategy and a data set, for every accepted dimension and case base.

    The case bases: scanned and served by a KD-tree with a scanned tail (and,
    with ``empty=True``, an empty one first).
    """
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        bases = [(0, _TREE_THRESHOLD)] if empty else []
        bases += [(_N_CASES, 16384), (_N_CASES, _TREE_THRESHOLD)]
        for n_cases, threshold in bases:
            case_base = _random_case_base(rng, state_dim, action_dim, n_cases, threshold)
            states, actions = _random_queries(rng, case_base, _N_QUERIES)
            yield cls(), _Setting(state_dim, action_dim, case_base, states, actions, random_state)


def _call(rule: str, call: str, where: str, func: Callable[..., Any], *args: Any) -> Any:
    """``func(*args)``; an exception becomes an AssertionError naming the rule, call and data."""
    try:
        return func(*args)
    except Exception as exc:
        raise AssertionError(f"{rule}; {call} raised {type(exc).__name__}: {exc} {where}") from exc


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"an ndarray of dtype {value.dtype} and shape {value.shape}"
    return f"a {type(value).__name__}"


def _check_array(
    rule: str, what: str, value: Any, dtype: Any, shape: tuple[int, ...], where: str
) -> NDArray:
    """Assert that ``value`` is an ndarray of ``dtype`` (a kind for float) and ``shape``."""
    ok_type = isinstance(value, np.ndarray)
    if ok_type and dtype is np.floating:
        ok_dtype = np.issubdtype(value.dtype, np.floating)
    else:
        ok_dtype = ok_type and value.dtype == np.dtype(dtype)
    expected = "float" if dtype is np.floating else np.dtype(dtype).name
    assert ok_type and ok_dtype and value.shape == shape, (
        f"{rule}; {what} is {_describe(value)}, not an ndarray of {expected} and shape "
        f"{shape} {where}"
    )
    return value


def _check_indices(rule: str, what: str, value: Any, upper: int, where: str) -> NDArray:
    """Assert a 1-d intp array with values in ``[0, upper)``."""
    ok = isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype == np.intp
    assert ok, f"{rule}; {what} is {_describe(value)}, not a 1-d ndarray of intp {where}"
    bad = (value < 0) | (value >= upper)
    assert not bad.any(), (
        f"{rule}; {what} holds {value[bad][:5].tolist()}, outside [0, {upper}) {where}"
    )
    return value


def _mismatch(got: NDArray, want: NDArray) -> tuple[int, ...] | None:
    """Index of the first entry not equal to ``_RTOL``/``_ATOL`` (equal infinities agree)."""
    with np.errstate(invalid="ignore"):
        close = (got == want) | (np.abs(got - want) <= _ATOL + _RTOL * np.abs(want))
    if close.all():
        return None
    return tuple(int(k) for k in np.unravel_index(int(np.argmin(close)), close.shape))


def _check_close(rule: str, what: str, got: NDArray, want: NDArray, where: str) -> None:
    """Assert equal shapes and values equal to ``_RTOL``/``_ATOL``."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, f"{rule}; {what}: shape {got.shape}, not {want.shape} {where}"
    i = _mismatch(got, want)
    if i is not None:
        raise AssertionError(
            f"{rule}; {what}: {got[i].item()!r} at {i}, not {want[i].item()!r} "
            f"(tolerance {_RTOL:g} relative and absolute) {where}"
        )


def _segments(query_index: NDArray, n_queries: int) -> NDArray:
    """Offsets of each query's run in a query_index sorted by query, shape (n_queries + 1,)."""
    return np.searchsorted(query_index, np.arange(n_queries + 1), side="left")


def _random_pairs(
    rng: np.random.Generator, n_queries: int, n_cases: int
) -> tuple[NDArray, NDArray]:
    """(query, case) pairs sorted by query: 0 to 8 cases per query, repeats across queries."""
    counts = rng.integers(0, 9, size=n_queries)
    query_index = np.repeat(np.arange(n_queries, dtype=np.intp), counts)
    case_index = rng.integers(n_cases, size=len(query_index)).astype(np.intp)
    return query_index, case_index


# retrieval


_RETRIEVE = "retrieve must return distinct case indices, a 1-d ndarray of intp"
_RETRIEVE_BATCH = (
    "retrieve_batch must return (query_index, case_index), 1-d ndarrays of intp, sorted by "
    "query, each query's cases exactly retrieve's, in retrieve's order"
)
_RETRIEVE_MASK = (
    "retrieve_mask must return a fresh, writable bool ndarray of shape (n_queries, n_cases), "
    "row q True exactly at retrieve's cases, which retrieve then lists in ascending order"
)


def _check_retrieve_output(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE}"
    for strategy, s in _settings(cls, random_state, empty=True):
        for q in range(len(s.states)):
            call = f"retrieve(case_base, states[{q}])"
            cases = _call(rule, call, s.label(), strategy.retrieve, s.case_base, s.states[q])
            _check_indices(rule, call, cases, s.n_cases, s.label())
            assert len(np.unique(cases)) == len(cases), (
                f"{rule}; {call} lists a case twice: {cases.tolist()} {s.label()}"
            )


def _check_pairs(
    rule: str, call: str, pairs: Any, n_queries: int, s: _Setting
) -> tuple[NDArray, NDArray]:
    where = s.label(n_queries)
    ok = isinstance(pairs, tuple | list) and len(pairs) == 2
    assert ok, f"{rule}; {call} returned {_describe(pairs)}, not a pair of arrays {where}"
    query_index = _check_indices(rule, f"{call}[0] (query_index)", pairs[0], n_queries, where)
    case_index = _check_indices(rule, f"{call}[1] (case_index)", pairs[1], s.n_cases, where)
    assert len(query_index) == len(case_index), (
        f"{rule}; {call} returned {len(query_index)} query indices and {len(case_index)} "
        f"case indices {where}"
    )
    return query_index, case_index


def _check_retrieve_batch_matches_retrieve(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE_BATCH}"
    for strategy, s in _settings(cls, random_state):
        for states in (s.states, s.states[:_N_SMALL]):
            where, n_queries = s.label(len(states)), len(states)
            call = f"retrieve_batch(case_base, states of shape {states.shape})"
            pairs = _call(rule, call, where, strategy.retrieve_batch, s.case_base, states)
            query_index, case_index = _check_pairs(rule, call, pairs, n_queries, s)
            down = np.flatnonzero(np.diff(query_index) < 0)
            if len(down):
                i = int(down[0])
                raise AssertionError(
                    f"{rule}; the pairs are not sorted by query: query_index decreases at pair "
                    f"{i} ({query_index[i]} then {query_index[i + 1]}), so the learner would "
                    f"read each query's cases from the wrong pairs {where}"
                )
            offsets = _segments(query_index, n_queries)
            for q in range(n_queries):
                got = case_index[offsets[q] : offsets[q + 1]]
                call = f"retrieve(case_base, states[{q}])"
                want = _call(rule, call, where, strategy.retrieve, s.case_base, states[q])
                if np.array_equal(got, want):
                    continue
                order = " (the same cases in another order)" if sorted(got) == sorted(want) else ""
                raise AssertionError(
                    f"{rule}; query {q}: retrieve_batch gives cases {got.tolist()}, "
                    f"retrieve {np.asarray(want).tolist()}{order} {where}"
                )


def _check_retrieve_batch_empty(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE_BATCH}, also for an empty case base or batch"
    for strategy, s in _settings(cls, random_state, empty=True):
        empty_states = _readonly(np.empty((0, s.state_dim)))
        batches = [s.states[:_N_SMALL]] if s.n_cases == 0 else [empty_states]
        for states in batches:
            call = f"retrieve_batch(case_base, states of shape {states.shape})"
            pairs = _call(
                rule, call, s.label(len(states)), strategy.retrieve_batch, s.case_base, states
            )
            query_index, _ = _check_pairs(rule, call, pairs, len(states), s)
            assert len(query_index) == 0, (
                f"{rule}; {call} returned {len(query_index)} pairs, not none {s.label(len(states))}"
            )


def _check_retrieve_mask_matches_retrieve(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE_MASK}"
    for strategy, s in _settings(cls, random_state, empty=True):
        empty_states = _readonly(np.empty((0, s.state_dim)))
        for states in (s.states, empty_states):
            where, shape = s.label(len(states)), (len(states), s.n_cases)
            call = f"retrieve_mask(case_base, states of shape {states.shape})"
            mask = _call(rule, call, where, strategy.retrieve_mask, s.case_base, states)
            _check_array(rule, call, mask, bool, shape, where)
            assert mask.flags.writeable, (
                f"{rule}; {call} is read-only: the learner ANDs the reuse mask into it {where}"
            )
            again = _call(rule, call, where, strategy.retrieve_mask, s.case_base, states)
            assert mask.size == 0 or not np.shares_memory(mask, again), (
                f"{rule}; two calls of {call} return views of one array: the learner writes "
                f"into it {where}"
            )
            for q in range(len(states)):
                call = f"retrieve(case_base, states[{q}])"
                want = _call(rule, call, where, strategy.retrieve, s.case_base, states[q])
                want = np.asarray(want)
                got = np.flatnonzero(mask[q])
                if not np.array_equal(np.sort(want), got):
                    raise AssertionError(
                        f"{rule}; query {q}: the mask's row is True at cases {got.tolist()}, "
                        f"retrieve gives {want.tolist()} {where}"
                    )
                assert np.array_equal(want, got), (
                    f"{rule}; query {q}: retrieve lists {want.tolist()}, not in ascending "
                    f"order, so the learner's mask path (ascending) would order the "
                    f"candidates differently {where}"
                )


# reuse


_SIMILAR = (
    "similar must return a bool ndarray of shape (n,), the same for one action per case as "
    "for each query's shared action"
)
_SIMILAR_MASK = (
    "similar_mask must return a bool ndarray of shape (n_queries, n_cases) whose row q is "
    "similar(case_base, every case, actions[q])"
)
_ADAPT = (
    "adapt must return floats of shape (n, state_dim), the same for one action per case as "
    "for each query's shared action"
)


def _check_similar_output(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SIMILAR}"
    for strategy, s in _settings(cls, random_state):
        every = np.arange(s.n_cases, dtype=np.intp)
        none = np.empty(0, dtype=np.intp)
        for q in range(len(s.states)):
            for cases in (every, every[q % 3 :: 3], none):
                call = f"similar(case_base, {len(cases)} cases, actions[{q}])"
                similar = _call(
                    rule, call, s.label(), strategy.similar, s.case_base, cases, s.actions[q]
                )
                _check_array(rule, call, similar, bool, (len(cases),), s.label())


def _check_similar_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SIMILAR}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases])
        query_index, case_index = _random_pairs(rng, len(s.states), s.n_cases)
        rows = _readonly(s.actions[query_index])
        call = f"similar(case_base, {len(case_index)} cases, one action per case)"
        batch = _call(rule, call, s.label(), strategy.similar, s.case_base, case_index, rows)
        _check_array(rule, call, batch, bool, (len(case_index),), s.label())
        offsets = _segments(query_index, len(s.states))
        for q in range(len(s.states)):
            cases = case_index[offsets[q] : offsets[q + 1]]
            call = f"similar(case_base, {len(cases)} cases, actions[{q}])"
            single = _call(
                rule, call, s.label(), strategy.similar, s.case_base, cases, s.actions[q]
            )
            got = batch[offsets[q] : offsets[q + 1]]
            if not np.array_equal(got, single):
                raise AssertionError(
                    f"{rule}; query {q}, cases {cases.tolist()}: {got.tolist()} with one "
                    f"action per case, {np.asarray(single).tolist()} with the shared action "
                    f"{s.label()}"
                )


def _check_similar_mask_matches_similar(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SIMILAR_MASK}"
    for strategy, s in _settings(cls, random_state):
        every = np.arange(s.n_cases, dtype=np.intp)
        empty_actions = _readonly(np.empty((0, s.action_dim)))
        for actions in (s.actions, empty_actions):
            where, shape = s.label(len(actions)), (len(actions), s.n_cases)
            call = f"similar_mask(case_base, actions of shape {actions.shape})"
            mask = _call(rule, call, where, strategy.similar_mask, s.case_base, actions)
            _check_array(rule, call, mask, bool, shape, where)
            for q in range(len(actions)):
                call = f"similar(case_base, every case, actions[{q}])"
                want = _call(rule, call, where, strategy.similar, s.case_base, every, actions[q])
                want = np.asarray(want)
                differ = np.flatnonzero(mask[q] != want)
                if len(differ):
                    c = int(differ[0])
                    raise AssertionError(
                        f"{rule}; query {q}, case {c}: the mask says {bool(mask[q, c])}, "
                        f"similar {bool(want[c])} ({len(differ)} cases differ) {where}"
                    )


def _check_adapt_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_ADAPT}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases])
        query_index, case_index = _random_pairs(rng, len(s.states), s.n_cases)
        rows = _readonly(s.actions[query_index])
        call = f"adapt(case_base, {len(case_index)} cases, one action per case)"
        batch = _call(rule, call, s.label(), strategy.adapt, s.case_base, case_index, rows)
        _check_array(rule, call, batch, np.floating, (len(case_index), s.state_dim), s.label())
        offsets = _segments(query_index, len(s.states))
        for q in range(len(s.states)):
            cases = case_index[offsets[q] : offsets[q + 1]]
            call = f"adapt(case_base, {len(cases)} cases, actions[{q}])"
            single = _call(rule, call, s.label(), strategy.adapt, s.case_base, cases, s.actions[q])
            got = batch[offsets[q] : offsets[q + 1]]
            what = f"query {q}, one action per case against {call}"
            _check_close(rule, what, got, single, s.label())


_ADAPT_AT = (
    "adapt_at must return floats of shape (n, state_dim), the same for one state and action "
    "per case as for each query's shared state and action"
)


def _check_adapt_at_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_ADAPT_AT}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases, 1])
        query_index, case_index = _random_pairs(rng, len(s.states), s.n_cases)
        states, actions = _readonly(s.states[query_index]), _readonly(s.actions[query_index])
        call = f"adapt_at(case_base, {len(case_index)} cases, one state and action per case)"
        batch = _call(
            rule, call, s.label(), strategy.adapt_at, s.case_base, case_index, states, actions
        )
        _check_array(rule, call, batch, np.floating, (len(case_index), s.state_dim), s.label())
        offsets = _segments(query_index, len(s.states))
        for q in range(len(s.states)):
            cases = case_index[offsets[q] : offsets[q + 1]]
            call = f"adapt_at(case_base, {len(cases)} cases, states[{q}], actions[{q}])"
            single = _call(
                rule,
                call,
                s.label(),
                strategy.adapt_at,
                s.case_base,
                cases,
                s.states[q],
                s.actions[q],
            )
            got = batch[offsets[q] : offsets[q + 1]]
            what = f"query {q}, one state and action per case against {call}"
            _check_close(rule, what, got, single, s.label())


# retention


_SHOULD_RETAIN = "should_retain must return a bool, the same for the same experience"


def _check_should_retain_output(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SHOULD_RETAIN}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases])
        for q in range(0, len(s.states), 4):
            size = int(rng.integers(0, 6))
            reused = np.sort(rng.choice(s.n_cases, size=size, replace=False)).astype(np.intp)
            delta = _readonly(rng.normal(0.0, 0.001, s.state_dim))
            predicted = s.case_base.deltas[reused]
            args = (s.case_base, reused, s.states[q], delta, predicted)
            call = f"should_retain(case_base, {size} reused cases, states[{q}], ...)"
            first = _call(rule, call, s.label(), strategy.should_retain, *args)
            assert isinstance(first, bool | np.bool_), (
                f"{rule}; {call} returned {_describe(first)} {s.label()}"
            )
            again = _call(rule, call, s.label(), strategy.should_retain, *args)
            assert bool(again) == bool(first), (
                f"{rule}; {call} returned {first}, then {again} {s.label()}"
            )


# scoring


_SCORER_FIT = (
    "fit(states, lengths, rng) must return self, and log_likelihood one float per candidate, "
    "not NaN or +inf"
)
_SCORER_SEED = "fit must give one fitted scorer for one seed (equal log-likelihoods)"
_SCORER_BATCH = (
    "log_likelihood(states, candidates, query_index) must equal log_likelihood(states[q:q+1], "
    "candidates of q) query by query"
)


def _scoring_data(
    rng: np.random.Generator, state_dim: int, action_dim: int
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Observed states and lengths, query states, their candidates and query_index."""
    episodes = _random_trajectories(rng, state_dim, action_dim)
    observed = _readonly(np.concatenate([e.states for e in episodes]))
    lengths = np.array([len(e.states) for e in episodes])
    rows = rng.integers(len(observed), size=40)
    states = _readonly(observed[rows] + rng.normal(0.0, 0.0005, (40, state_dim)))
    counts = rng.integers(0, 7, size=40)
    counts[0] = 5
    query_index = np.repeat(np.arange(40, dtype=np.intp), counts)
    candidates = states[query_index] + rng.normal(0.0, 0.002, (len(query_index), state_dim))
    return observed, lengths, states, _readonly(candidates), query_index


def _fitted(
    rule: str, where: str, cls: type[Strategy], observed: NDArray, lengths: NDArray, seed: int
) -> Strategy:
    scorer = cls()
    call = f"fit(states of shape {observed.shape}, lengths, rng)"
    rng = np.random.default_rng(seed)
    fitted = _call(rule, call, where, scorer.fit, observed, lengths, rng)
    assert fitted is scorer, f"{rule}; {call} returned {_describe(fitted)}, not self {where}"
    return scorer


def _check_scorer_fit(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SCORER_FIT}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        observed, lengths, states, candidates, _ = _scoring_data(rng, state_dim, action_dim)
        where = f"[state_dim={state_dim}, action_dim={action_dim}, random_state={random_state}]"
        scorer = _fitted(rule, where, cls, observed, lengths, random_state)
        for n in (5, 1):
            call = f"log_likelihood(states[:1], {n} candidates)"
            ll = _call(rule, call, where, scorer.log_likelihood, states[:1], candidates[:n])
            _check_array(rule, call, ll, np.floating, (n,), where)
            assert not (np.isnan(ll) | (ll == np.inf)).any(), f"{rule}; {call} gave {ll} {where}"


def _check_scorer_fit_reproducible(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SCORER_SEED}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        observed, lengths, states, candidates, _ = _scoring_data(rng, state_dim, action_dim)
        where = f"[state_dim={state_dim}, action_dim={action_dim}, random_state={random_state}]"
        scores = []
        for _ in range(2):
            scorer = _fitted(rule, where, cls, observed, lengths, random_state)
            call = "log_likelihood(states[:1], candidates)"
            scores.append(
                _call(rule, call, where, scorer.log_likelihood, states[:1], candidates[:5])
            )
        _check_close(rule, "two fits with generators of one seed", scores[1], scores[0], where)


def _check_log_likelihood_batch(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SCORER_BATCH}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        observed, lengths, states, candidates, query_index = _scoring_data(
            rng, state_dim, action_dim
        )
        where = (
            f"[state_dim={state_dim}, action_dim={action_dim}, {len(states)} queries, "
            f"{len(candidates)} candidates, random_state={random_state}]"
        )
        scorer = _fitted(rule, where, cls, observed, lengths, random_state)
        call = f"log_likelihood(states, candidates, query_index) of {len(states)} queries"
        batch = _call(rule, call, where, scorer.log_likelihood, states, candidates, query_index)
        _check_array(rule, call, batch, np.floating, (len(candidates),), where)
        offsets = _segments(query_index, len(states))
        for q in range(len(states)):
            rows = slice(offsets[q], offsets[q + 1])
            if rows.start == rows.stop:
                continue
            call = f"log_likelihood(states[{q}:{q + 1}], its {rows.stop - rows.start} candidates)"
            single = _call(
                rule, call, where, scorer.log_likelihood, states[q : q + 1], candidates[rows]
            )
            _check_close(rule, f"query {q}, batch against {call}", batch[rows], single, where)
        rows = slice(offsets[0], offsets[1])
        zeros = np.zeros(rows.stop, dtype=np.intp)
        call = "log_likelihood(states[:1], candidates of query 0, query_index of zeros)"
        explicit = _call(
            rule, call, where, scorer.log_likelihood, states[:1], candidates[rows], zeros
        )
        _check_close(rule, f"{call} against query_index=None", explicit, batch[rows], where)


# the learner


_MODEL_BATCH = (
    "CASML(<kind>=strategy).successors_batch(states, actions)[q] must equal "
    "successors(states[q], actions[q]) (cases, states, log-likelihoods, probabilities)"
)


def _random_trajectories(
    rng: np.random.Generator,
    state_dim: int,
    action_dim: int,
    n_episodes: int = 4,
    n_steps: int = 25,
) -> list[Trajectory]:
    """Episodes that retrace one noisy plan from nearby starts, steps of about 1 mm."""
    from casml.learner.trajectory import Trajectory

    mixing = rng.normal(0.0, 1.0, (action_dim, state_dim)) / np.sqrt(action_dim * state_dim)
    plan = rng.normal(0.0, 0.001, (n_steps, action_dim))
    episodes = []
    for _ in range(n_episodes):
        actions = plan * (1.0 + rng.normal(0.0, 0.05, (n_steps, 1)))
        actions += rng.normal(0.0, 0.00005, actions.shape)
        deltas = actions @ mixing + rng.normal(0.0, 0.00002, (n_steps, state_dim))
        start = rng.normal(0.0, 0.0002, state_dim)
        states = start + np.vstack([np.zeros(state_dim), np.cumsum(deltas, axis=0)])
        episodes.append(Trajectory(states, actions))
    return episodes


def _model_queries(rng: np.random.Generator, episodes: list[Trajectory]) -> tuple[NDArray, NDArray]:
    """Every observed (state, action), then copies moved by up to 2 mm, some actions reversed."""
    states = np.concatenate([e.states[:-1] for e in episodes])
    actions = np.concatenate([e.actions for e in episodes])
    moved = states + rng.normal(0.0, 1.0, states.shape) * rng.choice([2e-4, 1e-3, 2e-3])
    turned = actions * rng.choice([1.0, 1.0, -1.0], size=(len(actions), 1))
    return _readonly(np.vstack([states, moved])), _readonly(np.vstack([actions, turned]))


def _check_model_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    from casml.learner.model import CASML

    rule = f"{cls.__name__}: {_MODEL_BATCH}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        train = _random_trajectories(rng, state_dim, action_dim)
        states, actions = _model_queries(rng, train)
        for threshold in (16384, _MODEL_TREE_THRESHOLD):
            kwargs: dict[str, Any] = {cls.kind: cls(), "brute_force_threshold": threshold}
            fit = f"CASML(**{kwargs}).fit(episodes)"
            model = _call(rule, fit, f"[random_state={random_state}]", CASML(**kwargs).fit, train)
            served = "KD-tree" if model.case_base.index.uses_tree else "scanned"
            where = (
                f"[state_dim={state_dim}, action_dim={action_dim}, {len(model.case_base)} "
                f"cases, {served}, {len(states)} queries, random_state={random_state}]"
            )
            call = f"successors_batch(states of shape {states.shape}, actions)"
            batch = _call(rule, call, where, model.successors_batch, states, actions)
            assert len(batch) == len(states), f"{rule}; {call} holds {len(batch)} queries {where}"
            singles = []
            for q in range(len(states)):
                call = f"successors(states[{q}], actions[{q}])"
                single = _call(rule, call, where, model.successors, states[q], actions[q])
                got = batch[q]
                if not np.array_equal(got.cases, single.cases):
                    raise AssertionError(
                        f"{rule}; query {q}: successors_batch gives cases {got.cases.tolist()}, "
                        f"successors {single.cases.tolist()} {where}"
                    )
                singles.append(single)
            # the cases agree query by query, so the flat arrays line up row by row
            for field in ("states", "log_likelihoods", "probs"):
                got = getattr(batch, field)
                want = np.concatenate([getattr(x, field) for x in singles]).reshape(got.shape)
                i = _mismatch(got, want)
                if i is not None:
                    q = int(np.searchsorted(batch.offsets, i[0], side="right")) - 1
                    row = i[0] - int(batch.offsets[q])
                    raise AssertionError(
                        f"{rule}; query {q}, candidate {row}: successors_batch's {field} "
                        f"{got[i].item()!r}, successors' {want[i].item()!r} (tolerance "
                        f"{_RTOL:g} relative and absolute) {where}"
                    )


# -- revision ------------------------------------------------------------------------------------


def _revised(cls: type[Strategy], random_state: int, state_dim: int, action_dim: int) -> Any:
    """A model revising with ``cls()`` fitted on random episodes, and those episodes."""
    from casml.learner.model import CASML

    rng = np.random.default_rng([random_state, state_dim, action_dim, 11])
    train = _random_trajectories(rng, state_dim, action_dim, n_episodes=6)
    model = CASML(revision=cls(), random_state=random_state, brute_force_threshold=8)
    return model.fit(train), train


def _case_base_arrays(model: Any) -> tuple[NDArray, ...]:
    cb = model.case_base
    return (cb.states, cb.actions, cb.deltas, cb.action_norms, cb.action_units)


def _check_revised_case_base_valid(cls: type[Strategy], random_state: int) -> None:
    for state_dim, action_dim in _accepted_dims(cls):
        model, _ = _revised(cls, random_state, state_dim, action_dim)
        where = f"[state_dim={state_dim}, action_dim={action_dim}, random_state={random_state}]"
        rule = f"{cls.__name__}: a revised case base must stay valid"
        cb = model.case_base
        n = len(cb)
        assert 1 <= n <= model.n_observations_, (
            f"{rule}; {n} cases from {model.n_observations_} experiences {where}"
        )
        for name, value in zip(
            ("states", "actions", "deltas", "action_norms", "action_units"),
            _case_base_arrays(model),
            strict=True,
        ):
            assert len(value) == n and np.isfinite(value).all(), (
                f"{rule}; case_base.{name} has {len(value)} rows or a non-finite value {where}"
            )
        norms = np.sqrt(np.einsum("ij,ij->i", cb.actions, cb.actions))
        assert np.allclose(cb.action_norms, norms, rtol=1e-12, atol=0), (
            f"{rule}; case_base.action_norms are not the norms of the actions {where}"
        )
        units = np.divide(
            cb.actions, norms[:, None], out=np.zeros_like(cb.actions), where=norms[:, None] > 0
        )
        assert np.allclose(cb.action_units, units, rtol=1e-12, atol=1e-15), (
            f"{rule}; case_base.action_units are not the unit actions {where}"
        )
        assert len(cb.index) == n, f"{rule}; the index holds {len(cb.index)} of {n} cases {where}"
        qi, ci = cb.index.within_batch(np.array(cb.states), 0.0)
        found = np.zeros(n, dtype=bool)
        found[ci[ci == qi]] = True
        assert found.all(), (
            f"{rule}; the neighbour index does not find case {int(np.argmin(found))} at its "
            f"own state {where}"
        )
        before = [a.copy() for a in _case_base_arrays(model)]
        model.revise()
        for a, b in zip(before, _case_base_arrays(model), strict=True):
            assert np.array_equal(a, b), f"{rule}; revise() with nothing pending changed it {where}"


def _check_revision_deterministic(cls: type[Strategy], random_state: int) -> None:
    for state_dim, action_dim in _accepted_dims(cls):
        one, _ = _revised(cls, random_state, state_dim, action_dim)
        two, _ = _revised(cls, random_state, state_dim, action_dim)
        for a, b in zip(_case_base_arrays(one), _case_base_arrays(two), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (
                f"{cls.__name__}: two fits with random_state={random_state} give different "
                f"case bases [state_dim={state_dim}, action_dim={action_dim}]"
            )


def _check_revision_fit_matches_observe(cls: type[Strategy], random_state: int) -> None:
    from casml.learner.model import CASML

    for state_dim, action_dim in _accepted_dims(cls):
        fitted, train = _revised(cls, random_state, state_dim, action_dim)
        streamed = CASML(revision=cls(), random_state=random_state, brute_force_threshold=8)
        for episode in train:
            for t in range(len(episode.actions)):
                streamed.observe(
                    episode.states[t],
                    episode.actions[t],
                    episode.states[t + 1],
                    new_episode=t == 0,
                )
        streamed.revise()
        for a, b in zip(_case_base_arrays(fitted), _case_base_arrays(streamed), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (
                f"{cls.__name__}: fit(episodes) and observe(...) of the same episodes then "
                f"revise() give different case bases ({len(fitted.case_base)} and "
                f"{len(streamed.case_base)} cases) [state_dim={state_dim}, "
                f"action_dim={action_dim}, random_state={random_state}]"
            )


def _check_revision_state_round_trip(cls: type[Strategy], random_state: int) -> None:
    import tempfile
    from pathlib import Path

    from casml.learner.model_file import load_model

    for state_dim, action_dim in _accepted_dims(cls):
        model, train = _revised(cls, random_state, state_dim, action_dim)
        with tempfile.TemporaryDirectory() as folder:
            loaded = load_model(model.save(Path(folder) / "model.npz"))
        extra = train[0]
        for m in (model, loaded):
            for t in range(len(extra.actions)):
                m.observe(
                    extra.states[t], extra.actions[t], extra.states[t + 1], new_episode=t == 0
                )
            m.revise()
        for a, b in zip(_case_base_arrays(model), _case_base_arrays(loaded), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (
                f"{cls.__name__}: a saved and loaded model learns an episode differently from "
                f"the original (its get_state/set_state lose something) [state_dim={state_dim}, "
                f"action_dim={action_dim}, random_state={random_state}]"
            )


# -- learners ------------------------------------------------------------------------------------


def check_learner(learner: Any) -> Iterator[Check]:
    """The conformance checks of a CASML-like learner (scikit-learn's rules, ported).

    The rules: ``__init__`` only stores its arguments (no other attribute);
    an unfitted model raises ``NotFittedError`` from ``case_base`` and
    ``successors``; ``fit`` returns ``self``; ``fit`` adds no public attribute
    and changes no parameter; a second ``fit`` discards the first
    (idempotent); ``sklearn.base.clone`` gives an unfitted copy with equal
    parameters; ``set_params`` changes what the next ``fit`` does; and
    ``get_config`` round-trips through ``from_config``.

    Parameters
    ----------
    learner : casml.CASML or a subclass, unfitted
        The model to check; it is cloned for each check and never mutated.

    Yields
    ------
    Check
    """
    subject = type(learner).__name__
    for func in (
        _check_init_stores_params,
        _check_unfitted_raises,
        _check_fit_returns_self,
        _check_fit_keeps_params,
        _check_fit_idempotent,
        _check_clone,
        _check_set_params,
        _check_config_round_trip,
    ):
        yield Check(func.__name__.lstrip("_"), subject, _bind(func, learner))


def _fresh(learner: Any) -> Any:
    from sklearn.base import clone

    return clone(learner)


def _check_init_stores_params(learner: Any) -> None:
    model = type(learner)(**learner.get_params(deep=False))
    params = set(model.get_params(deep=False))
    # a parameter at its default may be answered by a class attribute (CASML.revision)
    attributes = set(vars(model)) | {
        p for p in params if p not in vars(model) and p in dir(type(model))
    }
    assert attributes == params, (
        f"{type(model).__name__}.__init__ sets {sorted(attributes - params)} beyond its "
        f"arguments (or misses {sorted(params - attributes)})"
    )


def _check_unfitted_raises(learner: Any) -> None:
    model = _fresh(learner)
    for name, call in (
        ("case_base", lambda: model.case_base),
        ("successors", lambda: model.successors(np.zeros(3), np.zeros(3))),
    ):
        try:
            call()
        except NotFittedError:
            continue
        raise AssertionError(
            f"an unfitted {type(model).__name__}.{name} did not raise NotFittedError"
        )


def _check_fit_returns_self(learner: Any) -> None:
    model = _fresh(learner)
    assert model.fit(_data()) is model, f"{type(model).__name__}.fit does not return self"


def _check_fit_keeps_params(learner: Any) -> None:
    model = _fresh(learner)
    before = {k: copy.deepcopy(v) for k, v in model.get_params(deep=False).items()}
    public_before = {k for k in vars(model) if not k.startswith("_")}
    model.fit(_data())
    after = model.get_params(deep=False)
    changed = [k for k in before if repr(before[k]) != repr(after[k])]
    assert not changed, f"{type(model).__name__}.fit changed the parameters {changed}"
    added = {
        k for k in vars(model) if not k.startswith("_") and not k.endswith("_")
    } - public_before
    assert not added, (
        f"{type(model).__name__}.fit added public attributes {sorted(added)}; fitted state "
        "ends in '_'"
    )


def _summary(model: Any, data: list[Any]) -> tuple[int, list[float]]:
    episode = data[0]
    succ = model.successors(episode.states[5], episode.actions[5])
    return len(model.case_base), [float(x) for x in np.asarray(succ.probs)]


def _check_fit_idempotent(learner: Any) -> None:
    data, other = _data(), _data(n_train=2, n_states=15, seed=1)
    once = _summary(_fresh(learner).fit(data), data)
    model = _fresh(learner).fit(other).fit(data)
    twice = _summary(model, data)
    assert once[0] == twice[0], (
        f"{type(model).__name__}: fit after fit kept {twice[0]} cases, a single fit {once[0]}"
    )
    assert np.allclose(once[1], twice[1]), (
        f"{type(model).__name__}: fit after fit predicts {twice[1]}, a single fit {once[1]}"
    )


def _check_clone(learner: Any) -> None:
    from sklearn.base import clone

    fitted = _fresh(learner).fit(_data())
    copy_ = clone(fitted)
    assert repr(copy_.get_params(deep=False)) == repr(fitted.get_params(deep=False)), (
        f"clone of a {type(fitted).__name__} has different parameters"
    )
    try:
        copy_.case_base  # noqa: B018 - the property raises when unfitted
    except NotFittedError:
        return
    raise AssertionError(f"clone of a fitted {type(fitted).__name__} is fitted")


def _check_set_params(learner: Any) -> None:
    model = _fresh(learner)
    assert model.set_params(retrieval={"name": "knn", "k": 1}) is model, (
        f"{type(model).__name__}.set_params does not return self"
    )
    model.fit(_data())
    config = model.get_config()["retrieval"]
    assert config == {"name": "knn", "k": 1}, (
        f"after set_params(retrieval=knn k=1) the fitted retrieval is {config}"
    )


def _check_config_round_trip(learner: Any) -> None:
    model = _fresh(learner)
    config = model.get_config()
    rebuilt = type(model).from_config(copy.deepcopy(config))
    assert rebuilt.get_config() == config, (
        f"{type(model).__name__}.from_config(get_config()) gives {rebuilt.get_config()}, "
        f"not {config}"
    )


# -- pytest --------------------------------------------------------------------------------------


def _checks_for(obj: Any, random_state: int) -> Iterator[Check]:
    if isinstance(obj, type) and issubclass(obj, Strategy):
        return check_strategy(obj, random_state=random_state)
    if hasattr(obj, "get_params") and hasattr(obj, "fit"):
        return check_learner(obj)
    raise TypeError(f"parametrize_with_checks takes strategy classes and CASML models, got {obj!r}")


def parametrize_with_checks(objects: Iterable[Any], *, random_state: int = 0) -> Any:
    """A pytest decorator running every conformance check of each object as its own test.

    Parameters
    ----------
    objects : iterable
        Strategy classes (:func:`check_strategy`) and unfitted CASML models
        (:func:`check_learner`).
    random_state : int, default=0
        Seed of the strategy checks' random data (:func:`check_strategy`).

    Returns
    -------
    decorator
        ``pytest.mark.parametrize("check", ...)`` with ids ``<subject>-<check>``;
        the test function takes one argument, ``check``, and calls it.

    Examples
    --------
    >>> import casml
    >>> from casml.testing import parametrize_with_checks
    >>> @parametrize_with_checks([casml.CASML()])
    ... def test_casml(check):
    ...     check()
    """
    import pytest

    checks = [check for obj in objects for check in _checks_for(obj, random_state)]
    return pytest.mark.parametrize("check", checks, ids=[c.id for c in checks])
