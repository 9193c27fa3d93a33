"""Case revision (issue 11, part 3): CaseBase edits, the three built-in strategies, the learner."""

from __future__ import annotations

import numpy as np
import pytest

import casml
from casml.datasets import synthetic_benchmark
from casml.learner.case_base import CaseBase
from casml.learner.strategies import (
    CaseEdit,
    Experiences,
    RevisionContext,
    RevisionSequence,
    Strategy,
)
from casml.plugins.strategies import BUILTIN_REVISIONS
from casml.plugins.strategies.revision import (
    CompetenceRevision,
    MergeRevision,
    ReplaceRevision,
)
from casml.testing import parametrize_with_checks

SEED = 0


@parametrize_with_checks(list(BUILTIN_REVISIONS), random_state=SEED)
def test_conformance(check):
    check()


def _case_base(states, actions, deltas, threshold=16384):
    cb = CaseBase(len(states[0]), len(actions[0]), capacity=2, brute_force_threshold=threshold)
    for s, a, d in zip(states, actions, deltas, strict=True):
        cb.append(np.asarray(s, float), np.asarray(a, float), np.asarray(d, float))
    return cb


def _context(cb, radius, rho=0.97, n_observations=0, seed=0):
    """Radius retrieval and cosine reuse written out by brute force (an independent reference)."""

    def reused(states, actions):
        d = np.linalg.norm(states[:, None, :] - cb.states[None], axis=2)
        units = actions / np.linalg.norm(actions, axis=1, keepdims=True)
        similar = units @ cb.action_units.T >= rho
        return np.nonzero((d <= radius) & similar)

    return RevisionContext(
        reused=reused,
        predict=lambda cases, actions, states=None: cb.take("deltas", cases),
        rng=np.random.default_rng(seed),
        n_observations=n_observations,
    )


def _batch(states, actions, deltas, retained=None, pairs=()):
    n = len(states)
    pe = np.array([p[0] for p in pairs], dtype=np.intp)
    pc = np.array([p[1] for p in pairs], dtype=np.intp)
    err = np.array([p[2] for p in pairs], dtype=float)
    return Experiences(
        states=np.asarray(states, float).reshape(n, -1) if n else np.zeros((0, 1)),
        actions=np.asarray(actions, float).reshape(n, -1) if n else np.zeros((0, 1)),
        deltas=np.asarray(deltas, float).reshape(n, -1) if n else np.zeros((0, 1)),
        retained=np.full(n, -1, np.intp) if retained is None else np.asarray(retained, np.intp),
        pair_experience=pe,
        pair_case=pc,
        pair_error=err,
    )


# -- CaseBase.edit -------------------------------------------------------------------------------
@pytest.mark.parametrize("threshold", [16384, 2])  # scanned, and served by a KD-tree
def test_edit_replaces_then_deletes_and_rebuilds_the_index_once(threshold):
    states = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
    cb = _case_base(states, [[1.0]] * 4, [[0.1, 0.0]] * 4, threshold)
    cb.edit(
        keep=np.array([True, False, True, True]),
        rows=np.array([2]),
        states=np.array([[5.0, 5.0]]),
        actions=np.array([[-2.0]]),
        deltas=np.array([[0.0, 0.3]]),
    )
    assert len(cb) == 3 and len(cb.index) == 3
    np.testing.assert_array_equal(cb.states, [[0.0, 0.0], [5.0, 5.0], [3.0, 0.0]])
    np.testing.assert_array_equal(cb.actions, [[1.0], [-2.0], [1.0]])
    np.testing.assert_array_equal(cb.deltas, [[0.1, 0.0], [0.0, 0.3], [0.1, 0.0]])
    np.testing.assert_array_equal(cb.action_norms, [1.0, 2.0, 1.0])
    np.testing.assert_array_equal(cb.action_units, [[1.0], [-1.0], [1.0]])
    assert cb.index.within(np.array([5.0, 5.0]), 0.0).tolist() == [1]
    assert cb.index.within(np.array([1.0, 0.0]), 0.5).tolist() == []  # the deleted case
    assert cb.index.within(np.array([3.0, 0.0]), 0.0).tolist() == [2]
    row = cb.append(np.array([1.0, 0.0]), np.array([1.0]), np.array([0.0, 0.0]))  # grows on
    assert row == 3 and cb.index.within(np.array([1.0, 0.0]), 0.0).tolist() == [3]


