"""Policies: action sequences and closed-loop policies, files, scripted and random motions.

A policy follows :class:`casml.Policy` (``act(state, t, rng)``).  The
paper's policies are fixed action sequences, ndarrays of shape
``(n_steps, action_dim)``; :class:`ActionSequence` makes one a
:class:`~casml.Policy`, and every function that takes a policy
(:func:`casml.rollout`, :func:`casml.approximate`, ...) takes the array
itself too, with the very same result.  :class:`FunctionPolicy` wraps a
closed-loop callable.

For any robot: policy files with any number of columns, named by a header
row (:func:`load_actions`, :func:`save_actions`), and random sequences
within the action bounds of a :class:`~casml.learner.protocols.SpaceInfo`
(:func:`random_policy`).

For the Nao arm (3-D Cartesian displacements in metres, as in the paper,
where a policy was recorded from a gamepad: two thumb sticks give values in
[-1, 1] on three axes, scaled so that no displacement exceeds ``max_step``,
4 mm, on the Euclidean norm as the backends apply it): :func:`sticks_to_actions`,
:func:`scripted` and :func:`smooth_random`.

Simulator-agnostic: nothing here imports a simulator.
"""

from __future__ import annotations

from casml.policies.files import load_actions, save_actions
from casml.policies.nao import (
    NAO_ACTION_NAMES,
    SCRIPTED_POLICIES,
    scripted,
    smooth_random,
    sticks_to_actions,
)
from casml.policies.objects import ActionSequence, FunctionPolicy, as_policy, random_policy

__all__ = [
    "NAO_ACTION_NAMES",
    "SCRIPTED_POLICIES",
    "ActionSequence",
    "FunctionPolicy",
    "as_policy",
    "load_actions",
    "random_policy",
    "save_actions",
    "scripted",
    "smooth_random",
    "sticks_to_actions",
]
