"""Saved models: one ``.npz`` archive of arrays with a JSON header, never a pickle.

A saved model is data, never code (skops' rationale for not pickling
models): :func:`load_model` reads it with ``numpy.load(allow_pickle=False)``
and builds the model from its registered class, so loading a file runs no
code of the file's choosing.

The file (format version 1)
---------------------------
One ``numpy.savez`` archive (uncompressed; a compressed one reads the same):

* ``header``: a ``uint8`` array holding UTF-8 JSON, an object with
  ``format`` (``"casml.learner.model"``), ``format_version`` (``1``),
  ``casml_version`` (the casml that wrote it), ``model`` (the model's
  registered name, ``"casml"``), ``state_dim``, ``action_dim``,
  ``metadata`` (the spaces' names, units and bounds,
  :meth:`casml.SpaceInfo.to_dict` with ``null`` for an infinite bound, or
  ``null``), ``step_seconds`` (the duration of a step, or ``null``),
  ``info`` (free provenance, e.g. what ``casml fit`` learned from),
  ``state`` (the model's own JSON state) and ``arrays``: every other
  array of the archive with its ``dtype`` (numpy's ``dtype.str``, e.g.
  ``"<f8"``) and ``shape``;
* the model's arrays, exactly the ones ``arrays`` lists.

A run with ``save_models: true`` keeps each unit's model inside the unit's
own ``units/<unit>.npz``, under the prefix ``model.`` (``model.header``,
``model.case_states``, ...); :func:`load_model` reads such a file as well.

For :class:`casml.CASML`, ``state`` holds ``params`` (every strategy's
config, :meth:`casml.CASML.get_config`, with ``random_state`` and
``brute_force_threshold``), the counts (``n_cases``, ``n_observations``,
``n_episodes``), the retrieval's state scale (``state_scale_pending``,
``state_scale_count``; the scale itself is the array ``state_scale``, absent
without one), each strategy's own state (``strategies``), and
``data_bounds`` (per-dimension minimum and maximum of the observed states
and of the case actions); the arrays are ``case_states``, ``case_actions``,
``case_deltas`` (the case base), ``case_action_norms`` (each case's
``‖a‖`` as the learner computed it), ``observed_states`` and
``episode_lengths`` (every observed state, episode after episode: the
scorer's data; the first state of each episode is the model's initial
states), ``state_scale`` and the strategies' arrays as
``<kind>.<name>`` (``scoring.means``).

Hooks
-----
A strategy owns its fitted state through ``get_state() -> (meta, arrays)``
(a JSON-able dict and a dict of arrays) and ``set_state(meta, arrays)``;
without them it is saved by its config alone when it has nothing else: its
instance holds only ``params``, or its class says ``stateless = True``.
Anything else is refused at save time, naming the strategy.

A model class is saved by :func:`save_model` when it has ``get_state()``
(the same pair of dicts) and is loaded by :func:`load_model` through its
classmethod ``from_state(state)``, which receives a :class:`SavedState`;
:func:`load_model` finds the class by the header's model name in the
registry.
"""

from __future__ import annotations

import io
import json
import math
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import ConfigError, ModelFileError
from casml.learner.strategies import STRATEGY_KINDS as _STRATEGY_KINDS

if TYPE_CHECKING:
    from casml.learner.model import CASML
    from casml.learner.protocols import SpaceInfo
    from casml.registry import Registry

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "UNIT_PREFIX",
    "SavedState",
    "casml_from_state",
    "casml_state",
    "load_model",
    "model_arrays",
    "read_header",
    "save_model",
    "strategy_state",
]

FORMAT = "casml.learner.model"
"""The ``format`` of a saved model's header."""

FORMAT_VERSION = 1
"""The format version this casml writes and reads."""

HEADER = "header"
"""The archive member holding the JSON header."""

UNIT_PREFIX = "model."
"""The prefix of a model's arrays inside a run unit's ``.npz`` (``save_models: true``)."""


