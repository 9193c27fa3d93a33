"""CASML, the Continuous Action and State Model Learner (paper §3, Algorithm 1)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from hmmlearn.hmm import GaussianHMM
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from casml.errors import ConfigError, ConfigIssue
from casml.learner.case_base import CaseBase
from casml.learner.distances import FitData, is_relative
from casml.learner.episodes import ObservedEpisodes
from casml.learner.presets import DEFAULT_PRESET, apply_preset, preset_sections
from casml.learner.retention_batch import batch_rule, retain_batch
from casml.learner.strategies import (
    ALL_STRATEGY_KINDS,
    STRATEGY_KINDS,
    CaseEdit,
    Experiences,
    RevisionContext,
    RevisionSequence,
    Strategy,
)
from casml.learner.successors import Successors, SuccessorsBatch, normalize_log_likelihoods
from casml.learner.trajectory import MAX_MAGNITUDE, Trajectory, as_finite_array
from casml.utils.validation import check_generator

if TYPE_CHECKING:
    from casml.learner.protocols import SpaceInfo

__all__ = ["CASML"]

_EMPTY_INDEX = np.empty(0, dtype=np.intp)
# (query, case) pairs retrieved at once by successors_batch above the scan (KD-tree)
_BATCH_PAIRS = 1 << 20
# Experiences retained per call of retain_batch (its distance matrix is this squared).
_RETAIN_BATCH = 256


class CASML(BaseEstimator):
    """Learn a successor-state distribution from experiences ``⟨s, a, s'⟩``.

    A case base keeps the experiences it cannot yet predict (retention); a
    query ``(s, a)`` retrieves the cases near ``s``, reuses those whose action
    is similar to ``a``, and proposes ``s + Δs_c`` for each; a scorer (the
    paper's Gaussian HMM over states, or equal weights in the default preset)
    weighs the candidates.

    Each strategy is given as a registered name (``"radius"``), a config
    section (``{"name": "radius", "radius": 0.001}``) or a strategy object;
    it is resolved and validated on the first :meth:`fit` or :meth:`observe`,
    so :func:`sklearn.base.clone` and ``set_params`` work as for any
    estimator.  A strategy left out (None) is the ``preset``'s; a mapping
    without ``name`` changes the preset's parameters (``retrieval={"k": 20}``).

    The default preset works on any robot with no number in the robot's
    units: the 12 nearest cases in standardised states, each adapted to the
    query by local regressions and widened into a Gaussian kernel by the case
    base's residuals with each case's episode left out, every experience kept, equal weights
    (``casml_plus`` in docs/comparison.md).  The paper's Figure-4 model, in
    metres for the Nao arm, is :meth:`paper` (``preset="paper"``).  A distance
    parameter may be relative to the data (``radius="2 nn"``,
    :mod:`casml.learner.distances`); :meth:`fit` resolves it.

    Parameters
    ----------
    retrieval : None, str, mapping or Strategy, default=None
        Finds cases near a state: ``knn`` or ``radius``.  None: the preset's
        (``default``: ``{"name": "knn", "k": 12, "state_scale": "standardize"}``;
        ``paper``: ``{"name": "radius", "radius": 0.001}``).
    reuse : None, str, mapping or Strategy, default=None
        Keeps (and adapts) the cases with similar actions: ``local_regression``,
        ``cosine``, ``local_linear`` or ``auto`` (chosen from the action type
        at fit).  None: the preset's (``local_regression``; ``paper``:
        ``cosine`` with rho 0.97).
    retention : None, str, mapping or Strategy, default=None
        Decides what to keep: ``all`` or ``casml``.  None: the preset's
        (``all``; ``paper``: ``casml`` with tau 5 mm and sigma 1 mm).
    scoring : None, str, mapping or Strategy, default=None
        Weighs candidates: ``uniform``, ``hmm``, ...  None: the preset's
        (``uniform``; ``paper``: ``hmm`` with 2 states).
    revision : None, str, mapping, Strategy or list of them, default=None
        Revises the case base after retention, once per learned batch
        (``competence``, ``merge``, ``replace``; ``docs/revision.md``); a list
        runs its strategies in order.  None: no revision, the paper's learner.
    preset : {"default", "paper"}, default="default"
        The settings of the strategies left out (:mod:`casml.learner.presets`).
    random_state : int, default=0
        Seed of every random choice made while fitting (the HMM's mixture
        initialisation).  Sampling takes its own ``rng`` argument.
    brute_force_threshold : int, default=16384
        Case count below which retrieval scans all cases instead of a KD-tree.
    registry : casml.registry.Registry or None, default=None
        Where strategy names are looked up; None: the built-in strategies
        (:func:`casml.registry.builtin_registry`; no plugin is loaded).  A run
        passes the registry its plugin manager filled.

    Attributes
    ----------
    case_base : CaseBase
        The retained cases (read-only property over ``case_base_``).
    hmm : hmmlearn.hmm.GaussianHMM
        The fitted HMM of the ``hmm`` scorer, refitted here if experiences
        arrived since the last fit.
    initial_states : ndarray of shape (n_episodes, state_dim)
        ``D``, the first state of every observed episode.
    n_observations_ : int
        Experiences observed (retained or not).
    n_revisions_ : int
        Revisions run (batches revised); 0 without a revision strategy.
    distances_ : dict of str to float
        The absolute value of every distance given relative to the data,
        ``{"retrieval.radius": 0.021, ...}``, resolved by :meth:`fit`; empty
        when none is relative.  ``retrieval_`` and the other fitted
        strategies hold these values (and ``reuse_`` the choice of ``auto``).
    state_dim_, action_dim_ : int
        Dimensions fixed by the first experience.

    See Also
    --------
    casml.approximate : roll a policy out through the model.

    Examples
    --------
    >>> import numpy as np, casml
    >>> actions = np.full((20, 3), 0.002)
    >>> states = np.vstack([np.zeros(3), np.cumsum(actions, axis=0)])
    >>> model = casml.CASML.paper(retrieval={"name": "radius", "radius": 0.05}).fit(
    ...     [casml.Trajectory(states, actions)])
    >>> successors = model.successors(states[3], actions[3])
    >>> successors.states.shape, successors.states.round(3)[0]
    ((9, 3), array([0.008, 0.008, 0.008]))
    """

    revision: Any = None  # the default of the parameter of that name (see __init__)
    preset: str = DEFAULT_PRESET  # likewise

    def __init__(
        self,
        *,
        retrieval: Any = None,
        reuse: Any = None,
        retention: Any = None,
        scoring: Any = None,
        revision: Any = None,
        preset: str = DEFAULT_PRESET,
        random_state: int = 0,
        brute_force_threshold: int = 16384,
        registry: Any = None,
    ) -> None:
        self.retrieval = retrieval
        self.reuse = reuse
        self.retention = retention
        self.scoring = scoring
        if revision is not None:
            # at its default, the class attribute answers: a subclass whose __init__
            # predates the parameter (and clone or get_params on it) sees no new attribute
            self.revision = revision
        if preset != DEFAULT_PRESET:  # as revision: a subclass's older __init__ sees nothing new
            self.preset = preset
        self.random_state = random_state
        self.brute_force_threshold = brute_force_threshold
        self.registry = registry

    # -- construction ------------------------------------------------------------
    @classmethod
    def paper(cls, **kwargs: Any) -> CASML:
        """The paper's Figure-4 model: ``CASML(preset="paper", **kwargs)``.

        Radius retrieval (1 mm), cosine reuse (rho 0.97), the paper's
        retention (tau 5 mm, sigma 1 mm) and a 2-state HMM scorer: distances
        in metres, for the Nao arm's hand positions.

        Parameters
        ----------
        **kwargs
            Further constructor arguments; a strategy given replaces (or,
            a mapping without ``name``, changes) the paper's.

        Returns
        -------
        CASML
            An unfitted model.

        Examples
        --------
        >>> import casml
        >>> casml.CASML.paper(retrieval={"radius": 0.015}).get_config()["retrieval"]
        {'name': 'radius', 'radius': 0.015}
        """
        return cls(preset="paper", **kwargs)

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | BaseModel, **kwargs: Any) -> CASML:
        """Build a model from the ``model`` section of a run config.

        Parameters
        ----------
        config : mapping or pydantic model
            ``{preset: ..., retrieval: {name, ...}, reuse: ..., retention: ...,
            scoring: ..., revision: ...}``; missing sections take the preset's
            (``default`` unless ``preset`` says otherwise; no revision).
        **kwargs
            Further constructor arguments (``random_state``, ``registry``, ...).
        """
        if isinstance(config, BaseModel):
            config = config.model_dump()
        if isinstance(config, Mapping) and config.get("name", "casml") == "casml":
            config = {k: v for k, v in config.items() if k != "name"}
        if not isinstance(config, Mapping):
            raise ConfigError(
                [
                    ConfigIssue(
                        "model", f"expected a mapping of sections, got {type(config).__name__}"
                    )
                ]
            )
        unknown = set(config) - {*ALL_STRATEGY_KINDS, "preset"}
        if unknown:
            raise ConfigError(
                [
                    ConfigIssue(
                        f"model.{k}",
                        "unknown section; expected preset, retrieval, reuse, retention, "
                        "scoring or revision",
                    )
                    for k in sorted(unknown)
                ]
            )
        model = cls(**dict(config), **kwargs)
        model._resolve_strategies(prefix="model.")
        return model

    def _resolve_strategies(self, prefix: str = "") -> dict[str, Strategy]:
        """Validate every parameter and build fresh strategy objects; raise one ConfigError.

        The optional kinds (``revision``) appear only when set (not None).
        """
        from casml.registry import Registry, builtin_registry

        registry = self.registry if self.registry is not None else builtin_registry()
        issues: list[ConfigIssue] = []
        if not isinstance(registry, Registry):
            raise ConfigError(
                [
                    ConfigIssue(
                        prefix + "registry",
                        "expected a casml.registry.Registry or None, got "
                        f"{type(registry).__name__}",
                    )
                ]
            )
        built: dict[str, Strategy] = {}
        try:
            sections = preset_sections(getattr(self, "preset", DEFAULT_PRESET), prefix + "preset")
        except ConfigError as exc:
            raise ConfigError(exc.errors) from None
        for kind in STRATEGY_KINDS:
            try:
                spec = apply_preset(kind, getattr(self, kind), sections)
                built[kind] = registry.create_strategy(kind, spec, path=prefix + kind)
            except ConfigError as exc:
                issues.extend(exc.errors)
        revision = getattr(self, "revision", None)
        if isinstance(revision, list | tuple):  # a sequence of revision strategies
            steps = []
            for i, step in enumerate(revision):
                try:
                    steps.append(
                        registry.create_strategy("revision", step, path=f"{prefix}revision[{i}]")
                    )
                except ConfigError as exc:
                    issues.extend(exc.errors)
            if not revision:
                issues.append(ConfigIssue(prefix + "revision", "an empty list; use null for none"))
            built["revision"] = RevisionSequence(steps)  # type: ignore[assignment]
        elif revision is not None:
            try:
                built["revision"] = registry.create_strategy(
                    "revision", revision, path=prefix + "revision"
                )
            except ConfigError as exc:
                issues.extend(exc.errors)
        for name in ("random_state", "brute_force_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
                issues.append(
                    ConfigIssue(prefix + name, f"expected an integer >= 0, got {value!r}")
                )
        if issues:
            raise ConfigError(issues)
        return built

    def get_config(self) -> dict[str, Any]:
        """The resolved model section: every strategy with all its parameters.

        ``revision`` is present only when the model has a revision strategy.
        """
        return {k: s.get_config() for k, s in self._resolve_strategies().items()}

    def _initialize(self, state_dim: int, action_dim: int) -> None:
        strategies = self._resolve_strategies()
        for strategy in strategies.values():  # before any assignment: a rejection changes nothing
            check = getattr(strategy, "validate_dimensions", None)
            if check is not None:
                check(state_dim, action_dim)
        self.retrieval_ = strategies["retrieval"]
        self.reuse_ = strategies["reuse"]
        self.retention_ = strategies["retention"]
        self.scoring_ = strategies["scoring"]
        self.revision_ = strategies.get("revision")
        self.state_dim_ = state_dim
        self.action_dim_ = action_dim
        self.case_base_ = CaseBase(
            state_dim, action_dim, brute_force_threshold=self.brute_force_threshold
        )
        self.n_observations_ = 0
        self.episodes_ = ObservedEpisodes(state_dim)  # every observed state, for the scorer
        self._scorer_stale = True
        self.n_revisions_ = 0
        self.distances_: dict[str, float] = {}
        self._pending = None if self.revision_ is None else _PendingBatch(state_dim, action_dim)

    def _data_dependent(self) -> list[str]:
        """The kinds whose strategy :meth:`fit` must resolve from the data, in order."""
        kinds = []
        for kind in (*STRATEGY_KINDS, "revision"):
            strategy = getattr(self, kind + "_", None)
            steps = getattr(strategy, "steps", (strategy,))
            for step in steps:
                if step is None:
                    continue
                params = getattr(step, "params", None)
                relative = any(is_relative(getattr(params, n, None)) for n, _ in step.distances)
                if relative or callable(getattr(step, "choose", None)):
                    kinds.append(kind)
                    break
        return kinds

    def _resolve_for_data(self, data: FitData, kinds: list[str]) -> None:
        """Replace the strategies of ``kinds`` by their forms for this data.

        A strategy with ``choose(data)`` (``reuse: auto``) becomes the
        strategy of the section it chooses; every relative distance becomes
        absolute (``distances_``).  Validated before anything is assigned.
        """
        from casml.registry import builtin_registry

        registry = self.registry if self.registry is not None else builtin_registry()
        resolved: dict[str, Any] = {}
        distances: dict[str, float] = {}

        def one(strategy: Any, kind: str, path: str) -> Any:
            choose = getattr(strategy, "choose", None)
            if callable(choose):
                strategy = registry.create_strategy(kind, choose(data), path=path)
            strategy, values = strategy.resolved(data)
            distances.update({path + key[len(kind) :]: v for key, v in values.items()})
            return strategy

        for kind in kinds:
            strategy = getattr(self, kind + "_")
            if isinstance(strategy, RevisionSequence):
                steps = [one(s, kind, f"{kind}[{i}]") for i, s in enumerate(strategy.steps)]
                resolved[kind] = RevisionSequence(steps)
            else:
                resolved[kind] = one(strategy, kind, kind)
            check = getattr(resolved[kind], "validate_dimensions", None)
            if check is not None:
                check(self.state_dim_, self.action_dim_)
        for kind, strategy in resolved.items():
            setattr(self, kind + "_", strategy)
        self.distances_ = distances

    # -- learning ------------------------------------------------------------------
    def fit(self, trajectories: Iterable[Trajectory]) -> CASML:
        """Learn from whole episodes, discarding anything learned before.

        Parameters
        ----------
        trajectories : iterable of Trajectory
            One episode each; all of one state and action dimension.

        Returns
        -------
        self
        """
        if isinstance(trajectories, Trajectory):
            raise ValueError("trajectories must be an iterable of Trajectory; wrap one in a list")
        try:
            episodes = list(trajectories)
        except TypeError:
            raise ValueError(
                "trajectories must be an iterable of casml.Trajectory, "
                f"got {type(trajectories).__name__}"
            ) from None
        if not episodes:
            raise ValueError("trajectories must hold at least one Trajectory, got none")
        for i, episode in enumerate(episodes):
            if not isinstance(episode, Trajectory):
                raise ValueError(
                    f"trajectories[{i}] must be a casml.Trajectory, got {type(episode).__name__}"
                )
            if (episode.state_dim, episode.action_dim) != (
                episodes[0].state_dim,
                episodes[0].action_dim,
            ):
                raise ValueError(
                    f"trajectories[{i}] has state/action dimensions "
                    f"({episode.state_dim}, {episode.action_dim}); trajectories[0] has "
                    f"({episodes[0].state_dim}, {episodes[0].action_dim})"
                )
        self._initialize(episodes[0].state_dim, episodes[0].action_dim)
        kinds = self._data_dependent()
        if self.case_base_.state_scale_pending or kinds:
            every = np.concatenate([episode.states for episode in episodes])
        if kinds:
            # relative distances and chosen strategies are resolved from all the fit's
            # data, once, before any of it is learned
            data = FitData(
                states=every,
                actions=np.concatenate([episode.actions for episode in episodes]),
                deltas=np.concatenate([np.diff(episode.states, axis=0) for episode in episodes]),
            )
            self._resolve_for_data(data, kinds)
        if self.case_base_.state_scale_pending:
            # a scale estimated from the data ("standardize") is fixed from every state
            # of the fit before any is learned, so retention sees the final distances
            self._update_state_scale(final=True, states=every)
        if self._pending is None and self._batch_rule() is not None:
            # no revision between episodes: every experience in one ordered stream
            for episode in episodes:
                self.episodes_.start(episode.states[0])
                self.episodes_.extend(episode.states[1:])
                self.n_observations_ += len(episode.actions)
            self._retain_all(
                np.concatenate([episode.states[:-1] for episode in episodes]),
                np.concatenate([episode.actions for episode in episodes]),
                np.concatenate([np.diff(episode.states, axis=0) for episode in episodes]),
            )
            self._scorer_stale = True
            return self
        for episode in episodes:
            self._learn_episode(episode.states, episode.actions)
        return self

    def observe(
        self,
        state: ArrayLike,
        action: ArrayLike,
        next_state: ArrayLike,
        *,
        new_episode: bool | None = None,
    ) -> CASML:
        """Learn one experience ``⟨s, a, s'⟩`` (online; casml's ``partial_fit``).

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The state ``s`` the action was taken in (metres for the Nao arm).
        action : array-like of shape (action_dim,)
            The action ``a``.
        next_state : array-like of shape (state_dim,)
            The state ``s'`` the action led to.
        new_episode : bool or None, default=None
            Whether ``state`` starts an episode (and joins ``D``).  None: it
            does when it is the first experience or differs from the previous
            experience's ``next_state``.  True starts one even where the state
            continues the last episode; False continues the last episode and
            requires ``state`` to equal the previous ``next_state`` (the first
            experience always starts an episode).

        Returns
        -------
        CASML
            ``self``, so calls chain.

        Raises
        ------
        ValueError
            For a wrong shape or a non-finite value, or ``new_episode=False``
            with a ``state`` that does not continue the episode; the model is
            unchanged.
        """
        first = not hasattr(self, "case_base_")
        s = as_finite_array(state, "state", 1, None if first else self.state_dim_)
        a = as_finite_array(action, "action", 1, None if first else self.action_dim_)
        s_next = as_finite_array(next_state, "next_state", 1, len(s))
        if new_episode is not None and not isinstance(new_episode, bool | np.bool_):
            raise ValueError(f"new_episode must be True, False or None, got {new_episode!r}")
        last = None if first else self.episodes_.last
        continues = last is not None and np.array_equal(s, last)
        if new_episode is False and not first and not continues:
            raise ValueError(
                "new_episode=False, but state does not continue the episode: it differs from "
                "the previous experience's next_state; pass new_episode=True or None"
            )
        if first:
            self._initialize(len(s), len(a))
            kinds = self._data_dependent()
            if kinds:
                del self.case_base_  # unfitted again: the next call starts over
                raise ConfigError(
                    [
                        ConfigIssue(
                            kind,
                            "relative to the data (a relative distance, or reuse 'auto'), "
                            "which fit(trajectories) resolves from its data: call fit before "
                            "observe, or give absolute values",
                        )
                        for kind in kinds
                    ]
                )
        starts = first or (not continues if new_episode is None else bool(new_episode))
        if starts:
            if self._pending is not None and len(self._pending):
                self._revise()  # the previous episode ended: revise its batch
            self.episodes_.start(s)
        self._learn(s, a, s_next)
        return self

    def _learn_episode(self, states: NDArray, actions: NDArray) -> None:
        self.episodes_.start(states[0])
        self.episodes_.extend(states[1:])
        deltas = np.diff(states, axis=0)
        if self._batch_rule() is not None:
            self._retain_all(states[:-1], actions, deltas)
        else:
            for t in range(len(actions)):  # sequential: each retention decision sees the last
                self._retain(states[t], actions[t], deltas[t])
        self.n_observations_ += len(actions)
        self._scorer_stale = True
        if self._pending is not None:
            self._revise()

    def _learn(self, s: NDArray, a: NDArray, s_next: NDArray) -> None:
        self.episodes_.extend(s_next[None])  # a copy: the caller may reuse its array
        self._retain(s, a, s_next - s)
        self.n_observations_ += 1
        self._scorer_stale = True

    def _batch_rule(self) -> Any:
        """The strategies' batch retention form (:mod:`casml.learner.retention_batch`), or None."""
        if self.case_base_.state_scale_pending:
            return None
        return batch_rule(self.retrieval_, self.reuse_, self.retention_)

    def _retain_all(self, S: NDArray, A: NDArray, D: NDArray) -> None:
        """:meth:`_retain` of every experience in order, ``_RETAIN_BATCH`` at a time."""
        rule = self._batch_rule()
        pending = self._pending
        for start in range(0, len(S), _RETAIN_BATCH):
            stop = start + _RETAIN_BATCH
            s, a, d = S[start:stop], A[start:stop], D[start:stop]
            if not self.case_base_.index.scales_within_bounds(s):
                for t in range(len(s)):  # refused where one at a time refuses, as it does
                    self._retain(s[t], a[t], d[t])
                continue
            done = retain_batch(
                self.case_base_,
                rule,
                self.reuse_,
                self._case_predictions,
                s,
                a,
                d,
                pairs=pending is not None,
            )
            if pending is not None:
                pending.add_batch(s, a, d, done, len(self.case_base_))

    def _case_predictions(
        self, case_base: CaseBase, cases: NDArray, actions: NDArray, states: NDArray
    ) -> NDArray:
        """:meth:`_predicted_deltas` of cases of ``case_base`` (one action and state per case)."""
        return self._predicted_deltas(cases, actions, states, case_base=case_base)

    def _retain(self, s: NDArray, a: NDArray, delta: NDArray) -> None:
        cb = self.case_base_
        pending = self._pending  # None without a revision strategy
        if len(cb) and (pending is not None or not getattr(self.retention_, "keeps_all", False)):
            reused = self._reused(s, a)
            predicted = self._predicted_deltas(reused, a, s)
            if pending is not None:
                pending.add_pairs(reused, predicted - delta)
            if not self.retention_.should_retain(cb, reused, s, delta, predicted):
                if pending is not None:
                    pending.add(s, a, delta, -1)
                return
        row = cb.append(s, a, delta)
        if pending is not None:
            pending.add(s, a, delta, row)

    # -- revision ------------------------------------------------------------------
    def revise(self) -> CASML:
        """Revise the case base with the experiences learned since the last revision.

        :meth:`fit` revises after each episode and :meth:`observe` when an
        episode starts, so this is needed only to revise the experiences of an
        :meth:`observe` stream's current episode now.  Without a revision
        strategy, or with nothing new, it changes nothing.

        Returns
        -------
        CASML
            ``self``.
        """
        check_is_fitted(self, "case_base_")
        if self._pending is not None and len(self._pending):
            self._revise()
        return self

    def _revise(self) -> None:
        """Hand the pending batch to the revision strategy and apply its edit."""
        assert self._pending is not None and self.revision_ is not None
        batch = self._pending.take()
        seed = np.random.SeedSequence([int(self.random_state), 1, self.n_revisions_])
        context = RevisionContext(
            reused=self._revision_reused,
            predict=self._predicted_deltas,
            rng=np.random.default_rng(seed),
            n_observations=int(self.n_observations_),
        )
        edit = self.revision_.revise(self.case_base_, batch, context)
        self.n_revisions_ += 1
        if edit is None:
            return
        if not isinstance(edit, CaseEdit):
            raise TypeError(
                f"the revision strategy {self.revision_.name!r} returned "
                f"{type(edit).__name__}; expected a casml.learner.strategies.CaseEdit or None"
            )
        if not edit.is_empty:
            self.case_base_.edit(edit.keep, edit.rows, edit.states, edit.actions, edit.deltas)

    def _revision_reused(self, S: NDArray, A: NDArray) -> tuple[NDArray, NDArray]:
        """C_A of many queries for a revision strategy (retrieval's scale kept as it is)."""
        if len(self.case_base_) == 0 or len(S) == 0:
            return _EMPTY_INDEX, _EMPTY_INDEX
        return self._reused_batch(S, A)

    def _reused(self, s: NDArray, a: NDArray) -> NDArray:
        """C_A: retrieved cases near ``s`` whose action is similar to ``a``."""
        cb = self.case_base_
        self._update_state_scale(final=False)  # provisional while learning
        retrieved = self.retrieval_.retrieve(cb, s)
        if len(retrieved) == 0:
            return _EMPTY_INDEX
        return retrieved[self.reuse_.similar(cb, retrieved, a)]

    def _predicted_deltas(
        self,
        cases: NDArray,
        actions: NDArray,
        states: NDArray | None = None,
        *,
        case_base: CaseBase | None = None,
    ) -> NDArray:
        """The state changes the reused ``cases`` predict for ``actions`` (at ``states``).

        The cases' own ``Δs`` (the paper), unless the reuse strategy adapts
        them: ``adapt_at(case_base, cases, states, actions)`` when it has it
        and the query states are given, else ``adapt(case_base, cases,
        actions)``; ``actions`` and ``states`` are one row or one row per case.
        ``case_base`` defaults to the model's.
        """
        reuse = self.reuse_
        cb = self.case_base_ if case_base is None else case_base
        if states is not None:
            adapt_at = getattr(reuse, "adapt_at", None)
            if adapt_at is not None:
                return adapt_at(cb, cases, states, actions)
        adapt = getattr(reuse, "adapt", None)
        if adapt is None:
            return cb.take("deltas", cases)
        return adapt(cb, cases, actions)

    def _reused_batch(self, S: NDArray, A: NDArray) -> tuple[NDArray, NDArray]:
        """C_A of many queries as (query, case) pairs sorted by query.

        When both strategies offer dense masks (``retrieve_mask``,
        ``similar_mask``) and the case base is small enough to be scanned
        (no KD-tree), they are combined block by block before any pair is
        formed, so pairs rejected by reuse are never materialised; otherwise
        retrieval's pairs (from the tree, for a large case base) are filtered
        by reuse, in blocks of queries whose retrieved pairs stay near
        ``_BATCH_PAIRS`` (memory bounded whatever the radius).
        """
        cb = self.case_base_
        if len(cb) == 0 or len(S) == 0:
            return _EMPTY_INDEX, _EMPTY_INDEX
        self._update_state_scale(final=False)
        dense = hasattr(self.retrieval_, "retrieve_mask") and hasattr(self.reuse_, "similar_mask")
        if dense and not cb.index.uses_tree:
            rows = cb.index.block_rows
            qi_parts, ci_parts = [], []
            for start in range(0, len(S), rows):
                mask = self.retrieval_.retrieve_mask(cb, S[start : start + rows])
                mask &= self.reuse_.similar_mask(cb, A[start : start + rows])
                qi, ci = np.nonzero(mask)
                qi_parts.append(qi + start)
                ci_parts.append(ci)
            return np.concatenate(qi_parts), np.concatenate(ci_parts)
        # Blocks of queries whose retrieved pairs stay near _BATCH_PAIRS: the first block
        # cannot exceed it (a query retrieves at most every case); the next ones are sized
        # from the pairs per query seen so far, growing at most twofold per block.
        rows = max(1, _BATCH_PAIRS // len(cb))
        if len(S) <= rows:
            return self._reused_pairs(S, A)[:2]
        qi_parts, ci_parts = [_EMPTY_INDEX], [_EMPTY_INDEX]
        start = retrieved = 0
        while start < len(S):
            stop = min(start + rows, len(S))
            qi, ci, n_retrieved = self._reused_pairs(S[start:stop], A[start:stop])
            qi_parts.append(qi + start)
            ci_parts.append(ci)
            retrieved += n_retrieved
            per_query = max(retrieved / stop, 1.0)
            rows = max(1, min(2 * (stop - start), int(_BATCH_PAIRS / per_query)))
            start = stop
        return np.concatenate(qi_parts), np.concatenate(ci_parts)

    def _reused_pairs(self, S: NDArray, A: NDArray) -> tuple[NDArray, NDArray, int]:
        """Retrieval's pairs of ``S`` filtered by reuse, and how many retrieval found."""
        qi, ci = self.retrieval_.retrieve_batch(self.case_base_, S)
        n_retrieved = len(ci)
        if n_retrieved:
            keep = self.reuse_.similar(self.case_base_, ci, A[qi])
            qi, ci = qi[keep], ci[keep]
        return qi, ci, n_retrieved

    def _update_state_scale(self, *, final: bool, states: NDArray | None = None) -> None:
        """Estimate retrieval's state scale while it is pending (``state_scale: standardize``).

        From ``states`` (default: every observed state); ``final`` fixes it
        (a fit's data, or the first query), else it stays provisional.
        """
        cb = self.case_base_
        if cb.state_scale_pending:
            every = self.episodes_.states if states is None else states
            cb.update_state_scale(self.retrieval_, every, final=final)

    # -- fitted state ------------------------------------------------------------
    @property
    def case_base(self) -> CaseBase:
        """The case base of retained cases."""
        check_is_fitted(self, "case_base_")
        return self.case_base_

    @property
    def initial_states(self) -> NDArray:
        """``D``: the first state of each episode, shape (n_episodes, state_dim)."""
        check_is_fitted(self, "case_base_")
        return self.episodes_.initial_states()

    def _fitted_scorer(self) -> Strategy:
        if "case_base_" not in self.__dict__:
            check_is_fitted(self, "case_base_")  # raises NotFittedError with sklearn's message
        if self._scorer_stale:
            rng = np.random.default_rng(self.random_state)
            self.scoring_.fit(self.episodes_.states, self.episodes_.lengths, rng)
            prepare = getattr(self.reuse_, "prepare", None)
            if prepare is not None:  # a reuse fitted on the case base (local_regression)
                self._update_state_scale(final=True)
                prepare(self.case_base_, self._revision_reused)
            self._scorer_stale = False
        return self.scoring_

    def _fallbacks(self, S: NDArray) -> NDArray | None:
        """Which queries retrieval answered from its fallback; None without one."""
        check = getattr(self.retrieval_, "fallback_queries", None)
        if check is None or len(self.case_base_) == 0:
            return None
        mask: NDArray | None = check(self.case_base_, S)
        return mask

    def _kernel_scales(self, S: NDArray, A: NDArray, qi: NDArray) -> NDArray | None:
        """Each candidate's kernel (Cholesky factor) when the reuse gives a width, else None."""
        kernels = getattr(self.reuse_, "kernel_scales", None)
        if kernels is None or len(qi) == 0:
            return None
        scales = kernels(self.case_base_, S, A)
        return None if scales is None else scales[qi]

    @property
    def hmm(self) -> GaussianHMM:
        """The fitted :class:`hmmlearn.hmm.GaussianHMM` (refitted lazily when stale)."""
        scorer = self._fitted_scorer()
        if not hasattr(scorer, "hmm"):
            raise AttributeError(f"the {scorer.name!r} scorer has no HMM")
        return scorer.hmm

    # -- prediction ----------------------------------------------------------------
    def successors(self, state: ArrayLike, action: ArrayLike) -> Successors:
        """The successor distribution of ``(state, action)`` (Algorithm 1).

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The query state.
        action : array-like of shape (action_dim,)
            The query action.

        Returns
        -------
        Successors
            ``states`` of shape (n_candidates, state_dim) and ``probs`` summing
            to 1; empty (n_candidates = 0) when no case is similar, which is a
            prediction failure.
        """
        scorer = self._fitted_scorer()
        # A float64 vector of the right length whose norm is at most MAX_MAGNITUDE passes
        # a cheap check (hypot is NaN or inf for a NaN or inf term, and at least every
        # term's magnitude); anything else, the full conversion.
        s, a = state, action
        if not (
            type(s) is np.ndarray
            and s.dtype == np.float64
            and s.shape == (self.state_dim_,)
            and math.hypot(*s.tolist()) <= MAX_MAGNITUDE
        ):
            s = as_finite_array(state, "state", 1, self.state_dim_)
        if not (
            type(a) is np.ndarray
            and a.dtype == np.float64
            and a.shape == (self.action_dim_,)
            and math.hypot(*a.tolist()) <= MAX_MAGNITUDE
        ):
            a = as_finite_array(action, "action", 1, self.action_dim_)
        self._update_state_scale(final=True)  # the first query fixes retrieval's scale
        cases = self._reused(s, a)
        if len(cases) == 0:
            fallback = self._fallbacks(s[None])
            return Successors(
                np.empty((0, self.state_dim_)),
                np.empty(0),
                np.empty(0),
                cases,
                fallback=fallback is not None and bool(fallback[0]),
            )
        candidates = s + self._predicted_deltas(cases, a, s)
        ll = scorer.log_likelihood(s[None], candidates)
        scales = self._kernel_scales(s[None], a[None], np.zeros(len(cases), dtype=np.intp))
        fallback = self._fallbacks(s[None])
        return Successors(
            candidates,
            normalize_log_likelihoods(ll),
            ll,
            cases,
            scales,
            fallback is not None and bool(fallback[0]),
        )

    def successors_batch(self, states: ArrayLike, actions: ArrayLike) -> SuccessorsBatch:
        """Successor distributions of many queries at once, vectorised.

        Parameters
        ----------
        states : array-like of shape (n_queries, state_dim)
        actions : array-like of shape (n_queries, action_dim)

        Returns
        -------
        SuccessorsBatch
            ``batch[q]`` equals ``successors(states[q], actions[q])``.
        """
        scorer = self._fitted_scorer()
        S = as_finite_array(states, "states", 2, self.state_dim_)
        A = as_finite_array(actions, "actions", 2, self.action_dim_)
        if len(S) != len(A):
            raise ValueError(
                f"states and actions must have the same number of rows, got {len(S)} and {len(A)}"
            )
        self._update_state_scale(final=True)  # the first query fixes retrieval's scale
        qi, ci = self._reused_batch(S, A)
        offsets = np.zeros(len(S) + 1, dtype=np.intp)
        np.cumsum(np.bincount(qi, minlength=len(S)), out=offsets[1:])
        candidates = S[qi] + self._predicted_deltas(ci, A[qi], S[qi])
        ll = scorer.log_likelihood(S, candidates, qi) if len(ci) else np.empty(0)
        probs = normalize_log_likelihoods(ll, offsets)
        scales = self._kernel_scales(S, A, qi)
        return SuccessorsBatch(candidates, probs, ll, ci, offsets, scales, self._fallbacks(S))

    def sample(self, state: ArrayLike, action: ArrayLike, rng: np.random.Generator) -> NDArray:
        """Draw a next state from the successor distribution.

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The current state.
        action : array-like of shape (action_dim,)
            The action taken in it.
        rng : numpy.random.Generator
            Source of the draw; pass one generator through a whole rollout so
            that a seed reproduces it.

        Returns
        -------
        ndarray of shape (state_dim,)
            One of the candidate successors, drawn with its probability.

        Raises
        ------
        casml.NoPrediction
            When there is no candidate.

        See Also
        --------
        successors : The whole distribution the draw comes from.
        """
        return self.successors(state, action).sample(rng)

    def sample_initial(self, rng: np.random.Generator) -> NDArray:
        """Draw a start state uniformly from the episodes' start states ``D``.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the draw.

        Returns
        -------
        ndarray of shape (state_dim,)
            A copy of one row of :attr:`initial_states`, so the caller may modify it.
        """
        initial = self.initial_states
        check_generator(rng)
        return initial[int(rng.integers(len(initial)))].copy()

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "case_base_")

    # -- saving ----------------------------------------------------------------------
    def save(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: SpaceInfo | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write the fitted model to one ``.npz`` file, atomically (no pickle).

        :func:`casml.load_model` reads it back into a model that answers
        :meth:`successors`, :meth:`successors_batch` and
        :func:`casml.approximate` bit for bit as this one, and learns on
        (:meth:`observe`) alike.  The layout is in :mod:`casml.learner.model_file`.

        Parameters
        ----------
        path : str or path-like
            The file (``.npz``); its folder is created if missing.
        metadata : casml.SpaceInfo, optional
            Names, units and bounds of the states and actions, kept in the
            file's header (``casml inspect`` shows them, ``casml sample``
            writes them into its samples).
        info : mapping, optional
            JSON-able provenance kept in the header (``casml fit`` records
            its data there).

        Returns
        -------
        pathlib.Path
            The file written.

        Raises
        ------
        casml.NotFittedError
            Before :meth:`fit` or :meth:`observe`.
        casml.ModelFileError
            For a strategy whose state cannot be saved (a plugin's strategy
            with fitted state and no ``get_state``), naming it.
        """
        from casml.learner.model_file import save_model

        return save_model(self, path, name="casml", metadata=metadata, info=info)

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted model as plain data: a JSON-able dict and named arrays.

        What :meth:`save` writes (:func:`casml.learner.model_state.casml_state`); a
        scorer fitted lazily is fitted now, as the next query would.

        Returns
        -------
        meta : dict
            Strategies with their parameters, counts, the state scale's
            status, each strategy's own state.
        arrays : dict of str to ndarray
            The case base, the observed states and their episode lengths,
            the state scale, the strategies' arrays.
        """
        from casml.learner.model_state import casml_state

        return casml_state(self)

    @classmethod
    def from_state(cls, state: Any) -> CASML:
        """Rebuild a fitted model from a saved one (the hook of :func:`casml.load_model`).

        Parameters
        ----------
        state : casml.learner.model_file.SavedState
            The file's header and arrays, checked against each other.

        Returns
        -------
        CASML
            The fitted model.

        Raises
        ------
        casml.ModelFileError
            For a state whose arrays disagree with it, or strategies the
            registry does not know.
        """
        from casml.learner.model_state import casml_from_state

        return casml_from_state(cls, state)


