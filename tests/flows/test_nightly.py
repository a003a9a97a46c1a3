"""The nightly flow end to end on a small synthetic clinic (real Prefect, real Dask, real DuckDB).

One small demo clinic; the nights run on Dask alone (the default without a Prefect API) except
D and D2, which run as the Prefect flow, each with a Prefect test server of its own. Runs:

- P (fixture ``reference``): a clean run on a LocalCluster -> the reference lake and warehouse,
  their snapshots taken at once;
- P again: nothing parsed, nothing analysed, warehouse contents identical (timestamps too);
- D, D2 (fixture ``prefect_nights``): the same inbox as the Prefect flow against ``dask
  scheduler`` + two ``dask worker`` processes, each night in a fresh folder -> D equal to P, its
  site the pages the workers drew; each night's API holds every task run of its night;
- K: ``vtrainer nightly`` in a subprocess, SIGKILLed mid-analysis, rerun -> equal to P;
- one new file (fixture ``extended``: P plus one recording) -> only it is ingested and analysed;
- a changed template on top of that -> every session re-analysed under the new analysis_version;
- one changed threshold in a --config file -> every session re-analysed once, then nothing.

What one test needs from another run comes from a fixture that returns it (the runs' results
and snapshots are frozen when the fixture ends), never from a shared dict, so any test runs on
its own (``-k changed_template`` builds P and the extended run first). ``extended`` adds a
recording to the clinic's inbox and runs on P's folders: it is requested by the last two tests
only, which come after every test that runs over P's inbox, lake or warehouse.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.prefect_api import prefect_api
from tests.snapshots import assert_same, snapshot

REPO = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(400),
    # prefect's telemetry imports a deprecated opentelemetry module (not our code)
    pytest.mark.filterwarnings("ignore:The opentelemetry._logs module is deprecated:DeprecationWarning"),
]


# ---------------------------------------------------------------------------- helpers


def count(warehouse: Path, sql: str):
    from warehouse.query import connect_readonly

    con = connect_readonly(warehouse)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def subprocess_env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(PREFECT_HOME=str(tmp / "prefect-home"), PYTHONPATH=str(REPO),
               PREFECT_SERVER_ANALYTICS_ENABLED="false")  # fmt: skip
    return env


def stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=10)


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def clinic(tmp_path_factory):
    from flows.demo_clinic import make_demo_clinic

    root = tmp_path_factory.mktemp("clinic")
    manifest = make_demo_clinic(root, n_patients=2, n_weeks=1, seed=3)
    return root, manifest


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, torn down always."""
    tmp = tmp_path_factory.mktemp("dask")
    sched_file = tmp / "scheduler.json"
    env = subprocess_env(tmp)
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = []
    try:
        procs.append(subprocess.Popen(
            [*dask, "--host", "127.0.0.1", "--port", str(free_port()), "--no-dashboard",
             "--scheduler-file", str(sched_file)],
            cwd=REPO, env=env, start_new_session=True,
            stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.log", "w")))  # fmt: skip
        deadline = time.monotonic() + 120
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sched_file.is_file(), (tmp / "scheduler.log").read_text()
        address = json.loads(sched_file.read_text())["address"]
        for k in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{k}"],
                cwd=REPO, env=env, start_new_session=True,
                stdout=subprocess.DEVNULL, stderr=open(tmp / f"worker{k}.log", "w")))  # fmt: skip
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        yield address
    finally:
        stop(procs)


def run(clinic_root: Path, out: Path, *, inbox=None, templates=None, **kw) -> dict:
    from flows.night import run_nightly

    return run_nightly(inbox or clinic_root / "inbox", templates or clinic_root / "templates",
                       out / "lake", out / "clinic.duckdb", **kw)  # fmt: skip


@dataclass(frozen=True)
class Night:
    """One finished run: its output folder, summary and the warehouse's snapshots right after."""

    out: Path
    summary: dict
    snapshot: dict  # timestamps included
    plain: dict  # timestamps left out


def finished(out: Path, summary: dict) -> Night:
    wh = out / "clinic.duckdb"
    return Night(out, summary, snapshot(wh), snapshot(wh, timestamps=False))


@pytest.fixture(scope="module")
def reference(clinic, tmp_path_factory) -> Night:
    """P: the clean run every other run is compared with."""
    root, _ = clinic
    out = tmp_path_factory.mktemp("P")
    return finished(out, run(root, out, workers=2))


