"""The fixed sections of a run config: policies, logging, executor; shared field types.

The ``experiment``, ``model`` and ``backend`` sections depend on what is
registered (each experiment kind owns its section); :mod:`casml.schemas.run`
builds them from a registry.  Every model forbids unknown keys and says its units in the field
descriptions (states and distances in metres, durations in seconds).
"""

from __future__ import annotations

import types
import typing
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Annotated, Any, Literal, Union
from urllib.parse import urlsplit

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from casml.schemas.unions import tagged_union
from casml.utils.validation import SCALAR_ERRORS, reject_non_number

__all__ = [
    "FIELD_ERROR",
    "SCALAR_ERRORS",
    "ConfigBool",
    "ConfigFloat",
    "ConfigInt",
    "ConfigIntOrNone",
    "ExecutorConfig",
    "FilePolicy",
    "LoggingConfig",
    "PoliciesConfig",
    "PolicySpec",
    "RandomPolicy",
    "RerunConfig",
    "ScriptedPolicy",
    "Section",
    "UniformPolicy",
    "strict_scalars",
]

FIELD_ERROR = "casml_field_error"
"""pydantic error type raised by a model validator about one of its fields (``ctx["field"]``)."""


def field_error(field: str, message: str) -> PydanticCustomError:
    """An error a model validator raises about ``field`` (reported at ``<model path>.field``)."""
    return PydanticCustomError(FIELD_ERROR, "{message}", {"field": field, "message": message})


class Section(BaseModel):
    """Base of every config section: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


# -- scalars without coercion ----------------------------------------------------------------------


def _integer_only(value: Any) -> Any:
    reject_non_number(value, "an integer", "int")
    return value


def _number_only(value: Any) -> Any:
    reject_non_number(value, "a number", "float")
    return value


_INTEGER = BeforeValidator(_integer_only)
_NUMBER = BeforeValidator(_number_only)
_MARKERS: dict[type, Any] = {int: _INTEGER, float: _NUMBER, bool: Strict()}

ConfigInt = Annotated[int, _INTEGER]
"""An integer config value: a boolean or a string (``true``, ``'5'``) is an error, not 1 or 5.

A float with no fractional part (``2.0``) is still read as ``2``, as JSON
Schema's ``integer`` allows.
"""

ConfigIntOrNone = Annotated[int | None, _INTEGER]
""":data:`ConfigInt` or null."""

ConfigFloat = Annotated[float, _NUMBER]
"""A number config value: an int is fine, a boolean or a string (``'0.5'``) is an error."""

ConfigBool = Annotated[bool, Strict()]
"""A boolean config value: ``1`` or ``'yes'`` (quoted) is an error."""


def strict_scalars(annotation: Any) -> Any:
    """``annotation`` with every ``int``, ``float`` and ``bool`` in it made strict.

    pydantic's lax mode turns ``true`` into 1 and ``'5'`` into 5; a config
    value of the wrong type should be an error instead (see :data:`ConfigInt`,
    :data:`ConfigFloat`, :data:`ConfigBool`).  Only the scalars are made
    strict, so a ``tuple[float, ...]`` field still takes a YAML list; the
    check goes after a scalar's constraints, so the JSON Schema keeps them.

    Parameters
    ----------
    annotation : type or typing form
        A field's annotation, e.g. ``int``, ``float | None``,
        ``tuple[float, float]`` or ``list[Annotated[float, Field(gt=0)]]``.

    Returns
    -------
    type or typing form
        The same shape with strict scalars; ``annotation`` itself when it
        holds none (``str``, a ``Literal``, a model class).
    """
    if isinstance(annotation, type) and annotation in _MARKERS:
        return Annotated[annotation, _MARKERS[annotation]]
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is None or not args or origin is Literal:
        return annotation
    if origin is Annotated:
        inner, metadata = args[0], args[1:]
        if isinstance(inner, type) and inner in _MARKERS:
            return Annotated[(inner, *metadata, _MARKERS[inner])]
        strict = strict_scalars(inner)
        return annotation if strict is inner else Annotated[(strict, *metadata)]
    if origin is Union or origin is types.UnionType:
        members = [a for a in args if a is not type(None)]
        if len(members) == 1 and isinstance(members[0], type) and members[0] in _MARKERS:
            # on the whole union: the field's constraints then reach the scalar's schema
            return Annotated[annotation, _MARKERS[members[0]]]
    new = tuple(a if a is Ellipsis else strict_scalars(a) for a in args)
    if all(n is a for n, a in zip(new, args, strict=True)):
        return annotation
    if origin is Union or origin is types.UnionType:
        return Union[new]  # noqa: UP007
    if origin in (list, tuple, set, frozenset, dict):
        return origin[new]
    return annotation


# -- policies ------------------------------------------------------------------------------------


class ScriptedPolicy(Section):
    """A built-in scripted action sequence, by name (see ``casml.policies.SCRIPTED_POLICIES``)."""

    kind: Literal["scripted"] = Field(description="Policy source: 'scripted'.")
    name: str = Field(min_length=1, description="Name of the scripted policy.")

    @field_validator("name")
    @classmethod
    def _known_policy(cls, name: str) -> str:
        from casml.policies.nao import SCRIPTED_POLICIES

        if name not in SCRIPTED_POLICIES:
            known = ", ".join(repr(n) for n in sorted(SCRIPTED_POLICIES))
            raise PydanticCustomError(
                "unknown_policy",
                "unknown scripted policy {name}; scripted policies: {known}",
                {"name": repr(name), "known": known},
            )
        return name


class FilePolicy(Section):
    """An action sequence read from a file (one action per row, metres)."""

    kind: Literal["file"] = Field(description="Policy source: 'file'.")
    path: str = Field(
        min_length=1,
        description="File of actions (metres), relative to the config file; "
        "read with casml.policies.load_actions (when the config is validated, too).",
    )

    @field_validator("path")
    @classmethod
    def _resolve(cls, path: str, info: ValidationInfo) -> str:
        base = (info.context or {}).get("base_dir")
        resolved = Path(path).expanduser()
        if not resolved.is_absolute() and base is not None:
            resolved = Path(base) / resolved
        if not resolved.is_file():
            raise PydanticCustomError(
                "file_not_found",
                "no such file: {path} (relative paths are read from the config file's folder)",
                {"path": str(resolved)},
            )
        # read it now, with the loader the run uses: a file the run cannot use is a
        # config error here rather than a failed run later
        from casml.policies.files import load_actions

        try:
            load_actions(resolved.resolve())
        except (ValueError, OSError) as exc:
            raise PydanticCustomError(
                "policy_file_invalid", "unusable policy file: {problem}", {"problem": str(exc)}
            ) from None
        return str(resolved.resolve())


RANDOM_STEPS_LIMIT = 1_000_000
"""Upper bound of a random policy's ``n_steps``: its actions are made in memory at validation."""


