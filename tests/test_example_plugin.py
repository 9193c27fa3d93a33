"""The example plugin of docs/plugins.md, installed as a distribution and found by entry point.

The example contributes a scorer (``kde``), a backend (``two_link_arm``, 7-D
state, 2-D torque actions), a transition model (``linear_gaussian``) and an
experiment kind (``one_step``) without a line of casml changed; these tests
check each, and run ``casml run`` on the example's two configs.

The fixture installs ``docs/examples/casml-example-plugin`` into a temporary
folder (its package and a ``.dist-info`` whose metadata and entry points come
from the example's ``pyproject.toml``) and puts that folder on ``sys.path``,
so ``importlib.metadata`` sees it exactly as it sees an installed
distribution, without touching the virtual environment.
"""

from __future__ import annotations

import json
import shutil
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import casml
from casml.datasets import synthetic_benchmark
from casml.hooks.manager import PluginManager
from casml.runs.cli.app import main
from casml.testing import check_backend, check_strategy

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "casml-example-plugin"
CONFIGS = EXAMPLE / "configs"
VERSION = tomllib.loads((EXAMPLE / "pyproject.toml").read_text(encoding="utf-8"))["project"][
    "version"
]


def install(target: Path) -> Path:
    """Install the example into ``target`` the way a wheel would lay it out."""
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    name, version = project["name"], project["version"]
    for package in (EXAMPLE / "src").iterdir():
        if package.is_dir() and (package / "__init__.py").is_file():
            shutil.copytree(package, target / package.name)
    dist = target / f"{name.replace('-', '_')}-{version}.dist-info"
    dist.mkdir()
    requires = "".join(f"Requires-Dist: {r}\n" for r in project.get("dependencies", ()))
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n{requires}", encoding="utf-8"
    )
    groups = project["entry-points"]
    (dist / "entry_points.txt").write_text(
        "".join(
            f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in entries.items()) + "\n"
            for group, entries in groups.items()
        ),
        encoding="utf-8",
    )
    return target


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    return install(tmp_path_factory.mktemp("site"))


@pytest.fixture
def installed(site, monkeypatch):
    """The example on sys.path, with every other third-party plugin ignored."""
    monkeypatch.delenv("CASML_DISABLE_PLUGINS", raising=False)
    monkeypatch.syspath_prepend(str(site))
    yield site
    for name in [m for m in sys.modules if m.partition(".")[0] == "casml_example_plugin"]:
        sys.modules.pop(name)


@pytest.fixture
def manager(installed) -> PluginManager:
    """A manager that loads entry points (only the example is installed)."""
    return PluginManager()


def test_the_example_declares_its_entry_point(installed):
    (ep,) = [ep for ep in metadata.entry_points(group="casml") if ep.name == "example"]
    assert ep.value == "casml_example_plugin"
    assert ep.dist.name == "casml-example-plugin"


def test_the_example_is_discovered_through_its_entry_point(manager):
    info = next(i for i in manager.list_plugins() if i.name == "example")
    assert info.origin == "entry point"
    assert info.distribution == f"casml-example-plugin {VERSION}"
    contributed = {kind: [e.name for e in info.of_kind(kind)] for kind in manager.registry.kinds}
    assert {k: v for k, v in contributed.items() if v} == {
        "scoring": ["kde"],
        "backend": ["two_link_arm"],
        "model": ["linear_gaussian"],
        "experiment": ["one_step"],
    }
    registry = manager.registry
    assert registry.names("scoring") == ["delta_kde", "hmm", "hmm_joint", "kde", "uniform"]
    assert "two_link_arm" in registry.names("backend")
    assert {"casml", "linear_gaussian"} <= set(registry.names("model"))
    assert registry.owner("model", "linear_gaussian") == "example"
    assert "one_step" in registry.names("experiment")
    for kind, name in (
        ("scoring", "kde"),
        ("backend", "two_link_arm"),
        ("model", "linear_gaussian"),
        ("experiment", "one_step"),
    ):
        assert registry.owner(kind, name) == "example"
    # the backend, model and kind are lazy: not imported until something needs them
    lazy = [
        registry.get(k, n).lazy for k in ("backend", "model", "experiment") for n in contributed[k]
    ]
    assert lazy == [True, True, True]


