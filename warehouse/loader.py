"""Load the Parquet lake into the DuckDB warehouse: the single writer.

Public API
----------
load_batch(path, lake_root, session_ids, *, analysis_version, mode=0o660, dir_mode=0o770, con=None)
    -> LoadResult
    load a batch of sessions and their analysis in one transaction; idempotent.
load_errors(path, lake_root, *, mode=0o660, dir_mode=0o770, con=None) -> int
    make ``ingest_errors`` the lake's ingest errors, keyed by (source_path, sha256).
load_analysis_errors(path, lake_root, *, analysis_version, ..., con=None) -> int
    make ``analysis_errors`` the lake's failed analyses at one analysis version.
set_current_analysis(con, analysis_version, *, model)
    make ``current_analysis`` the night's analysis (what ``analysis_backlog`` compares with).
validate_session_id(session_id) -> str
validate_analysis_version(analysis_version) -> str
    the rules of :mod:`pipeline.ids` (one validator per identifier for lake and warehouse).
LoadResult
    what one batch did.
LoadError
    the lake holds something the warehouse cannot load (under
    :class:`warehouse.connection.WarehouseError`; :class:`~pipeline.errors.ParameterError`,
    also a ``ValueError``, for bad ids).

Each function opens the single writer (:func:`warehouse.connection.writer`) unless given one as
``con=`` (the night's load step opens one for all of them).

Batches
-------
One connection, one transaction. For each session of the batch the loader replaces its
``sessions`` row, then, when ``results/recognitions/<analysis_version>/<id>.parquet``
exists and that analysis is at least as new as the one in the warehouse ("newer" =
later ``decided_at``, then the greater ``analysis_version``; reloading the warehouse's own
version always replaces it), deletes the session's rows from every result table and
inserts them again from exactly that session's files. A session whose warehouse analysis
is newer keeps it. A process killed
mid-batch leaves the warehouse as it was before the batch (DuckDB rolls the open
transaction back), so a rerun ends equal to a clean run.

Every table is a DuckDB table, per-frame ones included (``frame_paths``, ``joint_deviations``:
3,000 and about 90,000 rows a session, bulk-inserted from the lake's Parquet, stored with
DuckDB's own compression), so the file alone answers every query of any DuckDB client, from any
folder, also after it is copied or moved. Every file is checked as it is loaded: a row of
another session than the file's name gives, or of another analysis version, raises
:class:`LoadError` and rolls the batch back.

The lake
--------
``lake_root`` is a local path or an fsspec URL (:mod:`pipeline.storage`). A local lake is
read with plain paths; for any other filesystem the loader registers it on the DuckDB
connection (:func:`warehouse.lakefs.register_lake`) and hands ``read_parquet``
protocol-prefixed paths, so DuckDB reads the lake through the same filesystem (and
credentials) as the writers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass

from pipeline.errors import ParameterError
from pipeline.ids import validate_session_id, validate_version
from pipeline.storage import LakeFS
from schemas.warehouse import SESSION_TABLES, WAREHOUSE_TABLES
from warehouse.connection import WarehouseError, transaction, writer
from warehouse.lakefs import register_lake

__all__ = [
    "LoadError",
    "LoadResult",
    "load_analysis_errors",
    "load_batch",
    "load_errors",
    "set_current_analysis",
    "validate_analysis_version",
    "validate_session_id",
]

_GLOB_CHARS = frozenset("*?[]{}")


class LoadError(WarehouseError):
    """The lake holds something the warehouse cannot load (nothing was changed)."""


@dataclass(frozen=True)
class LoadResult:
    """What one :func:`load_batch` did.

    Attributes
    ----------
    sessions : tuple of str
        session ids whose ``sessions`` row was (re)loaded: the whole batch.
    analysed : tuple of str
        sessions whose analysis at ``analysis_version`` replaced their result rows.
    not_analysed : tuple of str
        sessions with no recognition file at ``analysis_version``.
    kept_newer : tuple of str
        sessions whose warehouse analysis is newer than ``analysis_version``'s, left as is.
    """

    sessions: tuple[str, ...]
    analysed: tuple[str, ...]
    not_analysed: tuple[str, ...]
    kept_newer: tuple[str, ...]


# ------------------------------------------------------------------ validation


#: the loader's name for :func:`pipeline.ids.validate_version` (kept: it is public API)
validate_analysis_version = validate_version


def _validate_lake_root(lake_root: str | os.PathLike[str]) -> LakeFS:
    root = LakeFS.of(lake_root)
    bad = _GLOB_CHARS.intersection(str(root))
    if bad:
        raise ParameterError(f"lake_root={str(root)!r} contains glob characters {sorted(bad)}")
    if not root.is_dir():
        raise ParameterError(f"lake_root={str(root)!r} is not a folder")
    return root


# ------------------------------------------------------------------ loading


def _quoted(names: Iterable[str]) -> str:
    return ", ".join('"' + n.replace('"', '""') + '"' for n in names)


def _columns(table: str) -> str:
    return _quoted(c.name for c in WAREHOUSE_TABLES[table])


def _read(files_param: str = "$files") -> str:
    return f"read_parquet({files_param}, union_by_name = true)"


def _check_files(con, table: str, files: list[str], analysis_version: str | None) -> None:
    """Raise LoadError when a file holds a row of another session or analysis version: the
    check of :func:`_checked_read`, its rows read and dropped."""
    params: dict[str, object] = {"files": files}
    if analysis_version is not None:
        params["version"] = analysis_version
    sql = f"SELECT count(*) FROM ({_checked_read(table, analysis_version)})"
    _execute_checked(con, sql, params, table, analysis_version)


def _delete_rows(con, table: str, session_ids: list[str]) -> None:
    con.execute(
        f"DELETE FROM {table} WHERE session_id IN (SELECT unnest($ids))", {"ids": session_ids}
    )


#: the marker of the error a wrong row raises inside a load statement (see :func:`_checked_read`)
_WRONG_ROW = "vtrainer-wrong-row:"


def _checked_read(table: str, analysis_version: str | None) -> str:
    """``SELECT <table's columns> FROM`` the files ``$files`` that raises, as it reads them, on
    a row whose session_id is not the one its file's name gives (or, with ``analysis_version``
    (``$version``), whose analysis_version is another): one pass over the files checks and
    loads them (the check cost nothing measurable; reading the footers for it first was a
    tenth of the load). :func:`_wrong_row` turns that error into a :class:`LoadError`."""
    cols = _columns(table)
    wrong = "session_id IS DISTINCT FROM parse_filename(filename, true)"
    what = "'file': filename, 'session_id': session_id"
    if analysis_version is not None:
        wrong += " OR analysis_version IS DISTINCT FROM $version"
        what += ", 'analysis_version': analysis_version"
    return f"""
        SELECT {cols}
        FROM read_parquet($files, union_by_name = true, filename = true)
        WHERE CASE WHEN {wrong} THEN error('{_WRONG_ROW}' || to_json({{{what}}})) ELSE true END
    """


def _wrong_row(exc: Exception, table: str, analysis_version: str | None) -> LoadError | None:
    """The :class:`LoadError` for the wrong row a :func:`_checked_read` statement met, or None
    when ``exc`` is another error."""
    import json

    text = str(exc)
    at = text.find(_WRONG_ROW)
    if at < 0:
        return None
    try:
        row = json.JSONDecoder().raw_decode(text, at + len(_WRONG_ROW))[0]
    except ValueError:
        return None
    return LoadError(
        f"{table}: file {row.get('file')!r} holds a row of session_id={row.get('session_id')!r}"
        + (f", analysis_version={row.get('analysis_version')!r}" if analysis_version else "")
        + ", expected the session its name gives"
        + (f" and analysis_version={analysis_version!r}" if analysis_version else "")
    )


def _execute_checked(con, sql: str, params: dict, table: str, analysis_version: str | None) -> None:
    import duckdb

    try:
        con.execute(sql, params).fetchall()  # to the end: a result's rows may raise as they come
    except duckdb.Error as exc:
        wrong = _wrong_row(exc, table, analysis_version)
        if wrong is None:
            raise
        raise wrong from None


def _insert_rows(con, table: str, files: list[str], analysis_version: str | None = None) -> None:
    """Insert the rows of ``files`` into ``table``, each file checked as it is read
    (:func:`_checked_read`): a wrong row raises :class:`LoadError` and the batch rolls back."""
    if not files:
        return
    params: dict[str, object] = {"files": files}
    if analysis_version is not None:
        params["version"] = analysis_version
    sql = f"INSERT INTO {table} ({_columns(table)}) {_checked_read(table, analysis_version)}"
    _execute_checked(con, sql, params, table, analysis_version)


def _upsert_errors(con, lake_root: LakeFS) -> int:
    """``ingest_errors`` := the lake's ``errors/`` rows, one per (source_path, sha256), the
    latest ``seen_at`` winning. The lake is the record: an error the night cleared there (the
    path now ingests cleanly) leaves the warehouse too."""
    files = sorted(str(p) for p in lake_root.glob(lake_root.path("errors"), "*.parquet"))
    con.execute("DELETE FROM ingest_errors")
    if files:
        cols = _columns("ingest_errors")
        con.execute(
            f"""
            INSERT INTO ingest_errors ({cols})
            WITH
            latest AS (
                SELECT source_path, sha256, max({{'seen_at': seen_at, 'error': error}}) AS last
                FROM {_read()}
                GROUP BY source_path, sha256
            )
            SELECT source_path, sha256, last.error AS error, last.seen_at AS seen_at
            FROM latest
            """,
            {"files": files},
        )
    return con.execute("SELECT count(*) FROM ingest_errors").fetchall()[0][0]


def _replace_history(con, root: LakeFS, ids: list[str]) -> None:
    """Replace the batch's ``session_history`` rows with its ``history/`` files."""
    if not ids:
        return
    folder = root.path("history")
    if root.local:
        files = [str(p) for p in (folder / f"{s}.parquet" for s in ids) if p.is_file()]
    else:
        present = {str(p) for p in root.glob(folder, "*.parquet")}
        files = [f for f in (f"{folder}/{s}.parquet" for s in ids) if f in present]
    _delete_rows(con, "session_history", ids)
    _insert_rows(con, "session_history", files)