class RandomPolicy(Section):
    """A smooth random action sequence (``casml.policies.smooth_random``)."""

    kind: Literal["random"] = Field(description="Policy source: 'random'.")
    n_steps: ConfigInt = Field(
        ge=1,
        le=RANDOM_STEPS_LIMIT,
        description="Number of actions (1 to 1,000,000); each lasts one 20 ms cycle "
        "(a million steps is 5.6 hours of operation).",
    )
    seed: ConfigInt = Field(ge=0, description="Seed of the random sequence (>= 0).")
    max_step: ConfigFloat = Field(
        0.004, gt=0, allow_inf_nan=False, description="Largest action norm, metres (> 0)."
    )
    workspace: Annotated[float | None, _NUMBER] = Field(
        0.04,
        gt=0,
        allow_inf_nan=False,
        description=(
            "Commanded displacement from the start, metres (> 0), at which the simulated "
            "operator steers back with a full stick deflection; null: no pull (a random walk "
            "that soon meets the arm's joint limits)."
        ),
    )


class UniformPolicy(Section):
    """Random actions inside the backend's action box, any number of dimensions.

    ``casml.policies.random_policy`` with the backend's ``action_low`` and
    ``action_high`` (its metadata): every axis uniform in its bounds at every
    step, consecutive steps correlated by ``smoothness``.  The backend must
    declare finite action bounds.
    """

    kind: Literal["uniform"] = Field(description="Policy source: 'uniform'.")
    n_steps: ConfigInt = Field(
        ge=1, le=1_000_000, description="Number of actions (1 to 1,000,000)."
    )
    seed: ConfigInt = Field(ge=0, description="Seed of the random sequence (>= 0).")
    smoothness: ConfigFloat = Field(
        0.0,
        ge=0,
        lt=1,
        allow_inf_nan=False,
        description="Correlation of consecutive actions per axis, in [0, 1): 0 independent "
        "draws, 0.9 actions that drift over about ten steps.",
    )


PolicySpec = tagged_union(
    "kind",
    "policy kind",
    {
        "scripted": ScriptedPolicy,
        "file": FilePolicy,
        "random": RandomPolicy,
        "uniform": UniformPolicy,
    },
)
"""One policy: ``scripted``, ``file``, ``random`` (the Nao arm's) or ``uniform``, by ``kind``."""


class PoliciesConfig(Section):
    """The policies a run learns and approximates."""

    policy: PolicySpec = Field(  # type: ignore[valid-type]
        description="The evaluated policy (approximation, radius_sweep); the unseen test "
        "policy (generalization)."
    )
    train: list[PolicySpec] = Field(  # type: ignore[valid-type]
        default_factory=list,
        description="Generalization only: the training policies, one simulator trajectory "
        "each (the paper uses 10).",
    )


# -- logging and execution -----------------------------------------------------------------------


