"""Local files holding patient data: one atomic writer and one folder maker, with explicit modes.

Public API
----------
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
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["DIR_MODE", "FILE_MODE", "make_dirs", "set_mode", "write_atomic", "write_bytes_atomic"]

#: permission bits of a patient-data file: owner and group read/write
FILE_MODE = 0o660
#: permission bits of a patient-data folder: owner and group only
DIR_MODE = 0o770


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
