"""Any dimensions: toy backends of 7-D states / 2-D actions and a pendulum (3-D / 1-D).

Nothing here is Nao-shaped: the backends are written in the test on
:class:`casml.backends.BaseBackend`, declare their spaces, pass
``check_backend``, and drive rollouts, policy files, CASML, approximation
and the metrics end to end.
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import Field

import casml
from casml import metrics
from casml.backends import BaseBackend, BaseParams, SpaceInfo
from casml.policies.files import load_actions, save_actions
from casml.policies.objects import ActionSequence, FunctionPolicy, random_policy
from casml.sources.simulation import rollout, sample_trajectories
from casml.testing import check_backend
from casml.testing.sources import check_source

EFFECT = np.linspace(-1.0, 1.0, 14).reshape(7, 2) * 0.01  # state change per unit action


class Drift7(BaseBackend):
    """7-D state, 2-D action in [-1, 1]²: ``s' = s + E a + noise``, not a displacement."""

    class Params(BaseParams):
        noise: float = Field(1e-4, ge=0, le=1, description="Std of the per-step noise, units.")

    state_dim = 7
    action_dim = 2
    state_names = tuple(f"q{i}" for i in range(7))
    state_units = ("rad",) * 7
    action_names = ("u", "v")
    action_units = ("", "")
    action_low = (-1.0, -1.0)
    action_high = (1.0, 1.0)
    params: Any

    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        self._state = 0.01 * rng.standard_normal(7)
        return self._state.copy()

    def _apply_action(self, action: NDArray) -> NDArray:
        noise = self.params.noise * self.np_random.standard_normal(7)
        self._state = self._state + EFFECT @ action + noise
        return self._state.copy()


class Pendulum(BaseBackend):
    """Gymnasium's Pendulum-v1 dynamics: state (cos θ, sin θ, θ̇), action a torque in [-2, 2]."""

    state_dim = 3
    action_dim = 1
    state_names = ("cos_theta", "sin_theta", "theta_dot")
    state_units = ("", "", "rad/s")
    action_names = ("torque",)
    action_units = ("N m",)
    state_low = (-1.0, -1.0, -8.0)
    state_high = (1.0, 1.0, 8.0)
    action_low = (-2.0,)
    action_high = (2.0,)

    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        self._theta, self._omega = rng.uniform(-math.pi, math.pi), rng.uniform(-1.0, 1.0)
        return self._observe()

    def _observe(self) -> NDArray:
        return np.array([math.cos(self._theta), math.sin(self._theta), self._omega])

    def _apply_action(self, action: NDArray) -> NDArray:
        u = float(np.clip(action[0], -2.0, 2.0))  # the environment clips its torque
        dt, g = 0.05, 10.0
        omega = self._omega + (3 * g / 2 * math.sin(self._theta) + 3.0 * u) * dt
        self._omega = float(np.clip(omega, -8.0, 8.0))
        self._theta += self._omega * dt
        return self._observe()


BACKENDS = {"drift7": Drift7, "pendulum": Pendulum}


@pytest.fixture(params=sorted(BACKENDS))
def toy(request: pytest.FixtureRequest):
    with BACKENDS[request.param]() as backend:
        yield backend


# --------------------------------------------------------------------------- backends


def test_toy_backends_pass_check_backend(toy) -> None:
    check_backend(toy, close=False)
    meta = toy.metadata
    assert (meta.state_dim, meta.action_dim) == (toy.state_dim, toy.action_dim)
    assert not meta.action_is_displacement
    assert isinstance(toy, casml.backends.Backend)


def test_default_conformance_actions_follow_the_declared_bounds() -> None:
    seen = []

    class Recording(Pendulum):
        def _apply_action(self, action: NDArray) -> NDArray:
            seen.append(float(action[0]))
            return super()._apply_action(action)

    check_backend(Recording())
    assert set(seen) == {0.5, -0.5}  # centre 0 ± a quarter of the half-width 2


def test_undeclared_spaces_take_the_defaults() -> None:
    class Bare(BaseBackend):
        state_dim = 2
        action_dim = 2

        def _reset_sim(self, rng: np.random.Generator) -> NDArray:
            self._s = np.zeros(2)
            return self._s.copy()

        def _apply_action(self, action: NDArray) -> NDArray:
            self._s = self._s + action
            return self._s.copy()

    bare = Bare()
    check_backend(bare)
    meta = bare.metadata
    assert meta.state_names == ("s0", "s1") and meta.action_names == ("a0", "a1")
    assert meta.state_units == ("", "") and meta.action_low == (-math.inf, -math.inf)
    assert not meta.action_is_displacement  # only what is declared