# --------------------------------------------------------------------------- strategies
def strategy_state(strategy: Any, kind: str) -> tuple[dict[str, Any], dict[str, NDArray]] | None:
    """A strategy's fitted state for a saved model, or None when it has none.

    Parameters
    ----------
    strategy : casml.learner.strategies.Strategy
        A strategy of a fitted model.
    kind : str
        Its kind (``"retrieval"``, ...), for the messages.

    Returns
    -------
    (dict, dict of str to ndarray) or None
        What its ``get_state()`` returns; None for a strategy without
        ``get_state`` that holds nothing but its ``params`` or declares
        ``stateless = True``.

    Raises
    ------
    casml.ModelFileError
        (field ``kind``) for a strategy with other attributes and no
        ``get_state``, or a ``get_state`` that returns something else than
        a JSON-able dict and a dict of numeric arrays.
    """
    cls = type(strategy)
    label = (
        f"{kind} strategy {getattr(strategy, 'name', '?')!r} ({cls.__module__}.{cls.__qualname__})"
    )
    get_state = getattr(strategy, "get_state", None)
    if get_state is None:
        if getattr(cls, "stateless", False) is True:
            return None
        extra = sorted(set(vars(strategy)) - {"params"})
        if not extra:
            return None
        raise ModelFileError(
            "(model)",
            kind,
            f"cannot save the {label}: it holds state ({', '.join(extra)}) but has no "
            "get_state()/set_state() methods; add them, or declare 'stateless = True' on the "
            "class if that state is rebuilt on demand (docs/plugins.md, Strategy contracts)",
        )
    result = get_state()
    if not (
        isinstance(result, tuple)
        and len(result) == 2
        and isinstance(result[0], dict)
        and isinstance(result[1], dict)
    ):
        raise ModelFileError(
            "(model)", kind, f"{label}.get_state() must return (dict, dict of ndarray)"
        )
    meta, arrays = result
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(
            "(model)", kind, f"{label}.get_state() returned a meta dict that is not JSON: {exc}"
        ) from None
    checked = {}
    for name, value in arrays.items():
        array = np.asarray(value)
        if not isinstance(name, str) or not name or array.dtype.hasobject:
            raise ModelFileError(
                "(model)",
                kind,
                f"{label}.get_state() returned array {name!r} of dtype {array.dtype}: arrays "
                "must have non-empty string names and numeric, boolean or string dtypes",
            )
        checked[name] = array
    return meta, checked


# --------------------------------------------------------------------------- the state
@dataclass(frozen=True)
class SavedState:
    """What a model class's ``from_state`` receives from :func:`load_model`.

    Parameters
    ----------
    path : str
        The file, for messages.
    header : dict
        The whole JSON header.
    arrays : mapping of str to ndarray
        The model's arrays by their names in the header's ``arrays`` (without
        a unit file's prefix), each already checked against its ``dtype``
        and ``shape`` there.
    registry : casml.registry.Registry
        Where strategy and model names are looked up.
    registry_arg : object
        What the caller passed as ``registry`` (None for the built-ins), for
        a model's own ``registry`` parameter.

    Attributes
    ----------
    meta : dict
        ``header["state"]``, the model's own JSON state.
    """

    path: str
    header: dict[str, Any]
    arrays: Mapping[str, NDArray]
    registry: Registry
    registry_arg: Any = None

    @property
    def meta(self) -> dict[str, Any]:
        """The model's own JSON state, ``header["state"]``."""
        state = self.header.get("state")
        return state if isinstance(state, dict) else {}

    def error(self, field: str, message: str) -> ModelFileError:
        """The error to raise for a problem in this file.

        Parameters
        ----------
        field : str
            The array or header key at fault.
        message : str
            What is wrong.

        Returns
        -------
        casml.ModelFileError
        """
        return ModelFileError(self.path, field, message)

    def value(self, key: str, kind: type | tuple[type, ...], *, minimum: int | None = None) -> Any:
        """A value of the model's JSON state, checked.

        Parameters
        ----------
        key : str
            The key of ``meta``.
        kind : type or tuple of type
            Its expected Python type(s) (``bool`` is never taken for ``int``).
        minimum : int, optional
            A lower bound for a number.

        Returns
        -------
        object

        Raises
        ------
        casml.ModelFileError
            At ``state.<key>`` for a missing or mistyped value.
        """
        value: Any = self.meta.get(key)
        kinds = kind if isinstance(kind, tuple) else (kind,)
        wrong = not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds)
        if wrong or (minimum is not None and value < minimum):
            names = " or ".join(k.__name__ for k in kinds)
            bound = f" >= {minimum}" if minimum is not None else ""
            raise self.error(f"state.{key}", f"expected {names}{bound}, got {value!r}")
        return value

    def array(
        self,
        name: str,
        shape: tuple[int | None, ...],
        *,
        kinds: str = "f",
        finite: bool = True,
        optional: bool = False,
    ) -> NDArray:
        """One of the model's arrays, checked against the shape its state implies.

        Parameters
        ----------
        name : str
            The array.
        shape : tuple of int or None
            The expected shape; None leaves a dimension free.
        kinds : str, default="f"
            Accepted ``dtype.kind`` letters (``"f"`` float, ``"iu"`` integers).
        finite : bool, default=True
            Refuse NaN and infinities (for float arrays).
        optional : bool, default=False
            Return an empty array of shape (0,) when it is absent.

        Returns
        -------
        ndarray

        Raises
        ------
        casml.ModelFileError
            At ``name``, for a missing array, another dtype or shape than
            the state implies, or a non-finite value.
        """
        array = self.arrays.get(name)
        if array is None:
            if optional:
                return np.empty(0)
            raise self.error(name, "missing array; the model's state needs it")
        if array.dtype.kind not in kinds:
            raise self.error(name, f"dtype {array.dtype} where the model needs kind {kinds!r}")
        if len(shape) != array.ndim or any(
            want is not None and want != got for want, got in zip(shape, array.shape, strict=True)
        ):
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise self.error(
                name,
                f"shape {array.shape} disagrees with the header's state, which implies {want}",
            )
        if finite and array.dtype.kind == "f" and not np.isfinite(array).all():
            row = int(np.flatnonzero(~np.isfinite(array.reshape(len(array), -1)).all(axis=1))[0])
            raise self.error(name, f"row {row}: not finite; a saved model holds finite numbers")
        return array