#: the batch's recognition rows, read (and checked) once for the decision and the insert
_BATCH_RECOGNITIONS = "vtrainer_batch_recognitions"


def _current_analyses(con, rec_files: list[str], analysis_version: str) -> tuple[set, set]:
    """Read the batch's recognition files into :data:`_BATCH_RECOGNITIONS` (checked as they
    are read) and split their sessions into (replace, keep newer)."""
    sql = f"CREATE OR REPLACE TEMP TABLE {_BATCH_RECOGNITIONS} AS {_checked_read('recognitions', analysis_version)}"
    _execute_checked(con, sql, {"files": rec_files, "version": analysis_version}, "recognitions", analysis_version)
    rows = con.execute(
        f"""
        SELECT
            i.session_id,
            c.session_id IS NULL                                    -- first analysis
            OR c.analysis_version = i.analysis_version                -- same version again
            OR i.decided_at > c.decided_at                          -- newer decision
            OR (i.decided_at = c.decided_at AND i.analysis_version > c.analysis_version)
                AS replace
        FROM {_BATCH_RECOGNITIONS} AS i
        LEFT JOIN recognitions AS c USING (session_id)
        """
    ).fetchall()
    counts: dict[str, int] = {}
    for sid, _ in rows:
        counts[sid] = counts.get(sid, 0) + 1
    many = sorted(s for s, n in counts.items() if n != 1)
    if many:
        raise LoadError(
            f"recognitions at analysis_version={analysis_version!r} hold {counts[many[0]]} rows "
            f"for session_id={many[0]!r}, expected 1"
        )
    return {s for s, r in rows if r}, {s for s, r in rows if not r}


