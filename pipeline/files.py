"""Local files holding patient data: one atomic writer, one folder maker, one bounded reader.

Public API
----------
- :func:`read_regular` : the bytes of a regular file, refusing FIFOs and devices and counting
  the size limit while reading.
- :func:`sha256_regular` : the same file's sha256, hashed in chunks under the same rules.
- :func:`write_bytes_atomic` : write bytes to a path, whole or not at all.
- :func:`write_atomic` : the same for a writer that streams into an open binary file
  (``pyarrow.parquet.write_table``).
- :func:`make_dirs` : create a folder and its missing parents, each with ``dir_mode``.
- :func:`set_mode` : chmod a file when it exists (e.g. DuckDB's ``.wal`` after the writer closes).
- :data:`FILE_MODE`, :data:`DIR_MODE` : the defaults, owner and group only (0o660, 0o770).

A write goes to a temporary name in the final folder (``.<name>.tmp-<random>``, never matched
by ``*.parquet`` or ``*.bvh``), is flushed and fsync-ed, chmod-ed to ``file_mode`` and renamed
into place with ``os.replace`` (atomic on POSIX): a reader, or a run killed at any point, sees
the old file or the new one, never a part. Modes are set with ``chmod``, which the umask does
not filter (``open``'s and ``mkdir``'s modes are), so a 022 umask still gives 0o660 files.

Reading an input (a recording, a sidecar) opens it non-blocking, checks with ``fstat`` on the
open file that it is a regular file (a FIFO would block the open for ever, ``/dev/zero`` never
ends) and stops as soon as more than ``max_bytes`` came in: ``stat`` sizes are not trusted
(``/proc`` files say 0, a file may grow while it is read).
"""

from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from pipeline.errors import InputFileError

__all__ = [
    "DIR_MODE",
    "FILE_MODE",
    "make_dirs",
    "read_regular",
    "set_mode",
    "sha256_regular",
    "write_atomic",
    "write_bytes_atomic",
]

#: permission bits of a patient-data file: owner and group read/write
FILE_MODE = 0o660
#: permission bits of a patient-data folder: owner and group only
DIR_MODE = 0o770


_CHUNK = 1 << 20
_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder"))  # fmt: skip


def _open_regular(path: str | os.PathLike):
    """An unbuffered binary file object on ``path``, which must be a regular file."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)  # non-blocking: opening a FIFO without a writer returns at once
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
        raise InputFileError(f"{path}: {kind}, not a regular file; only regular files are read")
    return os.fdopen(fd, "rb", buffering=0)


def _too_large(path, max_bytes: int) -> InputFileError:
    return InputFileError(f"{path}: exceeds the size limit of {max_bytes} bytes (counted while reading)")


def read_regular(path: str | os.PathLike, *, max_bytes: int) -> bytes:
    """The bytes of regular file ``path``, at most ``max_bytes`` of them.

    Raises
    ------
    InputFileError
        ``path`` is not a regular file (FIFO, device, socket, folder), cannot be opened, or
        holds more than ``max_bytes`` bytes. The limit is counted on the bytes read (never
        more than ``max_bytes + 1`` are read), not taken from ``stat``.
    """
    with _open_regular(path) as f:
        hint = os.fstat(f.fileno()).st_size
        chunks: list[bytes] = []
        total = 0
        want = min(hint, max_bytes) + 1 if hint else _CHUNK
        try:
            while block := f.read(min(want, max_bytes + 1 - total)):
                chunks.append(block)
                total += len(block)
                if total > max_bytes:
                    raise _too_large(path, max_bytes)
                want = _CHUNK
        except OSError as exc:
            raise InputFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)


def sha256_regular(path: str | os.PathLike, *, max_bytes: int) -> str:
    """Hex sha256 of regular file ``path``, read in chunks under the rules of :func:`read_regular`."""
    h = hashlib.sha256()
    total = 0
    with _open_regular(path) as f:
        try:
            while block := f.read(min(_CHUNK, max_bytes + 1 - total)):
                total += len(block)
                if total > max_bytes:
                    raise _too_large(path, max_bytes)
                h.update(block)
        except OSError as exc:
            raise InputFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    return h.hexdigest()


def make_dirs(path: str | os.PathLike, dir_mode: int = DIR_MODE) -> Path:
    """Create folder ``path`` and its missing parents, each chmod-ed to ``dir_mode``; returns it.

    Folders that exist already (or that another process creates meanwhile) are left as they are.
    """
    path = Path(path)
    if path.is_dir():
        return path
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            os.mkdir(d, dir_mode)
        except FileExistsError:
            continue  # made by someone else meanwhile: theirs
        os.chmod(d, dir_mode)  # mkdir's mode is filtered by the umask; chmod is not
    return path


def write_atomic(
    path: str | os.PathLike,
    write: Callable[[BinaryIO], object],
    *,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> Path:
    """Create ``path`` whole or not at all: ``write(f)`` fills a temporary file beside it.

    Parameters
    ----------
    path : path-like
        the file; its missing parent folders are created with ``dir_mode``.
    write : callable
        ``write(f)`` writes the content to the open binary file ``f`` (not closing it).
    file_mode, dir_mode : int
        permission bits of the file and of the folders this call creates.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    make_dirs(path.parent, dir_mode)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def write_bytes_atomic(
    path: str | os.PathLike, data: bytes, *, file_mode: int = FILE_MODE, dir_mode: int = DIR_MODE
) -> Path:
    """Write ``data`` to ``path`` atomically with ``file_mode`` (see :func:`write_atomic`)."""
    return write_atomic(path, lambda f: f.write(data), file_mode=file_mode, dir_mode=dir_mode)


def set_mode(path: str | os.PathLike, file_mode: int = FILE_MODE) -> bool:
    """chmod ``path`` to ``file_mode`` when it exists; returns whether it did."""
    try:
        os.chmod(path, file_mode)
    except FileNotFoundError:
        return False
    return True