class _Broken(Drift7):
    """Drift7 with metadata a test replaces."""

    fake: Any = None

    @property
    def metadata(self) -> Any:
        return self.fake


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"state_dim": 6}, r"_Broken\.metadata\.state_dim is 6, but the owner's state_dim is 7"),
        ({"action_names": ("u",)}, r"metadata\.action_names has 1 entries, action_dim is 2"),
        ({"state_units": ("m",) * 6}, r"metadata\.state_units has 6 entries"),
        ({"action_low": (0.0, 2.0)}, r"metadata\.action_low > action_high for \['v'\]"),
        ({"state_low": (math.nan,) * 7}, "hold NaN"),
        ({"action_is_displacement": True}, "action_dim 2 != state_dim 7"),
        ({"action_names": ("u", "U")}, "distinct"),
    ],
)
def test_check_backend_catches_incoherent_metadata(change: dict, message: str) -> None:
    good = Drift7().metadata
    fake = type("Fake", (), {**good.to_dict(), **change})()  # bypasses SpaceInfo's validation
    backend = _Broken()
    backend.fake = fake
    with pytest.raises(AssertionError, match=message):
        check_backend(backend)


def test_check_backend_catches_states_outside_the_declared_bounds() -> None:
    class Escaping(Pendulum):
        state_high = (1.0, 1.0, 0.5)  # theta_dot reaches more

    with pytest.raises(AssertionError, match=r"theta_dot = .* outside its declared bounds"):
        check_backend(Escaping())


def test_space_info_refuses_incoherent_declarations() -> None:
    with pytest.raises(ValueError, match="action_is_displacement=True needs action_dim"):
        SpaceInfo(state_dim=7, action_dim=2, action_is_displacement=True)
    with pytest.raises(ValueError, match=r"action_low must be <= action_high: u: 1.0 > 0.0"):
        SpaceInfo(1, 1, action_names=("u",), action_low=(1,), action_high=(0,))

    class Misdeclared(Drift7):
        action_names = ("u", "v", "w")

    with pytest.raises(ValueError, match="action_names must hold 2 names"):
        Misdeclared().metadata  # noqa: B018


# --------------------------------------------------------------------------- policies, files


@pytest.mark.parametrize("dim", [1, 2, 7])
def test_policy_files_of_the_backends_action_names(tmp_path: Path, dim: int) -> None:
    class Wide(Drift7):
        action_dim = dim
        action_names = tuple(f"u{i}" for i in range(dim))
        action_units = ("",) * dim
        action_low = (-1.0,) * dim
        action_high = (1.0,) * dim

        def _apply_action(self, action: NDArray) -> NDArray:
            self._state = self._state + 0.01 * action.sum()
            return self._state.copy()

    with Wide() as backend:
        meta = backend.metadata
        actions = random_policy(meta, 12, np.random.default_rng(dim), smoothness=0.5)
        path = save_actions(tmp_path / "policy.csv", actions, meta.action_names)
        loaded = load_actions(path, meta.action_names)
        assert np.array_equal(loaded, actions)
        trajectory = rollout(backend, loaded, seed=0)
        assert trajectory.actions.shape == (12, dim) and trajectory.states.shape == (13, 7)
        wrong = tuple(f"x{i}" for i in range(dim))
        with pytest.raises(ValueError, match=rf"line 1\) names the columns .*expected {wrong[0]}"):
            load_actions(path, wrong)


def test_random_policies_and_closed_loop_policies_drive_any_backend(toy) -> None:
    meta = toy.metadata
    actions = random_policy(meta, 30, np.random.default_rng(0), smoothness=0.8)
    low, high = meta.action_bounds
    assert ((actions >= low) & (actions <= high)).all()
    episodes = sample_trajectories(toy, actions, 3, seed=0)
    assert [e.states.shape for e in episodes] == [(31, toy.state_dim)] * 3

    def damp(state, t, rng):
        return np.clip(-state[-toy.action_dim :], low, high)

    policy = FunctionPolicy(damp, toy.action_dim, n_steps=20)
    with casml.BackendSource(type(toy), policy) as source:
        for check in check_source(source):
            check()


# --------------------------------------------------------------------------- model, metrics


