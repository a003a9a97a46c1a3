"""Issue 12 end to end: the night never stops for one bad file, a busy machine or a reader.

Real nights (a local Dask cluster, no Prefect API, real DuckDB) over a small synthetic clinic:

- fault injection: good sessions plus every bad kind (Frame Time 10000, a FIFO, a wrong-skeleton
  upload, a truncated file) and a reader holding the warehouse during the load: every good
  session lands, every bad one has its error row, the night exits 0, a rerun changes nothing;
- a recording moved to its patient folder and given a sidecar: the metadata follows the file,
  the history is kept, the stale error of its old place is cleared;
- budgets: an analysis over its memory budget, and one whose worker dies, fail alone and are
  recorded; a larger budget tries them again;
- two nights at once: the second exits at once (status 75); ``kill -9`` of a night with a
  temporary Prefect API leaves no server running.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flows.cli import main
from flows.runtime import process_alive
from tests.flows.test_nightly import count as rows
from tests.snapshots import assert_same, snapshot

REPO = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


# ---------------------------------------------------------------------------- helpers


def lake_files(lake: Path) -> list:
    return sorted((str(p.relative_to(lake)), p.stat().st_mtime_ns) for p in lake.rglob("*.parquet"))


def nightly(root: Path, *extra: str) -> int:
    return main(["nightly", "--inbox", str(root / "inbox"), "--templates", str(root / "templates"),
                 "--lake", str(root / "lake"), "--warehouse", str(root / "clinic.duckdb"), "--workers", "2", *extra])  # fmt: skip


@pytest.fixture(autouse=True)
def _env(monkeypatch, tmp_path):
    for k in list(os.environ):
        if k.startswith(("PREFECT_API", "VTRAINER_")):
            monkeypatch.delenv(k)
    monkeypatch.setenv("PREFECT_HOME", str(tmp_path / "prefect-home"))


def _clinic(root: Path, *, n_patients: int = 2) -> dict:
    from flows.demo_clinic import make_demo_clinic

    return make_demo_clinic(root, n_patients=n_patients, n_weeks=1, seed=3)


def _good(manifest: dict) -> list[dict]:
    return [e for e in manifest["sessions"] if not e["bad"]]


_READER = """
import json, os, sys, time
sys.path.insert(0, sys.argv[3])
import duckdb
from flows.commands.sql import night_waiting
from warehouse.connection import waiting_marker
wh, report = sys.argv[1], sys.argv[2]
con = duckdb.connect(wh, read_only=True)
con.execute("SELECT count(*) FROM sessions").fetchall()
open(report + ".open", "w").write(str(os.getpid()))
t0 = time.monotonic()
while not waiting_marker(wh).exists() and time.monotonic() - t0 < 600:
    time.sleep(0.1)
