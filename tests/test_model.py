"""CASML end to end on synthetic dynamics: exactness, noise bounds, determinism, API rules."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

import casml
from casml import metrics
from casml.datasets import smooth_actions, synthetic_benchmark
from casml.errors import ConfigError, NoPrediction, NotFittedError

KEEP_ALL = {"name": "casml", "tau": 0.0, "sigma": 0.0}


def integrate(start, actions, noise=0.0, rng=None):
    states = [np.asarray(start, float)]
    for a in actions:
        step = a if noise == 0 else a + rng.normal(0, noise, len(a))
        states.append(states[-1] + step)
    return casml.Trajectory(np.array(states), actions)


@pytest.fixture(scope="module")
def policies():
    rs = np.random.RandomState(1)
    return [smooth_actions(60, rs) for _ in range(4)]


def test_deterministic_dynamics_reproduce_a_seen_policy_exactly(policies):
    """s' = s + a: with every case kept and a radius below the step, the model is the data."""
    start = np.array([0.2, 0.1, 0.4])

    # turn each policy by a quarter turn about z more than the last, so reuse tells
    # them apart at the shared start state
    def turned(actions, quarter):
        c, s = np.cos(quarter * np.pi / 2), np.sin(quarter * np.pi / 2)
        return actions @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    policies = [turned(p, i) for i, p in enumerate(policies)]
    trajectories = [integrate(start, p) for p in policies]
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 1e-4}, retention=KEEP_ALL)
    model.fit(trajectories)
    assert len(model.case_base) == sum(len(p) for p in policies)
    for trajectory, policy in zip(trajectories, policies, strict=True):
        approx = casml.approximate(model, policy, np.random.default_rng(0), initial_state=start)
        np.testing.assert_allclose(approx.states, trajectory.states, rtol=0, atol=1e-12)
        assert metrics.position(approx, [trajectory]) < 1e-12


def test_deterministic_dynamics_with_paper_retention_stay_on_the_policy(policies):
    start = np.array([0.2, 0.1, 0.4])
    trajectories = [integrate(start, policies[0]) for _ in range(3)]
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.005}).fit(trajectories)
    assert 0 < len(model.case_base) < len(policies[0])  # retention dropped predicted cases
    approx = casml.approximate(model, policies[0], np.random.default_rng(0))
    # every candidate is the effect of a cosine-similar action (rho .97) of a nearby case
    assert metrics.delta(approx, trajectories) < 0.0015
    assert metrics.position(approx, trajectories) < 0.01


def test_noisy_dynamics_metrics_are_bounded_by_the_noise():
    """Metrics of a model of s' = s + a + N(0, σ²) against bounds derived from σ.

    One step's noise has expected norm ``E‖N(0, σ² I₃)‖ = 2σ√(2/π) ≈ 1.596σ``.  A
    reused case's Δs carries one such noise, so ``delta`` (against the mean of 50
    samples, whose noise is /√50) is about 1.6σ; an approximated trajectory is a
    random walk whose distance from the mean grows like 1.596σ√t, so ``position``
    is about 1.596σ·(2/3)√T.  ``minmax`` has no closed form: it is compared with
    the same metric of fresh samples of the true dynamics.
    """
    sigma = 0.0005
    episodes, _ = synthetic_benchmark(n_train=70, n_states=60, noise=sigma, seed=3)
    train, fresh = episodes[:50], episodes[50:]
    actions = train[0].actions
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.01}).fit(train)
    batch = casml.approximate_many(model, actions, 20, np.random.default_rng(1))
    assert batch.complete.all()

    def mean_metrics(trajectories):
        results = [metrics.evaluate(s, train, actions) for s in trajectories]
        return {k: np.mean([r[k] for r in results]) for k in metrics.METRICS}

    model_metrics = mean_metrics(batch.states)
    truth = mean_metrics([t.states for t in fresh])
    one_step = 2 * sigma * np.sqrt(2 / np.pi)
    random_walk = one_step * (2 / 3) * np.sqrt(train[0].n_steps)
    assert 0.5 * one_step < model_metrics["delta"] < 2.0 * one_step
    assert 0.5 * one_step < truth["delta"] < 2.0 * one_step  # the bound fits the truth too
    assert model_metrics["position"] < 2.0 * random_walk
    assert model_metrics["action"] < 2.0 * one_step
    # triangle inequality: |mean‖a − Δs_s‖ − mean‖a − Δs_a‖| <= mean‖Δs_s − Δs_a‖
    assert model_metrics["action"] <= model_metrics["delta"] + 1e-12
    assert model_metrics["minmax"] < 3.0 * truth["minmax"]


