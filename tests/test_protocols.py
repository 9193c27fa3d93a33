"""The protocols (TransitionModel, Policy, TrajectorySource), SpaceInfo and their checks."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import casml
import casml.backends
from casml.learner.protocols import SpaceInfo
from casml.policies.objects import ActionSequence, FunctionPolicy
from casml.testing import Check
from casml.testing.data import toy_trajectories
from casml.testing.models import check_model
from casml.testing.policies import check_policy
from casml.testing.sources import check_source
from casml.testing.tags import ModelTags, model_tags

# --------------------------------------------------------------------------- SpaceInfo


def test_space_info_defaults_and_normalisation() -> None:
    info = SpaceInfo(state_dim=2, action_dim=1, state_names=["p", "q"], action_high=[2])
    assert info.state_names == ("p", "q") and info.action_names == ("a0",)
    assert info.state_units == ("", "") and info.action_low == (-math.inf,)
    assert info.action_high == (2.0,) and isinstance(info.action_high[0], float)
    low, high = info.action_bounds
    assert low.dtype == float and high.tolist() == [2.0]
    assert info == SpaceInfo(2, 1, state_names=("p", "q"), action_high=(2.0,))
    assert hash(info) == hash(SpaceInfo(2, 1, state_names=("p", "q"), action_high=(2.0,)))
    with pytest.raises(AttributeError):
        info.state_dim = 3  # type: ignore[misc]


def test_space_info_round_trips_through_plain_data() -> None:
    info = SpaceInfo(
        3, 3, state_names=("x", "y", "z"), state_units=("m",) * 3, action_low=(-1, -1, -1),
        action_high=(1, 1, 1), action_is_displacement=True,
    )  # fmt: skip
    data = info.to_dict()
    assert data["state_names"] == ["x", "y", "z"] and data["state_low"] == [-math.inf] * 3
    assert SpaceInfo.from_dict(data) == info
    as_json = {**data, "state_low": [None] * 3, "state_high": None}  # JSON has no inf
    assert SpaceInfo.from_dict(as_json) == info
    with pytest.raises(ValueError, match=r"unknown fields \['colour'\]"):
        SpaceInfo.from_dict({**data, "colour": "red"})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"state_dim": 0}, "state_dim must be an int >= 1"),
        ({"action_dim": True}, "action_dim must be an int >= 1"),
        ({"state_names": ("a", "b")}, "state_names must hold 3 names, got 2"),
        ({"state_names": "xyz"}, "sequence of str, got the str"),
        ({"state_names": ("x", "X", "z")}, "distinct"),
        ({"state_names": ("x", "", "z")}, "non-empty"),
        ({"state_names": ("x", " y", "z")}, "surrounding spaces"),
        ({"action_names": ("a,b",)}, "comma"),
        ({"action_names": ("a;b",)}, "semicolon"),
        ({"action_names": ("1.5",)}, "is a number"),
        ({"state_units": ("m",)}, "state_units must hold 3 str"),
        ({"state_low": (0, 0, math.nan)}, "must not hold NaN"),
        ({"state_low": (0, 0, "low")}, "sequence of numbers"),
        ({"state_low": (0, 0, 1), "state_high": (1, 1, 0)}, "s2: 1.0 > 0.0"),
        ({"action_is_displacement": True}, "needs action_dim == state_dim"),
        ({"action_is_displacement": "yes"}, "must be True or False"),
    ],
)
def test_space_info_refuses_incoherent_values(kwargs: dict, message: str) -> None:
    values: dict[str, Any] = {"state_dim": 3, "action_dim": 1, **kwargs}
    with pytest.raises(ValueError, match=message):
        SpaceInfo(**values)


def test_public_names() -> None:
    assert casml.SpaceInfo is SpaceInfo is casml.backends.SpaceInfo
    assert casml.TransitionModel is casml.learner.protocols.TransitionModel
    assert casml.Policy is casml.learner.protocols.Policy
    assert casml.TrajectorySource is casml.learner.protocols.TrajectorySource
    from casml.sources.simulation import BackendSource

    assert casml.BackendSource is BackendSource


# --------------------------------------------------------------------------- models


def test_casml_is_a_transition_model_once_fitted() -> None:
    model = casml.CASML.paper()
    assert not isinstance(model, casml.TransitionModel)  # no state_dim_ yet (sklearn's rule)
    model.fit(toy_trajectories())
    assert isinstance(model, casml.TransitionModel)


def _run_all(checks: list[Check]) -> None:
    for check in checks:
        check()


@pytest.mark.parametrize(
    "check",
    [*check_model(casml.CASML()), *check_model(casml.CASML.paper())],
    ids=lambda c: c.id,
)
def test_casml_passes_check_model(check: Check) -> None:
    check()


def test_check_model_on_other_dimensions_and_from_a_factory() -> None:
    data = toy_trajectories(7, 2, n_episodes=3, n_steps=20, seed=2)
    checks = list(check_model(lambda: casml.CASML.paper(retrieval="knn"), data))
    assert {c.subject for c in checks} == {"CASML"}
    _run_all(checks)


def test_check_model_names_follow_the_tags() -> None:
    default = {c.name for c in check_model(casml.CASML.paper())}
    assert {"check_model_batch_matches_single", "check_model_observe"} <= default

    class OfflineCASML(casml.CASML):
        def __casml_tags__(self) -> dict[str, bool]:
            return {"batch": False, "online": False}

    assert model_tags(OfflineCASML()) == ModelTags(batch=False, online=False)
    names = {c.name for c in check_model(OfflineCASML())}
    assert default - names == {"check_model_batch_matches_single", "check_model_observe"}

    class Misdeclared(casml.CASML):
        def __casml_tags__(self) -> dict[str, bool]:
            return {"fast": True}

    with pytest.raises(AssertionError, match=r"unknown tags \['fast'\]"):
        list(check_model(Misdeclared()))


class _NotSelf(casml.CASML):
    def fit(self, trajectories: Any) -> Any:
        super().fit(trajectories)
        return None


class _Shuffled(casml.CASML):
    def successors_batch(self, states: Any, actions: Any) -> Any:
        batch = super().successors_batch(states, actions)
        return type(batch)(
            batch.states[::-1], batch.probs, batch.log_likelihoods, batch.cases, batch.offsets
        )


class _Leaky(casml.CASML):
    def sample_initial(self, rng: np.random.Generator) -> Any:
        return self.episodes_._states[0]  # the model's own storage, not a copy


class _Unchecked(casml.CASML):
    def successors(self, state: Any, action: Any) -> Any:
        return super().successors(np.asarray(state)[: self.state_dim_], action)


@pytest.mark.parametrize(
    ("model", "name", "message"),
    [
        (_NotSelf(), "check_model_fit_returns_self", "fit does not return self"),
        (_Shuffled(), "check_model_batch_matches_single", r"successors_batch\[\d+\] differs"),
        (_Leaky(), "check_model_sample_initial", "returned its own storage"),
        (_Unchecked(), "check_model_refuses_bad_queries", "accepted a state one element too long"),
    ],
)
def test_check_model_catches_broken_models(model: Any, name: str, message: str) -> None:
    (check,) = [c for c in check_model(model) if c.name == name]
    with pytest.raises(AssertionError, match=message):
        check()


# --------------------------------------------------------------------------- policies


def _policies() -> list[Any]:
    return [
        ActionSequence(np.arange(12.0).reshape(6, 2)),
        FunctionPolicy(lambda s, t, rng: rng.normal(size=3) - s, 3),
        FunctionPolicy(lambda s, t, rng: np.tanh(s[:1]), 1, n_steps=4),
    ]


@pytest.mark.parametrize(
    "check", [c for p in _policies() for c in check_policy(p)], ids=lambda c: c.id
)
def test_policies_pass_check_policy(check: Check) -> None:
    check()


class _Unseeded:
    action_dim = 2
    n_steps = None

    def reset(self) -> None:
        pass

    def act(self, state: Any, t: int, rng: np.random.Generator) -> Any:
        return np.random.default_rng().normal(size=2)  # not from rng


class _WrongShape(_Unseeded):
    def act(self, state: Any, t: int, rng: np.random.Generator) -> Any:
        return np.zeros(3)


class _NoReset:
    action_dim = 1
    n_steps = 3

    def act(self, state: Any, t: int, rng: np.random.Generator) -> Any:
        return np.zeros(1)


@pytest.mark.parametrize(
    ("policy", "name", "message"),
    [
        (_Unseeded(), "check_policy_seeded", "every draw must come from the rng"),
        (_WrongShape(), "check_policy_act", r"returned shape \(3,\) at step 0, expected \(2,\)"),
        (_NoReset(), "check_policy_protocol", "lacks action_dim, n_steps, reset or act"),
    ],
)
def test_check_policy_catches_broken_policies(policy: Any, name: str, message: str) -> None:
    (check,) = [c for c in check_policy(policy) if c.name == name]
    with pytest.raises(AssertionError, match=message):
        check()


def test_check_policy_uses_the_states_given() -> None:
    seen = []
    policy = FunctionPolicy(lambda s, t, rng: (seen.append(s.copy()), s[:2])[1], 2, n_steps=3)
    states = np.arange(15.0).reshape(5, 3)
    for check in check_policy(policy, states):
        check()
    assert all(any(np.array_equal(s, row) for row in states[:3]) for s in seen)


# --------------------------------------------------------------------------- sources


class _ListSource:
    """A TrajectorySource over recorded episodes (a data set), in memory."""

    def __init__(self, episodes: list[casml.Trajectory], *, shuffle_unseeded: bool = False):
        self.episodes = episodes
        self.shuffle_unseeded = shuffle_unseeded
        self.closed = 0

    @property
    def metadata(self) -> SpaceInfo:
        return SpaceInfo(self.episodes[0].state_dim, self.episodes[0].action_dim)

    def sample(self, n: int, seed: int) -> list[casml.Trajectory]:
        rng = np.random.default_rng(None if self.shuffle_unseeded else seed)
        return [self.episodes[i] for i in rng.integers(len(self.episodes), size=n)]

    def close(self) -> None:
        self.closed += 1


def test_a_recorded_source_of_episodes_of_different_lengths_passes_check_source() -> None:
    source = _ListSource(toy_trajectories(4, 2, lengths=(3, 9, 5)))
    assert isinstance(source, casml.TrajectorySource)
    for check in check_source(source, n=6):
        check()
    assert source.closed == 2
    made: list[_ListSource] = []

    def factory() -> _ListSource:
        made.append(_ListSource(toy_trajectories(2, 2, lengths=(4, 6))))
        return made[-1]

    checks = list(check_source(factory))
    assert [c.subject for c in checks] == ["source"] * 4
    _run_all(checks)
    assert len(made) == 4 and all(s.closed >= 1 for s in made)


def test_check_source_catches_an_unseeded_source() -> None:
    source = _ListSource(toy_trajectories(lengths=(3, 4, 5, 6, 7, 8)), shuffle_unseeded=True)
    (check,) = [c for c in check_source(source, n=20) if c.name == "check_source_seeded"]
    with pytest.raises(AssertionError, match=r"sample\(20, 0\) twice: episode \d+ differs"):
        check()


def test_toy_trajectories() -> None:
    episodes = toy_trajectories(5, 2, lengths=(3, 7))
    assert [(e.n_steps, e.state_dim, e.action_dim) for e in episodes] == [(3, 5, 2), (7, 5, 2)]
    assert np.array_equal(episodes[0].actions, episodes[1].actions[:3])  # one policy
    again = toy_trajectories(5, 2, lengths=(3, 7))
    assert np.array_equal(again[1].states, episodes[1].states)


# --------------------------------------------------------------------------- docs

PROTOCOLS_MD = Path(__file__).resolve().parents[1] / "docs" / "protocols.md"


def test_the_examples_of_docs_protocols_md_run() -> None:
    blocks = re.findall(r"```python\n(.*?)```", PROTOCOLS_MD.read_text(encoding="utf-8"), re.S)
    assert len(blocks) == 4
    for i, code in enumerate(blocks):
        namespace: dict[str, Any] = {}
        try:
            exec(compile(code, f"{PROTOCOLS_MD}:block{i}", "exec"), namespace)  # our own docs
        except casml.BackendUnavailable as exc:
            pytest.skip(str(exc))
        for name, value in namespace.items():  # the pytest example's test, called
            if name.startswith("test_"):
                for check in check_model(casml.CASML.paper()):
                    value(check)