@dataclass(frozen=True)
class Extended:
    """P after one new recording: the file, its motion, the run and the snapshot before it."""

    new: Path
    motion: object
    before: dict
    night: Night


@pytest.fixture(scope="module")
def extended(clinic, reference, dask_cluster) -> Extended:
    """One new recording in the clinic's inbox, then a run over P's lake and warehouse."""
    from pipeline.bvh_write import write_bvh
    from pipeline.synth import make_session

    root, _ = clinic
    out = reference.out
    motion, _ = make_session("squat", n_reps=2, seed=99)
    new = root / "inbox" / "p003" / "2025-04-01_extra.bvh"
    new.parent.mkdir()
    write_bvh(motion, new)
    before = snapshot(out / "clinic.duckdb")
    s = run(root, out, dask_address=dask_cluster)
    return Extended(new, motion, before, finished(out, s))


# ------------------------------------------------------------------------------- tests


def test_full_run(clinic, reference):
    root, manifest = clinic
    out, s = reference.out, reference.summary
    good = [e for e in manifest["sessions"] if not e["bad"]]
    bad = [e for e in manifest["sessions"] if e["bad"]]
    assert len(bad) == 1 and len(good) >= 2
    assert s["files_seen"] == len(manifest["sessions"])
    assert s["ingested_new"] == len(good) and s["already_known"] == 0
    assert s["failed"] == s["failed_new"] == 1
    assert s["analysed"] == len(good) and s["analysis_failed"] == 0
    assert sum(s["recognised"].values()) + s["not_recognised"] == len(good)
    wh = out / "clinic.duckdb"
    rows = count(wh, "SELECT patient_id, recorded_on::VARCHAR, n_frames FROM sessions ORDER BY ALL")
    want = sorted((e["patient_id"], e["date"], e["n_frames"]) for e in good)
    assert rows == want
    assert count(wh, "SELECT count(*) FROM recognitions")[0][0] == len(good)
    assert count(wh, "SELECT count(DISTINCT analysis_version) FROM recognitions")[0][0] == 1
    assert count(wh, "SELECT sum(n_frames) FROM sessions")[0] == count(wh, "SELECT count(*) FROM frame_paths")[0]
    errors = count(wh, "SELECT source_path, error FROM ingest_errors")
    assert [Path(p).relative_to(root).as_posix() for p, _ in errors] == manifest["bad_files"]
    assert "declared" in errors[0][1]
    # frame_paths and joint_deviations, read in place from the lake, are the current analysis
    # of every session, and what is stored of them is the pandas reference of their rows
    from tests.unit.reference import deviation_summary_ref
    from warehouse.query import run_sql

    dev = run_sql(wh, "SELECT * FROM joint_deviations")
    pairs = run_sql(wh, "SELECT DISTINCT session_id, analysis_version FROM joint_deviations ORDER BY ALL")
    rec = run_sql(wh, "SELECT session_id, analysis_version FROM recognitions WHERE session_id IN "
                      "(SELECT session_id FROM joint_deviations) ORDER BY ALL")  # fmt: skip
    assert len(dev) > 0 and pairs.equals(rec) and dev.flexion_deg.notna().any()
    got = run_sql(wh, "SELECT * FROM joint_deviation_summary ORDER BY session_id, segment, joint")
    want = deviation_summary_ref(dev).sort_values(["session_id", "segment", "joint"], ignore_index=True)
    pd.testing.assert_frame_equal(got, want, check_dtype=False, rtol=1e-9)
    paths = run_sql(wh, "SELECT session_id, analysis_version, confidence, unsure FROM frame_paths")
    paths["confidence"] = paths.confidence.where(np.isfinite(paths.confidence))
    want = paths.groupby(["session_id", "analysis_version"]).agg(
        path_mean_confidence=("confidence", "mean"), path_unsure_share=("unsure", "mean")).reset_index()  # fmt: skip
    got = run_sql(wh, "SELECT session_id, analysis_version, path_mean_confidence, path_unsure_share, "
                      "exercise IS NULL AS rejected FROM recognitions ORDER BY session_id")  # fmt: skip
    assert len(got) == len(good) and (got.path_unsure_share[got.rejected] == 1).all()
    pd.testing.assert_frame_equal(got.drop(columns="rejected"), want.sort_values("session_id", ignore_index=True),
                                  check_dtype=False, rtol=1e-9)  # fmt: skip
    side = [e for e in manifest["sessions"] if e["sidecar"] and not e.get("routine")]
    notes = count(wh, "SELECT notes, prescribed_exercise FROM sessions WHERE notes IS NOT NULL AND prescribed_exercises IS NULL")
    routine = [e for e in manifest["sessions"] if e.get("routine")]
    assert count(wh, "SELECT prescribed_exercises FROM sessions WHERE prescribed_exercises IS NOT NULL") == [
        ([r["exercise"] for r in routine[0]["routine"]],)]  # fmt: skip
    assert len(notes) == len(side) == 1 and notes[0][1] == json.loads((root / side[0]["sidecar"]).read_text())["prescribed_exercise"]


