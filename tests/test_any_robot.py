"""``casml.CASML()`` untouched on robots that are not the Nao arm (issue 17's targets).

Gymnasium's Hopper-v5 (11-D states, 3-D actions) and Reacher-v5 (10-D, 2-D)
under a uniform random policy, recorded with Minari's ``DataCollector``
(nothing downloaded): 50 training and 10 held-out episodes of each (Hopper
1,163 training and 221 held-out transitions, Reacher 2,500 and 500).  The
default model must predict at least 99 % of the held-out transitions, and
the one-step RMSE of its probability-weighted mean must not exceed that of
scikit-learn's ``KNeighborsRegressor(5)`` on standardised ``(s, a) -> Δs``.
Also: the paper's preset on the same data predicts nothing (its radius is
1 mm), and ``reuse: auto`` tells these torques from displacements.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import casml

N_TRAIN, N_TEST = 50, 10

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # minari's and gymnasium's


@pytest.fixture(scope="module", params=["Hopper-v5", "Reacher-v5"])
def recorded(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    record_random_minari: Any,
) -> tuple:
    """60 random-policy episodes of the robot, recorded with minari.DataCollector."""
    pytest.importorskip("mujoco")
    env_id = request.param
    root = tmp_path_factory.mktemp("minari")
    dataset_id = f"casml/{env_id.lower()}/random-v0"
    record_random_minari(root, env_id, dataset_id, N_TRAIN + N_TEST)
    episodes = list(casml.datasets.load(f"minari:{dataset_id}", minari_root=root))
    return env_id, episodes[:N_TRAIN], episodes[N_TRAIN:]


def knn_rmse(train: list[casml.Trajectory], test: tuple[np.ndarray, ...]) -> float:
    """One-step RMSE of KNeighborsRegressor(5) on standardised (s, a) -> Δs."""
    from sklearn.neighbors import KNeighborsRegressor

    s, a, s_next = casml.metrics.heldout_transitions(train)
    x = np.hstack([s, a])
    mean, std = x.mean(axis=0), x.std(axis=0)
    std[std == 0] = 1.0
    knn = KNeighborsRegressor(5).fit((x - mean) / std, s_next - s)
    qs, qa, q_next = test
    predicted = qs + knn.predict((np.hstack([qs, qa]) - mean) / std)
    return float(np.sqrt(((predicted - q_next) ** 2).mean()))


def test_the_default_model_predicts_and_beats_nearest_neighbours(recorded) -> None:
    env_id, train, test = recorded
    s, a, s_next = casml.metrics.heldout_transitions(test)
    model = casml.CASML().fit(train)
    batch = model.successors_batch(s, a)
    assert 1 - batch.failed.mean() >= 0.99, env_id
    mean = np.zeros_like(s)
    np.add.at(mean, np.repeat(np.arange(len(s)), batch.counts), batch.probs[:, None] * batch.states)
    rmse = float(np.sqrt(((mean - s_next) ** 2).mean()))
    assert rmse <= knn_rmse(train, (s, a, s_next)), env_id


def test_the_paper_preset_is_in_metres_and_relative_distances_fix_it(recorded) -> None:
    from scipy.spatial import cKDTree

    env_id, train, test = recorded
    s, a, _ = casml.metrics.heldout_transitions(test)
    paper = casml.CASML.paper().fit(train)
    paper_failed = paper.successors_batch(s, a).failed.mean()
    assert paper_failed > 0.9, env_id
    relative = casml.CASML.paper(
        retrieval={"radius": "1 nn"}, reuse={"rho": 0.0}, retention={"tau": "1 nn", "sigma": "1 sd"}
    ).fit(train)
    states = np.concatenate([t.states for t in train])
    nearest = np.median(cKDTree(states).query(states, k=2)[0][:, 1])
    deltas = np.concatenate([np.diff(t.states, axis=0) for t in train])
    assert relative.distances_ == {
        "retrieval.radius": pytest.approx(nearest, rel=1e-12),
        "retention.tau": pytest.approx(nearest, rel=1e-12),
        "retention.sigma": pytest.approx(np.sqrt(deltas.var(axis=0).sum()), rel=1e-12),
    }
    assert relative.retrieval_.radius == relative.distances_["retrieval.radius"]
    assert relative.successors_batch(s, a).failed.mean() < paper_failed - 0.2, env_id


def test_reuse_auto_takes_local_regression_for_torques(recorded) -> None:
    _, train, _ = recorded
    model = casml.CASML(reuse="auto").fit(train[:5])
    assert model.reuse_.name == "local_regression"