class RerunConfig(Section):
    """Recording of trajectories, candidates, failures and metrics with the Rerun SDK."""

    enabled: ConfigBool = Field(True, description="Write a Rerun recording of the run.")
    path: str = Field(
        "recording.rrd",
        min_length=1,
        description="The .rrd recording: a relative path inside the run's output folder "
        "(no '..', not absolute), ending in .rrd.",
    )
    connect: str | None = Field(
        None,
        description="gRPC URL of a running Rerun viewer to stream to as well, e.g. "
        "rerun+http://127.0.0.1:9876/proxy; null: file only.",
    )
    max_trajectories: ConfigIntOrNone = Field(
        10,
        ge=1,
        description="With rollouts: lines, the most sampled (and reference) trajectories "
        "logged per work unit, the first of each unit's batch; null: all. Bounds the "
        "recording's size (fig5, 450 units of 50 rollouts: 125 MB with all). Metrics and "
        "files are unaffected.",
    )
    rollouts: Literal["band", "lines"] = Field(
        "band",
        description="How a unit's sampled (and reference) rollouts are drawn: band, their "
        "mean and the 5-95 % band of all of them per state dimension (the mean path and "
        "the arm along it in 3-D); lines, one line, 3-D strip and arm per rollout, up to "
        "max_trajectories.",
    )

    @field_validator("path")
    @classmethod
    def _inside_output(cls, path: str) -> str:
        """Keep the recording inside the output folder, clear of casml's other files."""
        return _check_recording_path(path)

    @field_validator("connect")
    @classmethod
    def _rerun_url(cls, url: str | None) -> str | None:
        """Refuse a URL the Rerun SDK cannot stream to, at validation, before any work."""
        if url is None:
            return url
        parts = urlsplit(url)
        if parts.scheme not in _RERUN_SCHEMES or not parts.hostname:
            schemes = ", ".join(f"{s}://" for s in _RERUN_SCHEMES)
            raise ValueError(
                "expected a Rerun gRPC URL such as rerun+http://127.0.0.1:9876/proxy "
                f"(scheme {schemes})"
            )
        return url


_RERUN_SCHEMES = ("rerun", "rerun+http", "rerun+https")


def _check_recording_path(path: str) -> str:
    """``path`` if it names an ``.rrd`` file inside the output folder, else a ``ValueError``.

    The recording is written with an atomic rename: a path outside the
    folder (absolute, ``~``, a ``..`` part) would replace any file there, and
    a name without ``.rrd`` could replace one of the run's own files
    (``run.json``, ``results.json``, a CSV).
    """
    inside = "expected a relative path inside the run's output folder, such as rerun/run.rrd"
    posix, windows = PurePosixPath(path), PureWindowsPath(path)
    if posix.is_absolute() or windows.is_absolute() or windows.drive:
        raise ValueError(f"{inside}; an absolute path would write outside it")
    if path.startswith("~"):
        raise ValueError(f"{inside}; a path in a home folder ('~') would write outside it")
    if ".." in posix.parts or ".." in windows.parts:
        raise ValueError(f"{inside}, without '..' parts, which would leave it")
    if posix.suffix != ".rrd":
        raise ValueError(
            "expected a file name ending in .rrd, such as recording.rrd, so that the "
            "recording cannot replace one of the run's own files (run.json, results.json, ...)"
        )
    return path


class LoggingConfig(Section):
    """What a run reports while it works."""

    rerun: RerunConfig = Field(default_factory=RerunConfig, description="Rerun recording.")
    progress: ConfigBool = Field(True, description="Show progress bars on standard error.")


N_JOBS_LIMIT = 1024
"""Upper bound of ``executor.n_jobs``: each loky worker is a process of this machine."""


class ExecutorConfig(Section):
    """How a run's work units are spread over processes."""

    backend: Literal["loky", "dask", "sequential"] = Field(
        "loky",
        description="joblib backend: 'loky' (local processes), 'dask' (a dask.distributed "
        "cluster) or 'sequential' (this process).",
    )
    n_jobs: ConfigInt = Field(
        2,
        le=N_JOBS_LIMIT,
        json_schema_extra={"minimum": -1, "not": {"const": 0}},
        description=f"Parallel workers (1 to {N_JOBS_LIMIT:,}), or -1 for one per CPU core "
        "(as joblib's n_jobs); no more are started than there are units to run.",
    )
    scheduler_address: str | None = Field(
        None,
        description="Address of the dask scheduler, e.g. tcp://127.0.0.1:8786; required when "
        "backend is 'dask'.",
    )

    @field_validator("n_jobs")
    @classmethod
    def _some_workers(cls, n_jobs: int) -> int:
        if n_jobs < 1 and n_jobs != -1:
            raise ValueError("not a number of workers")
        return n_jobs

    @model_validator(mode="after")
    def _scheduler_for_dask(self) -> ExecutorConfig:
        if self.backend == "dask" and not self.scheduler_address:
            raise field_error(
                "scheduler_address", "required when executor.backend is 'dask', got none"
            )
        return self
