"""The conformance suite of transition models: :func:`check_model`.

Any :class:`casml.TransitionModel` (CASML, the baselines, a plugin's model):
unfitted errors, ``fit`` returning self and idempotent, successors' shapes
and probabilities, batch equal to single, online learning where declared.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import NotFittedError
from casml.learner.protocols import TransitionModel
from casml.learner.trajectory import Trajectory

if TYPE_CHECKING:
    from casml.testing.base import Check

from casml.testing.data import toy_trajectories
from casml.testing.tags import ModelTags, model_tags

__all__ = ["check_model"]


def _maker(model: Any) -> Callable[[], Any]:
    """A function returning a fresh, unfitted model: the factory, a clone, or a deep copy."""
    if isinstance(model, type) or (callable(model) and not hasattr(model, "fit")):
        return model  # type: ignore[no-any-return]
    if hasattr(model, "get_params"):
        from sklearn.base import clone

        return lambda: clone(model)
    return lambda: copy.deepcopy(model)


def _check_instance(func: Callable[..., None], subject: str, *args: Any) -> Check:
    from casml.testing.base import Check

    def run() -> None:
        func(*args)

    run.__name__ = func.__name__.lstrip("_")
    return Check(func.__name__.lstrip("_"), subject, run)


def check_model(model: Any, trajectories: Sequence[Trajectory] | None = None) -> Iterator[Check]:
    """The conformance checks of a :class:`~casml.TransitionModel`.

    Always: the unfitted model has the protocol's methods and every query
    raises :class:`casml.NotFittedError`; ``fit`` returns ``self``; the
    fitted model is a ``TransitionModel`` whose ``state_dim_`` and
    ``action_dim_`` are the data's; ``successors`` gives candidates of shape
    (n_candidates, state_dim_), finite, with non-negative probabilities
    summing to 1 (and some query of the training data has candidates); a
    state or action of the wrong dimension, or NaN, raises ``ValueError``;
    ``sample_initial`` gives a finite state of shape (state_dim_,), the same
    for one seed, a copy the caller may modify; episodes of different lengths
    fit.  By tag (:class:`ModelTags`): ``fit`` is idempotent
    (``deterministic``); ``successors_batch`` agrees with ``successors``
    query by query (``batch``); ``observe`` returns ``self`` and learns
    (``online``), as ``fit`` would (``observe_matches_fit``);
    ``sample_initial`` draws one of the first states (``initial_from_data``);
    5-D states with 2-D actions fit (``any_dimensions``).

    Parameters
    ----------
    model : TransitionModel, class or callable
        An unfitted model (cloned with ``sklearn.base.clone`` when it has
        ``get_params``, else deep-copied, for each check, so it is never
        mutated), or a callable with no argument returning a fresh one.
    trajectories : sequence of Trajectory or None, default=None
        Training episodes, several; default :func:`toy_trajectories` (3-D
        states and actions, metres).

    Yields
    ------
    Check
        One per rule that applies.
    """
    make = _maker(model)
    sample = make()
    subject = type(sample).__name__
    tags = model_tags(sample)
    data = list(trajectories) if trajectories is not None else toy_trajectories()
    assert data and all(isinstance(t, Trajectory) for t in data), (
        "trajectories must be a non-empty sequence of casml.Trajectory"
    )
    ds, da = data[0].state_dim, data[0].action_dim
    other = toy_trajectories(ds, da, n_episodes=2, n_steps=15, seed=1)
    funcs: list[tuple[Callable[..., None], tuple[Any, ...]]] = [
        (_check_model_methods, (make, tags)),
        (_check_model_unfitted_raises, (make, ds, da)),
        (_check_model_fit_returns_self, (make, data)),
        (_check_model_is_transition_model, (make, data)),
        (_check_model_successors, (make, data)),
        (_check_model_refuses_bad_queries, (make, data)),
        (_check_model_sample_initial, (make, data, tags)),
        (_check_model_variable_lengths, (make, ds, da)),
    ]
    if tags.deterministic:
        funcs.append((_check_model_fit_idempotent, (make, data, other)))
    if tags.batch:
        funcs.append((_check_model_batch_matches_single, (make, data)))
    if tags.online:
        funcs.append((_check_model_observe, (make, data, tags)))
    if tags.any_dimensions:
        funcs.append((_check_model_any_dimensions, (make,)))
    for func, args in funcs:
        yield _check_instance(func, subject, *args)


def _queries(data: Sequence[Trajectory], n: int = 12) -> tuple[NDArray, NDArray]:
    states = np.concatenate([t.states[:-1] for t in data])
    actions = np.concatenate([t.actions for t in data])
    pick = np.linspace(0, len(states) - 1, min(n, len(states))).astype(int)
    return states[pick], actions[pick]


def _check_model_methods(make: Callable[[], Any], tags: ModelTags) -> None:
    model = make()
    needed = ["fit", "successors", "successors_batch", "sample_initial"]
    needed += ["observe"] if tags.online else []
    missing = [m for m in needed if not callable(getattr(model, m, None))]
    assert not missing, f"{type(model).__name__} lacks the methods {missing}"


def _check_model_unfitted_raises(make: Callable[[], Any], ds: int, da: int) -> None:
    model = make()
    calls = {
        "successors": lambda: model.successors(np.zeros(ds), np.zeros(da)),
        "successors_batch": lambda: model.successors_batch(np.zeros((2, ds)), np.zeros((2, da))),
        "sample_initial": lambda: model.sample_initial(np.random.default_rng(0)),
    }
    for name, call in calls.items():
        try:
            call()
        except NotFittedError:
            continue
        except Exception as exc:
            raise AssertionError(
                f"an unfitted {type(model).__name__}.{name} raised {type(exc).__name__}, not "
                "casml.NotFittedError"
            ) from exc
        raise AssertionError(f"an unfitted {type(model).__name__}.{name} did not raise")


def _check_model_fit_returns_self(make: Callable[[], Any], data: list[Trajectory]) -> None:
    model = make()
    assert model.fit(data) is model, f"{type(model).__name__}.fit does not return self"


def _check_model_is_transition_model(make: Callable[[], Any], data: list[Trajectory]) -> None:
    model = make().fit(data)
    name = type(model).__name__
    assert isinstance(model, TransitionModel), (
        f"a fitted {name} is not a casml.TransitionModel (fit, observe, successors, "
        "successors_batch, sample_initial, state_dim_, action_dim_)"
    )
    dims = (model.state_dim_, model.action_dim_)
    expected = (data[0].state_dim, data[0].action_dim)
    assert dims == expected and all(isinstance(d, int) for d in dims), (
        f"{name} has (state_dim_, action_dim_) = {dims!r}, the data {expected}"
    )


def _summary(model: Any, states: NDArray, actions: NDArray) -> list[tuple[NDArray, NDArray]]:
    out = []
    for s, a in zip(states, actions, strict=True):
        succ = model.successors(s, a)
        out.append((np.asarray(succ.states), np.asarray(succ.probs)))
    return out


def _check_successors(name: str, succ: Any, ds: int, where: str) -> int:
    states, probs = np.asarray(succ.states), np.asarray(succ.probs)
    m = len(probs)
    assert states.shape == (m, ds), (
        f"{name}.{where}: candidate states have shape {states.shape}, expected ({m}, {ds})"
    )
    assert np.isfinite(states).all() and np.isfinite(probs).all(), (
        f"{name}.{where}: non-finite candidates or probabilities"
    )
    assert (probs >= 0).all(), f"{name}.{where}: negative probabilities {probs}"
    assert m == 0 or math.isclose(float(probs.sum()), 1.0, rel_tol=0, abs_tol=1e-9), (
        f"{name}.{where}: probabilities sum to {probs.sum()!r}, not 1"
    )
    return m


def _check_model_successors(make: Callable[[], Any], data: list[Trajectory]) -> None:
    model = make().fit(data)
    name = type(model).__name__
    states, actions = _queries(data)
    found = 0
    for q, (s, a) in enumerate(zip(states, actions, strict=True)):
        found += _check_successors(name, model.successors(s, a), data[0].state_dim, f"query {q}")
    assert found, (
        f"{name}: no query on the training data had a candidate; check_model needs data on "
        "which the model predicts (pass trajectories)"
    )


def _check_model_refuses_bad_queries(make: Callable[[], Any], data: list[Trajectory]) -> None:
    model = make().fit(data)
    s, a = data[0].states[0], data[0].actions[0]
    bad = {
        "a state one element too long": (np.append(s, 0.0), a),
        "an action one element too long": (s, np.append(a, 0.0)),
        "a NaN state": (np.full_like(s, np.nan), a),
        "a NaN action": (s, np.full_like(a, np.nan)),
    }
    for label, (state, action) in bad.items():
        try:
            model.successors(state, action)
        except ValueError:
            continue
        raise AssertionError(f"{type(model).__name__}.successors accepted {label}")


def _check_model_sample_initial(
    make: Callable[[], Any], data: list[Trajectory], tags: ModelTags
) -> None:
    model = make().fit(data)
    name = type(model).__name__
    first = model.sample_initial(np.random.default_rng(0))
    assert isinstance(first, np.ndarray) and first.shape == (data[0].state_dim,), (
        f"{name}.sample_initial returned {first!r}, not an array of shape (state_dim_,)"
    )
    assert np.isfinite(first).all(), f"{name}.sample_initial returned a non-finite state"
    first[...] = np.nan  # the caller owns the array
    again = model.sample_initial(np.random.default_rng(0))
    assert np.isfinite(again).all(), (
        f"{name}.sample_initial returned its own storage: changing the array changed the model"
    )
    draws = np.array([model.sample_initial(np.random.default_rng(k)) for k in range(20)])
    assert np.array_equal(draws[0], again), f"{name}.sample_initial: one seed, two states"
    if tags.initial_from_data:
        starts = np.array([t.states[0] for t in data])
        for state in draws:
            assert (starts == state).all(axis=1).any(), (
                f"{name}.sample_initial drew {state}, none of the episodes' first states "
                "(tag initial_from_data)"
            )


def _check_model_variable_lengths(make: Callable[[], Any], ds: int, da: int) -> None:
    episodes = toy_trajectories(ds, da, lengths=(5, 30, 12), seed=3)
    model = make()
    try:
        model.fit(episodes)
    except Exception as exc:
        raise AssertionError(
            f"{type(model).__name__}.fit failed on episodes of 5, 30 and 12 steps: {exc}"
        ) from exc
    succ = model.successors(episodes[1].states[20], episodes[1].actions[20])
    _check_successors(type(model).__name__, succ, ds, "successors after ragged episodes")


def _check_model_fit_idempotent(
    make: Callable[[], Any], data: list[Trajectory], other: list[Trajectory]
) -> None:
    states, actions = _queries(data)
    once = _summary(make().fit(data), states, actions)
    model = make().fit(other).fit(data)
    twice = _summary(model, states, actions)
    for q, ((s1, p1), (s2, p2)) in enumerate(zip(once, twice, strict=True)):
        assert s1.shape == s2.shape and np.allclose(s1, s2) and np.allclose(p1, p2), (
            f"{type(model).__name__}: after fit(other).fit(data), query {q} has {len(p2)} "
            f"candidates {p2}; a single fit(data) {len(p1)} {p1} (fit must discard the first)"
        )


def _check_model_batch_matches_single(make: Callable[[], Any], data: list[Trajectory]) -> None:
    model = make().fit(data)
    name = type(model).__name__
    states, actions = _queries(data)
    batch = model.successors_batch(states, actions)
    assert len(batch) == len(states), (
        f"{name}.successors_batch of {len(states)} queries returned {len(batch)}"
    )
    for q, (s, a) in enumerate(zip(states, actions, strict=True)):
        single, row = model.successors(s, a), batch[q]
        _check_successors(name, row, data[0].state_dim, f"successors_batch[{q}]")
        assert np.asarray(row.states).shape == np.asarray(single.states).shape, (
            f"{name}: successors_batch[{q}] has {len(row.probs)} candidates, successors "
            f"{len(single.probs)}"
        )
        assert np.allclose(row.states, single.states) and np.allclose(row.probs, single.probs), (
            f"{name}: successors_batch[{q}] differs from successors(states[{q}], actions[{q}])"
        )
    empty = model.successors_batch(np.empty((0, states.shape[1])), np.empty((0, actions.shape[1])))
    assert len(empty) == 0, f"{name}.successors_batch of no query returned {len(empty)}"


def _check_model_observe(make: Callable[[], Any], data: list[Trajectory], tags: ModelTags) -> None:
    model = make()
    name = type(model).__name__
    for episode in data:
        for t in range(episode.n_steps):
            s, a, s_next = episode.states[t], episode.actions[t], episode.states[t + 1]
            returned = model.observe(s, a, s_next, new_episode=t == 0)
            assert returned is model, f"{name}.observe does not return self"
    assert (model.state_dim_, model.action_dim_) == (data[0].state_dim, data[0].action_dim), (
        f"{name}.observe set (state_dim_, action_dim_) = {(model.state_dim_, model.action_dim_)}"
    )
    states, actions = _queries(data)
    observed = _summary(model, states, actions)
    for q, (cands, probs) in enumerate(observed):
        assert cands.shape[1:] == (data[0].state_dim,) and len(probs) == len(cands), (
            f"{name}: after observe, query {q} returned candidates of shape {cands.shape}"
        )
    if not tags.observe_matches_fit:
        return
    fitted = _summary(make().fit(data), states, actions)
    for q, ((s1, p1), (s2, p2)) in enumerate(zip(fitted, observed, strict=True)):
        assert s1.shape == s2.shape and np.allclose(s1, s2) and np.allclose(p1, p2), (
            f"{name}: observing the episodes predicts {len(p2)} candidates at query {q}, "
            f"fitting them {len(p1)} (tag observe_matches_fit)"
        )


def _check_model_any_dimensions(make: Callable[[], Any]) -> None:
    episodes = toy_trajectories(5, 2, seed=4)
    model = make().fit(episodes)
    name = type(model).__name__
    assert (model.state_dim_, model.action_dim_) == (5, 2), (
        f"{name} fitted on 5-D states and 2-D actions has (state_dim_, action_dim_) = "
        f"{(model.state_dim_, model.action_dim_)}"
    )
    states, actions = _queries(episodes, 4)
    for q, (s, a) in enumerate(zip(states, actions, strict=True)):
        _check_successors(name, model.successors(s, a), 5, f"5-D query {q}")