class _PendingBatch:
    """The experiences learned since the last revision, with retention's reused pairs.

    Grows by appending to Python lists (one small array per experience, as
    retention computes them anyway) and is turned into one
    :class:`casml.learner.strategies.Experiences` by :meth:`take`.
    """

    def __init__(self, state_dim: int, action_dim: int) -> None:
        self.state_dim = state_dim
        self.action_dim = action_dim
        self._clear()

    def _clear(self) -> None:
        self.states: list[NDArray] = []
        self.actions: list[NDArray] = []
        self.deltas: list[NDArray] = []
        self.retained: list[int] = []
        self.pair_cases: list[NDArray] = []
        self.pair_errors: list[NDArray] = []
        self.pair_counts: list[int] = []

    def __len__(self) -> int:
        return len(self.states)

    def add_pairs(self, cases: NDArray, errors: NDArray) -> None:
        """Record the reused cases of the next experience and their prediction errors."""
        self.pair_cases.append(cases)
        self.pair_errors.append(np.sqrt(np.einsum("ij,ij->i", errors, errors)))
        self.pair_counts.append(len(cases))

    def add(self, state: NDArray, action: NDArray, delta: NDArray, row: int) -> None:
        """Record one experience and the case row it became (-1: not retained)."""
        if len(self.pair_counts) == len(self.states):  # no pairs: the case base was empty
            self.pair_cases.append(_EMPTY_INDEX)
            self.pair_errors.append(np.empty(0))
            self.pair_counts.append(0)
        self.states.append(np.array(state, dtype=float))
        self.actions.append(np.array(action, dtype=float))
        self.deltas.append(np.array(delta, dtype=float))
        self.retained.append(int(row))

    def add_batch(
        self, states: NDArray, actions: NDArray, deltas: NDArray, done: Any, n_cases: int
    ) -> None:
        """Record experiences retained at once (:func:`retain_batch`'s ``done``).

        ``n_cases`` is the case base's size after them: the retained ones
        are its last rows, in order.
        """
        m = len(states)
        counts = np.bincount(done.pair_experience, minlength=m)
        bounds = np.concatenate([[0], np.cumsum(counts)]).tolist()
        rows = np.full(m, -1, dtype=np.intp)
        rows[done.retained] = np.arange(n_cases - int(done.retained.sum()), n_cases)
        for i in range(m):
            lo, hi = bounds[i], bounds[i + 1]
            self.pair_cases.append(done.pair_case[lo:hi])
            self.pair_errors.append(done.pair_error[lo:hi])
            self.pair_counts.append(hi - lo)
        self.states.extend(np.array(states, dtype=float))
        self.actions.extend(np.array(actions, dtype=float))
        self.deltas.extend(np.array(deltas, dtype=float))
        self.retained.extend(rows.tolist())

    def take(self) -> Experiences:
        """The batch as arrays; the pending list is emptied."""
        n = len(self.states)
        d, da = self.state_dim, self.action_dim
        batch = Experiences(
            states=np.array(self.states).reshape(n, d),
            actions=np.array(self.actions).reshape(n, da),
            deltas=np.array(self.deltas).reshape(n, d),
            retained=np.array(self.retained, dtype=np.intp),
            pair_experience=np.repeat(np.arange(n, dtype=np.intp), self.pair_counts),
            pair_case=np.concatenate([_EMPTY_INDEX, *self.pair_cases]).astype(np.intp),
            pair_error=np.concatenate([np.empty(0), *self.pair_errors]),
        )
        self._clear()
        return batch

    def restore(self, batch: Experiences) -> None:
        """Refill the pending list from a saved batch (:mod:`casml.learner.model_file`)."""
        self._clear()
        counts = np.bincount(batch.pair_experience, minlength=len(batch)).tolist()
        bounds = np.cumsum([0, *counts])
        for i in range(len(batch)):
            lo, hi = bounds[i], bounds[i + 1]
            self.pair_cases.append(batch.pair_case[lo:hi].copy())
            self.pair_errors.append(batch.pair_error[lo:hi].copy())
            self.pair_counts.append(int(counts[i]))
            self.states.append(batch.states[i].copy())
            self.actions.append(batch.actions[i].copy())
            self.deltas.append(batch.deltas[i].copy())
            self.retained.append(int(batch.retained[i]))
