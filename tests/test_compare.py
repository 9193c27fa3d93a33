"""The ``compare`` experiment kind (issue 11, part 5).

Its config (model sections validated through the registry, labels, budgets,
no top-level model), a run on a small numpy robot through the real runner
(units, groups, CSVs, figure and table), the paired design (one instance's
models see the same episodes, budgets are nested: recomputed here by hand)
and its helpers.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.typing import NDArray

import casml
from casml.backends import BaseBackend
from casml.errors import ConfigError
from casml.experiments import int_seed, unit_seed
from casml.experiments.compare import comparison_table, model_labels, model_size
from casml.hooks.manager import PluginManager
from casml.metrics.scores import heldout_scores
from casml.plugins.models.knn_gaussian import KNNGaussian
from casml.schemas.loading import validate_config
from casml.testing.data import toy_trajectories


class Slider(BaseBackend):
    """2-D state (position m, velocity m/s), 1-D force in [-1, 1] N, with noise."""

    state_dim = 2
    action_dim = 1
    state_names = ("p", "v")
    state_units = ("m", "m/s")
    action_names = ("force",)
    action_units = ("N",)
    action_low = (-1.0,)
    action_high = (1.0,)

    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        self._state = 0.001 * rng.standard_normal(2)
        return self._state.copy()

    def _apply_action(self, action: NDArray) -> NDArray:
        p, v = self._state
        noise = 1e-4 * self.np_random.standard_normal(2)
        self._state = np.array([p + 0.05 * v, 0.95 * v + 0.02 * action[0]]) + noise
        return self._state.copy()


class SliderPlugin:
    @casml.hookimpl
    def casml_register(self, registry):
        registry.add_backend("slider", Slider)


@pytest.fixture
def manager() -> PluginManager:
    pm = PluginManager(load_entrypoints=False)
    pm.register(SliderPlugin(), "slider")
    return pm


MODELS = [
    {
        "name": "casml",
        "retrieval": {"name": "knn", "k": 5},
        "reuse": {"name": "cosine", "rho": 0.5},
    },
    {"name": "knn_gaussian", "k": 5, "n_candidates": 16},
    {"name": "mlp_ensemble", "n_members": 2, "hidden_layer_sizes": [8], "max_iter": 30},
]
CONFIG = {
    "experiment": {
        "kind": "compare",
        "budgets": [4, 2],
        "n_instances": 2,
        "n_test": 2,
        "models": MODELS,
        "max_attempts": 3,
    },
    "backend": {"name": "slider"},
    "policies": {"policy": {"kind": "uniform", "n_steps": 20, "seed": 1, "smoothness": 0.7}},
    "logging": {"rerun": {"enabled": False}, "progress": False},
    "executor": {"backend": "sequential"},
    "seed": 3,
}


def _issues(manager, **changes):
    config = {**CONFIG, "experiment": {**CONFIG["experiment"], **changes.pop("experiment", {})}}
    config.update(changes)
    with pytest.raises(ConfigError) as info:
        validate_config(config, plugin_manager=manager)
    return {issue.path: issue.message for issue in info.value.errors}


# ------------------------------------------------------------------ config


def test_the_default_section_compares_the_four_models(manager):
    config = validate_config({**CONFIG, "experiment": {"kind": "compare"}}, plugin_manager=manager)
    assert config.experiment.budgets == [5, 10, 25, 50]
    assert [m["name"] for m in config.experiment.models] == [
        "casml",
        "knn_gaussian",
        "gp",
        "mlp_ensemble",
    ]


def test_model_sections_are_validated_through_the_registry(manager):
    issues = _issues(manager, experiment={"models": [{"name": "knn_gausian"}]})
    assert "did you mean 'knn_gaussian'" in issues["experiment.models.0.name"]
    issues = _issues(
        manager, experiment={"models": [{"name": "gp"}, {"name": "knn_gaussian", "k": 0}]}
    )
    assert "greater than or equal to 1" in issues["experiment.models.1.k"]
    issues = _issues(
        manager,
        experiment={"models": [{"name": "casml", "retrieval": {"name": "radius", "radius": -1}}]},
    )
    assert "experiment.models.0.retrieval.radius" in issues


def test_labels_budgets_and_sections_are_checked(manager):
    assert (
        "one label per model" in _issues(manager, experiment={"labels": ["a"]})["experiment.labels"]
    )
    bad = _issues(manager, experiment={"labels": ["a", "b/c", "d"]})["experiment.labels"]
    assert "b/c" in bad
    assert (
        "must differ"
        in _issues(manager, experiment={"labels": ["a", "a", "b"]})["experiment.labels"]
    )
    assert "must differ" in _issues(manager, experiment={"budgets": [2, 2]})["experiment.budgets"]
    message = _issues(manager, model={"name": "gp"})["model"]
    assert "experiment.models" in message
    train = {"policy": CONFIG["policies"]["policy"], "train": [CONFIG["policies"]["policy"]]}
    assert "policies.train" in _issues(manager, policies=train)


def test_labels_number_repeated_names():
    models = [{"name": "casml"}, {}, {"name": "gp"}, {"name": "casml"}]
    assert model_labels(models, None) == ["casml", "casml-2", "gp", "casml-3"]
    assert model_labels(models, ["a", "b", "c", "d"]) == ["a", "b", "c", "d"]


# ------------------------------------------------------------------ a run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    pm = PluginManager(load_entrypoints=False)
    pm.register(SliderPlugin(), "slider")
    out = tmp_path_factory.mktemp("compare")
    result = casml.run({**CONFIG, "output": str(out)}, plugin_manager=pm, quiet=True)
    return result, out


def test_units_groups_and_outputs(run):
    result, out = run
    assert result.n_units == 2 * 2 * 3
    records = [json.loads(p.read_text()) for p in sorted((out / "units").rglob("*.json"))]
    ids = sorted(r["unit"] for r in records)
    assert "knn_gaussian/b2/i00" in ids and "casml/b4/i01" in ids
    groups = result.groups
    assert set(groups) == {
        f"{m}/b{b}" for m in ("casml", "knn_gaussian", "mlp_ensemble") for b in (2, 4)
    }
    group = groups["knn_gaussian/b4"]
    assert group["model"] == "knn_gaussian" and group["budget"] == 4
    assert set(group["timings"]) >= {"fit_s", "query_s", "approximate_s"}
    # force actions: no action metric; the successor scores are there
    assert set(result.metrics) == {
        "coverage",
        "delta",
        "energy_score",
        "heldout_predicted",
        "minmax",
        "position",
    }
    header = (out / "compare.csv").read_text().splitlines()[0].split(",")
    for column in ("model", "budget", "approximated", "n_parameters", "energy_score", "fit_s"):
        assert column in header
    assert (out / "figures" / "compare_vs_budget.png").stat().st_size > 10_000
    table = (out / "figures" / "compare_table.md").read_text().splitlines()
    assert table[0].startswith("| model | budget | ES (state units)") and len(table) == 2 + 6
    document = json.loads((out / "results.json").read_text())
    assert document["experiment"] == "compare"
    assert "figures/compare_table.md" in document["files"]["figures"]


def test_every_model_of_an_instance_sees_the_same_episodes(run):
    _, out = run
    by_unit = {
        r["unit"]: r for r in (json.loads(p.read_text()) for p in (out / "units").rglob("*.json"))
    }
    for budget in (2, 4):
        for instance in (0, 1):
            group = [
                by_unit[f"{m}/b{budget}/i{instance:02d}"]
                for m in ("casml", "knn_gaussian", "mlp_ensemble")
            ]
            assert {r["n_observations"] for r in group} == {budget * 20}
            assert {r["n_test_transitions"] for r in group} == {2 * 20}


def test_a_unit_is_what_the_seeding_rule_says(run):
    """knn_gaussian, budget 2, instance 1, recomputed by hand from the documented streams."""
    _, out = run
    record = json.loads((out / "units" / "knn_gaussian" / "b2" / "i01.json").read_text())
    actions = casml.policies.random_policy(
        ((-1.0,), (1.0,)), 20, np.random.default_rng(1), smoothness=0.7
    )
    backend = Slider()
    pool = casml.sample_trajectories(backend, actions, 4, int_seed(unit_seed(3, 0, 1)))
    test = casml.sample_trajectories(backend, actions, 2, int_seed(unit_seed(3, 1, 1)))
    random_state, _ = unit_seed(3, 2, 1, 1).spawn(2)  # model 1 (knn_gaussian), instance 1
    model = KNNGaussian(k=5, n_candidates=16, random_state=int_seed(random_state)).fit(pool[:2])
    expected = heldout_scores(model, test)
    for key, value in expected.items():
        assert record["metrics"][key] == pytest.approx(value, rel=1e-12), key
    assert record["n_cases"] == 40 and record["n_parameters"] == 40 * 5


def test_the_table_of_records():
    records = [
        {
            "unit": f"{m}/b{b}/i{i}",
            "model": m,
            "budget": b,
            "instance": i,
            "approximated": i == 0,
            "n_cases": 10 * b,
            "n_parameters": 100 * b,
            "metrics": {"energy_score": 0.001 * b, "coverage": 0.5, "heldout_predicted": 1.0}
            | ({"position": 0.002, "minmax": 0.0, "delta": 0.001, "action": 0.0} if i == 0 else {}),
            "timings": {"fit_s": 0.5, "query_s": 0.002},
            "space": {"state_units": ["m", "m", "m"]},
        }
        for m in ("casml", "gp")
        for b in (5, 10)
        for i in (0, 1)
    ]
    table = comparison_table(records, {"gp/b5/i0": 0.004}).splitlines()
    assert table[0].split(" | ")[:4] == ["| model", "budget", "ES (mm)", "ES common (mm)"]
    assert len(table) == 2 + 4
    casml_b10 = table[3].split(" | ")
    assert casml_b10[:3] == ["| casml", "10", "10 ± 0"]  # 0.01 m in mm
    assert "1/2" in table[3] and "2 |" in table[3]  # position of the one approximation, 2 mm
    assert "–" in table[2]  # no common transitions for casml at budget 5


def test_model_size_of_casml_and_the_baselines():
    episodes = toy_trajectories()
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 3}).fit(episodes)
    model.successors(episodes[0].states[0], episodes[0].actions[0])
    n_cases, n_parameters = model_size(model)
    hmm = model.hmm
    expected = n_cases * 9 + hmm.startprob_.size + hmm.transmat_.size + hmm.means_.size
    assert n_cases == len(model.case_base)
    assert n_parameters == expected + hmm.covars_.size
    knn = KNNGaussian().fit(episodes)
    assert model_size(knn) == (100, 100 * 9)
