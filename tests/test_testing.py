"""casml.testing: the conformance suites pass on casml's own classes and catch broken ones."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import BaseModel, Field

import casml
from casml.plugins import BUILTIN_STRATEGIES
from casml.plugins.retrieval import RadiusRetrieval
from casml.strategies import Params, Strategy
from casml.testing import (
    Check,
    check_backend,
    check_learner,
    check_strategy,
    parametrize_with_checks,
)


@parametrize_with_checks([*BUILTIN_STRATEGIES, casml.CASML()])
def test_builtins_conform(check):
    check()


def test_checks_are_named():
    checks = list(check_strategy(RadiusRetrieval))
    assert all(isinstance(c, Check) for c in checks)
    assert checks[0].id == "RadiusRetrieval-check_kind_and_name"
    assert len({c.name for c in checks}) == len(checks) >= 8
    names = {c.name for c in check_learner(casml.CASML())}
    assert {"check_init_stores_params", "check_fit_idempotent", "check_clone"} <= names


def run(check_name, checks):
    (check,) = [c for c in checks if c.name == check_name]
    with pytest.raises(AssertionError) as info:
        check()
    return str(info.value)


class Unfrozen(RadiusRetrieval):
    name = "unfrozen"

    class Params(BaseModel):
        radius: float = Field(0.001, description="Radius, metres.")


class Undocumented(RadiusRetrieval):
    name = "undocumented"

    class Params(Params):
        radius: float = 0.001


class NoDefault(RadiusRetrieval):
    name = "nodefault"

    class Params(Params):
        radius: float = Field(description="Radius, metres.")


class Methodless(Strategy):
    kind = "reuse"
    name = "methodless"


@pytest.mark.parametrize(
    ("cls", "check", "words"),
    [
        (Unfrozen, "check_params_model", "must be frozen"),
        (Undocumented, "check_params_model", "needs a description"),
        (NoDefault, "check_params_model", "needs a default"),
        (Methodless, "check_protocol", "casml.strategies.Reuse"),
    ],
    ids=["unfrozen", "undocumented", "no-default", "no-methods"],
)
def test_broken_strategies_are_caught(cls, check, words):
    assert words in run(check, check_strategy(cls))


class Eager(casml.CASML):
    """Breaks the learner rules: builds state in __init__."""

    def __init__(self, *, retrieval="radius", reuse="cosine", retention="casml", scoring="hmm",
                 random_state=0, brute_force_threshold=4096):  # fmt: skip
        super().__init__(
            retrieval=retrieval,
            reuse=reuse,
            retention=retention,
            scoring=scoring,
            random_state=random_state,
            brute_force_threshold=brute_force_threshold,
        )
        self.cache = {}


class Overwriting(casml.CASML):
    """Breaks the learner rules: fit changes a parameter."""

    def fit(self, trajectories):
        super().fit(trajectories)
        self.random_state = 99
        return self


def test_broken_learners_are_caught():
    assert "sets ['cache'] beyond its arguments" in run(
        "check_init_stores_params", check_learner(Eager())
    )
    assert "changed the parameters ['random_state']" in run(
        "check_fit_keeps_params", check_learner(Overwriting())
    )


def test_parametrize_with_checks_refuses_other_objects():
    with pytest.raises(TypeError, match="strategy classes and CASML models"):
        parametrize_with_checks([object()])


def test_check_backend_is_reexported():
    from casml.backends.checks import check_backend as original

    backend = casml.make_backend("mujoco")
    check_backend(backend, actions=np.full((3, 3), 0.001))
    assert check_backend.__doc__ and original.__doc__
