"""Integration tests of the warehouse: a fabricated Parquet lake loaded into DuckDB.

The lake is written with pyarrow using exactly ``schemas.lake``; expectations are
computed from those files with pandas, independently of DuckDB.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from flows.cli import main
from pipeline.deviations import deviation_summary as pipeline_deviation_summary
from schemas import lake
from schemas.warehouse import (
    TABLE_SOURCES,
    WAREHOUSE_TABLES,
    duckdb_type,
    table_columns,
)
from tests.snapshots import assert_same, snapshot
from tests.unit.reference import deviation_summary_ref
from warehouse import (
    LoadError,
    QueryError,
    ReadOnlyError,
    WarehouseError,
    WarehouseNotFoundError,
    connect_readonly,
    init_warehouse,
    load_batch,
    load_errors,
    progress,
    run_sql,
)

REPO = Path(__file__).resolve().parents[2]
LIB1, LIB2 = "2024.1", "2024.2"
KEY_JOINTS = {  # exercise -> (skeleton joint, anatomical name, measure)
    "elbow_flexion": [
        ("LeftForeArm", "left elbow", "flexion"),
        ("RightForeArm", "right elbow", "flexion"),
    ],
    "squat": [("LeftLeg", "left knee", "flexion"), ("RightLeg", "right knee", "flexion")],
}
OTHER_JOINTS = [("Hips", None), ("Spine", "spine")]
T0 = dt.datetime(2025, 1, 1, 3, 0, tzinfo=dt.UTC)


# ------------------------------------------------------------------ the fabricated lake


def _sid(name: str) -> str:
    return hashlib.sha256(name.encode()).hexdigest()[:16]


def _this_monday() -> dt.date:
    today = duckdb.sql("SELECT current_date").fetchall()[0][0]  # the clock DuckDB's SQL uses
    return today - dt.timedelta(days=today.weekday())


def _write(root: Path, folder: str, name: str, rows: list[dict], schema: pa.Schema) -> Path:
    path = root / folder / f"{name}.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pylist(rows, schema=schema)
    assert table.schema.equals(schema)
    tmp = path.with_suffix(".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def write_session(root: Path, spec: dict) -> None:
    """Write one session's ingest row and, unless ``spec['analysed']`` is False, its results."""
    sid, n = spec["session_id"], spec["n_frames"]
    _write(
        root,
        "sessions",
        sid,
        [
            {
                "session_id": sid,
                "source_path": f"inbox/{spec['patient_id'] or 'plain'}/{sid}.bvh",
                "sha256": sid + "0" * 48,
                "n_frames": n,
                "frame_time": 1 / 30,
                "fps": 30.0,
                "duration_s": n / 30,
                "n_joints": 4,
                "n_channels": 15,
                "skeleton_id": "s" * 64,
                "n_bytes": 1000 + n,
                "patient_id": spec["patient_id"],
                "recorded_on": spec["recorded_on"],
                "prescribed_exercise": spec["prescribed"],
                "notes": spec.get("notes"),
                "ingested_at": T0,
            }
        ],
        lake.SESSIONS,
    )
    if not spec.get("analysed", True):
        return
    write_results(root, spec, spec.get("analysis_version", LIB1))


def write_results(root: Path, spec: dict, version: str) -> None:
    sid, n, ex = spec["session_id"], spec["n_frames"], spec["exercise"]
    rng = np.random.default_rng(int(sid, 16) % 2**32 + spec.get("seed", 0))
    res = f"results/{{}}/{version}"
    cand = ex or spec["prescribed"]
    recognition = {
        "session_id": sid,
        "analysis_version": version,
        "library_version": version.split("-")[0],
        "config_digest": "0123abcd",
        "code_version": "89ab4567",
        "config": '{"model":"default"}',
        "exercise": ex,
        "best_candidate": cand,
        "score": float(rng.uniform(0, 1)),
        "margin": 0.2,
        "coverage": float(rng.uniform(0.5, 1)),
        "confident_share": 0.8,
        "cost_per_frame": 12.0,
        "start_frame": 0,
        "end_frame": n - 1,
        "n_segments": 1,
        "reason": "accepted" if ex else "coverage below 0.5",
        "model": "default",
        "decided_at": spec.get("decided_at", T0),
    }
    _write(
        root,
        res.format("recognition_scores"),
        sid,
        [
            {
                "session_id": sid,
                "analysis_version": version,
                "exercise": e,
                "score": float(rng.uniform()),
                "coverage": 0.5,
                "confident_share": 0.5,
                "path_share": 0.5,
                "cost_per_frame": 10.0,
            }
            for e in KEY_JOINTS
        ],
        lake.RECOGNITION_SCORES,
    )
    unsure = rng.uniform(size=n) < 0.25
    confidence = rng.uniform(0.1, 5, size=n)
    confidence[0] = math.inf  # a frame with zero state variance
    _write(
        root,
        res.format("frame_paths"),
        sid,
        [
            {
                "session_id": sid,
                "analysis_version": version,
                "segment": 0,
                "frame": f,
                "time_s": f / 30,
                "exercise": ex,
                "template_frame": f // 2,
                "filtered_template_frame": f // 2,
                "dtw_template_frame": f // 2,
                "confidence": float(confidence[f]),
                "max_probability": 0.5,
                "difference": float(rng.uniform(0, 30)),
                "unsure": bool(unsure[f]),
            }
            for f in range(n)
        ],
        lake.FRAME_PATHS,
    )
    # what the analysis stores of the path beside it (pipeline.analysis)
    recognition["path_mean_confidence"] = float(confidence[np.isfinite(confidence)].mean())
    recognition["path_unsure_share"] = float(unsure.mean())
    # one exercise, one segment: the whole recording (a routine's segments: test_routines)
    segment = {
        "session_id": sid, "analysis_version": version, "segment": 0, "start_frame": 0, "end_frame": n - 1,
        "span_start_frame": 0, "span_end_frame": n - 1, "start_s": 0.0, "end_s": n / 30, "exercise": ex,
        "best_candidate": cand, "template": ex, "n_repetitions": spec["n_reps"] if ex else None, "n_bouts": 1,
        "score": recognition["score"], "distance_ratio": 0.5, "coverage": recognition["coverage"],
        "mean_confidence": recognition["path_mean_confidence"], "unsure_share": recognition["path_unsure_share"],
        "structure": "moves both arms, stays in place", "reason": recognition["reason"],
    }  # fmt: skip
    _write(root, res.format("session_segments"), sid, [segment], lake.SESSION_SEGMENTS)
    _write(root, res.format("recognitions"), sid, [recognition], lake.RECOGNITIONS)
    joints = [(j, a) for j, a, _ in KEY_JOINTS.get(cand, [])] + OTHER_JOINTS
    _write(
        root,
        res.format("joint_deviations"),
        sid,
        [
            {
                "session_id": sid,
                "analysis_version": version,
                "segment": 0,
                "frame": f,
                "template_frame": f // 2,
                "joint": j,
                "anatomical": a,
                "dx": 1.0,
                "dy": None,
                "dz": -1.0,
                "angle_deg": float(rng.uniform(0, 40)),
                "flexion_deg": None,
                "unsure": bool(unsure[f]),
            }
            for f in range(n)
            for j, a in joints
        ],
        lake.JOINT_DEVIATIONS,
    )
    dev = pq.read_table(root / res.format("joint_deviations") / f"{sid}.parquet").to_pandas()
    summary = pipeline_deviation_summary(dev).assign(session_id=sid, analysis_version=version, segment=np.int32(0))
    summary = pa.Table.from_pandas(summary, schema=lake.JOINT_DEVIATION_SUMMARY, preserve_index=False)
    _write(root, res.format("joint_deviation_summary"), sid, summary.to_pylist(), lake.JOINT_DEVIATION_SUMMARY)
    if ex is None:
        return  # nothing to measure or say: no ROM or feedback files at all
    rom = []
    for rep in range(spec["n_reps"]):
        for k, (j, a, m) in enumerate(KEY_JOINTS[ex]):
            session_peak = spec["rom"] + 5 * k + float(rng.uniform(-2, 2))  # from neutral
            rom.append(
                {
                    "session_id": sid,
                    "analysis_version": version,
                    "segment": 0,
                    "exercise": ex,
                    "repetition": rep,
                    "frame_start": rep * 10,
                    "frame_end": rep * 10 + 9,
                    "joint": j,
                    "anatomical": a,
                    "measure": m,
                    "template_neutral_deg": 5.0,
                    "session_neutral_deg": 5.0 + k,
                    "template_peak_deg": 90.0 + 5 * k,
                    "session_peak_deg": session_peak,
                    "template_range_deg": 90.0 + 5 * k,
                    "session_range_deg": session_peak - float(rng.uniform(0, 3)),  # bottom short of neutral
                    "deficit_deg": 90.0 + 5 * k - session_peak,
                }
            )
    _write(root, res.format("range_of_motion"), sid, rom, lake.RANGE_OF_MOTION)
    _write(
        root,
        res.format("feedback"),
        sid,
        [
            {
                "session_id": sid,
                "analysis_version": version,
                "segment": 0,
                "frame_start": 10 * i,
                "frame_end": 10 * i + 9,
                "joint": KEY_JOINTS[ex][0][1],
                "skeleton_joint": KEY_JOINTS[ex][0][0],
                "degrees": 10.0 + i,
                "threshold_deg": 10.0,
                "text": f"Bend your {KEY_JOINTS[ex][0][1]} {10 + i} degrees more",
                "kind": "range",
            }
            for i in range(spec["n_feedback"])
        ],
        lake.FEEDBACK,
    )


