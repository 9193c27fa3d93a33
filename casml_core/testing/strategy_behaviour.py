"""Behaviour checks of retrieval, reuse, retention and scoring strategies.

Each check builds random case bases and queries in several dimensions and
compares a strategy's batch forms with its single forms, its outputs with
their contracts, and its fits with themselves under one seed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import ConfigError
from casml.learner.strategies import (
    Strategy,
)

if TYPE_CHECKING:
    from casml.learner.case_base import CaseBase
    from casml.learner.trajectory import Trajectory

_DIMS = ((1, 2), (2, 1), (3, 3), (7, 4))
"""(state_dim, action_dim) of the random data; actions mostly of another dimension."""

_N_CASES = 60


_N_QUERIES = 80  # a large batch: at least 64, where the built-in index builds a tail tree


_N_SMALL = 7  # a small batch: the tail is scanned


_TREE_THRESHOLD = 16  # brute_force_threshold of the tree-served case bases


_MODEL_TREE_THRESHOLD = 8  # and of the tree-served model


_RTOL = _ATOL = 1e-10  # float results of a batch form against its single form


@dataclass(frozen=True)
class _Setting:
    """One random data set: a case base and a batch of queries (read-only arrays)."""

    state_dim: int
    action_dim: int
    case_base: CaseBase
    states: NDArray
    actions: NDArray
    random_state: int

    @property
    def n_cases(self) -> int:
        return len(self.case_base)

    def label(self, n_queries: int | None = None) -> str:
        n = len(self.states) if n_queries is None else n_queries
        if self.n_cases == 0:
            served = "empty case base"
        elif self.case_base.index.uses_tree:
            served = f"{self.n_cases} cases, KD-tree and scanned tail"
        else:
            served = f"{self.n_cases} cases, scanned"
        return (
            f"[state_dim={self.state_dim}, action_dim={self.action_dim}, {served}, "
            f"{n} queries, random_state={self.random_state}]"
        )


def _readonly(array: NDArray) -> NDArray:
    """A read-only float copy: a strategy must not write into its inputs."""
    array = np.array(array, dtype=float)
    array.flags.writeable = False
    return array


def _accepts(strategy: Strategy, state_dim: int, action_dim: int) -> bool:
    """Whether the strategy's ``validate_dimensions`` accepts these dimensions."""
    check = getattr(strategy, "validate_dimensions", None)
    if check is None:
        return True
    try:
        check(state_dim, action_dim)
    except ConfigError:
        return False
    return True


def _accepted_dims(cls: type[Strategy]) -> list[tuple[int, int]]:
    dims = [(d, a) for d, a in _DIMS if _accepts(cls(), d, a)]
    assert dims, (
        f"{cls.__name__}.validate_dimensions refuses every (state_dim, action_dim) of the "
        f"checks, {list(_DIMS)}, so none of its methods can be checked"
    )
    return dims


def _random_case_base(
    rng: np.random.Generator, state_dim: int, action_dim: int, n_cases: int, threshold: int
) -> CaseBase:
    """Clustered case states on a grid (exact ties and duplicates), varied actions.

    The states lie within a few millimetres of four centres, on a grid of
    2**-13 m so that equal distances occur; some states repeat.  The actions
    include zeros and parallel, opposite and repeated copies of each other.
    """
    from casml.learner.case_base import CaseBase

    case_base = CaseBase(state_dim, action_dim, brute_force_threshold=threshold)
    centres = rng.uniform(-0.004, 0.004, (4, state_dim))
    states = centres[rng.integers(4, size=n_cases)]
    states = states + rng.normal(0.0, 0.0006, (n_cases, state_dim))
    states = np.round(states * 8192.0) / 8192.0
    repeat = rng.random(n_cases) < 0.15
    states[repeat] = states[rng.integers(n_cases, size=int(repeat.sum()))]
    actions = rng.normal(0.0, 0.001, (n_cases, action_dim))
    copied = rng.random(n_cases) < 0.25
    factors = rng.choice([1.0, 2.0, -1.0], size=int(copied.sum()))
    actions[copied] = actions[rng.integers(n_cases, size=int(copied.sum()))] * factors[:, None]
    actions[rng.random(n_cases) < 0.1] = 0.0
    deltas = rng.normal(0.0, 0.001, (n_cases, state_dim))
    for s, a, d in zip(states, actions, deltas, strict=True):
        case_base.append(s, a, d)
    return case_base


