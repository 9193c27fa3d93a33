"""The strategy protocols of the CBR cycle and the base class of strategies.

CASML's retrieve, reuse, retain and score steps are pluggable, and so is the
optional revise step (:class:`Revision`, none by default).  A strategy is
a small value object: it is built from a frozen pydantic ``Params`` model
(validated at construction) and holds no fitted state, except the scorer,
which is fitted to the observed states.  The built-in strategies live in
:mod:`casml.plugins`; third-party ones register through the plugin hooks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from casml.errors import ConfigError, ConfigIssue
from casml.learner.distances import FitData, is_relative, resolve_distance
from casml.utils.validation import issues_from_validation_error, numbers_only

if TYPE_CHECKING:
    from collections.abc import Callable

    from casml.learner.case_base import CaseBase

__all__ = [
    "ALL_STRATEGY_KINDS",
    "OPTIONAL_STRATEGY_KINDS",
    "STRATEGY_KINDS",
    "CaseEdit",
    "Experiences",
    "Params",
    "Retention",
    "Retrieval",
    "Reuse",
    "Revision",
    "RevisionContext",
    "RevisionSequence",
    "Scorer",
    "Strategy",
]

STRATEGY_KINDS = ("retrieval", "reuse", "retention", "scoring")
"""The strategy kinds every CASML model has (each with a default)."""

OPTIONAL_STRATEGY_KINDS = ("revision",)
"""Strategy kinds a model may go without: ``None`` (the default) means no such step."""

ALL_STRATEGY_KINDS = STRATEGY_KINDS + OPTIONAL_STRATEGY_KINDS
"""Every strategy kind, required ones first."""


class Params(BaseModel):
    """Base of every strategy's parameter model: frozen, unknown keys forbidden.

    Numeric fields take numbers only: pydantic would read ``True`` as 1 and
    ``"0.1"`` as 0.1, so ``radius=True`` would silently mean one metre.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    _numbers_only = field_validator("*", mode="before")(numbers_only)


