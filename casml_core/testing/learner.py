"""scikit-learn's estimator rules for casml's learner: :func:`check_learner`, and
:func:`parametrize_with_checks`, which runs every check of a list of
strategies and learners as pytest cases.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from casml.errors import NotFittedError
from casml.learner.strategies import (
    Strategy,
)

if TYPE_CHECKING:
    pass

from casml.testing.base import Check, _bind, _data
from casml.testing.models import check_model
from casml.testing.strategies import check_strategy

__all__ = ["check_learner", "parametrize_with_checks"]


def check_learner(learner: Any) -> Iterator[Check]:
    """The conformance checks of a CASML-like learner (scikit-learn's rules, ported).

    Every rule of :func:`~casml.testing.check_model` (a learner is a
    transition model: unfitted errors, ``fit`` returning ``self``, batch
    equal to single, ...), then scikit-learn's estimator rules: ``__init__``
    only stores its arguments (no other attribute); an unfitted model's
    ``case_base`` raises ``NotFittedError``; ``fit`` adds no public
    attribute and changes no parameter; a second ``fit`` discards the first
    (the same cases and probabilities); ``sklearn.base.clone`` gives an
    unfitted copy with equal parameters; ``set_params`` changes what the
    next ``fit`` does; and ``get_config`` round-trips through ``from_config``.

    Parameters
    ----------
    learner : casml.CASML or a subclass, unfitted
        The model to check; it is cloned for each check and never mutated.

    Yields
    ------
    Check
    """
    yield from check_model(_fresh(learner))
    subject = type(learner).__name__
    for func in (
        _check_init_stores_params,
        _check_unfitted_case_base_raises,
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


def _check_unfitted_case_base_raises(learner: Any) -> None:
    model = _fresh(learner)
    try:
        model.case_base  # noqa: B018
    except NotFittedError:
        return
    raise AssertionError(
        f"an unfitted {type(model).__name__}.case_base did not raise NotFittedError"
    )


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