# --------------------------------------------------------------------------- writing
def _json_bounds(values: Any) -> list[float | None]:
    return [None if not math.isfinite(v) else float(v) for v in values]


def _metadata_json(metadata: Any, state_dim: int, action_dim: int) -> tuple[Any, Any]:
    """The header's ``metadata`` (null for an infinite bound) and ``step_seconds``."""
    if metadata is None:
        return None, None
    from casml.learner.protocols import SpaceInfo

    step = None
    if isinstance(metadata, Mapping):  # SpaceInfo.to_dict(), perhaps with step_seconds
        fields = dict(metadata)
        step = fields.pop("step_seconds", None)
        metadata = SpaceInfo.from_dict(fields)
    if not isinstance(metadata, SpaceInfo):
        raise TypeError(
            "metadata must be a casml.SpaceInfo, its to_dict() or None, got "
            f"{type(metadata).__name__}"
        )
    if (metadata.state_dim, metadata.action_dim) != (state_dim, action_dim):
        raise ValueError(
            f"metadata has state/action dimensions ({metadata.state_dim}, {metadata.action_dim}); "
            f"the model has ({state_dim}, {action_dim})"
        )
    if step is not None and not (
        isinstance(step, int | float) and math.isfinite(step) and step > 0
    ):
        raise ValueError(f"step_seconds must be a number > 0 or None, got {step!r}")
    data = metadata.to_dict()
    for key in ("state_low", "state_high", "action_low", "action_high"):
        data[key] = _json_bounds(data[key])
    return data, None if step is None else float(step)


def _registered_name(cls: type) -> str | None:
    """The built-in registry's name of a model class (no module is imported), or its ``name``."""
    from casml.registry import builtin_registry

    target = f"{cls.__module__}:{cls.__qualname__}"
    for entry in builtin_registry().entries("model"):
        if entry.target == target or entry.target is cls:
            return entry.name
    name = getattr(cls, "name", None)
    return name if isinstance(name, str) else None


