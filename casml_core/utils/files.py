"""Atomic file writes: a reader sees the whole file or none.

Every file casml writes (models, datasets, run records, results) goes to a
temporary file in the same folder, is flushed to disk and moved into place
with :func:`os.replace`.  A leaf module: it imports nothing of casml.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = [
    "FILE_MODE",
    "TMP_MARKER",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "create_json",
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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TMP_MARKER}", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)  # mkstemp's 0600 would survive the rename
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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{TMP_MARKER}", dir=path.parent)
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
