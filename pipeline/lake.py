"""The Parquet lake: write ingested recordings and analysis results, read them back.

Public API
----------
- :func:`ingest_file` : parse one BVH file and store it (sessions, skeletons, frames) or its error.
- :func:`write_error`, :func:`remove_files` : record one failed input; drop stale records.
- :func:`update_session` : move a session's metadata to the file's current place and sidecar,
  keeping the earlier ones in ``history/``.
- :func:`write_analysis_error`, :func:`analysis_error_path` : record a session whose analysis
  failed at one analysis version.
- :func:`read_motion` : rebuild a :class:`~pipeline.motion.Motion` from the lake.
- :func:`session_exists`, :func:`list_sessions` : what the lake holds.
- :func:`write_table_atomic` : the one writer every dataset goes through.
- :func:`result_path` : where an analysis result of a session lives.
- :func:`write_results` : store a session's analysis (its result tables), one atomic file per
  dataset, ``recognitions`` last.
- :func:`results_complete` : whether the lake already holds a session's results for a version.
- :func:`read_result` : one session's result dataset for a version (None when absent).
- :func:`write_page`, :func:`read_page` : a session's pre-drawn report page beside its results
  (``PAGE_DATASETS``: the site's to copy, not warehouse rows).
- :func:`superseded_files` : a session's files at older analysis versions (removed once the
  warehouse holds a newer one).
- :class:`IngestResult` : the outcome of one ingest, as ``vtrainer ingest --json`` prints it.

The lake root ``lake`` of every function is a local path or an fsspec URL
(``file:///srv/lake``, ``s3://bucket/lake``, ``memory://lake``; see :mod:`pipeline.storage`).
On a local root every file is written to a temporary name in its final folder and renamed
into place (``os.replace`` is atomic on POSIX), so a killed run never leaves a partial file;
on object storage each file is one ``fs.open(path, "wb")`` (a single PUT: whole or absent).
Functions that return a path return a :class:`~pathlib.Path` on a local root and a
protocol-prefixed URL string otherwise. A session
is committed when its ``sessions/<session_id>.parquet`` row exists: frames and skeleton are
written first, the sessions row last, so a rerun after a crash redoes exactly the sessions
that did not finish. Re-ingesting identical bytes is a no-op (the session id is their hash).
Local files are created with mode ``file_mode`` (default 0o660) and folders with ``dir_mode``
(default 0o770): patient data is readable by owner and group only (object stores: the
bucket's access policy instead).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from pipeline.bvh import DEFAULT_MAX_BYTES, read_bvh
from pipeline.errors import BvhError, InputFileError, ParameterError
from pipeline.files import DIR_MODE, FILE_MODE, read_regular
from pipeline.ids import is_session_id, validate_session_id, validate_version
from pipeline.motion import Joint, Motion, Skeleton, check_frame_rate
from pipeline.storage import LakeFS, is_url, write_local_atomic
from schemas import lake as schema
from schemas.pages import PAGE_DATASETS

if TYPE_CHECKING:  # annotations only: the lake never imports the analysis
    from pipeline.analysis import SessionAnalysis

__all__ = [
    "IngestResult",
    "FILE_MODE",
    "DIR_MODE",
    "ingest_file",
    "write_error",
    "remove_files",
    "read_result",
    "update_session",
    "write_analysis_error",
    "analysis_error_path",
    "read_motion",
    "read_session",
    "session_exists",
    "list_sessions",
    "write_table_atomic",
    "write_page",
    "read_page",
    "result_path",
    "write_results",
    "results_complete",
    "superseded_files",
    "validate_session_id",
]

#: session columns that come from the file's place in the inbox and its sidecar
META_COLUMNS = ("patient_id", "recorded_on", "prescribed_exercise", "prescribed_exercises", "notes")

@dataclass(frozen=True)
class IngestResult:
    """Outcome of ingesting one file (the JSON line ``vtrainer ingest --json`` prints)."""

    path: str
    status: str  # "ok" or "failed"
    session_id: str | None = None
    n_frames: int | None = None
    n_joints: int | None = None
    error: str | None = None
    new: bool = False  # False when the session was already in the lake

    def to_json(self) -> dict:
        d = asdict(self)
        return d


def write_table_atomic(
    table: pa.Table,
    path: str | os.PathLike,
    *,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> Path | str:
    """Write ``table`` to ``path`` as Parquet, whole or not at all.

    A local path (or ``file://`` URL) is written via a temporary file, chmod-ed to
    ``file_mode`` and renamed into place; any other fsspec URL with one ``fs.open(path, "wb")``
    (a single PUT on object stores; the modes do not apply). Returns a Path for a local
    file, the URL otherwise.
    """
    if is_url(path):
        lfs = LakeFS(path)
        if not lfs.local:
            return lfs.write_table(table, lfs.root, file_mode=file_mode, dir_mode=dir_mode)
        path = lfs.root
    return write_local_atomic(table, Path(path), file_mode=file_mode, dir_mode=dir_mode)


def result_path(lake: str | os.PathLike, dataset: str, analysis_version: str, session_id: str) -> Path | str:
    """Path of one session's analysis result ``dataset`` for ``analysis_version`` (a URL string
    when ``lake`` is a non-local fsspec URL)."""
    if dataset not in schema.RESULT_DATASETS and dataset not in PAGE_DATASETS:
        raise ParameterError(f"dataset={dataset!r}, must be one of {sorted({**schema.RESULT_DATASETS, **PAGE_DATASETS})}")
    validate_version(analysis_version)
    return LakeFS.of(lake).path("results", dataset, analysis_version, f"{validate_session_id(session_id)}.parquet")


def write_results(
    analysis: SessionAnalysis,
    lake: str | os.PathLike,
    *,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> list[Path | str]:
    """Write every result table of ``analysis`` atomically; ``recognitions`` last, so its file
    marks a complete analysis (see :func:`results_complete`).

    ``analysis`` is a :class:`pipeline.analysis.SessionAnalysis` (its ``session_id``,
    ``analysis_version`` and ``tables`` are used). ``lake`` is a local path or an fsspec URL;
    the paths returned are Paths on a local lake, URL strings otherwise."""
    lake = LakeFS.of(lake)
    out = []
    order = [n for n in schema.RESULT_DATASETS if n != "recognitions"] + ["recognitions"]
    for name in order:
        p = result_path(lake, name, analysis.analysis_version, analysis.session_id)
        out.append(write_table_atomic(analysis.tables[name], p, file_mode=file_mode, dir_mode=dir_mode))
    return out


def read_result(lake: str | os.PathLike, dataset: str, analysis_version: str, session_id: str) -> pa.Table | None:
    """One session's result ``dataset`` for ``analysis_version``, or None when the lake has none."""
    lfs = LakeFS.of(lake)
    p = result_path(lfs, dataset, analysis_version, session_id)
    return lfs.read_table(p) if lfs.is_file(p) else None


