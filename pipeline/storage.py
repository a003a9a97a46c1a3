"""Where the lake lives: a local folder, or any fsspec URL (object storage).

Public API
----------
- :class:`LakeFS` : a lake root resolved once to ``(filesystem, root)``, with the few
  operations the lake needs: :meth:`~LakeFS.path`, :meth:`~LakeFS.is_file`,
  :meth:`~LakeFS.is_dir`, :meth:`~LakeFS.glob`, :meth:`~LakeFS.write_table` and
  :meth:`~LakeFS.read_table`. (DuckDB reads a lake through
  :func:`warehouse.lakefs.register_lake`: nothing here knows DuckDB.)
- :func:`is_url` : whether a lake root names a URL (``scheme://...``) rather than a path.
- :func:`lake_root` : a ``--lake`` / ``VTRAINER_LAKE`` value as a root: a :class:`~pathlib.Path`
  for a path, the string itself for a URL (``Path`` would fold ``s3://`` into ``s3:/``).

Local roots (a plain path or a ``file://`` URL) keep the original code path exactly: every
file is written to a temporary name in its final folder, fsync-ed, chmod-ed, and renamed into
place with ``os.replace``; folders are created with ``dir_mode`` (:mod:`pipeline.files`).
Paths on a local root are :class:`~pathlib.Path` objects.

Other roots (``s3://bucket/lake``, ``gs://...``, ``memory://lake`` ...) are resolved with
:func:`fsspec.core.url_to_fs`; each Parquet file is written with one ``fs.open(path, "wb")``,
which object stores commit as a single PUT when the file is closed: a reader sees the whole
file or none of it, never a partial one. Permission modes do not apply there (access is the
bucket's policy). Paths on such a root are protocol-prefixed URL strings
(``s3://bucket/lake/sessions/<id>.parquet``), which every function of the lake accepts back.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.files import write_atomic

if TYPE_CHECKING:  # pyarrow is imported when a table is read or written (light CLI start)
    import pyarrow as pa

__all__ = ["LakeFS", "is_url", "lake_root", "write_local_atomic", "write_parquet"]


def is_url(root: str | os.PathLike) -> bool:
    """True when ``root`` is an fsspec URL (``scheme://...`` or a ``::`` chain), not a path."""
    if isinstance(root, LakeFS):
        return not root.local
    s = os.fspath(root)
    return "://" in s or "::" in s


def lake_root(value: str | os.PathLike) -> Path | str:
    """``value`` as a lake root: a ``Path`` for a local path, the URL string for a URL."""
    s = os.fspath(value)
    return s if is_url(s) else Path(s)


def write_parquet(table: pa.Table, where) -> None:
    """``table`` as Parquet to ``where`` (a path or a binary file), the lake's one encoding.

    zstd; strings dictionary-encoded (a joint name or an id is a few distinct values over
    ~90,000 rows); floating-point columns byte-stream-split and never dictionary-encoded (a
    dictionary of measured values only grows the file): lossless, 5 % smaller on BVH angles and
    up to 2x on float32 measures than pyarrow's defaults.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    floats = [f.name for f in table.schema if pa.types.is_floating(f.type)]
    others = [f.name for f in table.schema if f.name not in floats]
    pq.write_table(table, where, compression="zstd", use_dictionary=others, use_byte_stream_split=floats or False)


def write_local_atomic(table: pa.Table, path: Path, *, file_mode: int, dir_mode: int) -> Path:
    """Write ``table`` to local ``path`` as Parquet via a temporary file and an atomic rename
    (:func:`pipeline.files.write_atomic`)."""
    return write_atomic(path, lambda f: write_parquet(table, f), file_mode=file_mode, dir_mode=dir_mode)


class LakeFS:
    """A lake root resolved once: a local folder or a folder of an fsspec filesystem.

    Parameters
    ----------
    root : str, path-like or LakeFS
        ``/srv/lake``, ``data/lake``, ``file:///srv/lake``, ``s3://bucket/lake``,
        ``memory://lake`` ... A LakeFS is returned as is (see :meth:`of`).

    Attributes
    ----------
    local : bool
        True for a plain path or a ``file://`` URL (the ``os.replace`` code path).
    fs : fsspec.AbstractFileSystem or None
        the filesystem of a non-local root (None when local).
    root : Path or str
        the root folder: a Path when local, a protocol-prefixed URL otherwise.
    """

    __slots__ = ("local", "fs", "root")

    def __init__(self, root: str | os.PathLike | LakeFS):
        if isinstance(root, LakeFS):
            self.local, self.fs, self.root = root.local, root.fs, root.root
            return
        s = os.fspath(root)
        if not is_url(s):
            self.local, self.fs, self.root = True, None, Path(s)
            return
        from fsspec.core import url_to_fs
        from fsspec.implementations.local import LocalFileSystem

        fs, stripped = url_to_fs(s)
        if isinstance(fs, LocalFileSystem):
            self.local, self.fs, self.root = True, None, Path(stripped)
        else:
            self.local, self.fs = False, fs
            self.root = fs.unstrip_protocol(stripped.rstrip("/") or "/")

    @classmethod
    def of(cls, root: str | os.PathLike | LakeFS) -> LakeFS:
        return root if isinstance(root, LakeFS) else cls(root)

    def __repr__(self) -> str:
        return f"LakeFS({str(self.root)!r})"

    def __str__(self) -> str:
        return str(self.root)

    # ------------------------------------------------------------------ paths

    def path(self, *parts: str) -> Path | str:
        """``root/part/...``: a Path when local, a URL string otherwise."""
        if self.local:
            return self.root.joinpath(*parts)
        return "/".join([self.root.rstrip("/"), *parts])

    def is_file(self, path: str | os.PathLike) -> bool:
        if self.local:
            return Path(path).is_file()
        return self.fs.isfile(os.fspath(path))

    def is_dir(self, path: str | os.PathLike | None = None) -> bool:
        path = self.root if path is None else path
        if self.local:
            return Path(path).is_dir()
        return self.fs.isdir(os.fspath(path))

    def glob(self, folder: str | os.PathLike, pattern: str = "*.parquet") -> list[Path | str]:
        """The entries of ``folder`` matching ``pattern`` (one level), sorted."""
        if self.local:
            return sorted(Path(folder).glob(pattern))
        base = os.fspath(folder).rstrip("/")
        if not self.fs.isdir(base):
            return []
        return sorted(self.fs.unstrip_protocol(p) for p in self.fs.glob(f"{base}/{pattern}"))

    @staticmethod
    def stem(path: str | os.PathLike) -> str:
        """File name without its last suffix (``.../<id>.parquet`` -> ``<id>``)."""
        name = os.fspath(path).rstrip("/").rsplit("/", 1)[-1]
        return name.rsplit(".", 1)[0] if "." in name else name

    # ------------------------------------------------------------------ tables

    def write_table(
        self, table: pa.Table, path: str | os.PathLike, *, file_mode: int, dir_mode: int
    ) -> Path | str:
        """Write ``table`` as Parquet at ``path``, whole or not at all.

        Local: temporary file, chmod ``file_mode``, ``os.replace``. Otherwise: one
        ``fs.open(path, "wb")`` (a single PUT on object stores); the modes do not apply.
        """

        if self.local:
            return write_local_atomic(table, Path(path), file_mode=file_mode, dir_mode=dir_mode)
        path = os.fspath(path)
        try:
            self._put(table, path)
        except FileNotFoundError:  # a filesystem with real folders (sftp, ...): make them
            self.fs.makedirs(path.rsplit("/", 1)[0], exist_ok=True)
            self._put(table, path)
        return path

    def _put(self, table: pa.Table, path: str) -> None:
        """One ``fs.open(path, "wb")``: object stores upload it as one PUT on close.

        No ``makedirs`` first: object stores have no folders, and s3fs would try to create
        a missing bucket."""
        with self.fs.open(path, "wb") as f:
            write_parquet(table, f)

    def read_table(self, path: str | os.PathLike, *, columns: list[str] | None = None) -> pa.Table:
        import pyarrow.parquet as pq

        if self.local:
            return pq.read_table(path, columns=columns)
        with self.fs.open(os.fspath(path), "rb") as f:
            return pq.read_table(f, columns=columns)