def _specs() -> list[dict]:
    monday = _this_monday()
    w = [monday - dt.timedelta(days=14), monday - dt.timedelta(days=7), monday]
    rows = [
        # patient, recorded_on, prescribed, recognised, rom, repetitions, messages
        ("P001", w[0] + dt.timedelta(days=1), "elbow_flexion", "elbow_flexion", 60.0, 2, 2),
        ("P001", w[1] + dt.timedelta(days=2), "elbow_flexion", "elbow_flexion", 66.0, 3, 1),
        ("P001", w[1] + dt.timedelta(days=4), "elbow_flexion", "elbow_flexion", 70.0, 2, 1),
        ("P001", w[2], "elbow_flexion", "elbow_flexion", 78.0, 2, 0),
        ("P001", w[2], "elbow_flexion", None, None, 0, 0),  # rejected this week
        ("P002", w[0] + dt.timedelta(days=3), "squat", "squat", 85.0, 2, 1),
        ("P002", w[1] + dt.timedelta(days=3), "squat", "squat", 75.0, 2, 3),
        ("P002", w[2], "squat", "squat", 0, 0, 0),  # recorded this week, not analysed yet
        (None, None, None, "squat", 50.0, 1, 1),  # a plain ingest, no patient
    ]
    specs = []
    for i, (patient, day, prescribed, ex, rom, n_reps, n_fb) in enumerate(rows):
        specs.append(
            {
                "session_id": _sid(f"session-{i}"),
                "patient_id": patient,
                "recorded_on": day,
                "prescribed": prescribed,
                "exercise": ex,
                "rom": rom,
                "n_reps": n_reps,
                "n_feedback": n_fb,
                "n_frames": 12 + 3 * i,
                "analysed": i != 7,
                "decided_at": T0 + dt.timedelta(hours=i),
            }
        )
    return specs


def build_lake(root: Path) -> Path:
    """Fabricate the lake: nine sessions of two patients over three weeks, two errors."""
    specs = _specs()
    for spec in specs:
        write_session(root, spec)
    _write(
        root,
        "errors",
        "e1",
        [
            {
                "source_path": "inbox/P001/broken.bvh",
                "sha256": "ab" * 32,
                "error": "line 3: expected ROOT",
                "seen_at": T0,
            }
        ],
        lake.ERRORS,
    )
    _write(
        root,
        "errors",
        "e2",
        [
            {
                "source_path": "inbox/P002/empty.bvh",
                "sha256": None,
                "error": "cannot read file",
                "seen_at": T0,
            }
        ],
        lake.ERRORS,
    )
    return root


@pytest.fixture(scope="module")
def base_lake(tmp_path_factory) -> Path:
    return build_lake(tmp_path_factory.mktemp("base") / "lake")


@pytest.fixture(scope="module")
def base_warehouse(base_lake) -> Path:
    path = base_lake.parent / "wh" / "clinic.duckdb"
    load_batch(path, base_lake, [s["session_id"] for s in _specs()], analysis_version=LIB1)
    load_errors(path, base_lake)  # as the night loads them: once, after its batches
    return path


@pytest.fixture
def lake_root(tmp_path, base_lake) -> Path:
    """A private copy of the lake, free to change."""
    return Path(shutil.copytree(base_lake, tmp_path / "lake"))


@pytest.fixture
def specs() -> list[dict]:
    return _specs()


@pytest.fixture
def ids(specs) -> list[str]:
    return [s["session_id"] for s in specs]


@pytest.fixture
def loaded(tmp_path, lake_root, base_warehouse) -> Path:
    """A private copy of the warehouse loaded from the lake (a closed DuckDB file copies)."""
    path = tmp_path / "wh" / "clinic.duckdb"
    path.parent.mkdir()
    shutil.copy2(base_warehouse, path)
    return path


def read_lake(root: Path, dataset: str, version: str = LIB1) -> pd.DataFrame:
    if dataset == "joint_deviation_summary":
        return deviation_summary_ref(read_lake(root, "joint_deviations", version))
    folder = root / ("sessions" if dataset == "sessions" else f"results/{dataset}/{version}")
    files = sorted(folder.glob("*.parquet"))
    return pd.concat([pq.read_table(f).to_pandas() for f in files], ignore_index=True)


# ------------------------------------------------------------------ schema twin


