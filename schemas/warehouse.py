"""DuckDB twin of the lake schemas: warehouse tables, their columns, types and keys.

The warehouse tables are written by hand in ``warehouse/sql/tables.sql`` so a therapist
can read them; this module derives what they must contain from :mod:`schemas.lake`, and
``warehouse.loader`` checks a warehouse against it every time it opens one for writing.

Public API
----------
TABLE_SOURCES
    warehouse table name -> the lake schema it is loaded from.
CURRENT_ANALYSIS
    the one warehouse table with no lake dataset: the analysis the last night ran (its
    version and parts), what ``analysis_backlog`` compares every session's row with.
PRIMARY_KEYS
    warehouse table name -> primary-key columns (tables without one are keyed by the loader).
SESSION_TABLES
    the analysis-result tables, replaced per session by the loader.
Column
    one expected column: ``name``, ``type`` (DuckDB type as ``DESCRIBE`` spells it) and
    ``nullable``.
duckdb_type(data_type)
    the DuckDB type for a pyarrow type.
table_columns(table)
    the expected columns of one warehouse table, in lake order.
WAREHOUSE_TABLES
    table name -> ``table_columns(table)`` for every table.
"""

from __future__ import annotations

from typing import NamedTuple

import pyarrow as pa

from schemas import lake

__all__ = [
    "CURRENT_ANALYSIS",
    "Column",
    "TABLE_SOURCES",
    "PRIMARY_KEYS",
    "SESSION_TABLES",
    "WAREHOUSE_TABLES",
    "duckdb_type",
    "table_columns",
]

#: the analysis the last night ran: written by the loader from the night's own version, not
#: from the lake (a warehouse rebuilt from the lake gets it from its first night)
CURRENT_ANALYSIS = pa.schema([
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("library_version", pa.string(), nullable=False),
    pa.field("config_digest", pa.string(), nullable=False),
    pa.field("code_version", pa.string(), nullable=False),
    pa.field("model", pa.string(), nullable=False),
], metadata={"doc": "one row: the analysis the last night ran"})  # fmt: skip

#: warehouse table -> the schema of its rows: the lake dataset it is loaded from (column for
#: column), or its own for :data:`CURRENT_ANALYSIS`
TABLE_SOURCES: dict[str, pa.Schema] = {
    "sessions": lake.SESSIONS,
    "recognitions": lake.RECOGNITIONS,
    "recognition_scores": lake.RECOGNITION_SCORES,
    "frame_paths": lake.FRAME_PATHS,
    "joint_deviations": lake.JOINT_DEVIATIONS,
    "joint_deviation_summary": lake.JOINT_DEVIATION_SUMMARY,
    "range_of_motion": lake.RANGE_OF_MOTION,
    "feedback": lake.FEEDBACK,
    "ingest_errors": lake.ERRORS,
    "session_history": lake.HISTORY,
    "analysis_errors": lake.ANALYSIS_ERRORS,
    "session_segments": lake.SESSION_SEGMENTS,
    "current_analysis": CURRENT_ANALYSIS,
}

#: primary keys declared in the DDL. ``ingest_errors`` is keyed by (source_path, sha256)
#: in the loader instead, because ``sha256`` is NULL for unreadable files.
PRIMARY_KEYS: dict[str, tuple[str, ...]] = {
    "sessions": ("session_id",),
    "recognitions": ("session_id",),  # one row per session: the newest analysis
}

#: analysis-result tables: the loader replaces all rows of a session in each of them
SESSION_TABLES: tuple[str, ...] = (
    "recognitions",
    "session_segments",
    "recognition_scores",
    "frame_paths",
    "joint_deviations",
    "joint_deviation_summary",
    "range_of_motion",
    "feedback",
)

# pyarrow type id -> DuckDB type as DESCRIBE prints it
_SIMPLE_TYPES: dict[pa.DataType, str] = {
    pa.string(): "VARCHAR",
    pa.large_string(): "VARCHAR",
    pa.bool_(): "BOOLEAN",
    pa.int8(): "TINYINT",
    pa.int16(): "SMALLINT",
    pa.int32(): "INTEGER",
    pa.int64(): "BIGINT",
    pa.float32(): "FLOAT",
    pa.float64(): "DOUBLE",
    pa.date32(): "DATE",
}


class Column(NamedTuple):
    """One warehouse column: name, DuckDB type (as ``DESCRIBE`` spells it), nullability."""

    name: str
    type: str
    nullable: bool


def duckdb_type(data_type: pa.DataType) -> str:
    """DuckDB type for a pyarrow type.

    Parameters
    ----------
    data_type : pyarrow.DataType
        a type used in :mod:`schemas.lake`.

    Returns
    -------
    str
        the type as DuckDB's ``DESCRIBE`` prints it, e.g. ``"INTEGER"``,
        ``"TIMESTAMP WITH TIME ZONE"``.
    """
    if data_type in _SIMPLE_TYPES:
        return _SIMPLE_TYPES[data_type]
    if pa.types.is_timestamp(data_type):
        return "TIMESTAMP WITH TIME ZONE" if data_type.tz else "TIMESTAMP"
    if pa.types.is_list(data_type) and data_type.value_type in _SIMPLE_TYPES:
        return _SIMPLE_TYPES[data_type.value_type] + "[]"
    raise TypeError(f"data_type={data_type!r} has no DuckDB twin in schemas.warehouse")


def table_columns(table: str) -> tuple[Column, ...]:
    """Expected columns of one warehouse table, in lake order.

    Parameters
    ----------
    table : str
        one of :data:`TABLE_SOURCES`.
    """
    try:
        schema = TABLE_SOURCES[table]
    except KeyError:
        raise KeyError(f"table={table!r}, must be one of {sorted(TABLE_SOURCES)}") from None
    keys = PRIMARY_KEYS.get(table, ())
    return tuple(
        Column(f.name, duckdb_type(f.type), f.nullable and f.name not in keys) for f in schema
    )


#: table -> expected columns, for every warehouse table
WAREHOUSE_TABLES: dict[str, tuple[Column, ...]] = {t: table_columns(t) for t in TABLE_SOURCES}