class Strategy:
    """Base class of strategies: validated parameters, value semantics.

    Subclasses set ``kind`` (one of ``STRATEGY_KINDS``), ``name`` (the name a
    config uses) and ``Params`` (a :class:`Params` subclass).  Annotating
    ``params: Params`` after the nested class tells type checkers its fields;
    mypy then needs the base spelled ``class Params(strategies.Params)``, as
    it cannot resolve ``class Params(Params)`` next to that annotation.  A
    subclass documents the fields of its ``Params`` under Parameters in its
    class docstring: they are what ``**kwargs`` takes.

    Parameters
    ----------
    params : Params, optional
        A ready parameter model; otherwise ``**kwargs`` are validated into one.
    **kwargs
        Parameter values by name.

    Raises
    ------
    casml.ConfigError
        (a ``ValueError``) naming ``<kind>.<parameter>`` and the expected form.
    """

    kind: ClassVar[str] = ""
    name: ClassVar[str] = ""
    Params: ClassVar[type[Params]] = Params
    distances: ClassVar[tuple[tuple[str, str], ...]] = ()
    """The parameters that are distances (:data:`casml.learner.distances.Distance`), as
    ``(name, compares)`` pairs: what each compares, ``"states"`` or ``"state_changes"``."""

    def __init__(self, params: BaseModel | None = None, /, **kwargs: Any) -> None:
        if params is not None and kwargs:
            raise TypeError("pass either a Params model or keyword parameters, not both")
        if params is None or not isinstance(params, self.Params):
            values = kwargs if params is None else params.model_dump()
            try:
                params = self.Params(**values)
            except ValidationError as exc:
                raise ConfigError(issues_from_validation_error(exc, prefix=self.kind)) from None
        self.params = params

    def __getattr__(self, item: str) -> Any:
        # parameters read as attributes: strategy.radius
        params = self.__dict__.get("params")
        if params is not None and item in type(params).model_fields:
            return getattr(params, item)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {item!r}")

    def validate_dimensions(self, state_dim: int, action_dim: int) -> None:
        """Check that the strategy's parameters suit the data's dimensions.

        Called by the learner before it learns anything, so that a parameter
        that cannot fit the data fails at once with its name rather than deep
        inside a query; the default accepts every dimension.

        Parameters
        ----------
        state_dim : int
            Dimension of a state (3 for the Nao arm's hand position).
        action_dim : int
            Dimension of an action.

        Raises
        ------
        casml.ConfigError
            In an override, naming ``<kind>.<parameter>``, when the
            parameters cannot work with these dimensions.
        """

    def get_config(self) -> dict[str, Any]:
        """The config section that rebuilds this strategy: ``{"name": ..., **params}``."""
        return {"name": self.name, **self.params.model_dump()}

    def distance(self, name: str) -> float:
        """The absolute value of the distance parameter ``name``.

        Parameters
        ----------
        name : str
            A parameter listed in :attr:`distances`.

        Returns
        -------
        float
            Its value, in state units (or a retrieval's scaled units).

        Raises
        ------
        casml.ConfigError
            Naming ``<kind>.<name>`` while it is still relative: only
            :meth:`casml.CASML.fit` knows the data that resolves it.
        """
        value = getattr(self.params, name)
        if is_relative(value):
            raise ConfigError(
                [
                    ConfigIssue(
                        f"{self.kind}.{name}",
                        f"the relative distance '{value}' is resolved from the data by "
                        "CASML.fit; a strategy used on its own needs an absolute value",
                    )
                ]
            )
        return float(value)

    def distance_scale(self, states: NDArray) -> NDArray | None:
        """The per-dimension divisor of states before this strategy measures distances.

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            The fit's states.

        Returns
        -------
        ndarray of shape (state_dim,) or None
            None (the default): distances in state units.
        """
        return None

    def resolved(self, data: FitData) -> tuple[Strategy, dict[str, float]]:
        """This strategy for one fit's data: every relative distance made absolute.

        Called by :meth:`casml.CASML.fit` once, before anything is learned.

        Parameters
        ----------
        data : casml.learner.distances.FitData
            Every state, action and state change of the fit.

        Returns
        -------
        strategy : Strategy
            ``self`` when no parameter is relative, else a new strategy of
            the same class with absolute values.
        values : dict of str to float
            ``{"<kind>.<parameter>": absolute value}`` of each resolved one.

        Raises
        ------
        casml.ConfigError
            Naming ``<kind>.<parameter>`` when a distance resolves to a value
            its parameter refuses (0 for a radius, on data that does not vary).
        """
        relative = {n: c for n, c in self.distances if is_relative(getattr(self.params, n))}
        if not relative:
            return self, {}
        scale = self.distance_scale(data.states)
        values = {
            n: resolve_distance(getattr(self.params, n), data, c, scale=scale)  # type: ignore[arg-type]
            for n, c in relative.items()
        }
        try:
            strategy = type(self)(**{**self.params.model_dump(), **values})
        except ConfigError as exc:
            raise ConfigError(
                [
                    ConfigIssue(
                        issue.path,
                        f"{issue.message}: the relative distance "
                        f"'{getattr(self.params, issue.path.rpartition('.')[2], '')}' resolves "
                        f"to {values.get(issue.path.rpartition('.')[2], float('nan')):g} on "
                        "this data (its vectors do not vary); give an absolute value",
                    )
                    for issue in exc.errors
                ]
            ) from None
        return strategy, {f"{self.kind}.{n}": v for n, v in values.items()}

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.params == self.params  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), self.params))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.model_dump().items())
        return f"{type(self).__name__}({args})"


@runtime_checkable
class Retrieval(Protocol):
    """Finds the cases whose state is near a query state (C_S)."""

    def retrieve(self, case_base: CaseBase, state: NDArray) -> NDArray:
        """Indices of the cases retrieved for one query state.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search; its ``index`` answers neighbour queries.
        state : ndarray of shape (state_dim,)
            The query state, in the case states' units.

        Returns
        -------
        ndarray of intp, shape (n_retrieved,)
            Row indices into ``case_base``; may be empty.
        """
        ...

    def retrieve_batch(self, case_base: CaseBase, states: NDArray) -> tuple[NDArray, NDArray]:
        """Retrieve the cases of many query states at once, as (query, case) pairs.

        The learner calls this for batched rollouts; it must agree with
        :meth:`retrieve` query by query.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases to search.
        states : ndarray of shape (n_queries, state_dim)
            The query states.

        Returns
        -------
        query_index, case_index : ndarray of intp, each of shape (n_pairs,)
            The pairs, sorted by query index.
        """
        ...