def _random_queries(
    rng: np.random.Generator, case_base: CaseBase, n_queries: int
) -> tuple[NDArray, NDArray]:
    """Query states at 0 to 10 mm of case states, query actions like theirs or not."""
    n, state_dim, action_dim = len(case_base), case_base.state_dim, case_base.action_dim
    if n:
        rows = rng.integers(n, size=n_queries)
        states, actions = case_base.states[rows].copy(), case_base.actions[rows].copy()
    else:
        states = rng.uniform(-0.004, 0.004, (n_queries, state_dim))
        actions = rng.normal(0.0, 0.001, (n_queries, action_dim))
    scale = rng.choice([0.0, 1e-4, 5e-4, 1e-3, 2e-3, 1e-2], size=n_queries)
    states += rng.normal(0.0, 1.0, states.shape) * (scale / np.sqrt(state_dim))[:, None]
    mode = rng.integers(6, size=n_queries)
    actions[mode == 1] *= 2.5  # parallel: cosine 1
    actions[mode == 2] *= -1.0  # opposite: cosine -1
    actions[mode == 3] = 0.0
    near = mode == 4  # a little off: cosines about the usual thresholds
    actions[near] += rng.normal(0.0, 0.0003, (int(near.sum()), action_dim))
    other = mode == 5
    actions[other] = rng.normal(0.0, 0.001, (int(other.sum()), action_dim))
    states[-1], actions[-1] = states[0], actions[0]  # one query twice
    return _readonly(states), _readonly(actions)


def _settings(
    cls: type[Strategy], random_state: int, *, empty: bool = False
) -> Iterator[tuple[Strategy, _Setting]]:
    """A fresh strategy and a data set, for every accepted dimension and case base.

    The case bases: scanned and served by a KD-tree with a scanned tail (and,
    with ``empty=True``, an empty one first).
    """
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        bases = [(0, _TREE_THRESHOLD)] if empty else []
        bases += [(_N_CASES, 16384), (_N_CASES, _TREE_THRESHOLD)]
        for n_cases, threshold in bases:
            case_base = _random_case_base(rng, state_dim, action_dim, n_cases, threshold)
            states, actions = _random_queries(rng, case_base, _N_QUERIES)
            yield cls(), _Setting(state_dim, action_dim, case_base, states, actions, random_state)


def _call(rule: str, call: str, where: str, func: Callable[..., Any], *args: Any) -> Any:
    """``func(*args)``; an exception becomes an AssertionError naming the rule, call and data."""
    try:
        return func(*args)
    except Exception as exc:
        raise AssertionError(f"{rule}; {call} raised {type(exc).__name__}: {exc} {where}") from exc


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"an ndarray of dtype {value.dtype} and shape {value.shape}"
    return f"a {type(value).__name__}"


def _check_array(
    rule: str, what: str, value: Any, dtype: Any, shape: tuple[int, ...], where: str
) -> NDArray:
    """Assert that ``value`` is an ndarray of ``dtype`` (a kind for float) and ``shape``."""
    ok_type = isinstance(value, np.ndarray)
    if ok_type and dtype is np.floating:
        ok_dtype = np.issubdtype(value.dtype, np.floating)
    else:
        ok_dtype = ok_type and value.dtype == np.dtype(dtype)
    expected = "float" if dtype is np.floating else np.dtype(dtype).name
    assert ok_type and ok_dtype and value.shape == shape, (
        f"{rule}; {what} is {_describe(value)}, not an ndarray of {expected} and shape "
        f"{shape} {where}"
    )
    return value


