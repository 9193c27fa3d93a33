"""The four strategy protocols of the CBR cycle and the base class of strategies.

CASML's retrieve, reuse, retain and score steps are pluggable.  A strategy is
a small value object: it is built from a frozen pydantic ``Params`` model
(validated at construction) and holds no fitted state, except the scorer,
which is fitted to the observed states.  The built-in strategies live in
:mod:`casml.plugins`; third-party ones register through the plugin hooks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from casml.errors import ConfigError
from casml.validation import issues_from_validation_error, numbers_only

if TYPE_CHECKING:
    from casml.case_base import CaseBase

__all__ = [
    "STRATEGY_KINDS",
    "Params",
    "Retention",
    "Retrieval",
    "Reuse",
    "Scorer",
    "Strategy",
]

STRATEGY_KINDS = ("retrieval", "reuse", "retention", "scoring")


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
        case_base : casml.case_base.CaseBase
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
        case_base : casml.case_base.CaseBase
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
    """

    def similar(self, case_base: CaseBase, cases: NDArray, actions: NDArray) -> NDArray:
        """Tell which retrieved cases have an action similar to the query action.

        Parameters
        ----------
        case_base : casml.case_base.CaseBase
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
        case_base : casml.case_base.CaseBase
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