def test_delete_and_replace_are_edits():
    cb = _case_base([[0.0], [1.0], [2.0]], [[1.0]] * 3, [[0.0]] * 3)
    cb.delete(np.array([True, False, False]))
    np.testing.assert_array_equal(cb.states, [[1.0], [2.0]])
    cb.replace(np.array([1]), np.array([[7.0]]), np.array([[0.0]]), np.array([[1.0]]))
    np.testing.assert_array_equal(cb.states, [[1.0], [7.0]])
    assert cb.action_norms.tolist() == [1.0, 0.0] and cb.action_units.tolist() == [[1.0], [0.0]]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"keep": np.array([True, False])}, "keep must be a boolean mask of shape (3,)"),
        ({"keep": np.array([1, 0, 1])}, "keep must be a boolean mask"),
        (
            {"rows": np.array([3]), "states": [[0.0]], "actions": [[0.0]], "deltas": [[0.0]]},
            "rows must lie in [0, 3)",
        ),
        (
            {
                "rows": np.array([1, 1]),
                "states": [[0.0]] * 2,
                "actions": [[0.0]] * 2,
                "deltas": [[0.0]] * 2,
            },
            "rows must be distinct",
        ),
        ({"rows": np.array([1])}, "states is required with rows"),
        (
            {"rows": np.array([1]), "states": [[0.0, 1.0]], "actions": [[0.0]], "deltas": [[0.0]]},
            "states must have shape (1, 1)",
        ),
        (
            {"rows": np.array([1]), "states": [[np.nan]], "actions": [[0.0]], "deltas": [[0.0]]},
            "states must be finite",
        ),
    ],
)
def test_edit_checks_before_it_changes_anything(kwargs, message):
    cb = _case_base([[0.0], [1.0], [2.0]], [[1.0]] * 3, [[0.0]] * 3)
    with pytest.raises(
        ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
    ):
        cb.edit(**kwargs)
    np.testing.assert_array_equal(cb.states, [[0.0], [1.0], [2.0]])


# -- competence ----------------------------------------------------------------------------------
def test_relative_coverage_by_hand():
    # problems 0..3; case 0 solves {0}, case 1 solves {0, 1}, case 2 solves {2, 3}
    problem = np.array([0, 0, 1, 2, 3])
    case = np.array([0, 1, 1, 2, 2])
    alive = np.ones(3, dtype=bool)
    rc = CompetenceRevision.relative_coverage(problem, case, alive, 4)
    np.testing.assert_allclose(rc, [0.5, 1.5, 2.0])
    alive[1] = False  # without case 1, problem 0 is case 0's alone
    rc = CompetenceRevision.relative_coverage(problem, case, alive, 4)
    np.testing.assert_allclose(rc, [1.0, 0.0, 2.0])


def _competence_setting():
    # 1-D states; every action +1, every change 0.1; retrieval radius 0.5
    cb = _case_base([[0.0], [0.5], [3.0]], [[1.0]] * 3, [[0.1]] * 3)
    problems = _batch(
        states=[[0.2], [0.7], [3.1], [3.2], [0.1]],
        actions=[[1.0]] * 5,
        deltas=[[0.1], [0.1], [0.1], [0.1], [0.9]],  # the last: no case predicts it
    )
    return cb, problems


def test_competence_deletes_the_case_whose_problems_others_solve():
    # problem 0.2 is solved by cases 0 and 1, 0.7 by case 1 only, 3.1 and 3.2 by case 2:
    # RC = (0.5, 1.5, 2.0), so a budget of two cases deletes case 0
    cb, problems = _competence_setting()
    revision = CompetenceRevision(max_cases=2, fraction=None, low_water=1.0)
    edit = revision.revise(cb, problems, _context(cb, 0.5, n_observations=5))
    assert edit is not None and edit.keep.tolist() == [False, True, True]
    problem, case = revision.solves(_context(cb, 0.5))
    assert sorted(zip(problem.tolist(), case.tolist(), strict=True)) == [
        (0, 0),
        (0, 1),
        (1, 1),
        (2, 2),
        (3, 2),
    ]