def test_one_seed_one_result_to_the_bit(policies):
    train, held = synthetic_benchmark(n_train=10, n_states=50, seed=5)
    runs = []
    for _ in range(2):
        model = casml.CASML.paper(
            retrieval={"name": "radius", "radius": 0.02}, scoring={"name": "hmm", "n_states": 3}
        ).fit(train)
        approx = casml.approximate(model, held.actions, np.random.default_rng(42))
        batch = casml.approximate_many(model, held.actions, 5, np.random.default_rng(42))
        runs.append((approx.states, batch.states, model.hmm.means_))
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)
    other = casml.approximate(model, held.actions, np.random.default_rng(43))
    assert not np.array_equal(other.states, runs[0][0])


def test_action_offset_adaptation_generalises_a_sagging_arm(policies):
    """An arm that sags 0.5 mm per step under every command: s' = s + a + b.

    Trained on one policy, plain reuse predicts the training actions' effects
    ``a_c + b`` for an unseen, turned policy, an error of ``‖a - a_c‖`` per
    step; action-offset adaptation predicts ``(a_c + b) + (a - a_c) = a + b``,
    the truth.
    """
    start, sag = np.array([0.2, 0.1, 0.4]), np.array([0.0, 0.0, -0.0005])
    policy = policies[0][:20]  # 20 steps: the turned path stays within the radius
    train = [casml.Trajectory(integrate(start, policy + sag).states, policy)]
    c, s = np.cos(0.15), np.sin(0.15)  # 8.6 degrees about z: within rho = 0.95
    unseen = policy @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    truth = integrate(start, unseen + sag)
    errors = {}
    for adaptation in ("none", "action_offset"):
        model = casml.CASML.paper(
            retrieval={"name": "radius", "radius": 0.02},
            reuse={"name": "cosine", "rho": 0.95, "adaptation": adaptation},
        ).fit(train)
        approx = casml.approximate(model, unseen, np.random.default_rng(0), initial_state=start)
        errors[adaptation] = metrics.delta(approx, [truth])
    assert errors["none"] > 0.0003  # about ‖a - a_c‖: 0.15 rad of a 3 mm step
    assert errors["action_offset"] < 1e-12


def test_failure_carries_the_step():
    actions = np.tile([[0.003, 0.0, 0.0]], (10, 1))
    trajectory = integrate(np.zeros(3), actions)
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.001}, retention=KEEP_ALL)
    model.fit([trajectory])
    turned = actions.copy()
    turned[4:] = [0.0, 0.003, 0.0]  # never seen: reuse finds nothing at step 4
    with pytest.raises(NoPrediction) as info:
        casml.approximate(model, turned, np.random.default_rng(0))
    assert info.value.step == 4
    assert info.value.partial.shape == (5, 3)
    batch = casml.approximate_many(model, turned, 3, np.random.default_rng(0))
    np.testing.assert_array_equal(batch.failed_at, [4, 4, 4])
    assert np.isnan(batch.states[:, 5:]).all()
    with pytest.raises(NoPrediction):
        model.sample(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.random.default_rng(0))


def test_observe_equals_fit(policies):
    train, held = synthetic_benchmark(n_train=5, n_states=40, seed=2)
    fitted = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.01}).fit(train)
    online = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.01})
    for trajectory in train:
        for s, a, s1 in zip(
            trajectory.states[:-1], trajectory.actions, trajectory.states[1:], strict=True
        ):
            online.observe(s, a, s1)
    np.testing.assert_array_equal(online.case_base.states, fitted.case_base.states)
    np.testing.assert_array_equal(online.initial_states, fitted.initial_states)
    s, a = held.states[10], held.actions[10]
    np.testing.assert_array_equal(online.successors(s, a).probs, fitted.successors(s, a).probs)


def test_observe_marks_the_hmm_stale_and_refits_lazily():
    train, _ = synthetic_benchmark(n_train=3, n_states=30, seed=4)
    model = casml.CASML.paper().fit(train)
    first = model.hmm
    assert model.hmm is first  # not refitted without new experience
    model.observe(train[0].states[0], train[0].actions[0], train[0].states[1] + 0.01)
    assert model.hmm is not first
    assert len(model.initial_states) == 4