def test_the_example_can_be_blocked(installed, monkeypatch):
    monkeypatch.setenv("CASML_DISABLE_PLUGINS", "example")
    assert not PluginManager().has_plugin("example")
    monkeypatch.delenv("CASML_DISABLE_PLUGINS")
    assert not PluginManager(load_entrypoints=False).has_plugin("example")


def test_the_example_passes_the_conformance_suite(manager):
    from casml_example_plugin import KernelDensityScorer

    for check in check_strategy(KernelDensityScorer):
        check()


def test_the_example_changes_a_models_predictions(manager):
    train, held_out = synthetic_benchmark(n_train=6, n_states=30, seed=0)
    state, action = held_out.states[10], held_out.actions[10]
    radius = {"name": "radius", "radius": 0.004}
    hmm = casml.CASML.paper(retrieval=radius).fit(train).successors(state, action)
    kde = casml.CASML.paper(
        retrieval=radius, scoring={"name": "kde", "bandwidth": 0.001}, registry=manager.registry
    ).fit(train)
    succ = kde.successors(state, action)
    np.testing.assert_allclose(succ.states, hmm.states)  # same candidates ...
    assert abs(succ.probs.sum() - 1) < 1e-12
    assert not np.allclose(succ.probs, hmm.probs, atol=1e-3)  # ... weighed differently
    assert kde.get_config()["scoring"] == {"name": "kde", "bandwidth": 0.001, "max_points": 5000}