def model_arrays(
    model: Any,
    *,
    name: str | None = None,
    metadata: SpaceInfo | Mapping[str, Any] | None = None,
    info: Mapping[str, Any] | None = None,
    prefix: str = "",
) -> dict[str, NDArray]:
    """The arrays of a saved model, header included, as :func:`save_model` writes them.

    Parameters
    ----------
    model : TransitionModel
        A fitted model with ``get_state()`` (:class:`casml.CASML` has it).
    name : str, optional
        Its registered model name; default its name in the built-in
        registry (``"casml"`` for :class:`casml.CASML`), else the class's
        ``name`` attribute.
    metadata : casml.SpaceInfo or mapping, optional
        Names, units and bounds of its states and actions, kept in the
        header (``casml sample`` writes them into the samples): a
        :class:`casml.SpaceInfo`, or its ``to_dict()`` with an optional
        ``step_seconds`` (what the experiment kinds record as ``space``).
    info : mapping, optional
        JSON-able provenance kept in the header as ``info``.
    prefix : str, default=""
        Put before every array name: ``"model."`` embeds the model in a
        run unit's arrays.

    Returns
    -------
    dict of str to ndarray
        ``prefix + "header"`` and the model's arrays.

    Raises
    ------
    casml.NotFittedError
        For an unfitted model.
    casml.ModelFileError
        For a model without ``get_state``, or a strategy that cannot be saved
        (named).
    TypeError, ValueError
        For ``metadata`` of other dimensions than the model's, or ``info``
        that is not JSON.
    """
    from casml import __version__

    get_state = getattr(model, "get_state", None)
    model_name = name if name is not None else _registered_name(type(model))
    if get_state is None or not isinstance(model_name, str):
        raise ModelFileError(
            "(model)",
            "model",
            f"{type(model).__name__} cannot be saved: a saved model needs a get_state() method "
            "and a registered name (the class attribute 'name', or name=...)",
        )
    meta, arrays = get_state()
    state_dim, action_dim = int(model.state_dim_), int(model.action_dim_)
    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    if HEADER in arrays:
        raise ValueError(f"a model's get_state() may not return an array named {HEADER!r}")
    space, step_seconds = _metadata_json(metadata, state_dim, action_dim)
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "casml_version": __version__,
        "model": model_name,
        "state_dim": state_dim,
        "action_dim": action_dim,
        "metadata": space,
        "step_seconds": step_seconds,
        "info": dict(info) if info is not None else {},
        "state": meta,
        "arrays": {
            k: {"dtype": v.dtype.str, "shape": list(v.shape)} for k, v in sorted(arrays.items())
        },
    }
    text = json.dumps(header, allow_nan=False, indent=1, sort_keys=False)
    out = {prefix + HEADER: np.frombuffer(text.encode("utf-8"), dtype=np.uint8)}
    out.update({prefix + k: v for k, v in arrays.items()})
    return out


def save_model(
    model: Any,
    path: str | os.PathLike[str],
    *,
    name: str | None = None,
    metadata: SpaceInfo | Mapping[str, Any] | None = None,
    info: Mapping[str, Any] | None = None,
) -> Path:
    """Write a fitted model to one ``.npz`` file, atomically.

    Parameters
    ----------
    model : TransitionModel
        A fitted model with ``get_state()``.
    path : str or path-like
        The file; its folder is created if missing.
    name : str, optional
        The model's registered name (default: the class's ``name``).
    metadata : casml.SpaceInfo or mapping, optional
        Names, units and bounds of its states and actions (see
        :func:`model_arrays`).
    info : mapping, optional
        JSON-able provenance.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    casml.ModelFileError
        For a model or strategy that cannot be saved, naming the file and
        the strategy.
    """
    from casml.runs.storage import atomic_write_bytes

    path = Path(path).expanduser()
    try:
        arrays = model_arrays(model, name=name, metadata=metadata, info=info)
    except ModelFileError as exc:
        raise ModelFileError(path, exc.field, exc.message) from None
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    atomic_write_bytes(path, buffer.getvalue())
    return path


