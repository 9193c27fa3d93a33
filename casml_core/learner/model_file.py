"""Saved models: one ``.npz`` archive of arrays with a JSON header, never a pickle.

A saved model is data, never code (skops' rationale for not pickling
models): :func:`load_model` reads it with ``numpy.load(allow_pickle=False)``
and builds the model from its registered class, so loading a file runs no
code of the file's choosing.

The file (format version 1)
---------------------------
One ``numpy.savez`` archive (uncompressed; a compressed one reads the same):

* ``header``: a ``uint8`` array holding UTF-8 JSON, an object with
  ``format`` (``"casml.model"``), ``format_version`` (``1``),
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

from casml.errors import ModelFileError
from casml.learner.trajectory import MAX_DIMENSION
from casml.utils.npz import MemberInfo, NpzMemberError, NpzReader

if TYPE_CHECKING:
    from casml.learner.protocols import SpaceInfo
    from casml.registry import Registry

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "UNIT_PREFIX",
    "SavedState",
    "load_model",
    "model_arrays",
    "read_header",
    "save_model",
]

FORMAT = "casml.model"
"""The ``format`` of a saved model's header."""

FORMAT_VERSION = 1
"""The format version this casml writes and reads."""

HEADER = "header"
"""The archive member holding the JSON header."""

MAX_HEADER_BYTES = 16 * 1024**2
"""Largest JSON header read, bytes (a model's is a few kilobytes)."""

UNIT_PREFIX = "model."
"""The prefix of a model's arrays inside a run unit's ``.npz`` (``save_models: true``)."""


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
    from casml.utils.files import atomic_write_bytes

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
def _open(path: Path) -> tuple[NpzReader, str]:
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
        npz = NpzReader(path)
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


def _member(
    path: Path,
    npz: NpzReader,
    key: str,
    field: str,
    dtype: str | None = None,
    shape: tuple[int, ...] | None = None,
) -> NDArray:
    """One array, its ``.npy`` header checked against ``dtype``/``shape`` before it is read."""
    try:
        return npz.read(key, dtype=dtype, shape=shape)
    except NpzMemberError as exc:
        raise ModelFileError(path, field, exc.message) from None
    except Exception as exc:  # zlib.error, BadZipFile, EOFError: a damaged archive
        raise ModelFileError(
            path, field, f"cannot be read ({type(exc).__name__}: {exc}); truncated or damaged?"
        ) from None


def _header(path: Path, npz: NpzReader, prefix: str) -> dict[str, Any]:
    try:
        info = npz.info(prefix + HEADER)
    except NpzMemberError as exc:
        raise ModelFileError(path, HEADER, exc.message) from None
    if info.dtype != np.uint8 or len(info.shape) != 1 or info.nbytes > MAX_HEADER_BYTES:
        raise ModelFileError(
            path,
            HEADER,
            f"expected a 1-D uint8 array of UTF-8 JSON of at most {MAX_HEADER_BYTES:,} bytes, "
            f"got {info.dtype} {info.shape}",
        )
    raw = _member(path, npz, prefix + HEADER, HEADER)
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
        if not 1 <= header[key] <= MAX_DIMENSION:
            raise ModelFileError(
                path,
                key,
                f"expected 1 to {MAX_DIMENSION:,} (checked before any allocation), "
                f"got {header[key]:,}",
            )
    _check_header_rest(path, header)
    return header


def _check_header_rest(path: Path, header: Mapping[str, Any]) -> None:
    """The header's other keys, each of its type: nothing later meets a surprise.

    ``metadata`` must rebuild a :class:`casml.SpaceInfo` of the header's
    dimensions, ``step_seconds`` be null or a finite number > 0, ``info``
    and ``state`` be objects and ``casml_version`` a string.
    """
    from casml.learner.protocols import SpaceInfo

    for key, kind in (("casml_version", str), ("info", dict), ("state", dict)):
        if key in header and not isinstance(header[key], kind):
            raise ModelFileError(
                path,
                key,
                f"expected a JSON {'object' if kind is dict else 'string'}, got {header[key]!r}",
            )
    step = header.get("step_seconds")
    if step is not None and (
        isinstance(step, bool) or not isinstance(step, int | float) or not 0 < step < math.inf
    ):
        raise ModelFileError(path, "step_seconds", f"expected null or a number > 0, got {step!r}")
    metadata = header.get("metadata")
    if metadata is None:
        return
    if not isinstance(metadata, dict):
        raise ModelFileError(
            path, "metadata", f"expected null or a JSON object (casml.SpaceInfo), got {metadata!r}"
        )
    try:
        space = SpaceInfo.from_dict(metadata)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(path, "metadata", f"not a casml.SpaceInfo: {exc}") from None
    dims = (space.state_dim, space.action_dim)
    if dims != (header["state_dim"], header["action_dim"]):
        raise ModelFileError(
            path,
            "metadata",
            f"describes {dims[0]}-D states and {dims[1]}-D actions; the header's state_dim and "
            f"action_dim are {header['state_dim']} and {header['action_dim']}",
        )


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


def _arrays(
    path: Path, npz: NpzReader, prefix: str, header: Mapping[str, Any]
) -> dict[str, NDArray]:
    """Every listed array, each member's ``.npy`` header checked against the file's first.

    All headers are checked before any data is read, so a member whose
    header disagrees with the file's, or declares more than it can hold
    (:class:`casml.utils.npz.NpzReader`), costs no allocation.
    """
    listed = header["arrays"]
    present = {k[len(prefix) :] for k in npz.files if k.startswith(prefix)} - {HEADER}
    if not prefix:
        unknown = sorted(present - set(listed))
        if unknown:
            raise ModelFileError(
                path, unknown[0], "an array the header does not list (an edited file?)"
            )
    arrays: dict[str, MemberInfo] = {}
    for name, spec in listed.items():
        if name not in present:
            raise ModelFileError(path, name, "listed in the header but missing from the file")
        shape = spec.get("shape") if isinstance(spec, dict) else None
        if (
            not isinstance(shape, list)
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
            or not isinstance(spec.get("dtype"), str)
        ):
            raise ModelFileError(
                path, f"arrays.{name}", f"expected {{dtype: str, shape: [int, ...]}}, got {spec!r}"
            )
        try:
            info = npz.info(prefix + name)
        except NpzMemberError as exc:
            raise ModelFileError(path, name, exc.message) from None
        if info.dtype.str != spec["dtype"] or list(info.shape) != shape:
            raise ModelFileError(
                path,
                name,
                f"{info.dtype.str} array of shape {info.shape}, but the header says "
                f"{spec['dtype']} of shape {tuple(shape)} (not read)",
            )
        arrays[name] = info
    return {name: _member(path, npz, prefix + name, name) for name in arrays}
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
    from casml.registry import registry_of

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
