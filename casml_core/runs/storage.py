"""The run's output folder: one run at a time, atomic writes, checked units, resuming.

Layout of an output folder::

    .casml.lock              the lock a run holds while it works (PID, host, start)
    run.json                 the manifest: format, config hash and resolved config
    units/<unit>.json        one finished unit's record (the commit marker), with
                             the SHA-256 of itself and of each of its arrays
    units/<unit>.npz         its arrays (trajectories, candidates)
    results.json, *.csv      the run's summary (written by the runner)
    figures/*.png            the paper's figures
    recording.rrd            the Rerun recording (when enabled)

A unit id such as ``r0.001/i07`` is stored as ``units/r0.001/i07.json``.

One run at a time: :meth:`UnitStore.open` takes an exclusive
:func:`fcntl.flock` on ``.casml.lock`` (non-blocking; a second run is refused
naming the process that holds it) and keeps it until :meth:`UnitStore.close`.
The kernel drops the lock when the process ends, however it ends, so a killed
run never leaves the folder locked.  ``run.json`` is created exclusively.

Every file is written to a temporary file in the same folder and moved into
place with :func:`os.replace`, so a reader sees either the whole file or no
file.  A unit's ``.npz`` is written before its ``.json``; a unit is finished
exactly when its ``.json`` parses, is a unit record of this unit under the
run's config hash, matches its own content hash, and its ``.npz`` loads and
holds exactly the arrays whose hashes the record lists.  Anything else (a
unit a killed run left half-written, an edited number, another unit's file
copied over it, a damaged archive) is an unfinished unit: it is recomputed,
and a warning on the ``casml`` logger names the file that was discarded.
"""

from __future__ import annotations

import io
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import CasmlError
from casml.runs.lock import LOCK_NAME, FolderLock
from casml.runs.records import record_problem
from casml.utils.files import TMP_MARKER, atomic_write_bytes, atomic_write_json, create_json
from casml.utils.hashing import HASHES, array_digest, diff_keys, record_digest
from casml.utils.npz import NpzReader

__all__ = ["MANIFEST", "UnitStore"]

logger = logging.getLogger("casml")


MANIFEST = "run.json"
"""The manifest's file name, in the output folder."""

MANIFEST_FORMAT = "casml-run"
MANIFEST_VERSION = 1
"""``run.json``'s ``format`` and the newest ``format_version`` this casml reads."""


