"""The fixed sections of a run config: experiment, policies, logging, executor.

The ``model`` and ``backend`` sections depend on which strategies and
backends are registered; :mod:`casml.schemas.run` builds them from the plugin
manager.  Every model forbids unknown keys and says its units in the field
descriptions (states and distances in metres, durations in seconds).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

from casml.schemas.unions import tagged_union

__all__ = [
    "FIELD_ERROR",
    "ApproximationExperiment",
    "ExecutorConfig",
    "Experiment",
    "FilePolicy",
    "GeneralizationExperiment",
    "LoggingConfig",
    "PoliciesConfig",
    "PolicySpec",
    "RadiusSweepExperiment",
    "RandomPolicy",
    "RerunConfig",
    "ScriptedPolicy",
    "Section",
]

FIELD_ERROR = "casml_field_error"
"""pydantic error type raised by a model validator about one of its fields (``ctx["field"]``)."""


def field_error(field: str, message: str) -> PydanticCustomError:
    """An error a model validator raises about ``field`` (reported at ``<model path>.field``)."""
    return PydanticCustomError(FIELD_ERROR, "{message}", {"field": field, "message": message})


class Section(BaseModel):
    """Base of every config section: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


# -- experiment ----------------------------------------------------------------------------------

_MAX_ATTEMPTS = Field(
    10,
    ge=1,
    description="Attempts at approximating a policy before the approximation counts as a "
    "prediction failure (>= 1); failed attempts are counted (paper, Figure 5).",
)
_N_REFERENCE = Field(
    None,
    ge=1,
    description="Fresh simulator trajectories each approximation is compared with (>= 1); "
    "null: compare with the training trajectories.",
)


class ApproximationExperiment(Section):
    """Learn a policy's trajectories, approximate it, measure the error (paper, Figure 4)."""

    kind: Literal["approximation"] = Field(description="Experiment type: 'approximation'.")
    n_instances: int = Field(
        50, ge=1, description="Model instances, each trained on its own simulator samples (>= 1)."
    )
    n_train: int = Field(
        50, ge=1, description="Simulator trajectories of the policy each instance learns (>= 1)."
    )
    n_reference: int | None = _N_REFERENCE
    max_attempts: int = _MAX_ATTEMPTS


class RadiusSweepExperiment(Section):
    """The approximation experiment once per retrieval radius (paper, Figure 5)."""

    kind: Literal["radius_sweep"] = Field(description="Experiment type: 'radius_sweep'.")
    radii: list[Annotated[float, Field(gt=0, allow_inf_nan=False)]] = Field(
        min_length=1,
        description="Retrieval radii to sweep, metres (each > 0); each replaces "
        "model.retrieval.radius in turn.",
    )
    n_instances: int = Field(50, ge=1, description="Model instances per radius (>= 1).")
    n_train: int = Field(
        50, ge=1, description="Simulator trajectories of the policy each instance learns (>= 1)."
    )
    n_reference: int | None = _N_REFERENCE
    max_attempts: int = _MAX_ATTEMPTS


class GeneralizationExperiment(Section):
    """Learn several policies, approximate an unseen one (paper, Figures 6-7)."""

    kind: Literal["generalization"] = Field(description="Experiment type: 'generalization'.")
    n_approximations: int = Field(
        20, ge=1, description="Approximations of the unseen policy by the one model (>= 1)."
    )
    n_reference: int = Field(
        20, ge=1, description="Simulator trajectories of the unseen policy, the reference (>= 1)."
    )
    max_attempts: int = _MAX_ATTEMPTS


Experiment = tagged_union(
    "kind",
    "experiment kind",
    {
        "approximation": ApproximationExperiment,
        "radius_sweep": RadiusSweepExperiment,
        "generalization": GeneralizationExperiment,
    },
)
"""The ``experiment`` section: one of the three experiment kinds, chosen by ``kind``."""


# -- policies ------------------------------------------------------------------------------------


class ScriptedPolicy(Section):
    """A built-in scripted action sequence, by name (see ``casml.policies.SCRIPTED_POLICIES``)."""

    kind: Literal["scripted"] = Field(description="Policy source: 'scripted'.")
    name: str = Field(min_length=1, description="Name of the scripted policy.")

    @field_validator("name")
    @classmethod
    def _known_policy(cls, name: str) -> str:
        from casml.policies import SCRIPTED_POLICIES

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
        "read with casml.policies.load_actions.",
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
        return str(resolved.resolve())


class RandomPolicy(Section):
    """A smooth random action sequence (``casml.policies.smooth_random``)."""

    kind: Literal["random"] = Field(description="Policy source: 'random'.")
    n_steps: int = Field(ge=1, description="Number of actions (>= 1); each lasts one 20 ms cycle.")
    seed: int = Field(ge=0, description="Seed of the random sequence (>= 0).")
    max_step: float = Field(
        0.004, gt=0, allow_inf_nan=False, description="Largest action norm, metres (> 0)."
    )


PolicySpec = tagged_union(
    "kind",
    "policy kind",
    {"scripted": ScriptedPolicy, "file": FilePolicy, "random": RandomPolicy},
)
"""One policy: ``scripted``, ``file`` or ``random``, chosen by ``kind``."""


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

    enabled: bool = Field(True, description="Write a Rerun recording of the run.")
    path: str = Field(
        "recording.rrd",
        min_length=1,
        description="The .rrd recording, relative to the run's output folder.",
    )
    connect: str | None = Field(
        None,
        description="gRPC URL of a running Rerun viewer to stream to as well, e.g. "
        "rerun+http://127.0.0.1:9876/proxy; null: file only.",
    )


class LoggingConfig(Section):
    """What a run reports while it works."""

    rerun: RerunConfig = Field(default_factory=RerunConfig, description="Rerun recording.")
    progress: bool = Field(True, description="Show progress bars on standard error.")


class ExecutorConfig(Section):
    """How a run's work units are spread over processes."""

    backend: Literal["loky", "dask", "sequential"] = Field(
        "loky",
        description="joblib backend: 'loky' (local processes), 'dask' (a dask.distributed "
        "cluster) or 'sequential' (this process).",
    )
    n_jobs: int = Field(2, ge=1, description="Parallel workers (>= 1).")
    scheduler_address: str | None = Field(
        None,
        description="Address of the dask scheduler, e.g. tcp://127.0.0.1:8786; required when "
        "backend is 'dask'.",
    )

    @model_validator(mode="after")
    def _scheduler_for_dask(self) -> ExecutorConfig:
        if self.backend == "dask" and not self.scheduler_address:
            raise field_error(
                "scheduler_address", "required when executor.backend is 'dask', got none"
            )
        return self