def _check_indices(rule: str, what: str, value: Any, upper: int, where: str) -> NDArray:
    """Assert a 1-d intp array with values in ``[0, upper)``."""
    ok = isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype == np.intp
    assert ok, f"{rule}; {what} is {_describe(value)}, not a 1-d ndarray of intp {where}"
    bad = (value < 0) | (value >= upper)
    assert not bad.any(), (
        f"{rule}; {what} holds {value[bad][:5].tolist()}, outside [0, {upper}) {where}"
    )
    return value


def _mismatch(got: NDArray, want: NDArray) -> tuple[int, ...] | None:
    """Index of the first entry not equal to ``_RTOL``/``_ATOL`` (equal infinities agree)."""
    with np.errstate(invalid="ignore"):
        close = (got == want) | (np.abs(got - want) <= _ATOL + _RTOL * np.abs(want))
    if close.all():
        return None
    return tuple(int(k) for k in np.unravel_index(int(np.argmin(close)), close.shape))


def _check_close(rule: str, what: str, got: NDArray, want: NDArray, where: str) -> None:
    """Assert equal shapes and values equal to ``_RTOL``/``_ATOL``."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, f"{rule}; {what}: shape {got.shape}, not {want.shape} {where}"
    i = _mismatch(got, want)
    if i is not None:
        raise AssertionError(
            f"{rule}; {what}: {got[i].item()!r} at {i}, not {want[i].item()!r} "
            f"(tolerance {_RTOL:g} relative and absolute) {where}"
        )


def _segments(query_index: NDArray, n_queries: int) -> NDArray:
    """Offsets of each query's run in a query_index sorted by query, shape (n_queries + 1,)."""
    return np.searchsorted(query_index, np.arange(n_queries + 1), side="left")


def _random_pairs(
    rng: np.random.Generator, n_queries: int, n_cases: int
) -> tuple[NDArray, NDArray]:
    """(query, case) pairs sorted by query: 0 to 8 cases per query, repeats across queries."""
    counts = rng.integers(0, 9, size=n_queries)
    query_index = np.repeat(np.arange(n_queries, dtype=np.intp), counts)
    case_index = rng.integers(n_cases, size=len(query_index)).astype(np.intp)
    return query_index, case_index


_RETRIEVE = "retrieve must return distinct case indices, a 1-d ndarray of intp"


_RETRIEVE_BATCH = (
    "retrieve_batch must return (query_index, case_index), 1-d ndarrays of intp, sorted by "
    "query, each query's cases exactly retrieve's, in retrieve's order"
)


_RETRIEVE_MASK = (
    "retrieve_mask must return a fresh, writable bool ndarray of shape (n_queries, n_cases), "
    "row q True exactly at retrieve's cases, which retrieve then lists in ascending order"
)


def _check_retrieve_output(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE}"
    for strategy, s in _settings(cls, random_state, empty=True):
        for q in range(len(s.states)):
            call = f"retrieve(case_base, states[{q}])"
            cases = _call(rule, call, s.label(), strategy.retrieve, s.case_base, s.states[q])
            _check_indices(rule, call, cases, s.n_cases, s.label())
            assert len(np.unique(cases)) == len(cases), (
                f"{rule}; {call} lists a case twice: {cases.tolist()} {s.label()}"
            )


def _check_pairs(
    rule: str, call: str, pairs: Any, n_queries: int, s: _Setting
) -> tuple[NDArray, NDArray]:
    where = s.label(n_queries)
    ok = isinstance(pairs, tuple | list) and len(pairs) == 2
    assert ok, f"{rule}; {call} returned {_describe(pairs)}, not a pair of arrays {where}"
    query_index = _check_indices(rule, f"{call}[0] (query_index)", pairs[0], n_queries, where)
    case_index = _check_indices(rule, f"{call}[1] (case_index)", pairs[1], s.n_cases, where)
    assert len(query_index) == len(case_index), (
        f"{rule}; {call} returned {len(query_index)} query indices and {len(case_index)} "
        f"case indices {where}"
    )
    return query_index, case_index


