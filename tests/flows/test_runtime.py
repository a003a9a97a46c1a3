"""The night's runtime (flows.runtime, flows.lock): one night at a time, nothing left running,
budgets, one-line errors for an API or a scheduler that does not answer (issue 12, cases 1, 4, 8)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flows.lock import NightLockedError, lock_paths, night_lock, note_server
from flows.runtime import (
    RuntimeSetupError,
    TimeLimitExceeded,
    _watch_orphan,
    check_prefect_api,
    connect_dask,
    process_alive,
    stop_stale_server,
    time_limit,
)

REPO = Path(__file__).resolve().parents[2]

_HOLDER = """
import sys, time
sys.path.insert(0, sys.argv[4])
from flows.lock import night_lock
with night_lock(sys.argv[1], sys.argv[2]):
    open(sys.argv[3], "w").write("held")
    time.sleep(float(sys.argv[5]))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hold(tmp_path: Path, seconds: float) -> subprocess.Popen:
    ready = tmp_path / f"held-{time.monotonic_ns()}"
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path / "clinic.duckdb"), str(tmp_path / "lake"),
                          str(ready), str(REPO), str(seconds)])  # fmt: skip
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    assert ready.exists(), "the holder did not start"
    return p


def _gone(pid: int, within: float) -> bool:
    deadline = time.monotonic() + within
    while process_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not process_alive(pid)


# ------------------------------------------------------------------------------ the night lock


def test_lock_paths_are_the_warehouse_and_a_local_lake(tmp_path):
    assert lock_paths(tmp_path / "w.duckdb", tmp_path / "lake") == [tmp_path / "w.duckdb.night.lock", tmp_path / "lake" / ".night.lock"]
    assert lock_paths(tmp_path / "w.duckdb", "memory://lake") == [tmp_path / "w.duckdb.night.lock"]


def test_a_second_night_exits_at_once_naming_the_first(tmp_path):
    """A second night on the same lake and warehouse did all the work twice."""
    holder = _hold(tmp_path, 30)
    try:
        t0 = time.monotonic()
        with pytest.raises(NightLockedError) as info:
            with night_lock(tmp_path / "clinic.duckdb", tmp_path / "lake"):
                pass
        assert time.monotonic() - t0 < 5
        msg = str(info.value)
        assert f"pid {holder.pid}" in msg and "running since" in msg and "\n" not in msg
        # the same lake with another warehouse is the same night's data: refused too
        with pytest.raises(NightLockedError):
            with night_lock(tmp_path / "other.duckdb", tmp_path / "lake"):
                pass
    finally:
        holder.kill()
        holder.wait(timeout=30)


def test_a_night_waits_for_the_first_when_asked(tmp_path):
    holder = _hold(tmp_path, 1.5)
    lines = []
    try:
        with night_lock(tmp_path / "clinic.duckdb", tmp_path / "lake", wait_s=60, log=lines.append):
            assert holder.poll() is not None  # the first one finished before this one went on
    finally:
        holder.wait(timeout=30)
    assert lines and "waiting up to 60 s" in lines[0]


def test_a_killed_night_leaves_no_stale_lock(tmp_path):
    holder = _hold(tmp_path, 60)
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait(timeout=30)
    with night_lock(tmp_path / "clinic.duckdb", tmp_path / "lake") as held:
        info = json.loads(held[0].read_text())
        assert info["pid"] == os.getpid()


def test_the_lock_is_reentrant_within_a_process(tmp_path):
    with night_lock(tmp_path / "w.duckdb", tmp_path / "lake"):
        with night_lock(tmp_path / "w.duckdb", tmp_path / "lake"):
            pass
        holder = subprocess.run([sys.executable, "-c", _HOLDER, str(tmp_path / "w.duckdb"), str(tmp_path / "lake"),
                                 str(tmp_path / "r"), str(REPO), "0"], capture_output=True, text=True, timeout=120)  # fmt: skip
        assert holder.returncode != 0 and "NightLockedError" in holder.stderr  # still held after the inner one


