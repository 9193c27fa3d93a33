"""Reading ``.npz`` archives whose every size is checked before any data is read.

``numpy.load`` allocates each member's array from the shape its ``.npy``
header declares and only then reads the data, so a small archive whose
header declares billions of zeros (a zip bomb: 3 MB on disk, 3 GB once
read) is refused, if at all, after the damage.  :class:`NpzReader` reads a
member's header first (:func:`numpy.lib.format.read_magic` and
``read_array_header_1_0``/``_2_0`` on the zip member's stream), and refuses,
before a byte of data is read or an array allocated:

* a dtype holding Python objects (loading it would unpickle);
* a shape or dtype other than the caller expects (from its own header);
* more bytes than the member can honestly hold: more than the size the zip
  directory declares for it, or more than :data:`MAX_RATIO` times its
  compressed size once past :data:`SMALL_BYTES` (real data compresses by
  a few times; a bomb by a thousand).

Then it reads exactly the declared bytes into one array.  Used by the model
files (:mod:`casml.learner.model_file`) and the data sets
(:mod:`casml.datasets.npz_format`).  A leaf module: it imports nothing of casml.
"""

from __future__ import annotations

import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
from numpy.lib import format as npy_format
from numpy.typing import NDArray

__all__ = ["MAX_RATIO", "SMALL_BYTES", "MemberInfo", "NpzMemberError", "NpzReader"]

MAX_RATIO = 100
"""Most bytes an array may declare per byte it takes compressed in the archive.

numpy's ``savez`` stores members uncompressed (ratio 1); ``savez_compressed``
of measured data gives 1-10; the zip bombs of issue 20 declare 1,000 times
their size and more.
"""

SMALL_BYTES = 64 * 1024**2
"""Arrays up to this size (64 MiB) are read whatever their compression ratio."""


_CHUNK = 1024**2
"""Bytes read from a member at a time."""


class NpzMemberError(ValueError):
    """One member of an archive cannot be read safely; ``member`` names it.

    Parameters
    ----------
    member : str
        The array's name (the member without ``.npy``).
    message : str
        What is wrong.
    """

    def __init__(self, member: str, message: str) -> None:
        super().__init__(f"{member}: {message}")
        self.member = member
        self.message = message


@dataclass(frozen=True)
class MemberInfo:
    """What a member's ``.npy`` header declares, and what the archive says of it.

    Attributes
    ----------
    name : str
        The array's name.
    shape : tuple of int
    dtype : numpy.dtype
    fortran_order : bool
    nbytes : int
        ``prod(shape) * dtype.itemsize``: the bytes its data takes.
    stored_bytes : int
        The member's uncompressed size, as the zip directory declares it.
    compressed_bytes : int
        Its size in the archive.
    """

    name: str
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran_order: bool
    nbytes: int
    stored_bytes: int
    compressed_bytes: int