def test_stored_rows_hold_only_accepted_values(reference):
    """dbt's accepted_values and range tests over a real night's warehouse: every enumerated
    column within schemas.lake.ACCEPTED_VALUES, every share in [0, 1], every frame within its
    recording, every per-frame row's version the session's."""
    from schemas.lake import ACCEPTED_VALUES

    wh = reference.out / "clinic.duckdb"
    for (table, column), values in ACCEPTED_VALUES.items():
        got = {v for (v,) in count(wh, f"SELECT DISTINCT {column} FROM {table} WHERE {column} IS NOT NULL")}
        assert got <= values, (table, column, got - values)
    shares = {"recognitions": ("coverage", "confident_share", "path_unsure_share"),
              "recognition_scores": ("coverage", "confident_share", "path_share"), "frame_paths": ("max_probability",)}
    for table, columns in shares.items():
        for c in columns:
            lo, hi = count(wh, f"SELECT min({c}), max({c}) FROM {table}")[0]
            assert lo is None or (-1e-9 <= lo and hi <= 1 + 1e-9), (table, c, lo, hi)
    for table in ("frame_paths", "joint_deviations"):
        assert count(wh, f"SELECT count(*) FROM {table} AS t JOIN sessions AS s USING (session_id) "
                         "WHERE t.frame < 0 OR t.frame >= s.n_frames")[0][0] == 0, table  # fmt: skip
        assert count(wh, f"SELECT count(*) FROM {table} AS t JOIN recognitions AS r USING (session_id) "
                         "WHERE t.analysis_version <> r.analysis_version")[0][0] == 0, table  # fmt: skip


def test_second_run_changes_nothing(clinic, reference):
    root, _ = clinic
    out = reference.out
    lake_files = sorted((p, p.stat().st_mtime_ns) for p in (out / "lake").rglob("*.parquet"))
    s = run(root, out, workers=2)
    assert s["ingested_new"] == 0 and s["analysed"] == 0 and s["loaded_sessions"] == 0
    assert s["failed_new"] == 0 and s["failed"] == 1
    assert_same(snapshot(out / "clinic.duckdb"), reference.snapshot)  # timestamps included
    assert sorted((p, p.stat().st_mtime_ns) for p in (out / "lake").rglob("*.parquet")) == lake_files


def _task_runs(expected: int, timeout_s: float = 120.0) -> dict[str, int]:
    """Task runs by name on the current Prefect API, once ``expected`` have arrived (the server
    records them from events, a moment after the tasks end) or the time is up."""
    from collections import Counter as _Counter

    from prefect.client.orchestration import get_client

    deadline = time.monotonic() + timeout_s
    while True:
        with get_client(sync_client=True) as client:
            runs = client.read_task_runs(limit=200)
        got = _Counter(r.name.rsplit("-", 1)[0] for r in runs)
        if sum(got.values()) >= expected or time.monotonic() > deadline:
            return dict(got)
        time.sleep(1.0)


@dataclass(frozen=True)
class PrefectNight:
    """A night as the Prefect flow on the module's ``dask worker``s, with its own Prefect API:
    the night, and the task runs its API recorded (by name)."""

    night: Night
    task_runs: dict[str, int]


