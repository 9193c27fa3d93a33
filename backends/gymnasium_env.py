"""Any Gymnasium environment as a casml backend (``backend: {name: gymnasium, id: ...}``).

Observations are states and actions are actions: a registered environment
with ``Box`` observation and action spaces becomes a trajectory source for
every experiment kind, ``Pendulum-v1`` as much as MuJoCo's ``Reacher-v5``.

* **Seeding**: ``reset(seed=s)`` is ``env.reset(seed=s)``, so the first
  state equals Gymnasium's own for the same seed, bit for bit;
  ``reset(seed=None)`` is ``env.reset()``, which continues the environment's
  generator (casml's rule: an int reseeds, None keeps the generator).
* **Actions** are validated (shape, finite) and clipped to the action
  space's box, then rounded to its dtype; ``last_action`` and a rollout's
  trajectory hold the action as applied.
* **Episode ends**: a step that terminates or truncates (the environment's
  own end, or its time limit) sets ``done`` (:class:`~casml.backends.BaseBackend`);
  :func:`casml.rollout` ends the trajectory there, and ``step`` refuses to
  go on until the next ``reset``.  ``terminated``, ``truncated``,
  ``last_reward`` and ``last_info`` say how the last step went.
* **Metadata**: dimensions and bounds from the spaces (``±inf`` where the
  space is unbounded), names ``obs0, obs1, …`` and ``act0, …`` or, for the
  environments whose documentation names them (:data:`KNOWN_SPACES`), those
  names and units; ``action_is_displacement`` is False; ``step_seconds`` is
  the environment's ``dt`` when it has one.

Gymnasium is imported when a backend is built, never when casml or the
config schema is: without it, building one raises
:class:`casml.BackendUnavailable` naming ``pip install 'casml[gym]'``.

**Ids are data, never code.**  ``gymnasium.make("module:Env-v0")`` imports
``module`` first, so an id from a config could run any importable file
(``this:...``, a ``venv.__main__``, a ``.py`` in the working folder).  The
backend accepts registered ids only (those of Gymnasium and of the installed
packages that register environments on import of ``gymnasium``); an id of
the form ``module:Env`` is refused unless the module is listed in the
environment variable :data:`GYM_MODULES_ENV` (``CASML_GYM_MODULES``,
comma-separated), which a config cannot set (docs/security.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, field_validator

from casml.errors import BackendUnavailable
from casml.learner.protocols import SpaceInfo
from casml.utils.validation import reject_non_number

from .base import BaseBackend, BaseParams

__all__ = [
    "GYM_MODULES_ENV",
    "KNOWN_SPACES",
    "GymnasiumBackend",
    "GymnasiumParams",
    "SpaceNames",
    "check_env_id",
]

INSTALL_HINT = "pip install 'casml[gym]'"
"""How to install what this backend needs (Gymnasium with its MuJoCo environments)."""

GYM_MODULES_ENV = "CASML_GYM_MODULES"
"""The environment variable that lists, comma-separated, the modules an id may import.

``CASML_GYM_MODULES=my_envs`` lets ``backend.id: "my_envs:MyEnv-v0"`` import
``my_envs`` (which registers ``MyEnv-v0``); without it such an id is refused.
It is read from the process environment when a config is validated, so a
config (or ``--set``) cannot opt itself in.
"""


def check_env_id(env_id: str) -> str:
    """Refuse an id that would make ``gymnasium.make`` import a module nobody allowed.

    Parameters
    ----------
    env_id : str
        A Gymnasium id, ``"Pendulum-v1"`` or ``"module:Env-v0"``.

    Returns
    -------
    str
        ``env_id``, unchanged.

    Raises
    ------
    ValueError
        For ``"module:Env"`` whose module is not listed in ``CASML_GYM_MODULES``,
        naming the module and the variable.
    """
    module, sep, _ = env_id.partition(":")
    if not sep:
        return env_id
    allowed = {m.strip() for m in os.environ.get(GYM_MODULES_ENV, "").split(",") if m.strip()}
    if module not in allowed:
        raise ValueError(
            f"an id 'module:Env' makes gymnasium.make import the module {module!r}, and a config "
            "never imports code: use a registered id (e.g. 'Pendulum-v1'), or allow the "
            f"module with the environment variable {GYM_MODULES_ENV}={module} "
            "(docs/security.md)"
        )
    return env_id


@dataclass(frozen=True)
class SpaceNames:
    """Per-dimension names and units of an environment's documented spaces."""

    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    action_names: tuple[str, ...]
    action_units: tuple[str, ...]


_INVERTED_PENDULUM = SpaceNames(
    ("cart_x", "pole_angle", "cart_v", "pole_omega"),
    ("m", "rad", "m/s", "rad/s"),
    ("force",),
    ("N",),
)
_REACHER_STATE = (
    "cos_q0", "cos_q1", "sin_q0", "sin_q1", "target_x", "target_y",
    "q0_dot", "q1_dot", "tip_to_target_x", "tip_to_target_y",
)  # fmt: skip

