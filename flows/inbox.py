"""The nightly inbox: find new recordings, validate where they sit, read their sidecars.

Public API
----------
- :func:`discover` : every ``*.bvh`` under an inbox, each as an :class:`InboxFile`.
- :func:`parse_inbox_path` : one path -> :class:`InboxFile` (metadata, or the problem).
- :func:`read_sidecar` : the optional ``<stem>.json`` next to a recording.
- :func:`validate_patient_id`, :func:`parse_date` : the two checks the path and sidecar share.
- :data:`PATIENT_ID`, :data:`SIDECAR_KEYS`.
- :class:`InboxFile`.

Layout::

    <inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh
    <inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].json     optional sidecar, same stem

``patient_id`` matches ``^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$`` and the date must be a real
calendar date. The sidecar is a JSON object with any of ``prescribed_exercise``,
``prescribed_exercises`` (a routine: a list of exercise names), ``notes``, ``patient_id`` and
``recorded_on`` (the last two override the path's and are validated the same
way). A recording that does not fit (a file at the inbox top level or nested deeper than one
patient folder, a bad patient id such as ``../x`` or ``p1'; DROP TABLE``, a bad date, a
symbolic link, a FIFO, device or other file that is not a regular file, a sidecar that is not
valid JSON or holds unknown keys) is returned with
``error`` set and is never parsed: the nightly flow records it as an ingest error row.

Hidden files and folders (a leading ``.``, e.g. uploads in progress) are skipped, as are files
that are not ``.bvh`` (any case). Nothing here imports prefect: it is plain path logic.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.ids import PATIENT_ID, is_patient_id

__all__ = [
    "PATIENT_ID",
    "SIDECAR_KEYS",
    "MAX_SIDECAR_BYTES",
    "InboxFile",
    "InboxError",
    "discover",
    "parse_inbox_path",
    "read_sidecar",
    "validate_patient_id",
    "parse_date",
    "file_sha256",
]

#: what a patient folder may be called
#: keys a session sidecar may hold
SIDECAR_KEYS = frozenset({"prescribed_exercise", "prescribed_exercises", "notes", "patient_id", "recorded_on"})
#: the most exercises a sidecar may prescribe for one session
MAX_PRESCRIBED = 64
#: sidecars larger than this are refused (they hold a few short strings)
MAX_SIDECAR_BYTES = 64 * 1024
_MAX_TEXT = {"prescribed_exercise": 128, "notes": 8192}
_STEM = re.compile(r"(\d{4}-\d{2}-\d{2})(?:_.*)?", re.DOTALL)


class InboxError(PipelineError, ValueError):
    """A recording's place in the inbox, or its sidecar, does not fit the layout (a
    :class:`pipeline.errors.PipelineError`, and a ``ValueError`` as before)."""


@dataclass(frozen=True)
class InboxFile:
    """One recording found in the inbox.

    Attributes
    ----------
    path : Path
        the ``.bvh`` file.
    meta : dict
        session columns for :func:`pipeline.lake.ingest_file`: ``patient_id`` (str),
        ``recorded_on`` (``datetime.date``), ``prescribed_exercise`` and ``notes`` (str or
        None). Empty when ``error`` is set.
    error : str or None
        why the file is refused, naming the file; None when it fits.
    sidecar : Path or None
        the sidecar that was read, if any.
    """

    path: Path
    meta: dict = field(default_factory=dict)
    error: str | None = None
    sidecar: Path | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def validate_patient_id(value: object, *, where: str = "patient_id") -> str:
    """Return ``value`` when it is a valid patient id, else raise :class:`InboxError`."""
    if not is_patient_id(value):
        raise InboxError(
            f"{where}={value!r} is not a valid patient id "
            "(1-64 of letters, digits, '_' and '-', starting with a letter or digit)"
        )
    return value


def parse_date(value: object, *, where: str = "recorded_on") -> dt.date:
    """``YYYY-MM-DD`` text -> ``datetime.date``; :class:`InboxError` unless a real date."""
    if not isinstance(value, str) or not re.fullmatch(r"\d{4}-\d{2}-\d{2}", value):
        raise InboxError(f"{where}={value!r} is not a date in YYYY-MM-DD form")
    try:
        return dt.date.fromisoformat(value)
    except ValueError as exc:
        raise InboxError(f"{where}={value!r} is not a real date ({exc})") from None


def read_sidecar(path: str | os.PathLike[str]) -> dict:
    """Read and validate a session sidecar; returns only the keys it sets.

    Raises
    ------
    InboxError
        unreadable, too large, not a JSON object, unknown keys, or a bad value.
    """
    from pipeline.errors import InputFileError
    from pipeline.files import read_regular

    path = Path(path)
    try:
        raw = read_regular(path, max_bytes=MAX_SIDECAR_BYTES)
    except InputFileError as exc:
        raise InboxError(f"sidecar {path.name}: {str(exc).removeprefix(f'{path}: ')}") from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InboxError(f"sidecar {path.name} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise InboxError(f"sidecar {path.name} must hold a JSON object, not {type(data).__name__}")
    unknown = sorted(set(data) - SIDECAR_KEYS)
    if unknown:
        raise InboxError(
            f"sidecar {path.name} has unknown keys {unknown}; allowed: {sorted(SIDECAR_KEYS)}"
        )
    out: dict = {}
    for key, value in data.items():
        where = f"sidecar {path.name}: {key}"
        if key == "patient_id":
            out[key] = validate_patient_id(value, where=where)
        elif key == "recorded_on":
            out[key] = parse_date(value, where=where)
        elif key == "prescribed_exercises":
            if value is not None and (not isinstance(value, list) or len(value) > MAX_PRESCRIBED
                                      or not all(isinstance(v, str) and 0 < len(v) <= _MAX_TEXT["prescribed_exercise"] for v in value)):
                raise InboxError(f"{where} must be a list of at most {MAX_PRESCRIBED} exercise names (strings of "
                                 f"1-{_MAX_TEXT['prescribed_exercise']} characters) or null")  # fmt: skip
            out[key] = list(value) if value is not None else None
        else:
            if value is not None and not isinstance(value, str):
                raise InboxError(f"{where} must be a string or null, not {type(value).__name__}")
            if value is not None and len(value) > _MAX_TEXT[key]:
                raise InboxError(f"{where} is longer than {_MAX_TEXT[key]} characters")
            out[key] = value
    return out


def _not_regular(path: Path) -> str | None:
    """What ``path`` is when it is not a regular file (a FIFO, a device ...), else None."""
    import stat

    try:
        mode = path.lstat().st_mode
    except OSError:
        return None  # gone or unreadable: reading it records why
    if stat.S_ISREG(mode):
        return None
    for test, name in ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder")):  # fmt: skip
        if test(mode):
            return name
    return "not a regular file"


def parse_inbox_path(path: str | os.PathLike[str], inbox: str | os.PathLike[str]) -> InboxFile:
    """Where ``path`` sits in ``inbox`` -> its session metadata, or the problem.

    Never raises for a bad layout: the problem is returned in :attr:`InboxFile.error`.
    """
    path, inbox = Path(path), Path(inbox)
    try:
        rel = path.relative_to(inbox)
    except ValueError:
        return InboxFile(path, error=f"{path}: not inside the inbox {inbox}")
    try:
        if path.is_symlink():
            raise InboxError("symbolic links are not accepted; copy the recording into the inbox")
        kind = _not_regular(path)
        if kind:
            raise InboxError(f"{kind}, not a regular file; only regular files are read")
        parts = rel.parts
        if len(parts) == 1:
            raise InboxError("recording at the inbox top level; put it in <inbox>/<patient_id>/")
        if len(parts) > 2:
            raise InboxError(
                f"recording nested {len(parts) - 1} folders deep; the layout is "
                "<inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh"
            )
        if (inbox / parts[0]).is_symlink():
            raise InboxError(f"patient folder {parts[0]!r} is a symbolic link")
        patient_id = validate_patient_id(parts[0], where="patient folder")
        m = _STEM.fullmatch(path.stem)
        if not m:
            raise InboxError(
                f"file name {path.name!r} does not start with a date: "
                "<YYYY-MM-DD>[_<anything>].bvh"
            )
        recorded_on = parse_date(m.group(1), where="date in file name")
        meta = {
            "patient_id": patient_id,
            "recorded_on": recorded_on,
            "prescribed_exercise": None,
            "prescribed_exercises": None,
            "notes": None,
        }
        sidecar = path.with_suffix(".json")
        if sidecar.exists() or sidecar.is_symlink():
            if sidecar.is_symlink():
                raise InboxError(f"sidecar {sidecar.name} is a symbolic link")
            meta.update(read_sidecar(sidecar))
        else:
            sidecar = None
    except InboxError as exc:
        return InboxFile(path, error=f"{path}: {exc}")
    return InboxFile(path, meta=meta, sidecar=sidecar)


def discover(inbox: str | os.PathLike[str]) -> list[InboxFile]:
    """Every ``.bvh`` file under ``inbox`` (any case, hidden entries skipped), sorted by path.

    Symbolic links to folders are not followed. A missing inbox holds nothing.
    """
    inbox = Path(inbox)
    if not inbox.is_dir():
        return []
    found: list[Path] = []
    for dirpath, dirnames, filenames in os.walk(inbox, followlinks=False):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in filenames:
            if not name.startswith(".") and name.lower().endswith(".bvh"):
                found.append(Path(dirpath) / name)
        # symlinked folders appear in dirnames but are not walked: report their files
        for d in list(dirnames):
            if (Path(dirpath) / d).is_symlink():
                dirnames.remove(d)
                found.append(Path(dirpath) / d)
    out = []
    for p in sorted(found):
        if p.is_symlink() and p.is_dir():
            out.append(InboxFile(p, error=f"{p}: folder is a symbolic link; its files are not read"))
        else:
            out.append(parse_inbox_path(p, inbox))
    return out


def file_sha256(path: str | os.PathLike[str], *, max_bytes: int | None = None) -> str:
    """Hex sha256 of a regular file's bytes (the lake's session id is its first 16 digits).

    Raises :class:`pipeline.errors.InputFileError` for a FIFO or device (never blocks) and for
    a file over ``max_bytes`` (default: :data:`pipeline.bvh.DEFAULT_MAX_BYTES`), counted while
    hashing."""
    from pipeline.bvh import DEFAULT_MAX_BYTES
    from pipeline.files import sha256_regular

    return sha256_regular(path, max_bytes=DEFAULT_MAX_BYTES if max_bytes is None else max_bytes)
