"""The warehouse's one writer connection: opening it, its DDL and schema, and keeping the file.

Public API
----------
writer(path, *, mode, dir_mode, wait_s=0, log=None, outdated=None)
    the single writer's connection, DDL applied and schema checked; waits with a logged
    back-off while readers hold the file (DuckDB: one writer or many readers).
transaction(con)
    one transaction: committed when the block ends, rolled back on any exception or kill.
init_warehouse(path, *, mode=0o660, dir_mode=0o770) -> Path
    create the warehouse (and missing parent folders) and apply the DDL idempotently.
check_schema(con)
    raise :class:`SchemaMismatchError` when a warehouse disagrees with ``schemas.warehouse``.
set_aside_outdated(path) -> Path | None
    rename a warehouse made by an older release so the next load rebuilds it from the lake
    (``writer(..., outdated=...)`` does the same on its own connection).
compact_warehouse(path, ...) -> (int, int) | None
    rewrite a warehouse whose file is mostly free blocks (after a full reload) into a fresh
    file; :func:`free_share` is the share it decides on.
waiting_marker(path) -> Path
    the file that tells readers the nightly load is waiting for them.
DDL_FILES, WarehouseError, SchemaMismatchError

What goes into the tables is :mod:`warehouse.loader`'s.
"""

from __future__ import annotations

import os
import re
import stat
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

from pipeline.errors import PipelineError
from pipeline.files import make_dirs, set_mode
from schemas.warehouse import WAREHOUSE_TABLES

__all__ = [
    "BUSY_FIRST_S",
    "BUSY_MAX_S",
    "COMPACT_FREE_SHARE",
    "DDL_FILES",
    "SchemaMismatchError",
    "WarehouseError",
    "check_schema",
    "compact_warehouse",
    "free_share",
    "init_warehouse",
    "set_aside_outdated",
    "transaction",
    "waiting_marker",
    "writer",
]

#: DDL applied, in this order, every time the writer opens the warehouse
DDL_FILES = ("tables.sql", "views.sql")


class WarehouseError(PipelineError):
    """Base class of the warehouse's errors (a :class:`pipeline.errors.PipelineError`)."""


class SchemaMismatchError(WarehouseError):
    """The warehouse's tables disagree with ``schemas.warehouse``."""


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
def transaction(con) -> Iterator[None]:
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
