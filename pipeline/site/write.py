"""Writing the clinic site: each page atomically, only when its bytes change; stale pages go.

Public API
----------
- :func:`write_pages` : write ``{relative path: html}`` under the site folder, skipping a page
  whose file already holds the same bytes (compared by sha256).
- :func:`prune_pages` : remove generated pages (``patients/*.html``, ``sessions/session-*.html``)
  that the current site no longer links.
- :func:`content_hash` : the sha256 hex digest of bytes (the comparison both use).

Pages hold patient data: every file is written by :func:`pipeline.files.write_bytes_atomic`
(temporary name, fsync, chmod to ``file_mode`` whatever the umask, rename), folders get
``dir_mode``. A reader, or a night killed at any moment, sees the old page or the new one.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping
from pathlib import Path, PurePosixPath

from pipeline.errors import ParameterError
from pipeline.files import DIR_MODE, FILE_MODE, make_dirs, write_bytes_atomic

__all__ = ["GENERATED", "content_hash", "prune_pages", "write_pages"]

#: the generated pages :func:`prune_pages` may remove, as globs relative to the site folder
GENERATED = ("patients/*.html", "sessions/session-*.html")


def content_hash(data: bytes) -> str:
    """sha256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


def _target(out: Path, rel: str) -> Path:
    p = PurePosixPath(rel)
    if p.is_absolute() or not p.parts or any(part in ("", ".", "..") for part in p.parts):
        raise ParameterError(f"page path {rel!r} must be a plain relative path inside the site folder")
    return out.joinpath(*p.parts)


def _same_bytes(path: Path, digest: str) -> bool:
    try:
        return content_hash(path.read_bytes()) == digest
    except OSError:  # absent or unreadable: write it
        return False


def write_pages(pages: Mapping[str, str | bytes], out: str | os.PathLike, *,
                file_mode: int = FILE_MODE, dir_mode: int = DIR_MODE) -> tuple[list[str], list[str]]:  # fmt: skip
    """Write every page whose file differs; returns ``(written, unchanged)`` relative paths.

    Parameters
    ----------
    pages : mapping of str to str or bytes
        relative POSIX path (``index.html``, ``patients/p001.html``) to the page (str: UTF-8).
    out : path-like
        the site folder (created with ``dir_mode``).
    file_mode, dir_mode : int
        permission bits of the files written and of the folders created.
    """
    out = make_dirs(Path(out), dir_mode)
    written, unchanged = [], []
    for rel, page in pages.items():
        data = page.encode("utf-8") if isinstance(page, str) else bytes(page)
        path = _target(out, rel)
        if _same_bytes(path, content_hash(data)):
            unchanged.append(rel)
            continue
        write_bytes_atomic(path, data, file_mode=file_mode, dir_mode=dir_mode)
        written.append(rel)
    return written, unchanged


def prune_pages(out: str | os.PathLike, keep: Iterable[str], *, patterns: Iterable[str] = GENERATED) -> list[str]:
    """Remove files matching ``patterns`` under ``out`` that are not in ``keep`` (relative
    POSIX paths); returns the removed ones. Nothing else in the folder is touched."""
    out = Path(out)
    keep = set(keep)
    removed = []
    for pattern in patterns:
        for path in sorted(out.glob(pattern)):
            rel = path.relative_to(out).as_posix()
            if rel not in keep and path.is_file():
                path.unlink()
                removed.append(rel)
    return removed
