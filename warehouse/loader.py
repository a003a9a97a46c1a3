"""Load the Parquet lake into the DuckDB warehouse: the single writer.

Public API
----------
init_warehouse(path, *, mode=0o660, dir_mode=0o770) -> Path
    create the warehouse file (and missing parent folders) and apply the DDL in
    ``warehouse/sql/`` idempotently.
set_aside_outdated(path) -> Path | None
    rename a warehouse made by an older release (its tables disagree with
    ``schemas.warehouse``), so the next load rebuilds it from the lake (``writer(...,
    outdated=...)`` does the same on its own connection).
compact_warehouse(path, ...) -> (int, int) | None
    rewrite a warehouse whose file is mostly free blocks (after a full reload) into a fresh
    file; ``free_share(con)`` is the share it decides on.
load_batch(path, lake_root, session_ids, *, analysis_version, mode=0o660, dir_mode=0o770)
    -> LoadResult
    load a batch of sessions and their analysis in one transaction; idempotent.
load_errors(path, lake_root, *, mode=0o660, dir_mode=0o770) -> int
    make ``ingest_errors`` the lake's ingest errors, keyed by (source_path, sha256).
load_analysis_errors(path, lake_root, *, analysis_version, ...) -> int
    make ``analysis_errors`` the lake's failed analyses at one analysis version.
writer(path, *, mode, dir_mode, wait_s=0, log=None, outdated=None)
    the single writer's connection (the load functions above take one as ``con=``); waits
    with a logged back-off while readers hold the file.
set_current_analysis(con, analysis_version, *, model)
    make ``current_analysis`` the night's analysis (what ``analysis_backlog`` compares with).
waiting_marker(path) -> Path
    the file that tells readers the nightly load is waiting for them.
validate_session_id(session_id) -> str
validate_analysis_version(analysis_version) -> str
    the rules of :mod:`pipeline.ids` (one validator per identifier for lake and warehouse).
check_schema(con)
    raise :class:`SchemaMismatchError` when a warehouse disagrees with ``schemas.warehouse``.
LoadResult
    what one batch did.
WarehouseError, LoadError, SchemaMismatchError
    the errors this package raises, under :class:`pipeline.errors.PipelineError`
    (:class:`~pipeline.errors.ParameterError`, also a ``ValueError``, for bad ids).

Batches
-------
One connection, one transaction. For each session of the batch the loader replaces its
``sessions`` row, then, when ``results/recognitions/<analysis_version>/<id>.parquet``
exists and that analysis is at least as new as the one in the warehouse ("newer" =
later ``decided_at``, then the greater ``analysis_version``; reloading the warehouse's own
version always replaces it), deletes the session's rows from every result table and
inserts them again from exactly that session's files. A session whose warehouse analysis
is newer keeps it. Ingest errors are upserted in the same transaction. A process killed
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
import re
import stat
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from pipeline.errors import ParameterError, PipelineError
from pipeline.files import make_dirs, set_mode
from pipeline.ids import validate_session_id, validate_version
from pipeline.storage import LakeFS
from schemas.warehouse import SESSION_TABLES, WAREHOUSE_TABLES
from warehouse.lakefs import register_lake

__all__ = [
    "DDL_FILES",
    "LoadError",
    "LoadResult",
    "SchemaMismatchError",
    "WarehouseError",
    "check_schema",
    "compact_warehouse",
    "free_share",
    "init_warehouse",
    "set_aside_outdated",
    "load_batch",
    "load_errors",
    "load_analysis_errors",
    "validate_analysis_version",
    "set_current_analysis",
    "waiting_marker",
    "writer",
    "validate_session_id",
]

#: DDL applied, in this order, every time the writer opens the warehouse
DDL_FILES = ("tables.sql", "views.sql")

#: test hook: when set to a file path, the loader creates that file after deleting the
#: batch's rows and then sleeps, so a test can kill it inside the transaction
_PAUSE_HOOK_ENV = "VTRAINER_TEST_PAUSE_AFTER_DELETE"

_GLOB_CHARS = frozenset("*?[]{}")


class WarehouseError(PipelineError):
    """Base class of the warehouse's errors (a :class:`pipeline.errors.PipelineError`)."""


class LoadError(WarehouseError):
    """The lake holds something the warehouse cannot load (nothing was changed)."""


