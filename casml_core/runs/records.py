"""The structure every unit record has, checked field by field before anything reads it.

A unit's ``.json`` carries a SHA-256 of itself, but anyone can recompute
that: the hash tells an accident (a truncated or half-edited file) from
the record that was written, not a forgery from the truth.  What the runner,
the reports, the figures and the hooks read of every record is therefore
checked as types, by :class:`UnitRecord` (pydantic, strict: ``"4"`` is no
count, ``true`` no number), and a record that fails is an unfinished unit,
recomputed, with the file named (:mod:`casml.runs.storage`).  Fields that one
experiment kind alone writes are that kind's to read.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    StrictInt,
    StrictStr,
    ValidationError,
)

__all__ = ["UnitRecord", "record_problem"]


def _number(value: Any) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError("expected a number")
    if not math.isfinite(value):
        raise ValueError("expected a finite number")
    return value


Number = Annotated[float, BeforeValidator(_number)]
"""A finite JSON number (an integer is a number; a string or a bool is not)."""


class Hashes(BaseModel):
    """The content hashes :meth:`casml.runs.storage.UnitStore.write` adds."""

    model_config = ConfigDict(extra="forbid")

    algorithm: StrictStr
    record: StrictStr
    arrays: dict[StrictStr, StrictStr]


class UnitRecord(BaseModel):
    """The fields of a unit record that code outside its experiment kind reads.

    Every kind's records have ``unit``, ``group``, ``complete``, ``metrics``
    and ``timings``; ``failures``, ``n_cases``, ``index``, ``kind``,
    ``space`` and ``metrics_absent`` are optional but typed when present.
    Other keys belong to the kind and pass unchecked.
    """

    model_config = ConfigDict(extra="allow")

    unit: StrictStr
    group: StrictStr
    complete: StrictBool
    metrics: dict[StrictStr, Number | None] | None
    timings: dict[StrictStr, Number]
    failures: StrictInt = Field(0, ge=0)
    n_cases: StrictInt | None = Field(None, ge=0)
    index: StrictInt = Field(0, ge=0)
    kind: StrictStr | None = None
    space: dict[StrictStr, Any] | None = None
    metrics_absent: dict[StrictStr, Any] = Field(default_factory=dict)
    config_hash: StrictStr | None = None
    hashes: Hashes | None = None


def record_problem(record: Any) -> str | None:
    """Why ``record`` is no unit record, naming the field, or None.

    Parameters
    ----------
    record : object
        A parsed ``units/<unit>.json``.

    Returns
    -------
    str or None
        ``is not a unit record (...)`` with the first problem's dotted field
        and value, or None for a record of the right structure.
    """
    if not isinstance(record, dict):
        return f"is not a unit record (a JSON {type(record).__name__}, not an object)"
    try:
        UnitRecord.model_validate(record)
    except ValidationError as exc:
        error = exc.errors()[0]
        field = ".".join(str(part) for part in error["loc"])
        if error["type"] == "missing":
            return f"is not a unit record (no {field!r})"
        message = str(error["ctx"]["error"]) if error["type"] == "value_error" else error["msg"]
        return (
            f"is not a unit record ({field!r} is {error.get('input')!r}: "
            f"{message[:1].lower()}{message[1:]})"
        )
    return None