KNOWN_SPACES: dict[str, SpaceNames] = {
    "Pendulum-v1": SpaceNames(
        ("cos_theta", "sin_theta", "theta_dot"), ("", "", "rad/s"), ("torque",), ("N m",)
    ),
    "MountainCarContinuous-v0": SpaceNames(("position", "velocity"), ("m", ""), ("force",), ("",)),
    "InvertedPendulum-v4": _INVERTED_PENDULUM,
    "InvertedPendulum-v5": _INVERTED_PENDULUM,
    "Reacher-v5": SpaceNames(
        _REACHER_STATE,
        ("", "", "", "", "m", "m", "rad/s", "rad/s", "m", "m"),
        ("torque0", "torque1"),
        ("N m", "N m"),
    ),
}
"""Names and units of the spaces of environments whose documentation gives them.

Keyed by environment id; used only when the dimensions match (``kwargs``
that change an observation fall back to ``obs0, obs1, …``).  Reacher-v5's
``tip_to_target`` is the fingertip's position minus the target's.
"""


class GymnasiumParams(BaseParams):
    """Parameters of :class:`GymnasiumBackend`: which environment, and how it is made."""

    id: str = Field(
        min_length=1,
        description="The registered Gymnasium environment id, e.g. 'Pendulum-v1' or "
        "'Reacher-v5'; its observation and action spaces must be Box spaces. An id "
        "'module:Env' (which imports the module) is refused unless the module is listed in "
        "the environment variable CASML_GYM_MODULES.",
    )
    kwargs: dict[str, Any] = Field(
        default_factory=dict,
        description="Keyword arguments of gymnasium.make, passed to the environment "
        "(default: none; e.g. {g: 9.81} for Pendulum-v1).",
    )
    max_episode_steps: int | None = Field(
        None,
        ge=1,
        le=1_000_000,
        description="Time limit of an episode, in steps, at most 1,000,000 (gymnasium.make's "
        "max_episode_steps); null: the environment's registered limit (Pendulum-v1: 200, "
        "Reacher-v5: 50). An episode also ends when the environment terminates it.",
    )

    @field_validator("id")
    @classmethod
    def _registered_form(cls, value: str) -> str:
        return check_env_id(value)

    @field_validator("max_episode_steps", mode="before")
    @classmethod
    def _integer_or_none(cls, value: Any) -> Any:
        if value is not None:
            reject_non_number(value, "an integer", "int")
        return value


def _import_gymnasium() -> Any:
    try:
        import gymnasium
    except ImportError as exc:
        raise BackendUnavailable(
            f"the 'gymnasium' backend needs Gymnasium: {INSTALL_HINT}"
        ) from exc
    return gymnasium


def _problem(field: str, message: str) -> ValueError:
    """A ``ValueError`` in :func:`~casml.backends.base.validate_params`' form."""
    return ValueError(f"invalid backend parameters:\n  backend.{field}: {message}")


def _space_kind(space: Any) -> str:
    """``Box`` for a Box, else the space itself (``Discrete(2)``)."""
    return type(space).__name__ if type(space).__name__ == "Box" else str(space)


