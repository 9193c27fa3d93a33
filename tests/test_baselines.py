"""The baseline transition models ``knn_gaussian``, ``gp`` and ``mlp_ensemble`` (issue 11, part 4).

Each passes casml's ``TransitionModel`` conformance checks, is registered
and built from a config section, answers a batch bit for bit as it answers
one query at a time, learns through ``observe`` (refitting lazily) and runs
in casml's experiment kinds; and each computes what its docstring says (the
neighbourhood Gaussian, scikit-learn's GP prediction, the networks' forward
pass).
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

import casml
from casml.backends import BaseBackend
from casml.errors import ConfigError
from casml.experiments import build_model
from casml.hooks.manager import PluginManager
from casml.plugins.models.baseline import gaussian_offsets
from casml.plugins.models.gp import GaussianProcess
from casml.plugins.models.knn_gaussian import KNNGaussian
from casml.plugins.models.mlp_ensemble import MLPEnsemble
from casml.registry import builtin_registry
from casml.schemas import RunConfig
from casml.schemas.loading import validate_config
from casml.testing.data import toy_trajectories
from casml.testing.models import check_model

# small settings: the conformance suite fits each model a dozen times
FAST = {
    "knn_gaussian": lambda: KNNGaussian(k=5, n_candidates=16, random_state=0),
    "gp": lambda: GaussianProcess(n_candidates=16, max_train=30, random_state=0),
    "mlp_ensemble": lambda: MLPEnsemble(
        n_members=3, hidden_layer_sizes=(16,), max_iter=60, random_state=0
    ),
    "mlp_ensemble_residual": lambda: MLPEnsemble(
        n_members=2, hidden_layer_sizes=(8,), max_iter=40, residual_samples=5, random_state=0
    ),
}


@pytest.fixture(autouse=True)
def _one_thread():
    with threadpool_limits(limits=1):  # as the experiment kinds run them; far faster here
        yield


def _checks():
    for name, make in FAST.items():
        for check in check_model(make):
            yield pytest.param(check, id=f"{name}-{check.id}")


@pytest.mark.parametrize("check", list(_checks()))
def test_conformance(check):
    check()


@pytest.fixture(scope="module")
def episodes():
    return toy_trajectories(n_episodes=5, n_steps=30)


@pytest.mark.parametrize("name", list(FAST))
def test_a_batch_is_the_single_queries_bit_for_bit(name, episodes):
    with threadpool_limits(limits=1):
        model = FAST[name]().fit(episodes)
    states = np.concatenate([t.states[:-1] for t in episodes])
    actions = np.concatenate([t.actions for t in episodes])
    for rows in (slice(0, 1), slice(3, 10), slice(None)):
        batch = model.successors_batch(states[rows], actions[rows])
        for q in range(len(batch)):
            single = model.successors(states[rows][q], actions[rows][q])
            assert np.array_equal(batch[q].states, single.states), (name, rows, q)
            assert np.array_equal(batch[q].probs, single.probs)
    empty = model.successors_batch(np.empty((0, 3)), np.empty((0, 3)))
    assert len(empty) == 0 and empty.states.shape == (0, 3)


# ------------------------------------------------------------------ registry and configs


@pytest.mark.parametrize(
    ("name", "cls"),
    [("knn_gaussian", KNNGaussian), ("gp", GaussianProcess), ("mlp_ensemble", MLPEnsemble)],
)
def test_registered_and_built_from_a_section(name, cls):
    registry = builtin_registry()
    assert name in registry.names("model")
    model = build_model({"name": name}, registry, random_state=7)
    assert type(model) is cls and model.random_state == 7
    config = model.get_config()
    assert config["name"] == name
    again = build_model(config, registry, random_state=7)
    assert again.get_config() == config


def test_a_run_config_validates_the_sections():
    config = RunConfig.model_validate(
        {
            "experiment": {"kind": "approximation"},
            "policies": {"policy": {"kind": "scripted", "name": "lift"}},
            "model": {"name": "mlp_ensemble", "hidden_layer_sizes": [8, 8]},
        }
    )
    assert config.model.hidden_layer_sizes == (8, 8)
    with pytest.raises(ConfigError) as info:
        validate_config(
            {
                "experiment": {"kind": "approximation"},
                "policies": {"policy": {"kind": "scripted", "name": "lift"}},
                "model": {"name": "knn_gaussian", "k": 0},
            }
        )
    assert any(issue.path == "model.k" for issue in info.value.errors)


@pytest.mark.parametrize(
    ("model", "path"),
    [
        (KNNGaussian(k=0), "model.k"),
        (GaussianProcess(max_train=1), "model.max_train"),
        (MLPEnsemble(hidden_layer_sizes=(8, 0)), "model.hidden_layer_sizes.1"),
        (MLPEnsemble(activation="sigmoid"), "model.activation"),
        (KNNGaussian(random_state=-1), "model.random_state"),
    ],
)
def test_invalid_parameters_fail_at_fit_naming_the_key(model, path, episodes):
    assert model.get_params()  # __init__ stored them as given
    with pytest.raises(ConfigError) as info:
        model.fit(episodes)
    assert path in [issue.path for issue in info.value.errors]


# ------------------------------------------------------------------ online learning


def test_observe_refits_lazily_on_the_next_query(episodes):
    model = KNNGaussian(k=3, n_candidates=4).fit(episodes[:2])
    query = (episodes[3].states[5], episodes[3].actions[5])
    before = model.successors(*query).states
    tree = model.tree_
    t = episodes[3]
    for i in range(t.n_steps):
        model.observe(t.states[i], t.actions[i], t.states[i + 1])
    assert model.tree_ is tree  # nothing refitted yet
    after = model.successors(*query).states
    assert model.tree_ is not tree and not np.array_equal(before, after)
    assert model.n_observations_ == 2 * 30 + 30 and len(model.initial_states) == 3
    # the query's own experience is now among its neighbours: the mean moved towards it
    truth = t.states[6]
    assert np.linalg.norm(after.mean(0) - truth) < np.linalg.norm(before.mean(0) - truth)


def test_observe_from_nothing_matches_fit(episodes):
    model = GaussianProcess(n_candidates=4, max_train=50)
    for t in episodes[:2]:
        for i in range(t.n_steps):
            model.observe(t.states[i], t.actions[i], t.states[i + 1])
    fitted = GaussianProcess(n_candidates=4, max_train=50).fit(episodes[:2])
    s, a = episodes[2].states[4], episodes[2].actions[4]
    assert np.array_equal(model.successors(s, a).states, fitted.successors(s, a).states)
    assert model.n_cases_ == fitted.n_cases_ == 50


# ------------------------------------------------------------------ what each computes


def test_offsets_are_moment_matched():
    z = gaussian_offsets(32, 3, np.random.default_rng(0))
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-14)
    np.testing.assert_allclose(z.T @ z / 32, np.eye(3), atol=1e-12)
    assert np.array_equal(gaussian_offsets(1, 3, np.random.default_rng(0)), np.zeros((1, 3)))
    few = gaussian_offsets(3, 5, np.random.default_rng(0))
    np.testing.assert_allclose((few * few).mean(axis=0), 1.0)


def test_knn_gaussian_is_the_neighbourhood_gaussian_by_hand():
    # four experiences on a line; the query sits on the third one's state, k = 3
    states = np.array([[0.0], [1.0], [2.0], [3.0], [4.0]])
    actions = np.zeros((4, 1))
    states[1:] = states[:-1] + np.array([[1.0], [1.5], [2.0], [0.5]])
    episode = casml.Trajectory(states, actions)
    model = KNNGaussian(k=3, n_candidates=8, ridge=1e-6).fit([episode])
    mean, cov = model.predict_gaussian(states[2:3], actions[2:3])
    d = np.diff(states[:, 0])  # 1, 1.5, 2, 0.5 at s = 0, 1, 2.5, 4.5
    neighbours = d[np.argsort(np.abs(states[:-1, 0] - states[2, 0]))[:3]]  # s = 2.5, 1, 4.5
    variance_all = d.var()
    assert mean[0, 0] == pytest.approx(states[2, 0] + neighbours.mean())
    assert cov[0, 0, 0] == pytest.approx(neighbours.var(ddof=1) + 1e-6 * variance_all)
    cands = model.successors(states[2], actions[2]).states
    assert cands.mean() == pytest.approx(mean[0, 0])
    assert cands.var() == pytest.approx(cov[0, 0, 0])


def test_knn_gaussian_does_not_care_about_units(episodes):
    metres = KNNGaussian(k=4, n_candidates=8).fit(episodes)
    scaled = [casml.Trajectory(1000 * t.states, t.actions) for t in episodes]
    millimetres = KNNGaussian(k=4, n_candidates=8).fit(scaled)
    s, a = episodes[1].states[7], episodes[1].actions[7]
    np.testing.assert_allclose(
        1000 * metres.successors(s, a).states, millimetres.successors(1000 * s, a).states
    )


def test_gp_predicts_what_scikit_learn_predicts(episodes):
    model = GaussianProcess(n_candidates=4, max_train=80).fit(episodes)
    s = np.concatenate([t.states[:-1] for t in episodes])[::7]
    a = np.concatenate([t.actions for t in episodes])[::7]
    mean, std = model.predict_gaussian(s, a)
    x = (np.hstack([s, a]) - model.x_mean_) / model.x_scale_
    for k, gp in enumerate(model.regressors_):
        m, sd = gp.predict(x, return_std=True)
        np.testing.assert_allclose(s[:, k] + model.y_mean_[k] + m * model.y_scale_[k], mean[:, k])
        np.testing.assert_allclose(sd * model.y_scale_[k], std[:, k], rtol=1e-6)
    assert len(model.regressors_) == 3 and len(model.train_index_) == 80
    shared = GaussianProcess(n_candidates=4, max_train=80, shared_kernel=True).fit(episodes)
    assert len(shared.regressors_) == 1
    _, shared_std = shared.predict_gaussian(s, a)
    # one kernel: the standardised variances are the same in every dimension
    ratio = shared_std / shared.y_scale_
    np.testing.assert_allclose(ratio, np.repeat(ratio[:, :1], 3, axis=1), rtol=1e-12)


@pytest.mark.filterwarnings("ignore:gp. the hyperparameter fit:casml.errors.ConvergenceWarning")
def test_gp_learns_a_smooth_system():
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(4):
        s = [rng.uniform(-1, 1, 2)]
        acts = rng.uniform(-1, 1, (40, 1))
        for u in acts:
            x, v = s[-1]
            s.append(np.array([x + 0.05 * v, v + 0.05 * (-np.sin(x) + u[0])]))
        episodes.append(casml.Trajectory(np.array(s), acts))
    model = GaussianProcess(max_train=160).fit(episodes)
    test_s, test_a = rng.uniform(-1, 1, (50, 2)), rng.uniform(-1, 1, (50, 1))
    true_delta = np.stack(
        [0.05 * test_s[:, 1], 0.05 * (-np.sin(test_s[:, 0]) + test_a[:, 0])], axis=1
    )
    mean, _ = model.predict_gaussian(test_s, test_a)
    assert np.abs(mean - test_s - true_delta).max() < 0.1 * np.abs(true_delta).max()


def test_mlp_forward_pass_is_scikit_learns(episodes):
    model = FAST["mlp_ensemble_residual"]().fit(episodes)
    s = np.concatenate([t.states[:-1] for t in episodes])
    a = np.concatenate([t.actions for t in episodes])
    x = (np.hstack([s, a]) - model.x_mean_) / model.x_scale_
    members = model.predict_members(s, a)
    for m, net in enumerate(model.members_):
        expected = s + model.y_mean_ + net.predict(x).reshape(len(x), -1) * model.y_scale_
        np.testing.assert_allclose(members[:, m], expected, rtol=1e-12, atol=1e-15)
    succ = model.successors(s[0], a[0])
    assert len(succ) == 2 * 5  # members × residual samples
    np.testing.assert_allclose(succ.states.reshape(2, 5, 3).mean(axis=1), members[0], atol=1e-15)
    assert model.n_cases_ == 0
    weights = sum(
        w.size + b.size
        for net in model.members_
        for w, b in zip(net.coefs_, net.intercepts_, strict=True)
    )
    assert model.n_parameters_ == weights + 2 * 3


def test_mlp_members_disagree_through_the_bootstrap(episodes):
    model = MLPEnsemble(n_members=3, hidden_layer_sizes=(16,), max_iter=60).fit(episodes)
    succ = model.successors(episodes[0].states[3], episodes[0].actions[3])
    assert len(succ) == 3 and np.ptp(succ.states, axis=0).max() > 0
    np.testing.assert_allclose(succ.probs, 1 / 3)


# ------------------------------------------------------------------ in an experiment


class Cart(BaseBackend):
    """2-D state (position m, velocity m/s), 1-D force in [-1, 1] N."""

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
        self._state = self._state + np.array([0.02, -0.01]) * action[0] + noise
        return self._state.copy()


class CartPlugin:
    @casml.hookimpl
    def casml_register(self, registry):
        registry.add_backend("cart", Cart)


@pytest.mark.parametrize(
    "model",
    [
        {"name": "knn_gaussian"},
        {"name": "gp", "max_train": 60},
        {"name": "mlp_ensemble", "n_members": 2, "hidden_layer_sizes": [8], "max_iter": 30},
    ],
    ids=lambda m: m["name"],
)
def test_the_approximation_kind_runs_each_baseline(model, tmp_path):
    manager = PluginManager(load_entrypoints=False)
    manager.register(CartPlugin(), "cart")
    config = {
        "experiment": {"kind": "approximation", "n_instances": 2, "n_train": 6},
        "backend": {"name": "cart"},
        "policies": {"policy": {"kind": "uniform", "n_steps": 25, "seed": 3, "smoothness": 0.8}},
        "model": model,
        "logging": {"rerun": {"enabled": False}, "progress": False},
        "executor": {"backend": "sequential"},
        "output": str(tmp_path),
    }
    result = casml.run(config, plugin_manager=manager, quiet=True)
    assert result.n_units == 2 and result.n_incomplete == 0
    assert set(result.metrics) == {"minmax", "delta", "position"}
    assert result.metrics["position"]["mean"] < 0.05  # metres: it tracked the cart
