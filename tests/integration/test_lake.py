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
    # the stored quaternions ride on the Motion (not recomputed) and equal a recomputation
    assert "quaternions" in back._cache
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
    # NULL where the joint has no such channel; quaternions present for every joint
    leg = con.execute(f"select rot_x, rot_y, pos_x, qw from read_parquet('{lake}/frames/**/*.parquet') where joint='Leg' and frame=1").fetchone()
    assert leg[0] == -90 and leg[1] is None and leg[2] is None and leg[3] == pytest.approx(np.cos(np.radians(45)))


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