def write_page(lake: str | os.PathLike, dataset: str, row: dict, *, file_mode: int = FILE_MODE,
               dir_mode: int = DIR_MODE) -> Path | str:  # fmt: skip
    """Write one row of a :data:`schemas.lake.PAGE_DATASETS` dataset (e.g. a session's
    pre-drawn report page) beside its analysis's results; returns the path."""
    sch = PAGE_DATASETS[dataset]
    table = pa.Table.from_pylist([row], schema=sch)
    p = result_path(lake, dataset, row["analysis_version"], row["session_id"])
    return write_table_atomic(table, p, file_mode=file_mode, dir_mode=dir_mode)


def read_page(lake: str | os.PathLike, dataset: str, analysis_version: str, session_id: str) -> dict | None:
    """The row :func:`write_page` wrote, or None when the lake has none."""
    t = read_result(lake, dataset, analysis_version, session_id)
    return t.to_pylist()[0] if t is not None and t.num_rows else None


def results_complete(lake: str | os.PathLike, analysis_version: str, session_id: str) -> bool:
    """True when the lake holds a complete analysis of ``session_id`` for ``analysis_version``."""
    lake = LakeFS.of(lake)
    return lake.is_file(result_path(lake, "recognitions", analysis_version, session_id))


def superseded_files(lake: str | os.PathLike, session_id: str, versions) -> list[Path | str]:
    """The lake files of ``session_id`` at each of ``versions``: every result dataset and the
    recorded failure. Once the warehouse holds a newer analysis of the session, these are what
    :func:`remove_files` takes away (the lake keeps one analysis a session: the warehouse's)."""
    lfs = LakeFS.of(lake)
    out = []
    for v in versions:
        out.extend(result_path(lfs, name, v, session_id) for name in (*schema.RESULT_DATASETS, *PAGE_DATASETS))
        out.append(analysis_error_path(lfs, v, session_id))
    return [p for p in out if lfs.is_file(p)]