def _check_retrieve_batch_matches_retrieve(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE_BATCH}"
    for strategy, s in _settings(cls, random_state):
        for states in (s.states, s.states[:_N_SMALL]):
            where, n_queries = s.label(len(states)), len(states)
            call = f"retrieve_batch(case_base, states of shape {states.shape})"
            pairs = _call(rule, call, where, strategy.retrieve_batch, s.case_base, states)
            query_index, case_index = _check_pairs(rule, call, pairs, n_queries, s)
            down = np.flatnonzero(np.diff(query_index) < 0)
            if len(down):
                i = int(down[0])
                raise AssertionError(
                    f"{rule}; the pairs are not sorted by query: query_index decreases at pair "
                    f"{i} ({query_index[i]} then {query_index[i + 1]}), so the learner would "
                    f"read each query's cases from the wrong pairs {where}"
                )
            offsets = _segments(query_index, n_queries)
            for q in range(n_queries):
                got = case_index[offsets[q] : offsets[q + 1]]
                call = f"retrieve(case_base, states[{q}])"
                want = _call(rule, call, where, strategy.retrieve, s.case_base, states[q])
                if np.array_equal(got, want):
                    continue
                order = " (the same cases in another order)" if sorted(got) == sorted(want) else ""
                raise AssertionError(
                    f"{rule}; query {q}: retrieve_batch gives cases {got.tolist()}, "
                    f"retrieve {np.asarray(want).tolist()}{order} {where}"
                )


def _check_retrieve_batch_empty(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE_BATCH}, also for an empty case base or batch"
    for strategy, s in _settings(cls, random_state, empty=True):
        empty_states = _readonly(np.empty((0, s.state_dim)))
        batches = [s.states[:_N_SMALL]] if s.n_cases == 0 else [empty_states]
        for states in batches:
            call = f"retrieve_batch(case_base, states of shape {states.shape})"
            pairs = _call(
                rule, call, s.label(len(states)), strategy.retrieve_batch, s.case_base, states
            )
            query_index, _ = _check_pairs(rule, call, pairs, len(states), s)
            assert len(query_index) == 0, (
                f"{rule}; {call} returned {len(query_index)} pairs, not none {s.label(len(states))}"
            )


def _check_retrieve_mask_matches_retrieve(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_RETRIEVE_MASK}"
    for strategy, s in _settings(cls, random_state, empty=True):
        empty_states = _readonly(np.empty((0, s.state_dim)))
        for states in (s.states, empty_states):
            where, shape = s.label(len(states)), (len(states), s.n_cases)
            call = f"retrieve_mask(case_base, states of shape {states.shape})"
            mask = _call(rule, call, where, strategy.retrieve_mask, s.case_base, states)
            _check_array(rule, call, mask, bool, shape, where)
            assert mask.flags.writeable, (
                f"{rule}; {call} is read-only: the learner ANDs the reuse mask into it {where}"
            )
            again = _call(rule, call, where, strategy.retrieve_mask, s.case_base, states)
            assert mask.size == 0 or not np.shares_memory(mask, again), (
                f"{rule}; two calls of {call} return views of one array: the learner writes "
                f"into it {where}"
            )
            for q in range(len(states)):
                call = f"retrieve(case_base, states[{q}])"
                want = _call(rule, call, where, strategy.retrieve, s.case_base, states[q])
                want = np.asarray(want)
                got = np.flatnonzero(mask[q])
                if not np.array_equal(np.sort(want), got):
                    raise AssertionError(
                        f"{rule}; query {q}: the mask's row is True at cases {got.tolist()}, "
                        f"retrieve gives {want.tolist()} {where}"
                    )
                assert np.array_equal(want, got), (
                    f"{rule}; query {q}: retrieve lists {want.tolist()}, not in ascending "
                    f"order, so the learner's mask path (ascending) would order the "
                    f"candidates differently {where}"
                )


_SIMILAR = (
    "similar must return a bool ndarray of shape (n,), the same for one action per case as "
    "for each query's shared action"
)


_SIMILAR_MASK = (
    "similar_mask must return a bool ndarray of shape (n_queries, n_cases) whose row q is "
    "similar(case_base, every case, actions[q])"
)


_ADAPT = (
    "adapt must return floats of shape (n, state_dim), the same for one action per case as "
    "for each query's shared action"
)