def test_competence_budget_fraction_and_low_water():
    cb, problems = _competence_setting()
    # fraction 0.4 of 5 experiences: a budget of 2; low water 0.5: down to one case, the
    # one covering most (case 2, RC 2), in two rounds (RC recomputed in between)
    revision = CompetenceRevision(fraction=0.4, low_water=0.5)
    assert revision.budget(5) == 2 and revision.budget(100) == 40
    edit = revision.revise(cb, problems, _context(cb, 0.5, n_observations=5))
    assert edit.keep.tolist() == [False, False, True]
    both = CompetenceRevision(max_cases=30, fraction=0.4)
    assert both.budget(100) == 30 and both.budget(10) == 4


def test_competence_within_budget_changes_nothing_but_keeps_the_problems():
    cb, problems = _competence_setting()
    revision = CompetenceRevision(max_cases=3, fraction=None)
    assert revision.revise(cb, problems, _context(cb, 0.5, n_observations=5)) is None
    assert revision.n_seen_ == 5 and len(revision.problem_states_) == 5


def test_competence_ties_delete_the_older_case():
    cb = _case_base([[0.0], [0.1]], [[1.0]] * 2, [[0.1]] * 2)
    problems = _batch([[0.05]], [[1.0]], [[0.1]])  # solved by both: RC 0.5 each
    edit = CompetenceRevision(max_cases=1, fraction=None, low_water=1.0).revise(
        cb, problems, _context(cb, 0.5, n_observations=1)
    )
    assert edit.keep.tolist() == [False, True]