def session_exists(lake: str | os.PathLike, session_id: str) -> bool:
    lfs = LakeFS.of(lake)
    return lfs.is_file(lfs.path("sessions", f"{validate_session_id(session_id)}.parquet"))


def list_sessions(lake: str | os.PathLike) -> list[str]:
    """Session ids committed to the lake, sorted."""
    lfs = LakeFS.of(lake)
    d = lfs.path("sessions")
    if not lfs.is_dir(d):
        return []
    return sorted(stem for stem in (lfs.stem(p) for p in lfs.glob(d, "*.parquet")) if is_session_id(stem))


# ------------------------------------------------------------------------- tables


def _skeleton_table(skeleton: Skeleton) -> pa.Table:
    js = skeleton.joints
    end = [j.end_sites[0] if j.end_sites else (None, None, None) for j in js]
    cols = {
        "skeleton_id": [skeleton.skeleton_id] * len(js),
        "joint_index": list(range(len(js))),
        "joint": [j.name for j in js],
        "parent_index": [j.parent for j in js],
        "offset_x": [j.offset[0] for j in js],
        "offset_y": [j.offset[1] for j in js],
        "offset_z": [j.offset[2] for j in js],
        "channels": [" ".join(j.channels) for j in js],
        "channel_start": [j.channel_start for j in js],
        "rotation_order": [j.rotation_order for j in js],
        "end_site_x": [e[0] for e in end],
        "end_site_y": [e[1] for e in end],
        "end_site_z": [e[2] for e in end],
    }
    return pa.table(cols, schema=schema.SKELETONS)


def _frames_table(motion: Motion) -> pa.Table:
    n_f, n_j = motion.n_frames, motion.n_joints
    euler = motion.euler_xyz().reshape(n_f * n_j, 3)
    pos = np.stack([motion.positions(j) for j in range(n_j)], axis=1).reshape(n_f * n_j, 3)
    names = np.array(motion.skeleton.names, dtype=object)

    def col(a: np.ndarray) -> pa.Array:
        return pa.array(a, mask=np.isnan(a), type=pa.float64())

    cols = {
        "session_id": pa.array(np.full(n_f * n_j, motion.session_id, dtype=object), pa.string()),
        "frame": pa.array(np.repeat(np.arange(n_f, dtype=np.int32), n_j)),
        "joint_index": pa.array(np.tile(np.arange(n_j, dtype=np.int32), n_f)),
        "joint": pa.array(np.tile(names, n_f), pa.string()),
        "rot_x": col(euler[:, 0]),
        "rot_y": col(euler[:, 1]),
        "rot_z": col(euler[:, 2]),
        "pos_x": col(pos[:, 0]),
        "pos_y": col(pos[:, 1]),
        "pos_z": col(pos[:, 2]),
    }
    return pa.table(cols, schema=schema.FRAMES)


