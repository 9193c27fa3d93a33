"""Checks of a source's declared spaces (:class:`casml.SpaceInfo`) and of states inside them."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    pass

__all__ = ["check_metadata", "check_states_in_bounds"]


_METADATA_FIELDS = (
    "state_dim",
    "action_dim",
    "state_names",
    "state_units",
    "action_names",
    "action_units",
    "state_low",
    "state_high",
    "action_low",
    "action_high",
    "action_is_displacement",
)


def check_metadata(
    metadata: Any, *, state_dim: int | None = None, action_dim: int | None = None
) -> None:
    """Check that space metadata is coherent, and of the given dimensions.

    The rules: every field of :class:`~casml.learner.protocols.SpaceInfo` exists;
    the dimensions are positive ints (equal to ``state_dim`` and
    ``action_dim`` when given); names, units and bounds have one entry per
    dimension; names are distinct non-empty str; units are str; bounds are
    numbers, never NaN, with ``low <= high``; ``action_is_displacement`` is a
    bool, and True only when ``action_dim == state_dim``.

    Parameters
    ----------
    metadata : SpaceInfo or object with its fields
        The metadata to check (``backend.metadata``, ``source.metadata``).
    state_dim : int or None, default=None
        The state dimension the owner declares, if any.
    action_dim : int or None, default=None
        The action dimension the owner declares, if any.

    Raises
    ------
    AssertionError
        Naming the first rule broken.
    """
    missing = [f for f in _METADATA_FIELDS if not hasattr(metadata, f)]
    assert not missing, f"metadata {type(metadata).__name__} lacks {', '.join(missing)}"
    dims = {"state": metadata.state_dim, "action": metadata.action_dim}
    for space, dim in dims.items():
        assert isinstance(dim, int | np.integer) and not isinstance(dim, bool) and dim > 0, (
            f"metadata.{space}_dim must be a positive int, got {dim!r}"
        )
    for space, declared in (("state", state_dim), ("action", action_dim)):
        assert declared is None or dims[space] == declared, (
            f"metadata.{space}_dim is {dims[space]}, but the owner's {space}_dim is {declared}"
        )
    for space, dim in dims.items():
        for part in ("names", "units", "low", "high"):
            value = getattr(metadata, f"{space}_{part}")
            assert len(value) == dim, (
                f"metadata.{space}_{part} has {len(value)} entries, {space}_dim is {dim}"
            )
        names = getattr(metadata, f"{space}_names")
        assert all(isinstance(n, str) and n.strip() for n in names), (
            f"metadata.{space}_names must be non-empty str, got {names!r}"
        )
        assert len({n.lower() for n in names}) == len(names), (
            f"metadata.{space}_names must be distinct (ignoring case), got {names!r}"
        )
        units = getattr(metadata, f"{space}_units")
        assert all(isinstance(u, str) for u in units), (
            f"metadata.{space}_units must be str, got {units!r}"
        )
        low = np.asarray(getattr(metadata, f"{space}_low"), dtype=float)
        high = np.asarray(getattr(metadata, f"{space}_high"), dtype=float)
        assert not (np.isnan(low).any() or np.isnan(high).any()), (
            f"metadata.{space}_low/high hold NaN (use ±inf for no bound)"
        )
        bad = [names[i] for i in np.flatnonzero(low > high)]
        assert not bad, f"metadata.{space}_low > {space}_high for {bad}"
    displacement = metadata.action_is_displacement
    assert isinstance(displacement, bool | np.bool_), (
        f"metadata.action_is_displacement must be a bool, got {displacement!r}"
    )
    assert not displacement or dims["state"] == dims["action"], (
        "metadata.action_is_displacement is True, but action_dim "
        f"{dims['action']} != state_dim {dims['state']}: a displacement has the state's dimension"
    )


def check_states_in_bounds(states: ArrayLike, metadata: Any, where: str) -> None:
    """Check that states lie within the finite state bounds of the metadata.

    Parameters
    ----------
    states : array-like of shape (n_states, state_dim) or (state_dim,)
        The states.
    metadata : SpaceInfo
        Their space.
    where : str
        What produced them, for the message (``"reset(seed=0)"``).

    Raises
    ------
    AssertionError
        Naming the first state dimension out of its bounds.
    """
    array = np.atleast_2d(np.asarray(states, dtype=float))
    low = np.asarray(metadata.state_low, dtype=float)
    high = np.asarray(metadata.state_high, dtype=float)
    below, above = array < low, array > high
    for axis in np.flatnonzero((below | above).any(axis=0)):
        name = metadata.state_names[axis]
        worst = array[:, axis].min() if below[:, axis].any() else array[:, axis].max()
        raise AssertionError(
            f"{where} gave {name} = {worst!r} outside its declared bounds "
            f"[{low[axis]}, {high[axis]}] (metadata.state_low/high)"
        )
