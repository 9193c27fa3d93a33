"""Experiment kinds through the registry: sections they own, any robot, metrics that fit it.

Each test registers what it needs in a fresh plugin manager (third-party
plugins blocked) and runs the real runner, sequentially, with tiny counts.
"""

from __future__ import annotations

import json
from typing import Any, ClassVar, Literal

import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import Field

import casml
from casml.backends import BaseBackend
from casml.errors import ConfigError
from casml.experiments import ExperimentKind, UnitOutcome, WorkUnit, build_model
from casml.hooks.manager import PluginManager
from casml.schemas.loading import validate_config
from casml.schemas.sections import ConfigInt, Section

EFFECT = np.array([[0.02], [-0.01]])


class Cart(BaseBackend):
    """2-D state (position m, velocity m/s), 1-D force in [-1, 1] N: no displacement."""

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
        noise = 1e-4 * self.np_random.standard_normal(2)
        self._state = self._state + (EFFECT @ action) + noise
        return self._state.copy()


class SizedCart(Cart):
    """The same cart with its dimensions set per instance (nothing declared on the class)."""

    state_dim: int
    action_dim: int
    action_names = ()

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.state_dim, self.action_dim = 2, 1


class FitOnlySection(Section):
    """Fit a model on random states; no robot, no policies."""

    kind: Literal["fit_only"] = Field(description="Experiment type: 'fit_only'.")
    n_units: ConfigInt = Field(2, ge=1, le=10, description="Units (1 to 10).")


class FitOnly(ExperimentKind):
    """A kind that reads the model section only."""

    name = "fit_only"
    Section = FitOnlySection
    sections: ClassVar[tuple[str, ...]] = ("model",)

    def plan(self, config, registry):
        return [
            WorkUnit(f"u{i}", i, self.name, "all", config["seed"], {"model": config["model"]})
            for i in range(config["experiment"]["n_units"])
        ]

    def run_unit(self, unit, registry):
        rng = np.random.default_rng(unit.index)
        states = np.cumsum(rng.normal(0, 0.001, (21, 3)), axis=0)
        model = build_model(unit.sections["model"], registry).fit(
            [casml.Trajectory(states, np.diff(states, axis=0))]
        )
        record = {
            "unit": unit.id,
            "index": unit.index,
            "kind": unit.kind,
            "group": unit.group,
            "complete": True,
            "metrics": {"n_cases": float(len(model.case_base))},
            "timings": {"total_s": 0.0},
        }
        return UnitOutcome(record, {})


class Contributions:
    @casml.hookimpl
    def casml_register(self, registry):
        registry.add_backend("cart", Cart)
        registry.add_backend("sized_cart", SizedCart)
        registry.add("experiment", FitOnly)


@pytest.fixture
def manager() -> PluginManager:
    manager = PluginManager(load_entrypoints=False)
    manager.register(Contributions(), "kinds-test")
    return manager


QUIET = {
    "logging": {"rerun": {"enabled": False}, "progress": False},
    "executor": {"backend": "sequential"},
    "figure_formats": [],
}
CART = {
    "experiment": {"kind": "approximation", "n_instances": 2, "n_train": 6},
    "backend": {"name": "cart"},
    "policies": {"policy": {"kind": "uniform", "n_steps": 25, "seed": 3, "smoothness": 0.8}},
    "model": {"retrieval": {"name": "knn", "k": 4}, "reuse": {"name": "cosine", "rho": 0.5}},
    **QUIET,
}


def test_a_kind_without_a_robot_refuses_a_backend_section(manager, tmp_path):
    config = validate_config(
        {"experiment": {"kind": "fit_only"}, "output": str(tmp_path), **QUIET},
        plugin_manager=manager,
    )
    assert config.backend is None and config.policies is None
    result = casml.run(config, plugin_manager=manager, quiet=True)
    assert result.n_units == 2 and result.metrics["n_cases"]["mean"] >= 1
    with pytest.raises(ConfigError) as info:
        validate_config(
            {"experiment": {"kind": "fit_only"}, "backend": {"name": "mujoco"}},
            plugin_manager=manager,
        )
    (issue,) = info.value.errors
    assert issue.path == "backend" and "'fit_only' takes no backend section" in issue.message


def test_a_kind_that_needs_policies_says_so(manager):
    with pytest.raises(ConfigError) as info:
        validate_config({"experiment": {"kind": "approximation"}}, plugin_manager=manager)
    (issue,) = info.value.errors
    assert issue.path == "policies" and "'approximation' reads it" in issue.message