@pytest.fixture(scope="module")
def prefect_nights(clinic, dask_cluster, tmp_path_factory, prefect_template_db) -> list[PrefectNight]:
    """D and D2: two nights of the clinic as the Prefect flow, one after the other on the same
    long-lived ``dask worker``s, each in a fresh folder with its own temporary API (started on
    a copy of the run's migrated database, stopped after its night). D writes the site too."""
    from tests.prefect_api import start_server

    root, _ = clinic
    out = []
    for name, site in (("D", True), ("D2", False)):
        folder = tmp_path_factory.mktemp(name)
        server = start_server(folder / "prefect.db", prefect_template_db)
        try:
            with prefect_api(server):
                s = run(root, folder, dask_address=dask_cluster, site=site)
                got = _task_runs(s["analysed"] + 2)  # and at least one ingest, one load
        finally:
            server.stop()
        out.append(PrefectNight(finished(folder, s), got))
    return out


def test_dask_address_equals_local_run(prefect_nights, reference):
    """The night as the Prefect flow (an API is there) on an existing Dask cluster gives the same
    warehouse as the local night on Dask alone, and its site the pages its workers drew."""
    from pipeline.lake import read_page

    d = prefect_nights[0].night
    s = d.summary
    assert s["prefect"] is True and reference.summary["prefect"] is False
    assert s["n_workers"] == 2 and s["analysis_failed"] == 0 and s["analysed"] > 0
    assert_same(d.plain, reference.plain)
    rows = count(d.out / "clinic.duckdb", "SELECT session_id, analysis_version FROM recognitions ORDER BY ALL")
    assert (d.out / "site" / "index.html").is_file() and len(rows) == s["analysed"]
    for sid, version in rows:
        page = read_page(d.out / "lake", "report_pages", version, sid)
        assert page is not None, sid
        assert (d.out / "site" / "sessions" / f"session-{sid}.html").read_text(encoding="utf-8") == page["html"], sid


def test_prefect_records_every_night_on_long_lived_workers(prefect_nights):
    """Two Prefect nights, each with its own temporary API, on the same ``dask worker``s: each
    API holds every task run of its night. (Prefect binds a process's events service to the API
    of the night that first used it; the workers' second night went to the first's, gone.)"""
    for name, p in zip(("D", "D2"), prefect_nights, strict=True):
        s, got = p.night.summary, p.task_runs
        assert s["prefect"] is True and s["analysed"] > 0, name
        assert got.get("analyse-session") == s["analysed"], (name, got)
        assert got.get("ingest-files", 0) >= 1 and got.get("load-warehouse") == 1, (name, got)