def test_sample_initial_draws_uniformly_from_D():
    train, _ = synthetic_benchmark(n_train=4, n_states=10, seed=6)
    model = casml.CASML.paper().fit(train)
    rng = np.random.default_rng(0)
    draws = np.array([model.sample_initial(rng) for _ in range(4000)])
    starts = np.array([t.states[0] for t in train])
    which = [int(np.flatnonzero((starts == d).all(axis=1))[0]) for d in draws]
    counts = np.bincount(which, minlength=4)
    assert counts.min() > 850 and counts.max() < 1150  # 1000 ± 4.7 sd


# -- estimator conventions (scikit-learn's rules) -------------------------------------------
def test_init_only_stores_parameters_and_clone_works():
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 3}, random_state=7)
    assert vars(model) == {
        "retrieval": {"name": "knn", "k": 3},
        "reuse": None,
        "retention": None,
        "scoring": None,
        "preset": "paper",
        "random_state": 7,
        "brute_force_threshold": 16384,
        "registry": None,
    }
    twin = clone(model).set_params(random_state=8)
    assert twin.get_params()["random_state"] == 8 and model.random_state == 7


def test_unfitted_model_raises_not_fitted():
    model = casml.CASML.paper()
    assert not hasattr(model, "hmm")
    assert not hasattr(model, "case_base")
    with pytest.raises(NotFittedError):
        model.successors(np.zeros(3), np.zeros(3))


def test_fit_returns_self_and_a_second_fit_discards_the_first():
    train, _ = synthetic_benchmark(n_train=3, n_states=20, seed=1)
    other, _ = synthetic_benchmark(n_train=2, n_states=20, seed=2)
    model = casml.CASML.paper()
    assert model.fit(train) is model
    n_first = len(model.case_base)
    model.fit(other)
    assert len(model.initial_states) == 2
    assert len(model.case_base) == len(casml.CASML.paper().fit(other).case_base)
    assert n_first != 0


def test_strategy_objects_are_not_mutated_by_fit():
    from casml.plugins.strategies import HMMScorer

    scorer = HMMScorer(n_states=2)
    train, _ = synthetic_benchmark(n_train=2, n_states=20)
    model = casml.CASML.paper(scoring=scorer).fit(train)
    assert model.hmm.n_components == 2
    assert "hmm_" not in vars(scorer)
    assert model.scoring is scorer


def test_from_config_takes_the_issue_example():
    model = casml.CASML.from_config(
        {
            "retrieval": {"name": "radius", "radius": 0.025},
            "reuse": {"name": "cosine", "rho": 0.97},
            "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
            "scoring": {"name": "hmm", "n_states": 2},
        }
    )
    config = model.get_config()
    assert config["retrieval"] == {"name": "radius", "radius": 0.025}
    assert config["scoring"]["n_states"] == 2 and config["scoring"]["covariance_type"] == "full"
    assert casml.CASML.paper().get_config() == {  # the defaults are the paper's Figure-4 values
        "retrieval": {"name": "radius", "radius": 0.001},
        "reuse": {"name": "cosine", "rho": 0.97, "adaptation": "none"},
        "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
        "scoring": config["scoring"],
    }


# -- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("section", "message"),
    [
        ({"retrieval": {"name": "radius", "radius": -0.01}}, r"model\.retrieval\.radius"),
        ({"retrieval": {"name": "knn", "k": 0}}, r"model\.retrieval\.k"),
        ({"retrieval": {"name": "nearest"}}, r"model\.retrieval\.name.*'knn', 'radius'"),
        ({"reuse": {"name": "cosine", "rho": 2}}, r"model\.reuse\.rho"),
        ({"retention": {"name": "casml", "tau": -1}}, r"model\.retention\.tau"),
        ({"retention": {"name": "casml", "sigma": -1}}, r"model\.retention\.sigma"),
        ({"scoring": {"name": "hmm", "n_states": 0}}, r"model\.scoring\.n_states"),
        (
            {"scoring": {"name": "hmm", "covariance_type": "round"}},
            r"model\.scoring\.covariance_type",
        ),
        ({"scoring": {"n_states": 2}}, r"model\.scoring\.n_states"),  # the default's: uniform
        ({"retrival": {"name": "radius"}}, r"model\.retrival"),
    ],
)
def test_bad_config_names_the_field(section, message):
    with pytest.raises(ConfigError, match=message):
        casml.CASML.from_config(section)


