"""``casml`` is a plain module, so code that uses it crosses process boundaries.

Issue 19: casml's package once replaced its module's class, and everything
that pickles functions by value (cloudpickle: Gymnasium's ``AsyncVectorEnv``,
joblib's loky) failed with "cannot pickle '_Package' object".  These run the
real machinery: a spawned Gymnasium worker and a loky worker.
"""

from __future__ import annotations

import pickle
import types

import numpy as np
import pytest

import casml
from casml.testing import toy_trajectories


def n_cases(trajectory_count: int) -> int:
    """A module-level function that uses ``casml.`` (pickled by reference)."""
    trajectories = toy_trajectories(n_episodes=trajectory_count, n_steps=5)
    return len(casml.CASML.paper().fit(trajectories).case_base)


def test_casml_is_a_plain_module():
    assert type(casml) is types.ModuleType


def test_a_function_using_casml_pickles_by_reference_and_by_value():
    cloudpickle = pytest.importorskip("cloudpickle")  # joblib and Gymnasium's pickler
    assert pickle.loads(pickle.dumps(n_cases))(2) == n_cases(2)

    def local(count: int) -> int:  # pickled by value, its globals (casml) by reference
        return n_cases(count) + len(casml.__name__)

    assert cloudpickle.loads(cloudpickle.dumps(local))(2) == n_cases(2) + len("casml")


def test_joblib_loky_sends_a_function_that_uses_casml():
    from joblib import Parallel, delayed

    def local(count: int) -> int:  # not importable in the worker: sent by value
        return len(casml.CASML.paper().fit(toy_trajectories(n_episodes=count, n_steps=5)).case_base)

    got = Parallel(n_jobs=2, backend="loky")(delayed(local)(c) for c in (2, 3))
    assert got == [n_cases(2), n_cases(3)]


def _make_env(model):
    """The factory a spawned worker calls (holds a fitted model)."""
    from casml.envs import ModelEnv

    return lambda: ModelEnv(model, max_episode_steps=5)


def test_async_vector_env_spawns_workers_over_a_model_env():
    gymnasium = pytest.importorskip("gymnasium")
    model = casml.CASML.paper().fit(toy_trajectories(n_steps=6))
    envs = gymnasium.vector.AsyncVectorEnv([_make_env(model)] * 2, context="spawn")
    try:
        obs, _ = envs.reset(seed=0)
        assert obs.shape[0] == 2
        obs, rewards, _, _, infos = envs.step(envs.action_space.sample())
        assert obs.shape[0] == 2 and np.all(np.isfinite(rewards))
        assert "n_candidates" in infos
    finally:
        envs.close()
