"""The run's output folder: atomic writes, finished work units, resuming.

Layout of an output folder::

    run.json                 the manifest: config hash and resolved config
    units/<unit>.json        one finished unit's record (the commit marker)
    units/<unit>.npz         its arrays (trajectories, candidates)
    results.json, *.csv      the run's summary (written by the runner)
    figures/*.png            the paper's figures
    recording.rrd            the Rerun recording (when enabled)

A unit id such as ``r0.001/i07`` is stored as ``units/r0.001/i07.json``.
Every file is written to a temporary file in the same folder and moved into
place with :func:`os.replace`, so a reader sees either the whole file or no
file.  A unit's ``.npz`` is written before its ``.json``; a unit is finished
exactly when its ``.json`` parses, names the run's config hash and its
``.npz`` exists, so a killed run leaves nothing that looks finished but isn't.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import CasmlError

__all__ = [
    "TMP_MARKER",
    "UnitStore",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "config_hash",
    "diff_keys",
]

TMP_MARKER = ".casml-tmp-"
"""Infix of the temporary files written before an atomic rename.

A temporary file is named ``.<name>.casml-tmp-<random>``: hidden, and
distinct enough that cleaning up after a killed run never touches a user's
own files."""


def _file_mode() -> int:
    """``0o666`` less the process umask: the mode ``open()`` would have given."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _file_mode()  # read once, at import (os.umask is process-wide)

MANIFEST = "run.json"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename).

    Parameters
    ----------
    path : pathlib.Path
        Destination; its folder is created if missing.
    data : bytes
        The whole content.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TMP_MARKER}", dir=path.parent)
    try:
        os.fchmod(fd, _FILE_MODE)  # mkstemp's 0600 would survive the rename
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically.

    Parameters
    ----------
    path : pathlib.Path
        Destination; its folder is created if missing.
    text : str
        The whole content.

    See Also
    --------
    atomic_write_bytes : How the write is made atomic.
    """
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, value: Any) -> None:
    """Write ``value`` as indented JSON to ``path`` atomically.

    NaN and infinities are refused (``allow_nan=False``): the records use
    ``None`` for a missing value, so the files are standard JSON.

    Parameters
    ----------
    path : pathlib.Path
        Destination; its folder is created if missing.
    value : object
        Anything :func:`json.dumps` accepts, without NaN or infinity.

    Raises
    ------
    ValueError
        For a NaN or infinite float; nothing is written then.
    """
    atomic_write_text(path, json.dumps(value, indent=2, sort_keys=False, allow_nan=False) + "\n")


def config_hash(config: Mapping[str, Any], arrays: Iterable[NDArray] = ()) -> str:
    """A stable digest of everything that determines a run's results.

    Parameters
    ----------
    config : mapping
        The result-relevant part of the resolved config (JSON-able).
    arrays : iterable of ndarray
        Inputs not spelled out in the config, e.g. the actions of the
        policies read from files; hashed by dtype, shape and bytes.

    Returns
    -------
    str
        16 hexadecimal digits of SHA-256.
    """
    digest = hashlib.sha256(json.dumps(config, sort_keys=True, allow_nan=False).encode())
    for array in arrays:
        a = np.ascontiguousarray(array)
        digest.update(f"{a.dtype.str}{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()[:16]


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: value}


def diff_keys(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Dotted paths whose values differ between two nested mappings, sorted.

    Explains why a stored run's config hash differs from the current one.

    Parameters
    ----------
    old, new : mapping
        Nested mappings, e.g. the stored and the current resolved config.

    Returns
    -------
    list of str
        Leaf paths such as ``"model.retrieval.radius"`` that differ, or exist
        in only one of the mappings.
    """
    a, b = _flatten(old), _flatten(new)
    return sorted(k for k in a.keys() | b.keys() if a.get(k, object()) != b.get(k, object()))


