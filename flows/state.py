"""What the lake and the warehouse already hold: the nightly flow's state queries.

Public API
----------
- :func:`known_error` : the error ``errors/`` records for one inbox file (same path, same
  bytes), or None; :class:`UnreadableFileError` when that file is corrupt.
- :func:`results_in_lake` : ``{session_id: model}`` of the complete analyses the lake holds
  for one stored library version.
- :func:`warehouse_state` : ``{session_id: (analysis_version, model)}`` of the warehouse, or
  None when there is no warehouse to ask.

Each takes the lake as a path, URL or :class:`pipeline.storage.LakeFS` and only reads. No
prefect and no dask here: the flow's planning steps get these answers as plain values.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.storage import LakeFS

__all__ = ["UnreadableFileError", "known_error", "results_in_lake", "warehouse_state"]


class UnreadableFileError(PipelineError):
    """A lake file exists but cannot be read."""


def known_error(lake, source_path: str, sha256: str | None) -> str | None:
    """The recorded error text when ``errors/`` already holds this failure (same path, same
    bytes), else None. ``lake``: a path, URL or :class:`pipeline.storage.LakeFS`.

    Raises :class:`UnreadableFileError` when the errors file exists but cannot be read
    (truncated, not Parquet, no permission), rather than hiding it."""
    import pyarrow as pa

    lake = LakeFS.of(lake)
    key = (sha256 or hashlib.sha256(source_path.encode()).hexdigest())[:16]
    p = lake.path("errors", f"{key}.parquet")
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
        if r["source_path"] == source_path and r["sha256"] == sha256:
            return r["error"]
    return None


def results_in_lake(lake, analysis_version: str) -> dict[str, str]:
    """``{session_id: model}`` of the complete analyses the lake holds for ``analysis_version``
    (the stored version: ``recognitions`` is written last, so its file marks a whole analysis).
    ``lake``: a path, URL or :class:`pipeline.storage.LakeFS`."""
    import duckdb

    from warehouse.lakefs import register_lake

    lake = LakeFS.of(lake)
    folder = lake.path("results", "recognitions", analysis_version)
    if lake.local:
        if not folder.is_dir() or not any(folder.glob("*.parquet")):
            return {}
        files: object = str(folder / "*.parquet")
    else:
        files = [str(p) for p in lake.glob(folder, "*.parquet")]
        if not files:
            return {}
    con = duckdb.connect()
    try:
        register_lake(con, lake)
        rows = con.execute(
            "SELECT session_id, model FROM read_parquet($glob, union_by_name = true)",
            {"glob": files},
        ).fetchall()
    finally:
        con.close()
    return {sid: model for sid, model in rows}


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
    try:
        rows = con.execute(
            "SELECT s.session_id, r.analysis_version, r.model "
            "FROM sessions AS s LEFT JOIN recognitions AS r USING (session_id)"
        ).fetchall()
    except duckdb.Error:
        return None  # tables missing or older: the loader's DDL and checks decide
    finally:
        con.close()
    return {sid: (v, m) for sid, v, m in rows}