# --------------------------------------------------------------------------- reading
def _open(path: Path) -> tuple[Any, str]:
    """The open archive and the prefix of the model's arrays in it."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    with path.open("rb") as fh:
        magic = fh.read(6)
    if magic == b"\x93NUMPY":
        raise ModelFileError(path, "file", "a .npy array, not a saved model (a .npz archive)")
    if not magic.startswith(b"PK"):
        raise ModelFileError(
            path, "file", "not a .npz archive (it does not start as a zip file does): not a model"
        )
    try:
        npz = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise ModelFileError(
            path,
            "file",
            f"not a complete .npz archive ({type(exc).__name__}: {str(exc).splitlines()[0]}); "
            "truncated, or not a saved model?",
        ) from None
    files = set(npz.files)
    for prefix in ("", UNIT_PREFIX):
        if prefix + HEADER in files:
            return npz, prefix
    npz.close()
    hint = (
        " (a data set? casml.datasets.load reads those)"
        if {"states", "actions", "episode_lengths"} <= files
        else (
            " (a run unit saved without save_models: true?)"
            if "approximated" in files or "actions" in files
            else ""
        )
    )
    raise ModelFileError(path, HEADER, f"no {HEADER!r} array: not a saved casml model{hint}")


def _member(path: Path, npz: Any, key: str, field: str) -> NDArray:
    try:
        return np.asarray(npz[key])
    except ValueError as exc:
        if "pickle" in str(exc):
            raise ModelFileError(
                path,
                field,
                "an array of Python objects, which loading would have to unpickle; a saved "
                "model holds numbers and strings only",
            ) from None
        raise ModelFileError(path, field, f"cannot be read ({exc}); truncated?") from None
    except Exception as exc:  # zlib.error, BadZipFile, EOFError: a damaged archive
        raise ModelFileError(
            path, field, f"cannot be read ({type(exc).__name__}: {exc}); truncated or damaged?"
        ) from None


def _header(path: Path, npz: Any, prefix: str) -> dict[str, Any]:
    raw = _member(path, npz, prefix + HEADER, HEADER)
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise ModelFileError(
            path, HEADER, f"expected a 1-D uint8 array of UTF-8 JSON, got {raw.dtype} {raw.shape}"
        )
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(path, HEADER, f"not UTF-8 JSON ({exc})") from None
    if not isinstance(header, dict):
        raise ModelFileError(path, HEADER, f"expected a JSON object, got {type(header).__name__}")
    if header.get("format") != FORMAT:
        raise ModelFileError(
            path, "format", f"expected {FORMAT!r}, got {header.get('format')!r}: not a casml model"
        )
    version = header.get("format_version")
    if version != FORMAT_VERSION:
        newer = isinstance(version, int) and not isinstance(version, bool) and version > 1
        raise ModelFileError(
            path,
            "format_version",
            f"unknown format version {version!r}; this casml reads version {FORMAT_VERSION}"
            + (f" (written by casml {header.get('casml_version')}: a newer one?)" if newer else ""),
        )
    for key, kinds in (("model", str), ("state_dim", int), ("action_dim", int), ("arrays", dict)):
        value = header.get(key)
        if not isinstance(value, kinds) or isinstance(value, bool):
            raise ModelFileError(path, key, f"expected a {kinds.__name__}, got {value!r}")
    for key in ("state_dim", "action_dim"):
        if header[key] < 1:
            raise ModelFileError(path, key, f"expected >= 1, got {header[key]}")
    return header


def read_header(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON header of a saved model, without loading the model.

    Parameters
    ----------
    path : str or path-like
        A saved model, or a run unit's ``.npz`` holding one.

    Returns
    -------
    dict
        The header (see the module docstring).

    Raises
    ------
    casml.ModelFileError
        For a file that is not a saved model of a known format version.
    FileNotFoundError
        For a missing file.
    """
    path = Path(path).expanduser()
    npz, prefix = _open(path)
    with npz:
        return _header(path, npz, prefix)


def _arrays(path: Path, npz: Any, prefix: str, header: Mapping[str, Any]) -> dict[str, NDArray]:
    listed = header["arrays"]
    present = {k[len(prefix) :] for k in npz.files if k.startswith(prefix)} - {HEADER}
    if not prefix:
        unknown = sorted(present - set(listed))
        if unknown:
            raise ModelFileError(
                path, unknown[0], "an array the header does not list (an edited file?)"
            )
    arrays = {}
    for name, spec in listed.items():
        if name not in present:
            raise ModelFileError(path, name, "listed in the header but missing from the file")
        if not isinstance(spec, dict) or not isinstance(spec.get("shape"), list):
            raise ModelFileError(path, f"arrays.{name}", f"expected {{dtype, shape}}, got {spec!r}")
        array = _member(path, npz, prefix + name, name)
        if array.dtype.str != spec.get("dtype") or list(array.shape) != spec["shape"]:
            raise ModelFileError(
                path,
                name,
                f"{array.dtype.str} array of shape {tuple(array.shape)}, but the header says "
                f"{spec.get('dtype')} of shape {tuple(spec['shape'])}",
            )
        arrays[name] = array
    return arrays


