"""Checks of revision strategies and of a model's batch form, on the learner itself."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.learner.strategies import (
    Strategy,
)
from casml.testing.strategy_behaviour import (
    _MODEL_TREE_THRESHOLD,
    _RTOL,
    _accepted_dims,
    _call,
    _mismatch,
    _random_trajectories,
    _readonly,
)

if TYPE_CHECKING:
    from casml.learner.trajectory import Trajectory

_MODEL_BATCH = (
    "CASML.paper(<kind>=strategy).successors_batch(states, actions)[q] must equal "
    "successors(states[q], actions[q]) (cases, states, log-likelihoods, probabilities)"
)


def _model_queries(rng: np.random.Generator, episodes: list[Trajectory]) -> tuple[NDArray, NDArray]:
    """Every observed (state, action), then copies moved by up to 2 mm, some actions reversed."""
    states = np.concatenate([e.states[:-1] for e in episodes])
    actions = np.concatenate([e.actions for e in episodes])
    moved = states + rng.normal(0.0, 1.0, states.shape) * rng.choice([2e-4, 1e-3, 2e-3])
    turned = actions * rng.choice([1.0, 1.0, -1.0], size=(len(actions), 1))
    return _readonly(np.vstack([states, moved])), _readonly(np.vstack([actions, turned]))


def _check_model_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    from casml.learner.model import CASML

    rule = f"{cls.__name__}: {_MODEL_BATCH}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        train = _random_trajectories(rng, state_dim, action_dim)
        states, actions = _model_queries(rng, train)
        for threshold in (16384, _MODEL_TREE_THRESHOLD):
            kwargs: dict[str, Any] = {cls.kind: cls(), "brute_force_threshold": threshold}
            kwargs["preset"] = "paper"  # the other strategies: the paper's
            fit = f"CASML(**{kwargs}).fit(episodes)"
            model = _call(rule, fit, f"[random_state={random_state}]", CASML(**kwargs).fit, train)
            served = "KD-tree" if model.case_base.index.uses_tree else "scanned"
            where = (
                f"[state_dim={state_dim}, action_dim={action_dim}, {len(model.case_base)} "
                f"cases, {served}, {len(states)} queries, random_state={random_state}]"
            )
            call = f"successors_batch(states of shape {states.shape}, actions)"
            batch = _call(rule, call, where, model.successors_batch, states, actions)
            assert len(batch) == len(states), f"{rule}; {call} holds {len(batch)} queries {where}"
            singles = []
            for q in range(len(states)):
                call = f"successors(states[{q}], actions[{q}])"
                single = _call(rule, call, where, model.successors, states[q], actions[q])
                got = batch[q]
                if not np.array_equal(got.cases, single.cases):
                    raise AssertionError(
                        f"{rule}; query {q}: successors_batch gives cases {got.cases.tolist()}, "
                        f"successors {single.cases.tolist()} {where}"
                    )
                singles.append(single)
            # the cases agree query by query, so the flat arrays line up row by row
            for field in ("states", "log_likelihoods", "probs"):
                got = getattr(batch, field)
                want = np.concatenate([getattr(x, field) for x in singles]).reshape(got.shape)
                i = _mismatch(got, want)
                if i is not None:
                    q = int(np.searchsorted(batch.offsets, i[0], side="right")) - 1
                    row = i[0] - int(batch.offsets[q])
                    raise AssertionError(
                        f"{rule}; query {q}, candidate {row}: successors_batch's {field} "
                        f"{got[i].item()!r}, successors' {want[i].item()!r} (tolerance "
                        f"{_RTOL:g} relative and absolute) {where}"
                    )


def _revised(cls: type[Strategy], random_state: int, state_dim: int, action_dim: int) -> Any:
    """A model revising with ``cls()`` fitted on random episodes, and those episodes."""
    from casml.learner.model import CASML

    rng = np.random.default_rng([random_state, state_dim, action_dim, 11])
    train = _random_trajectories(rng, state_dim, action_dim, n_episodes=6)
    model = CASML.paper(revision=cls(), random_state=random_state, brute_force_threshold=8)
    return model.fit(train), train


def _case_base_arrays(model: Any) -> tuple[NDArray, ...]:
    cb = model.case_base
    return (cb.states, cb.actions, cb.deltas, cb.action_norms, cb.action_units)


def _check_revised_case_base_valid(cls: type[Strategy], random_state: int) -> None:
    for state_dim, action_dim in _accepted_dims(cls):
        model, _ = _revised(cls, random_state, state_dim, action_dim)
        where = f"[state_dim={state_dim}, action_dim={action_dim}, random_state={random_state}]"
        rule = f"{cls.__name__}: a revised case base must stay valid"
        cb = model.case_base
        n = len(cb)
        assert 1 <= n <= model.n_observations_, (
            f"{rule}; {n} cases from {model.n_observations_} experiences {where}"
        )
        for name, value in zip(
            ("states", "actions", "deltas", "action_norms", "action_units"),
            _case_base_arrays(model),
            strict=True,
        ):
            assert len(value) == n and np.isfinite(value).all(), (
                f"{rule}; case_base.{name} has {len(value)} rows or a non-finite value {where}"
            )
        norms = np.sqrt(np.einsum("ij,ij->i", cb.actions, cb.actions))
        assert np.allclose(cb.action_norms, norms, rtol=1e-12, atol=0), (
            f"{rule}; case_base.action_norms are not the norms of the actions {where}"
        )
        units = np.divide(
            cb.actions, norms[:, None], out=np.zeros_like(cb.actions), where=norms[:, None] > 0
        )
        assert np.allclose(cb.action_units, units, rtol=1e-12, atol=1e-15), (
            f"{rule}; case_base.action_units are not the unit actions {where}"
        )
        assert len(cb.index) == n, f"{rule}; the index holds {len(cb.index)} of {n} cases {where}"
        qi, ci = cb.index.within_batch(np.array(cb.states), 0.0)
        found = np.zeros(n, dtype=bool)
        found[ci[ci == qi]] = True
        assert found.all(), (
            f"{rule}; the neighbour index does not find case {int(np.argmin(found))} at its "
            f"own state {where}"
        )
        before = [a.copy() for a in _case_base_arrays(model)]
        model.revise()
        for a, b in zip(before, _case_base_arrays(model), strict=True):
            assert np.array_equal(a, b), f"{rule}; revise() with nothing pending changed it {where}"


def _check_revision_deterministic(cls: type[Strategy], random_state: int) -> None:
    for state_dim, action_dim in _accepted_dims(cls):
        one, _ = _revised(cls, random_state, state_dim, action_dim)
        two, _ = _revised(cls, random_state, state_dim, action_dim)
        for a, b in zip(_case_base_arrays(one), _case_base_arrays(two), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (
                f"{cls.__name__}: two fits with random_state={random_state} give different "
                f"case bases [state_dim={state_dim}, action_dim={action_dim}]"
            )


def _check_revision_fit_matches_observe(cls: type[Strategy], random_state: int) -> None:
    from casml.learner.model import CASML

    for state_dim, action_dim in _accepted_dims(cls):
        fitted, train = _revised(cls, random_state, state_dim, action_dim)
        streamed = CASML.paper(revision=cls(), random_state=random_state, brute_force_threshold=8)
        for episode in train:
            for t in range(len(episode.actions)):
                streamed.observe(
                    episode.states[t],
                    episode.actions[t],
                    episode.states[t + 1],
                    new_episode=t == 0,
                )
        streamed.revise()
        for a, b in zip(_case_base_arrays(fitted), _case_base_arrays(streamed), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (
                f"{cls.__name__}: fit(episodes) and observe(...) of the same episodes then "
                f"revise() give different case bases ({len(fitted.case_base)} and "
                f"{len(streamed.case_base)} cases) [state_dim={state_dim}, "
                f"action_dim={action_dim}, random_state={random_state}]"
            )


def _check_revision_state_round_trip(cls: type[Strategy], random_state: int) -> None:
    import tempfile
    from pathlib import Path

    from casml.learner.model_file import load_model

    for state_dim, action_dim in _accepted_dims(cls):
        model, train = _revised(cls, random_state, state_dim, action_dim)
        with tempfile.TemporaryDirectory() as folder:
            loaded = load_model(model.save(Path(folder) / "model.npz"))
        extra = train[0]
        for m in (model, loaded):
            for t in range(len(extra.actions)):
                m.observe(
                    extra.states[t], extra.actions[t], extra.states[t + 1], new_episode=t == 0
                )
            m.revise()
        for a, b in zip(_case_base_arrays(model), _case_base_arrays(loaded), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (
                f"{cls.__name__}: a saved and loaded model learns an episode differently from "
                f"the original (its get_state/set_state lose something) [state_dim={state_dim}, "
                f"action_dim={action_dim}, random_state={random_state}]"
            )
