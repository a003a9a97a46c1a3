"""The inbox index: ``(path, size, mtime_ns, sha256)`` of every inbox file a night has hashed.

A night hashes only the files that are new or whose size or modification time changed since
(:func:`flows.night.plans.hash_inbox` with ``index=``); the rest keep the hash the index holds, so
an inbox that only grows is not re-read whole every night. The index is one JSON file in the
lake (:func:`index_path`), written atomically (:func:`pipeline.files.write_bytes_atomic`), and
is only a cache: a missing or unreadable index means every file is hashed again, and the night
rewrites it.

As with ``make`` or ``rsync``, a file rewritten in place with the same size and the same
modification time keeps its old hash; an entry is only kept when the file did not change while
it was hashed and its modification time is at least :data:`RACY_NS` older than the hashing
(a write in the same clock tick would not change it). Plain file logic: nothing here imports
prefect, dask or duckdb.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import NamedTuple

from pipeline.errors import PipelineError

__all__ = ["INDEX_NAME", "RACY_NS", "IndexEntry", "index_path", "read_index", "write_index"]

#: the index's file name at the lake's root
INDEX_NAME = "inbox_index.json"
#: entries whose modification time is this close to the hashing are not kept (hashed again)
RACY_NS = 2_000_000_000
_FORMAT = 1


class IndexEntry(NamedTuple):
    size: int
    mtime_ns: int
    sha256: str


def index_path(lake_root: str | os.PathLike) -> Path:
    """The index file of a local lake root."""
    return Path(lake_root) / INDEX_NAME


def read_index(path: str | os.PathLike) -> dict[str, IndexEntry]:
    """``{source_path: IndexEntry}``; ``{}`` when there is no index yet. Raises
    :class:`~pipeline.errors.PipelineError` (one line naming the file) when it cannot be read
    or is not an index: the night then hashes every file and rewrites it."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise PipelineError(f"{path}: inbox index cannot be read: {exc.strerror or exc}; every inbox file is hashed") from None
    try:
        data = json.loads(raw)
        if data.get("format") != _FORMAT:
            raise ValueError(f"format {data.get('format')!r}, expected {_FORMAT}")
        return {str(p): IndexEntry(int(size), int(mtime), str(sha)) for p, size, mtime, sha in data["files"]}
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise PipelineError(f"{path}: not an inbox index ({type(exc).__name__}: {exc}); every inbox file is hashed") from None


def write_index(path: str | os.PathLike, index: dict[str, IndexEntry], *, file_mode: int, dir_mode: int) -> Path:
    """Write the index whole or not at all (sorted by path)."""
    from pipeline.files import write_bytes_atomic

    files = [[p, e.size, e.mtime_ns, e.sha256] for p, e in sorted(index.items())]
    data = json.dumps({"format": _FORMAT, "files": files}, separators=(",", ":")).encode()
    return write_bytes_atomic(path, data, file_mode=file_mode, dir_mode=dir_mode)
