"""One run per output folder: an exclusive, non-blocking :func:`fcntl.flock`.

The kernel drops the lock when the process ends, however it ends, so a
killed run never leaves its folder locked.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from casml.errors import CasmlError
from casml.utils.files import FILE_MODE

__all__ = ["LOCK_NAME", "FolderLock"]

LOCK_NAME = ".casml.lock"
"""The lock file a run holds in its output folder (see :class:`FolderLock`)."""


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
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, FILE_MODE)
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
