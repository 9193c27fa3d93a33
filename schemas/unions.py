"""Tagged unions whose errors read like config paths.

pydantic puts the tag of a discriminated union into an error's ``loc``
(``model.retrieval.radius.radius``).  The unions built here use tags of the
form ``"<field>=<value>"`` that :func:`is_tag` recognises, so the error
conversion in :mod:`casml.schemas.issues` can drop them and report
``model.retrieval.radius``; an unknown or missing tag raises the custom error
type :data:`UNKNOWN_CHOICE`, whose context lists the names that exist.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Union

from pydantic import BaseModel, Discriminator, GetJsonSchemaHandler, Tag
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema

__all__ = ["UNKNOWN_CHOICE", "is_tag", "tagged_union"]

UNKNOWN_CHOICE = "casml_unknown_choice"
"""pydantic error type of a section whose discriminating key is missing or unknown."""

_TAGS: set[str] = set()


def is_tag(part: object) -> bool:
    """True if a ``loc`` element is the tag of a union built by :func:`tagged_union`.

    Such tags (``"name=radius"``) are no config keys, so error paths drop them.

    Parameters
    ----------
    part : object
        One element of a pydantic error's ``loc``: a key (str), a list index
        (int) or a union tag.

    Returns
    -------
    bool
        Whether ``part`` is a tag of one of the unions built so far.
    """
    return isinstance(part, str) and part in _TAGS


def tagged_union(
    field: str, what: str, members: Mapping[str, type[BaseModel]], default: str | None = None
) -> Any:
    """An annotated union of ``members`` chosen by the value of key ``field``.

    Parameters
    ----------
    field : str
        The discriminating key, e.g. ``"name"`` or ``"kind"``.
    what : str
        What the choices are, for messages: ``"retrieval strategy"``.
    members : mapping of str to pydantic model class
        Choice value to the model that validates the section.
    default : str, optional
        The choice of a mapping without ``field`` (so ``--set
        model.scoring.n_states=5`` works on a config without a scoring
        section); without a default, ``field`` is required.

    Returns
    -------
    typing.Annotated
        A type to annotate a field with.
    """
    if not members:
        raise ValueError(f"a union of {what}s needs at least one member")
    tags = {value: f"{field}={value}" for value in members}
    _TAGS.update(tags.values())

    def pick(value: Any) -> str | None:
        if isinstance(value, Mapping):
            choice = value.get(field, default)
        elif isinstance(value, BaseModel):
            choice = getattr(value, field, None)
        else:
            return None
        return tags.get(choice) if isinstance(choice, str) else None

    choices = ", ".join(repr(value) for value in sorted(members))
    options = tuple(Annotated[model, Tag(tags[value])] for value, model in members.items())
    union = options[0] if len(options) == 1 else Union[options]  # noqa: UP007
    return Annotated[
        union,
        Discriminator(
            pick,
            custom_error_type=UNKNOWN_CHOICE,
            custom_error_message=f"unknown {what}",
            custom_error_context={
                "field": field,
                "what": what,
                "choices": choices,
            },
        ),
        _RequireTag(field, [value != default for value in members]),
    ]


class _RequireTag:
    """JSON Schema of a tagged union: ``field`` required in every member but the default.

    pydantic writes ``oneOf`` of the members, where a mapping without
    ``field`` matches every member whose ``field`` has a default (all of a
    strategy kind's sections), so ``{}`` matched none or several; validation
    instead picks the default member.  Requiring ``field`` in the others makes
    the schema accept exactly what validation accepts.
    """

    def __init__(self, field: str, required: list[bool]) -> None:
        self.field = field
        self.required = required

    def __get_pydantic_json_schema__(
        self, core_schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        schema = handler(core_schema)
        target = handler.resolve_ref_schema(schema)
        items = target.get("oneOf") or target.get("anyOf")
        if items is None:  # one member
            items = [target]
        if len(items) != len(self.required):
            return schema
        for item, required in zip(items, self.required, strict=True):
            if required:
                item["required"] = sorted({*item.get("required", ()), self.field})
        return schema