@pytest.fixture(scope="module")
def drift_data() -> tuple[NDArray, list[casml.Trajectory], list[casml.Trajectory]]:
    """12 episodes of 12 smooth random policies; 5 more of the first, as a reference."""
    space = Drift7().metadata
    policies = [
        random_policy(space, 40, np.random.default_rng(k), smoothness=0.9) for k in range(12)
    ]
    with Drift7() as backend:
        train = [rollout(backend, p, seed=k) for k, p in enumerate(policies)]
        reference = sample_trajectories(backend, policies[0], 5, seed=1)
    return policies[0], train, reference


def _model(train: list[casml.Trajectory]) -> casml.CASML:
    knn = {"name": "knn", "k": 30}
    return casml.CASML.paper(retrieval=knn, reuse={"name": "cosine", "rho": 0.7}).fit(train)


def test_casml_learns_7d_states_with_2d_actions(drift_data) -> None:
    actions, train, reference = drift_data
    model = _model(train)
    assert isinstance(model, casml.TransitionModel)
    assert (model.state_dim_, model.action_dim_) == (7, 2)
    approx = casml.approximate(model, actions, np.random.default_rng(0))
    assert approx.states.shape == (41, 7)
    result = metrics.evaluate(
        approx, reference, action_is_displacement=Drift7().metadata.action_is_displacement
    )
    assert tuple(result) == metrics.STATE_METRICS  # no action metric: actions are not moves
    assert all(np.isfinite(v) and v >= 0 for v in result.values())
    standing = np.repeat(approx.states[:1], 41, axis=0)  # a model that predicts no motion
    assert result["position"] < 0.5 * metrics.position(standing, reference)
    with pytest.raises(ValueError, match="action_is_displacement=False"):
        metrics.evaluate(approx, reference)  # the backward-compatible default needs moves


def test_approximate_many_takes_one_sequence_per_trajectory(drift_data) -> None:
    actions, train, _ = drift_data
    model = _model(train)
    n = 6
    rng = np.random.default_rng(3)
    # candidate plans around the nominal sequence, as a sampling-based planner draws them
    plans = np.clip(actions + 0.1 * rng.standard_normal((n, *actions.shape)), -1, 1)
    start = np.repeat(model.initial_states[:1], n, axis=0)
    batch = casml.approximate_many(model, plans, n, np.random.default_rng(0), initial_states=start)
    assert batch.states.shape == (n, 41, 7) and batch.complete.all()
    assert np.array_equal(batch.actions, plans)
    for i, trajectory in enumerate(batch.trajectories()):
        assert np.array_equal(trajectory.actions, plans[i])
    # the plans differ, so do the trajectories; equal plans give the shared-sequence batch
    assert not np.allclose(batch.states[0], batch.states[1])
    shared = np.broadcast_to(actions, (n, *actions.shape))
    a = casml.approximate_many(model, shared, n, np.random.default_rng(5))
    b = casml.approximate_many(model, actions, n, np.random.default_rng(5))
    assert np.array_equal(a.states, b.states, equal_nan=True)
    assert np.array_equal(a.failed_at, b.failed_at)
    with pytest.raises(ValueError, match="must have n=6 sequences, got 2"):
        casml.approximate_many(model, plans[:2], n, np.random.default_rng(0))
    with pytest.raises(ValueError, match="last dimension 2"):
        casml.approximate_many(model, np.zeros((n, 4, 3)), n, np.random.default_rng(0))


def test_pendulum_end_to_end() -> None:
    with Pendulum() as backend:
        meta = backend.metadata
        actions = random_policy(meta, 60, np.random.default_rng(0), smoothness=0.9)
        train = sample_trajectories(backend, actions, 10, seed=0)
    model = casml.CASML.paper(retrieval={"name": "knn", "k": 5}).fit(train)
    assert (model.state_dim_, model.action_dim_) == (3, 1)
    batch = casml.approximate_many(model, actions, 5, np.random.default_rng(0))
    complete = batch.states[batch.complete]
    assert len(complete)
    result = metrics.evaluate(
        complete[0], train, action_is_displacement=meta.action_is_displacement
    )
    assert set(result) == {"minmax", "delta", "position"}


# --------------------------------------------------------------------------- lengths


