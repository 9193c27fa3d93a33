"""The conformance suite of policies: :func:`check_policy`."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.protocols import Policy

if TYPE_CHECKING:
    from casml.testing.base import Check

from casml.testing.models import _check_instance

__all__ = ["check_policy"]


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
    from casml.policies.objects import ActionSequence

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