class SchemaMismatchError(WarehouseError):
    """The warehouse's tables disagree with ``schemas.warehouse``."""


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
    n_errors : int
        rows in ``ingest_errors`` after the batch.
    """

    sessions: tuple[str, ...]
    analysed: tuple[str, ...]
    not_analysed: tuple[str, ...]
    kept_newer: tuple[str, ...]
    n_errors: int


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


# ------------------------------------------------------------------ opening


def _ddl() -> Iterator[tuple[str, str]]:
    folder = resources.files("warehouse") / "sql"
    for name in DDL_FILES:
        yield name, (folder / name).read_text(encoding="utf-8")


def check_schema(con, *, tables: Iterable[str] | None = None) -> None:
    """Raise :class:`SchemaMismatchError` when a table lacks a column or types differ.

    Extra warehouse columns are allowed; every column of ``schemas.warehouse`` must exist
    with the same DuckDB type and nullability (of the ``tables`` given, default every one).
    """
    rows = con.execute(
        "SELECT table_name, column_name, data_type, is_nullable = 'YES' "
        "FROM information_schema.columns WHERE table_schema = 'main'"
    ).fetchall()
    found = {(t, c): (ty, nullable) for t, c, ty, nullable in rows}
    kinds = dict(con.execute(
        "SELECT table_name, table_type FROM information_schema.tables WHERE table_schema = 'main'"
    ).fetchall())  # fmt: skip
    problems = []
    only = None if tables is None else set(tables)
    for table, columns in WAREHOUSE_TABLES.items():
        if only is not None and table not in only:
            continue
        if kinds.get(table, "BASE TABLE") != "BASE TABLE":  # an older release's view
            problems.append(f"{table} is a {kinds[table].lower()}, expected a table")
            continue
        for col in columns:
            got = found.get((table, col.name))
            if got is None:
                problems.append(f"{table}.{col.name} is missing")
            elif got != (col.type, col.nullable):
                problems.append(
                    f"{table}.{col.name} is {got[0]} nullable={got[1]}, "
                    f"expected {col.type} nullable={col.nullable}"
                )
    if problems:
        raise SchemaMismatchError(
            "warehouse disagrees with schemas/lake.py: "
            + "; ".join(problems)
            + " (rebuild the warehouse from the lake)"
        )


@contextmanager
def _transaction(con) -> Iterator[None]:
    """One transaction: COMMIT when the block ends, ROLLBACK on any exception (a kill rolls
    back by itself: DuckDB never applies an uncommitted transaction)."""
    import duckdb

    con.execute("BEGIN TRANSACTION")
    try:
        yield
        con.execute("COMMIT")
    except BaseException:
        try:
            con.execute("ROLLBACK")
        except duckdb.Error:
            pass
        raise


#: first pause, and the longest, between two tries to open a warehouse a reader holds (s)
BUSY_FIRST_S = 0.5
BUSY_MAX_S = 15.0
_PID = re.compile(r"Conflicting lock is held in (.*?) \(PID (\d+)\)")


def waiting_marker(path: str | os.PathLike[str]) -> Path:
    """``<warehouse>.night-waiting``: exists while the nightly load waits for readers; holds
    ``{"pid", "since", "holder"}`` as JSON so readers can say how long they hold it up."""
    path = Path(path)
    return path.with_name(path.name + ".night-waiting")


def _lock_holder(text: str) -> str:
    m = _PID.search(text)
    return f"process {m.group(2)} ({Path(m.group(1)).name})" if m else "another process"


def _is_busy(exc) -> bool:
    return "lock" in str(exc).lower()


def _connect_writer(path: Path, *, wait_s: float, log: Callable[[str], None] | None, mode: int):
    """Open ``path`` for writing; while a reader holds it, retry with a doubling pause (from
    :data:`BUSY_FIRST_S` to :data:`BUSY_MAX_S`) for up to ``wait_s`` seconds, saying so through
    ``log`` and in :func:`waiting_marker` for the readers."""
    import duckdb

    t0 = time.monotonic()
    pause = BUSY_FIRST_S
    marker = waiting_marker(path)
    tries = 0
    try:
        while True:
            tries += 1
            try:
                con = duckdb.connect(str(path))
            except duckdb.IOException as exc:
                waited = time.monotonic() - t0
                holder = _lock_holder(str(exc))
                if not _is_busy(exc) or waited + pause > wait_s:
                    detail = " ".join(str(exc).split())
                    if _is_busy(exc):
                        detail = (f"held by {holder} for {waited:.0f} s, longer than the {wait_s:g} s "
                                  "the load waits (VTRAINER_WAREHOUSE_WAIT_S)")  # fmt: skip
                    raise WarehouseError(f"cannot open warehouse {str(path)!r} for writing: {detail}") from None
                if tries == 1:
                    import json

                    from pipeline.files import write_bytes_atomic

                    info = {"pid": os.getpid(), "since": time.time(), "holder": holder}
                    write_bytes_atomic(marker, json.dumps(info).encode(), file_mode=mode)
                if log is not None:
                    log(f"warehouse {path.name} is open in {holder}; the load retries in {pause:.1f} s "
                        f"(waited {waited:.1f} s of at most {wait_s:g} s)")  # fmt: skip
                time.sleep(pause)
                pause = min(pause * 2, BUSY_MAX_S)
                continue
            if tries > 1 and log is not None:
                log(f"warehouse {path.name} is free after {time.monotonic() - t0:.1f} s ({tries} tries); loading")
            return con
    finally:
        if tries > 1:
            marker.unlink(missing_ok=True)


@contextmanager
def writer(
    path: str | os.PathLike[str],
    *,
    mode: int = 0o660,
    dir_mode: int = 0o770,
    wait_s: float = 0.0,
    log: Callable[[str], None] | None = None,
    outdated: Callable[[Path], None] | None = None,
) -> Iterator:
    """The single writer's connection, with the DDL applied and the schema checked.

    Parameters
    ----------
    path : path-like
        the warehouse; created with ``mode`` (its new folders ``dir_mode``) when absent.
    wait_s : float
        how long to keep trying while readers hold the file (DuckDB: one writer or many
        readers), with a logged back-off; 0 fails at once.
    log : callable, optional
        ``log(line)`` for each wait.
    outdated : callable, optional
        when given, a warehouse made by an older release is first moved aside as
        :func:`set_aside_outdated` does (asked on this connection: one open, not two) and a
        new one made; ``outdated(new path of the old file)`` is told. Without it such a
        warehouse raises :class:`SchemaMismatchError`.

    Every file DuckDB creates while the connection is open (its ``.wal``, its spill folder) is
    made under a umask that leaves only ``mode`` / ``dir_mode`` bits, so the log of patient
    rows is never world-readable, not even while it exists.
    """
    import duckdb

    path = Path(path)
    make_dirs(path.parent, dir_mode)
    created = not path.exists()
    old_umask = os.umask(0o777 & ~(mode | dir_mode))
    try:
        con = _connect_writer(path, wait_s=wait_s, log=log, mode=mode)
        if outdated is not None and not created and _is_outdated(con):
            con.close()
            moved = _move_aside(path)
            outdated(moved)
            created = True
            con = _connect_writer(path, wait_s=wait_s, log=log, mode=mode)
        try:
            if created:
                os.chmod(path, mode)  # a new file holds only DuckDB's header so far
            for name, sql in _ddl():
                try:
                    con.execute(sql)
                except duckdb.Error as exc:
                    raise WarehouseError(f"applying warehouse/sql/{name} failed: {exc}") from exc
            check_schema(con)
            yield con
        finally:
            con.close()
            # a log the writer leaves behind holds the same rows as the warehouse: same mode
            if path.exists():
                set_mode(path.with_name(path.name + ".wal"), stat.S_IMODE(path.stat().st_mode))
    finally:
        os.umask(old_umask)


def init_warehouse(
    path: str | os.PathLike[str], *, mode: int = 0o660, dir_mode: int = 0o770
) -> Path:
    """Create the warehouse (when absent) and apply its DDL; safe to call again.

    Parameters
    ----------
    path : path-like
        the DuckDB file, e.g. ``data/clinic.duckdb``.
    mode : int
        permission bits given to the file when this call creates it.
    dir_mode : int
        permission bits given to parent folders this call creates.

    Returns
    -------
    Path
        ``path``.
    """
    with writer(path, mode=mode, dir_mode=dir_mode):
        pass
    return Path(path)


def set_aside_outdated(path: str | os.PathLike[str]) -> Path | None:
    """Move a warehouse whose tables predate ``schemas.warehouse`` out of the way.

    The warehouse holds nothing the lake does not (every table is loaded from it), so a file
    made by an older release is renamed to ``<name>.outdated-<UTC time><suffix>`` (its
    ``.wal`` with it) and the next load rebuilds the warehouse from the lake. Returns the new
    path of the old file, or None when there is no warehouse or it is current.
    """
    import duckdb

    path = Path(path)
    if not path.is_file():
        return None
    try:
        con = duckdb.connect(str(path), read_only=True)
    except duckdb.Error as exc:
        raise WarehouseError(f"cannot open warehouse {str(path)!r} to check its tables: {exc}") from exc
    try:
        if not _is_outdated(con):
            return None
    finally:
        con.close()
    return _move_aside(path)


def _is_outdated(con) -> bool:
    """Whether the warehouse of ``con`` was made by an older release: a table of
    ``schemas.warehouse`` it holds disagrees with it (one this release adds is made by the DDL)."""
    have = {r[0] for r in con.execute("SELECT table_name FROM information_schema.tables WHERE table_schema = 'main'").fetchall()}
    if not have & set(WAREHOUSE_TABLES):
        return False  # empty or new: the DDL makes it
    try:
        check_schema(con, tables=have)
        return False
    except SchemaMismatchError:
        return True


#: the folder of Parquet links an earlier release kept beside the warehouse (views read them)
_LEGACY_FILES = ".files"


def _move_aside(path: Path) -> Path:
    """Rename ``path`` (its ``.wal``, and the folder of links an earlier release kept beside it)
    to ``<name>.outdated-<UTC time>``."""
    import datetime as dt

    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S")
    moved = path.with_name(f"{path.stem}.outdated-{stamp}{path.suffix}")
    os.replace(path, moved)
    wal = path.with_name(path.name + ".wal")
    if wal.exists():
        os.replace(wal, moved.with_name(moved.name + ".wal"))
    legacy = path.with_name(path.name + _LEGACY_FILES)
    if legacy.is_dir():  # the files its views read go with it
        os.replace(legacy, moved.with_name(moved.name + _LEGACY_FILES))
    return moved


#: a warehouse whose file is at least this share free blocks (a full reload leaves about half)
#: is rewritten compact by :func:`compact_warehouse`
COMPACT_FREE_SHARE = 0.25


def free_share(con) -> float:
    """The share of the writer's warehouse file that is free blocks, after a CHECKPOINT (which
    closing the connection would do anyway): what :func:`compact_warehouse` decides on, asked
    of a connection the caller holds."""
    con.execute("CHECKPOINT")
    total, free = con.execute("SELECT total_blocks, free_blocks FROM pragma_database_size()").fetchone()
    return free / total if total else 0.0


def compact_warehouse(
    path: str | os.PathLike[str],
    *,
    mode: int = 0o660,
    dir_mode: int = 0o770,
    wait_s: float = 0.0,
    log: Callable[[str], None] | None = None,
    min_free_share: float = COMPACT_FREE_SHARE,
) -> tuple[int, int] | None:
    """Rewrite the warehouse into a fresh file beside it and swap it in, when at least
    ``min_free_share`` of its blocks are free; ``(bytes before, bytes after)``, or None when
    it was left as it is.

    DuckDB reuses the blocks that deleted rows free, but never gives them back: a full reload
    (a new template library or setting re-analyses every session) doubles the file and
    ``CHECKPOINT`` does not shrink it. The copy (``COPY FROM DATABASE``, the same tables,
    views and rows) is made by the single writer; it replaces the file with ``os.replace``
    (whole or not at all; a reader that has the old file open goes on reading it), keeping its
    permission bits. A copy left by a process killed meanwhile is removed by the next call.
    """
    import duckdb

    path = Path(path)
    if not path.is_file():
        return None
    tmp = path.with_name(f".{path.name}.compact-tmp")
    for leftover in (tmp, tmp.with_name(tmp.name + ".wal")):
        leftover.unlink(missing_ok=True)
    before = path.stat().st_size
    with writer(path, mode=mode, dir_mode=dir_mode, wait_s=wait_s, log=log) as con:
        if free_share(con) < min_free_share:
            return None
        db = con.execute("SELECT current_database()").fetchone()[0]
        try:
            con.execute(f"ATTACH '{str(tmp).replace(chr(39), chr(39) * 2)}' AS vtrainer_compact")
            con.execute(f'COPY FROM DATABASE "{db}" TO vtrainer_compact')
            con.execute("DETACH vtrainer_compact")
        except duckdb.Error as exc:
            tmp.unlink(missing_ok=True)
            raise WarehouseError(f"cannot compact warehouse {str(path)!r} into {str(tmp)!r}: {exc}") from exc
    os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
    os.replace(tmp, path)
    return before, path.stat().st_size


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


def _pause_hook() -> None:
    marker = os.environ.get(_PAUSE_HOOK_ENV)
    if marker:
        Path(marker).write_text(str(os.getpid()))
        time.sleep(600)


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
        with _transaction(con):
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
            if ids:
                _pause_hook()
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
            n_errors = _upsert_errors(con, root)
    return LoadResult(
        sessions=tuple(ids),
        analysed=tuple(s for s in ids if s in replace),
        not_analysed=tuple(s for s in ids if s not in has_analysis),
        kept_newer=tuple(s for s in ids if s in keep),
        n_errors=n_errors,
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
        with _transaction(con):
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
        with _transaction(con):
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
    with _transaction(con):
        con.execute("DELETE FROM current_analysis")
        con.execute(
            f"INSERT INTO current_analysis ({_columns('current_analysis')}) VALUES (?, ?, ?, ?, ?)",
            [analysis_version, *parts, model],
        )
