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
a backend object.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from casml.errors import ConfigError, NotFittedError
from casml.strategies import STRATEGY_KINDS, Retention, Retrieval, Reuse, Scorer, Strategy

__all__ = [
    "Check",
    "check_backend",
    "check_learner",
    "check_strategy",
    "parametrize_with_checks",
]

PROTOCOLS = {"retrieval": Retrieval, "reuse": Reuse, "retention": Retention, "scoring": Scorer}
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


def _strategy_checks(cls: type[Strategy]) -> Iterator[tuple[str, Callable[[type[Strategy]], None]]]:
    yield "check_kind_and_name", _check_kind_and_name
    yield "check_params_model", _check_params_model
    yield "check_constructs_with_defaults", _check_constructs_with_defaults
    yield "check_params_frozen", _check_params_frozen
    yield "check_unknown_parameter_rejected", _check_unknown_parameter_rejected
    yield "check_value_semantics", _check_value_semantics
    yield "check_protocol", _check_protocol
    yield "check_get_config_round_trip", _check_get_config_round_trip
    yield "check_in_model", _check_in_model


def check_strategy(strategy_cls: type[Strategy]) -> Iterator[Check]:
    """The conformance checks of a strategy class.

    The rules: ``kind`` is one of ``STRATEGY_KINDS`` and ``name`` is set; the
    ``Params`` model is a pydantic model, frozen, forbidding unknown keys,
    with a default and a description (with units) for every field; the class
    builds with no arguments; its parameters cannot be changed after
    construction; an unknown parameter raises ``casml.ConfigError`` naming it;
    equal parameters make equal, hashable objects; an instance satisfies the
    kind's protocol; ``get_config()`` rebuilds an equal object through a
    :class:`~casml.plugins.registry.StrategyRegistry`; and a CASML model with
    the strategy fits and predicts (probabilities summing to 1).

    Parameters
    ----------
    strategy_cls : type of Strategy
        The class to check.

    Yields
    ------
    Check
        One per rule.
    """
    subject = getattr(strategy_cls, "__name__", repr(strategy_cls))
    for name, func in _strategy_checks(strategy_cls):
        yield Check(name, subject, _bind(func, strategy_cls))


def _bind(func: Callable[[Any], None], arg: Any) -> Callable[[], None]:
    def run() -> None:
        func(arg)

    run.__name__ = func.__name__.lstrip("_")
    return run


def _check_kind_and_name(cls: type[Strategy]) -> None:
    assert isinstance(cls, type) and issubclass(cls, Strategy), (
        f"{cls!r} is not a casml.strategies.Strategy subclass"
    )
    assert cls.kind in STRATEGY_KINDS, (
        f"{cls.__name__}.kind is {cls.kind!r}; expected one of {', '.join(STRATEGY_KINDS)}"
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
        f"{cls.__name__} (kind {cls.kind!r}) lacks a method of casml.strategies.{protocol.__name__}"
    )


def _check_get_config_round_trip(cls: type[Strategy]) -> None:
    from casml.plugins.registry import StrategyRegistry

    registry = StrategyRegistry()
    registry.add(cls, plugin="casml.testing")
    strategy = cls()
    config = strategy.get_config()
    assert config.get("name") == cls.name, (
        f"{cls.__name__}().get_config()['name'] is {config.get('name')!r}, not {cls.name!r}"
    )
    rebuilt = registry.create(cls.kind, copy.deepcopy(config))
    assert rebuilt == strategy, f"{cls.__name__}: create(kind, get_config()) gave {rebuilt!r}"
    assert rebuilt.get_config() == config, f"{cls.__name__}: get_config() does not round-trip"


def _check_in_model(cls: type[Strategy]) -> None:
    from casml.model import CASML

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
    attributes = set(vars(model))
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


def _checks_for(obj: Any) -> Iterator[Check]:
    if isinstance(obj, type) and issubclass(obj, Strategy):
        return check_strategy(obj)
    if hasattr(obj, "get_params") and hasattr(obj, "fit"):
        return check_learner(obj)
    raise TypeError(f"parametrize_with_checks takes strategy classes and CASML models, got {obj!r}")


def parametrize_with_checks(objects: Iterable[Any]) -> Any:
    """A pytest decorator running every conformance check of each object as its own test.

    Parameters
    ----------
    objects : iterable
        Strategy classes (:func:`check_strategy`) and unfitted CASML models
        (:func:`check_learner`).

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

    checks = [check for obj in objects for check in _checks_for(obj)]
    return pytest.mark.parametrize("check", checks, ids=[c.id for c in checks])