def load_model(path: str | os.PathLike[str], *, registry: Any = None) -> Any:
    """Load a model saved by :meth:`casml.CASML.save` (or :func:`save_model`).

    The header's model name is looked up in the registry and its class's
    ``from_state`` builds the model; nothing in the file is executed.

    Parameters
    ----------
    path : str or path-like
        A saved model, or a run unit's ``.npz`` of a run with
        ``save_models: true``.
    registry : casml.registry.Registry, casml.hooks.manager.PluginManager or None
        Where the model and its strategies are looked up; None: the
        built-ins (:func:`casml.registry.builtin_registry`).  A model with
        a plugin's strategies needs that plugin's registry.

    Returns
    -------
    TransitionModel
        The model, answering ``successors``, ``successors_batch`` and
        ``approximate`` bit for bit as the one saved, and able to go on
        learning.

    Raises
    ------
    casml.ModelFileError
        Naming the file and what is wrong: not a complete archive
        (truncated), no header, another format version, an unknown model
        name or strategy, arrays that disagree with the header.
    FileNotFoundError
        For a missing file.

    Examples
    --------
    >>> import casml
    >>> model = casml.load_model("arm.npz")  # doctest: +SKIP
    """
    from casml.schemas.run import registry_of

    path = Path(path).expanduser()
    reg = registry_of(registry)
    npz, prefix = _open(path)
    with npz:
        header = _header(path, npz, prefix)
        name = header["model"]
        if name not in reg.names("model"):
            raise ModelFileError(
                path,
                "model",
                reg.unknown("model", name)
                + "; a plugin's model needs its registry (load_model(..., registry=...))",
            )
        try:
            cls = reg.load("model", name)
        except ImportError as exc:
            raise ModelFileError(
                path, "model", f"model {name!r} cannot be imported: {exc}"
            ) from exc
        from_state = getattr(cls, "from_state", None)
        if from_state is None:
            raise ModelFileError(
                path,
                "model",
                f"the model {name!r} ({cls.__module__}.{cls.__qualname__}) cannot be loaded "
                "from a file: its class has no from_state classmethod",
            )
        arrays = _arrays(path, npz, prefix, header)
    state = SavedState(str(path), header, arrays, reg, registry)
    # The rebuild's linear algebra is on tiny matrices (an HMM's covariances), where
    # waking a BLAS thread pool on a loaded machine costs milliseconds per call.
    with _blas_controller().limit(limits=1, user_api="blas"):
        return from_state(state)


_CONTROLLER: list[Any] = []


def _blas_controller() -> Any:
    """One :class:`threadpoolctl.ThreadpoolController` (finding the libraries takes ms)."""
    if not _CONTROLLER:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]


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
    n_obs = model._n_observed
    observed = model._observed[:n_obs]
    lengths = np.asarray(model._lengths, dtype=np.int64)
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
        "state_scale_count": int(cb._scale_count),
        "strategies": strategy_meta,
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


def _restore_case_base(
    model: CASML,
    states: NDArray,
    actions: NDArray,
    deltas: NDArray,
    norms: NDArray,
    scale: NDArray | None,
) -> None:
    """Fill a fresh case base with saved cases in O(n) vectorised work.

    Equal to appending the cases one by one (``CaseBase.append``): the same
    rows, the saved action norms (as the learner computed them, so that
    cosine reuse is bit for bit the saved model's on any machine), the unit
    actions divided as ``append`` divides them; the neighbour index is built
    by ``set_scale``, as a model's first query builds it (every query path
    is exact, so where its KD-tree starts does not change an answer).
    """
    from casml.learner.case_base import CaseBase

    n, d = states.shape
    cb = CaseBase(
        d, actions.shape[1], capacity=max(n, 256), brute_force_threshold=model.brute_force_threshold
    )
    rows = cb._rows
    rows[:n, :d] = states
    rows[:n, d : 2 * d] = deltas
    rows[:n, 2 * d :] = actions
    cb._action_norms[:n] = norms
    units = cb._action_units[:n]
    units[:] = 0.0
    np.divide(actions, norms[:, None], out=units, where=norms[:, None] > 0)
    cb._n = n
    cb.index._n = n
    cb.index.set_scale(scale, cb.states)
    model.case_base_ = cb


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
    _restore_case_base(model, states, actions, deltas, norms, scale)
    cb = model.case_base_
    cb.state_scale_pending = pending
    cb._scale_count = scale_count
    model._observed = np.empty((max(n_observed, 256), d))
    model._observed[:n_observed] = observed
    model._n_observed = n_observed
    model._lengths = [int(x) for x in lengths]
    model.n_observations_ = n_obs_exp
    model._last_next = observed[-1].copy()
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
    from casml.learner.strategies import Experiences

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