def test_warehouse_schema_is_the_lake_schema_in_duckdb(tmp_path, loaded):
    # duckdb_type agrees with DuckDB's own reading of Parquet written with each lake schema
    for table in WAREHOUSE_TABLES:
        schema = TABLE_SOURCES[table]
        f = tmp_path / f"empty_{table}.parquet"
        pq.write_table(schema.empty_table(), f)
        described = duckdb.sql(f"DESCRIBE SELECT * FROM read_parquet('{f}')").fetchall()
        assert [(r[0], r[1]) for r in described] == [(c.name, c.type) for c in table_columns(table)]
    # and the hand-written DDL agrees with schemas.warehouse, nullability included
    con = connect_readonly(loaded)
    try:
        for table, columns in WAREHOUSE_TABLES.items():
            got = con.execute(
                "SELECT column_name, data_type, is_nullable = 'YES' FROM information_schema.columns "
                "WHERE table_name = ? ORDER BY ordinal_position",
                [table],
            ).fetchall()
            assert got[: len(columns)] == [tuple(c) for c in columns], table
        kinds = dict(con.execute("SELECT table_name, table_type FROM information_schema.tables").fetchall())
        assert {t for t in WAREHOUSE_TABLES if kinds[t] != "BASE TABLE"} == set()  # per-frame ones too
    finally:
        con.close()


def test_duckdb_type_rejects_unknown_types():
    assert duckdb_type(pa.list_(pa.string())) == "VARCHAR[]"  # sessions.prescribed_exercises
    with pytest.raises(TypeError, match="no DuckDB twin"):
        duckdb_type(pa.struct([("a", pa.int32())]))


# ------------------------------------------------------------------ loading


def test_row_counts_match_the_lake(loaded, lake_root, specs):
    counts = run_sql(
        loaded,
        "SELECT " + ", ".join(f"(SELECT count(*) FROM {t}) AS {t}" for t in WAREHOUSE_TABLES),
    )
    for table in WAREHOUSE_TABLES:
        if table == "sessions":
            expected = len(specs)
        elif table == "ingest_errors":
            expected = 2
        elif table in ("session_history", "analysis_errors", "current_analysis"):
            expected = 0  # the fabricated lake has neither; no night has run
        else:
            expected = len(read_lake(lake_root, table))
        assert counts.loc[0, table] == expected, table
    assert counts.loc[0, "recognitions"] == len(specs) - 1  # one session not analysed


def _same(a, b) -> bool:
    return (pd.isna(a) and pd.isna(b)) or a == b


def test_patient_progress_matches_pandas(loaded, lake_root, specs):
    got = run_sql(loaded, "SELECT * FROM patient_progress ORDER BY session_id").set_index(
        "session_id"
    )
    assert len(got) == len(specs) and got.index.is_unique

    sessions = read_lake(lake_root, "sessions").set_index("session_id")
    rec = read_lake(lake_root, "recognitions").set_index("session_id")
    paths = read_lake(lake_root, "frame_paths")
    dev = read_lake(lake_root, "joint_deviations")
    rom = read_lake(lake_root, "range_of_motion")
    fb = read_lake(lake_root, "feedback")
    for sid, row in got.iterrows():
        s = sessions.loc[sid]
        assert _same(row["patient_id"], s["patient_id"])
        assert row["n_frames"] == s["n_frames"]
        if pd.isna(s["recorded_on"]):
            assert pd.isna(row["week"])
        else:
            day = s["recorded_on"]
            assert row["recorded_on"].date() == day
            assert row["week"].date() == day - dt.timedelta(days=day.weekday())
            assert row["week"].date().weekday() == 0
        if sid not in rec.index:
            assert pd.isna(row["exercise"]) and pd.isna(row["coverage"]) and row["n_feedback"] == 0
            continue
        r = rec.loc[sid]
        assert _same(row["exercise"], r["exercise"])
        assert row["coverage"] == pytest.approx(r["coverage"])
        p = paths[paths.session_id == sid]
        conf = p.confidence[np.isfinite(p.confidence)]
        assert row["mean_confidence"] == pytest.approx(conf.mean())
        assert row["unsure_share"] == pytest.approx(p.unsure.mean())
        d = dev[(dev.session_id == sid) & ~dev.unsure]
        assert row["mean_deviation_deg"] == pytest.approx(d.angle_deg.mean())
        assert row["n_feedback"] == (fb.session_id == sid).sum()
        ro = rom[(rom.session_id == sid) & (rom.exercise == r["exercise"])]
        if ro.empty:
            assert pd.isna(row["mean_session_peak_deg"]) and pd.isna(row["mean_deficit_deg"])
        else:
            cols = ["session_peak_deg", "template_peak_deg", "session_range_deg", "template_range_deg"]
            per_joint = ro.groupby("joint")[[*cols, "deficit_deg"]].mean()
            for col in cols:
                assert row[f"mean_{col}"] == pytest.approx(per_joint[col].mean()), col
            assert row["mean_deficit_deg"] == pytest.approx(per_joint.deficit_deg.mean())
            assert row["n_repetitions"] == ro.repetition.nunique()
            assert row["n_key_joints"] == ro.joint.nunique()


#: the per-joint means of range_of_motion_progress: the peaks from neutral and the deficit
#: (the range of motion), the neutral poses, and each repetition's sweep (peak minus bottom)
ROM_MEANS = (
    "session_peak_deg", "template_peak_deg", "deficit_deg", "session_neutral_deg",
    "template_neutral_deg", "session_range_deg", "template_range_deg",
)


def test_range_of_motion_progress_per_joint(loaded, lake_root):
    got = run_sql(loaded, "SELECT * FROM range_of_motion_progress ORDER BY session_id, anatomical")
    rom = read_lake(lake_root, "range_of_motion")
    expected = (
        rom.groupby(["session_id", "anatomical"])[list(ROM_MEANS)]
        .mean()
        .reset_index()
        .sort_values(["session_id", "anatomical"], ignore_index=True)
    )
    assert len(got) == len(expected)
    for col in ROM_MEANS:
        np.testing.assert_allclose(got[col], expected[col], err_msg=col)
    best = rom.groupby(["session_id", "anatomical"])["session_peak_deg"].max().reset_index()
    best = best.sort_values(["session_id", "anatomical"], ignore_index=True)
    np.testing.assert_allclose(got["best_session_peak_deg"], best["session_peak_deg"])
    assert list(got.session_id) == list(expected.session_id)
    assert {"patient_id", "exercise", "recorded_on", "anatomical"} <= set(got.columns)


def test_loading_twice_changes_nothing(loaded, lake_root, ids):
    before = snapshot(loaded)
    result = load_batch(loaded, lake_root, ids, analysis_version=LIB1)
    assert_same(before, snapshot(loaded))
    assert len(result.analysed) == len(ids) - 1 and len(result.not_analysed) == 1
    assert result.kept_newer == ()