def _session_table(motion: Motion, n_bytes: int, meta: dict) -> pa.Table:
    row = {
        "session_id": motion.session_id,
        "source_path": motion.source,
        "sha256": motion.sha256,
        "n_frames": motion.n_frames,
        "frame_time": motion.frame_time,
        "fps": motion.fps,
        "duration_s": motion.n_frames * motion.frame_time,
        "n_joints": motion.n_joints,
        "n_channels": motion.skeleton.n_channels,
        "skeleton_id": motion.skeleton.skeleton_id,
        "n_bytes": n_bytes,
        "patient_id": meta.get("patient_id"),
        "recorded_on": meta.get("recorded_on"),
        "prescribed_exercise": meta.get("prescribed_exercise"),
        "prescribed_exercises": meta.get("prescribed_exercises"),
        "notes": meta.get("notes"),
        "ingested_at": dt.datetime.now(dt.UTC),
    }
    return pa.Table.from_pylist([row], schema=schema.SESSIONS)


def error_key(source_path: str, sha256: str | None, *, by_path: bool = False) -> str:
    """The ``errors/<key>.parquet`` name of a failure: the content hash's first 16 digits, or
    the path's when the file could not be read (``sha256`` None) or the failure is about the
    path, not the bytes (``by_path``: a file outside the inbox layout)."""
    return (hashlib.sha256(source_path.encode()).hexdigest() if by_path or not sha256 else sha256)[:16]