def test_external_cluster_with_relative_paths_survives_a_worker_lost_mid_night(clinic, tmp_path_factory, reference):
    """``vtrainer nightly --dask-address`` run from the clinic's parent folder with relative
    paths, on ``dask worker`` processes started in another folder (as on other machines); one
    worker is killed (SIGKILL, with its nanny) after it wrote a session's results and before
    it returned them. The scheduler gives its tasks to the other worker: every session is
    analysed, nothing is written beside the workers, and the warehouse equals the local night's."""
    root, manifest = clinic
    tmp = tmp_path_factory.mktemp("lost")
    elsewhere, marker = tmp / "elsewhere", tmp / "hang"
    elsewhere.mkdir()
    marker.mkdir()
    env = subprocess_env(tmp)
    sched_file = tmp / "scheduler.json"
    procs = []
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(free_port()),
             "--no-dashboard", "--scheduler-file", str(sched_file)],
            # a clinic's own scheduler keeps Dask's default: a task whose worker is lost is tried
            # again elsewhere (the night's local cluster fails it at once: flows.runtime.QUIET_ENV)
            cwd=elsewhere, env=env | {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "3"}, start_new_session=True,
            stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.log", "w")))  # fmt: skip
        deadline = time.monotonic() + 120
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for k in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--nworkers", "1",
                 "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{k}"],
                cwd=elsewhere, env=env, start_new_session=True,
                stdout=subprocess.DEVNULL, stderr=open(tmp / f"worker{k}.log", "w")))  # fmt: skip
        from distributed import Client

        with Client(address, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        rel = os.path.relpath(tmp, root.parent)
        cmd = [sys.executable, "-m", "flows.cli", "nightly", "--inbox", f"{root.name}/inbox",
               "--templates", f"{root.name}/templates", "--lake", f"{rel}/lake", "--warehouse", f"{rel}/clinic.duckdb",
               "--dask-address", address, "--no-site", "--json",
               "--test-hooks", json.dumps({"hang_after_results": str(marker)})]  # the first task to finish hangs
        night = subprocess.Popen(cmd, cwd=root.parent, env=env | {"PYTHONPATH": str(REPO)}, start_new_session=True,
                                 stdout=subprocess.PIPE, stderr=open(tmp / "night.log", "w"), text=True)  # fmt: skip
        procs.append(night)
        deadline = time.monotonic() + 300
        while not list(marker.glob("*.done")) and time.monotonic() < deadline and night.poll() is None:
            time.sleep(0.2)
        (done,) = marker.glob("*.done")
        os.killpg(os.getpgid(int(done.read_text())), signal.SIGKILL)  # the hanging worker and its nanny: lost
        out, _ = night.communicate(timeout=600)
        assert night.returncode == 0, (tmp / "night.log").read_text()[-3000:]
    finally:
        stop(procs)
    summary = json.loads(out.strip().splitlines()[-1])
    n_good = sum(1 for e in manifest["sessions"] if not e["bad"])
    assert summary["analysed"] == n_good and summary["analysis_failed"] == 0, summary["problems"]
    assert not list(elsewhere.iterdir())  # nothing resolved against the workers' folder
    assert_same(snapshot(tmp / "clinic.duckdb", timestamps=False), reference.plain)


def test_sigkill_mid_analysis_then_rerun_equals_clean_run(clinic, tmp_path_factory, reference):
    root, manifest = clinic
    out = tmp_path_factory.mktemp("K")
    marker = out / "hang"
    marker.mkdir()
    env = subprocess_env(out)
    cmd = [sys.executable, "-m", "flows.cli", "nightly", "--inbox", str(root / "inbox"),
           "--templates", str(root / "templates"), "--lake", str(out / "lake"),
           "--warehouse", str(out / "clinic.duckdb"), "--workers", "1",
           "--test-hooks", json.dumps({"hang_after_results": str(marker)})]  # fmt: skip
    log = open(out / "killed.log", "w")
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, start_new_session=True, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 240
        while not list(marker.glob("*.done")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert list(marker.glob("*.done")), (out / "killed.log").read_text()
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the flow, its Dask workers and its API server
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)
        log.close()
    n_good = sum(1 for e in manifest["sessions"] if not e["bad"])
    done = list((out / "lake" / "results" / "recognitions").rglob("*.parquet"))
    assert 1 <= len(done) < n_good or not (out / "clinic.duckdb").exists()
    # a write the kill interrupted leaves a hidden temp name no reader's *.parquet ever matches
    assert all(p.name.startswith(".") and not p.name.endswith(".parquet") for p in (out / "lake").rglob("*.tmp-*"))
    # the warehouse has not been loaded: the kill came before the load step
    assert not (out / "clinic.duckdb").exists() or count(out / "clinic.duckdb", "SELECT count(*) FROM recognitions")[0][0] == 0

    s = run(root, out, workers=2)
    assert s["analysed"] == n_good - len(done) and s["analysis_failed"] == 0
    assert_same(snapshot(out / "clinic.duckdb", timestamps=False), reference.plain)


def test_new_file_is_processed_alone(extended):
    new, motion, before = extended.new, extended.motion, extended.before
    out, s = extended.night.out, extended.night.summary
    assert s["ingested_new"] == 1 and s["analysed"] == 1 and s["loaded_sessions"] == 1
    after = extended.night.snapshot
    from flows.inbox import file_sha256

    sid = file_sha256(new)[:16]  # the lake's session id: the written file's content hash
    assert after.keys() == before.keys()
    for t in after:
        if t in ("patient_overview", "patient_trends", "weekly_progress"):
            continue  # a row per patient or week: the new patient p003 is in them
        old = after[t]
        if "session_id" in old.columns:
            old = old[old["session_id"] != sid].reset_index(drop=True)
        pd.testing.assert_frame_equal(old, before[t], obj=t)
    assert count(out / "clinic.duckdb", f"SELECT patient_id, recorded_on::VARCHAR FROM sessions WHERE session_id = '{sid}'") == [("p003", "2025-04-01")]
    assert len(after["frame_paths"][after["frame_paths"]["session_id"] == sid]) == motion.n_frames


def test_changed_template_reanalyses_with_new_version(clinic, dask_cluster, tmp_path_factory, extended):
    root, _ = clinic
    out = extended.night.out
    templates = tmp_path_factory.mktemp("templates2")
    for f in (root / "templates").iterdir():
        shutil.copy2(f, templates / f.name)
    toml = templates / "squat.toml"
    toml.write_text(toml.read_text().replace('description = "', 'description = "(revised) ', 1))
    old_version = extended.night.snapshot["recognitions"]["analysis_version"].unique().tolist()
    n = len(extended.night.snapshot["sessions"])
    s = run(root, out, templates=templates, dask_address=dask_cluster)
    assert s["analysis_version"] not in old_version
    assert s["analysed"] == n and s["loaded_sessions"] == n
    versions = count(out / "clinic.duckdb", "SELECT DISTINCT analysis_version FROM recognitions")
    assert versions == [(s["analysis_version"],)]
    for t in ("recognition_scores", "frame_paths", "joint_deviations", "range_of_motion", "feedback"):
        got = count(out / "clinic.duckdb", f"SELECT DISTINCT analysis_version FROM {t}")
        assert got in ([(s["analysis_version"],)], []), t
    # the lake keeps one analysis a session, the warehouse's: the old version's files are gone
    # once the new ones are loaded (a rebuild from the lake gives the same warehouse)
    assert not list((out / "lake" / "results").glob(f"*/{old_version[0]}/*.parquet"))
    assert len(list((out / "lake" / "results" / "recognitions" / s["analysis_version"]).glob("*.parquet"))) == n
    again = run(root, out, templates=templates, dask_address=dask_cluster)
    assert again["analysed"] == 0 and again["loaded_sessions"] == 0


def test_one_changed_threshold_reanalyses_every_session_once(clinic, dask_cluster, tmp_path_factory, extended):
    """A setting is part of the analysis version: changing one re-analyses each session once."""
    from pipeline.config import AnalysisConfig, load_config
    from pipeline.templates import load_library

    root, _ = clinic
    out = extended.night.out
    cfg_file = tmp_path_factory.mktemp("cfg") / "analysis.toml"
    cfg_file.write_text("[compare]\nthreshold_deg = 12.0\n")
    cfg = load_config(cfg_file)
    assert cfg.digest() != AnalysisConfig().digest()
    n = len(extended.night.snapshot["sessions"])
    s = run(root, out, dask_address=dask_cluster, config=str(cfg_file))
    lib = load_library(root / "templates")
    assert s["analysis_version"].split("-")[:2] == [lib.version, cfg.digest()]
    assert s["analysed"] == n and s["loaded_sessions"] == n and s["analysis_failed"] == 0
    wh = out / "clinic.duckdb"
    assert count(wh, "SELECT DISTINCT analysis_version, library_version, config_digest FROM recognitions") == [
        (s["analysis_version"], lib.version, cfg.digest())
    ]
    assert count(wh, "SELECT DISTINCT json_extract(config, '$.compare.threshold_deg')::DOUBLE FROM recognitions") == [(12.0,)]
    assert count(wh, "SELECT count(DISTINCT session_id) FROM patient_progress WHERE config_digest = ?".replace("?", f"'{cfg.digest()}'"))[0][0] == n
    again = run(root, out, dask_address=dask_cluster, config=str(cfg_file))
    assert again["analysed"] == 0 and again["loaded_sessions"] == 0


def test_serve_without_server_says_how_to_start_one(tmp_path):
    env = subprocess_env(tmp_path)
    p = subprocess.run([sys.executable, "-m", "flows.cli", "serve"], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 2
    assert "scripts/prefect-server.sh" in p.stderr and "PREFECT_API_URL" in p.stderr


def test_nightly_options_default_from_settings(monkeypatch, tmp_path):
    from flows.cli import build_parser
    from flows.commands.nightly import flow_parameters

    monkeypatch.setenv("VTRAINER_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("VTRAINER_LAKE", str(tmp_path / "elsewhere"))
    monkeypatch.setenv("VTRAINER_WORKERS", "3")
    args = build_parser().parse_args(["nightly", "--paper", "--warehouse", str(tmp_path / "w.duckdb")])
    got = flow_parameters(args)
    assert got["inbox"] == str(tmp_path / "inbox") and got["templates"] == str(tmp_path / "templates")
    assert got["lake"] == str(tmp_path / "elsewhere") and got["warehouse"] == str(tmp_path / "w.duckdb")
    assert got["workers"] == 3 and got["model"] == "paper" and got["dask_address"] is None