def test_reload_replaces_only_that_session(loaded, lake_root, specs):
    before = snapshot(loaded)
    spec = dict(specs[1], n_frames=40, rom=71.0, n_reps=4, n_feedback=5, seed=7)
    write_session(lake_root, spec)
    sid = spec["session_id"]
    load_batch(loaded, lake_root, [sid], analysis_version=LIB1)
    after = snapshot(loaded)
    for table in WAREHOUSE_TABLES:
        if table in ("ingest_errors", "session_history", "analysis_errors", "current_analysis"):
            continue
        old, new = before[table], after[table]
        pd.testing.assert_frame_equal(
            old[old.session_id != sid].reset_index(drop=True),
            new[new.session_id != sid].reset_index(drop=True),
            obj=table,
        )
        if table in ("sessions", "recognitions"):
            assert (new.session_id == sid).sum() == 1
        else:
            lake_rows = read_lake(lake_root, table)
            assert (new.session_id == sid).sum() == (lake_rows.session_id == sid).sum(), table
    assert after["sessions"].set_index("session_id").loc[sid, "n_frames"] == 40
    assert (after["frame_paths"].session_id == sid).sum() == 40


def test_newer_analysis_version_replaces_the_recognition(loaded, lake_root, specs):
    spec = dict(specs[2], exercise="squat", rom=40.0, decided_at=T0 + dt.timedelta(days=30), seed=3)
    sid = spec["session_id"]
    write_results(lake_root, spec, LIB2)
    result = load_batch(loaded, lake_root, [sid], analysis_version=LIB2)
    assert result.analysed == (sid,)
    rec = run_sql(
        loaded, "SELECT analysis_version, exercise FROM recognitions WHERE session_id = ?", [sid]
    )
    assert rec.to_dict("records") == [{"analysis_version": LIB2, "exercise": "squat"}]
    versions = run_sql(
        loaded,
        "SELECT DISTINCT analysis_version FROM frame_paths WHERE session_id = $s "
        "UNION SELECT DISTINCT analysis_version FROM range_of_motion WHERE session_id = $s",
        {"s": sid},
    )
    assert versions.analysis_version.tolist() == [LIB2]  # no table mixes two analyses
    assert progress(loaded, "P001", exercise="squat").session_id.tolist() == [sid]

    # the older version, loaded again, does not take over
    before = snapshot(loaded)
    result = load_batch(loaded, lake_root, [sid], analysis_version=LIB1)
    assert result.kept_newer == (sid,) and result.analysed == ()
    assert_same(before, snapshot(loaded))


def test_ingest_errors_upsert_by_source_and_sha(loaded, lake_root):
    later = T0 + dt.timedelta(days=1)
    _write(
        lake_root,
        "errors",
        "e3",
        [
            {
                "source_path": "inbox/P002/empty.bvh",
                "sha256": None,
                "error": "still unreadable",
                "seen_at": later,
            }
        ],
        lake.ERRORS,
    )
    assert load_errors(loaded, lake_root) == 2
    assert load_errors(loaded, lake_root) == 2
    got = run_sql(loaded, "SELECT error, seen_at FROM ingest_errors WHERE sha256 IS NULL")
    assert got.error.tolist() == ["still unreadable"]
    assert got.seen_at[0] == pd.Timestamp(later)


def test_bad_session_ids_are_rejected(tmp_path, lake_root, ids):
    path = tmp_path / "clinic.duckdb"
    for bad in [
        "../x",
        "a'; DROP TABLE sessions; --",
        ids[0].upper(),
        ids[0] + "\n",
        ids[0][:15],
        12345,
    ]:
        with pytest.raises(ValueError, match=re.escape(repr(bad))):
            load_batch(path, lake_root, [ids[0], bad], analysis_version=LIB1)
    for bad in ["../x", "..", ".", "a/b", ""]:
        with pytest.raises(ValueError, match=re.escape(f"analysis_version={bad!r}")):
            load_batch(path, lake_root, ids, analysis_version=bad)
    assert not path.exists()  # rejected before anything was opened


def test_lake_inconsistencies_change_nothing(loaded, lake_root, ids):
    before = snapshot(loaded)
    with pytest.raises(LoadError, match="has no file"):
        load_batch(loaded, lake_root, [ids[0], "0123456789abcdef"], analysis_version=LIB1)
    # a file named for one session holding another's rows
    src = lake_root / f"results/feedback/{LIB1}/{ids[0]}.parquet"
    src.write_bytes((lake_root / f"results/feedback/{LIB1}/{ids[1]}.parquet").read_bytes())
    with pytest.raises(LoadError, match=f"session_id='{ids[1]}'"):
        load_batch(loaded, lake_root, ids[:2], analysis_version=LIB1)
    assert_same(before, snapshot(loaded))


def _rewrite(path: Path, change=None, *, statistics: bool = True) -> None:
    table = pq.read_table(path)
    if change is not None:
        table = change(table)
    pq.write_table(table, path, write_statistics=statistics)


@pytest.mark.parametrize("statistics", [True, False])
def test_wrong_rows_are_found_from_the_footers_or_row_by_row(loaded, lake_root, ids, statistics):
    """The loader checks a file's session and version from its row groups' statistics; where a
    writer left none it reads the rows: a wrong file is refused either way, a right one loads."""
    import pyarrow as pa

    before = snapshot(loaded)

    def setter(name, value):
        return lambda t: t.set_column(t.schema.get_field_index(name), name, pa.array([value] * len(t), t.schema.field(name).type))

    cases = [
        (f"results/joint_deviations/{LIB1}/{ids[0]}.parquet", setter("session_id", ids[1]), f"session_id='{ids[1]}'"),
        (f"results/frame_paths/{LIB1}/{ids[0]}.parquet", setter("analysis_version", LIB2), f"analysis_version='{LIB2}'"),
        (f"sessions/{ids[0]}.parquet", setter("session_id", ids[1]), f"session_id='{ids[1]}'"),
    ]
    for rel, change, message in cases:
        path = lake_root / rel
        good = path.read_bytes()
        _rewrite(path, change, statistics=statistics)
        with pytest.raises(LoadError, match=re.escape(message)):
            load_batch(loaded, lake_root, ids[:2], analysis_version=LIB1)
        assert_same(before, snapshot(loaded))
        path.write_bytes(good)
        _rewrite(path, statistics=statistics)  # the same rows, with or without statistics: loads
    load_batch(loaded, lake_root, ids, analysis_version=LIB1)
    assert_same(before, snapshot(loaded))


def test_file_permissions(tmp_path, lake_root, ids):
    path = tmp_path / "new" / "dir" / "clinic.duckdb"
    init_warehouse(path)
    assert path.stat().st_mode & 0o777 == 0o660
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o770
    assert (tmp_path / "new" / "dir").stat().st_mode & 0o777 == 0o770
    init_warehouse(path)  # idempotent
    load_batch(path, lake_root, ids, analysis_version=LIB1)
    assert path.stat().st_mode & 0o777 == 0o660

    other = tmp_path / "private.duckdb"
    load_batch(other, lake_root, ids[:1], analysis_version=LIB1, mode=0o600)
    assert other.stat().st_mode & 0o777 == 0o600
    nested = tmp_path / "team" / "clinic.duckdb"
    load_batch(nested, lake_root, ids[:1], analysis_version=LIB1, mode=0o640, dir_mode=0o750)
    assert nested.stat().st_mode & 0o777 == 0o640
    assert nested.parent.stat().st_mode & 0o777 == 0o750


