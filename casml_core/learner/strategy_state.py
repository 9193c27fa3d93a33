"""A strategy's fitted state for a saved model: ``get_state()``, checked.

A strategy owns its fitted state through ``get_state() -> (meta, arrays)``
(a JSON-able dict and a dict of arrays) and ``set_state(meta, arrays)``;
without them it is saved by its config alone when it holds nothing else.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import ModelFileError

if TYPE_CHECKING:
    pass

__all__ = ["strategy_state"]


# --------------------------------------------------------------------------- strategies
def strategy_state(strategy: Any, kind: str) -> tuple[dict[str, Any], dict[str, NDArray]] | None:
    """A strategy's fitted state for a saved model, or None when it has none.

    Parameters
    ----------
    strategy : casml.learner.strategies.Strategy
        A strategy of a fitted model.
    kind : str
        Its kind (``"retrieval"``, ...), for the messages.

    Returns
    -------
    (dict, dict of str to ndarray) or None
        What its ``get_state()`` returns; None for a strategy without
        ``get_state`` that holds nothing but its ``params`` or declares
        ``stateless = True``.

    Raises
    ------
    casml.ModelFileError
        (field ``kind``) for a strategy with other attributes and no
        ``get_state``, or a ``get_state`` that returns something else than
        a JSON-able dict and a dict of numeric arrays.
    """
    cls = type(strategy)
    label = (
        f"{kind} strategy {getattr(strategy, 'name', '?')!r} ({cls.__module__}.{cls.__qualname__})"
    )
    get_state = getattr(strategy, "get_state", None)
    if get_state is None:
        if getattr(cls, "stateless", False) is True:
            return None
        extra = sorted(set(vars(strategy)) - {"params"})
        if not extra:
            return None
        raise ModelFileError(
            "(model)",
            kind,
            f"cannot save the {label}: it holds state ({', '.join(extra)}) but has no "
            "get_state()/set_state() methods; add them, or declare 'stateless = True' on the "
            "class if that state is rebuilt on demand (docs/plugins.md, Strategy contracts)",
        )
    result = get_state()
    if not (
        isinstance(result, tuple)
        and len(result) == 2
        and isinstance(result[0], dict)
        and isinstance(result[1], dict)
    ):
        raise ModelFileError(
            "(model)", kind, f"{label}.get_state() must return (dict, dict of ndarray)"
        )
    meta, arrays = result
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(
            "(model)", kind, f"{label}.get_state() returned a meta dict that is not JSON: {exc}"
        ) from None
    checked = {}
    for name, value in arrays.items():
        array = np.asarray(value)
        if not isinstance(name, str) or not name or array.dtype.hasobject:
            raise ModelFileError(
                "(model)",
                kind,
                f"{label}.get_state() returned array {name!r} of dtype {array.dtype}: arrays "
                "must have non-empty string names and numeric, boolean or string dtypes",
            )
        checked[name] = array
    return meta, checked
