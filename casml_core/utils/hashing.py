"""Content hashes of configs, arrays and records (SHA-256 of a canonical form).

What decides whether a finished unit may be reused: the hash of the config
sections that determine its results, and each record's own digest.  A leaf
module: it imports nothing of casml.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["HASHES", "array_digest", "config_hash", "diff_keys", "record_digest"]

HASHES = "hashes"
"""The record key of a unit's content hashes (:func:`record_digest`, :func:`array_digest`)."""


def config_hash(config: Mapping[str, Any], arrays: Iterable[NDArray] = ()) -> str:
    """A stable digest of everything that determines a run's results.

    Parameters
    ----------
    config : mapping
        The result-relevant part of the resolved config (JSON-able).
    arrays : iterable of ndarray
        Inputs not spelled out in the config, e.g. the actions of the
        policies read from files; hashed by dtype, shape and bytes.

    Returns
    -------
    str
        16 hexadecimal digits of SHA-256.
    """
    digest = hashlib.sha256(json.dumps(config, sort_keys=True, allow_nan=False).encode())
    for array in arrays:
        a = np.ascontiguousarray(array)
        digest.update(f"{a.dtype.str}{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()[:16]


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: value}


def diff_keys(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Dotted paths whose values differ between two nested mappings, sorted.

    Explains why a stored run's config hash differs from the current one.

    Parameters
    ----------
    old, new : mapping
        Nested mappings, e.g. the stored and the current resolved config.

    Returns
    -------
    list of str
        Leaf paths such as ``"model.retrieval.radius"`` that differ, or exist
        in only one of the mappings.
    """
    a, b = _flatten(old), _flatten(new)
    return sorted(k for k in a.keys() | b.keys() if a.get(k, object()) != b.get(k, object()))


def array_digest(array: NDArray) -> str:
    """The SHA-256 of an array's dtype, shape and bytes (C order).

    Parameters
    ----------
    array : ndarray

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    a = np.asarray(array)
    digest = hashlib.sha256(f"{a.dtype.descr}{a.shape}".encode())
    digest.update(a.tobytes())
    return digest.hexdigest()


def _canonical(value: Any) -> bytes:
    return json.dumps(
        value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    ).encode()


def record_digest(record: Mapping[str, Any]) -> str:
    """The SHA-256 of a unit record's canonical JSON, without its ``hashes`` key.

    Canonical: keys sorted, no whitespace, ASCII, no NaN; a record read back
    from its file has the digest it was written with.

    Parameters
    ----------
    record : mapping
        JSON-able.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    return hashlib.sha256(_canonical({k: v for k, v in record.items() if k != HASHES})).hexdigest()