seen = time.monotonic() - t0
time.sleep(1.0)
note = night_waiting(wh)
con.close()
json.dump({"marker_after_s": seen, "note": note}, open(report, "w"))
"""


# ---------------------------------------------------------------------------- fault injection


def test_fault_injection_night(tmp_path, capsys):
    """Good sessions plus every bad kind and a concurrent reader: every good session lands,
    every bad one has its error row, the night exits 0 and a rerun changes nothing."""
    from pipeline.bvh import read_bvh
    from tests.unit.test_bvh import SMALL
    from warehouse.connection import init_warehouse

    manifest = _clinic(tmp_path)
    inbox = tmp_path / "inbox"
    good = _good(manifest)
    src = tmp_path / good[0]["path"]
    slow = inbox / "p001" / "2025-05-01_slow.bvh"  # Frame Time 10000: 11.7 GB and four dead workers
    slow.write_text(re.sub(r"Frame Time:.*", "Frame Time: 10000", src.read_text()))
    huge = inbox / "p001" / "2025-05-02_huge.bvh"  # Frame Time 1e300: a traceback
    huge.write_text(re.sub(r"Frame Time:.*", "Frame Time: 1e300", src.read_text()))
    fifo = inbox / "p002" / "2025-05-03_pipe.bvh"  # a FIFO: the night hung for ever
    os.mkfifo(fifo)
    other = inbox / "p002" / "2025-05-04_other.bvh"  # a wrong-skeleton upload: exit 1 every night
    other.write_text(SMALL)
    truncated = [tmp_path / p for p in manifest["bad_files"]]
    assert len(truncated) == 1 and read_bvh(other).n_frames == 2

    wh = tmp_path / "clinic.duckdb"
    init_warehouse(wh)  # yesterday's warehouse, which a therapist is reading tonight
    report = tmp_path / "reader.json"
    reader = subprocess.Popen([sys.executable, "-c", _READER, str(wh), str(report), str(REPO)])
    try:
        deadline = time.monotonic() + 120
        while not Path(str(report) + ".open").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert Path(str(report) + ".open").exists(), "the reader did not start"
        rc = nightly(tmp_path)
        out = capsys.readouterr()
    finally:
        reader.wait(timeout=600)
    assert rc == 0, out.out + out.err

    # the reader held the load up, the load waited, said so, and the reader was told
    seen = json.loads(report.read_text())
    assert "has been waiting" in seen["note"]
    assert re.search(rf"is open in process {reader.pid} .*; the load retries in", out.out), out.out
    assert "is free after" in out.out

    # every good session landed, analysed
    good_ids = rows(wh, "SELECT session_id FROM sessions WHERE source_path NOT LIKE '%other.bvh'")
    assert len(good_ids) == len(good)
    assert rows(wh, "SELECT count(*) FROM recognitions")[0][0] == len(good)
    # every bad file has its error row
    errors = dict(rows(wh, "SELECT source_path, error FROM ingest_errors"))
    assert "outside the physical range 1 to 1000 fps" in errors[str(slow)]
    assert "outside the physical range 1 to 1000 fps" in errors[str(huge)]
    assert "FIFO" in errors[str(fifo)] and "not a regular file" in errors[str(fifo)]
    assert "declared" in errors[str(truncated[0])]
    assert len(errors) == 4
    failed = rows(wh, "SELECT p.analysis_status, p.analysis_error, a.kind FROM patient_progress AS p "
                      "JOIN analysis_errors AS a USING (session_id)")  # fmt: skip
    assert len(failed) == 1 and failed[0][0] == "analysis failed" and "mismatched skeletons" in failed[0][1]
    assert failed[0][2] == "error"
    assert f"analysed          {len(good)} (1 failed, 1 recorded in analysis_errors)" in out.out

    # a rerun changes nothing: no parse, no analysis, the same warehouse and lake files
    before, files = snapshot(wh), lake_files(tmp_path / "lake")
    rc = nightly(tmp_path, "--json")
    out = capsys.readouterr()
    assert rc == 0, out.err
    s = json.loads(out.out.strip().splitlines()[-1])
    assert (s["ingested_new"], s["analysed"], s["analysis_failed"], s["loaded_sessions"], s["failed_new"]) == (0, 0, 0, 0, 0)
    assert s["analysis_errors_known"] == 1 and s["failed"] == 4
    assert_same(snapshot(wh), before)
    assert lake_files(tmp_path / "lake") == files


# ---------------------------------------------------------------------------- metadata follows the file


def test_a_moved_recording_and_a_late_sidecar_follow_the_file(tmp_path, capsys):
    """Moving a misfiled recording to the right patient folder, or adding its sidecar later, was
    silently ignored; a stale ingest error of the old place stayed."""
    from pipeline.bvh_write import write_bvh
    from pipeline.synth import EXERCISES, make_session, make_template

    (tmp_path / "templates").mkdir()
    for name in ("elbow_flexion", "squat"):
        write_bvh(make_template(EXERCISES[name], seed=1), tmp_path / "templates" / f"{name}.bvh")
    inbox = tmp_path / "inbox"
    wrong = inbox / "p001" / "2025-03-04.bvh"  # p002's squat, filed under p001
    misfiled = inbox / "2025-03-05.bvh"  # at the top level: an ingest error
    wrong.parent.mkdir(parents=True)
    m, _ = make_session(EXERCISES["squat"], n_reps=2, seed=11)
    write_bvh(m, wrong)
    m, _ = make_session(EXERCISES["elbow_flexion"], n_reps=2, seed=12)
    write_bvh(m, misfiled)
    assert nightly(tmp_path) == 0
    capsys.readouterr()
    wh = tmp_path / "clinic.duckdb"
    assert rows(wh, "SELECT patient_id FROM sessions") == [("p001",)]
    assert len(rows(wh, "SELECT * FROM ingest_errors")) == 1

    right = inbox / "p002" / "2025-03-04.bvh"
    right.parent.mkdir()
    wrong.rename(right)
    right.with_suffix(".json").write_text(json.dumps({"prescribed_exercise": "squat", "notes": "moved by the clinic"}))
    placed = inbox / "p001" / "2025-03-05.bvh"
    misfiled.rename(placed)
    assert nightly(tmp_path) == 0
    out = capsys.readouterr().out
    assert "moved to" in out
    got = rows(wh, "SELECT patient_id, source_path, prescribed_exercise, notes FROM sessions ORDER BY patient_id")
    assert got == [("p001", str(placed), None, None), ("p002", str(right), "squat", "moved by the clinic")]
    sid = rows(wh, "SELECT session_id FROM sessions WHERE patient_id = 'p002'")[0][0]
    hist = rows(wh, f"SELECT change, patient_id, source_path FROM session_history WHERE session_id = '{sid}' ORDER BY seen_at")
    assert hist == [("ingested", "p001", str(wrong)), ("moved", "p002", str(right))]
    assert rows(wh, "SELECT count(*) FROM ingest_errors")[0][0] == 0  # the misfiled file's error is gone
    assert rows(wh, "SELECT count(*) FROM recognitions")[0][0] == 2  # the analysis did not need redoing
    assert nightly(tmp_path, "--json") == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["sessions_moved"] == 0 and s["loaded_sessions"] == 0 and s["analysed"] == 0


# ---------------------------------------------------------------------------- budgets


def test_memory_budget_and_a_dead_worker_fail_their_sessions_alone(tmp_path, capsys, monkeypatch):
    """An analysis over its budget, or one whose worker dies (KilledWorker aborted the whole
    flow: no warehouse row, not even for the good session beside it), fails that session alone."""
    manifest = _clinic(tmp_path, n_patients=1)
    good = _good(manifest)
    from flows.inbox import file_sha256

    ids = sorted(file_sha256(tmp_path / e["path"])[:16] for e in good)
    assert nightly(tmp_path, "--test-hooks", json.dumps({"kill_worker_for": ids[0]})) == 0
    out = capsys.readouterr().out
    wh = tmp_path / "clinic.duckdb"
    assert rows(wh, "SELECT count(*) FROM recognitions")[0][0] == len(good) - 1
    assert rows(wh, "SELECT session_id, kind FROM analysis_errors") == [(ids[0], "worker")]
    assert "its worker process died" in out

    # a new analysis version (one setting changed) under a budget below every session: each is
    # refused before it runs, recorded; every analysis tried failed, so the night exits 1 with
    # one line (issue 13); the older analysis stays in view
    cfg = tmp_path / "analysis.toml"
    cfg.write_text("[compare]\nthreshold_deg = 12.0\n")
    monkeypatch.setenv("VTRAINER_ANALYSIS_MEMORY_MB", "1")
    assert nightly(tmp_path, "--config", str(cfg)) == 1
    out, err = capsys.readouterr()
    assert f"nightly: every input failed: all {len(good)} analysis(es) tried tonight failed" in err
    assert rows(wh, "SELECT DISTINCT kind FROM analysis_errors") == [("memory",)]
    assert rows(wh, "SELECT count(*) FROM analysis_errors")[0][0] == len(good)
    assert "over the budget of 1 MiB per analysis" in out
    status = dict(rows(wh, "SELECT session_id, analysis_status FROM patient_progress"))
    assert status[ids[0]] == "analysis failed" and status[ids[1]] in ("recognised", "not recognised")
    assert rows(wh, "SELECT count(*) FROM patient_progress WHERE analysis_error LIKE '%over the budget%'")[0][0] == len(good)
    # the same budget: not tried again; a larger one: tried again, and they are analysed
    assert nightly(tmp_path, "--config", str(cfg)) == 0
    assert f"analysis errors   {len(good)} known" in capsys.readouterr().out
    monkeypatch.setenv("VTRAINER_ANALYSIS_MEMORY_MB", "4096")
    assert nightly(tmp_path, "--config", str(cfg)) == 0
    capsys.readouterr()
    assert rows(wh, "SELECT count(DISTINCT session_id), count(DISTINCT analysis_version) FROM recognitions")[0] == (len(good), 1)
    assert rows(wh, "SELECT count(*) FROM analysis_errors")[0][0] == 0
    assert rows(wh, "SELECT count(*) FROM patient_progress WHERE analysis_error IS NOT NULL")[0][0] == 0


# ---------------------------------------------------------------------------- nights at once, kill -9


def _env_for(tmp_path: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "VTRAINER_"))}
    env.update(PYTHONPATH=str(REPO), PREFECT_HOME=str(tmp_path / "prefect-home"), **extra)
    return env


def _cmd(root: Path) -> list[str]:
    return [sys.executable, "-m", "flows.cli", "nightly", "--inbox", str(root / "inbox"), "--templates",
            str(root / "templates"), "--lake", str(root / "lake"), "--warehouse", str(root / "clinic.duckdb"),
            "--workers", "1"]  # fmt: skip


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid``."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for child, parent in parents.items():
            if parent == p and child not in out:
                out.add(child)
                todo.append(child)
    return out


@pytest.mark.timeout(2400)
def test_a_second_night_exits_at_once_and_kill_9_leaves_no_prefect_server(tmp_path, prefect_template_db):
    """Two nights on one lake and warehouse did the work twice (or one died at start-up); kill -9
    of a night left its temporary Prefect API server running for good. (The night's Prefect home
    starts with a migrated empty database, as a clinic's has after its first night: the server
    starts in 13 s instead of 32 on this machine.)"""
    from tests.prefect_api import copy_database

    _clinic(tmp_path, n_patients=1)
    copy_database(prefect_template_db, tmp_path / "prefect-home" / "prefect.db")
    hang = tmp_path / "hang"
    hang.mkdir()
    log = open(tmp_path / "first.log", "w")
    first = subprocess.Popen([*_cmd(tmp_path), "--test-hooks", json.dumps({"hang_after_results": str(hang)})],
                             cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT,
                             env=_env_for(tmp_path, VTRAINER_EPHEMERAL_API="true"))  # fmt: skip
    server = None
    children: set[int] = set()
    lock_file = tmp_path / "clinic.duckdb.night.lock"
    try:
        # wait until the night holds its lock and its temporary API is up (minutes on a loaded
        # machine); the hang hook keeps it from finishing before it is killed
        deadline = time.monotonic() + 1500
        while time.monotonic() < deadline and first.poll() is None:
            try:
                lock = json.loads(lock_file.read_text())
            except (OSError, ValueError):
                lock = {}
            if lock.get("pid") == first.pid and lock.get("prefect_server_pid"):
                break
            time.sleep(0.5)
        assert first.poll() is None and lock.get("prefect_server_pid"), (tmp_path / "first.log").read_text()
        server = lock["prefect_server_pid"]
        assert process_alive(server)

        t0 = time.monotonic()
        second = subprocess.run(_cmd(tmp_path), cwd=tmp_path, capture_output=True, text=True, timeout=300,
                                env=_env_for(tmp_path))  # fmt: skip
        assert second.returncode == 75, second.stderr
        assert second.stderr.count("\n") == 1 and f"another night (pid {first.pid}" in second.stderr
        assert time.monotonic() - t0 < 120
    finally:
        children = _children(first.pid) | children  # its Dask workers and its server, among others
        os.kill(first.pid, signal.SIGKILL)  # the night alone: not its process group
        first.wait(timeout=60)
        log.close()
    deadline = time.monotonic() + 30
    while any(process_alive(p) for p in children | {server}) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = sorted(p for p in children | {server} if process_alive(p))
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert server in children and not left, f"processes outlived their killed night: {left} (server {server})"
    # and the next night runs (no stale lock), finishing the work
    done = subprocess.run(_cmd(tmp_path), cwd=tmp_path, capture_output=True, text=True, timeout=1200, env=_env_for(tmp_path))
    assert done.returncode == 0, done.stdout + done.stderr


# ---------------------------------------------------------------------------- the lake fails during the night


def test_a_lake_that_cannot_be_written_during_the_night_stops_it_in_one_line(tmp_path, capsys):
    """A lake that stops taking files during the night (here: its ``frames`` folder is a file,
    so the checks before the night pass and the first session's write fails) was a traceback;
    it stops the night with one line naming the lake, and exits 1."""
    _clinic(tmp_path, n_patients=1)
    lake = tmp_path / "lake"
    lake.mkdir()
    (lake / "frames").write_text("not a folder")
    rc = nightly(tmp_path)
    out = capsys.readouterr()
    assert rc == 1, out.out + out.err
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in out.out + out.err, out.err
    assert f"the lake {lake}" in lines[0] and "cannot be written" in lines[0], lines[0]