def load_batch(
    path: str | os.PathLike[str],
    lake_root: str | os.PathLike[str],
    session_ids: Iterable[str],
    *,
    analysis_version: str,
    mode: int = 0o660,
    dir_mode: int = 0o770,
    con=None,
    after_delete: Callable[[], None] | None = None,
) -> LoadResult:
    """Load sessions and their analysis at one analysis version, in one transaction.

    Parameters
    ----------
    path : path-like
        the warehouse; created with permission bits ``mode`` (its new parent folders
        ``dir_mode``) when absent.
    lake_root : path-like or URL
        the lake folder holding ``sessions/``, ``errors/`` and ``results/``: a local path or
        an fsspec URL (``s3://bucket/lake``; read through ``con.register_filesystem``).
    session_ids : iterable of str
        16 lowercase hex digits each; every one must have ``sessions/<id>.parquet``.
    analysis_version : str
        the analysis version (template library, config and code:
        :func:`pipeline.versions.analysis_version`) whose ``results/<dataset>/<analysis_version>/``
        files to load.
    con : duckdb connection, optional
        an open :func:`writer` connection to load through (the nightly load opens one for all
        its batches); by default the batch opens its own.
    after_delete : callable, optional
        a test's hook, called inside the transaction once the batch's rows are deleted (to kill
        the load there).

    Ingest errors are not the batch's: :func:`load_errors` loads them (once a night).

    Returns
    -------
    LoadResult

    Raises
    ------
    ParameterError
        (a ``ValueError``) a session id, the analysis version or the lake root is malformed.
    LoadError
        a session has no sessions file, or a file holds rows of another session or
        version; nothing was changed.
    WarehouseError
        the warehouse cannot be opened for writing (e.g. another process holds it).
    """

    ids = list(dict.fromkeys(validate_session_id(s) for s in session_ids))
    analysis_version = validate_analysis_version(analysis_version)
    root = _validate_lake_root(lake_root)

    session_files = [root.path("sessions", f"{s}.parquet") for s in ids]
    if root.local:
        missing = [s for s, f in zip(ids, session_files, strict=True) if not f.is_file()]
    else:  # one listing instead of a request per file
        present = {str(p) for p in root.glob(root.path("sessions"), "*.parquet")}
        missing = [s for s, f in zip(ids, session_files, strict=True) if str(f) not in present]
    if missing:
        raise LoadError(f"session_id={missing[0]!r} has no file in {str(root.path('sessions'))!r}")

    def result_files(dataset: str, sids: Iterable[str]) -> list[str]:
        folder = root.path("results", dataset, analysis_version)
        if root.local:
            return [str(p) for p in (folder / f"{s}.parquet" for s in sids) if p.is_file()]
        present = {str(p) for p in root.glob(folder, "*.parquet")}
        return [f for f in (f"{folder}/{s}.parquet" for s in sids) if f in present]

    rec_files = result_files("recognitions", ids)
    has_analysis = {LakeFS.stem(f) for f in rec_files}

    with _maybe_writer(con, path, mode=mode, dir_mode=dir_mode) as con:
        register_lake(con, root)
        with transaction(con):
            replace, keep = _current_analyses(con, rec_files, analysis_version) if rec_files else (set(), set())
            winners = sorted(replace)
            # (recognitions: read above, into the batch's table)
            dataset_files = {t: result_files(t, winners) for t in SESSION_TABLES if t != "recognitions"}
            # replace: delete the batch's rows, then insert them again from the lake (each
            # file checked as it is read: a wrong row rolls the whole batch back)
            if ids:
                _delete_rows(con, "sessions", ids)
            if winners:
                for table in SESSION_TABLES:
                    _delete_rows(con, table, winners)
            if ids and after_delete is not None:
                after_delete()  # a test's hook: kill the load inside its transaction
            _insert_rows(con, "sessions", [str(f) for f in session_files])
            _replace_history(con, root, ids)
            if winners:
                con.execute(
                    f"INSERT INTO recognitions ({_columns('recognitions')}) SELECT {_columns('recognitions')} "
                    f"FROM {_BATCH_RECOGNITIONS} WHERE session_id IN (SELECT unnest($ids))",
                    {"ids": winners},
                )
            if rec_files:
                con.execute(f"DROP TABLE {_BATCH_RECOGNITIONS}")
            for table, files in dataset_files.items():
                _insert_rows(con, table, files, analysis_version)
    return LoadResult(
        sessions=tuple(ids),
        analysed=tuple(s for s in ids if s in replace),
        not_analysed=tuple(s for s in ids if s not in has_analysis),
        kept_newer=tuple(s for s in ids if s in keep),
    )


