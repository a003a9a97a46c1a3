"""Read-only access to the warehouse for therapists' SQL and the CLI.

Public API
----------
default_warehouse_path() -> Path
    ``$VTRAINER_WAREHOUSE``, else ``./data/clinic.duckdb``.
connect_readonly(path) -> duckdb.DuckDBPyConnection
    a read-only connection with file-system access switched off.
run_sql(path, sql, params=None, *, date_as_object=False) -> pandas.DataFrame
    run one query read-only.
progress(path, patient_id, *, exercise=None, date_as_object=False) -> pandas.DataFrame
    one patient's rows of ``patient_progress``, oldest first.
WarehouseNotFoundError, ReadOnlyError, QueryError
    clear errors for a missing file, an attempted change and a failing query.

Readers never change the warehouse: the connection is ``read_only=True`` and
``enable_external_access`` is off and locked, so a query can neither write the file nor
read or write any other file (``COPY ... TO``, ``ATTACH``, ``read_csv``, ``read_parquet``):
every table, per-frame ones included, is in the DuckDB file itself. :func:`run_sql` also runs
only statements that read (``SELECT``, ``EXPLAIN``, ``PRAGMA``, ``CALL``: ``DESCRIBE``,
``SHOW`` and ``SUMMARIZE`` are SELECTs). DuckDB lets one process write or several read; while
the nightly load runs, readers get a :class:`WarehouseError` saying the warehouse is busy.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from pipeline.errors import ParameterError
from warehouse.connection import WarehouseError

__all__ = [
    "DEFAULT_WAREHOUSE",
    "ENV_WAREHOUSE",
    "QueryError",
    "ReadOnlyError",
    "WarehouseNotFoundError",
    "connect_readonly",
    "default_warehouse_path",
    "progress",
    "run_sql",
]

#: environment variable naming the warehouse file
ENV_WAREHOUSE = "VTRAINER_WAREHOUSE"
#: the warehouse when ``$VTRAINER_WAREHOUSE`` is unset, relative to the working folder
DEFAULT_WAREHOUSE = Path("data") / "clinic.duckdb"


class WarehouseNotFoundError(WarehouseError, FileNotFoundError):
    """The warehouse file does not exist."""


class ReadOnlyError(WarehouseError):
    """A query tried to change the warehouse through a read-only connection."""


class QueryError(WarehouseError):
    """DuckDB rejected a query (syntax, unknown table or column, bad parameter...)."""


def default_warehouse_path() -> Path:
    """``$VTRAINER_WAREHOUSE`` when set and not empty, else ``./data/clinic.duckdb``."""
    return Path(os.environ.get(ENV_WAREHOUSE) or DEFAULT_WAREHOUSE)


def connect_readonly(path: str | os.PathLike[str]):
    """Open the warehouse read-only.

    Parameters
    ----------
    path : path-like
        the DuckDB file.

    Returns
    -------
    duckdb.DuckDBPyConnection
        read-only, external (file-system) access disabled and locked: it reads the warehouse
        file and nothing else.

    Raises
    ------
    WarehouseNotFoundError
        ``path`` does not exist.
    WarehouseError
        DuckDB cannot open it (held by the writer, not a DuckDB file).
    """
    import duckdb

    path = Path(path)
    if not path.is_file():
        raise WarehouseNotFoundError(
            f"warehouse {str(path)!r} does not exist (load the lake first, or set "
            f"--warehouse / ${ENV_WAREHOUSE})"
        )
    try:
        con = duckdb.connect(str(path), read_only=True)
    except duckdb.IOException as exc:
        text = str(exc)
        if "lock" in text.lower():
            raise WarehouseError(
                f"warehouse {str(path)!r} is busy (being loaded by another process); "
                "try again when the load has finished"
            ) from exc
        raise WarehouseError(f"cannot open warehouse {str(path)!r}: {text}") from exc
    try:
        con.execute("SET enable_external_access = false")
        con.execute("SET lock_configuration = true")
    except BaseException:
        con.close()
        raise
    return con


#: statement types :func:`run_sql` runs: they only read (DESCRIBE, SHOW, SUMMARIZE are SELECTs)
_READING = frozenset({"SELECT", "EXPLAIN", "PRAGMA", "CALL"})


def _check_reads_only(sql: str) -> None:
    """Raise :class:`ReadOnlyError` for a statement that is not a read; DuckDB's own
    read-only mode refuses changes to the file, this also refuses ``COPY ... TO``,
    ``EXPORT`` and ``ATTACH`` into the one folder the connection may read."""
    import duckdb

    try:
        statements = duckdb.extract_statements(sql)
    except duckdb.Error as exc:
        raise QueryError(_one_line(exc)) from exc
    for st in statements:
        kind = st.type.name
        if kind not in _READING:
            raise ReadOnlyError(
                f"the warehouse is read-only here; the query is a {kind} statement, "
                f"only {', '.join(sorted(_READING))} statements run"
            )


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def run_sql(
    path: str | os.PathLike[str],
    sql: str,
    params: Sequence[object] | Mapping[str, object] | None = None,
    *,
    date_as_object: bool = False,
):
    """Run one query on a read-only connection and return its result.

    Parameters
    ----------
    path : path-like
        the warehouse.
    sql : str
        the query; ``?`` or ``$name`` placeholders take ``params``.
    params : sequence or mapping, optional
        the placeholders' values. Never format values into ``sql`` yourself.
    date_as_object : bool
        return DATE columns as ``datetime.date`` objects instead of ``datetime64``.

    Returns
    -------
    pandas.DataFrame
        the result; empty (no columns) for a statement that returns nothing.

    Raises
    ------
    ReadOnlyError
        the query tries to change data or the schema.
    QueryError
        DuckDB rejects the query.
    """
    import duckdb

    _check_reads_only(sql)
    con = connect_readonly(path)
    try:
        try:
            rel = con.execute(sql, params) if params is not None else con.execute(sql)
            if rel.description is None:
                import pandas as pd

                return pd.DataFrame()
            return rel.df(date_as_object=date_as_object)
        except duckdb.Error as exc:
            text = _one_line(exc)
            if "read-only mode" in text:
                raise ReadOnlyError(
                    f"the warehouse is read-only here; the query tries to change it ({text})"
                ) from exc
            if isinstance(exc, duckdb.PermissionException):
                raise ReadOnlyError(
                    f"queries may read only the warehouse's tables ({text})"
                ) from exc
            raise QueryError(text) from exc
    finally:
        con.close()


#: one patient's sessions in patient_progress, oldest first
_PROGRESS_SQL = """
SELECT *
FROM patient_progress
WHERE patient_id = $patient_id
  AND ($exercise IS NULL OR exercise = $exercise)
ORDER BY recorded_on, exercise NULLS LAST, session_id
"""


def progress(
    path: str | os.PathLike[str],
    patient_id: str,
    *,
    exercise: str | None = None,
    date_as_object: bool = False,
):
    """One patient's sessions from ``patient_progress``, oldest first.

    Parameters
    ----------
    path : path-like
        the warehouse.
    patient_id : str
        as recorded in ``sessions.patient_id``.
    exercise : str, optional
        keep only sessions recognised as this exercise.
    date_as_object : bool
        as in :func:`run_sql`.

    Returns
    -------
    pandas.DataFrame
        the view's columns, one row per session.
    """
    if not isinstance(patient_id, str) or not patient_id:
        raise ParameterError(f"patient_id={patient_id!r}, must be a non-empty string")
    return run_sql(
        path,
        _PROGRESS_SQL,
        {"patient_id": patient_id, "exercise": exercise},
        date_as_object=date_as_object,
    )
