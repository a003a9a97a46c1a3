"""Ingest into the Parquet lake: every real take, exact read-back, idempotence, mixed batches."""

from __future__ import annotations

import json
import os
import stat

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest

from flows.cli import main
from pipeline.bvh import read_bvh
from pipeline.lake import ingest_file, list_sessions, read_motion
from schemas import lake as schema
from tests.conftest import NO_SHARED, SHARED_BVH, manifest_rows
from tests.unit.test_bvh import SMALL

ROWS = manifest_rows()


@pytest.mark.skipif(not ROWS, reason=NO_SHARED)
@pytest.mark.parametrize("row", ROWS, ids=[r["path"] for r in ROWS] or None)
def test_every_real_file_ingests_with_manifest_counts(row, tmp_path):
    path = SHARED_BVH / row["path"]
    r = ingest_file(path, tmp_path)
    assert r.status == "ok", r.error
    assert (r.n_frames, r.n_joints) == (row["frames"], row["joints"])
    motion = read_bvh(path)
    assert motion.frame_time == pytest.approx(row["frame_time"], rel=1e-4)
    back = read_motion(tmp_path, r.session_id)
    assert back.skeleton.skeleton_id == motion.skeleton.skeleton_id
    np.testing.assert_allclose(back.values, motion.values, atol=1e-3, rtol=0)
    np.testing.assert_array_equal(back.values, motion.values)  # stored as parsed: exact
    # the lake keeps no quaternions (derived): the rebuilt Motion's equal the file's exactly
    assert "quaternions" not in back._cache
    np.testing.assert_array_equal(back.quaternions(), motion.quaternions())
    frames = pq.read_table(tmp_path / "frames" / f"{r.session_id}.parquet")
    assert frames.num_rows == row["frames"] * row["joints"]
    assert frames.schema.equals(schema.FRAMES, check_metadata=False)


def _write(tmp_path, name, text):
    p = tmp_path / "in" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def test_mixed_batch_stores_every_good_file_and_reports_json(tmp_path, capsys):
    good1 = _write(tmp_path, "a.bvh", SMALL)
    good2 = _write(tmp_path, "sub/b.bvh", SMALL.replace("-90\n", "-80\n"))
    _write(tmp_path, "sub/c.BVH", SMALL.replace("Frames: 2", "Frames: 9"))
    _write(tmp_path, "d.bvh", "garbage\n")
    _write(tmp_path, "ignored.txt", "not a bvh")
    lake = tmp_path / "lake"
    rc = main(["ingest", str(tmp_path / "in"), "--lake", str(lake), "--json"])
    out = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rc == 1
    assert len(out) == 4
    by = {os.path.basename(o["path"]): o for o in out}
    assert set(by) == {"a.bvh", "b.bvh", "c.BVH", "d.bvh"}
    assert by["a.bvh"]["status"] == "ok" and by["a.bvh"]["n_joints"] == 4 and by["a.bvh"]["n_frames"] == 2
    assert by["c.BVH"]["status"] == "failed" and "Frames: 9 declared" in by["c.BVH"]["error"]
    assert by["d.bvh"]["status"] == "failed" and "not a BVH file" in by["d.bvh"]["error"]
    assert set(out[0]) == {"path", "status", "session_id", "n_frames", "n_joints", "error"}
    assert len(list_sessions(lake)) == 2
    errors = duckdb.connect().execute(f"select source_path, error from read_parquet('{lake}/errors/**/*.parquet') order by 1").fetchall()
    assert sorted(os.path.basename(e[0]) for e in errors) == ["c.BVH", "d.bvh"]
    assert str(good1) in {o["path"] for o in out} and str(good2) in {o["path"] for o in out}