class GymnasiumBackend(BaseBackend):
    """A registered Gymnasium environment with Box spaces, seen as a casml backend.

    Parameters
    ----------
    **params
        ``id`` (the environment id), ``kwargs`` (for ``gymnasium.make``) and
        ``max_episode_steps``; see :class:`GymnasiumParams`.

    Attributes
    ----------
    env : gymnasium.Env
        The environment, as ``gymnasium.make`` returned it (with its time
        limit and checks).
    state_dim, action_dim : int
        The flattened sizes of the observation and action spaces.
    step_seconds : float or None
        Simulated time of one step (the environment's ``dt``), None if unknown.
    max_episode_steps : int or None
        The time limit in force.
    terminated, truncated : bool
        How the last step ended, as Gymnasium reported it.
    last_reward : float or None
        The environment's reward for the last step (None after ``reset``).
    last_info : dict
        The environment's ``info`` of the last ``reset`` or ``step``.

    Raises
    ------
    casml.BackendUnavailable
        Without Gymnasium (or without MuJoCo for a MuJoCo environment),
        naming ``pip install 'casml[gym]'``.
    ValueError
        For an unknown environment id or unusable ``kwargs`` (naming
        ``backend.id`` or ``backend.kwargs``), or a space that is not a Box
        (naming ``backend.id`` and the space types).

    Examples
    --------
    >>> import casml
    >>> with casml.make_backend("gymnasium", id="Pendulum-v1") as pendulum:
    ...     s0 = pendulum.reset(seed=0)
    ...     s1 = pendulum.step([5.0])          # clipped to the action space: 2 N m
    ...     pendulum.last_action, pendulum.metadata.state_names
    (array([2.]), ('cos_theta', 'sin_theta', 'theta_dot'))
    """

    Params = GymnasiumParams
    action_is_displacement = False

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        p: GymnasiumParams = self.params  # type: ignore[assignment]
        gym = _import_gymnasium()
        self._gym_seed: int | None = None
        self.terminated = False
        self.truncated = False
        self.last_reward: float | None = None
        self.last_info: dict[str, Any] = {}
        extra = {} if p.max_episode_steps is None else {"max_episode_steps": p.max_episode_steps}
        try:
            env = gym.make(p.id, **extra, **p.kwargs)
        except gym.error.DependencyNotInstalled as exc:
            raise BackendUnavailable(
                f"the 'gymnasium' backend cannot make {p.id!r}: {exc}; {INSTALL_HINT}"
            ) from exc
        except gym.error.Error as exc:  # unknown id, namespace or version
            raise _problem("id", f"{exc} (got {p.id!r})") from None
        except TypeError as exc:  # a keyword the environment does not take
            raise _problem("kwargs", f"gymnasium.make({p.id!r}, ...) refused them: {exc}") from None
        self.env = env
        observation, action = env.observation_space, env.action_space
        box = gym.spaces.Box
        if not (isinstance(observation, box) and isinstance(action, box)) or not np.issubdtype(
            action.dtype, np.floating
        ):
            env.close()
            raise _problem(
                "id",
                f"{p.id!r} has a {_space_kind(observation)} observation space and a "
                f"{_space_kind(action)} action space; the gymnasium backend needs Box "
                "observation and action spaces (continuous actions)",
            )
        self.state_dim = int(np.prod(observation.shape))
        self.action_dim = int(np.prod(action.shape))
        self._action_shape = action.shape
        self._action_dtype = action.dtype
        self._action_low = np.asarray(action.low, dtype=np.float64).reshape(-1)
        self._action_high = np.asarray(action.high, dtype=np.float64).reshape(-1)
        dt = getattr(env.unwrapped, "dt", None)
        self.step_seconds = float(dt) if isinstance(dt, int | float) and dt > 0 else None
        spec = env.spec
        self.max_episode_steps = None if spec is None else spec.max_episode_steps

    # ------------------------------------------------------------------ spaces
    def _space_info(self) -> SpaceInfo:
        """The spaces' dimensions, bounds, and names from :data:`KNOWN_SPACES` when they fit.

        Returns
        -------
        SpaceInfo
        """
        observation = self.env.observation_space
        known = KNOWN_SPACES.get(self.params.id)  # type: ignore[attr-defined]
        if known is not None and (
            len(known.state_names) != self.state_dim or len(known.action_names) != self.action_dim
        ):
            known = None
        return SpaceInfo(
            state_dim=self.state_dim,
            action_dim=self.action_dim,
            state_names=known.state_names if known else _names("obs", self.state_dim),
            state_units=known.state_units if known else (),
            action_names=known.action_names if known else _names("act", self.action_dim),
            action_units=known.action_units if known else (),
            state_low=tuple(np.asarray(observation.low, dtype=np.float64).reshape(-1).tolist()),
            state_high=tuple(np.asarray(observation.high, dtype=np.float64).reshape(-1).tolist()),
            action_low=tuple(self._action_low.tolist()),
            action_high=tuple(self._action_high.tolist()),
            action_is_displacement=False,
        )

    # ------------------------------------------------------------------ episodes
    def reset(self, seed: int | None = None) -> NDArray:
        """Start an episode: ``env.reset(seed=seed)``.

        Parameters
        ----------
        seed : int or None
            An int reseeds the environment (the first state is Gymnasium's
            for that seed); None continues its generator.

        Returns
        -------
        ndarray of shape (state_dim,)
            The first observation, as float64.
        """
        self._gym_seed = None if seed is None else int(seed)  # checked by BaseBackend.reset
        return super().reset(seed)

    def _reset_sim(self, rng: np.random.Generator) -> NDArray:
        observation, info = self.env.reset(seed=self._gym_seed)
        self.terminated = self.truncated = False
        self.last_reward = None
        self.last_info = info
        return np.array(observation, dtype=np.float64).reshape(-1)

    def _clip_action(self, action: ArrayLike) -> NDArray:
        """Validate, clip to the action box, and round to the space's dtype (float64 out)."""
        array = super()._clip_action(action)
        clipped = np.clip(array, self._action_low, self._action_high)
        return clipped.astype(self._action_dtype).astype(np.float64)

    def _apply_action(self, action: NDArray) -> NDArray:
        command = action.astype(self._action_dtype).reshape(self._action_shape)
        observation, reward, terminated, truncated, info = self.env.step(command)
        self.terminated, self.truncated = bool(terminated), bool(truncated)
        self.last_reward = float(reward)
        self.last_info = info
        self.done = self.terminated or self.truncated
        return np.array(observation, dtype=np.float64).reshape(-1)

    def _close_sim(self) -> None:
        env = getattr(self, "env", None)
        if env is not None:
            env.close()

    def __repr__(self) -> str:
        return f"GymnasiumBackend(id={self.params.id!r})"  # type: ignore[attr-defined]


def _names(prefix: str, n: int) -> tuple[str, ...]:
    return tuple(f"{prefix}{i}" for i in range(n))