def test_write_ahead_log_left_by_the_writer_gets_the_file_mode(tmp_path, lake_root, ids, monkeypatch):
    """DuckDB creates ``.wal`` with the umask's mode; one the writer leaves behind is chmod-ed."""
    connect = duckdb.connect

    def no_checkpoint(*args, **kw):  # keep the log after close, as a skipped checkpoint would
        con = connect(*args, **kw)
        con.execute("PRAGMA disable_checkpoint_on_shutdown")
        con.execute("SET wal_autocheckpoint = '1GB'")
        return con

    path = tmp_path / "clinic.duckdb"
    wal = tmp_path / "clinic.duckdb.wal"
    monkeypatch.setattr(duckdb, "connect", no_checkpoint)
    old = os.umask(0o022)
    try:
        load_batch(path, lake_root, ids[:1], analysis_version=LIB1)
    finally:
        os.umask(old)
    assert wal.is_file(), "the test needs DuckDB to leave its log"
    assert path.stat().st_mode & 0o777 == 0o660 and wal.stat().st_mode & 0o777 == 0o660
    monkeypatch.undo()
    assert run_sql(path, "SELECT count(*) AS n FROM sessions")["n"].tolist() == [1]


# ------------------------------------------------------------------ reading


def test_readonly_connection_refuses_changes(loaded):
    con = connect_readonly(loaded)
    try:
        for sql in [
            "INSERT INTO sessions (session_id) VALUES ('x')",
            "DROP TABLE sessions",
            "DELETE FROM feedback",
        ]:
            with pytest.raises(duckdb.Error, match="read-only"):
                con.execute(sql)
    finally:
        con.close()
    with pytest.raises(ReadOnlyError, match="read-only"):
        run_sql(loaded, "DROP TABLE sessions")
    with pytest.raises(ReadOnlyError, match="read-only"):
        run_sql(loaded, "INSERT INTO ingest_errors VALUES ('x', NULL, 'e', now())")
    with pytest.raises(ReadOnlyError, match="COPY statement"):
        run_sql(loaded, f"COPY sessions TO '{loaded.parent / 'leak.csv'}'")
    assert not (loaded.parent / "leak.csv").exists()
    with pytest.raises(QueryError, match="no_such_table"):
        run_sql(loaded, "SELECT * FROM no_such_table")
    assert run_sql(loaded, "SELECT count(*) AS n FROM sessions").n[0] == 9


def test_readers_read_the_warehouse_and_nothing_else(loaded, lake_root, specs):
    sid = specs[0]["session_id"]
    got = run_sql(loaded, "SELECT count(*) AS n FROM joint_deviations WHERE session_id = ?", [sid]).n[0]
    lake_dev = read_lake(lake_root, "joint_deviations")
    assert got == (lake_dev.session_id == sid).sum() > 0
    for sql in [
        f"COPY sessions TO '{loaded.parent / 'leak.parquet'}'",
        f"EXPORT DATABASE '{loaded.parent / 'export'}'",
        f"ATTACH '{loaded.parent / 'other.duckdb'}'",
        "SELECT 1; COPY sessions TO 'leak.csv'",
    ]:
        with pytest.raises(ReadOnlyError, match="statement"):
            run_sql(loaded, sql)
    assert sorted(p.name for p in loaded.parent.iterdir()) == [loaded.name]
    # other files, the lake's own included, stay out of reach, however they are spelled
    lake_file = next((lake_root / "sessions").glob("*.parquet"))
    for sql in [
        f"SELECT * FROM read_parquet('{lake_file}')",
        f"SELECT * FROM read_parquet('{loaded.parent}/../lake/sessions/*.parquet')",
        "SELECT * FROM read_csv('/etc/passwd')",
    ]:
        with pytest.raises(ReadOnlyError, match="only the warehouse"):
            run_sql(loaded, sql)
    con = connect_readonly(loaded)
    try:
        for sql in ["SET enable_external_access = true", "SET allowed_directories = ['/']",
                    "SET file_search_path = '/'"]:  # fmt: skip
            with pytest.raises(duckdb.Error, match="locked"):
                con.execute(sql)
    finally:
        con.close()


def _plain_counts(path: Path) -> dict[str, int]:
    """Rows of every table and view, as a plain DuckDB client sees them: opened read-only from
    the current folder with nothing set first."""
    con = duckdb.connect(str(path), read_only=True)
    try:
        names = [r[0] for r in con.execute("SELECT table_name FROM information_schema.tables").fetchall()]
        return {n: con.execute(f'SELECT count(*) FROM "{n}"').fetchone()[0] for n in names}
    finally:
        con.close()


def test_any_duckdb_client_reads_every_table_from_anywhere_also_after_a_move(tmp_path, loaded, lake_root, monkeypatch):
    """Issue 21: every table and view answers a plain ``duckdb.connect(path, read_only=True)``
    from another working folder, and again after the warehouse is moved, with the lake's rows."""
    elsewhere = tmp_path / "notebooks"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    counts = _plain_counts(loaded)
    assert set(WAREHOUSE_TABLES) <= set(counts) and {"patient_progress", "analysis_backlog"} <= set(counts)
    for table in ("sessions", "frame_paths", "joint_deviations", "recognition_scores", "range_of_motion", "feedback"):
        assert counts[table] == len(read_lake(lake_root, table)) > 0, table
    moved = tmp_path / "backup" / "copy.duckdb"
    moved.parent.mkdir()
    os.replace(loaded, moved)
    shutil.rmtree(lake_root)  # nothing outside the file is read
    assert _plain_counts(moved) == counts


def test_per_frame_tables_use_duckdb_compression(loaded):
    """The per-frame rows are DuckDB's own columns: names dictionary- or run-length-encoded,
    float32 deviations compressed, not stored plain."""
    con = duckdb.connect(str(loaded), read_only=True)
    try:
        rows = con.execute(
            "SELECT column_name, list(DISTINCT compression) FROM pragma_storage_info('joint_deviations') "
            "WHERE segment_type NOT IN ('VALIDITY') GROUP BY ALL"
        ).fetchall()
    finally:
        con.close()
    kinds = {column: set(methods) for column, methods in rows}
    for column in ("session_id", "analysis_version", "joint", "dx", "angle_deg"):
        assert "Uncompressed" not in kinds[column], (column, kinds[column])


def test_summary_is_the_per_joint_reference(loaded, lake_root):
    got = run_sql(loaded, "SELECT * FROM joint_deviation_summary ORDER BY session_id, segment, joint")
    want = read_lake(lake_root, "joint_deviation_summary").sort_values(["session_id", "segment", "joint"], ignore_index=True)
    pd.testing.assert_frame_equal(got, want, check_dtype=False, rtol=1e-9)