def test_competence_reservoir_is_a_seeded_uniform_sample():
    revision = CompetenceRevision(max_problems=10)
    rng = np.random.default_rng(3)
    for start in range(0, 1000, 50):  # 20 batches of 50 experiences numbered 0..999
        x = np.arange(start, start + 50, dtype=float)[:, None]
        revision._add_problems(_batch(x, np.ones_like(x), x), rng)
    kept = revision.problem_states_[:, 0]
    assert revision.n_seen_ == 1000 and len(kept) == 10 and len(set(kept)) == 10
    np.testing.assert_array_equal(revision.problem_deltas_[:, 0], kept)  # rows stay together
    again = CompetenceRevision(max_problems=10)
    rng = np.random.default_rng(3)
    for start in range(0, 1000, 50):
        x = np.arange(start, start + 50, dtype=float)[:, None]
        again._add_problems(_batch(x, np.ones_like(x), x), rng)
    np.testing.assert_array_equal(again.problem_states_, revision.problem_states_)
    # uniform: over 300 seeds each of the 1000 experiences is kept with probability 1/100
    counts = np.zeros(10)
    for seed in range(300):
        r = CompetenceRevision(max_problems=10)
        g = np.random.default_rng(seed)
        for start in range(0, 1000, 50):
            x = np.arange(start, start + 50, dtype=float)[:, None]
            r._add_problems(_batch(x, np.ones_like(x), x), g)
        counts += np.bincount((r.problem_states_[:, 0] // 100).astype(int), minlength=10)
    # each decile holds 300 of the 3000 kept on average (binomial sd about 16)
    assert counts.min() > 230 and counts.max() < 370


# -- merge ---------------------------------------------------------------------------------------
def test_merge_joins_mutual_nearest_near_duplicates_into_their_weighted_mean():
    a = [1.0, 0.0, 0.0]
    cb = _case_base(
        [[0.0, 0, 0], [0.0004, 0, 0], [0.003, 0, 0], [0.0035, 0, 0], [0.0039, 0, 0]],
        [a, a, a, [0.0, 1.0, 0.0], a],  # case 3's action is orthogonal: never merged
        [[0.001, 0, 0], [0.0012, 0, 0], [0.001, 0, 0], [0.001, 0, 0], [0.001, 0, 0]],
    )
    merge = MergeRevision(radius=0.001, tolerance=0.002)
    edit = merge.revise(cb, None, None)  # merging reads the cases only
    # 0-1 are mutual nearest (0.4 mm); 2-4 too (0.9 mm; 3 is not similar)
    assert edit.keep.tolist() == [True, False, True, True, False]
    assert edit.rows.tolist() == [0, 2]
    np.testing.assert_allclose(edit.states, [[0.0002, 0, 0], [0.00345, 0, 0]])
    np.testing.assert_allclose(edit.deltas, [[0.0011, 0, 0], [0.001, 0, 0]])
    cb.edit(edit.keep, edit.rows, edit.states, edit.actions, edit.deltas)
    assert merge.stats_[:, 0].tolist() == [2.0, 2.0, 1.0]
    # a later case near the merged one: the mean weighs the merged case twice
    cb.append(np.array([0.0005, 0, 0]), np.array(a), np.array([0.0014, 0, 0]))
    edit = merge.revise(cb, None, None)
    np.testing.assert_allclose(edit.states, [[(2 * 0.0002 + 0.0005) / 3, 0, 0]])
    np.testing.assert_allclose(edit.deltas, [[(2 * 0.0011 + 0.0014) / 3, 0, 0]])
    assert merge.stats_[:, 0].tolist() == [3.0, 2.0, 1.0]


def test_merge_needs_similar_changes_and_does_not_chain():
    a = [1.0]
    # three cases 0.8 mm apart: 1's nearest are 0 and 2 at one distance, the lower wins
    cb = _case_base([[0.0], [0.0008], [0.0016]], [a] * 3, [[0.001]] * 3)
    edit = MergeRevision(radius=0.001, tolerance=0.0).revise(cb, None, None)
    assert edit.keep.tolist() == [True, False, True]
    cb = _case_base([[0.0], [0.0004]], [a] * 2, [[0.001], [0.0035]])  # changes 2.5 mm apart
    assert MergeRevision(radius=0.001, tolerance=0.002).revise(cb, None, None) is None


# -- replace -------------------------------------------------------------------------------------
def test_replace_swaps_a_case_for_the_experience_that_predicts_its_uses_better():
    # one case whose change (3 mm) is untypical: it was reused for three experiences with
    # changes 1.0, 1.2 and 0.8 mm, so its errors were 2.0, 1.8 and 2.2 mm (mean 2.0)
    cb = _case_base([[0.0]], [[1.0]], [[0.003]])
    replace = ReplaceRevision(memory=4, min_uses=3)
    first = _batch(
        [[0.0001], [0.0002], [0.0003]],
        [[1.0]] * 3,
        [[0.001], [0.0012], [0.0008]],
        pairs=[(0, 0, 0.002), (1, 0, 0.0018), (2, 0, 0.0022)],
    )
    assert replace.revise(cb, first, None) is None  # nothing remembered before this batch
    assert replace.seen_.tolist() == [3]
    np.testing.assert_allclose(replace.memory_errors_[0, :3], [0.002, 0.0018, 0.0022])
    # a new experience with change 1.1 mm: its errors on the remembered ones are 0.1, 0.1,
    # 0.3 mm (mean 0.167) against the case's 2.0: it replaces the case
    second = _batch([[0.0004]], [[1.0]], [[0.0011]], pairs=[(0, 0, 0.0019)])
    edit = replace.revise(cb, second, None)
    assert edit.rows.tolist() == [0] and edit.keep.tolist() == [True]
    np.testing.assert_array_equal(edit.states, [[0.0004]])
    np.testing.assert_array_equal(edit.deltas, [[0.0011]])
    # the memory now holds 4 uses, its errors measured against the new change
    assert replace.seen_.tolist() == [4]
    np.testing.assert_allclose(replace.memory_errors_[0], [0.0001, 0.0001, 0.0003, 0.0], atol=1e-15)


def test_replace_needs_min_uses_and_a_better_experience_and_drops_duplicates():
    cb = _case_base([[0.0], [5.0]], [[1.0]] * 2, [[0.001], [0.001]])
    replace = ReplaceRevision(memory=2, min_uses=2)
    batch = _batch(
        [[0.1], [0.2]], [[1.0]] * 2, [[0.001], [0.0011]], pairs=[(0, 0, 0.0), (1, 0, 0.0001)]
    )
    assert replace.revise(cb, batch, None) is None
    # an experience that predicts worse than the case (0.5 mm off against 0.05 mean): kept
    worse = _batch([[0.3]], [[1.0]], [[0.0015]], pairs=[(0, 0, 0.0005)])
    assert replace.revise(cb, worse, None) is None
    # a case base with a third case retained from the replacing experience: a duplicate
    cb.append(np.array([0.4]), np.array([1.0]), np.array([0.00105]))
    r2 = ReplaceRevision(memory=2, min_uses=2)
    r2._grow(2, 1)
    r2.seen_[:] = 2
    r2.memory_deltas_[0, :, 0] = [0.0010, 0.0011]
    r2.memory_errors_[0] = [0.0005, 0.0006]  # the case predicted them badly
    dup = _batch([[0.4]], [[1.0]], [[0.00105]], retained=[2], pairs=[(0, 0, 0.00055)])
    edit = r2.revise(cb, dup, None)
    assert edit.rows.tolist() == [0] and edit.keep.tolist() == [True, True, False]
    assert len(r2.seen_) == 2


# -- parameters ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("spec", "path", "words"),
    [
        ({"name": "competence", "fraction": 2}, "revision.fraction", "less than or equal to 1"),
        ({"name": "competence", "max_cases": 0}, "revision.max_cases", "greater than or equal"),
        ({"name": "competence", "fraction": None}, "revision", "a budget is required"),
        ({"name": "merge", "radius": -1.0}, "revision.radius", "expected a number >= 0"),
        ({"name": "merge", "rho": True}, "revision.rho", "number"),
        ({"name": "replace", "min_uses": 9}, "revision", "min_uses (9) must be at most memory"),
        ({"name": "replace", "margin": 1.0}, "revision.margin", "less than 1"),
        ({"name": "forget_all"}, "revision.name", "forget_all"),
    ],
)
def test_bad_revision_parameters_name_the_field(spec, path, words):
    train, _ = synthetic_benchmark(n_train=2, n_states=5, seed=0)
    with pytest.raises(casml.ConfigError) as info:
        casml.CASML.paper(revision=spec).fit(train)
    issue = info.value.errors[0]
    assert issue.path == path and words in str(info.value)
    with pytest.raises(casml.ConfigError) as info:
        casml.CASML.from_config({"revision": spec})
    assert info.value.errors[0].path == "model." + path


def test_a_run_config_names_the_revision_field(tmp_path):
    config = tmp_path / "run.yaml"
    config.write_text(
        "experiment: {kind: approximation, n_instances: 1, n_train: 2}\n"
        "backend: {name: mujoco}\npolicies: {policy: {kind: scripted, name: lift}}\n"
        "model: {revision: {name: competence, low_water: 0}}\n"
    )
    with pytest.raises(casml.ConfigError) as info:
        casml.load_config(config)
    assert "model.revision.low_water" in str(info.value)
    config.write_text(config.read_text().replace("low_water: 0", "low_water: 0.5"))
    model = casml.CASML.from_config(casml.load_config(config).model)
    assert model.get_config()["revision"]["low_water"] == 0.5
    config.write_text(
        config.read_text().replace("model: {revision: {name: competence, low_water: 0.5}}\n", "")
    )
    assert "revision" not in casml.CASML.from_config(casml.load_config(config).model).get_config()


# -- the learner ---------------------------------------------------------------------------------
class _Recorder(Strategy):
    """A revision that changes nothing and keeps every batch it is given (for the tests)."""

    kind = "revision"
    name = "recorder"
    stateless = True

    def revise(self, case_base, experiences, context):
        self.__dict__.setdefault("batches", []).append((len(case_base), experiences, context))
        return CaseEdit()


def test_without_revision_the_learner_is_unchanged_bit_for_bit():
    train, test = synthetic_benchmark(n_train=8, n_states=40, seed=2)
    plain = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.002}).fit(train)
    explicit = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.002}, revision=None)
    explicit.fit(train)
    recorded = casml.CASML.paper(
        retrieval={"name": "radius", "radius": 0.002}, revision=_Recorder()
    )
    recorded.fit(train)  # a revision that edits nothing learns the same case base
    for model in (explicit, recorded):
        np.testing.assert_array_equal(model.case_base.states, plain.case_base.states)
        np.testing.assert_array_equal(model.case_base.deltas, plain.case_base.deltas)
    q = test
    for model in (explicit, recorded):
        got = model.successors_batch(q.states[:-1], q.actions)
        want = plain.successors_batch(q.states[:-1], q.actions)
        np.testing.assert_array_equal(got.probs, want.probs)
    assert plain.n_revisions_ == 0 and "revision" not in plain.get_config()
    assert recorded.n_revisions_ == len(train)