def test_episodes_of_different_lengths(drift_data) -> None:
    actions, train, reference = drift_data
    ragged = [
        casml.Trajectory(t.states[: k + 1], t.actions[:k])
        for t, k in zip(train, (40, 10, 25, 40, 5, 33, 40, 17, 40, 3, 22, 40), strict=True)
    ]
    model = _model(ragged)
    assert len(model.initial_states) == 12
    assert model.n_observations_ == sum(t.n_steps for t in ragged)
    approx = casml.approximate(model, actions, np.random.default_rng(0))
    short_ref = [casml.Trajectory(t.states[: k + 1], t.actions[:k]) for t, k in
                 zip(reference, (40, 12, 30, 8, 40), strict=True)]  # fmt: skip
    result = metrics.evaluate(approx, short_ref, action_is_displacement=False)
    # by hand: the reference at state t is the mean over the episodes that reach it
    states = [t.states for t in short_ref]
    mean = np.array([np.mean([s[t] for s in states if len(s) > t], axis=0) for t in range(41)])
    expected = np.linalg.norm(mean - approx.states, axis=1).mean()
    assert result["position"] == pytest.approx(expected, rel=1e-12)
    # a shorter approximation: compared over its own steps
    cut = casml.Trajectory(approx.states[:11], approx.actions[:10])
    position = metrics.evaluate(cut, short_ref, action_is_displacement=False)["position"]
    assert position == pytest.approx(np.linalg.norm(mean[:11] - cut.states, axis=1).mean())


def test_closed_loop_policy_in_approximate_many(drift_data) -> None:
    _, train, _ = drift_data
    model = _model(train)
    calls: list[int] = []

    def feedback(state, t, rng):
        calls.append(t)
        return np.clip(-10 * state[:2], -1, 1)

    policy = FunctionPolicy(feedback, 2, n_steps=15)
    batch = casml.approximate_many(model, policy, 4, np.random.default_rng(0))
    assert batch.actions is not None and batch.actions.shape == (4, 15, 2)
    running = [(batch.failed_at < 0) | (batch.failed_at >= t) for t in range(15)]
    assert len(calls) == sum(int(r.sum()) for r in running)  # once per trajectory and step
    for i in np.flatnonzero(batch.complete):
        np.testing.assert_array_equal(
            batch.actions[i], np.clip(-10 * batch.states[i, :-1, :2], -1, 1)
        )
    single = casml.approximate(model, policy, np.random.default_rng(0))
    assert single.n_steps == 15
    np.testing.assert_array_equal(single.actions, np.clip(-10 * single.states[:-1, :2], -1, 1))
    # an action sequence gives what its array gives
    sequence = ActionSequence(single.actions)
    a = casml.approximate(model, sequence, np.random.default_rng(1), initial_state=single.states[0])
    b = casml.approximate(
        model, single.actions, np.random.default_rng(1), initial_state=single.states[0]
    )
    assert np.array_equal(a.states, b.states)


def test_backend_source_from_a_class_and_a_partial() -> None:
    for factory in (Drift7, functools.partial(Drift7, noise=0.0)):
        source = casml.BackendSource(factory, np.zeros((5, 2)))
        assert source.metadata.state_names[0] == "q0"
        episodes = source.sample(2, seed=0)
        assert [e.n_steps for e in episodes] == [5, 5]
        source.close()
    with pytest.raises(ValueError, match="a Backend or a callable"):
        casml.BackendSource(42, np.zeros((5, 2)))  # type: ignore[arg-type]
    open_ended = FunctionPolicy(lambda s, t, rng: np.zeros(2), 2)
    with pytest.raises(ValueError, match=r"has no n_steps .*pass n_steps"):
        casml.BackendSource(Drift7, open_ended)
    with casml.BackendSource(Drift7, open_ended, n_steps=4) as source:
        assert [e.n_steps for e in source.sample(2, seed=0)] == [4, 4]
    # check_source with a factory: each check builds and closes its own source
    for check in check_source(lambda: casml.BackendSource(Drift7, open_ended, n_steps=3)):
        check()


def test_the_pendulum_of_docs_backends_md_passes_check_backend() -> None:
    docs = Path(__file__).resolve().parents[1] / "docs" / "backends.md"
    blocks = re.findall(r"```python\n(.*?)```", docs.read_text(encoding="utf-8"), re.S)
    (code,) = [b for b in blocks if "class Pendulum(BaseBackend)" in b]
    namespace: dict[str, Any] = {}
    exec(compile(code, str(docs), "exec"), namespace)  # our own docs
    with namespace["Pendulum"]() as documented, Pendulum() as tested:
        check_backend(documented, close=False)
        assert documented.metadata == tested.metadata
        a = rollout(documented, np.full((20, 1), 1.5), seed=3)
        b = rollout(tested, np.full((20, 1), 1.5), seed=3)
        np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-12)
