"""CASML's own saved state: what :meth:`casml.CASML.get_state` returns and
:meth:`casml.CASML.from_state` rebuilds.

The file format around it (the header, the archive, the checked readers of
:class:`~casml.learner.model_file.SavedState`) is :mod:`casml.learner.model_file`;
this module is the model's part: its case base, observed episodes, state
scale, strategies' states and a pending revision batch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import ConfigError
from casml.learner.case_base import CaseBase
from casml.learner.episodes import ObservedEpisodes
from casml.learner.strategies import STRATEGY_KINDS as _STRATEGY_KINDS
from casml.learner.strategies import Experiences
from casml.learner.strategy_state import strategy_state

if TYPE_CHECKING:
    from casml.learner.model import CASML
    from casml.learner.model_file import SavedState

__all__ = ["casml_from_state", "casml_state"]


# --------------------------------------------------------------------------- CASML
def casml_state(model: CASML) -> tuple[dict[str, Any], dict[str, NDArray]]:
    """:meth:`casml.CASML.get_state`: the fitted model as a JSON dict and arrays.

    Parameters
    ----------
    model : casml.CASML
        A fitted model; a stale scorer is fitted first (as the next query
        would, with the same seed).

    Returns
    -------
    meta : dict
    arrays : dict of str to ndarray
    """
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(model, "case_base_")
    model._fitted_scorer()  # a lazy cache: the next query would fit it alike
    strategies = {kind: getattr(model, kind + "_") for kind in _STRATEGY_KINDS}
    if getattr(model, "revision_", None) is not None:
        strategies["revision"] = model.revision_
    states = {kind: strategy_state(s, kind) for kind, s in strategies.items()}
    cb = model.case_base_
    observed = model.episodes_.states
    lengths = model.episodes_.lengths
    arrays: dict[str, NDArray] = {
        "case_states": np.ascontiguousarray(cb.states),
        "case_actions": np.ascontiguousarray(cb.actions),
        "case_deltas": np.ascontiguousarray(cb.deltas),
        "case_action_norms": np.ascontiguousarray(cb.action_norms),
        "observed_states": np.ascontiguousarray(observed),
        "episode_lengths": lengths,
    }
    if cb.state_scale is not None:
        arrays["state_scale"] = np.array(cb.state_scale, dtype=np.float64)
    strategy_meta: dict[str, Any] = {}
    for kind, state in states.items():
        if state is None:
            strategy_meta[kind] = None
            continue
        strategy_meta[kind], own = state
        arrays.update({f"{kind}.{k}": v for k, v in own.items()})
    pending = getattr(model, "_pending", None)
    if pending is not None and len(pending):
        batch = pending.take()
        pending.restore(batch)  # saving does not change the model
        arrays.update({f"pending.{name}": getattr(batch, name) for name in _PENDING})
    actions = cb.actions
    meta = {
        "params": {
            **{kind: s.get_config() for kind, s in strategies.items()},
            "random_state": int(model.random_state),
            "brute_force_threshold": int(model.brute_force_threshold),
        },
        "n_cases": len(cb),
        "n_observations": int(model.n_observations_),
        "n_episodes": len(lengths),
        "state_scale_pending": bool(cb.state_scale_pending),
        "state_scale_count": cb.scale_count,
        "strategies": strategy_meta,
        # the absolute values of the distances given relative to the data (the strategies
        # above hold them); left out when none is, so older files read the same
        **({"distances": dict(model.distances_)} if getattr(model, "distances_", None) else {}),
        **(
            {"n_revisions": int(model.n_revisions_)}
            if getattr(model, "revision_", None) is not None
            else {}
        ),
        "data_bounds": {
            "state_low": observed.min(axis=0).tolist(),
            "state_high": observed.max(axis=0).tolist(),
            "action_low": actions.min(axis=0).tolist() if len(actions) else None,
            "action_high": actions.max(axis=0).tolist() if len(actions) else None,
        },
    }
    return meta, arrays


def casml_from_state(model_class: type[CASML], state: SavedState) -> CASML:
    """:meth:`casml.CASML.from_state`: rebuild a fitted model from a saved one.

    Parameters
    ----------
    model_class : type
        :class:`casml.CASML` or a subclass.
    state : SavedState
        The file's header and arrays.

    Returns
    -------
    casml.CASML
    """
    header = state.header
    d, da = header["state_dim"], header["action_dim"]
    params = state.value("params", dict)
    missing = [
        k for k in (*_STRATEGY_KINDS, "random_state", "brute_force_threshold") if k not in params
    ]
    if missing:
        raise state.error("state.params", f"missing {', '.join(missing)}")
    model = model_class(
        **{kind: params[kind] for kind in _STRATEGY_KINDS},
        revision=params.get("revision"),
        random_state=params["random_state"],
        brute_force_threshold=params["brute_force_threshold"],
        registry=state.registry_arg,
    )
    try:
        model._initialize(d, da)
    except ConfigError as exc:
        first = exc.errors[0]
        text = "; ".join(str(issue) for issue in exc.errors)
        hint = (
            " (a plugin's strategy needs its registry: load_model(..., registry=...))"
            if "unknown" in first.message
            else ""
        )
        raise state.error(f"state.params.{first.path}", text + hint) from None
    n = state.value("n_cases", int, minimum=0)
    n_obs_exp = state.value("n_observations", int, minimum=0)
    n_episodes = state.value("n_episodes", int, minimum=1)
    pending = state.value("state_scale_pending", bool)
    scale_count = state.value("state_scale_count", int, minimum=0)
    states = state.array("case_states", (n, d))
    actions = state.array("case_actions", (n, da))
    deltas = state.array("case_deltas", (n, d))
    norms = state.array("case_action_norms", (n,))
    wrong = ~np.isclose(norms, np.sqrt(np.einsum("ij,ij->i", actions, actions)), rtol=1e-12, atol=0)
    if wrong.any():
        row = int(np.flatnonzero(wrong)[0])
        raise state.error(
            "case_action_norms", f"row {row}: {norms[row]!r} is not the norm of case_actions[{row}]"
        )
    lengths = state.array("episode_lengths", (n_episodes,), kinds="iu")
    if (lengths < 1).any():
        row = int(np.flatnonzero(lengths < 1)[0])
        raise state.error(
            "episode_lengths", f"row {row}: {lengths[row]} states; an episode has >= 1"
        )
    n_observed = int(lengths.sum())
    observed = state.array("observed_states", (n_observed, d))
    if n_obs_exp != n_observed - n_episodes:
        raise state.error(
            "state.n_observations",
            f"{n_obs_exp} experiences, but {n_observed} observed states in {n_episodes} "
            f"episodes make {n_observed - n_episodes}",
        )
    scale = None
    if "state_scale" in state.arrays:
        scale = state.array("state_scale", (d,))
        if (scale <= 0).any():
            raise state.error("state_scale", f"must be > 0, got {scale.tolist()}")
    strategy_meta = state.value("strategies", dict)
    kinds = (*_STRATEGY_KINDS, "revision") if model.revision_ is not None else _STRATEGY_KINDS
    for kind in kinds:
        own_meta = strategy_meta.get(kind)
        strategy = getattr(model, kind + "_")
        prefix = kind + "."
        own = {k[len(prefix) :]: v for k, v in state.arrays.items() if k.startswith(prefix)}
        if own_meta is None:
            if own:
                raise state.error(
                    f"{prefix}{next(iter(own))}",
                    f"an array of the {kind} strategy, which has no state",
                )
            continue
        set_state = getattr(strategy, "set_state", None)
        if set_state is None:
            raise state.error(
                f"state.strategies.{kind}",
                f"the {kind} strategy {strategy.name!r} has saved state but its class "
                f"{type(strategy).__qualname__} has no set_state method",
            )
        try:
            set_state(own_meta, own)
        except (ValueError, TypeError, KeyError) as exc:
            raise state.error(f"state.strategies.{kind}", f"{strategy.name!r}: {exc}") from None
    model.case_base_ = CaseBase.from_arrays(
        states,
        actions,
        deltas,
        action_norms=norms,
        state_scale=scale,
        state_scale_pending=pending,
        scale_count=scale_count,
        brute_force_threshold=model.brute_force_threshold,
    )
    model.episodes_ = ObservedEpisodes.from_arrays(observed, lengths)
    model.n_observations_ = n_obs_exp
    distances = state.meta.get("distances", {})
    if not isinstance(distances, dict) or not all(
        isinstance(k, str) and isinstance(v, int | float) and not isinstance(v, bool)
        for k, v in distances.items()
    ):
        raise state.error(
            "state.distances", f"expected a mapping of names to numbers, got {distances!r}"
        )
    model.distances_ = {k: float(v) for k, v in distances.items()}
    model._scorer_stale = strategy_meta.get("scoring") is None
    _restore_revision(model, state, n)
    return model


_PENDING = (
    "states",
    "actions",
    "deltas",
    "retained",
    "pair_experience",
    "pair_case",
    "pair_error",
)
"""The arrays of a pending revision batch (``pending.<name>``), as in ``Experiences``."""


def _restore_revision(model: CASML, state: SavedState, n_cases: int) -> None:
    """The revision count and the experiences still pending revision, checked."""
    pending = {k[len("pending.") :] for k in state.arrays if k.startswith("pending.")}
    if model.revision_ is None:
        if pending:
            raise state.error(
                f"pending.{sorted(pending)[0]}", "a pending revision batch, but no revision"
            )
        return
    model.n_revisions_ = state.value("n_revisions", int, minimum=0)
    if not pending:
        return
    d, da = model.state_dim_, model.action_dim_
    n = len(state.arrays["pending.states"]) if "pending.states" in state.arrays else -1
    if n < 1:
        raise state.error("pending.states", "missing or empty")
    pairs = len(state.arrays.get("pending.pair_case", ()))
    batch = Experiences(
        states=state.array("pending.states", (n, d)),
        actions=state.array("pending.actions", (n, da)),
        deltas=state.array("pending.deltas", (n, d)),
        retained=state.array("pending.retained", (n,), kinds="iu").astype(np.intp),
        pair_experience=state.array("pending.pair_experience", (pairs,), kinds="iu").astype(
            np.intp
        ),
        pair_case=state.array("pending.pair_case", (pairs,), kinds="iu").astype(np.intp),
        pair_error=state.array("pending.pair_error", (pairs,)),
    )
    for name, rows, limit in (
        ("retained", batch.retained, n_cases),
        ("pair_case", batch.pair_case, n_cases),
        ("pair_experience", batch.pair_experience, n),
    ):
        low = -1 if name == "retained" else 0
        if len(rows) and (rows.min() < low or rows.max() >= limit):
            raise state.error(f"pending.{name}", f"rows must lie in [{low}, {limit})")
    if (np.diff(batch.pair_experience) < 0).any():
        raise state.error("pending.pair_experience", "must be sorted")
    assert model._pending is not None
    model._pending.restore(batch)
