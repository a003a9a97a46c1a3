"""A Prefect test API shared by the tests of one test process.

prefect.testing.utilities.prefect_test_harness starts a server subprocess with a new database at
each use: about 30 s on the 2-core CI machine (measured: 26 and 31 s, twice in a row), 19 s of it
migrating the new database. Here the database is migrated once per test run (shared by the
xdist workers, under a file lock) and each server starts on a copy of it (13 s); the tests that
only need "a Prefect API", so that the night runs as the Prefect flow, share one server per test
process (the session fixture ``prefect_test_server`` in tests/conftest.py) and enter
:func:`prefect_api` around their night; a test that needs an API of its own starts one with
:func:`start_server`.
"""

from __future__ import annotations

import contextlib
import fcntl
import inspect
import shutil
import socket
from pathlib import Path

_SQLITE_FILES = ("", "-wal", "-shm")


def start_server(db: Path, template: Path | None = None):
    """A started Prefect API server subprocess on a free port, its SQLite database at ``db``
    (a copy of the migrated empty database ``template`` when given; ``db`` must not exist)."""
    from prefect.server.api.server import SubprocessASGIServer
    from prefect.settings import PREFECT_SERVER_DATABASE_CONNECTION_URL, temporary_settings

    if template is not None:
        copy_database(template, db)
    server = SubprocessASGIServer(port=_free_port())  # a port of its own: SubprocessASGIServer() is one shared instance
    with temporary_settings(updates={PREFECT_SERVER_DATABASE_CONNECTION_URL: f"sqlite+aiosqlite:///{db}"}):
        server.start(timeout=300)
    return server


def copy_database(template: Path, db: Path) -> None:
    """The SQLite database ``template`` (a stopped server's: its files) copied to ``db``."""
    db.parent.mkdir(parents=True, exist_ok=True)
    for suffix in _SQLITE_FILES:
        if Path(f"{template}{suffix}").exists():
            shutil.copyfile(f"{template}{suffix}", f"{db}{suffix}")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def migrated_database(folder: Path) -> Path:
    """``folder/prefect-empty.db``: an empty Prefect database with every migration applied, made
    by the first process to ask (a server started on a new file and stopped), under a lock the
    other test processes wait on."""
    folder.mkdir(parents=True, exist_ok=True)
    db, done = folder / "prefect-empty.db", folder / "prefect-empty.done"
    with open(folder / "prefect-empty.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            for suffix in _SQLITE_FILES:
                Path(f"{db}{suffix}").unlink(missing_ok=True)
            start_server(db).stop()
            done.touch()
    return db


@contextlib.contextmanager
def prefect_api(server):
    """PREFECT_API_URL := ``server``'s for the block (a night in it runs as the Prefect flow). On
    the way out the logs and events this process still queues are sent, as the harness does, so
    none arrives during the next test's block."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker
    from prefect.settings import PREFECT_API_URL, temporary_settings
    from prefect.utilities.asyncutils import run_coro_as_sync

    async def drain():
        with contextlib.suppress(RuntimeError):  # the log worker was never started
            done = APILogWorker.instance().drain()
            if inspect.isawaitable(done):
                await done
        done = EventsWorker.drain_all()
        if inspect.isawaitable(done):
            await done

    with temporary_settings(updates={PREFECT_API_URL: server.api_url}):
        try:
            yield server.api_url
        finally:
            run_coro_as_sync(drain())
