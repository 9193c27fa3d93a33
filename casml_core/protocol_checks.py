"""Conformance checks of the wave-2 protocols: models, policies, trajectory sources.

Like :mod:`casml.testing`'s strategy and learner checks, each ``check_*``
yields named :class:`casml.testing.Check` objects; calling one raises
``AssertionError`` saying which rule is broken, so they parametrize a test::

    import pytest
    from casml.protocol_checks import check_model

    @pytest.mark.parametrize("check", list(check_model(MyModel())), ids=lambda c: c.id)
    def test_my_model(check):
        check()

Which checks run is decided by what the object declares, as scikit-learn's
estimator tags decide: a model's :class:`ModelTags` (``__casml_tags__``),
a policy's ``n_steps`` and kind (open-loop :class:`~casml.policies.ActionSequence`),
a source's :class:`~casml.learner.protocols.SpaceInfo` (dimensions, bounds).

:func:`check_metadata` checks a :class:`~casml.learner.protocols.SpaceInfo` (or any
object with its fields); :func:`casml.backends.check_backend` uses it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.errors import NotFittedError
from casml.learner.protocols import Policy, TrajectorySource, TransitionModel
from casml.learner.trajectory import Trajectory

if TYPE_CHECKING:
    from casml.testing import Check

__all__ = [
    "ModelTags",
    "check_metadata",
    "check_model",
    "check_policy",
    "check_source",
    "check_states_in_bounds",
    "model_tags",
    "toy_trajectories",
]


# -- metadata ------------------------------------------------------------------------------------

_METADATA_FIELDS = (
    "state_dim",
    "action_dim",
    "state_names",
    "state_units",
    "action_names",
    "action_units",
    "state_low",
    "state_high",
    "action_low",
    "action_high",
    "action_is_displacement",
)


def check_metadata(
    metadata: Any, *, state_dim: int | None = None, action_dim: int | None = None
) -> None:
    """Check that space metadata is coherent, and of the given dimensions.

    The rules: every field of :class:`~casml.learner.protocols.SpaceInfo` exists;
    the dimensions are positive ints (equal to ``state_dim`` and
    ``action_dim`` when given); names, units and bounds have one entry per
    dimension; names are distinct non-empty str; units are str; bounds are
    numbers, never NaN, with ``low <= high``; ``action_is_displacement`` is a
    bool, and True only when ``action_dim == state_dim``.

    Parameters
    ----------
    metadata : SpaceInfo or object with its fields
        The metadata to check (``backend.metadata``, ``source.metadata``).
    state_dim : int or None, default=None
        The state dimension the owner declares, if any.
    action_dim : int or None, default=None
        The action dimension the owner declares, if any.

    Raises
    ------
    AssertionError
        Naming the first rule broken.
    """
    missing = [f for f in _METADATA_FIELDS if not hasattr(metadata, f)]
    assert not missing, f"metadata {type(metadata).__name__} lacks {', '.join(missing)}"
    dims = {"state": metadata.state_dim, "action": metadata.action_dim}
    for space, dim in dims.items():
        assert isinstance(dim, int | np.integer) and not isinstance(dim, bool) and dim > 0, (
            f"metadata.{space}_dim must be a positive int, got {dim!r}"
        )
    for space, declared in (("state", state_dim), ("action", action_dim)):
        assert declared is None or dims[space] == declared, (
            f"metadata.{space}_dim is {dims[space]}, but the owner's {space}_dim is {declared}"
        )
    for space, dim in dims.items():
        for part in ("names", "units", "low", "high"):
            value = getattr(metadata, f"{space}_{part}")
            assert len(value) == dim, (
                f"metadata.{space}_{part} has {len(value)} entries, {space}_dim is {dim}"
            )
        names = getattr(metadata, f"{space}_names")
        assert all(isinstance(n, str) and n.strip() for n in names), (
            f"metadata.{space}_names must be non-empty str, got {names!r}"
        )
        assert len({n.lower() for n in names}) == len(names), (
            f"metadata.{space}_names must be distinct (ignoring case), got {names!r}"
        )
        units = getattr(metadata, f"{space}_units")
        assert all(isinstance(u, str) for u in units), (
            f"metadata.{space}_units must be str, got {units!r}"
        )
        low = np.asarray(getattr(metadata, f"{space}_low"), dtype=float)
        high = np.asarray(getattr(metadata, f"{space}_high"), dtype=float)
        assert not (np.isnan(low).any() or np.isnan(high).any()), (
            f"metadata.{space}_low/high hold NaN (use ±inf for no bound)"
        )
        bad = [names[i] for i in np.flatnonzero(low > high)]
        assert not bad, f"metadata.{space}_low > {space}_high for {bad}"
    displacement = metadata.action_is_displacement
    assert isinstance(displacement, bool | np.bool_), (
        f"metadata.action_is_displacement must be a bool, got {displacement!r}"
    )
    assert not displacement or dims["state"] == dims["action"], (
        "metadata.action_is_displacement is True, but action_dim "
        f"{dims['action']} != state_dim {dims['state']}: a displacement has the state's dimension"
    )


def check_states_in_bounds(states: ArrayLike, metadata: Any, where: str) -> None:
    """Check that states lie within the finite state bounds of the metadata.

    Parameters
    ----------
    states : array-like of shape (n_states, state_dim) or (state_dim,)
        The states.
    metadata : SpaceInfo
        Their space.
    where : str
        What produced them, for the message (``"reset(seed=0)"``).

    Raises
    ------
    AssertionError
        Naming the first state dimension out of its bounds.
    """
    array = np.atleast_2d(np.asarray(states, dtype=float))
    low = np.asarray(metadata.state_low, dtype=float)
    high = np.asarray(metadata.state_high, dtype=float)
    below, above = array < low, array > high
    for axis in np.flatnonzero((below | above).any(axis=0)):
        name = metadata.state_names[axis]
        worst = array[:, axis].min() if below[:, axis].any() else array[:, axis].max()
        raise AssertionError(
            f"{where} gave {name} = {worst!r} outside its declared bounds "
            f"[{low[axis]}, {high[axis]}] (metadata.state_low/high)"
        )


# -- data ----------------------------------------------------------------------------------------


def toy_trajectories(
    state_dim: int = 3,
    action_dim: int = 3,
    *,
    n_episodes: int = 4,
    n_steps: int = 25,
    seed: int = 0,
    lengths: Sequence[int] | None = None,
) -> list[Trajectory]:
    """Small known-dynamics episodes of any dimensions, for conformance checks.

    One smooth action sequence for every episode (norms 0.2–0.4 mm, like the
    paper's one policy repeated); ``s_{t+1} = s_t + E a_t + ε``, with ``E``
    the rectangular identity (``state_dim × action_dim``) and ``ε`` 20 µm
    Gaussian noise; starts 0.1 mm apart.  In metres, dense enough for
    CASML's default 1 mm retrieval radius to find cases.

    Parameters
    ----------
    state_dim : int, default=3
        Length of a state vector.
    action_dim : int, default=3
        Length of an action vector.
    n_episodes : int, default=4
        Number of episodes.
    n_steps : int, default=25
        Steps of each episode (when ``lengths`` is None).
    seed : int, default=0
        Seed of every draw.
    lengths : sequence of int or None, default=None
        Steps of each episode, one per episode (episodes of different
        lengths); overrides ``n_episodes`` and ``n_steps``.

    Returns
    -------
    list of Trajectory
        The episodes.
    """
    rng = np.random.default_rng(seed)
    steps = [n_steps] * n_episodes if lengths is None else [int(k) for k in lengths]
    longest = max(steps)
    direction = np.cumsum(rng.uniform(-0.3, 0.3, (longest, action_dim)), axis=0)
    direction = np.cos(direction + rng.uniform(0, 2 * np.pi, action_dim))
    norms = rng.uniform(2e-4, 4e-4, longest)
    actions = norms[:, None] * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    effect = np.eye(state_dim, action_dim)
    start = np.linspace(0.1, 0.3, state_dim)
    episodes = []
    for k in steps:
        states = np.empty((k + 1, state_dim))
        states[0] = start + 1e-4 * rng.standard_normal(state_dim)
        noise = 2e-5 * rng.standard_normal((k, state_dim))
        for t in range(k):
            states[t + 1] = states[t] + effect @ actions[t] + noise[t]
        episodes.append(Trajectory(states, actions[:k]))
    return episodes


# -- models --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelTags:
    """What a transition model declares about itself; decides which checks run.

    A model declares its tags with a method ``__casml_tags__()`` returning a
    :class:`ModelTags` (or a dict of the fields that differ); without one,
    the defaults below, which CASML satisfies, apply.

    Parameters
    ----------
    batch : bool, default=True
        ``successors_batch(S, A)[q]`` equals ``successors(S[q], A[q])``.
    online : bool, default=True
        ``observe`` learns one experience at a time.
    observe_matches_fit : bool, default=True
        Observing every experience of some episodes, in order, predicts what
        fitting them does.
    initial_from_data : bool, default=True
        ``sample_initial`` returns one of the episodes' first states.
    any_dimensions : bool, default=True
        Fits states and actions of any dimensions (checked on 5-D states
        with 2-D actions).
    deterministic : bool, default=True
        Two fits of one data set predict the same (``fit`` is idempotent).
    """

    batch: bool = True
    online: bool = True
    observe_matches_fit: bool = True
    initial_from_data: bool = True
    any_dimensions: bool = True
    deterministic: bool = True


def model_tags(model: Any) -> ModelTags:
    """The tags a model declares through ``__casml_tags__``, or the defaults.

    Parameters
    ----------
    model : object
        A model or a model class.

    Returns
    -------
    ModelTags
        The declared tags.
    """
    declare = getattr(model, "__casml_tags__", None)
    if declare is None:
        return ModelTags()
    declared = declare()
    if isinstance(declared, ModelTags):
        return declared
    known = {f.name for f in fields(ModelTags)}
    unknown = sorted(set(declared) - known)
    assert not unknown, f"__casml_tags__ returned unknown tags {unknown}; known: {sorted(known)}"
    return replace(ModelTags(), **declared)


def _maker(model: Any) -> Callable[[], Any]:
    """A function returning a fresh, unfitted model: the factory, a clone, or a deep copy."""
    if isinstance(model, type) or (callable(model) and not hasattr(model, "fit")):
        return model  # type: ignore[no-any-return]
    if hasattr(model, "get_params"):
        from sklearn.base import clone

        return lambda: clone(model)
    return lambda: copy.deepcopy(model)


def _check_instance(func: Callable[..., None], subject: str, *args: Any) -> Check:
    from casml.testing import Check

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


# -- policies ------------------------------------------------------------------------------------


def check_policy(policy: Policy, states: ArrayLike | None = None) -> Iterator[Check]:
    """The conformance checks of a :class:`~casml.Policy`.

    The rules: it is a ``Policy`` with a positive int ``action_dim`` and an
    ``n_steps`` that is None or a positive int; after ``reset()``, ``act``
    returns a finite float array of shape (action_dim,) at each step, for
    read-only states it leaves unchanged; one seed gives one action sequence
    (``reset()`` and a fresh ``default_rng(seed)`` per episode); an
    :class:`~casml.policies.ActionSequence` returns ``actions[t]``.

    Parameters
    ----------
    policy : Policy
        The policy; it is reset and run for a few steps by every check.
    states : array-like of shape (n, state_dim) or None, default=None
        States to act in, one per step (at most ``n_steps`` are used); default
        10 zero states of dimension ``policy.state_dim`` if it has one, else
        ``action_dim``.

    Yields
    ------
    Check
        One per rule that applies.
    """
    from casml.policies import ActionSequence

    subject = type(policy).__name__
    yield _check_instance(_check_policy_protocol, subject, policy)
    funcs: list[Callable[..., None]] = [_check_policy_act, _check_policy_seeded]
    if isinstance(policy, ActionSequence):
        funcs.append(_check_policy_sequence)
    for func in funcs:
        yield _check_instance(func, subject, policy, states)


def _policy_states(policy: Any, states: ArrayLike | None) -> NDArray:
    if states is None:
        dim = getattr(policy, "state_dim", None) or policy.action_dim
        array = np.zeros((10, dim))
    else:
        array = np.array(states, dtype=float)
        assert array.ndim == 2 and len(array), "states must be an (n, state_dim) array, n >= 1"
    n_steps = policy.n_steps
    if n_steps is not None:
        array = array[:n_steps]
    array.setflags(write=False)
    return array


def _check_policy_protocol(policy: Any) -> None:
    name = type(policy).__name__
    assert isinstance(policy, Policy), f"{name} lacks action_dim, n_steps, reset or act"
    dim = policy.action_dim
    assert isinstance(dim, int | np.integer) and not isinstance(dim, bool) and dim > 0, (
        f"{name}.action_dim must be a positive int, got {dim!r}"
    )
    n_steps = policy.n_steps
    assert n_steps is None or (
        isinstance(n_steps, int | np.integer) and not isinstance(n_steps, bool) and n_steps > 0
    ), f"{name}.n_steps must be None or a positive int, got {n_steps!r}"


def _run_policy(policy: Any, states: NDArray, seed: int) -> NDArray:
    rng = np.random.default_rng(seed)
    policy.reset()
    return np.array([policy.act(s, t, rng) for t, s in enumerate(states)])


def _check_policy_act(policy: Any, states: ArrayLike | None) -> None:
    name = type(policy).__name__
    inputs = _policy_states(policy, states)
    before = inputs.copy()
    rng = np.random.default_rng(0)
    policy.reset()
    for t, state in enumerate(inputs):
        action = policy.act(state, t, rng)
        assert isinstance(action, np.ndarray), (
            f"{name}.act returned {type(action).__name__} at step {t}, not ndarray"
        )
        assert action.shape == (policy.action_dim,), (
            f"{name}.act returned shape {action.shape} at step {t}, expected ({policy.action_dim},)"
        )
        assert np.issubdtype(action.dtype, np.floating) and np.isfinite(action).all(), (
            f"{name}.act returned {action!r} at step {t}: not finite floats"
        )
    assert np.array_equal(inputs, before), f"{name}.act changed the states it was given"


def _check_policy_seeded(policy: Any, states: ArrayLike | None) -> None:
    inputs = _policy_states(policy, states)
    first, second = _run_policy(policy, inputs, 7), _run_policy(policy, inputs, 7)
    assert np.array_equal(first, second), (
        f"{type(policy).__name__}: two episodes with reset() and default_rng(7) chose different "
        "actions; every draw must come from the rng argument"
    )


def _check_policy_sequence(policy: Any, states: ArrayLike | None) -> None:
    inputs = _policy_states(policy, states)
    actions = _run_policy(policy, inputs, 0)
    assert np.array_equal(actions, policy.actions[: len(actions)]), (
        "ActionSequence.act(state, t, rng) must return actions[t]"
    )


# -- sources -------------------------------------------------------------------------------------


def check_source(source: Any, *, n: int = 3, seed: int = 0) -> Iterator[Check]:
    """The conformance checks of a :class:`~casml.TrajectorySource`.

    The rules: it is a ``TrajectorySource`` with coherent metadata
    (:func:`check_metadata`); ``sample(n, seed)`` returns a list of ``n``
    trajectories of the metadata's dimensions, with states within its
    finite bounds; the same seed gives the same episodes bit for bit, and
    ``sample(0, seed)`` none; ``close()`` is idempotent.

    Parameters
    ----------
    source : TrajectorySource or callable
        A source (the checks share it, and the last closes it: run them in
        order), or a callable with no argument that builds a fresh one for
        each check (each check closes its own).
    n : int, default=3
        Episodes per sample.
    seed : int, default=0
        Root seed of the samples.

    Yields
    ------
    Check
        One per rule.
    """
    factory = isinstance(source, type) or (callable(source) and not hasattr(source, "sample"))
    subject = "source" if factory else type(source).__name__
    for func in (_check_source_protocol, _check_source_sample, _check_source_seeded):
        yield _check_instance(func, subject, source, factory, n, seed)
    yield _check_instance(_check_source_close, subject, source, factory, n, seed)


def _with_source(source: Any, factory: bool, run: Callable[[Any], None]) -> None:
    if not factory:
        run(source)
        return
    built = source()
    try:
        run(built)
    finally:
        built.close()


def _check_source_protocol(source: Any, factory: bool, n: int, seed: int) -> None:
    def run(src: Any) -> None:
        assert isinstance(src, TrajectorySource), (
            f"{type(src).__name__} lacks metadata, sample or close"
        )
        check_metadata(src.metadata)

    _with_source(source, factory, run)


def _check_source_sample(source: Any, factory: bool, n: int, seed: int) -> None:
    def run(src: Any) -> None:
        meta = src.metadata
        episodes = src.sample(n, seed)
        name = type(src).__name__
        assert isinstance(episodes, list) and len(episodes) == n, (
            f"{name}.sample({n}, {seed}) returned {type(episodes).__name__} of "
            f"{len(episodes)} items, not a list of {n}"
        )
        for i, episode in enumerate(episodes):
            assert isinstance(episode, Trajectory), (
                f"{name}.sample: episode {i} is a {type(episode).__name__}, not a Trajectory"
            )
            dims = (episode.state_dim, episode.action_dim)
            assert dims == (meta.state_dim, meta.action_dim), (
                f"{name}.sample: episode {i} has (state_dim, action_dim) {dims}, the metadata "
                f"{(meta.state_dim, meta.action_dim)}"
            )
            check_states_in_bounds(episode.states, meta, f"{name}.sample episode {i}")
        none = src.sample(0, seed)
        assert none == [], f"{name}.sample(0, {seed}) returned {none!r}, not []"

    _with_source(source, factory, run)


def _check_source_seeded(source: Any, factory: bool, n: int, seed: int) -> None:
    def run(src: Any) -> None:
        first, second = src.sample(n, seed), src.sample(n, seed)
        for i, (a, b) in enumerate(zip(first, second, strict=True)):
            assert np.array_equal(a.states, b.states) and np.array_equal(a.actions, b.actions), (
                f"{type(src).__name__}.sample({n}, {seed}) twice: episode {i} differs"
            )

    _with_source(source, factory, run)


def _check_source_close(source: Any, factory: bool, n: int, seed: int) -> None:
    src = source() if factory else source
    src.close()
    src.close()