def test_same_bytes_twice_is_one_session_and_a_noop(tmp_path, capsys):
    a = _write(tmp_path, "a.bvh", SMALL)
    b = _write(tmp_path, "copy_of_a.bvh", SMALL)
    lake = tmp_path / "lake"
    r1 = ingest_file(a, lake)
    mtime = (lake / "frames" / f"{r1.session_id}.parquet").stat().st_mtime_ns
    r2 = ingest_file(b, lake)
    assert r1.session_id == r2.session_id and r1.new and not r2.new
    assert (lake / "frames" / f"{r1.session_id}.parquet").stat().st_mtime_ns == mtime
    assert main(["ingest", str(a), "--lake", str(lake)]) == 0
    assert "0 new, 1 already there" in capsys.readouterr().out


def test_duckdb_reads_every_dataset(tmp_path):
    lake = tmp_path / "lake"
    ingest_file(_write(tmp_path, "a.bvh", SMALL), lake)
    con = duckdb.connect()
    assert con.execute(f"select count(*) from read_parquet('{lake}/frames/**/*.parquet')").fetchone()[0] == 8
    assert con.execute(f"select n_joints from read_parquet('{lake}/sessions/**/*.parquet')").fetchone()[0] == 4
    rows = con.execute(f"select joint, parent_index, rotation_order from read_parquet('{lake}/skeletons/**/*.parquet') order by joint_index").fetchall()
    assert rows == [("Hips", -1, "ZYX"), ("Chest", 0, "XYZ"), ("Arm", 1, "YXZ"), ("Leg", 0, "X")]
    # NULL where the joint has no such channel
    leg = con.execute(f"select rot_x, rot_y, pos_x from read_parquet('{lake}/frames/**/*.parquet') where joint='Leg' and frame=1").fetchone()
    assert leg[0] == -90 and leg[1] is None and leg[2] is None


def test_lake_files_are_private_and_no_temp_files_left(tmp_path):
    lake = tmp_path / "lake"
    ingest_file(_write(tmp_path, "a.bvh", SMALL), lake)
    for p in lake.rglob("*"):
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode & 0o007 == 0, f"{p} is world-accessible ({oct(mode)})"
        assert ".tmp-" not in p.name


def test_killed_write_leaves_no_partial_session(tmp_path, monkeypatch):
    """A crash between the frames and the sessions write leaves the session uncommitted; a rerun completes it."""
    import pipeline.lake as lk

    lake = tmp_path / "lake"
    src = _write(tmp_path, "a.bvh", SMALL)
    real = lk.write_table_atomic
    calls = []

    def dying(table, path, **kw):
        calls.append(path)
        if "sessions" in str(path):
            raise SystemExit("killed")
        return real(table, path, **kw)

    monkeypatch.setattr(lk, "write_table_atomic", dying)
    with pytest.raises(SystemExit):
        lk.ingest_file(src, lake)
    assert list_sessions(lake) == []
    monkeypatch.setattr(lk, "write_table_atomic", real)
    r = lk.ingest_file(src, lake)
    assert r.new and list_sessions(lake) == [r.session_id]


# ------------------------------------------------------------------ issue 12


@pytest.mark.parametrize("frame_time", ["10000", "1e300", "1000"])
def test_a_frame_time_outside_the_physical_range_is_an_ingest_error(tmp_path, frame_time):
    """``Frame Time: 10000`` passed ingest, then took the whole night down in analysis."""
    p = _write(tmp_path, "slow.bvh", SMALL.replace("Frame Time: .0333333", f"Frame Time: {frame_time}"))
    lake = tmp_path / "lake"
    r = ingest_file(p, lake)
    assert r.status == "failed" and "outside the physical range 1 to 1000 fps" in r.error
    assert list_sessions(lake) == []
    errors = pq.read_table(next((lake / "errors").glob("*.parquet"))).to_pylist()
    assert errors[0]["source_path"] == str(p) and errors[0]["sha256"] is not None
    # the range is an ingest setting
    assert ingest_file(p, tmp_path / "lake2", fps_range=(1e-301, 1e6)).status == "ok"


