"""Helpers the revision strategies share: checked saved arrays, row norms, block sizes."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

# (problem, case) pairs formed at once while measuring competence
_PAIR_BLOCK = 1 << 20


_NO_ROWS = np.empty(0, dtype=np.intp)


def _row_norms(x: NDArray) -> NDArray:
    """Euclidean norm of each row, shape (n,)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def _check_array(name: str, value: Any, shape: tuple[int, ...]) -> NDArray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    return array.copy()
