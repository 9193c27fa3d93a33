"""Distances given in the data's own units: :data:`Distance` and its resolution.

Every distance the learner uses (a retrieval radius, retention's ``tau`` and
``sigma``, a revision's tolerances and merge radius) is a :data:`Distance`:

- a number: absolute, in state units (metres for the Nao arm), exactly as
  before relative distances existed;
- a :class:`RelativeDistance`, ``{relative: 0.5}`` or its string form
  ``"0.5 sd"``: a multiple of a spread measured on the data the model is
  fitted to.  ``of`` says which vectors are measured (default ``auto``: the
  ones the parameter compares, states for ``radius`` and ``tau``, state
  changes for ``sigma`` and the tolerances) and ``statistic`` how:

  * ``sd``: the root-mean-square distance of the vectors from their mean
    (the square root of the trace of their covariance; population, ddof 0),
    i.e. the standard deviation of a vector quantity;
  * ``nn``: the ``quantile`` (default the median) of each vector's distance
    to its nearest other vector.

  Strings: ``"0.5 sd"``, ``"0.5 sd(states)"``, ``"0.5 sd(state_changes)"``,
  ``"2 nn"``, ``"2 nn(states)"``, ``"2 nn(state_changes)"``.

:meth:`casml.CASML.fit` resolves every relative distance once, from all the
trajectories it is given (a retrieval radius in the scaled units of the
retrieval's ``state_scale``), before it learns any of them; the fitted model
keeps the resolved values (``distances_``) and strategies holding them, and a
saved model keeps both.  The resolution is deterministic: one data set, one
value.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    WithJsonSchema,
)

from casml.utils.validation import reject_non_number

__all__ = [
    "Distance",
    "FitData",
    "PositiveDistance",
    "RelativeDistance",
    "is_relative",
    "resolve_distance",
]

Basis = Literal["auto", "states", "state_changes"]
"""Which vectors a relative distance measures; ``auto``: those the parameter compares."""


def _a_number(value: Any) -> Any:
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, int | float | np.integer | np.floating
    ):
        raise ValueError(f"expected a number, got {value!r}")
    return value


_Number = Annotated[float, BeforeValidator(_a_number)]


class RelativeDistance(BaseModel):
    """A distance relative to the data: ``relative`` times a spread of ``of``.

    Parameters
    ----------
    relative : float
        The multiple, > 0.
    of : {"auto", "states", "state_changes"}, default="auto"
        The vectors measured: the observed states, their changes ``s' - s``,
        or (``auto``) whichever the parameter compares.
    statistic : {"sd", "nn"}, default="sd"
        ``sd``: the vectors' root-mean-square distance from their mean;
        ``nn``: the ``quantile`` of their nearest-neighbour distances.
    quantile : float, default=0.5
        The quantile of ``nn``, in (0, 1]; only with ``statistic: nn``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    relative: _Number = Field(gt=0, allow_inf_nan=False, description="The multiple (> 0).")
    of: Basis = Field(
        "auto",
        description="The vectors whose spread is the unit: 'states', 'state_changes' (s' - s) "
        "or 'auto', those the parameter compares.",
    )
    statistic: Literal["sd", "nn"] = Field(
        "sd",
        description="'sd': their root-mean-square distance from their mean (the standard "
        "deviation of a vector); 'nn': a quantile of their nearest-neighbour distances.",
    )
    quantile: _Number = Field(
        0.5,
        gt=0,
        le=1,
        allow_inf_nan=False,
        description="The quantile of the nearest-neighbour distances, in (0, 1] (statistic nn).",
    )

    def __str__(self) -> str:
        of = "" if self.of == "auto" else f"({self.of})"
        quantile = "" if self.quantile == 0.5 else f", quantile {self.quantile:g}"
        return f"{self.relative:g} {self.statistic}{of}{quantile}"


_STRING = re.compile(
    r"^\s*(?P<x>[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(?P<stat>sd|nn)"
    r"\s*(?:\(\s*(?P<of>states|state_changes)\s*\))?\s*$"
)
_EXPECTED = (
    "expected a number {bound} (absolute, in state units), a string such as '0.5 sd', '0.5 "
    "sd(states)', '0.5 sd(state_changes)' or '2 nn', or a mapping {relative: 0.5, of: "
    "auto|states|state_changes, statistic: sd|nn, quantile: 0.5}"
)


