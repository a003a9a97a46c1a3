"""One night at a time per lake and warehouse: a lock file with the holder's pid.

Public API
----------
- :func:`night_lock` : a context manager holding ``<warehouse>.night.lock`` (and
  ``<lake>/.night.lock`` for a local lake) for the whole night; a second night on the same
  warehouse or lake waits up to ``wait_s`` seconds, then raises :class:`NightLockedError`.
- :func:`lock_paths` : which lock files a night takes.
- :func:`note_server` : record the pid of the night's temporary Prefect API in its lock files.
- :class:`NightLockedError`, :data:`EXIT_LOCKED`.

The lock is ``flock`` on the open file: the kernel drops it when the holder's process ends,
however it ends (``kill -9`` included), so a lock is never stale; the file stays, holding the
last holder's pid, start time and command, which the refusal names. A night that takes a lock
whose last holder left a temporary Prefect API server running (a killed night) stops that
server (:func:`flows.runtime.stop_stale_server`). Taking a lock this process already holds
is free (the flow and its runner both take it).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import socket
import sys
import time
from pathlib import Path

from pipeline.errors import PipelineError

__all__ = ["EXIT_LOCKED", "NightLockedError", "lock_paths", "night_lock", "note_server"]

#: exit status of a night that found another one running (EX_TEMPFAIL: try again later)
EXIT_LOCKED = 75

_HELD: dict[str, list] = {}  # path -> [fd, depth]


class NightLockedError(PipelineError):
    """Another night holds the lake or the warehouse (``vtrainer nightly`` exits 75)."""


def lock_paths(warehouse, lake) -> list[Path]:
    """``<warehouse>.night.lock``, and ``<lake>/.night.lock`` when the lake is a local folder
    (object storage has no locks: one warehouse per lake is the rule there)."""
    from pipeline.storage import LakeFS

    wh = Path(warehouse)
    out = [wh.with_name(wh.name + ".night.lock")]
    lfs = LakeFS.of(lake)
    if lfs.local:
        out.append(Path(lfs.root) / ".night.lock")
    return out


def _describe(info: dict, path: Path) -> str:
    if not info.get("pid"):
        return f"another night holds {path}"
    since = ""
    if info.get("started"):
        age = time.time() - float(info["started"])
        when = dt.datetime.fromtimestamp(float(info["started"])).strftime("%Y-%m-%d %H:%M:%S")
        since = f", running since {when} ({age:.0f} s)"
    return f"another night (pid {info['pid']} on {info.get('host', '?')}{since}) holds {path}"


def _read(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 65536)
        return json.loads(raw.decode() or "{}")
    except (OSError, ValueError):
        return {}


def _write(fd: int, info: dict) -> None:
    data = json.dumps(info).encode()
    os.lseek(fd, 0, os.SEEK_SET)
    os.ftruncate(fd, 0)
    os.write(fd, data)


def _acquire(path: Path, *, wait_s: float, file_mode: int, dir_mode: int, log) -> int:
    import fcntl

    from pipeline.files import make_dirs

    make_dirs(path.parent, dir_mode)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), file_mode)
    deadline = time.monotonic() + wait_s
    said = False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            who = _describe(_read(fd), path)
            if time.monotonic() >= deadline:
                os.close(fd)
                waited = f" (waited {wait_s:g} s)" if wait_s else ""
                raise NightLockedError(f"{who}; this night does nothing and exits{waited} "
                                       "(VTRAINER_LOCK_WAIT_S sets how long a night waits)") from None  # fmt: skip
            if not said and log is not None:
                log(f"nightly: {who}; waiting up to {wait_s:g} s for it to finish")
                said = True
            time.sleep(min(1.0, max(0.05, deadline - time.monotonic())))
    previous = _read(fd)
    if previous.get("prefect_server_pid") and previous.get("pid") != os.getpid():
        from flows.runtime import stop_stale_server

        if stop_stale_server(previous["prefect_server_pid"]) and log is not None:
            log(f"nightly: stopped the temporary Prefect API (pid {previous['prefect_server_pid']}) "
                f"that night pid {previous.get('pid')} left running")  # fmt: skip
    with contextlib.suppress(OSError):
        os.fchmod(fd, file_mode)
    _write(fd, {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
                "argv": sys.argv[:8], "prefect_server_pid": None})  # fmt: skip
    return fd


@contextlib.contextmanager
def night_lock(warehouse, lake, *, wait_s: float = 0.0, file_mode: int = 0o660, dir_mode: int = 0o770, log=None):
    """Hold the night's lock files (:func:`lock_paths`) for the block.

    Raises
    ------
    NightLockedError
        another night still holds one after ``wait_s`` seconds; the message names its pid,
        host and start time.
    """
    taken: list[str] = []
    try:
        for p in lock_paths(warehouse, lake):
            key = str(p.resolve())
            if key in _HELD:
                _HELD[key][1] += 1
            else:
                _HELD[key] = [_acquire(p, wait_s=wait_s, file_mode=file_mode, dir_mode=dir_mode, log=log), 1]
            taken.append(key)
        yield [Path(k) for k in taken]
    finally:
        for key in reversed(taken):
            entry = _HELD[key]
            entry[1] -= 1
            if entry[1] == 0:
                del _HELD[key]
                os.close(entry[0])  # closing the file drops the flock


def note_server(pid: int | None) -> None:
    """Record ``pid`` as the night's temporary Prefect API in every lock this process holds,
    so the next night can stop it if this one is killed before it does."""
    for entry in _HELD.values():
        info = _read(entry[0])
        info["prefect_server_pid"] = pid
        with contextlib.suppress(OSError):
            _write(entry[0], info)
