"""Policy objects: an open-loop action sequence, a function of the state, and the
uniform random policy of any backend's action box.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casml.learner.trajectory import as_finite_array
from casml.utils.validation import check_generator

if TYPE_CHECKING:
    from casml.learner.protocols import Policy, SpaceInfo

__all__ = ["ActionSequence", "FunctionPolicy", "as_policy", "random_policy"]


def _check_n_steps(n_steps: object, name: str = "n_steps") -> int:
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
        raise ValueError(f"{name} must be an int >= 1, got {n_steps!r}")
    return int(n_steps)


class ActionSequence:
    """A fixed, open-loop action sequence as a :class:`~casml.Policy`.

    ``act(state, t, rng)`` returns ``actions[t]`` whatever the state; the
    generator is not used.  Rollouts and approximations recognise an
    ``ActionSequence`` and run its array directly, so passing
    ``ActionSequence(actions)`` or ``actions`` gives the same trajectories,
    bit for bit.

    Parameters
    ----------
    actions : array-like of shape (n_steps, action_dim)
        Finite actions, at least one; stored as a read-only float64 copy.

    Attributes
    ----------
    actions : ndarray of shape (n_steps, action_dim)
        The sequence (read-only).
    action_dim : int
        Length of an action vector.
    n_steps : int
        Number of actions.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.policies.objects import ActionSequence
    >>> policy = ActionSequence([[0.001, 0.0], [0.0, 0.002]])
    >>> policy.act(np.zeros(7), 1, np.random.default_rng(0))
    array([0.   , 0.002])
    """

    def __init__(self, actions: ArrayLike) -> None:
        array = as_finite_array(actions, "actions", 2).copy()
        if array.shape[0] < 1:
            raise ValueError(f"actions must hold at least one step, got shape {array.shape}")
        array.setflags(write=False)
        self.actions = array
        self.action_dim = int(array.shape[1])
        self.n_steps = int(array.shape[0])

    def reset(self) -> None:
        """Start an episode (nothing to reset: the sequence is fixed)."""

    def act(self, state: NDArray, t: int, rng: np.random.Generator) -> NDArray:
        """The ``t``-th action of the sequence.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            Ignored (open loop).
        t : int
            Step index, ``0 <= t < n_steps``.
        rng : numpy.random.Generator
            Ignored.

        Returns
        -------
        ndarray of shape (action_dim,)
            ``actions[t]``, read-only.

        Raises
        ------
        IndexError
            For ``t`` outside the sequence.
        """
        if not 0 <= t < len(self.actions):
            raise IndexError(f"step {t} is outside the {len(self.actions)}-step action sequence")
        return self.actions[t]

    def __len__(self) -> int:
        return len(self.actions)

    def __repr__(self) -> str:
        return f"ActionSequence(n_steps={len(self.actions)}, action_dim={self.action_dim})"


class FunctionPolicy:
    """A closed-loop :class:`~casml.Policy` from a callable ``fn(state, t, rng) -> action``.

    Parameters
    ----------
    fn : callable
        ``fn(state, t, rng)`` returns the action at step ``t`` in ``state``
        (array-like of shape (action_dim,)); it draws any randomness from
        ``rng``.
    action_dim : int
        Length of an action vector, >= 1.
    n_steps : int or None, default=None
        Episode length; None: the caller (or the trajectory source) decides.
    reset : callable or None, default=None
        Called with no argument at each episode start (to clear the state a
        stateful ``fn`` keeps); None: nothing to reset.

    Attributes
    ----------
    action_dim : int
        Length of an action vector.
    n_steps : int or None
        Episode length, or None.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.policies.objects import FunctionPolicy
    >>> target = np.array([0.2, 0.1, 0.1])
    >>> towards = FunctionPolicy(lambda s, t, rng: 0.1 * (target - s), action_dim=3, n_steps=50)
    >>> towards.act(np.zeros(3), 0, np.random.default_rng(0))
    array([0.02, 0.01, 0.01])
    """

    def __init__(
        self,
        fn: Callable[[NDArray, int, np.random.Generator], ArrayLike],
        action_dim: int,
        *,
        n_steps: int | None = None,
        reset: Callable[[], object] | None = None,
    ) -> None:
        if not callable(fn):
            raise ValueError(f"fn must be callable, got {type(fn).__name__}")
        if reset is not None and not callable(reset):
            raise ValueError(f"reset must be callable or None, got {type(reset).__name__}")
        self.fn = fn
        self.action_dim = _check_n_steps(action_dim, "action_dim")
        self.n_steps = None if n_steps is None else _check_n_steps(n_steps)
        self._reset = reset

    def reset(self) -> None:
        """Start an episode: call the ``reset`` callable, if any."""
        if self._reset is not None:
            self._reset()

    def act(self, state: NDArray, t: int, rng: np.random.Generator) -> NDArray:
        """Call ``fn`` and check its action.

        Parameters
        ----------
        state : ndarray of shape (state_dim,)
            The current state.
        t : int
            Step index, from 0.
        rng : numpy.random.Generator
            Passed to ``fn``.

        Returns
        -------
        ndarray of shape (action_dim,)
            The action, float64.

        Raises
        ------
        ValueError
            If ``fn`` returns anything but a finite array of shape (action_dim,).
        """
        action = self.fn(state, t, rng)
        try:
            return as_finite_array(action, "action", 1, self.action_dim)
        except ValueError as exc:
            raise ValueError(f"{self!r} at step {t}: {exc}") from None

    def __repr__(self) -> str:
        name = getattr(self.fn, "__qualname__", type(self.fn).__name__)
        return f"FunctionPolicy({name}, action_dim={self.action_dim}, n_steps={self.n_steps})"


def as_policy(policy: Policy | ArrayLike) -> Policy:
    """A :class:`~casml.Policy` as it is, an action array as an :class:`ActionSequence`.

    Parameters
    ----------
    policy : Policy or array-like of shape (n_steps, action_dim)
        A policy object or a fixed action sequence.

    Returns
    -------
    Policy
        ``policy`` itself, or ``ActionSequence(policy)``.

    Raises
    ------
    ValueError
        For something that is neither a policy nor a finite 2-D action array.
    """
    from casml.learner.protocols import Policy

    if isinstance(policy, Policy):
        return policy
    if callable(policy):
        raise ValueError(
            f"a callable is not a policy: wrap it, FunctionPolicy(fn, action_dim=...) "
            f"(got {policy!r})"
        )
    return ActionSequence(policy)  # type: ignore[arg-type]


def random_policy(
    space: SpaceInfo | tuple[ArrayLike, ArrayLike],
    n_steps: int,
    rng: np.random.Generator,
    *,
    smoothness: float = 0.0,
) -> NDArray:
    """A random action sequence inside an action box, for any number of dimensions.

    Every action lies in ``[low, high]`` on every axis, and each axis is
    uniform there at every step.  ``smoothness`` correlates consecutive
    actions: each axis is ``low + (high - low) Φ(z_t)``, with ``Φ`` the
    standard normal CDF and ``z_t`` a stationary AR(1) process
    ``z_t = smoothness · z_{t-1} + sqrt(1 - smoothness²) · ξ_t`` of unit
    variance (``ξ_t ~ N(0, 1)``); ``smoothness=0`` gives independent uniform
    actions, 0.9 actions that drift over about ten steps.

    Parameters
    ----------
    space : SpaceInfo or (low, high)
        The action bounds: a :class:`~casml.learner.protocols.SpaceInfo`'s
        ``action_low``/``action_high`` (``backend.metadata``), or two
        array-likes of shape (action_dim,); every bound finite.
    n_steps : int
        Length of the sequence, >= 1.
    rng : numpy.random.Generator
        Source of every draw; one seed, one sequence.
    smoothness : float, default=0.0
        Correlation of consecutive draws per axis, in [0, 1).

    Returns
    -------
    ndarray of shape (n_steps, action_dim)
        The actions, in the bounds' units.

    Raises
    ------
    ValueError
        For an infinite or NaN bound (naming the axis), ``low > high``, a bad
        ``n_steps`` or ``smoothness``.

    See Also
    --------
    smooth_random : The Nao arm's thumb-stick-like random policies.

    Examples
    --------
    >>> import numpy as np
    >>> from casml.policies.objects import random_policy
    >>> actions = random_policy(([-2.0], [2.0]), 200, np.random.default_rng(0), smoothness=0.9)
    >>> actions.shape, bool(np.abs(actions).max() <= 2.0)
    ((200, 1), True)
    """
    from scipy.special import ndtr

    names: Sequence[str] | None = None
    if isinstance(space, tuple | list):
        if len(space) != 2:
            raise ValueError(f"space must be a SpaceInfo or a (low, high) pair, got {space!r}")
        low = as_finite_array(space[0], "low", 1)
        high = as_finite_array(space[1], "high", 1, len(low))
    else:
        names = space.action_names
        low, high = space.action_bounds
        unbounded = [
            f"{n} [{lo}, {hi}]"
            for n, lo, hi in zip(names, low, high, strict=True)
            if not (math.isfinite(lo) and math.isfinite(hi))
        ]
        if unbounded:
            raise ValueError(
                "random_policy needs finite action bounds; unbounded: "
                + ", ".join(unbounded)
                + "; pass (low, high) instead"
            )
    if (low > high).any():
        raise ValueError(f"low must be <= high on every axis, got low={low}, high={high}")
    n_steps = _check_n_steps(n_steps)
    check_generator(rng)
    if isinstance(smoothness, bool) or not (
        isinstance(smoothness, int | float) and 0.0 <= smoothness < 1.0
    ):
        raise ValueError(f"smoothness must be a number in [0, 1), got {smoothness!r}")
    z = rng.standard_normal((n_steps, len(low)))
    if smoothness > 0.0:
        z[1:] *= math.sqrt(1.0 - smoothness**2)
        for t in range(1, n_steps):  # AR(1): z_t = rho z_{t-1} + sqrt(1 - rho^2) xi_t
            z[t] += smoothness * z[t - 1]
    return np.clip(low + (high - low) * ndtr(z), low, high)