def _check_similar_output(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SIMILAR}"
    for strategy, s in _settings(cls, random_state):
        every = np.arange(s.n_cases, dtype=np.intp)
        none = np.empty(0, dtype=np.intp)
        for q in range(len(s.states)):
            for cases in (every, every[q % 3 :: 3], none):
                call = f"similar(case_base, {len(cases)} cases, actions[{q}])"
                similar = _call(
                    rule, call, s.label(), strategy.similar, s.case_base, cases, s.actions[q]
                )
                _check_array(rule, call, similar, bool, (len(cases),), s.label())


def _check_similar_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SIMILAR}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases])
        query_index, case_index = _random_pairs(rng, len(s.states), s.n_cases)
        rows = _readonly(s.actions[query_index])
        call = f"similar(case_base, {len(case_index)} cases, one action per case)"
        batch = _call(rule, call, s.label(), strategy.similar, s.case_base, case_index, rows)
        _check_array(rule, call, batch, bool, (len(case_index),), s.label())
        offsets = _segments(query_index, len(s.states))
        for q in range(len(s.states)):
            cases = case_index[offsets[q] : offsets[q + 1]]
            call = f"similar(case_base, {len(cases)} cases, actions[{q}])"
            single = _call(
                rule, call, s.label(), strategy.similar, s.case_base, cases, s.actions[q]
            )
            got = batch[offsets[q] : offsets[q + 1]]
            if not np.array_equal(got, single):
                raise AssertionError(
                    f"{rule}; query {q}, cases {cases.tolist()}: {got.tolist()} with one "
                    f"action per case, {np.asarray(single).tolist()} with the shared action "
                    f"{s.label()}"
                )


def _check_similar_mask_matches_similar(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SIMILAR_MASK}"
    for strategy, s in _settings(cls, random_state):
        every = np.arange(s.n_cases, dtype=np.intp)
        empty_actions = _readonly(np.empty((0, s.action_dim)))
        for actions in (s.actions, empty_actions):
            where, shape = s.label(len(actions)), (len(actions), s.n_cases)
            call = f"similar_mask(case_base, actions of shape {actions.shape})"
            mask = _call(rule, call, where, strategy.similar_mask, s.case_base, actions)
            _check_array(rule, call, mask, bool, shape, where)
            for q in range(len(actions)):
                call = f"similar(case_base, every case, actions[{q}])"
                want = _call(rule, call, where, strategy.similar, s.case_base, every, actions[q])
                want = np.asarray(want)
                differ = np.flatnonzero(mask[q] != want)
                if len(differ):
                    c = int(differ[0])
                    raise AssertionError(
                        f"{rule}; query {q}, case {c}: the mask says {bool(mask[q, c])}, "
                        f"similar {bool(want[c])} ({len(differ)} cases differ) {where}"
                    )


def _check_adapt_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_ADAPT}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases])
        query_index, case_index = _random_pairs(rng, len(s.states), s.n_cases)
        rows = _readonly(s.actions[query_index])
        call = f"adapt(case_base, {len(case_index)} cases, one action per case)"
        batch = _call(rule, call, s.label(), strategy.adapt, s.case_base, case_index, rows)
        _check_array(rule, call, batch, np.floating, (len(case_index), s.state_dim), s.label())
        offsets = _segments(query_index, len(s.states))
        for q in range(len(s.states)):
            cases = case_index[offsets[q] : offsets[q + 1]]
            call = f"adapt(case_base, {len(cases)} cases, actions[{q}])"
            single = _call(rule, call, s.label(), strategy.adapt, s.case_base, cases, s.actions[q])
            got = batch[offsets[q] : offsets[q + 1]]
            what = f"query {q}, one action per case against {call}"
            _check_close(rule, what, got, single, s.label())


_ADAPT_AT = (
    "adapt_at must return floats of shape (n, state_dim), the same for one state and action "
    "per case as for each query's shared state and action"
)