class UnitStore:
    """The finished work units of one run, on disk.

    Parameters
    ----------
    root : pathlib.Path
        The run's output folder.
    config_hash : str
        Digest of the run's result-relevant config (:func:`config_hash`).
    config : mapping
        That config, stored in the manifest so a mismatch can be explained.

    Raises
    ------
    casml.CasmlError
        From :meth:`open` when ``root`` holds units of a different config.
    """

    def __init__(self, root: Path, config_hash: str, config: Mapping[str, Any]) -> None:
        self.root = Path(root)
        self.units_dir = self.root / "units"
        self.config_hash = config_hash
        self.config = dict(config)

    # ------------------------------------------------------------------ opening
    def open(self) -> None:
        """Create the folder or check that its manifest matches; remove stale temp files."""
        manifest = self.root / MANIFEST
        if manifest.exists():
            try:
                stored = json.loads(manifest.read_text())
            except (OSError, ValueError) as exc:
                raise CasmlError(f"cannot read the run manifest {manifest}: {exc}") from None
            if not isinstance(stored, dict):
                raise CasmlError(f"cannot read the run manifest {manifest}: not a JSON object")
            if stored.get("config_hash") != self.config_hash:
                changed = diff_keys(stored.get("config", {}), self.config)
                detail = ", ".join(changed) if changed else "the policies' actions"
                theirs = stored.get("config_hash")
                n = len(self._finished(theirs)) if isinstance(theirs, str) else 0
                raise CasmlError(
                    f"output folder {self.root} holds {n} finished unit(s) of a different "
                    f"configuration (config hash {theirs} != "
                    f"{self.config_hash}; changed: {detail}); resuming would mix results. "
                    "Remove the folder or choose another one (casml run --out DIR)."
                )
        self.units_dir.mkdir(parents=True, exist_ok=True)
        # leftovers of a killed run, only where casml writes and only by its marker
        pattern = f".*{TMP_MARKER}*"
        stale = [*self.root.glob(pattern), *(self.root / "figures").glob(pattern)]
        for tmp in [*stale, *self.units_dir.rglob(pattern)]:
            tmp.unlink(missing_ok=True)
        if not manifest.exists():
            atomic_write_json(manifest, {"config_hash": self.config_hash, "config": self.config})

    # ------------------------------------------------------------------ units
    def _paths(self, unit: str) -> tuple[Path, Path]:
        base = self.units_dir / unit
        return base.with_name(base.name + ".json"), base.with_name(base.name + ".npz")

    def write(self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray]) -> None:
        """Store one finished unit: its arrays, then its record (the commit marker).

        Parameters
        ----------
        unit : str
            The unit id (may contain ``/``).
        record : mapping
            JSON-able; ``config_hash`` is added.
        arrays : mapping of str to ndarray
            Saved with :func:`numpy.savez_compressed`.
        """
        json_path, npz_path = self._paths(unit)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **dict(arrays))  # type: ignore[arg-type]
        atomic_write_bytes(npz_path, buffer.getvalue())
        atomic_write_json(json_path, {**record, "config_hash": self.config_hash})

    def load_record(self, unit: str) -> dict[str, Any] | None:
        """The record of a finished unit, or None if it is missing, partial or stale.

        Parameters
        ----------
        unit : str
            The unit id (may contain ``/``).

        Returns
        -------
        dict or None
            The record as written by :meth:`write`; None unless both files
            exist, the JSON parses and its ``config_hash`` is this run's, so a
            resumed run recomputes any unit a killed run left half-written.
        """
        return self._record(unit, self.config_hash)

    def _record(self, unit: str, config_hash: str) -> dict[str, Any] | None:
        """The unit's record if it is finished under ``config_hash``, else None."""
        json_path, npz_path = self._paths(unit)
        if not json_path.is_file() or not npz_path.is_file():
            return None
        try:
            record = json.loads(json_path.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(record, dict) or record.get("config_hash") != config_hash:
            return None
        return record

    def load_arrays(self, unit: str) -> dict[str, NDArray]:
        """The arrays of a finished unit, loaded into memory.

        Parameters
        ----------
        unit : str
            The unit id; check :meth:`load_record` first, which tells whether
            the unit is finished.

        Returns
        -------
        dict of str to ndarray
            The arrays passed to :meth:`write`, read eagerly so that the file
            is closed on return.
        """
        _, npz_path = self._paths(unit)
        with np.load(npz_path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}

    def finished_ids(self) -> list[str]:
        """Ids of every unit with a valid record of this run's config, sorted."""
        return self._finished(self.config_hash)

    def _finished(self, config_hash: str) -> list[str]:
        """Ids of the units finished under ``config_hash``, sorted."""
        if not self.units_dir.is_dir():
            return []
        ids = []
        for path in self.units_dir.rglob("*.json"):
            if TMP_MARKER in path.name:
                continue
            unit = path.relative_to(self.units_dir).with_suffix("").as_posix()
            if self._record(unit, config_hash) is not None:
                ids.append(unit)
        return sorted(ids)