def test_the_next_night_stops_a_prefect_server_a_killed_night_left(tmp_path):
    """kill -9 of a night left its Prefect API server (about 240 MB) running for good."""
    fake = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)", "prefect.server.api.server:create_app"])
    try:
        holder = _hold(tmp_path, 60)
        (tmp_path / "clinic.duckdb.night.lock").read_text()  # the holder wrote its record
        # the killed night had recorded its server
        lock = tmp_path / "clinic.duckdb.night.lock"
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(timeout=30)
        info = json.loads(lock.read_text())
        info["prefect_server_pid"] = fake.pid
        lock.write_text(json.dumps(info))
        lines = []
        with night_lock(tmp_path / "clinic.duckdb", tmp_path / "lake", log=lines.append):
            note_server(4242)
            assert json.loads(lock.read_text())["prefect_server_pid"] == 4242
        assert fake.wait(timeout=30) is not None
        assert any(f"stopped the temporary Prefect API (pid {fake.pid})" in line for line in lines)
    finally:
        fake.kill()
        fake.wait(timeout=30)


def test_stop_stale_server_leaves_other_processes_alone():
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert stop_stale_server(other.pid) is False and other.poll() is None
        assert stop_stale_server(None) is False
    finally:
        other.kill()
        other.wait(timeout=30)


_PARENT = """
import os, subprocess, sys, time
sys.path.insert(0, sys.argv[2])
from flows.runtime import _watch_orphan
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
_watch_orphan(os.getpid(), child.pid)
open(sys.argv[1], "w").write(str(child.pid))
time.sleep(120)
"""


def test_the_server_watcher_stops_the_server_when_its_night_is_killed(tmp_path):
    marker = tmp_path / "child.pid"
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, str(marker), str(REPO)])
    try:
        deadline = time.monotonic() + 60
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        child = int(marker.read_text())
        time.sleep(1.5)  # the watcher is running
        os.kill(parent.pid, signal.SIGKILL)  # the night only, not its process group
        parent.wait(timeout=30)
        assert _gone(child, 20), "the watched child outlived its parent"
    finally:
        parent.kill()
        parent.wait(timeout=30)


def test_watch_orphan_leaves_a_live_parent_alone():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(3)"])
    _watch_orphan(os.getpid(), child.pid)
    time.sleep(2)
    assert child.poll() is None
    child.wait(timeout=30)


# ------------------------------------------------------------------------------ budgets


def test_time_limit_interrupts_python_code():
    t0 = time.monotonic()
    with pytest.raises(TimeLimitExceeded):
        with time_limit(0.3):
            while True:
                sum(range(1000))
    assert time.monotonic() - t0 < 10
    with time_limit(5):
        x = sum(range(10))
    assert x == 45
    with time_limit(None):
        pass


# ------------------------------------------------------------------------------ one-line errors


def test_a_dead_prefect_api_is_one_line():
    url = f"http://127.0.0.1:{_free_port()}/api"
    msg = check_prefect_api(url, timeout_s=5)
    assert msg is not None and url in msg and "scripts/prefect-server.sh" in msg and "\n" not in msg


def test_an_unreachable_dask_scheduler_is_one_line():
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(RuntimeSetupError) as info:
        connect_dask(address, timeout_s=2)
    assert time.monotonic() - t0 < 30
    assert address in str(info.value) and "\n" not in str(info.value)


# ------------------------------------------------------------------------------ prefect on demand

_NO_PREFECT_PROBE = """
import json, os, sys
os.environ["PREFECT_HOME"] = sys.argv[1]
import flows.cli, flows.night
from flows.night.tasks import load_warehouse
from flows.runtime import configured_api_url
api = configured_api_url()
print(json.dumps({"api": api, "prefect": sorted(m for m in sys.modules if m.split(".")[0] == "prefect"),
                  "fn": load_warehouse.fn.__name__}))
"""


