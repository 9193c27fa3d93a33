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

import fcntl
import hashlib
import io
import json
import logging
import os
import socket
import tempfile
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casml.errors import CasmlError

__all__ = [
    "LOCK_NAME",
    "MANIFEST",
    "TMP_MARKER",
    "FolderLock",
    "UnitStore",
    "array_digest",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "config_hash",
    "diff_keys",
    "record_digest",
]

logger = logging.getLogger("casml")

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
"""The manifest's file name, in the output folder."""

MANIFEST_FORMAT = "casml-run"
MANIFEST_VERSION = 1
"""``run.json``'s ``format`` and the newest ``format_version`` this casml reads."""

LOCK_NAME = ".casml.lock"
"""The lock file a run holds in its output folder (see :class:`FolderLock`)."""

HASHES = "hashes"
"""The record key of a unit's content hashes (:func:`record_digest`, :func:`array_digest`)."""

RECORD_FIELDS: dict[str, tuple[type, ...]] = {
    "unit": (str,),
    "group": (str,),
    "complete": (bool,),
    "metrics": (dict, type(None)),
    "timings": (dict,),
}
"""Keys every unit record has, with their types: what the runner and the reports read."""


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


def array_digest(array: NDArray) -> str:
    """The SHA-256 of an array's dtype, shape and bytes (C order).

    Parameters
    ----------
    array : ndarray

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    a = np.asarray(array)
    digest = hashlib.sha256(f"{a.dtype.descr}{a.shape}".encode())
    digest.update(a.tobytes())
    return digest.hexdigest()


def _canonical(value: Any) -> bytes:
    return json.dumps(
        value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False
    ).encode()


def record_digest(record: Mapping[str, Any]) -> str:
    """The SHA-256 of a unit record's canonical JSON, without its ``hashes`` key.

    Canonical: keys sorted, no whitespace, ASCII, no NaN; a record read back
    from its file has the digest it was written with.

    Parameters
    ----------
    record : mapping
        JSON-able.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    return hashlib.sha256(_canonical({k: v for k, v in record.items() if k != HASHES})).hexdigest()


def _create_json(path: Path, value: Any) -> None:
    """Write ``value`` to ``path`` whole and exclusively: FileExistsError if it exists.

    The content goes to a temporary file first, which is then hard-linked to
    ``path`` (atomic and exclusive); a file system without hard links gets
    an exclusive ``open(path, "x")`` instead.
    """
    data = (json.dumps(value, indent=2, allow_nan=False) + "\n").encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TMP_MARKER}", dir=path.parent)
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise  # the exclusive part: someone else made it
        except OSError:  # no hard links here (FAT, some FUSE and network file systems)
            with open(path, "xb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
    finally:
        Path(tmp).unlink(missing_ok=True)


class FolderLock:
    """An exclusive lock on a run's output folder, for the whole run.

    :func:`fcntl.flock` on ``<folder>/.casml.lock``, non-blocking: a second
    run (another process, or another thread of this one) is refused at once.
    The holder writes its PID, host and start time into the file, so the
    refusal names them; the file is emptied on release and never deleted
    (deleting a lock file lets two runs lock two different files).  The
    kernel releases the lock when the holding process ends, even by SIGKILL.

    Parameters
    ----------
    folder : pathlib.Path
        The output folder; it must exist when :meth:`acquire` is called.

    Notes
    -----
    ``flock`` locks work between processes of one machine and, on Linux, over
    NFS (as ``fcntl`` byte-range locks); a file system that refuses locks
    makes :meth:`acquire` raise rather than run unlocked.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> None:
        """Take the lock, or raise naming the process that holds it.

        Raises
        ------
        casml.CasmlError
            When another run holds it (the message names the folder, the
            holder's PID, host and start time), or the lock cannot be taken.
        """
        if self._fd is not None:
            return
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, _FILE_MODE)
        except OSError as exc:
            raise CasmlError(
                f"cannot create the lock file {self.path} of output folder {self.folder}: {exc}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise CasmlError(self._held_message()) from None
        except OSError as exc:
            os.close(fd)
            raise CasmlError(
                f"cannot lock output folder {self.folder} ({self.path}: {exc}); casml runs "
                "only in a folder it can lock, so that two runs never write to it at once"
            ) from None
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
            os.fsync(fd)
        except OSError:
            os.close(fd)  # closing drops the lock
            raise
        self._fd = fd

    def release(self) -> None:
        """Empty the lock file and release the lock; idempotent."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass  # the lock goes with the descriptor regardless
        finally:
            os.close(fd)

    def _held_message(self) -> str:
        holder = None
        for _ in range(20):  # the holder writes its id just after locking
            try:
                holder = json.loads(self.path.read_text())
            except (OSError, ValueError):
                holder = None
            if isinstance(holder, dict) and "pid" in holder:
                break
            time.sleep(0.025)
        if isinstance(holder, dict) and "pid" in holder:
            pid, host = holder.get("pid"), holder.get("host")
            here = host == socket.gethostname()
            who = f"process {pid}" + ("" if here else f" on host {host}")
            if here and pid == os.getpid():
                who += " (this process: a run in another thread)"
            who += f", started {holder.get('started', 'at an unknown time')}"
        else:
            who = f"a process that has not written its id to {self.path} yet"
        return (
            f"output folder {self.folder} is in use by another casml run ({who}); two runs "
            "in one folder would mix and delete each other's files. Wait for that run to "
            "end, or choose another folder (casml run --out DIR)."
        )

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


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
                _create_json(manifest, document)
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
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}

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

    def finished_ids(self) -> list[str]:
        """Ids of every unit with a sound record of this run's config, sorted."""
        return self._finished(self.config_hash)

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
    if record["unit"] != unit:
        return f"holds the record of unit {record['unit']!r}, not of {unit!r}"
    if config_hash is not None and record.get("config_hash") != config_hash:
        return (
            f"was written under config hash {record.get('config_hash')!r}, not this run's "
            f"{config_hash}"
        )
    return None