def test_every_bad_parameter_is_reported_at_once():
    with pytest.raises(ConfigError) as info:
        casml.CASML.from_config(
            {"retrieval": {"name": "radius", "radius": 0}, "reuse": {"name": "cosine", "rho": 9}}
        )
    assert [i.path for i in info.value.errors] == ["model.retrieval.radius", "model.reuse.rho"]


def test_bad_parameters_fail_at_fit_without_side_effects():
    train, _ = synthetic_benchmark(n_train=2, n_states=10)
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": -1})
    with pytest.raises(ValueError, match=r"retrieval\.radius"):
        model.fit(train)
    assert not hasattr(model, "case_base_")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((np.zeros(2), np.zeros(3), np.zeros(3)), r"state must have last dimension 3"),
        ((np.zeros(3), np.zeros(4), np.zeros(3)), r"action must have last dimension 3"),
        ((np.zeros(3), np.zeros(3), np.zeros(2)), r"next_state must have last dimension 3"),
        ((np.zeros((1, 3)), np.zeros(3), np.zeros(3)), r"state must be a 1-D array"),
        ((np.array([0, np.nan, 0]), np.zeros(3), np.zeros(3)), r"state must be finite"),
        ((np.zeros(3), np.array([0, 0, np.inf]), np.zeros(3)), r"action must be finite"),
        ((np.zeros(3), "left", np.zeros(3)), r"action must be a numeric array"),
        ((0.1, np.zeros(3), np.zeros(3)), r"state must be a 1-D array .* got shape \(\)"),
        ((np.zeros(3), np.zeros(3) * 1j, np.zeros(3)), r"action must be real"),
        ((np.zeros(3), np.zeros(3), np.ones(3)), r"new_episode=False, but state does not"),
    ],
)
def test_rejected_observation_leaves_the_model_unchanged(args, message):
    train, _ = synthetic_benchmark(n_train=2, n_states=10)
    model = casml.CASML.paper().fit(train)
    hmm = model.hmm
    before = (len(model.case_base), model.n_observations_, model.initial_states.copy())
    with pytest.raises(ValueError, match=message):
        model.observe(*args, new_episode=False)
    assert (len(model.case_base), model.n_observations_) == before[:2]
    np.testing.assert_array_equal(model.initial_states, before[2])
    assert model.hmm is hmm  # not marked stale: nothing was learned


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: casml.Trajectory(np.zeros((1, 3)), np.zeros((0, 3))), "at least one step"),
        (lambda: casml.Trajectory(np.zeros((3, 3)), np.zeros((3, 3))), "one row more"),
        (lambda: casml.Trajectory(np.zeros(3), np.zeros((2, 3))), "states must be a 2-D"),
        (
            lambda: casml.Trajectory(np.full((3, 3), np.nan), np.zeros((2, 3))),
            "states must be finite",
        ),
    ],
)
def test_bad_trajectories(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_bad_fit_and_query_inputs():
    train, _ = synthetic_benchmark(n_train=2, n_states=10)
    with pytest.raises(ValueError, match="at least one Trajectory"):
        casml.CASML.paper().fit([])
    with pytest.raises(ValueError, match=r"trajectories\[1\] must be a casml.Trajectory"):
        casml.CASML.paper().fit([train[0], np.zeros((3, 3))])
    mixed = casml.Trajectory(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"trajectories\[1\] has state/action dimensions"):
        casml.CASML.paper().fit([train[0], mixed])
    model = casml.CASML.paper().fit(train)
    with pytest.raises(ValueError, match="same number of rows"):
        model.successors_batch(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"actions must have last dimension 3"):
        casml.approximate(model, np.zeros((4, 2)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        casml.approximate_many(model, np.zeros((4, 3)), 0, np.random.default_rng(0))


def test_first_observation_starts_an_episode_even_when_told_to_continue():
    model = casml.CASML.paper(retention=KEEP_ALL)
    a = np.array([0.001, 0.0, 0.0])
    model.observe(np.zeros(3), a, a, new_episode=False)
    model.observe(a, a, 2 * a, new_episode=False)
    np.testing.assert_array_equal(model.initial_states, [np.zeros(3)])
    assert model.episodes_.lengths.tolist() == [3]  # s0, s1, s2 in one episode for the HMM
    np.testing.assert_array_equal(model.successors(np.zeros(3), a).states, [a, a])  # s + Δs


def test_new_episode_true_starts_one_where_the_state_continues():
    model = casml.CASML.paper(retention=KEEP_ALL)
    a = np.array([0.001, 0.0, 0.0])
    model.observe(np.zeros(3), a, a)
    model.observe(a, a, 2 * a, new_episode=True)
    np.testing.assert_array_equal(model.initial_states, [np.zeros(3), a])
    with pytest.raises(ValueError, match="new_episode must be True, False or None"):
        model.observe(2 * a, a, 3 * a, new_episode="yes")


def test_observe_keeps_no_reference_to_the_callers_arrays():
    """A caller that updates its state array in place still builds one episode."""
    model = casml.CASML.paper(retention=KEEP_ALL)
    a = np.array([0.001, 0.0, 0.0])
    s, nxt = np.zeros(3), a.copy()
    for _ in range(5):
        model.observe(s, a, nxt)
        s = nxt.copy()
        nxt += a
    assert len(model.initial_states) == 1
    assert model.n_observations_ == 5


def test_a_fit_rejected_by_a_strategy_leaves_the_fitted_model_usable():
    train, held = synthetic_benchmark(n_train=3, n_states=20)
    model = casml.CASML.paper(
        retrieval={"name": "radius", "radius": 0.01},
        reuse={"name": "cosine", "adaptation": "action_offset"},
    ).fit(train)
    before = model.successors(held.states[3], held.actions[3])
    narrow = casml.Trajectory(train[0].states, train[0].actions[:, :2])
    with pytest.raises(ConfigError, match=r"reuse\.adaptation"):
        model.fit([narrow])
    after = model.successors(held.states[3], held.actions[3])
    np.testing.assert_array_equal(after.states, before.states)
    np.testing.assert_array_equal(after.probs, before.probs)


@pytest.mark.parametrize("rng", [None, 0, np.random.RandomState(0)])
def test_every_draw_needs_a_generator(rng):
    train, held = synthetic_benchmark(n_train=2, n_states=10)
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.01}).fit(train)
    for call in (
        lambda: model.sample(held.states[0], held.actions[0], rng),
        lambda: model.sample_initial(rng),
        lambda: casml.approximate(model, held.actions, rng),
        lambda: casml.approximate_many(model, held.actions, 2, rng),
        lambda: model.successors_batch(held.states[:2], held.actions[:2]).sample(rng),
    ):
        with pytest.raises(ValueError, match=r"rng must be a numpy\.random\.Generator"):
            call()


def test_fit_and_approximate_name_their_arguments():
    train, held = synthetic_benchmark(n_train=2, n_states=10)
    with pytest.raises(ValueError, match=r"trajectories must be an iterable of casml\.Trajectory"):
        casml.CASML.paper().fit(None)
    with pytest.raises(ValueError, match="wrap one in a list"):
        casml.CASML.paper().fit(train[0])
    with pytest.raises(NotFittedError):
        casml.approximate(casml.CASML.paper(), held.actions, np.random.default_rng(0))
    with pytest.raises(NotFittedError):
        casml.approximate_many(casml.CASML.paper(), held.actions, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"states must have a last dimension >= 1"):
        casml.Trajectory(np.zeros((3, 0)), np.zeros((2, 1)))


@pytest.mark.parametrize("retrieval", [{"name": "radius", "radius": 0.01}, {"name": "knn", "k": 5}])
def test_batch_equals_single_queries_when_a_kd_tree_serves_the_case_base(retrieval):
    train, held = synthetic_benchmark(n_train=4, n_states=40)
    model = casml.CASML.paper(retrieval=retrieval, retention=KEEP_ALL, brute_force_threshold=32)
    model.fit(train)
    assert model.case_base.index.uses_tree
    S, A = held.states[:-1], held.actions
    batch = model.successors_batch(S, A)
    for q in range(len(S)):
        single = model.successors(S[q], A[q])
        np.testing.assert_array_equal(batch[q].cases, single.cases)
        np.testing.assert_allclose(batch[q].probs, single.probs, atol=1e-12)
    assert sum(len(batch[q]) for q in range(len(S))) > len(S)  # the comparison had candidates