def test_a_night_without_an_api_never_imports_prefect(tmp_path):
    # the flow's module, the CLI and the API check: a night on Dask alone (and its workers,
    # which import the steps' module) skip prefect's 3-4 s import
    p = subprocess.run([sys.executable, "-c", _NO_PREFECT_PROBE, str(tmp_path / "home")], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120,
                       env={k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")})  # fmt: skip
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got == {"api": None, "prefect": [], "fn": "load_warehouse"}


def test_steps_become_prefect_tasks_on_demand():
    from prefect import Flow, Task
    from prefect.cache_policies import NO_CACHE

    import flows.night as nightly
    from flows.night import tasks

    for step, name in [(tasks.ingest_files, "ingest-files"), (tasks.analyse_one, "analyse-session"),
                       (tasks.load_warehouse, "load-warehouse")]:  # fmt: skip
        assert isinstance(step.task, Task) and step.task.name == name
        assert step.task.cache_policy is NO_CACHE and step.task.retries == 0
        assert step.task.fn is step.fn and step.task is step.task  # made once
    assert isinstance(nightly.nightly_flow, Flow) and nightly.nightly_flow.name == "vtrainer-nightly"
    assert nightly.nightly_flow.fn is nightly.night
    with pytest.raises(AttributeError, match="no_such_thing"):
        nightly.no_such_thing  # noqa: B018


def test_prefect_is_asked_only_where_its_settings_could_name_an_api(tmp_path, monkeypatch):
    from flows.runtime import _settings_may_name_an_api

    home, cwd = tmp_path / "home", tmp_path / "cwd"
    home.mkdir()
    cwd.mkdir()
    for var in ("PREFECT_PROFILES_PATH",):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("PREFECT_HOME", str(home))
    assert not _settings_may_name_an_api(cwd)
    (home / "profiles.toml").write_text('active = "ephemeral"\n[profiles.ephemeral]\nPREFECT_SERVER_ALLOW_EPHEMERAL_MODE = "true"\n')
    (cwd / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (cwd / ".env").write_text("OTHER=1\n")
    assert not _settings_may_name_an_api(cwd)
    for make in [
        lambda: (home / "profiles.toml").write_text('[profiles.x]\nPREFECT_API_URL = "http://h:4200/api"\n'),
        lambda: (cwd / ".env").write_text("PREFECT_API_URL=http://h:4200/api\n"),
        lambda: (cwd / "prefect.toml").write_text('[api]\nurl = "http://h:4200/api"\n'),
        lambda: (cwd / "pyproject.toml").write_text('[tool.prefect.api]\nurl = "http://h:4200/api"\n'),
    ]:
        make()
        assert _settings_may_name_an_api(cwd)
        for f in (home / "profiles.toml", cwd / ".env", cwd / "prefect.toml", cwd / "pyproject.toml"):
            f.unlink(missing_ok=True)
    other = tmp_path / "elsewhere.toml"
    other.write_text('[profiles.y]\nPREFECT_API_URL = "http://h:4200/api"\n')
    monkeypatch.setenv("PREFECT_PROFILES_PATH", str(other))
    assert _settings_may_name_an_api(cwd)


def test_the_local_cluster_starts_with_the_first_task_only():
    from flows.runtime import DaskRunner

    with DaskRunner(1, None) as runner:
        assert list(runner.as_completed([])) == [] and not runner.started  # a night with nothing to do
    assert not runner.started
    with DaskRunner(1, None) as runner:
        fut = runner.submit(lambda x: x + 1, {"x": 41})
        assert runner.started and [f.result() for f in runner.as_completed([fut])] == [42]


def test_local_workers_skip_dasks_own_bookkeeping():
    # the profiler (100 samples a second of every thread) and the 20 ms tick cost a quarter of a
    # night's CPU outside the tasks on a 25-session night; the environment still wins when set
    import flows.night  # noqa: F401  (sets the defaults before distributed is used)
    from flows.runtime import DaskRunner

    def settings():
        import dask

        return (dask.config.get("distributed.worker.profile.enabled"), dask.config.get("distributed.admin.tick.interval"),
                dask.config.get("distributed.admin.system-monitor.interval"))  # fmt: skip

    with DaskRunner(1, None) as runner:
        got = list(runner.client.run(settings).values())
    assert len(got) == 1 and got[0][0] in (False, "False") and got[0][1] == "1s" and got[0][2] == "5s"