def test_fifo_and_device_are_ingest_errors_not_hangs(tmp_path):
    fifo = tmp_path / "pipe.bvh"
    os.mkfifo(fifo)
    lake = tmp_path / "lake"
    r = ingest_file(fifo, lake)
    assert r.status == "failed" and "FIFO" in r.error
    r = ingest_file("/dev/zero", lake)
    assert r.status == "failed" and "character device" in r.error


def test_update_session_follows_the_file_and_keeps_its_history(tmp_path):
    """Moving a misfiled recording, or adding its sidecar later, was silently ignored."""
    import datetime as dt

    from pipeline.lake import read_history, read_session, update_session

    lake = tmp_path / "lake"
    old = _write(tmp_path, "p1/2025-03-04.bvh", SMALL)
    meta = {"patient_id": "p1", "recorded_on": dt.date(2025, 3, 4), "prescribed_exercise": None, "notes": None}
    sid = ingest_file(old, lake, meta=meta).session_id
    assert [h["change"] for h in read_history(lake, sid)] == ["ingested"]
    assert update_session(lake, sid, source_path=str(old), meta=meta) is None  # nothing changed
    new = str(tmp_path / "in" / "p2" / "2025-03-05.bvh")
    moved = {**meta, "patient_id": "p2", "recorded_on": dt.date(2025, 3, 5)}
    assert update_session(lake, sid, source_path=new, meta=moved) == "moved"
    with_sidecar = {**moved, "notes": "left knee", "prescribed_exercise": "squat"}
    assert update_session(lake, sid, source_path=new, meta=with_sidecar) == "metadata"
    row = read_session(lake, sid)
    assert (row["source_path"], row["patient_id"], row["recorded_on"], row["notes"]) == (new, "p2", dt.date(2025, 3, 5), "left knee")
    hist = read_history(lake, sid)
    assert [(h["change"], h["patient_id"], h["source_path"]) for h in hist] == [
        ("ingested", "p1", str(old)), ("moved", "p2", new), ("metadata", "p2", new)]
    assert read_motion(lake, sid).n_frames == 2  # the recording itself is untouched


def test_update_session_of_a_lake_without_history_starts_one(tmp_path):
    import datetime as dt

    from pipeline.lake import read_history, update_session

    lake = tmp_path / "lake"
    sid = ingest_file(_write(tmp_path, "a.bvh", SMALL), lake).session_id
    (lake / "history" / f"{sid}.parquet").unlink()  # as a lake of the previous release
    meta = {"patient_id": "p9", "recorded_on": dt.date(2025, 1, 2), "prescribed_exercise": None, "notes": None}
    assert update_session(lake, sid, source_path="/inbox/p9/2025-01-02.bvh", meta=meta) == "moved"
    assert [h["change"] for h in read_history(lake, sid)] == ["ingested", "moved"]


def test_write_analysis_error_records_the_version_parts(tmp_path):
    from pipeline.errors import ParameterError
    from pipeline.lake import analysis_error_path, write_analysis_error

    p = write_analysis_error(tmp_path, session_id="0123456789abcdef", analysis_version="abcdef123456-1234abcd-89abcdef",
                             model="default", kind="error", error="LibraryError: no joint\nin common",
                             memory_budget_mb=4096, time_budget_s=1800.0)  # fmt: skip
    assert p == analysis_error_path(tmp_path, "abcdef123456-1234abcd-89abcdef", "0123456789abcdef")
    row = pq.read_table(p).to_pylist()[0]
    assert (row["library_version"], row["config_digest"], row["code_version"]) == ("abcdef123456", "1234abcd", "89abcdef")
    assert row["error"] == "LibraryError: no joint in common" and row["kind"] == "error"
    with pytest.raises(ParameterError, match="kind"):
        write_analysis_error(tmp_path, session_id="0123456789abcdef", analysis_version="a-b-c", model="default",
                             kind="bad", error="x")  # fmt: skip