def test_each_episode_is_one_batch_with_retentions_pairs():
    train, _ = synthetic_benchmark(n_train=3, n_states=30, seed=4)
    recorder = _Recorder()
    model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.003}, revision=recorder)
    model.fit(train)
    batches = model.revision_.batches
    assert len(batches) == 3
    n_cases, first, context = batches[0]
    assert len(first) == len(train[0].actions) and n_cases == (first.retained >= 0).sum()
    assert first.retained[0] == 0  # the first experience always becomes case 0
    np.testing.assert_array_equal(first.deltas, np.diff(train[0].states, axis=0))
    _, last, context = batches[2]
    assert context.n_observations == sum(len(t.actions) for t in train)
    # each pair's error is ‖Δs_c - Δs‖ of a case retrieved (radius 3 mm) and reused for it
    cb = model.case_base
    e, c = last.pair_experience, last.pair_case
    assert len(e) and np.all(np.diff(e) >= 0)
    np.testing.assert_allclose(
        last.pair_error, np.linalg.norm(cb.deltas[c] - last.deltas[e], axis=1), rtol=1e-12
    )
    assert np.all(np.linalg.norm(cb.states[c] - last.states[e], axis=1) <= 0.003)


def test_competence_in_a_model_keeps_the_budget_and_is_seeded():
    train, _ = synthetic_benchmark(n_train=10, n_states=40, seed=1)
    spec = {"name": "competence", "fraction": 0.1, "low_water": 0.8, "max_problems": 100}
    kwargs = {"preset": "paper", "retention": {"name": "casml", "tau": 1e-5, "sigma": 1e-5}}
    model = casml.CASML(revision=spec, **kwargs).fit(train)
    n_obs = model.n_observations_
    assert n_obs == 390 and len(model.case_base) <= int(np.ceil(0.1 * n_obs))
    assert model.n_revisions_ == 10 and len(model.revision_.problem_states_) == 100
    again = casml.CASML(revision=spec, **kwargs).fit(train)
    np.testing.assert_array_equal(again.case_base.states, model.case_base.states)
    other = casml.CASML(revision=spec, random_state=1, **kwargs).fit(train)
    assert not np.array_equal(
        other.revision_.problem_states_, model.revision_.problem_states_
    )  # another seed draws another reservoir