def _check_adapt_at_batch_matches_single(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_ADAPT_AT}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases, 1])
        query_index, case_index = _random_pairs(rng, len(s.states), s.n_cases)
        states, actions = _readonly(s.states[query_index]), _readonly(s.actions[query_index])
        call = f"adapt_at(case_base, {len(case_index)} cases, one state and action per case)"
        batch = _call(
            rule, call, s.label(), strategy.adapt_at, s.case_base, case_index, states, actions
        )
        _check_array(rule, call, batch, np.floating, (len(case_index), s.state_dim), s.label())
        offsets = _segments(query_index, len(s.states))
        for q in range(len(s.states)):
            cases = case_index[offsets[q] : offsets[q + 1]]
            call = f"adapt_at(case_base, {len(cases)} cases, states[{q}], actions[{q}])"
            single = _call(
                rule,
                call,
                s.label(),
                strategy.adapt_at,
                s.case_base,
                cases,
                s.states[q],
                s.actions[q],
            )
            got = batch[offsets[q] : offsets[q + 1]]
            what = f"query {q}, one state and action per case against {call}"
            _check_close(rule, what, got, single, s.label())


_SHOULD_RETAIN = "should_retain must return a bool, the same for the same experience"


def _check_should_retain_output(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SHOULD_RETAIN}"
    for strategy, s in _settings(cls, random_state):
        rng = np.random.default_rng([random_state, s.state_dim, s.action_dim, s.n_cases])
        for q in range(0, len(s.states), 4):
            size = int(rng.integers(0, 6))
            reused = np.sort(rng.choice(s.n_cases, size=size, replace=False)).astype(np.intp)
            delta = _readonly(rng.normal(0.0, 0.001, s.state_dim))
            predicted = s.case_base.deltas[reused]
            args = (s.case_base, reused, s.states[q], delta, predicted)
            call = f"should_retain(case_base, {size} reused cases, states[{q}], ...)"
            first = _call(rule, call, s.label(), strategy.should_retain, *args)
            assert isinstance(first, bool | np.bool_), (
                f"{rule}; {call} returned {_describe(first)} {s.label()}"
            )
            again = _call(rule, call, s.label(), strategy.should_retain, *args)
            assert bool(again) == bool(first), (
                f"{rule}; {call} returned {first}, then {again} {s.label()}"
            )


_SCORER_FIT = (
    "fit(states, lengths, rng) must return self, and log_likelihood one float per candidate, "
    "not NaN or +inf"
)


_SCORER_SEED = "fit must give one fitted scorer for one seed (equal log-likelihoods)"


_SCORER_BATCH = (
    "log_likelihood(states, candidates, query_index) must equal log_likelihood(states[q:q+1], "
    "candidates of q) query by query"
)