def test_the_example_appears_in_the_schema_and_the_plugins_listing(manager, capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["$defs"]["ScoringKdeSection"]["properties"]["bandwidth"]["exclusiveMinimum"] == 0
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert f"example  (entry point, casml-example-plugin {VERSION}; casml_example_plugin)" in out
    assert "bandwidth: float = default 0.002  Kernel standard deviation, metres (> 0)." in out


def test_the_example_changes_a_runs_result(manager, tmp_path, capsys):
    config = tmp_path / "run.yaml"
    config.write_text(
        "experiment: {kind: approximation, n_instances: 2, n_train: 4}\n"
        "policies: {policy: {kind: random, n_steps: 15, seed: 2}}\n"
        "model: {retrieval: {name: radius, radius: 0.006}}\n"
        "logging: {rerun: {enabled: false}, progress: false}\n"
        "executor: {backend: sequential, n_jobs: 1}\n"
    )
    results = {}
    for scoring in ("{name: hmm}", "{name: kde, bandwidth: 0.0005}"):
        out = tmp_path / scoring.split(",")[0].strip("{}").split()[-1]
        code = main(
            ["run", str(config), "--out", str(out), "--quiet", f"--set=model.scoring={scoring}"]
        )
        assert code == 0, capsys.readouterr().err
        results[out.name] = json.loads((out / "results.json").read_text())
    assert set(results) == {"hmm", "kde"}
    assert json.dumps(results["hmm"]).count('"kde"') == 0
    assert '"kde"' in json.dumps(results["kde"])

    hmm, kde = (results[k]["metrics"]["position"]["mean"] for k in ("hmm", "kde"))
    assert hmm is not None and kde is not None and hmm != kde


def test_bad_example_parameter_names_the_field(manager, tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text(
        "experiment: {kind: approximation}\n"
        "policies: {policy: {kind: scripted, name: lift}}\n"
        "model:\n"
        "  scoring: {name: kde, bandwidth: -1}\n"
    )
    with pytest.raises(casml.ConfigError) as info:
        casml.load_config(config, plugin_manager=manager)
    (issue,) = info.value.errors
    assert (issue.path, issue.line) == ("model.scoring.bandwidth", 4)
    assert "greater than 0" in issue.message and "metres" in issue.message


# -- the two_link_arm backend -------------------------------------------------------------------

TORQUES = np.array([[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0], [0.0, -0.5], [0.3, 0.3], [5.0, 5.0]])
"""N m; the last one is longer than max_torque (4 N m) and gets scaled down."""


def arm(manager: PluginManager, **params):
    return casml.make_backend("two_link_arm", registry=manager.registry, **params)


def test_the_arm_passes_check_backend(manager):
    check_backend(arm(manager), actions=TORQUES)
    check_backend(arm(manager))  # the default ±1 mm steps are ±0.001 N m here: still valid


def test_the_arm_declares_its_spaces(manager):
    backend = arm(manager)
    meta = backend.metadata
    assert (backend.state_dim, backend.action_dim) == (meta.state_dim, meta.action_dim) == (7, 2)
    assert meta.state_names == (
        "q_shoulder", "q_elbow", "dq_shoulder", "dq_elbow", "hand_x", "hand_y", "reach",
    )  # fmt: skip
    assert meta.state_units == ("rad", "rad", "rad/s", "rad/s", "m", "m", "m")
    assert meta.action_names == ("tau_shoulder", "tau_elbow")
    assert meta.action_units == ("N m", "N m")
    assert meta.action_is_displacement is False
    assert meta.action_low == (-4.0, -4.0) and meta.action_high == (4.0, 4.0)
    assert meta.state_high[4:] == pytest.approx((0.65, 0.65, 0.65))  # l1 + l2
    assert arm(manager, l1=0.5, l2=0.5).metadata.state_high[6] == pytest.approx(1.0)


def test_the_arm_caps_torques_and_reports_the_applied_ones(manager):
    traj = casml.rollout(arm(manager), TORQUES, 0)
    np.testing.assert_allclose(traj.actions[:5], TORQUES[:5])
    np.testing.assert_allclose(traj.actions[5], [4 / np.sqrt(2)] * 2)  # norm 4, same direction


def _energy(state, p):
    """Kinetic plus potential energy of the arm (uniform rods), J."""
    q1, q2, dq1, dq2 = state[:4]
    lc1, lc2 = p["l1"] / 2, p["l2"] / 2
    i1, i2 = p["m1"] * p["l1"] ** 2 / 12, p["m2"] * p["l2"] ** 2 / 12
    # velocities of the centres of mass, by hand
    v1 = lc1 * dq1
    vx2 = -p["l1"] * np.sin(q1) * dq1 - lc2 * np.sin(q1 + q2) * (dq1 + dq2)
    vy2 = p["l1"] * np.cos(q1) * dq1 + lc2 * np.cos(q1 + q2) * (dq1 + dq2)
    kinetic = 0.5 * (p["m1"] * v1**2 + i1 * dq1**2 + p["m2"] * (vx2**2 + vy2**2))
    kinetic += 0.5 * i2 * (dq1 + dq2) ** 2
    height1, height2 = lc1 * np.sin(q1), p["l1"] * np.sin(q1) + lc2 * np.sin(q1 + q2)
    return kinetic + p["gravity"] * (p["m1"] * height1 + p["m2"] * height2)


@pytest.mark.parametrize(("gravity", "n_steps"), [(0.0, 25), (9.81, 8)])
def test_the_arm_conserves_energy_without_friction(manager, gravity, n_steps):
    p = {"l1": 0.3, "l2": 0.35, "m1": 1.9, "m2": 1.5, "gravity": gravity}
    backend = arm(
        manager, **p, damping=0.0, torque_noise=0.0, start_noise=0.0, start_pose=(0.8, 1.2),
        physics_timestep=1e-4,
    )  # fmt: skip
    backend.reset(seed=0)
    push = backend.step(np.array([1.0, -0.5]))  # one step of torque sets it moving
    e0 = _energy(push, p)
    states = np.array([backend.step(np.zeros(2)) for _ in range(n_steps)])  # swinging freely
    drift = max(abs(_energy(s, p) - e0) for s in states)
    print(f"energy {e0:.6f} J, largest drift {drift:.2e} J")
    assert drift < 1e-3 * abs(e0)  # semi-implicit Euler at 0.1 ms: first order
    assert np.ptp(states[:, 0]) > 0.05  # it did move ...
    assert (states[:, :2] > (-0.6, 0.0)).all() and (states[:, :2] < (2.4, 2.6)).all()  # freely


def test_the_arm_state_is_its_forward_kinematics(manager):
    traj = casml.rollout(arm(manager), np.tile([[0.3, -0.2]], (50, 1)), 3)
    q1, q2 = traj.states[:, 0], traj.states[:, 1]
    x = 0.3 * np.cos(q1) + 0.35 * np.cos(q1 + q2)
    y = 0.3 * np.sin(q1) + 0.35 * np.sin(q1 + q2)
    np.testing.assert_allclose(traj.states[:, 4], x, atol=1e-12)
    np.testing.assert_allclose(traj.states[:, 5], y, atol=1e-12)
    np.testing.assert_allclose(traj.states[:, 6], np.hypot(x, y), atol=1e-12)
    # velocities are the angles' rate of change (semi-implicit Euler, 10 substeps per step)
    mid = (traj.states[1:, 2:4] + traj.states[:-1, 2:4]) / 2
    np.testing.assert_allclose(np.diff(traj.states[:, :2], axis=0) / 0.02, mid, atol=0.05)


def test_bad_arm_parameters_name_the_field(manager):
    with pytest.raises(ValueError, match=r"backend\.l1"):
        arm(manager, l1=-1.0)
    with pytest.raises(ValueError, match=r"start_pose outside the joint limits: elbow=3\.0"):
        arm(manager, start_pose=(0.5, 3.0))
    with pytest.raises(ValueError, match="physics_timestep must divide"):
        arm(manager, physics_timestep=0.003)


# -- the linear_gaussian model --------------------------------------------------------------------


def linear_system(n_episodes=6, n_steps=40, state_dim=5, action_dim=2, noise=0.0, seed=0):
    """Episodes of ``s' = s + A s + B a + c (+ noise)``, and the true ``[A, B, c]`` stacked."""
    rng = np.random.default_rng(seed)
    A = rng.normal(scale=0.05, size=(state_dim, state_dim))
    B = rng.normal(size=(state_dim, action_dim))
    c = rng.normal(scale=0.1, size=state_dim)
    episodes = []
    for _ in range(n_episodes):
        states = [rng.normal(size=state_dim)]
        actions = rng.normal(size=(n_steps, action_dim))
        for a in actions:
            s = states[-1]
            states.append(s + A @ s + B @ a + c + noise * rng.standard_normal(state_dim))
        episodes.append(casml.Trajectory(np.array(states), actions))
    return episodes, np.vstack([A.T, B.T, c])


def test_the_model_recovers_a_linear_system(installed):
    from casml_example_plugin.linear import LinearGaussian

    episodes, W = linear_system()
    model = LinearGaussian(ridge=0.0, random_state=0).fit(episodes)
    np.testing.assert_allclose(model.coef_, W, atol=1e-6)
    assert np.abs(model.covariance_).max() < 1e-12  # noise-free: no residual
    assert model.n_observations_ == 6 * 40
    assert (model.state_dim_, model.action_dim_) == (5, 2)
    np.testing.assert_array_equal(model.initial_states_, [e.states[0] for e in episodes])

    noisy, W = linear_system(n_episodes=40, noise=0.01, seed=1)
    model = LinearGaussian(random_state=0).fit(noisy)
    np.testing.assert_allclose(model.coef_, W, atol=5e-3)
    np.testing.assert_allclose(np.diag(model.covariance_), 1e-4, rtol=0.15)  # 0.01 ** 2


def test_observe_one_at_a_time_equals_fit(installed):
    from casml_example_plugin.linear import LinearGaussian

    episodes, _ = linear_system(noise=0.01)
    batch = LinearGaussian(random_state=3).fit(episodes)
    online = LinearGaussian(random_state=3)
    for e in episodes:
        for s, a, s1 in zip(e.states[:-1], e.actions, e.states[1:], strict=True):
            assert online.observe(s, a, s1) is online
    np.testing.assert_allclose(online.coef_, batch.coef_, atol=1e-10)
    np.testing.assert_allclose(online.covariance_, batch.covariance_, atol=1e-12)
    np.testing.assert_array_equal(online.initial_states_, batch.initial_states_)  # episodes found
    assert online.n_observations_ == batch.n_observations_


def test_the_models_successors(installed):
    from casml_example_plugin.linear import LinearGaussian

    episodes, _ = linear_system(noise=0.01)
    model = LinearGaussian(n_candidates=16, random_state=0).fit(episodes)
    s, a = episodes[0].states[3], episodes[0].actions[3]
    succ = model.successors(s, a)
    assert isinstance(succ, casml.Successors)
    assert succ.states.shape == (16, 5)
    np.testing.assert_array_equal(succ.probs, np.full(16, 1 / 16))
    np.testing.assert_allclose(succ.mean(), model.predict([s], [a])[0], atol=1e-12)
    spread = np.cov(succ.states.T)
    assert np.allclose(np.diag(spread), np.diag(model.covariance_), rtol=1.0)  # same order

    # seeded: the same random_state gives the same candidates, another seed others
    again = LinearGaussian(n_candidates=16, random_state=0).fit(episodes).successors(s, a)
    other = LinearGaussian(n_candidates=16, random_state=1).fit(episodes).successors(s, a)
    np.testing.assert_array_equal(again.states, succ.states)
    assert not np.allclose(other.states, succ.states)

    # batch == single, query by query
    S, A = episodes[1].states[:-1], episodes[1].actions
    batch = model.successors_batch(S, A)
    assert isinstance(batch, casml.SuccessorsBatch) and len(batch) == len(S)
    for q in (0, 7, len(S) - 1):
        np.testing.assert_array_equal(batch[q].states, model.successors(S[q], A[q]).states)
    assert batch.sample(np.random.default_rng(0)).shape == (len(S), 5)


def test_the_model_follows_the_transition_model_rules(installed):
    from casml_example_plugin.linear import LinearGaussian
    from sklearn.base import clone

    model = LinearGaussian(n_candidates=8, random_state=0)
    assert not isinstance(model, casml.TransitionModel)  # fitted state appears at fit
    for call in (
        lambda: model.successors(np.zeros(5), np.zeros(2)),
        lambda: model.successors_batch(np.zeros((2, 5)), np.zeros((2, 2))),
        lambda: model.sample_initial(np.random.default_rng(0)),
    ):
        with pytest.raises(casml.NotFittedError):
            call()
    data, _ = linear_system(noise=0.01)
    other, _ = linear_system(state_dim=3, action_dim=1, seed=5)
    assert model.fit(data) is model
    assert isinstance(model, casml.TransitionModel)
    once = model.successors(data[0].states[2], data[0].actions[2]).states
    twice = clone(model).fit(other).fit(data).successors(data[0].states[2], data[0].actions[2])
    np.testing.assert_array_equal(twice.states, once)  # a second fit discards the first
    assert clone(model).get_params() == model.get_params()
    assert not hasattr(clone(model), "coef_")
    start = model.sample_initial(np.random.default_rng(0))
    assert any(np.array_equal(start, e.states[0]) for e in data)
    with pytest.raises(ValueError, match="expected states"):
        model.successors(np.zeros(4), np.zeros(2))
    with pytest.raises(casml.ConfigError, match=r"model\.n_candidates"):
        LinearGaussian(n_candidates=0).fit(data)


def test_the_model_passes_check_model(manager):
    from casml_example_plugin.linear import LinearGaussian

    from casml.testing.models import check_model
    from casml.testing.tags import model_tags

    assert model_tags(LinearGaussian()) == model_tags(casml.CASML.paper())  # every check applies
    on_the_arm = casml.sample_trajectories(arm(manager), TORQUES[:5].repeat(4, axis=0), 4, 0)
    for data in (None, on_the_arm):  # the checks' 3-D toy data, and 7-D states / 2-D actions
        for check in check_model(LinearGaussian(n_candidates=8, random_state=0), data):
            check()


# -- the one_step experiment kind and the configs -------------------------------------------------

SMALL = ["--quiet", "--set=executor={backend: sequential}", "--set=logging.rerun.enabled=false"]


def run(config: Path, out: Path, *overrides: str, capsys) -> dict:
    code = main(["run", str(config), "--out", str(out), *SMALL, *[f"--set={o}" for o in overrides]])
    assert code == 0, capsys.readouterr().err
    return json.loads((out / "results.json").read_text())


def test_one_step_runs_the_plugin_model_on_the_plugin_backend(installed, tmp_path, capsys):
    out = tmp_path / "one_step"
    overrides = ("experiment.n_instances=2", "experiment.n_train=6", "experiment.n_test=2")
    results = run(CONFIGS / "arm7_one_step.yaml", out, *overrides, capsys=capsys)
    assert results["experiment"] == "one_step" and results["backend"] == "two_link_arm"
    assert results["config"]["model"] == {
        "name": "linear_gaussian",
        "n_candidates": 32,
        "ridge": 1e-6,
    }
    metrics = results["metrics"]
    assert set(metrics) == {"one_step_error", "no_change_error", "error_ratio", "coverage"}
    assert metrics["coverage"]["mean"] == 1.0 and results["failures"] == 0
    # the model predicts the arm's next state far better than "nothing moves"
    assert metrics["error_ratio"]["mean"] < 0.5
    assert metrics["one_step_error"]["mean"] < metrics["no_change_error"]["mean"]
    assert results["space"]["state_names"][-1] == "reach"
    record = json.loads((out / "units" / "i01.json").read_text())
    assert record["n_train_transitions"] == 6 * 100 and record["n_test_transitions"] == 2 * 100
    assert set(record["per_dimension"]) == set(results["space"]["state_names"])
    assert (out / "figures" / "one_step_error.png").stat().st_size > 10_000
    header = (out / "one_step.csv").read_text().splitlines()[0]
    assert header.startswith("unit,group,instance,complete,failures,n_train_transitions")

    # the same run again resumes every unit, with the same results
    again = run(CONFIGS / "arm7_one_step.yaml", out, *overrides, capsys=capsys)
    assert again["n_computed"] == 0 and again["metrics"] == metrics

    # CASML on the same data, in the same kind
    casml_run = run(
        CONFIGS / "arm7_one_step.yaml",
        tmp_path / "casml",
        *overrides,
        "model={name: casml, retrieval: {name: knn, k: 10}}",
        capsys=capsys,
    )
    assert casml_run["metrics"]["coverage"]["mean"] > 0.5


def test_the_approximation_kind_runs_on_the_plugin_backend(installed, tmp_path, capsys):
    overrides = ("experiment.n_instances=2", "experiment.n_train=6")
    results = run(
        CONFIGS / "arm7_approximation.yaml", tmp_path / "casml", *overrides, capsys=capsys
    )
    assert results["experiment"] == "approximation" and results["backend"] == "two_link_arm"
    # torques are not displacements: no 'action' metric; the others over the 7-D state
    assert list(results["metrics"]) == ["minmax", "delta", "position"]
    assert list(results["metrics_absent"]) == ["action"]  # with the reason
    assert results["n_complete"] == 2
    assert results["space"]["action_names"] == ["tau_shoulder", "tau_elbow"]
    assert results["space"]["step_seconds"] == 0.02  # the figures' time axis, in seconds
    figures = sorted(p.name for p in (tmp_path / "casml" / "figures").iterdir())
    assert figures == ["fig4a_metrics.png", "fig4b_trajectory.png"]

    # the built-in kind takes the plugin's model too
    linear = run(
        CONFIGS / "arm7_approximation.yaml",
        tmp_path / "linear",
        *overrides,
        "model={name: linear_gaussian}",
        capsys=capsys,
    )
    assert linear["n_complete"] == 2 and linear["failures"] == 0
    assert list(linear["metrics"]) == ["minmax", "delta", "position"]


def test_a_policy_of_the_wrong_width_is_a_config_error(installed, tmp_path, capsys):
    code = main(
        ["run", str(CONFIGS / "arm7_one_step.yaml"), "--out", str(tmp_path), *SMALL,
         "--set=policies.policy={kind: scripted, name: lift}"]
    )  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert "policies.policy" in err
    assert "3 action columns" in err and "takes 2 (tau_shoulder, tau_elbow)" in err


def test_the_plugins_listing_shows_every_contribution(manager, capsys):
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    example = out[out.index("example  (entry point") :]
    for line in (
        "scoring strategy 'kde'  (casml_example_plugin.KernelDensityScorer)",
        "backend 'two_link_arm'  (casml_example_plugin.arm:TwoLinkArm)",
        "transition model 'linear_gaussian'  (casml_example_plugin.linear:LinearGaussian)",
        "experiment kind 'one_step'  (casml_example_plugin.one_step:OneStep)",
        "torque_noise: float = default 0.05  Std of the torque noise added to each joint per "
        "step, N m.",
        "n_candidates: int = default 32  Candidate successors per query, K (1 to 100,000).",
    ):
        assert line in example, line


def test_the_schema_holds_the_plugins_sections(manager, capsys):
    assert main(["schema"]) == 0
    defs = json.loads(capsys.readouterr().out)["$defs"]
    assert defs["OneStepSection"]["properties"]["action_noise"]["minimum"] == 0
    assert defs["ModelLinearGaussianSection"]["properties"]["ridge"]["minimum"] == 0
    assert "torque_noise" in defs["BackendTwoLinkArmSection"]["properties"]


def test_casml_validate_accepts_the_approximation_config(manager, capsys):
    assert main(["validate", str(CONFIGS / "arm7_approximation.yaml")]) == 0
    out = capsys.readouterr().out
    assert "valid (approximation experiment on two_link_arm; model casml (knn, cosine" in out


def test_casml_validate_accepts_the_one_step_config(manager, capsys):
    assert main(["validate", str(CONFIGS / "arm7_one_step.yaml")]) == 0, capsys.readouterr().err
    assert "valid (one_step experiment on two_link_arm; model linear_gaussian" in (
        capsys.readouterr().out
    )