def test_save_and_load_keep_the_pending_batch(tmp_path):
    train, _ = synthetic_benchmark(n_train=4, n_states=20, seed=3)
    model = casml.CASML.paper(revision="replace").fit(train[:3])
    extra = train[3]
    for t in range(10):  # half an episode: pending until the next episode or revise()
        model.observe(extra.states[t], extra.actions[t], extra.states[t + 1])
    assert len(model._pending) == 10
    loaded = casml.load_model(model.save(tmp_path / "m.npz"))
    assert len(loaded._pending) == 10 and loaded.n_revisions_ == model.n_revisions_ == 3
    assert loaded.get_config() == model.get_config()
    for m in (model, loaded):
        m.revise()
    np.testing.assert_array_equal(loaded.case_base.states, model.case_base.states)
    np.testing.assert_array_equal(loaded.revision_.memory_errors_, model.revision_.memory_errors_)
    plain = casml.CASML.paper().fit(train)
    assert "pending.states" not in np.load(plain.save(tmp_path / "p.npz"))


def test_competence_is_idempotent_after_a_deletion():
    # down to low water once, a revision of the same state (no new experience) deletes nothing
    cb, problems = _competence_setting()
    revision = CompetenceRevision(fraction=0.4, low_water=0.5)
    edit = revision.revise(cb, problems, _context(cb, 0.5, n_observations=5))
    cb.edit(edit.keep)
    empty = _batch(np.zeros((0, 1)).reshape(0, 1), np.zeros((0, 1)), np.zeros((0, 1)))
    assert revision.revise(cb, empty, _context(cb, 0.5, n_observations=5)) is None
    assert len(cb) == 1 and revision.n_seen_ == 5


# -- a sequence of revision strategies -----------------------------------------------------------
SEQUENCE = [{"name": "replace"}, {"name": "competence", "fraction": 0.2}]


