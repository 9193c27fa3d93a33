"""What the baseline transition models share: regress ``Δs = s' − s`` on ``(s, a)``.

:class:`DeltaModel` owns the :class:`casml.TransitionModel` protocol for a
model that predicts, for a query ``(s, a)``, a set of candidate state
changes: the experience buffer (``fit`` and ``observe``; a refit happens
lazily on the next query after ``observe``, as CASML's HMM), the inputs'
standardisation, the validation of queries, the successor batches, the
episodes' first states and the fixed Gaussian offsets that turn a predicted
mean and covariance into candidates.  The models (``knn_gaussian``, ``gp``,
``mlp_ensemble``) fill in :meth:`DeltaModel._refit` and
:meth:`DeltaModel._deltas`.

Rows of a batch are independent by construction: every reduction over
neighbours, training points or hidden units is a sequential sum or a
:func:`numpy.einsum` (not a BLAS matrix product, whose rounding changes
with the number of rows), so ``successors_batch(S, A)[q]`` equals
``successors(S[q], A[q])`` bit for bit.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ValidationError
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from casml.errors import ConfigError, ConfigIssue, NoPrediction
from casml.learner.successors import Successors, SuccessorsBatch
from casml.learner.trajectory import Trajectory, as_finite_array
from casml.utils.validation import check_generator

if TYPE_CHECKING:
    from casml.learner.model_file import SavedState
    from casml.learner.protocols import SpaceInfo

__all__ = ["DeltaModel", "gaussian_offsets"]


def gaussian_offsets(n: int, dim: int, rng: np.random.Generator) -> NDArray:
    """``n`` standard-normal draws in ``dim`` dimensions, moment-matched.

    The draws are centred and, when ``n > dim``, whitened, so that their mean
    is exactly 0 and their covariance (divided by ``n``) exactly the identity:
    candidates ``μ + L z_k`` then have exactly the predicted mean ``μ`` and
    covariance ``L Lᵀ``.  With ``1 < n <= dim`` each dimension is scaled to
    unit variance instead; ``n == 1`` gives the zero vector (the candidate is
    the mean).

    Parameters
    ----------
    n : int
        Number of draws (candidates), >= 1.
    dim : int
        Their dimension.
    rng : numpy.random.Generator
        Source of the draws.

    Returns
    -------
    ndarray of shape (n, dim)
    """
    if n == 1:
        return np.zeros((1, dim))
    z = rng.standard_normal((n, dim))
    z -= z.mean(axis=0)
    if n > dim:
        values, vectors = np.linalg.eigh(z.T @ z / n)
        z = z @ (vectors / np.sqrt(values)) @ vectors.T
    else:
        z /= np.sqrt((z * z).mean(axis=0))
    return z


def _issues(exc: ValidationError) -> ConfigError:
    return ConfigError(
        [
            ConfigIssue(
                "model." + ".".join(str(p) for p in err["loc"]),
                f"{err['msg']} (got {err['input']!r})",
            )
            for err in exc.errors()
        ]
    )


class DeltaModel(BaseEstimator):
    """Base of the baseline models: candidates ``s + Δ`` from a regression of ``Δs`` on ``(s, a)``.

    Subclasses set :attr:`name` and :attr:`Params` (a frozen pydantic model
    whose fields are the constructor's keyword parameters besides
    ``random_state``) and implement ``_refit(x, y)`` (learn from the
    standardised inputs ``x`` of shape (n, state_dim + action_dim) and the
    state changes ``y`` of shape (n, state_dim)), ``_deltas(x)`` (the
    candidate state changes of standardised queries, shape (n_queries,
    n_candidates, state_dim)) and ``_sizes()`` (``(n_cases,
    n_parameters)``).

    A fitted model is saved (:meth:`save`, :func:`casml.load_model`) as
    its parameters, its random streams' entropy, the experiences it learned
    and what ``_fitted_state()`` returns (the arrays it predicts from: a
    subclass that keeps scikit-learn estimators extracts them there and
    rebuilds them in ``_restore_fitted``); the default refits from the saved
    experiences, which is exact for a deterministic refit.

    Attributes
    ----------
    name : str
        The model's registered name (the config's ``model.name``).
    Params : type of pydantic.BaseModel
        Its parameters.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = BaseModel

    # ------------------------------------------------------------------ parameters
    def _params(self) -> Any:
        values = {k: v for k, v in self.get_params().items() if k != "random_state"}
        try:
            params = self.Params(**values)
        except ValidationError as exc:
            raise _issues(exc) from None
        seed = self.random_state  # type: ignore[attr-defined]
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0
        ):
            raise ConfigError(
                [
                    ConfigIssue(
                        "model.random_state", f"expected an integer >= 0 or None, got {seed!r}"
                    )
                ]
            )
        return params

    def get_config(self) -> dict[str, Any]:
        """The model's ``model`` config section: ``{name: ..., **parameters}``.

        Returns
        -------
        dict
            JSON-able: the name and every parameter, validated.
        """
        return {"name": self.name, **self._params().model_dump(mode="json")}

    def __casml_tags__(self) -> dict[str, bool]:
        """Tags for :func:`casml.testing.check_model` (a seed makes fits repeatable).

        Returns
        -------
        dict of str to bool
            ``deterministic`` only when ``random_state`` is set.
        """
        return {"deterministic": self.random_state is not None}  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ learning
    def _start(self, state_dim: int, action_dim: int) -> None:
        """Validate the parameters, then reset every fitted attribute."""
        params = self._params()
        seed = self.random_state  # type: ignore[attr-defined]
        # None: fresh entropy, kept until the next fit, so refits draw the same offsets
        self._entropy = np.random.SeedSequence(None if seed is None else int(seed)).entropy
        self.params_ = params
        self.state_dim_ = int(state_dim)
        self.action_dim_ = int(action_dim)
        self.n_observations_ = 0
        self._x = np.empty((64, state_dim + action_dim))
        self._y = np.empty((64, state_dim))
        self._initial: list[NDArray] = []
        self._last: NDArray | None = None
        self._stale = True

    def _rng(self, stream: int) -> np.random.Generator:
        """A fresh generator of one of the model's random streams, the same at every refit.

        Stream 0 draws the fixed candidate offsets, stream 1 the fitting's
        random choices (subsamples, bootstraps, initial weights).
        """
        return np.random.default_rng(
            np.random.SeedSequence(self._entropy, spawn_key=(int(stream),))
        )

    def _append(self, x: NDArray, y: NDArray) -> None:
        n = self.n_observations_ + len(x)
        if n > len(self._x):
            size = max(n, 2 * len(self._x))
            for attribute in ("_x", "_y"):
                old = getattr(self, attribute)
                grown = np.empty((size, old.shape[1]))
                grown[: self.n_observations_] = old[: self.n_observations_]
                setattr(self, attribute, grown)
        self._x[self.n_observations_ : n] = x
        self._y[self.n_observations_ : n] = y
        self.n_observations_ = n
        self._stale = True

    def _ensure_fitted(self) -> None:
        check_is_fitted(self, "n_observations_")
        if self._stale:
            self._refit_all()

    def _standardise(self) -> NDArray:
        """Set the inputs' standardisation from the experiences; return them standardised."""
        x = self._x[: self.n_observations_]
        self.x_mean_ = x.mean(axis=0)
        std = x.std(axis=0)
        self.x_scale_ = np.where(std > 0, std, 1.0)
        self.initial_states_ = np.array(self._initial).reshape(-1, self.state_dim_)
        standardised: NDArray = (x - self.x_mean_) / self.x_scale_
        return standardised

    def _refit_all(self) -> None:
        self._refit(self._standardise(), self._y[: self.n_observations_])
        self._stale = False

    def fit(self, trajectories: Iterable[Trajectory]) -> Self:
        """Learn from whole episodes, discarding anything learned before.

        Parameters
        ----------
        trajectories : iterable of casml.Trajectory
            One episode each, of one state and action dimension; lengths may differ.

        Returns
        -------
        self
            Fitted now (the regression is learned here, not on the first query).
        """
        if isinstance(trajectories, Trajectory):
            raise ValueError("trajectories must be an iterable of Trajectory; wrap one in a list")
        episodes = list(trajectories)
        if not episodes:
            raise ValueError("fit needs at least one trajectory, got none")
        ds, da = episodes[0].state_dim, episodes[0].action_dim
        for k, t in enumerate(episodes):
            if not isinstance(t, Trajectory):
                raise ValueError(f"trajectories[{k}] must be a casml.Trajectory")
            if (t.state_dim, t.action_dim) != (ds, da):
                raise ValueError(
                    f"trajectories[{k}] has state/action dimensions {t.state_dim}/{t.action_dim}, "
                    f"trajectories[0] {ds}/{da}"
                )
        self._start(ds, da)
        for t in episodes:
            self._append(np.hstack([t.states[:-1], t.actions]), np.diff(t.states, axis=0))
            self._initial.append(t.states[0].copy())
        self._last = episodes[-1].states[-1].copy()
        self._refit_all()
        return self

    def observe(
        self,
        state: ArrayLike,
        action: ArrayLike,
        next_state: ArrayLike,
        *,
        new_episode: bool | None = None,
    ) -> Self:
        """Learn one experience ``⟨s, a, s'⟩``; the model refits on the next query.

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The state the action was taken in.
        action : array-like of shape (action_dim,)
            The action.
        next_state : array-like of shape (state_dim,)
            The state it led to.
        new_episode : bool or None, default=None
            Whether ``state`` starts an episode (it joins ``initial_states``);
            None: when it is the first experience or differs from the
            previous experience's ``next_state``.

        Returns
        -------
        self
        """
        first = not hasattr(self, "n_observations_")
        s = as_finite_array(state, "state", 1, None if first else self.state_dim_)
        a = as_finite_array(action, "action", 1, None if first else self.action_dim_)
        s1 = as_finite_array(next_state, "next_state", 1, len(s))
        if new_episode is not None and not isinstance(new_episode, bool | np.bool_):
            raise ValueError(f"new_episode must be True, False or None, got {new_episode!r}")
        if first:
            self._start(len(s), len(a))
        if new_episode is None:
            new_episode = self._last is None or not np.array_equal(s, self._last)
        if new_episode or not self._initial:
            self._initial.append(s.copy())
        self._append(np.concatenate([s, a])[None], (s1 - s)[None])
        self._last = s1.copy()
        return self

    # ------------------------------------------------------------------ hooks
    def _refit(self, x: NDArray, y: NDArray) -> None:
        raise NotImplementedError(f"{type(self).__name__}._refit is not implemented")

    def _deltas(self, x: NDArray) -> NDArray:
        raise NotImplementedError(f"{type(self).__name__}._deltas is not implemented")

    def _sizes(self) -> tuple[int, int]:
        raise NotImplementedError(f"{type(self).__name__}._sizes is not implemented")

    # ------------------------------------------------------------------ queries
    @property
    def n_cases_(self) -> int:
        """Experiences the fitted model keeps and queries (0 for a parametric model)."""
        self._ensure_fitted()
        return self._sizes()[0]

    @property
    def n_parameters_(self) -> int:
        """Numbers the fitted model keeps to predict (stored experiences count theirs)."""
        self._ensure_fitted()
        return self._sizes()[1]

    @property
    def initial_states(self) -> NDArray:
        """The first state of every observed episode, shape (n_episodes, state_dim)."""
        self._ensure_fitted()
        out = self.initial_states_.copy()
        out.flags.writeable = False
        return out

    def _queries(self, states: ArrayLike, actions: ArrayLike) -> tuple[NDArray, NDArray]:
        check_is_fitted(self, "n_observations_")
        s = as_finite_array(states, "states", 2, self.state_dim_)
        a = as_finite_array(actions, "actions", 2, self.action_dim_)
        if len(s) != len(a):
            raise ValueError(
                f"states and actions must have the same number of rows, got {len(s)} and {len(a)}"
            )
        self._ensure_fitted()
        return s, a

    def successors(self, state: ArrayLike, action: ArrayLike) -> Successors:
        """The equally likely candidate next states of one query.

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The query state.
        action : array-like of shape (action_dim,)
            The query action.

        Returns
        -------
        casml.Successors
            ``states`` of shape (n_candidates, state_dim); ``probs`` all
            ``1/n_candidates``; ``log_likelihoods`` all 0 (the candidates are
            draws: their density is in how they spread); ``cases`` all -1.
        """
        check_is_fitted(self, "n_observations_")
        s = as_finite_array(state, "state", 1, self.state_dim_)
        a = as_finite_array(action, "action", 1, self.action_dim_)
        return self.successors_batch(s[None], a[None])[0]

    def successors_batch(self, states: ArrayLike, actions: ArrayLike) -> SuccessorsBatch:
        """The candidates of many queries at once; ``batch[q]`` equals ``successors(q)``.

        Parameters
        ----------
        states : array-like of shape (n_queries, state_dim)
            The query states.
        actions : array-like of shape (n_queries, action_dim)
            The query actions.

        Returns
        -------
        casml.SuccessorsBatch
            ``n_candidates`` rows per query, in query order, bit for bit those
            of :meth:`successors`.
        """
        s, a = self._queries(states, actions)
        x = (np.hstack([s, a]) - self.x_mean_) / self.x_scale_
        deltas = self._deltas(x) if len(x) else np.empty((0, 1, self.state_dim_))
        k = deltas.shape[1]
        candidates = (s[:, None, :] + deltas).reshape(-1, self.state_dim_)
        n = len(candidates)
        return SuccessorsBatch(
            states=candidates,
            probs=np.full(n, 1.0 / k),
            log_likelihoods=np.zeros(n),
            cases=np.full(n, -1, dtype=np.intp),
            offsets=np.arange(0, n + 1, k, dtype=np.intp),
        )

    def sample(self, state: ArrayLike, action: ArrayLike, rng: np.random.Generator) -> NDArray:
        """One successor drawn from :meth:`successors` (one uniform draw from ``rng``).

        Parameters
        ----------
        state : array-like of shape (state_dim,)
            The current state.
        action : array-like of shape (action_dim,)
            The action taken in it.
        rng : numpy.random.Generator
            Source of the draw.

        Returns
        -------
        ndarray of shape (state_dim,)
        """
        return self.successors(state, action).sample(rng)

    def sample_initial(self, rng: np.random.Generator) -> NDArray:
        """A uniform draw from the episodes' first states (:attr:`initial_states`).

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the draw.

        Returns
        -------
        ndarray of shape (state_dim,)
            A copy, which the caller may modify.
        """
        initial = self.initial_states
        check_generator(rng)
        if not len(initial):
            raise NoPrediction("no episode start observed: no initial state to draw")
        return initial[int(rng.integers(len(initial)))].copy()

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "n_observations_")

    # ------------------------------------------------------------------ saving
    def _fitted_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """What the fitted regression predicts from, beyond the experiences (default: nothing)."""
        return {}, {}

    def _restore_fitted(
        self, x: NDArray, meta: Mapping[str, Any], arrays: Mapping[str, NDArray]
    ) -> None:
        """Rebuild the fitted regression from :meth:`_fitted_state`'s output (default: refit).

        ``x`` holds the standardised inputs of every experience.
        """
        self._refit(x, self._y[: self.n_observations_])

    def save(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: SpaceInfo | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write the fitted model to one ``.npz`` file, atomically (no pickle).

        :func:`casml.load_model` reads it back into a model whose
        :meth:`successors` and :meth:`successors_batch` answer bit for bit
        as this one's, and that learns on (:meth:`observe`) alike.

        Parameters
        ----------
        path : str or path-like
            The file (``.npz``); its folder is created if missing.
        metadata : casml.SpaceInfo, optional
            Names, units and bounds of the states and actions, kept in the header.
        info : mapping, optional
            JSON-able provenance kept in the header.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        from casml.learner.model_file import save_model

        return save_model(self, path, name=self.name, metadata=metadata, info=info)

    def get_state(self) -> tuple[dict[str, Any], dict[str, NDArray]]:
        """The fitted model as plain data: a JSON-able dict and named arrays.

        A model that learned since its last fit (:meth:`observe`) is refitted
        first, as the next query would.

        Returns
        -------
        meta : dict
            ``params`` (the config section without the name),
            ``random_state``, ``entropy`` (the seed of the model's random
            streams, a decimal string: refits draw the same offsets and
            subsets), ``n_observations``, ``has_last`` and ``fitted`` (the
            subclass's own JSON state).
        arrays : dict of str to ndarray
            ``inputs`` (n_observations, state_dim + action_dim), ``deltas``
            (n_observations, state_dim), ``initial_states`` (n_episodes,
            state_dim), ``last_state`` (state_dim,) or (0,), and the
            subclass's arrays as ``fitted.<name>``.
        """
        self._ensure_fitted()
        n = self.n_observations_
        fitted_meta, fitted_arrays = self._fitted_state()
        config = self.get_config()
        config.pop("name")
        meta = {
            "params": config,
            "random_state": None if self.random_state is None else int(self.random_state),  # type: ignore[attr-defined]
            "entropy": str(self._entropy),
            "n_observations": int(n),
            "has_last": self._last is not None,
            "fitted": fitted_meta,
        }
        arrays = {
            "inputs": self._x[:n].copy(),
            "deltas": self._y[:n].copy(),
            "initial_states": np.array(self._initial).reshape(-1, self.state_dim_),
            "last_state": self._last.copy() if self._last is not None else np.empty(0),
            **{"fitted." + k: np.asarray(v) for k, v in fitted_arrays.items()},
        }
        return meta, arrays

    @classmethod
    def from_state(cls, state: SavedState) -> Self:
        """Rebuild a fitted model from a saved one (the hook of :func:`casml.load_model`).

        Parameters
        ----------
        state : casml.learner.model_file.SavedState
            The file's header and arrays, checked against each other.

        Returns
        -------
        DeltaModel
            The fitted model.

        Raises
        ------
        casml.ModelFileError
            For a state whose parameters or arrays disagree with the header.
        """
        meta = state.meta
        ds, da = int(state.header["state_dim"]), int(state.header["action_dim"])
        for key in ("params", "entropy", "n_observations", "has_last", "fitted"):
            if key not in meta:
                raise state.error(f"state.{key}", "missing from the saved model's state")
        try:
            params = cls.Params(**meta["params"]).model_dump()  # JSON lists back to tuples
            model = cls(**params, random_state=meta["random_state"])
            model._start(ds, da)
            model._entropy = int(meta["entropy"])
        except ValidationError as exc:
            raise state.error("state.params", str(_issues(exc))) from None
        except (TypeError, ValueError) as exc:
            raise state.error("state.params", str(exc)) from None
        n = state.value("n_observations", int, minimum=1)
        has_last = state.value("has_last", bool)
        model._append(state.array("inputs", (n, ds + da)), state.array("deltas", (n, ds)))
        model._initial = [row.copy() for row in state.array("initial_states", (None, ds))]
        last = state.array("last_state", (ds,) if has_last else (0,))
        model._last = last.copy() if has_last else None
        x = model._standardise()
        fitted = {
            k[len("fitted.") :]: v for k, v in state.arrays.items() if k.startswith("fitted.")
        }
        try:
            model._restore_fitted(x, meta["fitted"], fitted)
        except (KeyError, TypeError, ValueError) as exc:
            raise state.error("fitted", f"cannot rebuild the fitted {cls.name}: {exc}") from None
        model._stale = False
        return model