def _parse(value: Any, positive: bool) -> Any:
    """A ``mode="before"`` validator: a number is checked, a string or mapping made relative."""
    if isinstance(value, RelativeDistance):
        return value
    expected = _EXPECTED.replace("{bound}", "> 0" if positive else ">= 0")
    if isinstance(value, bool | np.bool_):
        reject_non_number(value, "a number", "float")  # the message of every number field
    if isinstance(value, int | float | np.integer | np.floating):
        number = float(value)
        if not math.isfinite(number) or number < 0 or (positive and number == 0):
            raise ValueError(expected)
        return number
    if isinstance(value, str):
        match = _STRING.match(value)
        if match is None:
            raise ValueError(expected)
        of = match["of"] or "auto"
        return RelativeDistance(relative=float(match["x"]), statistic=match["stat"], of=of)
    if isinstance(value, Mapping):
        return RelativeDistance.model_validate(dict(value))
    raise ValueError(f"{expected}; a {type(value).__name__} is none of these")


def _schema(bound: str) -> dict[str, Any]:
    return {
        "anyOf": [
            {"type": "number", bound: 0},
            {"type": "string", "pattern": _STRING.pattern},
            RelativeDistance.model_json_schema(),
        ]
    }


Distance = Annotated[
    float | RelativeDistance,
    BeforeValidator(lambda value: _parse(value, positive=False)),
    WithJsonSchema(_schema("minimum")),
]
"""A distance parameter: a number >= 0 (absolute, state units) or relative to the data."""

PositiveDistance = Annotated[
    float | RelativeDistance,
    BeforeValidator(lambda value: _parse(value, positive=True)),
    WithJsonSchema(_schema("exclusiveMinimum")),
]
""":data:`Distance` that must be > 0 (a retrieval radius)."""


def is_relative(value: object) -> bool:
    """Whether a parameter value is a :class:`RelativeDistance` (still to be resolved).

    Parameters
    ----------
    value : object
        A parameter's value.

    Returns
    -------
    bool
        True for a relative distance, False for a number (or anything else).
    """
    return isinstance(value, RelativeDistance)


@dataclass(frozen=True)
class FitData:
    """What the strategies are resolved from: all of one fit's data.

    Parameters
    ----------
    states : ndarray of shape (n_observations, state_dim)
        Every observed state (episodes concatenated).
    actions : ndarray of shape (n_experiences, action_dim)
        Every action.
    deltas : ndarray of shape (n_experiences, state_dim)
        Every observed state change ``s' - s``, row ``i`` that of ``actions[i]``.
    """

    states: NDArray
    actions: NDArray
    deltas: NDArray


def _spread(vectors: NDArray, statistic: str, quantile: float) -> float:
    if len(vectors) < 2:
        return 0.0
    if statistic == "sd":
        return float(math.sqrt(np.var(vectors, axis=0).sum()))
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(vectors).query(vectors, k=2)
    return float(np.quantile(distance[:, 1], quantile))


def resolve_distance(
    value: float | RelativeDistance,
    data: FitData,
    compares: Literal["states", "state_changes"],
    *,
    scale: NDArray | None = None,
) -> float:
    """The absolute value of a distance parameter on this data.

    Parameters
    ----------
    value : float or RelativeDistance
        The parameter; a float is returned as it is.
    data : FitData
        The fit's states and state changes.
    compares : {"states", "state_changes"}
        What the parameter compares (the basis of ``of: auto``).
    scale : ndarray of shape (state_dim,), optional
        A per-dimension divisor the parameter's distances are measured
        after (a retrieval's ``state_scale``); the vectors are divided by it
        first, so the value is in the scaled units.

    Returns
    -------
    float
        ``relative`` times the spread (>= 0; 0 when the vectors do not vary).
    """
    if not isinstance(value, RelativeDistance):
        return float(value)
    basis = compares if value.of == "auto" else value.of
    vectors = data.states if basis == "states" else data.deltas
    if scale is not None:
        vectors = vectors / scale
    return value.relative * _spread(vectors, value.statistic, value.quantile)