def _scoring_data(
    rng: np.random.Generator, state_dim: int, action_dim: int
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Observed states and lengths, query states, their candidates and query_index."""
    episodes = _random_trajectories(rng, state_dim, action_dim)
    observed = _readonly(np.concatenate([e.states for e in episodes]))
    lengths = np.array([len(e.states) for e in episodes])
    rows = rng.integers(len(observed), size=40)
    states = _readonly(observed[rows] + rng.normal(0.0, 0.0005, (40, state_dim)))
    counts = rng.integers(0, 7, size=40)
    counts[0] = 5
    query_index = np.repeat(np.arange(40, dtype=np.intp), counts)
    candidates = states[query_index] + rng.normal(0.0, 0.002, (len(query_index), state_dim))
    return observed, lengths, states, _readonly(candidates), query_index


def _fitted(
    rule: str, where: str, cls: type[Strategy], observed: NDArray, lengths: NDArray, seed: int
) -> Strategy:
    scorer = cls()
    call = f"fit(states of shape {observed.shape}, lengths, rng)"
    rng = np.random.default_rng(seed)
    fitted = _call(rule, call, where, scorer.fit, observed, lengths, rng)
    assert fitted is scorer, f"{rule}; {call} returned {_describe(fitted)}, not self {where}"
    return scorer


def _check_scorer_fit(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SCORER_FIT}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        observed, lengths, states, candidates, _ = _scoring_data(rng, state_dim, action_dim)
        where = f"[state_dim={state_dim}, action_dim={action_dim}, random_state={random_state}]"
        scorer = _fitted(rule, where, cls, observed, lengths, random_state)
        for n in (5, 1):
            call = f"log_likelihood(states[:1], {n} candidates)"
            ll = _call(rule, call, where, scorer.log_likelihood, states[:1], candidates[:n])
            _check_array(rule, call, ll, np.floating, (n,), where)
            assert not (np.isnan(ll) | (ll == np.inf)).any(), f"{rule}; {call} gave {ll} {where}"


def _check_scorer_fit_reproducible(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SCORER_SEED}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        observed, lengths, states, candidates, _ = _scoring_data(rng, state_dim, action_dim)
        where = f"[state_dim={state_dim}, action_dim={action_dim}, random_state={random_state}]"
        scores = []
        for _ in range(2):
            scorer = _fitted(rule, where, cls, observed, lengths, random_state)
            call = "log_likelihood(states[:1], candidates)"
            scores.append(
                _call(rule, call, where, scorer.log_likelihood, states[:1], candidates[:5])
            )
        _check_close(rule, "two fits with generators of one seed", scores[1], scores[0], where)


def _check_log_likelihood_batch(cls: type[Strategy], random_state: int) -> None:
    rule = f"{cls.__name__}: {_SCORER_BATCH}"
    for state_dim, action_dim in _accepted_dims(cls):
        rng = np.random.default_rng([random_state, state_dim, action_dim])
        observed, lengths, states, candidates, query_index = _scoring_data(
            rng, state_dim, action_dim
        )
        where = (
            f"[state_dim={state_dim}, action_dim={action_dim}, {len(states)} queries, "
            f"{len(candidates)} candidates, random_state={random_state}]"
        )
        scorer = _fitted(rule, where, cls, observed, lengths, random_state)
        call = f"log_likelihood(states, candidates, query_index) of {len(states)} queries"
        batch = _call(rule, call, where, scorer.log_likelihood, states, candidates, query_index)
        _check_array(rule, call, batch, np.floating, (len(candidates),), where)
        offsets = _segments(query_index, len(states))
        for q in range(len(states)):
            rows = slice(offsets[q], offsets[q + 1])
            if rows.start == rows.stop:
                continue
            call = f"log_likelihood(states[{q}:{q + 1}], its {rows.stop - rows.start} candidates)"
            single = _call(
                rule, call, where, scorer.log_likelihood, states[q : q + 1], candidates[rows]
            )
            _check_close(rule, f"query {q}, batch against {call}", batch[rows], single, where)
        rows = slice(offsets[0], offsets[1])
        zeros = np.zeros(rows.stop, dtype=np.intp)
        call = "log_likelihood(states[:1], candidates of query 0, query_index of zeros)"
        explicit = _call(
            rule, call, where, scorer.log_likelihood, states[:1], candidates[rows], zeros
        )
        _check_close(rule, f"{call} against query_index=None", explicit, batch[rows], where)


def _random_trajectories(
    rng: np.random.Generator,
    state_dim: int,
    action_dim: int,
    n_episodes: int = 4,
    n_steps: int = 25,
) -> list[Trajectory]:
    """Episodes that retrace one noisy plan from nearby starts, steps of about 1 mm."""
    from casml.learner.trajectory import Trajectory

    mixing = rng.normal(0.0, 1.0, (action_dim, state_dim)) / np.sqrt(action_dim * state_dim)
    plan = rng.normal(0.0, 0.001, (n_steps, action_dim))
    episodes = []
    for _ in range(n_episodes):
        actions = plan * (1.0 + rng.normal(0.0, 0.05, (n_steps, 1)))
        actions += rng.normal(0.0, 0.00005, actions.shape)
        deltas = actions @ mixing + rng.normal(0.0, 0.00002, (n_steps, state_dim))
        start = rng.normal(0.0, 0.0002, state_dim)
        states = start + np.vstack([np.zeros(state_dim), np.cumsum(deltas, axis=0)])
        episodes.append(Trajectory(states, actions))
    return episodes
