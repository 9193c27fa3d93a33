"""casml.testing: the conformance suites pass on casml's own classes and catch broken ones."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel, Field

import casml
from casml.errors import ConfigError, ConfigIssue
from casml.learner.strategies import Params, Strategy
from casml.plugins.strategies import BUILTIN_STRATEGIES
from casml.plugins.strategies.hmm_scoring import HMMScorer
from casml.plugins.strategies.retrieval import KNNRetrieval, RadiusRetrieval
from casml.plugins.strategies.reuse import CosineReuse
from casml.testing import (
    Check,
    StrategyTags,
    check_backend,
    check_learner,
    check_strategy,
    parametrize_with_checks,
    strategy_tags,
)

# conftest's seed, read here because parametrize runs at collection, before fixtures
SEED = int(os.environ.get("CASML_TEST_SEED", "0"))
PLUGINS_MD = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


@parametrize_with_checks(
    [*BUILTIN_STRATEGIES, casml.CASML(), casml.CASML.paper()], random_state=SEED
)
def test_builtins_conform(check):
    check()


def test_checks_are_named():
    checks = list(check_strategy(RadiusRetrieval))
    assert all(isinstance(c, Check) for c in checks)
    assert checks[0].id == "RadiusRetrieval-check_kind_and_name"
    assert len({c.name for c in checks}) == len(checks) >= 8
    names = {c.name for c in check_learner(casml.CASML.paper())}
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
        (Methodless, "check_protocol", "casml.learner.strategies.Reuse"),
    ],
    ids=["unfrozen", "undocumented", "no-default", "no-methods"],
)
def test_broken_strategies_are_caught(cls, check, words):
    assert words in run(check, check_strategy(cls))


class Eager(casml.CASML):
    """Breaks the learner rules: builds state in __init__."""

    def __init__(self, *, retrieval="radius", reuse="cosine", retention="casml", scoring="hmm",
                 random_state=0, brute_force_threshold=4096, registry=None):  # fmt: skip
        super().__init__(
            retrieval=retrieval,
            reuse=reuse,
            retention=retention,
            scoring=scoring,
            random_state=random_state,
            brute_force_threshold=brute_force_threshold,
            registry=registry,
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
    from casml.testing.backends import check_backend as original

    backend = casml.make_backend("mujoco")
    check_backend(backend, actions=np.full((3, 3), 0.001))
    assert check_backend.__doc__ and original.__doc__


# -- the kinds' methods: tags decide which checks run ----------------------------------------------

GENERAL_CHECKS = {
    "check_kind_and_name",
    "check_params_model",
    "check_constructs_with_defaults",
    "check_params_frozen",
    "check_unknown_parameter_rejected",
    "check_value_semantics",
    "check_protocol",
    "check_get_config_round_trip",
    "check_in_model",
}
BATCH_CHECKS = {
    RadiusRetrieval: {
        "check_retrieve_output",
        "check_retrieve_batch_matches_retrieve",
        "check_retrieve_batch_empty",
        "check_retrieve_mask_matches_retrieve",
        "check_model_batch_matches_single",
    },
    KNNRetrieval: {
        "check_retrieve_output",
        "check_retrieve_batch_matches_retrieve",
        "check_retrieve_batch_empty",
        "check_model_batch_matches_single",
    },
    CosineReuse: {
        "check_similar_output",
        "check_similar_batch_matches_single",
        "check_similar_mask_matches_similar",
        "check_adapt_batch_matches_single",
        "check_model_batch_matches_single",
    },
    HMMScorer: {
        "check_scorer_fit",
        "check_scorer_fit_reproducible",
        "check_log_likelihood_batch_matches_single",
        "check_model_batch_matches_single",
    },
}


@pytest.mark.parametrize("cls", list(BATCH_CHECKS), ids=lambda c: c.__name__)
def test_tags_decide_which_checks_run(cls):
    assert {c.name for c in check_strategy(cls)} == GENERAL_CHECKS | BATCH_CHECKS[cls]


def test_tags_are_read_from_the_methods():
    assert strategy_tags(RadiusRetrieval) == StrategyTags(
        "retrieval", retrieve_batch=True, retrieve_mask=True
    )
    assert strategy_tags(KNNRetrieval) == StrategyTags("retrieval", retrieve_batch=True)
    assert strategy_tags(CosineReuse) == StrategyTags("reuse", similar_mask=True, adapt=True)
    assert strategy_tags(HMMScorer) == StrategyTags("scoring", batch_scoring=True)
    assert strategy_tags(Methodless) == StrategyTags("reuse")

    class MaskedRetention(Strategy):  # a method of another kind is no tag
        kind = "retention"
        name = "masked"

        def retrieve_mask(self, case_base, states): ...

    assert strategy_tags(MaskedRetention) == StrategyTags("retention")


def failures(cls):
    """``{check name: message}`` of every check of ``cls`` that fails."""
    found = {}
    for check in check_strategy(cls, random_state=SEED):
        try:
            check()
        except AssertionError as exc:
            found[check.name] = str(exc)
    return found


class RaisingBatch(RadiusRetrieval):
    """retrieve_batch raises: the old suite never called it."""

    name = "raising_batch"

    def retrieve_batch(self, case_base, states):
        raise NotImplementedError("no batch form yet")


class SortedByCase(RadiusRetrieval):
    """The right pairs, sorted by case instead of by query."""

    name = "sorted_by_case"

    def retrieve_batch(self, case_base, states):
        qi, ci = super().retrieve_batch(case_base, states)
        order = np.lexsort((qi, ci))
        return qi[order], ci[order]


class WideMask(RadiusRetrieval):
    """A dense mask of twice the radius."""

    name = "wide_mask"

    def retrieve_mask(self, case_base, states):
        return case_base.index.within_mask(states, 2 * self.params.radius)


class MaskedKNN(KNNRetrieval):
    """A right mask, but retrieve lists its cases nearest first, not ascending."""

    name = "masked_knn"

    def retrieve_mask(self, case_base, states):
        mask = np.zeros((len(states), len(case_base)), dtype=bool)
        qi, ci = self.retrieve_batch(case_base, states)
        mask[qi, ci] = True
        return mask


class LooseMask(CosineReuse):
    """similar_mask with a lower threshold than similar."""

    name = "loose_mask"

    def similar_mask(self, case_base, actions):
        return CosineReuse(rho=self.params.rho - 0.2).similar_mask(case_base, actions)


class FirstQueryScorer(HMMScorer):
    """The batch form scores every candidate against the first query."""

    name = "first_query"

    def log_likelihood(self, states, candidates, query_index=None):
        return super().log_likelihood(states[:1], candidates)


MODEL = "check_model_batch_matches_single"


@pytest.mark.parametrize(
    ("cls", "rule", "words"),
    [
        (
            RaisingBatch,
            "check_retrieve_batch_matches_retrieve",
            "retrieve_batch(case_base, states of shape (80, 1)) raised NotImplementedError: "
            "no batch form yet",
        ),
        (
            SortedByCase,
            "check_retrieve_batch_matches_retrieve",
            "the pairs are not sorted by query: query_index decreases at pair",
        ),
        (WideMask, "check_retrieve_mask_matches_retrieve", "the mask's row is True at cases"),
        (MaskedKNN, "check_retrieve_mask_matches_retrieve", "not in ascending order"),
        (LooseMask, "check_similar_mask_matches_similar", "the mask says True, similar False"),
        (
            FirstQueryScorer,
            "check_log_likelihood_batch_matches_single",
            "batch against log_likelihood(states[",
        ),
    ],
    ids=[
        "raising-batch",
        "sorted-by-case",
        "wide-mask",
        "unsorted-retrieve",
        "loose-mask",
        "first-query-scorer",
    ],
)
def test_broken_batch_forms_are_caught(cls, rule, words):
    found = failures(cls)
    extra = {"check_retrieve_batch_empty"} if cls is RaisingBatch else set()
    # the rule broken and the model's batch rule, and no other: the suite before the kind
    # checks passed every one of these strategies
    assert set(found) == {rule, MODEL} | extra
    message = found[rule]
    assert message.startswith(f"{cls.__name__}: {RULES[rule]}; ")
    assert words in message
    assert f"random_state={SEED}" in message
    assert found[MODEL].startswith(f"{cls.__name__}: {RULES[MODEL]}; ")


RULES = {
    "check_retrieve_batch_matches_retrieve": "retrieve_batch must return (query_index, "
    "case_index), 1-d ndarrays of intp, sorted by query, each query's cases exactly "
    "retrieve's, in retrieve's order",
    "check_retrieve_mask_matches_retrieve": "retrieve_mask must return a fresh, writable bool "
    "ndarray of shape (n_queries, n_cases), row q True exactly at retrieve's cases, which "
    "retrieve then lists in ascending order",
    "check_similar_mask_matches_similar": "similar_mask must return a bool ndarray of shape "
    "(n_queries, n_cases) whose row q is similar(case_base, every case, actions[q])",
    "check_log_likelihood_batch_matches_single": "log_likelihood(states, candidates, "
    "query_index) must equal log_likelihood(states[q:q+1], candidates of q) query by query",
    MODEL: "CASML.paper(<kind>=strategy).successors_batch(states, actions)[q] must equal "
    "successors(states[q], actions[q]) (cases, states, log-likelihoods, probabilities)",
}


def test_the_random_data_has_several_dimensions_and_reaches_every_path():
    from casml.testing import strategy_behaviour as testing

    dims = testing._DIMS
    assert {d for d, _ in dims} >= {1, 2, 3, 7}
    assert any(d != a for d, a in dims)
    served = set()
    for strategy, setting in testing._settings(RadiusRetrieval, SEED, empty=True):
        qi, _ = strategy.retrieve_batch(setting.case_base, setting.states)
        served.add((setting.n_cases > 0, setting.case_base.index.uses_tree))
        if setting.n_cases:
            assert len(np.unique(qi)) >= len(setting.states) // 3  # many queries find cases
    assert served == {(False, False), (True, False), (True, True)}
    for strategy, setting in testing._settings(CosineReuse, SEED):
        mask = strategy.similar_mask(setting.case_base, setting.actions)
        assert 0 < mask.mean() < 1  # similar and dissimilar pairs


def test_a_strategy_refusing_every_dimension_is_reported():
    class Picky(CosineReuse):
        name = "picky"

        def validate_dimensions(self, state_dim, action_dim):
            raise ConfigError([ConfigIssue("reuse.rho", "never")])

    (check,) = [c for c in check_strategy(Picky) if c.name == "check_similar_output"]
    with pytest.raises(AssertionError, match=r"refuses every \(state_dim, action_dim\)"):
        check()


def doc_example():
    """The custom retrieval of docs/plugins.md's "Strategy contracts", executed."""
    text = PLUGINS_MD.read_text(encoding="utf-8")
    section = text[text.index("## Strategy contracts") :]
    (code,) = [b for b in re.findall(r"```python\n(.*?)```", section, re.S) if "class Box" in b]
    namespace: dict = {}
    exec(compile(code, str(PLUGINS_MD), "exec"), namespace)  # our own docs
    return namespace


def test_the_documented_custom_retrieval_passes_every_check():
    namespace = doc_example()
    cls = namespace["BoxRetrieval"]
    assert strategy_tags(cls).retrieve_batch
    assert failures(cls) == {}
    assert "test_conformance" in namespace  # the example decorates a test with the checks
