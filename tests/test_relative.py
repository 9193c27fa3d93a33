"""Presets, distances relative to the data and ``reuse: auto`` (issue 17, item 1).

Small synthetic data (10 episodes of 40 steps of the 3-D benchmark) and the
recorded MuJoCo Nao arm runs of ``configs/dataset/nao_arm.npz``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone

import casml
from casml.datasets import synthetic_benchmark
from casml.errors import ConfigError
from casml.learner.distances import RelativeDistance
from casml.plugins.strategies.retrieval import RadiusRetrieval

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def train() -> list[casml.Trajectory]:
    return synthetic_benchmark(n_train=10, n_states=40, seed=0)[0]


def spread(vectors: np.ndarray) -> float:
    return float(np.sqrt(((vectors - vectors.mean(axis=0)) ** 2).sum(axis=1).mean()))


@pytest.mark.parametrize(
    ("given", "expected"),
    [
        (0.002, 0.002),
        (3, 3.0),
        ("0.5 sd", RelativeDistance(relative=0.5)),
        (" 2nn(states) ", RelativeDistance(relative=2, statistic="nn", of="states")),
        ("1e-1 sd(state_changes)", RelativeDistance(relative=0.1, of="state_changes")),
        ({"relative": 2, "statistic": "nn", "quantile": 0.9}, None),
    ],
)
def test_a_distance_is_a_number_or_relative(given, expected) -> None:
    radius = RadiusRetrieval(radius=given).params.radius
    if expected is None:
        assert radius == RelativeDistance(relative=2, statistic="nn", quantile=0.9)
    else:
        assert radius == expected and type(radius) is type(expected)


@pytest.mark.parametrize(
    ("given", "path", "words"),
    [
        ("half", "retrieval.radius", "expected a number > 0"),
        (True, "retrieval.radius", "a boolean"),
        (0, "retrieval.radius", "expected a number > 0"),
        ({"relative": -1}, "retrieval.radius.relative", "greater than 0"),
        ({"relative": 1, "of": "actions"}, "retrieval.radius.of", "'states'"),
        ({"relative": 1, "extra": 2}, "retrieval.radius.extra", "unknown key"),
    ],
)
def test_a_bad_distance_names_its_path(given, path, words) -> None:
    with pytest.raises(ConfigError) as info:
        RadiusRetrieval(radius=given)
    (issue,) = info.value.errors
    assert issue.path == path and words in issue.message


def test_a_config_error_names_the_yaml_path(tmp_path) -> None:
    config = tmp_path / "run.yaml"
    config.write_text(
        "experiment: {kind: approximation, n_train: 2}\n"
        "policies: {policy: {kind: scripted, name: lift}}\n"
        "model: {preset: paper, retention: {tau: 'one sd'}}\n"
    )
    with pytest.raises(ConfigError) as info:
        casml.load_config(config)
    assert [i.path for i in info.value.errors] == ["model.retention.tau"]
    assert "expected a number >= 0" in info.value.errors[0].message


def test_fit_resolves_each_relative_distance_from_its_data(train, tmp_path) -> None:
    model = casml.CASML.paper(
        retrieval={"radius": "0.1 sd"},
        retention={"tau": {"relative": 1, "statistic": "nn"}, "sigma": "0.5 sd"},
        revision=[{"name": "merge", "radius": "0.5 nn", "tolerance": "0.1 sd(state_changes)"}],
    ).fit(train)
    states = np.concatenate([t.states for t in train])
    deltas = np.concatenate([np.diff(t.states, axis=0) for t in train])
    assert model.distances_["retrieval.radius"] == pytest.approx(0.1 * spread(states))
    assert model.distances_["retention.sigma"] == pytest.approx(0.5 * spread(deltas))
    assert model.distances_["revision[0].tolerance"] == pytest.approx(0.1 * spread(deltas))
    assert set(model.distances_) == {
        "retrieval.radius",
        "retention.tau",
        "retention.sigma",
        "revision[0].radius",
        "revision[0].tolerance",
    }
    assert model.retention_.tau == model.distances_["retention.tau"] > 0
    assert model.revision_.steps[0].radius == model.distances_["revision[0].radius"]
    # the same model given the resolved numbers is the same model, case for case
    absolute = casml.CASML.paper(
        retrieval={"radius": model.distances_["retrieval.radius"]},
        retention={
            "tau": model.distances_["retention.tau"],
            "sigma": model.distances_["retention.sigma"],
        },
        revision=[model.revision_.steps[0].get_config()],
    ).fit(train)
    assert absolute.distances_ == {}
    assert np.array_equal(absolute.case_base.states, model.case_base.states)
    # deterministic, and kept by a saved model
    assert clone(model).fit(train).distances_ == model.distances_
    loaded = casml.load_model(model.save(tmp_path / "relative.npz"))
    assert loaded.distances_ == model.distances_
    s, a = train[0].states[:20], train[0].actions[:20]
    assert np.array_equal(loaded.successors_batch(s, a).states, model.successors_batch(s, a).states)


def test_a_relative_radius_is_measured_after_the_state_scale(train) -> None:
    model = casml.CASML(
        retrieval={"name": "radius", "radius": "1 sd", "state_scale": "standardize"}
    ).fit(train)
    # standardised states: each dimension's variance is 1, so the spread is sqrt(3)
    assert model.distances_["retrieval.radius"] == pytest.approx(np.sqrt(3))


def test_a_relative_distance_of_constant_data_is_refused_by_name() -> None:
    flat = casml.Trajectory(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(ConfigError) as info:
        casml.CASML.paper(retrieval={"radius": "1 sd"}).fit([flat])
    assert info.value.errors[0].path == "retrieval.radius"
    assert "do not vary" in info.value.errors[0].message


def test_observe_needs_a_fit_first_for_relative_settings(train) -> None:
    s, a, s_next = train[0].states[0], train[0].actions[0], train[0].states[1]
    for model in (casml.CASML.paper(retention={"sigma": "1 sd"}), casml.CASML(reuse="auto")):
        with pytest.raises(ConfigError, match="call fit before observe"):
            model.observe(s, a, s_next)
        assert not hasattr(model, "case_base")
        model.fit(train[:2]).observe(s, a, s_next)  # after a fit, it learns on


def test_reuse_auto_takes_the_papers_cosine_for_displacements() -> None:
    data = casml.datasets.load(ROOT / "configs" / "dataset" / "nao_arm.npz")
    model = casml.CASML(reuse="auto").fit(list(data))
    assert model.reuse_.name == "cosine" and model.reuse_.rho == 0.97
    custom = casml.CASML(reuse={"name": "auto", "displacement": {"name": "cosine", "rho": 0.8}})
    assert custom.fit(list(data)[:2]).reuse_.rho == 0.8
    with pytest.raises(ConfigError) as info:
        casml.CASML(reuse={"name": "auto", "displacement": {"name": "cos"}}).fit(list(data)[:2])
    assert info.value.errors[0].path == "reuse.name"


def test_presets_and_their_overrides() -> None:
    default, paper = casml.CASML().get_config(), casml.CASML.paper().get_config()
    assert default["retrieval"] == {"name": "knn", "k": 12, "state_scale": "standardize"}
    assert [default[k]["name"] for k in ("reuse", "retention", "scoring")] == [
        "local_regression",
        "all",
        "uniform",
    ]
    assert paper["retrieval"] == {"name": "radius", "radius": 0.001}
    assert paper["retention"] == {"name": "casml", "tau": 0.005, "sigma": 0.001}
    assert casml.CASML(retrieval="radius").get_config()["retrieval"] == paper["retrieval"]
    assert casml.CASML.paper(retrieval={"k": 3, "name": "knn"}).get_config()["retrieval"] == {
        "name": "knn",
        "k": 3,
    }
    assert casml.CASML.from_config({"preset": "paper"}).get_config() == paper
    with pytest.raises(ConfigError) as info:
        casml.CASML.from_config({"preset": "papers"})
    assert info.value.errors[0].path == "model.preset" and "'paper'" in str(info.value)