@runtime_checkable
class Reuse(Protocol):
    """Keeps the retrieved cases whose action is similar to the query's (C_A).

    A reuse strategy may also define ``adapt(case_base, cases, actions)``,
    returning the state changes of shape (len(cases), state_dim) the cases
    predict for the query actions; without it, a case predicts its own ``Δs``.
    One that adapts to the query state too defines ``adapt_at(case_base,
    cases, states, actions)`` (states and actions: one row, or one per case),
    which the learner then calls instead, with the query states.
    """

    def similar(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """Tell which retrieved cases have an action similar to the query action.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases; its ``actions`` (and cached ``action_units``) are read.
        cases : ndarray of intp, shape (n,)
            Indices of the retrieved cases.
        actions : ndarray of shape (n, action_dim) or (action_dim,)
            The query action of each case (row i for ``cases[i]``), or one
            query action shared by all of them.

        Returns
        -------
        ndarray of bool, shape (n,)
            True where case ``cases[i]``'s action is similar to its query action.
        """
        ...


@runtime_checkable
class Retention(Protocol):
    """Decides whether a new experience is added to the case base."""

    def should_retain(
        self,
        case_base: CaseBase,
        reused: NDArray,
        state: NDArray,
        delta: NDArray,
        predicted: NDArray,
    ) -> bool:
        """Decide whether the experience ``⟨state, action, delta⟩`` joins the case base.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases before the new one.
        reused : ndarray of intp, shape (n_reused,)
            C_A of the new experience: the cases retrieved and reused for it.
        state : ndarray of shape (state_dim,)
            The experience's state.
        delta : ndarray of shape (state_dim,)
            Its observed state change ``s' - s``.
        predicted : ndarray of shape (n_reused, state_dim)
            The state changes the reused cases predict for it.

        Returns
        -------
        bool
            True to add the experience as a new case.
        """
        ...


@runtime_checkable
class Scorer(Protocol):
    """Scores candidate successors; probabilities are a softmax of the scores."""

    def fit(self, states: NDArray, lengths: NDArray, rng: np.random.Generator) -> Self:
        """Fit the scorer to every observed state.

        Parameters
        ----------
        states : ndarray of shape (n_observations, state_dim)
            Every observed state, episodes concatenated.
        lengths : ndarray of int, shape (n_episodes,)
            Number of observations in each episode; sums to ``n_observations``.
        rng : numpy.random.Generator
            Source of any randomness (e.g. an initialisation), so that one
            model seed gives one fitted scorer.

        Returns
        -------
        Self
            The fitted scorer.
        """
        ...

    def log_likelihood(
        self, states: NDArray, candidates: NDArray, query_index: NDArray | None = None
    ) -> NDArray:
        """Log-likelihood of each two-step sequence ⟨states[query_index[j]], candidates[j]⟩.

        Parameters
        ----------
        states : ndarray of shape (n_queries, state_dim)
            The query states.
        candidates : ndarray of shape (n_candidates, state_dim)
            The candidate successors of all queries.
        query_index : ndarray of intp, shape (n_candidates,), optional
            The query of each candidate; None means every candidate belongs to
            query 0 (the single-query fast path).

        Returns
        -------
        ndarray of shape (n_candidates,)
            Log-likelihoods; the learner turns them into probabilities per query
            with a softmax, so only differences within a query matter.
        """
        ...


_NO_INDEX = np.empty(0, dtype=np.intp)


@dataclass(frozen=True)
class Experiences:
    """A batch of experiences the learner has just learned, for a revision strategy.

    One batch is one episode of :meth:`casml.CASML.fit` (or the experiences
    :meth:`casml.CASML.observe` received since the last revision).  Besides
    the experiences themselves it holds what retention computed for each of
    them: the reused cases ``C_A`` and how far each one's prediction was
    from the observed change.  Case indices are rows of the case base as it
    is when :meth:`Revision.revise` is called (only appends happened since).

    Parameters
    ----------
    states : ndarray of shape (n_experiences, state_dim)
        The experiences' states ``s``.
    actions : ndarray of shape (n_experiences, action_dim)
        Their actions ``a``.
    deltas : ndarray of shape (n_experiences, state_dim)
        Their observed changes ``Δs = s' - s``.
    retained : ndarray of intp, shape (n_experiences,)
        The case row each experience became, or -1 where retention did not
        keep it.
    pair_experience : ndarray of intp, shape (n_pairs,)
        For each (experience, reused case) pair of the batch, the experience
        (row of ``states``), sorted.
    pair_case : ndarray of intp, shape (n_pairs,)
        The reused case of each pair (row of the case base).
    pair_error : ndarray of shape (n_pairs,)
        ``‖Δŝ_c - Δs‖``: the Euclidean distance between the change the case
        predicted for the experience and the observed one (state units).
    """

    states: NDArray
    actions: NDArray
    deltas: NDArray
    retained: NDArray
    pair_experience: NDArray = field(default_factory=lambda: _NO_INDEX)
    pair_case: NDArray = field(default_factory=lambda: _NO_INDEX)
    pair_error: NDArray = field(default_factory=lambda: np.empty(0))

    def __len__(self) -> int:
        return len(self.states)


@dataclass(frozen=True)
class RevisionContext:
    """What a revision strategy may ask of the learner besides the case base.

    Parameters
    ----------
    reused : callable
        ``reused(states, actions) -> (query_index, case_index)``: C_A of many
        queries as pairs sorted by query (the learner's retrieval and reuse,
        batched and memory-bounded), over the current case base.
    predict : callable
        ``predict(cases, actions, states=None) -> deltas``: the changes of
        shape (len(cases), state_dim) the cases predict for the actions (one
        row per case), as the learner's reuse adapts them; with ``states``
        (one row per case), at those query states (a reuse's ``adapt_at``).
    rng : numpy.random.Generator
        The source of every random choice of this revision; the learner
        derives it from its ``random_state`` and the number of revisions so
        far, so one seed gives one revised case base.
    n_observations : int
        Experiences observed so far, this batch included.
    """

    reused: Callable[[NDArray, NDArray], tuple[NDArray, NDArray]]
    predict: Callable[..., NDArray]
    rng: np.random.Generator
    n_observations: int


@dataclass(frozen=True)
class CaseEdit:
    """Changes to a case base that a revision strategy asks for.

    Applied by :meth:`casml.learner.case_base.CaseBase.edit` in this order: the rows
    ``rows`` are overwritten with the new ``states``/``actions``/``deltas``
    (all indices refer to the case base before the edit), then the rows
    where ``keep`` is False are deleted; the remaining rows keep their
    relative order, and the neighbour index is rebuilt once.

    Parameters
    ----------
    keep : ndarray of bool, shape (n_cases,) or None
        Rows to keep; None keeps all.
    rows : ndarray of intp, shape (n_replaced,)
        Distinct rows to overwrite; may be empty.
    states : ndarray of shape (n_replaced, state_dim) or None
        Their new states.
    actions : ndarray of shape (n_replaced, action_dim) or None
        Their new actions.
    deltas : ndarray of shape (n_replaced, state_dim) or None
        Their new changes.
    """

    keep: NDArray | None = None
    rows: NDArray = field(default_factory=lambda: _NO_INDEX)
    states: NDArray | None = None
    actions: NDArray | None = None
    deltas: NDArray | None = None

    @property
    def is_empty(self) -> bool:
        """Whether the edit changes nothing (no row replaced, every row kept)."""
        return len(self.rows) == 0 and (self.keep is None or bool(self.keep.all()))


@runtime_checkable
class Revision(Protocol):
    """Revises the case base after retention (the paper's future work, §7).

    The learner calls :meth:`revise` after each learned batch of
    experiences (an episode of :meth:`casml.CASML.fit`; in
    :meth:`casml.CASML.observe`, when a new episode starts, and on
    :meth:`casml.CASML.revise`), so its cost is amortised over the batch.
    A revision strategy may keep per-case state (counts, running errors);
    it then returns an edit and updates that state as if the edit were
    applied, which the learner does at once.
    """

    def revise(
        self, case_base: CaseBase, experiences: Experiences, context: RevisionContext
    ) -> CaseEdit | None:
        """Decide which cases to delete or replace after a batch of experiences.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases, the batch's retained ones included.
        experiences : Experiences
            The batch just learned, with retention's reused pairs.
        context : RevisionContext
            The learner's batched retrieval and reuse, and a seeded generator.

        Returns
        -------
        CaseEdit or None
            The changes; None (or an empty edit) changes nothing.
        """
        ...


def _remap(experiences: Experiences, keep: NDArray) -> Experiences:
    """The batch with case rows renumbered after the rows where ``keep`` is False went."""
    new_row = np.cumsum(keep) - 1
    live = keep[experiences.pair_case]
    retained = experiences.retained
    retained = np.where(retained >= 0, np.where(keep[retained], new_row[retained], -1), -1)
    return Experiences(
        states=experiences.states,
        actions=experiences.actions,
        deltas=experiences.deltas,
        retained=retained.astype(np.intp),
        pair_experience=experiences.pair_experience[live],
        pair_case=new_row[experiences.pair_case[live]].astype(np.intp),
        pair_error=experiences.pair_error[live],
    )


class RevisionSequence:
    """Several revision strategies run one after the other on each batch.

    What ``CASML(revision=[spec, spec, ...])`` resolves to: each step's edit
    is applied to the case base before the next step sees it (one index
    rebuild per step that changes something), and the batch's case rows are
    renumbered for the deletions (pairs of a deleted case are dropped; a
    replaced case keeps its pairs, with the errors of what it was).  A step
    with per-case state defines ``forget(keep)``, which the sequence calls
    when another step deletes cases (``keep``: the rows kept).

    Parameters
    ----------
    steps : sequence of Strategy
        Revision strategies (``kind == "revision"``), in order.

    Attributes
    ----------
    steps : tuple of Strategy
        The strategies.
    """

    kind = "revision"
    name = "sequence"

    def __init__(self, steps: Any) -> None:
        self.steps = tuple(steps)

    def revise(
        self, case_base: CaseBase, experiences: Experiences, context: RevisionContext
    ) -> CaseEdit | None:
        """Run every step on the batch, applying each one's edit before the next.

        Parameters
        ----------
        case_base : casml.learner.case_base.CaseBase
            The cases after retention of the batch; edited in place.
        experiences : Experiences
            The batch.
        context : RevisionContext
            Shared by the steps.

        Returns
        -------
        None
            The edits are already applied.
        """
        for step in self.steps:
            edit = step.revise(case_base, experiences, context)
            if edit is None or edit.is_empty:
                continue
            case_base.edit(edit.keep, edit.rows, edit.states, edit.actions, edit.deltas)
            if edit.keep is not None and not edit.keep.all():
                experiences = _remap(experiences, edit.keep)
                for other in self.steps:  # per-case state of the others follows the deletion
                    forget = getattr(other, "forget", None)
                    if other is not step and forget is not None:
                        forget(edit.keep)
        return None

    def validate_dimensions(self, state_dim: int, action_dim: int) -> None:
        """Each step's check of the data's dimensions (:meth:`Strategy.validate_dimensions`).

        Parameters
        ----------
        state_dim : int
            Dimension of a state.
        action_dim : int
            Dimension of an action.
        """
        for step in self.steps:
            step.validate_dimensions(state_dim, action_dim)

    def get_config(self) -> list[dict[str, Any]]:
        """The steps' config sections, in order: what ``revision: [...]`` rebuilds."""
        return [step.get_config() for step in self.steps]

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """Every step's state, for a saved model: arrays under ``<step>.<name>``.

        Returns
        -------
        meta : dict
            ``{"steps": [meta or None, ...]}``, one per step (None: no state).
        arrays : dict of str to ndarray
            Each step's arrays, prefixed by its position.
        """
        from casml.learner.strategy_state import strategy_state

        metas: list[Any] = []
        arrays: dict[str, NDArray] = {}
        for i, step in enumerate(self.steps):
            state = strategy_state(step, f"revision[{i}]")
            if state is None:
                metas.append(None)
                continue
            metas.append(state[0])
            arrays.update({f"{i}.{k}": v for k, v in state[1].items()})
        return {"steps": metas}, arrays

    def set_state(self, meta: dict[str, Any], arrays: dict[str, NDArray]) -> None:
        """Restore what :meth:`get_state` gave.

        Parameters
        ----------
        meta : dict
            :meth:`get_state`'s first value.
        arrays : dict of str to ndarray
            Its second value.

        Raises
        ------
        ValueError
            For another number of steps, or a step's own refusal.
        """
        metas = meta.get("steps")
        if not isinstance(metas, list) or len(metas) != len(self.steps):
            raise ValueError(f"steps must list {len(self.steps)} states, got {metas!r}")
        for i, (step, own_meta) in enumerate(zip(self.steps, metas, strict=True)):
            own = {k[len(f"{i}.") :]: v for k, v in arrays.items() if k.startswith(f"{i}.")}
            if own_meta is None:
                continue
            set_state = getattr(step, "set_state", None)
            if set_state is None:
                raise ValueError(f"step {i} ({step.name!r}) has saved state but no set_state")
            set_state(own_meta, own)

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.steps == self.steps  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), self.steps))

    def __repr__(self) -> str:
        return f"RevisionSequence({list(self.steps)!r})"
