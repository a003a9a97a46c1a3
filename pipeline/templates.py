"""Read a template folder: ``<exercise>.bvh`` or ``<exercise>/*.bvh`` takes, optional sidecars.

Public API
----------
- :func:`load_library` : read a template folder into a :class:`~pipeline.library.Library`.
- :func:`library_version` : the version :func:`load_library` gives a folder, from its bytes alone.

The files, the sidecars' TOML or JSON and the content hash are read here; what becomes of them
(the sidecar's settings checked, the idle lead-in trimmed) is :mod:`pipeline.library`'s, the
analysis' own code. A sidecar's keys: :data:`pipeline.library.SIDECAR_KEYS` (see that module).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path

from pipeline.bvh import read_bvh
from pipeline.config import TemplateConfig
from pipeline.errors import BvhError, LibraryError
from pipeline.library import Library, make_library, make_template

__all__ = ["library_version", "load_library"]


def _read_sidecar(path: Path) -> tuple[dict, bytes]:
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode()) if path.suffix == ".toml" else json.loads(raw)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LibraryError(f"{path}: cannot parse sidecar: {exc}") from exc
    if not isinstance(data, dict):
        raise LibraryError(f"{path}: sidecar must be a table/object")
    return data, raw


def _template_files(root: Path) -> list[tuple[Path, str, str]]:
    """``(file, template name, exercise)`` of every template, by name; LibraryError for a
    missing or empty folder and an exercise that is both a file and a folder of takes."""
    if not root.is_dir():
        raise LibraryError(f"{root}: template folder not found")

    def bvh(folder: Path) -> list[Path]:
        return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".bvh" and not p.name.startswith("."))

    files = [(f, f.stem, f.stem) for f in bvh(root)]
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if sub.name in {stem for _, stem, _ in files}:
            raise LibraryError(f"{root}: exercise {sub.name!r} is both {sub.name}.bvh and a folder of takes; keep one")
        files += [(f, f"{sub.name}/{f.stem}", sub.name) for f in bvh(sub)]
    files.sort(key=lambda x: x[1])  # exercises and their takes by name, files and folders alike
    if not files:
        raise LibraryError(f"{root}: no <exercise>.bvh templates (or <exercise>/*.bvh takes) found")
    return files


def _sidecar(root: Path, f: Path, name: str, exercise: str) -> Path | None:
    """The sidecar of template ``f``: its own ``.toml``/``.json``; for a take in a folder, else
    the exercise's."""
    candidates = [f.with_suffix(ext) for ext in (".toml", ".json")]
    if name != exercise:
        candidates += [root / f"{exercise}{ext}" for ext in (".toml", ".json")]
    return next((c for c in candidates if c.is_file()), None)


def _version_entry(name: str, file_sha256: str, sidecar: bytes) -> bytes:
    """One template's share of :attr:`Library.version` (both :func:`load_library` and
    :func:`library_version` hash these, in name order)."""
    return f"{name}\n{file_sha256}\n".encode() + hashlib.sha256(sidecar).digest()


def library_version(path: str | Path) -> str:
    """The :attr:`Library.version` :func:`load_library` would give ``path``, from the files'
    bytes alone: nothing is parsed or checked (a night with nothing to analyse asks only this).

    Raises
    ------
    LibraryError
        the folder is missing or holds no template (as :func:`load_library`).
    """
    from pipeline.bvh import DEFAULT_MAX_BYTES
    from pipeline.files import sha256_regular

    root = Path(path)
    h = hashlib.sha256()
    for f, name, exercise in _template_files(root):
        side = _sidecar(root, f, name, exercise)
        raw = side.read_bytes() if side is not None else b""
        digest = sha256_regular(f, max_bytes=DEFAULT_MAX_BYTES)
        h.update(_version_entry(name, digest, raw))
    return h.hexdigest()[:12]


def load_library(path: str | Path, *, max_bytes: int | None = None, config: TemplateConfig | None = None) -> Library:
    """Read every ``<exercise>.bvh`` and ``<exercise>/*.bvh`` in ``path`` as the library.

    ``config`` says how idle lead-ins and tails are trimmed (default :class:`TemplateConfig`).
    Hidden files and folders (``.name``) are ignored.

    Raises
    ------
    LibraryError
        Naming the file, for an empty folder, a bad BVH, a bad sidecar or templates of
        different skeleton families (no joint in common).
    """
    root = Path(path)
    files = _template_files(root)
    h = hashlib.sha256()
    templates = []
    for f, name, exercise in files:
        try:
            motion = read_bvh(f) if max_bytes is None else read_bvh(f, max_bytes=max_bytes)
        except BvhError as exc:
            raise LibraryError(f"template {exc}") from exc
        data, raw, where = {}, b"", f
        side = _sidecar(root, f, name, exercise)
        if side is not None:
            data, raw = _read_sidecar(side)
            where = side
        templates.append(make_template(name, exercise, motion, data, where=str(where), config=config))
        h.update(_version_entry(name, motion.sha256, raw))
    return make_library(templates, h.hexdigest()[:12], path=str(root), config=config)

