"""A planning unit's stored arrays and statistics: what a finished unit holds, read back."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    pass

__all__ = ["load_planning_unit"]


def _stats(values: Sequence[float]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def _plan_arrays(plans: Sequence[tuple[int, Sequence[Any]]]) -> dict[str, NDArray]:
    """The kept plans as arrays: every recorded step's candidates, returns and best index.

    Steps that show fewer candidates than the most shown are NaN-padded (their
    returns too), so one array holds them all.
    """
    results = [r for _, episode in plans for r in episode]
    n_shown = max(len(r.candidates) for r in results)
    horizon, state_dim = results[0].candidates.shape[1:]
    candidates = np.full((len(results), n_shown, horizon, state_dim), np.nan)
    returns = np.full((len(results), n_shown), np.nan)
    for i, r in enumerate(results):
        candidates[i, : len(r.candidates)] = r.candidates
        if r.candidate_returns is not None:
            returns[i, : len(r.candidates)] = r.candidate_returns
    best = [0 if r.best is None else int(r.best) for r in results]
    return {
        "plan_episodes": np.array([e for e, _ in plans], dtype=np.int64),
        "plan_steps": np.array([len(episode) for _, episode in plans], dtype=np.int64),
        "plan_candidates": candidates,
        "plan_returns": returns,
        "plan_best": np.array(best, dtype=np.int64),
    }


def load_planning_unit(arrays: Mapping[str, NDArray]) -> dict[str, Any]:
    """Unpack a ``planning`` unit's stored arrays.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        A unit's arrays (:meth:`Planning.run_unit`).

    Returns
    -------
    dict
        ``episode``, ``planned`` (bool), ``returns``, ``steps``, ``success``
        (NaN where undefined), ``final_distance`` (NaN where undefined):
        arrays of shape (n_episodes,); ``states`` and ``actions``: lists of
        each episode's executed states (steps + 1, state_dim) and actions
        (steps, action_dim); ``plan_ms``: the planning time of every planned
        step, ms; ``plans``: one dict per episode whose plans were kept
        (``experiment.record_plans``), with ``episode`` (int), ``candidates``
        of shape (steps, n_shown, horizon + 1, state_dim) (the best rollouts
        of each control step's last iteration, NaN-padded), ``returns`` of
        shape (steps, n_shown) and ``best`` of shape (steps,) (the index of
        each step's best candidate).
    """
    lengths = arrays["lengths"].astype(np.intp)
    states = np.split(arrays["states"], np.cumsum(lengths + 1)[:-1])
    actions = np.split(arrays["actions"], np.cumsum(lengths)[:-1])
    return {
        "episode": arrays["episode"],
        "planned": arrays["planned"].astype(bool),
        "returns": arrays["returns"],
        "steps": lengths,
        "success": arrays["success"],
        "final_distance": arrays["final_distance"],
        "states": states,
        "actions": actions,
        "plan_ms": arrays["plan_ms"],
        "plans": _unpack_plans(arrays),
    }


def _unpack_plans(arrays: Mapping[str, NDArray]) -> list[dict[str, Any]]:
    if "plan_episodes" not in arrays:
        return []
    cuts = np.cumsum(arrays["plan_steps"])[:-1]
    return [
        {"episode": int(e), "candidates": c, "returns": r, "best": b}
        for e, c, r, b in zip(
            arrays["plan_episodes"],
            np.split(arrays["plan_candidates"], cuts),
            np.split(arrays["plan_returns"], cuts),
            np.split(arrays["plan_best"], cuts),
            strict=True,
        )
    ]