def test_missing_warehouse_is_a_clear_error(tmp_path):
    with pytest.raises(WarehouseNotFoundError, match="does not exist"):
        connect_readonly(tmp_path / "nope.duckdb")


def test_progress_is_parameterised(loaded):
    df = progress(loaded, "P001")
    assert len(df) == 5 and (df.patient_id == "P001").all()
    assert df.recorded_on.is_monotonic_increasing
    assert progress(loaded, "P001' OR '1'='1").empty
    assert len(progress(loaded, "P001", exercise="elbow_flexion")) == 4


# ------------------------------------------------------------------ CLI


def test_cli_sql(loaded, capsys, monkeypatch):
    monkeypatch.delenv("VTRAINER_WAREHOUSE", raising=False)
    assert (
        main(
            [
                "sql",
                "SELECT patient_id, count(*) AS n FROM sessions WHERE patient_id IS NOT NULL "
                "GROUP BY ALL ORDER BY 1",
                "--warehouse",
                str(loaded),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert re.search(r"P001\s+5", out) and re.search(r"P002\s+3", out) and "(2 rows)" in out

    monkeypatch.setenv("VTRAINER_WAREHOUSE", str(loaded))
    assert (
        main(
            [
                "sql",
                "SELECT patient_id, recorded_on FROM sessions WHERE patient_id = 'P002' "
                "ORDER BY recorded_on LIMIT 1",
                "--format",
                "csv",
            ]
        )
        == 0
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "patient_id,recorded_on" and re.fullmatch(r"P002,\d{4}-\d\d-\d\d", lines[1])

    assert (
        main(
            [
                "sql",
                "SELECT session_id, exercise FROM recognitions ORDER BY session_id LIMIT 2",
                "--format",
                "json",
            ]
        )
        == 0
    )
    import json

    records = json.loads(capsys.readouterr().out)
    assert len(records) == 2 and set(records[0]) == {"session_id", "exercise"}


def test_cli_sql_reads_stdin(loaded, capsys, monkeypatch):
    import io

    monkeypatch.setattr(
        sys, "stdin", io.StringIO("SELECT count(*) AS n_errors FROM ingest_errors;\n")
    )
    assert main(["sql", "-", "--warehouse", str(loaded), "--format", "csv"]) == 0
    assert capsys.readouterr().out.splitlines() == ["n_errors", "2"]


def test_cli_default_warehouse_comes_from_settings(tmp_path, loaded, capsys, monkeypatch):
    monkeypatch.delenv("VTRAINER_WAREHOUSE", raising=False)
    monkeypatch.setenv("VTRAINER_DATA_DIR", str(tmp_path / "elsewhere"))
    assert main(["sql", "SELECT 1"]) == 1
    assert str(tmp_path / "elsewhere" / "clinic.duckdb") in capsys.readouterr().err
    monkeypatch.setenv("VTRAINER_WAREHOUSE", str(loaded))
    assert main(["progress", "P002"]) == 0
    assert capsys.readouterr().out.startswith("Patient P002: 3 sessions")


def test_cli_errors_are_one_line(tmp_path, loaded, capsys):
    assert main(["sql", "SELECT 1", "--warehouse", str(tmp_path / "missing.duckdb")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "does not exist" in err and err.count("\n") == 1
    assert main(["sql", "SELEC nonsense", "--warehouse", str(loaded)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err and err.count("\n") == 1
    assert main(["sql", "DROP TABLE sessions", "--warehouse", str(loaded)]) == 1
    assert "read-only" in capsys.readouterr().err
    assert main(["progress", "P001", "--warehouse", str(tmp_path / "missing.duckdb")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert main(["progress", "P404", "--warehouse", str(loaded)]) == 1
    assert "no sessions for patient 'P404'" in capsys.readouterr().err


def test_cli_progress_week_by_week(loaded, specs, capsys):
    assert main(["progress", "P001", "--warehouse", str(loaded)]) == 0
    out = capsys.readouterr().out
    monday = _this_monday()
    weeks = [str(monday - dt.timedelta(days=d)) for d in (14, 7, 0)]
    assert out.startswith("Patient P001: 5 sessions")
    assert (
        "elbow_flexion" in out and "not recognised: 1 session(s): " + specs[4]["session_id"] in out
    )
    lines = [ln for ln in out.splitlines() if ln.lstrip()[:10] in weeks]
    assert [ln.split()[0] for ln in lines] == weeks
    assert [ln.split()[1] for ln in lines] == ["1", "2", "1"]  # sessions per week
    assert lines[0].split()[-1] == "+0.0" and lines[-1].split()[-1].startswith("+")

    assert main(["progress", "P002", "--warehouse", str(loaded), "--exercise", "squat"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Patient P002: 2 sessions") and "squat" in out


# ------------------------------------------------------------------ docs


def _doc_examples() -> dict[str, str]:
    text = (REPO / "docs" / "warehouse.md").read_text()
    blocks = re.findall(r"```sql\n(.*?)```", text, flags=re.S)
    return {
        re.match(r"-- example: (\S+)", b).group(1): b for b in blocks if b.startswith("-- example:")
    }


def test_doc_examples_return_what_they_claim(tmp_path, loaded, specs, monkeypatch):
    """Every example of docs/warehouse.md runs unchanged on a plain read-only DuckDB client
    opened from another folder, and through ``vtrainer sql``'s reader, with the same rows."""
    examples = _doc_examples()
    assert {"patient-progress", "unrecognised-this-week", "rom-improved", "unsure-frames", "routine-segments"} <= set(examples)
    monkeypatch.chdir(tmp_path)
    con = duckdb.connect(str(loaded), read_only=True)
    try:
        results = {name: con.execute(sql).df(date_as_object=True) for name, sql in examples.items()}
    finally:
        con.close()
    for name, sql in examples.items():
        pd.testing.assert_frame_equal(run_sql(loaded, sql, date_as_object=True), results[name], obj=name)
    u = results["unsure-frames"]
    assert 0 < len(u) <= 10 and u.worst_joint_deg.is_monotonic_decreasing

    p = results["patient-progress"]
    expected = sorted(
        (s["recorded_on"], s["session_id"])
        for s in specs
        if s["patient_id"] == "P001" and s["exercise"] == "elbow_flexion"
    )
    assert list(zip(p.recorded_on, p.session_id, strict=True)) == expected
    assert p.rom_deg.is_monotonic_increasing  # fabricated: P001's elbow improves

    u = results["unrecognised-this-week"]
    assert sorted(u.session_id) == sorted([specs[4]["session_id"], specs[7]["session_id"]])
    assert dict(zip(u.session_id, u.reason, strict=True)) == {
        specs[4]["session_id"]: "coverage below 0.5",
        specs[7]["session_id"]: "not analysed yet",
    }

    r = results["rom-improved"]
    assert r[["patient_id", "exercise"]].values.tolist() == [["P001", "elbow_flexion"]]
    assert r.gain_deg[0] > 10  # 60 -> 78 degrees on average over the two key joints

    assert len(results["ingest-errors"]) == 2
    assert len(results["latest-feedback"]) == 0  # P001's latest session is the rejected one


# ------------------------------------------------------------------ crash safety


_LOAD_AND_PAUSE = """
import os, sys, time
from pathlib import Path
from warehouse.loader import load_batch

def pause():  # inside the transaction, the batch's rows deleted: say so, wait to be killed
    Path(sys.argv[5]).write_text(str(os.getpid()))
    time.sleep(600)

load_batch(sys.argv[1], sys.argv[2], sys.argv[3].split(","), analysis_version=sys.argv[4], after_delete=pause)
"""


def _load_in_subprocess(path, root, ids, marker) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", _LOAD_AND_PAUSE, str(path), str(root), ",".join(ids), LIB1, str(marker)], cwd=REPO, env=env
    )


def test_killed_load_rolls_back_and_rerun_equals_clean_run(tmp_path, loaded, lake_root, specs, ids):
    before = snapshot(loaded)
    # the lake changes (a re-ingest with new content), then the load is killed mid-transaction
    write_session(lake_root, dict(specs[0], n_frames=50, rom=64.0, seed=11))
    marker = tmp_path / "inside-transaction"
    proc = _load_in_subprocess(loaded, lake_root, ids, marker)
    try:
        deadline = time.monotonic() + 60
        while not marker.exists():
            assert proc.poll() is None, "loader exited before reaching the hook"
            assert time.monotonic() < deadline, "loader never reached the hook"
            time.sleep(0.05)
        with pytest.raises(WarehouseError, match="busy"):  # the writer holds the file
            run_sql(loaded, "SELECT count(*) FROM sessions")
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert_same(before, snapshot(loaded))  # the half-done batch was rolled back

    load_batch(loaded, lake_root, ids, analysis_version=LIB1)
    clean = tmp_path / "clean.duckdb"
    load_batch(clean, lake_root, ids, analysis_version=LIB1)
    load_errors(clean, lake_root)
    assert_same(snapshot(clean), snapshot(loaded))
    assert snapshot(loaded)["sessions"].set_index("session_id").loc[ids[0], "n_frames"] == 50


def test_an_outdated_warehouse_is_set_aside_and_rebuilt(tmp_path):
    """A warehouse of the first release (results keyed by library_version) is renamed, not
    patched: everything in it can be loaded again from the lake."""
    import duckdb

    from warehouse.connection import init_warehouse, set_aside_outdated

    wh = tmp_path / "clinic.duckdb"
    assert set_aside_outdated(wh) is None  # nothing there yet
    init_warehouse(wh)
    assert set_aside_outdated(wh) is None  # current: left alone
    wh.unlink()
    con = duckdb.connect(str(wh))
    con.execute("CREATE TABLE recognitions (session_id VARCHAR PRIMARY KEY, library_version VARCHAR NOT NULL)")
    con.execute("INSERT INTO recognitions VALUES ('0123456789abcdef', 'abc-paper')")
    con.close()
    moved = set_aside_outdated(wh)
    assert moved is not None and moved.name.startswith("clinic.outdated-") and moved.suffix == ".duckdb"
    assert not wh.exists() and moved.is_file()
    init_warehouse(wh)
    con = duckdb.connect(str(wh), read_only=True)
    cols = {r[0] for r in con.execute("DESCRIBE recognitions").fetchall()}
    con.close()
    assert {"analysis_version", "library_version", "config_digest", "code_version", "config"} <= cols


@pytest.mark.parametrize("linked", ["frame_paths", "joint_deviations"])
def test_a_warehouse_with_per_frame_views_is_rebuilt_whole_by_the_night(tmp_path, loaded, lake_root, ids, linked):
    """The previous release showed frame_paths and joint_deviations as views over Parquet files
    linked beside the warehouse: the night sees an outdated warehouse (so it plans to load every
    session), sets it aside with its folder of links, and rebuilds it with per-frame tables."""
    import duckdb

    from flows.night.plans import plan_load
    from flows.night.tasks import load_warehouse
    from flows.state import warehouse_state

    wh = tmp_path / "old" / "clinic.duckdb"
    load_batch(wh, lake_root, ids, analysis_version=LIB1)
    links = wh.with_name(wh.name + ".files") / linked
    links.mkdir(parents=True)
    shutil.copy2(next((lake_root / "results" / linked / LIB1).glob("*.parquet")), links / f"{ids[0]}.parquet")
    con = duckdb.connect(str(wh))
    con.execute(f"DROP TABLE {linked}")
    con.execute(f"CREATE VIEW {linked} AS SELECT * FROM read_parquet('{links}/*.parquet')")
    con.close()
    assert warehouse_state(wh) is None
    assert plan_load(ids, warehouse_state(wh), {}) == ids
    # as the night calls it: the plan asked on the writer's connection, after the set-aside
    targets = {s: LIB1 for s in run_sql(loaded, "SELECT session_id FROM recognitions").session_id}
    r = load_warehouse.fn(str(wh), str(lake_root), ids, LIB1, 0o640, 0o750, 0.0, targets, [])
    assert r["sessions"] == len(ids) and r["analysed"] == len(targets)
    kept = sorted(p.name for p in wh.parent.iterdir() if p.name.startswith("clinic.outdated-"))
    assert len(kept) == 2 and kept[0].endswith(".duckdb") and kept[1].endswith(".duckdb.files")
    assert sorted(p.name for p in wh.parent.iterdir() if not p.name.startswith("clinic.outdated-")) == ["clinic.duckdb"]
    want = snapshot(loaded)
    want["current_analysis"] = snapshot(wh)["current_analysis"]  # the night's own
    assert_same(snapshot(wh), want)
    # the next night: nothing differs, nothing is loaded; a changed session alone is
    assert load_warehouse.fn(str(wh), str(lake_root), ids, LIB1, 0o640, 0o750, 0.0, targets, [])["sessions"] == 0
    assert load_warehouse.fn(str(wh), str(lake_root), ids, LIB1, 0o640, 0o750, 0.0, targets, [ids[2]])["sessions"] == 1
    assert_same(snapshot(wh), want)


# ------------------------------------------------------------------ issue 12: readers, modes, error rows


_HOLD_READER = """
import sys, time, duckdb
con = duckdb.connect(sys.argv[1], read_only=True)
con.execute("SELECT count(*) FROM sessions").fetchall()
open(sys.argv[2], "w").write("open")
time.sleep(float(sys.argv[3]))
con.close()
"""


def _hold_reader(path: Path, seconds: float, tmp_path: Path) -> subprocess.Popen:
    """A reader (as `vtrainer sql` or `duckdb -readonly`) holding the warehouse open."""
    ready = tmp_path / f"reader-{time.monotonic_ns()}.ready"
    proc = subprocess.Popen([sys.executable, "-c", _HOLD_READER, str(path), str(ready), str(seconds)])
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert ready.exists(), "the reader did not start"
    return proc


def test_the_load_waits_for_a_reader_with_a_logged_back_off(tmp_path, loaded, lake_root, ids):
    """A running `vtrainer sql` query made the night's warehouse load fail after all the
    analysis was done: the load now waits for it, saying so, and readers can see how long."""
    from flows.commands.sql import night_waiting
    from warehouse.connection import waiting_marker, writer

    reader = _hold_reader(loaded, 3.0, tmp_path)
    lines, seen_by_readers = [], []

    def log(line):
        lines.append(line)
        seen_by_readers.append(night_waiting(loaded))

    t0 = time.monotonic()
    try:
        with writer(loaded, wait_s=60, log=log) as con:
            load_batch(loaded, lake_root, ids, analysis_version=LIB1, con=con)
    finally:
        reader.wait(timeout=60)
    waited = time.monotonic() - t0
    assert waited >= 2.0
    assert any(f"process {reader.pid}" in line and "retries in 0.5 s" in line for line in lines), lines
    assert "is free after" in lines[-1]
    assert seen_by_readers[0] is not None and "has been waiting" in seen_by_readers[0]
    assert not waiting_marker(loaded).exists() and night_waiting(loaded) is None


def test_the_load_gives_up_after_its_wait_in_one_line(tmp_path, loaded, lake_root, ids):
    from warehouse.connection import waiting_marker, writer

    reader = _hold_reader(loaded, 30.0, tmp_path)
    try:
        with pytest.raises(WarehouseError) as info:
            with writer(loaded, wait_s=1.0):
                pass
    finally:
        reader.kill()
        reader.wait(timeout=30)
    msg = str(info.value)
    assert f"held by process {reader.pid}" in msg and "VTRAINER_WAREHOUSE_WAIT_S" in msg and "\n" not in msg
    assert not waiting_marker(loaded).exists()
    with pytest.raises(WarehouseError, match="Conflicting lock|could not set lock|held by"):
        reader2 = _hold_reader(loaded, 30.0, tmp_path)
        try:
            with writer(loaded):  # no wait: the first refusal is the error
                pass
        finally:
            reader2.kill()
            reader2.wait(timeout=30)


def test_the_write_ahead_log_has_the_file_mode_while_the_writer_is_open(tmp_path):
    """DuckDB created clinic.duckdb.wal 0644 (the umask's mode) while it held patient rows."""
    from warehouse.connection import writer

    path = tmp_path / "clinic.duckdb"
    old = os.umask(0o022)
    try:
        with writer(path, mode=0o660) as con:
            con.execute("SET wal_autocheckpoint = '1GB'")
            con.execute("INSERT INTO ingest_errors VALUES ('x', NULL, 'e', now())")
            wal = tmp_path / "clinic.duckdb.wal"
            assert wal.is_file(), "the test needs DuckDB to write its log"
            assert wal.stat().st_mode & 0o777 == 0o660
            assert os.umask(0o022) != 0o022  # the writer's umask is in force inside
            os.umask(0o117)
    finally:
        assert os.umask(old) == 0o022  # and restored after


def test_ingest_errors_follow_the_lake(loaded, lake_root):
    """A stale error the night clears from the lake (the path now ingests cleanly) leaves the
    warehouse too; it was kept for ever."""
    assert load_errors(loaded, lake_root) == 2
    (lake_root / "errors" / "e1.parquet").unlink()
    assert load_errors(loaded, lake_root) == 1
    assert run_sql(loaded, "SELECT source_path FROM ingest_errors")["source_path"].tolist() == ["inbox/P002/empty.bvh"]


def test_analysis_errors_are_loaded_and_say_why_in_patient_progress(loaded, lake_root, specs):
    """A session whose analysis can never succeed showed as 'not analysed yet'."""
    from pipeline.lake import write_analysis_error
    from warehouse.loader import load_analysis_errors

    failed = specs[7]["session_id"]  # the one without results at LIB1
    v = LIB1
    write_analysis_error(lake_root, session_id=failed, analysis_version=v, model="default", kind="error",
                         error="LibraryError: no joint in common with the library")  # fmt: skip
    write_analysis_error(lake_root, session_id=specs[0]["session_id"], analysis_version=v, model="default",
                         kind="error", error="analysed since: not loaded")  # fmt: skip
    write_analysis_error(lake_root, session_id=failed, analysis_version="other-version", model="default",
                         kind="time", error="an older version's failure")  # fmt: skip
    assert load_analysis_errors(loaded, lake_root, analysis_version=v) == 1
    got = run_sql(loaded, "SELECT session_id, analysis_status, analysis_error FROM patient_progress ORDER BY session_id")
    row = got.set_index("session_id").loc[failed]
    assert row["analysis_status"] == "analysis failed" and "no joint in common" in row["analysis_error"]
    others = got[got.session_id != failed]
    assert set(others["analysis_status"]) == {"recognised", "not recognised"} and others["analysis_error"].isna().all()
    # a new version that failed: its own rows; a session's older analysis stays, with why the new one failed
    write_analysis_error(lake_root, session_id=specs[1]["session_id"], analysis_version="other-version",
                         model="default", kind="memory", error="needs about 9000 MiB")  # fmt: skip
    assert load_analysis_errors(loaded, lake_root, analysis_version="other-version") == 2
    assert sorted(run_sql(loaded, "SELECT kind FROM analysis_errors")["kind"]) == ["memory", "time"]
    got = run_sql(loaded, "SELECT session_id, analysis_status, analysis_error FROM patient_progress").set_index("session_id")
    assert got.loc[specs[1]["session_id"], "analysis_status"] == "recognised"
    assert got.loc[specs[1]["session_id"], "analysis_error"] == "needs about 9000 MiB"
    assert got.loc[failed, "analysis_status"] == "analysis failed"


# ------------------------------------------------------------------ issue 22: accepted values


def test_the_checks_are_the_accepted_values_and_refuse_others(tmp_path):
    """The DDL's CHECK constraints list exactly schemas.lake.ACCEPTED_VALUES (one list for the
    code, the warehouse and the tests), and a row outside them is refused."""
    from schemas.lake import ACCEPTED_VALUES

    wh = init_warehouse(tmp_path / "clinic.duckdb")
    con = duckdb.connect(str(wh))
    try:
        rows = con.execute("SELECT table_name, expression FROM duckdb_constraints() WHERE constraint_type = 'CHECK'").fetchall()
        found = {}
        for table, expression in rows:
            m = re.fullmatch(r"\(?(\w+) IN \((.*)\)\)?", expression.strip())
            assert m, expression
            found[(table, m.group(1))] = frozenset(re.findall(r"'([^']*)'", m.group(2)))
        assert found == dict(ACCEPTED_VALUES)
        with pytest.raises(duckdb.ConstraintException, match="CHECK"):
            con.execute("INSERT INTO current_analysis VALUES ('a-b-c', 'a', 'b', 'c', 'best')")
    finally:
        con.close()