class NpzReader:
    """An open ``.npz`` archive; members are read only after their headers pass the checks.

    Parameters
    ----------
    path : str or path-like
        The archive.

    Attributes
    ----------
    path : pathlib.Path
    files : list of str
        The arrays' names (the ``.npy`` members, without the suffix), as
        :attr:`numpy.lib.npyio.NpzFile.files`.

    Raises
    ------
    zipfile.BadZipFile, OSError
        When the file is no zip archive, or cannot be opened.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._zip = zipfile.ZipFile(self.path)
        self._members = {info.filename.removesuffix(".npy"): info for info in self._zip.infolist()}
        self.files = list(self._members)
        self._info: dict[str, MemberInfo] = {}

    def __enter__(self) -> NpzReader:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close the archive."""
        self._zip.close()

    def _header(self, name: str, stream: IO[bytes]) -> tuple[tuple[int, ...], bool, np.dtype]:
        try:
            version = npy_format.read_magic(stream)
            if version == (1, 0):
                return npy_format.read_array_header_1_0(stream)  # type: ignore[no-any-return]
            if version == (2, 0):
                return npy_format.read_array_header_2_0(stream)  # type: ignore[no-any-return]
        except (ValueError, EOFError, OSError, zipfile.BadZipFile) as exc:
            raise NpzMemberError(name, f"not a readable .npy header ({exc})") from None
        raise NpzMemberError(name, f".npy format version {version}; casml reads 1.0 and 2.0")

    def info(self, name: str) -> MemberInfo:
        """The member's header, checked for objects and for its size (no data is read).

        Parameters
        ----------
        name : str
            An entry of :attr:`files`.

        Returns
        -------
        MemberInfo

        Raises
        ------
        KeyError
            For a name the archive does not hold.
        NpzMemberError
            For an unreadable header, a dtype of Python objects, or a size
            the member cannot hold (see the module docstring).
        """
        if name in self._info:
            return self._info[name]
        member = self._members[name]
        with self._zip.open(member) as stream:
            shape, fortran, dtype = self._header(name, stream)
            offset = stream.tell()
        if dtype.hasobject:
            raise NpzMemberError(
                name,
                "an array of Python objects, which reading would have to unpickle (and "
                "unpickling runs code); casml's files hold numbers and strings only",
            )
        nbytes = math.prod(shape) * dtype.itemsize
        info = MemberInfo(
            name, tuple(shape), dtype, fortran, nbytes, member.file_size, member.compress_size
        )
        if offset + nbytes > member.file_size:
            raise NpzMemberError(
                name,
                f"its header declares {_size(nbytes)} ({dtype.str} of shape {tuple(shape)}), but "
                f"the archive holds {_size(member.file_size - offset)} for it: truncated or forged",
            )
        if nbytes > SMALL_BYTES and nbytes > MAX_RATIO * member.compress_size:
            raise NpzMemberError(
                name,
                f"its header declares {_size(nbytes)} ({dtype.str} of shape {tuple(shape)}) "
                f"from {_size(member.compress_size)} compressed, more than {MAX_RATIO} times "
                "its size: a zip bomb? (not read)",
            )
        self._info[name] = info
        return info

    def read(
        self,
        name: str,
        *,
        dtype: str | None = None,
        shape: tuple[int | None, ...] | None = None,
    ) -> NDArray:
        """The member's array, read only after its header matches what the caller expects.

        Parameters
        ----------
        name : str
            An entry of :attr:`files`.
        dtype : str, optional
            The expected ``dtype.str`` (e.g. ``"<f8"``); None: any.
        shape : tuple of int or None, optional
            The expected shape, None in a dimension leaving it free; None: any.

        Returns
        -------
        ndarray
            A new, writeable array.

        Raises
        ------
        KeyError
            For a name the archive does not hold.
        NpzMemberError
            For the problems of :meth:`info`, a dtype or shape other than
            expected, or data that ends early.
        """
        info = self.info(name)
        if dtype is not None and info.dtype.str != dtype:
            raise NpzMemberError(
                name, f"dtype {info.dtype.str}, but {dtype} is expected (not read)"
            )
        if shape is not None and (
            len(shape) != len(info.shape)
            or any(w is not None and w != g for w, g in zip(shape, info.shape, strict=True))
        ):
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise NpzMemberError(name, f"shape {info.shape}, but {want} is expected (not read)")
        count = math.prod(info.shape)
        flat = np.empty(count, dtype=info.dtype)
        with self._zip.open(self._members[name]) as stream:
            self._header(name, stream)
            view = flat.view(np.uint8) if info.nbytes else np.empty(0, np.uint8)
            filled = 0
            try:
                while filled < info.nbytes:  # 1 MiB at a time: no more than declared is read
                    chunk = stream.read(min(info.nbytes - filled, _CHUNK))
                    if not chunk:
                        break
                    view[filled : filled + len(chunk)] = np.frombuffer(chunk, dtype=np.uint8)
                    filled += len(chunk)
            except (OSError, EOFError, zipfile.BadZipFile) as exc:  # zlib errors, CRC
                raise NpzMemberError(
                    name, f"cannot be read ({type(exc).__name__}: {exc})"
                ) from None
        if filled < info.nbytes:
            raise NpzMemberError(
                name, f"{_size(filled)} of data where the header declares {_size(info.nbytes)}"
            )
        if info.fortran_order:
            return flat.reshape(info.shape[::-1]).transpose()
        return flat.reshape(info.shape)


def _size(nbytes: int) -> str:
    """Bytes for a message: ``3.2 GB (3,221,225,472 bytes)``."""
    if nbytes < 1000:
        return f"{nbytes} bytes"
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit} ({nbytes:,} bytes)"
    return f"{nbytes:,} bytes"
