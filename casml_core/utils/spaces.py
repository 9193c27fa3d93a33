"""Which state dimensions are a position in space, from a source's declared names and units.

The figures and the Rerun recording draw a 3-D view of exactly those.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["spatial_dims"]


def spatial_dims(
    state_names: Sequence[str],
    state_units: Sequence[str | None] | None = None,
    position_dims: Sequence[int] | None = None,
) -> tuple[int, int, int] | None:
    """The indices of the three position dimensions, or None when there are none.

    Parameters
    ----------
    state_names : sequence of str
        One name per state dimension.
    state_units : sequence of str or None, optional
        One unit per state dimension.
    position_dims : sequence of 3 int, optional
        The caller's choice, returned as given once checked.

    Returns
    -------
    tuple of 3 int or None
        ``position_dims`` if given; otherwise the indices of the dimensions
        named ``x``, ``y`` and ``z`` when all three exist and are in metres;
        otherwise None (no 3-D view).

    Raises
    ------
    ValueError
        If ``position_dims`` is not three distinct indices of state dimensions.
    """
    d = len(state_names)
    if position_dims is not None:
        dims = tuple(int(k) for k in position_dims)
        if len(dims) != 3 or len(set(dims)) != 3 or not all(0 <= k < d for k in dims):
            raise ValueError(
                f"position_dims must be three distinct indices in [0, {d}), got {position_dims!r}"
            )
        return dims[0], dims[1], dims[2]
    names = list(state_names)
    units = list(state_units) if state_units is not None else [None] * d
    if all(names.count(axis) == 1 for axis in "xyz"):
        x, y, z = (names.index(axis) for axis in "xyz")
        if all(units[k] == "m" for k in (x, y, z)):
            return x, y, z
    return None