@contextmanager
def _maybe_writer(con, path, **kw):
    if con is not None:
        yield con
    else:
        with writer(path, **kw) as c:
            yield c


def load_errors(
    path: str | os.PathLike[str],
    lake_root: str | os.PathLike[str],
    *,
    mode: int = 0o660,
    dir_mode: int = 0o770,
    con=None,
) -> int:
    """Make ``ingest_errors`` the lake's ``errors/*.parquet`` rows.

    Rows are keyed by (source_path, sha256), NULL sha256 included; the latest ``seen_at``
    wins; a row the lake no longer holds leaves. Returns the number of rows afterwards.
    """

    root = _validate_lake_root(lake_root)
    with _maybe_writer(con, path, mode=mode, dir_mode=dir_mode) as con:
        register_lake(con, root)
        with transaction(con):
            n = _upsert_errors(con, root)
    return n


def load_analysis_errors(
    path: str | os.PathLike[str],
    lake_root: str | os.PathLike[str],
    *,
    analysis_version: str,
    mode: int = 0o660,
    dir_mode: int = 0o770,
    con=None,
) -> int:
    """Make ``analysis_errors`` the lake's failed analyses at ``analysis_version`` (of the
    warehouse's sessions without a recognition at that version); returns the rows afterwards.

    Failures of other versions leave (a new library, setting or release tried those sessions
    again: they are analysed now, or failed again at this version). A session whose older
    analysis is still in ``recognitions`` keeps it, and its failure at this version is here."""
    analysis_version = validate_analysis_version(analysis_version)
    root = _validate_lake_root(lake_root)
    folder = root.path("analysis_errors", analysis_version)
    files = [str(p) for p in root.glob(folder, "*.parquet")]
    with _maybe_writer(con, path, mode=mode, dir_mode=dir_mode) as con:
        register_lake(con, root)
        with transaction(con):
            con.execute("DELETE FROM analysis_errors")
            if files:
                _check_files(con, "analysis_errors", files, analysis_version)
                cols = _columns("analysis_errors")
                con.execute(
                    f"""
                    INSERT INTO analysis_errors ({cols})
                    SELECT {cols} FROM {_read()}
                    WHERE session_id IN (SELECT session_id FROM sessions)
                      AND session_id NOT IN (SELECT session_id FROM recognitions WHERE analysis_version = $version)
                    """,
                    {"files": files, "version": analysis_version},
                )
            n = con.execute("SELECT count(*) FROM analysis_errors").fetchall()[0][0]
    return n


def set_current_analysis(con, analysis_version: str, *, model: str) -> None:
    """Make ``current_analysis`` the one row of ``analysis_version`` (split into its library,
    config and code parts) and ``model``: the analysis the night ran, which the view
    ``analysis_backlog`` compares every session's stored analysis with. ``con``: a
    :func:`writer` connection."""
    library, _, rest = validate_analysis_version(analysis_version).partition("-")
    parts = (library, *rest.partition("-")[::2])  # as pipeline.lake.write_analysis_error splits it
    with transaction(con):
        con.execute("DELETE FROM current_analysis")
        con.execute(
            f"INSERT INTO current_analysis ({_columns('current_analysis')}) VALUES (?, ?, ?, ?, ?)",
            [analysis_version, *parts, model],
        )