def write_error(
    lake: str | os.PathLike,
    source_path: str,
    error: str,
    *,
    sha256: str | None = None,
    by_path: bool = False,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> Path | str:
    """Record one failed input in ``errors/`` (keyed by :func:`error_key`)."""
    key = error_key(source_path, sha256, by_path=by_path)
    row = {"source_path": source_path, "sha256": sha256, "error": error, "seen_at": dt.datetime.now(dt.UTC)}
    table = pa.Table.from_pylist([row], schema=schema.ERRORS)
    return write_table_atomic(table, LakeFS.of(lake).path("errors", f"{key}.parquet"), file_mode=file_mode, dir_mode=dir_mode)


def remove_files(lake: str | os.PathLike, paths) -> int:
    """Delete lake files (stale ``errors/`` records); a file already gone is fine. Returns how
    many were removed."""
    lfs = LakeFS.of(lake)
    n = 0
    for p in paths:
        try:
            if lfs.local:
                os.remove(p)
            else:
                lfs.fs.rm(os.fspath(p))
            n += 1
        except FileNotFoundError:
            pass
    return n


def ingest_file(
    path: str | os.PathLike,
    lake: str | os.PathLike,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
    meta: dict | None = None,
    fps_range: tuple[float, float] | None = None,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> IngestResult:
    """Parse ``path`` and store it in ``lake``; never raises for a bad file.

    Parameters
    ----------
    path : path
        A BVH file.
    lake : path or URL
        Lake root folder (created if absent): a local path or an fsspec URL.
    max_bytes : int
        Larger files are refused, counted while reading (only regular files are read: a FIFO
        or a device is an error, never a hang).
    meta : dict, optional
        Extra session columns: ``patient_id``, ``recorded_on`` (date), ``prescribed_exercise``,
        ``prescribed_exercises`` (a list),
        ``notes``.
    fps_range : (float, float), optional
        Frame rates accepted, frames per second (default :data:`pipeline.config.FPS_RANGE`):
        a ``Frame Time`` outside is an error (:func:`pipeline.motion.check_frame_rate`).

    Returns
    -------
    IngestResult
        ``status="failed"`` with the error text (also written to ``errors/``) for a bad file.
    """
    path = str(path)
    lake = LakeFS.of(lake)
    kw = dict(file_mode=file_mode, dir_mode=dir_mode)
    try:
        data = read_regular(path, max_bytes=max_bytes)
    except InputFileError as exc:
        msg = str(BvhError(path, None, str(exc).removeprefix(f"{path}: ")))
        write_error(lake, path, msg, **kw)
        return IngestResult(path=path, status="failed", error=msg)
    sha = hashlib.sha256(data).hexdigest()
    try:
        motion = check_frame_rate(read_bvh(data, label=path, max_bytes=max_bytes), fps_range=fps_range)
    except BvhError as exc:
        write_error(lake, path, str(exc), sha256=sha, **kw)
        return IngestResult(path=path, status="failed", error=str(exc))
    sid = motion.session_id
    result = IngestResult(path=path, status="ok", session_id=sid, n_frames=motion.n_frames, n_joints=motion.n_joints)
    if session_exists(lake, sid):
        return result
    skel_path = lake.path("skeletons", f"{motion.skeleton.skeleton_id}.parquet")
    if not lake.is_file(skel_path):
        write_table_atomic(_skeleton_table(motion.skeleton), skel_path, **kw)
    write_table_atomic(_frames_table(motion), lake.path("frames", f"{sid}.parquet"), **kw)
    session = _session_table(motion, len(data), meta or {})
    _write_history(lake, sid, [_history_row(session.to_pylist()[0], "ingested")], **kw)
    write_table_atomic(session, lake.path("sessions", f"{sid}.parquet"), **kw)
    return IngestResult(**{**asdict(result), "new": True})


# -------------------------------------------------------------- history of a session


def _history_row(session: dict, change: str, seen_at: dt.datetime | None = None) -> dict:
    row = {k: session.get(k) for k in ("session_id", "source_path", *META_COLUMNS)}
    row["change"] = change
    row["seen_at"] = seen_at or session.get("ingested_at") or dt.datetime.now(dt.UTC)
    return row


def _write_history(lake: LakeFS, session_id: str, rows: list[dict], **kw) -> None:
    write_table_atomic(pa.Table.from_pylist(rows, schema=schema.HISTORY), lake.path("history", f"{session_id}.parquet"), **kw)


def read_history(lake: str | os.PathLike, session_id: str) -> list[dict]:
    """The ``history/`` rows of a session, oldest first (empty for a lake made before it)."""
    lfs = LakeFS.of(lake)
    p = lfs.path("history", f"{validate_session_id(session_id)}.parquet")
    return lfs.read_table(p).to_pylist() if lfs.is_file(p) else []


def update_session(
    lake: str | os.PathLike,
    session_id: str,
    *,
    source_path: str,
    meta: dict,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> str | None:
    """Give a lake session the place and metadata its file has now; returns the change.

    A recording is keyed by its bytes, so moving the file to another patient folder, renaming
    it to another date or adding its sidecar later finds the same session: its ``sessions`` row
    is rewritten (atomically) with ``source_path`` and the ``meta`` columns, and one row is
    appended to ``history/<session_id>.parquet`` (``"moved"`` when the path changed, else
    ``"metadata"``; a session ingested before the history existed first gets its original
    place as an ``"ingested"`` row). Returns None, writing nothing, when nothing changed.
    """
    lfs = LakeFS.of(lake)
    kw = dict(file_mode=file_mode, dir_mode=dir_mode)
    row = read_session(lfs, session_id)
    new = {"source_path": str(source_path), **{k: meta.get(k) for k in META_COLUMNS}}
    if all(row.get(k) == v for k, v in new.items()):
        return None
    change = "moved" if row["source_path"] != new["source_path"] else "metadata"
    history = read_history(lfs, session_id) or [_history_row(row, "ingested")]
    row.update(new)
    history.append(_history_row(row, change, dt.datetime.now(dt.UTC)))
    _write_history(lfs, session_id, history, **kw)
    write_table_atomic(pa.Table.from_pylist([row], schema=schema.SESSIONS), lfs.path("sessions", f"{session_id}.parquet"), **kw)
    return change


# ------------------------------------------------------------------ failed analyses


def analysis_error_path(lake: str | os.PathLike, analysis_version: str, session_id: str) -> Path | str:
    """Where the failed analysis of ``session_id`` at ``analysis_version`` is recorded."""
    validate_version(analysis_version)
    return LakeFS.of(lake).path("analysis_errors", analysis_version, f"{validate_session_id(session_id)}.parquet")


def write_analysis_error(
    lake: str | os.PathLike,
    *,
    session_id: str,
    analysis_version: str,
    model: str,
    kind: str,
    error: str,
    memory_budget_mb: int | None = None,
    time_budget_s: float | None = None,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> Path | str:
    """Record that the analysis of ``session_id`` at ``analysis_version`` failed (one row of
    ``analysis_errors/<analysis_version>/<session_id>.parquet``): ``kind`` is one of
    :data:`schemas.lake.ANALYSIS_ERROR_KINDS`, ``error`` one line. The version's three parts
    (library, config, code) are stored apart, as in ``recognitions``; a new version of any of
    them tries the session again."""
    if kind not in schema.ANALYSIS_ERROR_KINDS:
        raise ParameterError(f"kind={kind!r}, must be one of {sorted(schema.ANALYSIS_ERROR_KINDS)}")
    library_version, _, rest = validate_version(analysis_version).partition("-")
    config_digest, _, code = rest.partition("-")
    row = {
        "session_id": validate_session_id(session_id),
        "analysis_version": analysis_version,
        "library_version": library_version,
        "config_digest": config_digest,
        "code_version": code,
        "model": model,
        "kind": kind,
        "error": " ".join(str(error).split())[:2000],
        "memory_budget_mb": memory_budget_mb,
        "time_budget_s": time_budget_s,
        "failed_at": dt.datetime.now(dt.UTC),
    }
    table = pa.Table.from_pylist([row], schema=schema.ANALYSIS_ERRORS)
    return write_table_atomic(table, analysis_error_path(lake, analysis_version, session_id), file_mode=file_mode, dir_mode=dir_mode)


# -------------------------------------------------------------------------- reading


def read_session(lake: str | os.PathLike, session_id: str) -> dict:
    """The sessions row of ``session_id`` as a dict."""
    lfs = LakeFS.of(lake)
    p = lfs.path("sessions", f"{validate_session_id(session_id)}.parquet")
    if not lfs.is_file(p):
        raise ParameterError(f"session_id={session_id!r} is not in the lake at {lake}")
    return lfs.read_table(p).to_pylist()[0]


def read_motion(lake: str | os.PathLike, session_id: str) -> Motion:
    """Rebuild the :class:`Motion` of ``session_id`` from ``sessions``, ``skeletons`` and ``frames``.

    The values equal the file's exactly (they are stored as parsed, float64).
    """
    lake = LakeFS.of(lake)
    sess = read_session(lake, session_id)
    sk = lake.read_table(lake.path("skeletons", f"{sess['skeleton_id']}.parquet")).to_pylist()
    sk.sort(key=lambda r: r["joint_index"])
    joints = []
    for r in sk:
        end = () if r["end_site_x"] is None else ((r["end_site_x"], r["end_site_y"], r["end_site_z"]),)
        joints.append(
            Joint(
                name=r["joint"],
                parent=r["parent_index"],
                offset=(r["offset_x"], r["offset_y"], r["offset_z"]),
                channels=tuple(r["channels"].split()),
                channel_start=r["channel_start"],
                end_sites=end,
            )
        )
    skeleton = Skeleton(tuple(joints))
    frames = lake.read_table(lake.path("frames", f"{session_id}.parquet")).sort_by([("frame", "ascending"), ("joint_index", "ascending")])
    n_f, n_j = sess["n_frames"], len(joints)
    cols = {c: frames.column(c).to_numpy(zero_copy_only=False).astype(np.float64).reshape(n_f, n_j) for c in ("rot_x", "rot_y", "rot_z", "pos_x", "pos_y", "pos_z")}
    values = np.empty((n_f, skeleton.n_channels))
    for j, joint in enumerate(joints):
        for k, ch in enumerate(joint.channels):
            kind = "rot" if ch.endswith("rotation") else "pos"
            values[:, joint.channel_start + k] = cols[f"{kind}_{ch[0].lower()}"][:, j]
    values.setflags(write=False)
    motion = Motion(skeleton=skeleton, frame_time=sess["frame_time"], values=values, source=sess["source_path"], sha256=sess["sha256"])
    return motion
