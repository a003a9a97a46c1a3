"""The DuckDB warehouse: DDL and views (``warehouse/sql/``), the loader, read-only queries.

Tables (one row per ...): ``sessions`` (recording), ``recognitions`` (session: its newest
analysis), ``recognition_scores`` (session and candidate exercise),
``frame_paths`` (session frame), ``joint_deviations`` (matched frame and joint),
``joint_deviation_summary`` (session and joint), ``range_of_motion`` (session, repetition and
key joint), ``feedback`` (message), ``ingest_errors`` (failed file), ``session_history``,
``analysis_errors``, ``current_analysis``. Views: ``patient_progress`` (session, week by week),
``range_of_motion_progress`` (session and key joint), ``analysis_backlog`` and the clinic
site's. Every table is in the DuckDB file: any client opens it read-only from anywhere. See
``docs/warehouse.md``.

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
validate_session_id(session_id) -> str
LoadResult, WarehouseError, LoadError, SchemaMismatchError, WarehouseNotFoundError,
ReadOnlyError, QueryError

One process writes (the loader, one transaction per batch); readers open the file
read-only. duckdb is imported only when a function runs.
"""

from warehouse.connection import SchemaMismatchError, WarehouseError, init_warehouse
from warehouse.loader import LoadError, LoadResult, load_batch, load_errors, validate_session_id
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
    "init_warehouse",
    "load_batch",
    "load_errors",
    "progress",
    "run_sql",
    "validate_session_id",
]
