"""Atomic file writes: a reader sees the whole file or none.

Every file casml writes (models, datasets, run records, results) goes to a
temporary file in the same folder, is flushed to disk and moved into place
with :func:`os.replace`.  A leaf module: it imports nothing of casml.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import re
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = [
    "FILE_MODE",
    "TMP_MARKER",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "create_json",
    "remove_stale_temporaries",
]

TMP_MARKER = ".casml-tmp-"
"""Infix of the temporary files written before an atomic rename.

A temporary file is named ``.<name>.casml-tmp-<pid>-<host>-<random>``
(``<host>``: 8 hex digits of the host name's SHA-256): hidden, distinct
enough that cleaning up never touches a user's own files, and telling which
process wrote it, so that a later write of the same file removes what a
killed writer left (:func:`remove_stale_temporaries`)."""

STALE_UNOWNED_SECONDS = 24 * 3600.0
"""Age after which a temporary file that names no writer (an older casml's) is stale."""

_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this host (one of another user's counts)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Remove the temporary files of ``path`` that a killed writer left; return them.

    A temporary file of ``path`` (``.<name>.casml-tmp-*`` beside it) is
    stale when the process it names ran on this host and runs no more, or,
    for a file that names no writer (an older casml's), when it is older
    than :data:`STALE_UNOWNED_SECONDS`.  One that another host wrote (a
    shared file system) is left alone, and so is a live writer's.

    Parameters
    ----------
    path : pathlib.Path
        The file whose temporaries are looked for.

    Returns
    -------
    list of pathlib.Path
        The files removed.
    """
    owned = re.compile(rf"^\.{re.escape(path.name)}{re.escape(TMP_MARKER)}(\d+)-([0-9a-f]{{8}})-")
    removed: list[Path] = []
    try:
        candidates = list(path.parent.glob(f".{glob.escape(path.name)}{TMP_MARKER}*"))
    except OSError:
        return removed
    now = time.time()
    for tmp in candidates:
        match = owned.match(tmp.name)
        try:
            if match is not None:
                stale = match.group(2) == _HOST and not _alive(int(match.group(1)))
            else:
                stale = now - tmp.stat().st_mtime > STALE_UNOWNED_SECONDS
            if stale:
                tmp.unlink()
                removed.append(tmp)
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    return removed


def _temporary(path: Path) -> tuple[int, str]:
    """A new temporary file beside ``path``, after removing the stale ones of killed writers."""
    remove_stale_temporaries(path)
    prefix = f".{path.name}{TMP_MARKER}{os.getpid()}-{_HOST}-"
    return tempfile.mkstemp(prefix=prefix, dir=path.parent)


def _file_mode() -> int:
    """``0o666`` less the process umask: the mode ``open()`` would have given."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


FILE_MODE = _file_mode()  # read once, at import (os.umask is process-wide)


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
    fd, tmp = _temporary(path)
    try:
        os.fchmod(fd, FILE_MODE)  # mkstemp's 0600 would survive the rename
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename is not None or exc.errno is None:
            raise
        # a write error (ENOSPC, EIO) names no file: say which one could not be written
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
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


def create_json(path: Path, value: Any) -> None:
    """Write ``value`` to ``path`` whole and exclusively: FileExistsError if it exists.

    The content goes to a temporary file first, which is then hard-linked to
    ``path`` (atomic and exclusive); a file system without hard links gets
    an exclusive ``open(path, "x")`` instead.

    Parameters
    ----------
    path : pathlib.Path
        The file to create.
    value : object
        JSON-able (no NaN or infinity).

    Raises
    ------
    FileExistsError
        If ``path`` exists.
    """
    data = (json.dumps(value, indent=2, allow_nan=False) + "\n").encode()
    fd, tmp = _temporary(path)
    try:
        os.fchmod(fd, FILE_MODE)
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