def _stream(model, episodes):
    for episode in episodes:
        for t in range(len(episode.actions)):
            model.observe(
                episode.states[t], episode.actions[t], episode.states[t + 1], new_episode=t == 0
            )
    return model.revise()


def test_a_sequence_runs_its_steps_in_order_and_keeps_their_state_aligned(tmp_path):
    train, _ = synthetic_benchmark(n_train=6, n_states=30, seed=0)
    kwargs = {"preset": "paper", "retrieval": {"name": "radius", "radius": 0.003}}
    model = casml.CASML(revision=SEQUENCE, **kwargs).fit(train)
    replace, competence = model.revision_.steps
    assert isinstance(replace, ReplaceRevision) and isinstance(competence, CompetenceRevision)
    n = len(model.case_base)
    assert n <= np.ceil(0.2 * model.n_observations_)
    assert len(replace.seen_) == n  # competence's deletions reached replace's memories
    assert model.get_config()["revision"][1]["fraction"] == 0.2
    again = casml.CASML(revision=SEQUENCE, **kwargs).fit(train)
    np.testing.assert_array_equal(again.case_base.states, model.case_base.states)
    streamed = _stream(casml.CASML(revision=SEQUENCE, **kwargs), train)
    np.testing.assert_array_equal(streamed.case_base.states, model.case_base.states)
    loaded = casml.load_model(model.save(tmp_path / "m.npz"))
    assert loaded.get_config() == model.get_config()
    extra, _ = synthetic_benchmark(n_train=1, n_states=30, seed=9)
    for m in (model, loaded):
        _stream(m, extra)
    np.testing.assert_array_equal(loaded.case_base.states, model.case_base.states)
    np.testing.assert_array_equal(loaded.revision_.steps[0].seen_, model.revision_.steps[0].seen_)


def test_a_sequence_renumbers_the_batch_after_a_deletion():
    # a recorder after a deleting step sees the pairs of the kept cases only, renumbered
    cb = _case_base([[0.0], [0.5], [3.0]], [[1.0]] * 3, [[0.1]] * 3)
    batch = _batch(
        [[0.2], [3.1]],
        [[1.0]] * 2,
        [[0.1]] * 2,
        retained=[-1, 2],
        pairs=[(0, 0, 0.0), (0, 1, 0.0), (1, 2, 0.0)],
    )
    recorder = _Recorder()
    sequence = RevisionSequence([CompetenceRevision(max_cases=2, fraction=None, low_water=1.0),
                                 recorder])  # fmt: skip
    assert sequence.revise(cb, batch, _context(cb, 0.5, n_observations=2)) is None
    assert len(cb) == 2  # case 0 (RC 0.5) deleted
    _, seen, _ = recorder.batches[0]
    assert seen.pair_case.tolist() == [0, 1] and seen.pair_experience.tolist() == [0, 1]
    assert seen.retained.tolist() == [-1, 1]


@pytest.mark.parametrize(
    ("spec", "path"),
    [
        ([{"name": "replace"}, {"name": "competence", "fraction": 2}], "revision[1].fraction"),
        ([], "revision"),
        ([{"name": "nope"}], "revision[0].name"),
    ],
)
def test_bad_sequences_name_the_step(spec, path):
    with pytest.raises(casml.ConfigError) as info:
        casml.CASML.from_config({"revision": spec})
    assert info.value.errors[0].path == "model." + path


def test_a_run_config_takes_a_list_of_revisions(tmp_path):
    config = tmp_path / "run.yaml"
    config.write_text(
        "experiment: {kind: approximation, n_instances: 1, n_train: 2}\n"
        "backend: {name: mujoco}\npolicies: {policy: {kind: scripted, name: lift}}\n"
        "model: {revision: [{name: replace}, {name: competence, fraction: 0.5}]}\n"
    )
    model = casml.CASML.from_config(casml.load_config(config).model)
    assert [step["name"] for step in model.get_config()["revision"]] == ["replace", "competence"]
    config.write_text(config.read_text().replace("fraction: 0.5", "fraction: 5"))
    with pytest.raises(casml.ConfigError) as info:
        casml.load_config(config)
    assert "model.revision" in str(info.value) and "fraction" in str(info.value)