def test_the_approximation_kind_on_a_robot_whose_actions_are_forces(manager, tmp_path):
    result = casml.run({**CART, "output": str(tmp_path)}, plugin_manager=manager, quiet=True)
    document = json.loads(result.results_json.read_text())
    assert set(result.metrics) == {"minmax", "delta", "position"}
    assert "not commanded state displacements" in document["metrics_absent"]["action"]
    assert document["space"]["state_names"] == ["p", "v"]
    assert document["space"]["state_units"] == ["m", "m/s"]
    header = (tmp_path / "approximation.csv").read_text().splitlines()[0].split(",")
    assert "action" not in header and "position" in header
    units = np.load(tmp_path / "units" / "i00.npz")
    assert units["actions"].shape == (25, 1)
    assert np.all(np.abs(units["actions"]) <= 1.0)  # inside the declared action box


def test_a_uniform_policy_is_seeded_and_bounded(manager, tmp_path):
    from casml.registry import builtin_registry

    kind = builtin_registry().load("experiment", "approximation")()
    resolved = validate_config(CART, plugin_manager=manager).model_dump(mode="json")
    a, _ = kind.resolve_policies(resolved, manager.registry)
    b, _ = kind.resolve_policies(resolved, manager.registry)
    assert a.shape == (25, 1) and np.array_equal(a, b) and np.abs(a).max() <= 1.0
    other = {**resolved, "policies": {"policy": {**resolved["policies"]["policy"], "seed": 4}}}
    assert not np.array_equal(a, kind.resolve_policies(other, manager.registry)[0])


def test_a_policy_of_the_wrong_dimension_fails_before_any_unit(manager, tmp_path):
    """The spaces come from a backend built with the config's parameters, not from its class."""
    (tmp_path / "acts.csv").write_text("0.1,0.2\n0.3,0.4\n")
    config = {
        **CART,
        "backend": {"name": "sized_cart"},
        "policies": {"policy": {"kind": "file", "path": str(tmp_path / "acts.csv")}},
        "output": str(tmp_path / "out"),
    }
    with pytest.raises(ConfigError) as info:
        casml.run(config, plugin_manager=manager, quiet=True)
    (issue,) = info.value.errors
    assert issue.path == "policies.policy" and "2 column(s)" in issue.message
    assert "with 1 column," in issue.message and "the backend 'sized_cart'" in issue.message
    assert not (tmp_path / "out" / "units").exists() or not any(
        (tmp_path / "out" / "units").iterdir()
    )


def test_a_scripted_policy_for_the_joint_controlled_arm_is_refused(manager):
    """The Nao arm's spaces depend on its control: 3-D Cartesian steps do not fit 5 joints."""
    config = {
        **CART,
        "backend": {"name": "mujoco", "control": "joint"},
        "policies": {"policy": {"kind": "scripted", "name": "lift"}},
    }
    with pytest.raises(ConfigError) as info:
        validate_config(config, plugin_manager=manager)
    (issue,) = info.value.errors
    assert issue.path == "policies.policy" and "3-dimensional actions" in issue.message
    assert "takes 5-dimensional actions" in issue.message and "control='joint'" in issue.message


def test_a_policy_file_header_must_name_the_backends_actions(manager, tmp_path):
    (tmp_path / "acts.csv").write_text("torque\n0.1\n0.3\n")
    config = {
        **CART,
        "policies": {"policy": {"kind": "file", "path": str(tmp_path / "acts.csv")}},
    }
    with pytest.raises(ConfigError) as info:
        validate_config(config, plugin_manager=manager)
    (issue,) = info.value.errors
    assert issue.path == "policies.policy" and "force" in issue.message


def test_a_joint_controlled_run_records_the_arm_itself(manager, tmp_path):
    """The recording poses the Nao arm's links at every step from the joint angles it holds."""
    from rerun import chunk as rerun_chunk

    config = {
        **CART,
        "experiment": {"kind": "approximation", "n_instances": 1, "n_train": 3},
        "backend": {"name": "mujoco", "control": "joint"},
        "policies": {"policy": {"kind": "uniform", "n_steps": 8, "seed": 0, "smoothness": 0.9}},
        "model": {"retrieval": {"name": "radius", "radius": 0.05}},
        "logging": {"rerun": {"enabled": True}, "progress": False},
        "output": str(tmp_path),
    }
    result = casml.run(config, plugin_manager=manager, quiet=True)
    arms = [
        chunk.entity_path
        for chunk in rerun_chunk.RrdReader(result.recording).stream()
        if chunk.entity_path.endswith("/arm")
    ]
    assert "/units/i00/sampled/arm" in arms
