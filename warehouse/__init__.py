"""The DuckDB warehouse: DDL and views (``warehouse/sql/``), the loader, read-only queries.

Tables (one row per ...): ``sessions`` (recording), ``recognitions`` (session: its newest
analysis), ``recognition_scores`` (session and candidate exercise),
``joint_deviation_summary`` (session and joint), ``range_of_motion`` (session, repetition and
key joint), ``feedback`` (message), ``ingest_errors`` (failed file). Views: ``frame_paths``
(session frame) and ``joint_deviations`` (matched frame and joint): the lake's files, read in
place from the warehouse's ``files_folder``; ``patient_progress`` (session, week by week) and
``range_of_motion_progress`` (session and key joint). See ``docs/warehouse.md``.

Public API
----------
init_warehouse(path, *, mode=0o660, dir_mode=0o770) -> Path
load_batch(path, lake_root, session_ids, *, analysis_version, mode=0o660, dir_mode=0o770)
    -> LoadResult
load_errors(path, lake_root, *, mode=0o660, dir_mode=0o770) -> int
connect_readonly(path) -> duckdb.DuckDBPyConnection
run_sql(path, sql, params=None) -> pandas.DataFrame
progress(path, patient_id, *, exercise=None) -> pandas.DataFrame
default_warehouse_path() -> Path
files_folder(path) -> Path
validate_session_id(session_id) -> str
LoadResult, WarehouseError, LoadError, SchemaMismatchError, WarehouseNotFoundError,
ReadOnlyError, QueryError

One process writes (the loader, one transaction per batch); readers open the file
read-only. duckdb is imported only when a function runs.
"""

from warehouse.loader import (
    LoadError,
    LoadResult,
    SchemaMismatchError,
    WarehouseError,
    files_folder,
    init_warehouse,
    load_batch,
    load_errors,
    validate_session_id,
)
from warehouse.query import (
    QueryError,
    ReadOnlyError,
    WarehouseNotFoundError,
    connect_readonly,
    default_warehouse_path,
    progress,
    run_sql,
)

__all__ = [
    "LoadError",
    "LoadResult",
    "QueryError",
    "ReadOnlyError",
    "SchemaMismatchError",
    "WarehouseError",
    "WarehouseNotFoundError",
    "connect_readonly",
    "default_warehouse_path",
    "files_folder",
    "init_warehouse",
    "load_batch",
    "load_errors",
    "progress",
    "run_sql",
    "validate_session_id",
]
