"""The clinic site's views (needs_attention, weekly_progress, patient_trends, patient_overview)
on the fabricated lake of test_warehouse, and ``vtrainer site`` on it: the pages say what the
views say, only changed pages are rewritten, and every session's link leads to a page."""

from __future__ import annotations

import re
import shutil
import stat
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from flows.cli import main
from schemas.warehouse import WAREHOUSE_TABLES
from tests.integration.test_warehouse import LIB1, _sid, _specs, build_lake, write_session
from warehouse import load_batch, run_sql

REPO = Path(__file__).resolve().parents[2]

#: two sessions the base lake lacks: recognised as another exercise than prescribed, and
#: recognised with a margin too small to trust
MISMATCH = {"session_id": _sid("mismatch"), "patient_id": "P003", "prescribed": "squat",
            "exercise": "elbow_flexion", "rom": 70.0, "n_reps": 2, "n_feedback": 0, "n_frames": 20}  # fmt: skip
UNSURE = {"session_id": _sid("unsure"), "patient_id": "P003", "prescribed": None,
          "exercise": "elbow_flexion", "rom": 72.0, "n_reps": 2, "n_feedback": 0, "n_frames": 20}  # fmt: skip


@pytest.fixture(scope="module")
def clinic(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("site-views")
    lake = build_lake(root / "lake")
    day = _specs()[3]["recorded_on"]
    for spec in (MISMATCH, UNSURE):
        write_session(lake, {**spec, "recorded_on": day})
    rec = lake / "results" / "recognitions" / LIB1 / f"{UNSURE['session_id']}.parquet"
    t = pq.read_table(rec)
    pq.write_table(t.set_column(t.schema.get_field_index("margin"), "margin",
                                [[0.01]]).cast(t.schema), rec)  # fmt: skip
    ids = [s["session_id"] for s in _specs()] + [MISMATCH["session_id"], UNSURE["session_id"]]
    wh = root / "clinic.duckdb"
    load_batch(wh, lake, ids, analysis_version=LIB1)
    from warehouse import load_errors

    load_errors(wh, lake)
    return {"root": root, "lake": lake, "warehouse": wh, "ids": ids, "specs": _specs()}


def sql(clinic, query, params=None):
    return run_sql(clinic["warehouse"], query, params, date_as_object=True)


def test_needs_attention_lists_every_problem_once(clinic):
    specs = clinic["specs"]
    got = sql(clinic, "SELECT kind, session_id, source_path, detail FROM needs_attention ORDER BY ALL")
    rows = {(r.kind, r.session_id if isinstance(r.session_id, str) else r.source_path) for r in got.itertuples()}
    # the fabricated frames are random: one short session's alignment is unsure on 10 of 18
    unsure = sql(clinic, "SELECT session_id FROM patient_progress WHERE exercise IS NOT NULL AND unsure_share > 0.5")
    assert list(unsure.session_id) == [specs[2]["session_id"]]
    assert rows == {
        ("ingest error", "inbox/P001/broken.bvh"),
        ("ingest error", "inbox/P002/empty.bvh"),
        ("not recognised", specs[4]["session_id"]),
        ("not analysed", specs[7]["session_id"]),
        ("not the prescribed exercise", MISMATCH["session_id"]),
        ("low confidence", UNSURE["session_id"]),
        ("low confidence", specs[2]["session_id"]),
    }
    detail = dict(zip(got.session_id.fillna(""), got.detail, strict=True))
    assert detail[MISMATCH["session_id"]] == "prescribed squat, recognised elbow_flexion"
    assert "margin over the runner-up 0.01" in detail[UNSURE["session_id"]]
    assert detail[specs[2]["session_id"]].startswith("alignment unsure on 56% of frames")
    assert detail[specs[4]["session_id"]] == "coverage below 0.5"


def test_needs_attention_is_ready_for_analysis_errors():
    """When the warehouse gains the analysis_errors table, needs_attention must read it (one more
    UNION ALL branch in warehouse/sql/views.sql); until then it must not name it."""
    text = (REPO / "warehouse" / "sql" / "views.sql").read_text()
    view = text.split("CREATE OR REPLACE VIEW needs_attention", 1)[1].split("CREATE OR REPLACE VIEW", 1)[0]
    code = re.sub(r"--[^\n]*", "", view)
    assert ("analysis_errors" in WAREHOUSE_TABLES) == ("analysis_errors" in code), (
        "analysis_errors is a warehouse table: add its UNION ALL branch to needs_attention"
    )


def test_weekly_progress_and_trends_match_patient_progress(clinic):
    pp = sql(clinic, "SELECT * FROM patient_progress WHERE exercise IS NOT NULL AND patient_id IS NOT NULL")
    weekly = sql(clinic, "SELECT * FROM weekly_progress WHERE patient_id IS NOT NULL")
    assert len(weekly) == 6  # P001 3 weeks, P002 2, P003 1
    means = pp.groupby(["patient_id", "exercise", "week"], dropna=False)["mean_session_range_deg"].mean()
    for r in weekly.itertuples():
        assert r.rom_deg == pytest.approx(means[(r.patient_id, r.exercise, r.week)], nan_ok=True)
    trends = sql(clinic, "SELECT * FROM patient_trends WHERE patient_id IS NOT NULL ORDER BY patient_id, exercise")
    t = {(r.patient_id, r.exercise): r for r in trends.itertuples()}
    elbow, squat = t[("P001", "elbow_flexion")], t[("P002", "squat")]
    assert elbow.n_weeks == 3 and elbow.n_sessions == 4 and not elbow.worse
    assert elbow.rom_change_deg == pytest.approx(elbow.last_rom_deg - elbow.previous_rom_deg)
    assert elbow.first_rom_deg < elbow.previous_rom_deg < elbow.last_rom_deg  # 60 -> 68 -> 78 (+2.5)
    # P002's squat: 85 the first week, 75 the next (the third week is not analysed): worse
    assert squat.n_weeks == 2 and squat.rom_change_deg == pytest.approx(-10, abs=3) and squat.worse
    assert squat.last_session_id == clinic["specs"][6]["session_id"]


def test_patient_overview(clinic):
    specs = clinic["specs"]
    o = sql(clinic, "SELECT * FROM patient_overview ORDER BY patient_id NULLS LAST")
    assert list(o.patient_id[:3]) == ["P001", "P002", "P003"] and o.patient_id.isna().iloc[3]
    p1, p2, p3 = (o.iloc[i] for i in range(3))
    assert (p1.n_sessions, p1.n_recognised, p1.n_needs_attention, p1.n_worse) == (5, 4, 2, 0)
    assert (p2.n_sessions, p2.n_recognised, p2.n_needs_attention, p2.n_worse) == (3, 2, 1, 1)
    assert (p3.n_sessions, p3.n_needs_attention, p3.exercises) == (2, 2, "elbow_flexion")
    assert p2.last_session_id == specs[7]["session_id"]  # recorded this week, not analysed yet
    assert p1.last_recorded_on == specs[3]["recorded_on"]
    assert p1.exercises == "elbow_flexion" and p2.exercises == "squat"


def _page_values(page: str, col: str) -> list[float]:
    return [float(v) for v in re.findall(rf'data-col="{col}" data-value="([^"]+)"', page)]


def test_site_command_pages_equal_the_views(clinic, tmp_path, capsys):
    out = tmp_path / "site"
    argv = ["site", "--warehouse", str(clinic["warehouse"]), "--out", str(out), "--lake", str(clinic["lake"]),
            "--templates", str(tmp_path / "no-templates"), "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert Path(printed[-1]) == (out / "index.html").resolve()
    index = (out / "index.html").read_text()

    needs = sql(clinic, "SELECT * FROM needs_attention")
    assert f'data-needs="{len(needs)}"' in index and index.count("<tr data-kind=") == len(needs)
    trends = sql(clinic, "SELECT * FROM patient_trends ORDER BY patient_id NULLS LAST, exercise")
    assert _page_values(index, "last_rom_deg") == pytest.approx(list(trends.last_rom_deg))
    assert _page_values(index, "worse") == [float(w) for w in trends.worse]
    over = sql(clinic, "SELECT * FROM patient_overview ORDER BY patient_id NULLS LAST")
    assert _page_values(index, "n_needs_attention") == list(over.n_needs_attention)

    p1 = (out / "patients" / "P001.html").read_text()
    rows = sql(clinic, "SELECT session_id, coverage FROM patient_progress WHERE patient_id = 'P001' "
                       "ORDER BY recorded_on DESC, session_id DESC")  # fmt: skip
    assert re.findall(r'<tr data-session="([0-9a-f]{16})"', p1) == list(rows.session_id)
    assert _page_values(p1, "coverage") == pytest.approx(list(rows.coverage))

    # every session's link leads to a page; here no report can be drawn (no templates)
    for sid in clinic["ids"]:
        page = out / "sessions" / f"session-{sid}.html"
        assert page.is_file() and 'data-placeholder="1"' in page.read_text()
    assert (out / "patients" / "_unassigned.html").is_file()
    for f in out.rglob("*.html"):
        assert stat.S_IMODE(f.stat().st_mode) == 0o660, f

    # a second build changes nothing on disk
    before = {f: f.stat().st_mtime_ns for f in out.rglob("*.html")}
    assert main(argv) == 0
    assert "0 page(s) written" in capsys.readouterr().out
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*.html")} == before


def test_site_follows_the_warehouse(clinic, tmp_path, capsys):
    """A session moved to another patient: the old page goes, the new one and the index change."""
    wh = tmp_path / "clinic.duckdb"
    shutil.copy2(clinic["warehouse"], wh)
    out = tmp_path / "site"
    argv = ["site", "--warehouse", str(wh), "--out", str(out), "--lake", str(clinic["lake"]),
            "--templates", str(tmp_path / "none"), "--workers", "1"]  # fmt: skip
    assert main(argv) == 0
    assert (out / "patients" / "P003.html").is_file()
    p002 = sql({"warehouse": wh}, "SELECT session_id FROM sessions WHERE patient_id = 'P002'").session_id
    pages = [out / "patients" / "P002.html", *(out / "sessions" / f"session-{sid}.html" for sid in p002)]
    untouched = {f: f.stat().st_mtime_ns for f in pages}
    import duckdb

    con = duckdb.connect(str(wh))
    con.execute("UPDATE sessions SET patient_id = 'P001' WHERE patient_id = 'P003'")
    con.close()
    capsys.readouterr()
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "1 stale page(s) removed" in text
    assert not (out / "patients" / "P003.html").exists()
    assert "patients/P003.html" not in (out / "index.html").read_text()
    # rebuilt only where something changed: another patient's page and the reports stay as they were
    assert {f: f.stat().st_mtime_ns for f in untouched} == untouched


def test_site_command_errors(tmp_path, capsys):
    assert main(["site", "--warehouse", str(tmp_path / "none.duckdb"), "--out", str(tmp_path / "s")]) == 1
    assert "does not exist" in capsys.readouterr().err
    import duckdb

    old = tmp_path / "old.duckdb"
    duckdb.connect(str(old)).close()
    assert main(["site", "--warehouse", str(old), "--out", str(tmp_path / "s")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "lacks a view" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "file").write_text("x")
    assert main(["site", "--warehouse", str(old), "--out", str(tmp_path / "file")]) == 1
    assert "is not a folder" in capsys.readouterr().err


def test_doc_examples_of_the_site_views(clinic):
    from tests.integration.test_warehouse import _doc_examples

    ex = _doc_examples()
    got = sql(clinic, ex["needs-attention"])
    assert len(got) == len(sql(clinic, "SELECT * FROM needs_attention"))
    worse = sql(clinic, ex["getting-worse"])
    assert worse[["patient_id", "exercise"]].values.tolist() == [["P002", "squat"]]