RECORD_FIELDS: dict[str, tuple[type, ...]] = {
    "unit": (str,),
    "group": (str,),
    "complete": (bool,),
    "metrics": (dict, type(None)),
    "timings": (dict,),
}
"""Keys every unit record has, with their types: what the runner and the reports read."""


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
        From :meth:`open` when ``root`` is in use by another run, holds units
        of a different config, or is a folder casml did not make.
    """

    def __init__(self, root: Path, config_hash: str, config: Mapping[str, Any]) -> None:
        self.root = Path(root)
        self.units_dir = self.root / "units"
        self.config_hash = config_hash
        self.config = dict(config)
        self.lock = FolderLock(self.root)

    # ------------------------------------------------------------------ opening
    def open(self, *, overwrite: bool = False) -> None:
        """Lock the folder for this run, check it, and create its manifest if new.

        In order: refuse a folder casml did not make (unless ``overwrite``),
        take the folder's lock (:class:`FolderLock`), refuse a manifest of a
        different config, create ``run.json`` exclusively if missing, and
        remove the temporary files a killed run left.  The lock is held until
        :meth:`close`; on an error nothing is left locked.

        Parameters
        ----------
        overwrite : bool, default=False
            Write into an existing folder that is neither empty nor a casml
            run folder (no casml ``run.json``), replacing the files of the
            same names there.

        Raises
        ------
        casml.CasmlError
            When the folder is in use by another run, holds units of a
            different configuration, has a manifest of a newer casml, or is
            not casml's (and ``overwrite`` is False).
        """
        if self._check_owner(overwrite):
            logger.warning(
                "writing into %s, which is not a casml run folder (overwrite=True): files "
                "of casml's names there (run.json, results.json, the CSVs, figures/, "
                "units/, the recording) are replaced",
                self.root,
            )
        self.root.mkdir(parents=True, exist_ok=True)
        self.lock.acquire()
        try:
            self._open_locked(overwrite)
        except BaseException:
            self.lock.release()
            raise

    def close(self) -> None:
        """Release the folder's lock; idempotent."""
        self.lock.release()

    def __enter__(self) -> UnitStore:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _manifest(self) -> tuple[str, dict[str, Any] | None, str]:
        """``(state, manifest, why)``: state is ``absent``, ``casml`` or ``foreign``."""
        path = self.root / MANIFEST
        if not path.exists():
            return "absent", None, ""
        try:
            stored = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            return "foreign", None, f"{path} is not a casml manifest ({exc})"
        if not isinstance(stored, dict):
            return "foreign", None, f"{path} is not a casml manifest (not a JSON object)"
        if stored.get("format") == MANIFEST_FORMAT:
            version = stored.get("format_version")
            if not isinstance(version, int) or version > MANIFEST_VERSION:
                raise CasmlError(
                    f"the run manifest {path} has format version {version!r}, which this "
                    f"casml (format version {MANIFEST_VERSION}) does not know: the folder "
                    "was written by a newer casml. Use that casml, or another folder."
                )
            return "casml", stored, ""
        # the manifests written before the format field: a config hash and the config
        if isinstance(stored.get("config_hash"), str) and isinstance(stored.get("config"), dict):
            return "casml", stored, ""
        return "foreign", None, f"{path} is not a casml manifest"

    def _foreign_entries(self) -> list[str]:
        """Names in the folder that casml did not write (its lock and temp files excepted)."""
        return sorted(
            p.name for p in self.root.iterdir() if p.name != LOCK_NAME and TMP_MARKER not in p.name
        )

    def _check_owner(self, overwrite: bool) -> bool:
        """Refuse a non-empty folder that is not a casml run folder, unless ``overwrite``.

        Returns whether the run writes into such a folder (``overwrite``).
        """
        if not self.root.is_dir():
            return False
        state, _, why = self._manifest()
        if state == "casml":
            return False
        entries = self._foreign_entries()
        if not entries:
            return False
        if overwrite:
            return True
        shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
        reason = why or f"it has no {MANIFEST}"
        raise CasmlError(
            f"output folder {self.root} is not empty and is not a casml run folder ({reason}; "
            f"it holds {shown}); a run would overwrite files there (results.json, the CSVs, "
            "figures/). Choose a new or empty folder (casml run --out DIR), or pass "
            "overwrite=True (casml run --overwrite) to write into it anyway."
        )

    def _open_locked(self, overwrite: bool) -> None:
        manifest = self.root / MANIFEST
        state, stored, _ = self._manifest()  # again: it may have changed before the lock
        if state == "foreign":
            self._check_owner(overwrite)
        if stored is not None and stored.get("config_hash") != self.config_hash:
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
        # leftovers of a killed run, only where casml writes and only by its marker; no
        # other run is writing them: this one holds the folder's lock
        pattern = f".*{TMP_MARKER}*"
        stale = [*self.root.glob(pattern), *(self.root / "figures").glob(pattern)]
        if self.units_dir.is_dir():
            stale += self.units_dir.rglob(pattern)
        for tmp in stale:
            tmp.unlink(missing_ok=True)
        document = {
            "format": MANIFEST_FORMAT,
            "format_version": MANIFEST_VERSION,
            "config_hash": self.config_hash,
            "config": self.config,
        }
        if state == "absent":
            try:
                create_json(manifest, document)
            except FileExistsError:
                raise CasmlError(
                    f"{manifest} appeared while this run held the lock of {self.root}: a "
                    "process that does not take casml's lock (an older casml?) writes there"
                ) from None
        elif state == "foreign":  # overwrite=True
            atomic_write_json(manifest, document)
        self.units_dir.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------ units
    def _paths(self, unit: str) -> tuple[Path, Path]:
        parts = unit.split("/")
        if any(part in ("", ".", "..") or "\\" in part for part in parts):
            # the kinds' configs refuse such labels; a plugin's kind must not get around it
            raise CasmlError(
                f"unit id {unit!r}: every '/'-separated part must be a plain name (not empty, "
                "'.' or '..'), so that the unit's files stay inside units/"
            )
        base = self.units_dir / unit
        return base.with_name(base.name + ".json"), base.with_name(base.name + ".npz")

    def write(self, unit: str, record: Mapping[str, Any], arrays: Mapping[str, NDArray]) -> None:
        """Store one finished unit: its arrays, then its record (the commit marker).

        Parameters
        ----------
        unit : str
            The unit id (may contain ``/``).
        record : mapping
            JSON-able, with the keys of :data:`RECORD_FIELDS` (``unit`` equal
            to ``unit``); ``config_hash`` and ``hashes`` (the SHA-256 of the
            record, :func:`record_digest`, and of each array,
            :func:`array_digest`) are added.
        arrays : mapping of str to ndarray
            Saved with :func:`numpy.savez_compressed`; no object arrays
            (they are read back with ``allow_pickle=False``).

        Raises
        ------
        casml.CasmlError
            For a record without the keys every unit record has, or an
            object array; nothing is written then.
        """
        json_path, npz_path = self._paths(unit)
        values = {name: np.asarray(value) for name, value in arrays.items()}
        for name, value in values.items():
            if value.dtype.hasobject:
                raise CasmlError(
                    f"unit {unit!r}: array {name!r} has dtype {value.dtype}, which casml does "
                    "not store (unit files are data, read with allow_pickle=False)"
                )
        problem = _record_problem({**record, "config_hash": self.config_hash}, unit, None)
        if problem is not None:
            raise CasmlError(f"unit {unit!r} returned a record that casml cannot store: {problem}")
        document = json.loads(json.dumps({**record, "config_hash": self.config_hash}))
        document.pop(HASHES, None)
        document[HASHES] = {
            "algorithm": "sha256",
            "record": record_digest(document),
            "arrays": {name: array_digest(value) for name, value in sorted(values.items())},
        }
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **values)  # type: ignore[arg-type]
        atomic_write_bytes(npz_path, buffer.getvalue())
        atomic_write_json(json_path, document)

    def load(self, unit: str) -> tuple[dict[str, Any], dict[str, NDArray]] | None:
        """A finished unit's record and arrays, checked; None if it must be (re)computed.

        A unit whose files exist but fail a check (see the module docstring:
        the record's structure, unit id, config hash and content hash, the
        archive, the arrays' hashes) is discarded: its files are deleted
        (the ``.json`` first, so the unit is unfinished from then on) and a
        warning on the ``casml`` logger names the file and the problem.

        Parameters
        ----------
        unit : str
            The unit id (may contain ``/``).

        Returns
        -------
        (dict, dict of str to ndarray) or None
            The record as given to :meth:`write` plus ``config_hash`` (no
            ``hashes``), and the arrays, read into memory.
        """
        json_path, _ = self._paths(unit)
        if not json_path.exists():
            return None  # not finished (a killed run may have left its .npz: replaced later)
        record, problem = self._read(unit, self.config_hash)
        arrays: dict[str, NDArray] = {}
        if record is not None:
            arrays, problem = self._read_arrays(unit, record)
        if problem is not None:
            self._discard(unit, problem)
            return None
        assert record is not None
        record.pop(HASHES, None)
        return record, arrays

    def _discard(self, unit: str, problem: str) -> None:
        json_path, npz_path = self._paths(unit)
        logger.warning("discarded unit %s of %s: %s; recomputing it", unit, self.root, problem)
        json_path.unlink(missing_ok=True)  # the commit marker first: unfinished from here on
        npz_path.unlink(missing_ok=True)

    def load_record(self, unit: str) -> dict[str, Any] | None:
        """The record of a finished unit, or None if it is missing, partial, stale or damaged.

        Only the record is checked (structure, config hash, content hash);
        :meth:`load` checks the arrays too and discards a damaged unit.

        Parameters
        ----------
        unit : str
            The unit id (may contain ``/``).

        Returns
        -------
        dict or None
            The record as written by :meth:`write`, without ``hashes``.
        """
        record, _ = self._read(unit, self.config_hash)
        if record is not None:
            record.pop(HASHES, None)
        return record

    def _read(self, unit: str, config_hash: str) -> tuple[dict[str, Any] | None, str | None]:
        """``(record, None)`` if the unit's record is sound, else ``(None, problem)``."""
        json_path, npz_path = self._paths(unit)
        try:
            record = json.loads(json_path.read_text())
        except FileNotFoundError:
            return None, f"{json_path} is missing"
        except (OSError, ValueError) as exc:
            return None, f"{json_path} is not readable JSON ({exc})"
        problem = _record_problem(record, unit, config_hash)
        if problem is not None:
            return None, f"{json_path} {problem}"
        hashes = record.get(HASHES)
        if not isinstance(hashes, dict) or not isinstance(hashes.get("arrays"), dict):
            return None, f"{json_path} has no content hashes (written by an older casml)"
        if hashes.get("record") != record_digest(record):
            return None, (
                f"{json_path} was changed after it was written (its content does not match "
                "the hash stored in it)"
            )
        if not npz_path.is_file():
            return None, f"{npz_path} is missing"
        return record, None

    def _read_arrays(
        self, unit: str, record: Mapping[str, Any]
    ) -> tuple[dict[str, NDArray], str | None]:
        """``(arrays, None)`` if the unit's ``.npz`` is what its record lists, else a problem."""
        _, npz_path = self._paths(unit)
        try:
            arrays = self._load_npz(npz_path)
        except Exception as exc:  # any damage: BadZipFile, zlib.error, ValueError, EOFError...
            text = str(exc).split("\n")[0]
            if "pickle" in text:  # numpy's advice to enable allow_pickle: never, for data
                text = (
                    "not a .npz archive of plain arrays; numpy would have to unpickle it, "
                    "which casml never writes nor loads"
                )
            return {}, f"{npz_path} is damaged ({type(exc).__name__}: {text})"
        expected = record[HASHES]["arrays"]
        if sorted(arrays) != sorted(expected):
            return {}, (
                f"{npz_path} holds arrays {sorted(arrays)}, not the {sorted(expected)} its "
                "record lists (a file of another unit or run?)"
            )
        for name, array in arrays.items():
            if array_digest(array) != expected[name]:
                return {}, (
                    f"{npz_path} does not hold the arrays its record was written with "
                    f"(array {name!r} differs: a file of another unit, or edited?)"
                )
        return arrays, None

    @staticmethod
    def _load_npz(path: Path) -> dict[str, NDArray]:
        # every member's header is checked for objects and its size before it is read
        with NpzReader(path) as data:
            return {key: data.read(key) for key in data.files}

    def load_arrays(self, unit: str) -> dict[str, NDArray]:
        """The arrays of a finished unit, loaded into memory.

        Parameters
        ----------
        unit : str
            The unit id; check :meth:`load` first, which tells whether the
            unit is finished and checks its arrays.

        Returns
        -------
        dict of str to ndarray
            The arrays passed to :meth:`write`, read eagerly so that the file
            is closed on return.
        """
        _, npz_path = self._paths(unit)
        return self._load_npz(npz_path)

    def _finished(self, config_hash: str) -> list[str]:
        """Ids of the units whose records are sound under ``config_hash``, sorted."""
        if not self.units_dir.is_dir():
            return []
        ids = []
        for path in self.units_dir.rglob("*.json"):
            if TMP_MARKER in path.name:
                continue
            unit = path.relative_to(self.units_dir).with_suffix("").as_posix()
            if self._read(unit, config_hash)[0] is not None:
                ids.append(unit)
        return sorted(ids)


def _record_problem(record: Any, unit: str, config_hash: str | None) -> str | None:
    """What makes ``record`` not a record of ``unit`` (under ``config_hash``), or None."""
    if not isinstance(record, dict):
        return f"is not a unit record (a JSON {type(record).__name__}, not an object)"
    for key, types in RECORD_FIELDS.items():
        if key not in record:
            return f"is not a unit record (no {key!r})"
        if not isinstance(record[key], types):
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            return f"is not a unit record ({key!r} is {record[key]!r}, expected {names})"
    problem = record_problem(record)  # every field others read, of its type
    if problem is not None:
        return problem
    if record["unit"] != unit:
        return f"holds the record of unit {record['unit']!r}, not of {unit!r}"
    if config_hash is not None and record.get("config_hash") != config_hash:
        return (
            f"was written under config hash {record.get('config_hash')!r}, not this run's "
            f"{config_hash}"
        )
    return None
