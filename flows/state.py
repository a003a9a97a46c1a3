"""What the lake and the warehouse already hold: the nightly flow's state queries.

Public API
----------
- :func:`known_error` : the error ``errors/`` records for one inbox file (same path, same
  bytes), or None; :class:`UnreadableFileError` when that file is corrupt.
- :func:`results_in_lake` : ``{session_id: model}`` of the complete analyses the lake holds
  for one stored library version.
- :func:`analyses_in_lake` : ``{session_id: [analysis_version, ...]}`` of every complete
  analysis the lake holds, whatever its version (from the folders' file names);
  :func:`newest_analysis` the one of several a session's warehouse row should hold.
- :func:`warehouse_state` : ``{session_id: (analysis_version, model)}`` of the warehouse, or
  None when there is no warehouse to ask; :func:`warehouse_rows` the same of an open connection.
- :func:`sessions_in_lake` : ``{session_id: {source_path, patient_id, ...}}``: where each
  lake session was last seen and its metadata (one scan of ``sessions/``).
- :func:`errors_in_lake` : every ``errors/`` row with the file that holds it.
- :func:`failures_in_lake` : ``{session_id: row}`` of the failed analyses the lake records for
  one analysis version.

Each takes the lake as a path, URL or :class:`pipeline.storage.LakeFS` and only reads. No
prefect and no dask here: the flow's planning steps get these answers as plain values.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.storage import LakeFS

__all__ = [
    "UnreadableFileError",
    "analyses_in_lake",
    "errors_in_lake",
    "failures_in_lake",
    "known_error",
    "newest_analysis",
    "results_in_lake",
    "sessions_in_lake",
    "warehouse_rows",
    "warehouse_state",
]


class UnreadableFileError(PipelineError):
    """A lake file exists but cannot be read."""


def known_error(lake, source_path: str, sha256: str | None) -> str | None:
    """The recorded error text when ``errors/`` already holds this failure (same path, same
    bytes; with ``sha256`` None, the failure recorded for the path: an unreadable file or one
    outside the inbox layout, whatever its bytes), else None. ``lake``: a path, URL or
    :class:`pipeline.storage.LakeFS`.

    Raises :class:`UnreadableFileError` when the errors file exists but cannot be read
    (truncated, not Parquet, no permission), rather than hiding it."""
    import pyarrow as pa

    from pipeline.lake import error_key

    lake = LakeFS.of(lake)
    p = lake.path("errors", f"{error_key(source_path, sha256)}.parquet")
    if not lake.is_file(p):
        return None
    try:
        rows = lake.read_table(p, columns=["source_path", "sha256", "error"]).to_pylist()
    except (pa.ArrowException, OSError) as exc:
        raise UnreadableFileError(
            f"{p}: errors file cannot be read ({type(exc).__name__}: {exc}); "
            "treated as not recorded, so the file's error is recorded again"
        ) from exc
    for r in rows:
        if r["source_path"] == source_path and (sha256 is None or r["sha256"] == sha256):
            return r["error"]
    return None


def _scan(lake: LakeFS, folder, sql: str, params: dict | None = None, files: list[str] | None = None) -> list[tuple]:
    """Rows of ``sql`` over every ``*.parquet`` of a lake folder (or the ``files`` given) as
    ``$files``, or []."""
    import duckdb

    from warehouse.lakefs import register_lake

    if files is None and lake.local:
        if not folder.is_dir() or not any(folder.glob("*.parquet")):
            return []
        files = str(folder / "*.parquet")
    elif files is None:
        files = [str(p) for p in lake.glob(folder, "*.parquet")]
    if not files:
        return []
    con = duckdb.connect()
    try:
        register_lake(con, lake)
        return con.execute(sql, {"files": files, **(params or {})}).fetchall()
    finally:
        con.close()


def sessions_in_lake(lake) -> dict[str, dict]:
    """``{session_id: {"source_path", "patient_id", "recorded_on", "prescribed_exercise",
    "notes"}}`` of every session in the lake (one scan of ``sessions/``)."""
    from pipeline.lake import META_COLUMNS

    lake = LakeFS.of(lake)
    cols = ("source_path", *META_COLUMNS)
    rows = _scan(lake, lake.path("sessions"),
                 f"SELECT session_id, {', '.join(cols)} FROM read_parquet($files, union_by_name = true)")  # fmt: skip
    return {r[0]: dict(zip(cols, r[1:], strict=True)) for r in rows}


def errors_in_lake(lake) -> list[dict]:
    """Every ``errors/`` row: ``{"file", "source_path", "sha256"}``."""
    lake = LakeFS.of(lake)
    rows = _scan(lake, lake.path("errors"),
                 "SELECT filename, source_path, sha256 FROM read_parquet($files, union_by_name = true, filename = true)")  # fmt: skip
    return [{"file": f, "source_path": p, "sha256": h} for f, p, h in rows]


def failures_in_lake(lake, analysis_version: str) -> dict[str, dict]:
    """``{session_id: {"kind", "error", "memory_budget_mb", "time_budget_s"}}`` of the failed
    analyses ``analysis_errors/`` records for ``analysis_version``."""
    lake = LakeFS.of(lake)
    rows = _scan(lake, lake.path("analysis_errors", analysis_version),
                 "SELECT session_id, kind, error, memory_budget_mb, time_budget_s "
                 "FROM read_parquet($files, union_by_name = true)")  # fmt: skip
    return {sid: {"kind": k, "error": e, "memory_budget_mb": m, "time_budget_s": t} for sid, k, e, m, t in rows}


def results_in_lake(lake, analysis_version: str) -> dict[str, str]:
    """``{session_id: model}`` of the complete analyses the lake holds for ``analysis_version``
    (the stored version: ``recognitions`` is written last, so its file marks a whole analysis).
    ``lake``: a path, URL or :class:`pipeline.storage.LakeFS`.

    The sessions come from the folder's file names and the model from one file: the version
    holds the config's digest and the config its model, so every analysis of one version has
    the same model (reading every file was a millisecond a session, every night)."""
    from pipeline.ids import is_session_id

    lake = LakeFS.of(lake)
    folder = lake.path("results", "recognitions", analysis_version)
    if not lake.is_dir(folder):
        return {}
    files = sorted(str(p) for p in lake.glob(folder, "*.parquet") if is_session_id(LakeFS.stem(p)))
    if not files:
        return {}
    rows = _scan(lake, folder, "SELECT DISTINCT model FROM read_parquet($files)", files=files[:1])
    model = rows[0][0] if rows else None
    return {LakeFS.stem(f): model for f in files}


def analyses_in_lake(lake, *, exclude: str | None = None) -> dict[str, list[str]]:
    """``{session_id: [analysis_version, ...]}`` (sorted) of the complete analyses the lake
    holds (a ``recognitions`` file marks one), every version but ``exclude``: one listing per
    version folder, no file read."""
    from pipeline.ids import is_session_id, is_version

    lake = LakeFS.of(lake)
    root = lake.path("results", "recognitions")
    if not lake.is_dir(root):
        return {}
    out: dict[str, list[str]] = {}
    for folder in sorted(lake.glob(root, "*"), key=str):
        version = str(folder).rstrip("/").rsplit("/", 1)[-1]
        if version == exclude or not is_version(version) or not lake.is_dir(folder):
            continue
        for f in lake.glob(folder, "*.parquet"):
            sid = LakeFS.stem(f)
            if is_session_id(sid):
                out.setdefault(sid, []).append(version)
    for versions in out.values():
        versions.sort()
    return out


def newest_analysis(lake, session_id: str, versions: list[str]) -> str:
    """Of several complete analyses of one session, the newest: the latest ``decided_at``, then
    the greater version (the loader's own rule). One version is returned unread."""
    if len(versions) == 1:
        return versions[0]
    lake = LakeFS.of(lake)
    files = [str(lake.path("results", "recognitions", v, f"{session_id}.parquet")) for v in versions]
    rows = _scan(lake, None, "SELECT max({'at': decided_at, 'v': analysis_version}).v FROM read_parquet($files)", files=files)
    return rows[0][0]


def warehouse_state(warehouse: Path) -> dict[str, tuple[str | None, str | None]] | None:
    """``{session_id: (analysis_version, model)}`` in the warehouse; None when it is absent."""
    if not warehouse.is_file():
        return None
    import duckdb

    from warehouse.query import connect_readonly

    try:
        con = connect_readonly(warehouse)
    except (PipelineError, OSError, duckdb.Error):
        return None  # busy or unreadable: load everything (the loader is idempotent)
    from warehouse.connection import SchemaMismatchError, check_schema

    try:
        check_schema(con)  # one made by an older release is set aside and rebuilt: load all
        return warehouse_rows(con)
    except (duckdb.Error, SchemaMismatchError):
        return None  # tables missing or older: the loader's DDL and checks decide
    finally:
        con.close()


def warehouse_rows(con) -> dict[str, tuple[str | None, str | None]]:
    """:func:`warehouse_state` asked of an open connection (the loader's own writer)."""
    rows = con.execute(
        "SELECT s.session_id, r.analysis_version, r.model "
        "FROM sessions AS s LEFT JOIN recognitions AS r USING (session_id)"
    ).fetchall()
    return {sid: (v, m) for sid, v, m in rows}
