"""Learning with the logarithmic index (issue 22): the same cases as the scan, on every path.

A small ``brute_force_threshold`` puts the case base's index in its
logarithmic regime (KD-tree blocks and a small buffer, the ball built from
the blocks) from a few cases on; the default keeps the benchmark's few
thousand cases in the scan.  Every answer is exact on both, so the learner
must retain the same cases, in the same order, to the bit.
"""

from __future__ import annotations

import numpy as np
import pytest

import casml
from casml.datasets import synthetic_benchmark

SEED = 0
PAPER_SCRIPT = {
    "preset": "paper",
    "retrieval": {"name": "radius", "radius": 0.025},
    "reuse": {"name": "cosine", "rho": 0.97},
    "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
}
KNN = {
    "preset": "paper",
    "retrieval": {"name": "knn", "k": 5},
    "retention": {"name": "casml", "tau": 0.005, "sigma": 0.001},
}


def assert_same_cases(a: casml.CASML, b: casml.CASML) -> None:
    for column in ("states", "actions", "deltas"):
        np.testing.assert_array_equal(getattr(a.case_base, column), getattr(b.case_base, column))


def fitted(settings, episodes, threshold):
    model = casml.CASML(**settings, brute_force_threshold=threshold, random_state=SEED)
    return model.fit(episodes)


@pytest.mark.parametrize(
    ("settings", "n_cases"),
    [(PAPER_SCRIPT, 607), (KNN, 1951)],
    ids=["paper-script-radius", "knn-5"],
)
def test_the_papers_retention_keeps_the_same_cases_on_the_synthetic_benchmark(settings, n_cases):
    """607 and 1,951 of 4,950 experiences, as docs/performance.md has counted them before."""
    train, held_out = synthetic_benchmark()
    scanned = fitted(settings, train, 16384)
    blocks = fitted(settings, train, 16)
    assert not scanned.case_base.index.uses_tree and blocks.case_base.index.uses_tree
    assert len(scanned.case_base) == len(blocks.case_base) == n_cases
    assert_same_cases(scanned, blocks)
    S, A = held_out.states[:-1], held_out.actions
    one, other = scanned.successors_batch(S, A), blocks.successors_batch(S, A)
    for name in ("offsets", "cases", "states", "probs"):
        np.testing.assert_array_equal(getattr(one, name), getattr(other, name))


def random_walks(n_episodes, state_dim, rng):
    """Episodes of 40 steps of a smooth walk with 3-D actions (an 11-D state: a Hopper's size)."""
    lift = np.eye(3) if state_dim == 3 else rng.normal(size=(state_dim, 3))
    episodes = []
    for _ in range(n_episodes):
        actions = 0.004 * np.cumsum(rng.normal(size=(40, 3)), axis=0) / 4.0
        changes = actions @ lift.T + rng.normal(scale=0.0005, size=(40, state_dim))
        start = rng.uniform(0.0, 0.1, size=state_dim)
        episodes.append(casml.Trajectory(np.vstack([start, start + changes.cumsum(0)]), actions))
    return episodes


@pytest.mark.parametrize("state_dim", [3, 11])
@pytest.mark.parametrize("retrieval", [{"name": "knn", "k": 3}, {"name": "radius", "radius": 0.03}])
def test_observe_one_at_a_time_and_fit_keep_the_scans_cases(state_dim, retrieval):
    rng = np.random.default_rng(SEED)
    episodes = random_walks(30, state_dim, rng)
    settings = {
        "preset": "paper",
        "retrieval": retrieval,
        "retention": {"name": "casml", "tau": 0.01, "sigma": 0.004},
    }
    scanned = fitted(settings, episodes, 16384)
    blocks = fitted(settings, episodes, 16)
    assert blocks.case_base.index.uses_tree
    assert 100 < len(scanned.case_base) < 1180  # some experiences are not retained
    assert_same_cases(scanned, blocks)
    streamed = casml.CASML(**settings, brute_force_threshold=16, random_state=SEED)
    for episode in episodes:
        for t in range(len(episode.actions)):
            streamed.observe(episode.states[t], episode.actions[t], episode.states[t + 1])
    assert_same_cases(scanned, streamed)


@pytest.mark.parametrize(
    "retrieval", [{"name": "knn", "k": 5}, {"name": "radius", "radius": 0.005}]
)
@pytest.mark.parametrize("revision", [{"name": "merge", "radius": 0.002}, {"name": "replace"}])
def test_revisions_keep_the_scans_cases(retrieval, revision):
    """Revisions edit the case base after every episode (merged, replaced and deleted cases):
    the index rebuilt in blocks must answer as the scan does, edit after edit."""
    train, _ = synthetic_benchmark(n_train=12)
    settings = {
        "preset": "paper",
        "retrieval": retrieval,
        "retention": {"name": "casml", "tau": 0.002, "sigma": 0.001},
        "revision": revision,
    }
    scanned = fitted(settings, train, 16384)
    blocks = fitted(settings, train, 16)
    assert blocks.n_revisions_ == scanned.n_revisions_ == 12
    assert blocks.case_base.index.uses_tree
    unrevised = fitted({**settings, "revision": None}, train, 16384)
    assert len(scanned.case_base) < len(unrevised.case_base)  # the revisions did edit
    assert_same_cases(scanned, blocks)
