"""``vtrainer report`` end to end: real takes ingested into a temp lake, analysed, loaded into a
temp warehouse, then reported from the warehouse (read-only), the lake and the template library."""

from __future__ import annotations

import datetime as dt
import shutil
from pathlib import Path

import pandas as pd
import pytest

from flows.cli import main
from pipeline.report import SESSION_FIGURES
from tests.unit.test_report import check_figures

SHARED_BVH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bvh"
TAKES = SHARED_BVH / "animated-drawings-27j"
NO_SHARED = f"real BVH set not found at {TAKES} (../shared is not part of a fresh clone)"


@pytest.fixture(scope="module")
def clinic(tmp_path_factory):
    """Templates wave_hello (wave_hello_1) and jumping; two sessions of patient p01."""
    if not (TAKES / "wave_hello_2.bvh").is_file():
        pytest.skip(NO_SHARED)
    from pipeline.analysis import analyse_session
    from pipeline.lake import ingest_file, read_motion, write_results
    from pipeline.templates import load_library
    from warehouse import load_batch

    root = tmp_path_factory.mktemp("clinic")
    templates, lake, wh = root / "templates", root / "lake", root / "clinic.duckdb"
    templates.mkdir()
    shutil.copy(TAKES / "wave_hello_1.bvh", templates / "wave_hello.bvh")
    shutil.copy(TAKES / "jumping.bvh", templates / "jumping.bvh")
    library = load_library(templates)
    sids = []
    for name, day in (("wave_hello_2.bvh", 3), ("fair1_wave_hello.bvh", 10)):
        meta = {"patient_id": "p01", "recorded_on": dt.date(2025, 3, day), "prescribed_exercise": "wave_hello"}
        r = ingest_file(TAKES / name, lake, meta=meta)
        assert r.status == "ok", r.error
        analysis = analyse_session(read_motion(lake, r.session_id), library, session_id=r.session_id)
        write_results(analysis, lake)
        sids.append(r.session_id)
    load_batch(wh, lake, sids, analysis_version=analysis.analysis_version)
    return {"root": root, "templates": templates, "lake": lake, "warehouse": wh, "sessions": sids}


def test_session_report_cli(clinic, capsys):
    out = clinic["root"] / "reports"
    sid = clinic["sessions"][0]
    rc = main([
        "report", sid, "--warehouse", str(clinic["warehouse"]), "--lake", str(clinic["lake"]),
        "--templates", str(clinic["templates"]), "--out", str(out),
    ])
    printed = capsys.readouterr().out.strip()
    assert rc == 0
    path = Path(printed)
    assert path == out / f"session-{sid}.html" and path.is_file()
    page = path.read_text()
    check_figures(page, SESSION_FIGURES)
    assert "p01" in page and "2025-03-03" in page
    assert "feedback and deviations from</td><td>warehouse" in page


def test_progress_report_cli(clinic, capsys):
    out = clinic["root"] / "reports"
    rc = main(["report", "--patient", "p01", "--warehouse", str(clinic["warehouse"]), "--out", str(out)])
    printed = capsys.readouterr().out.strip()
    assert rc == 0
    page = Path(printed).read_text()
    check_figures(page, ["progress-wave_hello"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["report", "0123456789abcdef"], "not in the warehouse"),
        (["report", "--patient", "nobody"], "no sessions for patient"),
    ],
)
def test_report_cli_errors(clinic, capsys, argv, message):
    rc = main(argv + ["--warehouse", str(clinic["warehouse"]), "--lake", str(clinic["lake"]),
                      "--templates", str(clinic["templates"]), "--out", str(clinic["root"] / "r")])
    assert rc == 1
    assert message in capsys.readouterr().err


def test_report_cli_needs_one_target(tmp_path, capsys):
    assert main(["report", "--warehouse", str(tmp_path / "none.duckdb")]) == 2
    assert "either SESSION_ID or --patient" in capsys.readouterr().err


def test_report_cli_missing_warehouse(tmp_path, capsys):
    assert main(["report", "--patient", "p01", "--warehouse", str(tmp_path / "none.duckdb")]) == 1
    assert "does not exist" in capsys.readouterr().err


# ------------------------------------------------------------------ issue 12, case 9: names, folders, dates


@pytest.fixture(scope="module")
def synthetic_clinic(tmp_path_factory):
    """A warehouse of two synthetic sessions of patient p1 (no ../shared needed)."""
    from pipeline.analysis import analyse_session
    from pipeline.bvh_write import write_bvh
    from pipeline.lake import ingest_file, read_motion, write_results
    from pipeline.synth import EXERCISES, make_session, make_template
    from pipeline.templates import load_library
    from warehouse import load_batch

    root = tmp_path_factory.mktemp("synthetic")
    templates, lake, wh = root / "templates", root / "lake", root / "site" / "clinic.duckdb"
    templates.mkdir()
    for name in ("elbow_flexion", "squat"):
        write_bvh(make_template(EXERCISES[name], seed=1), templates / f"{name}.bvh")
    library = load_library(templates)
    sids = []
    for day, seed in ((4, 2), (11, 3)):
        motion, _ = make_session(EXERCISES["squat"], n_reps=2, seed=seed)
        path = root / f"s{day}.bvh"
        write_bvh(motion, path)
        r = ingest_file(path, lake, meta={"patient_id": "p1", "recorded_on": dt.date(2025, 3, day)})
        analysis = analyse_session(read_motion(lake, r.session_id), library, session_id=r.session_id)
        write_results(analysis, lake)
        sids.append(r.session_id)
    load_batch(wh, lake, sids, analysis_version=analysis.analysis_version)
    return {"templates": templates, "lake": lake, "warehouse": wh, "sessions": sids}


def test_reports_go_beside_the_warehouse_and_print_dates(synthetic_clinic, capsys, monkeypatch):
    """Reports ignored --warehouse's folder; dates printed as 2025-03-04 00:00:00."""
    monkeypatch.delenv("VTRAINER_REPORTS", raising=False)
    c = synthetic_clinic
    folder = c["warehouse"].parent / "reports"
    assert main(["report", "--patient", "p1", "--warehouse", str(c["warehouse"])]) == 0
    path = Path(capsys.readouterr().out.strip())
    assert path == folder / "patient-p1.html"
    page = path.read_text()
    assert "2025-03-04" in page and "2025-03-11" in page and "00:00:00" not in page
    sid = c["sessions"][0]
    assert main(["report", sid, "--warehouse", str(c["warehouse"]), "--lake", str(c["lake"]),
                 "--templates", str(c["templates"])]) == 0  # fmt: skip
    path = Path(capsys.readouterr().out.strip())
    assert path == folder / f"session-{sid}.html"
    page = path.read_text()
    assert "2025-03-04" in page and "00:00:00" not in page


def test_the_night_names_progress_reports_as_the_report_command_does(synthetic_clinic, tmp_path):
    """The night wrote progress_<p>.html, `vtrainer report --patient` patient-<p>.html."""
    from flows.night.steps import _write_reports

    assert _write_reports(synthetic_clinic["warehouse"], tmp_path) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["patient-p1.html"]


def test_the_template_library_is_loaded_once_until_a_file_changes(tmp_path):
    """A site draws many reports from one library: loaded once per process, again when its files change."""
    import os

    from flows.reports import cached_library
    from pipeline.bvh_write import write_bvh
    from pipeline.synth import EXERCISES, make_template

    write_bvh(make_template(EXERCISES["squat"], seed=1), tmp_path / "squat.bvh")
    first = cached_library(tmp_path)
    assert cached_library(tmp_path) is first
    (tmp_path / "squat.toml").write_text('description = "knees over toes"\n')
    os.utime(tmp_path / "squat.toml", ns=(1, 1))
    second = cached_library(tmp_path)
    assert second is not first and second.version != first.version
    with pytest.raises(FileNotFoundError, match="does not exist"):
        cached_library(tmp_path / "missing")


def test_a_session_without_stored_pictures_is_analysed_again_for_its_page(clinic, tmp_path):
    """The report draws the matrices from the lake's session_views; without them (a lake from an
    older release) it runs the analysis for the page, and says so."""
    import shutil as sh

    from flows.reports import session_report
    from pipeline.lake import result_path

    lake = tmp_path / "lake"
    sh.copytree(clinic["lake"], lake)
    sid = clinic["sessions"][1]
    import duckdb

    con = duckdb.connect(str(clinic["warehouse"]), read_only=True)
    version = con.execute("SELECT analysis_version FROM recognitions WHERE session_id = ?", [sid]).fetchone()[0]
    con.close()
    kw = dict(warehouse=clinic["warehouse"], lake=lake, templates=clinic["templates"], out=tmp_path / "r")
    stored = session_report(sid, **kw).read_text()
    assert "feedback and deviations from</td><td>warehouse" in stored
    Path(result_path(lake, "session_views", version, sid)).unlink()
    again = session_report(sid, **kw).read_text()
    assert "feedback and deviations from</td><td>re-run" in again
    check_figures(again, SESSION_FIGURES)
    # the same figures either way: the analysis is deterministic
    import re

    svgs = lambda page: re.findall(r"<svg class=\"figure\".*?</svg>", page, re.S)  # noqa: E731
    assert svgs(stored) == svgs(again)


def test_a_batch_of_reports_reads_the_rows_each_report_reads_alone(synthetic_clinic, tmp_path):
    """The site fetches a batch's rows in one query per table; every table of every session is
    the one a report of that session alone reads, and so is its page."""
    import re

    from flows.reports import cached_library, report_rows, session_report
    from warehouse.query import connect_readonly

    c = synthetic_clinic
    library = cached_library(c["templates"])
    con = connect_readonly(c["warehouse"])
    try:
        both = report_rows(con, [*c["sessions"], "not-a-session"], library)
        alone = {sid: report_rows(con, [sid], library)[sid] for sid in c["sessions"]}
    finally:
        con.close()
    assert sorted(both) == sorted(c["sessions"])  # a session the warehouse lacks is left out
    for sid in c["sessions"]:
        a, b = alone[sid], both[sid]
        assert (a["model"], a["version"]) == (b["model"], b["version"])
        assert b["tables"] is not None and sorted(a["tables"]) == sorted(b["tables"])
        for name, df in a["tables"].items():
            assert len(df) > 0 or name == "feedback"
            pd.testing.assert_frame_equal(b["tables"][name], df)
            if "session_id" in df:
                assert set(df["session_id"]) <= {sid}
    kw = dict(warehouse=c["warehouse"], lake=c["lake"], templates=c["templates"], library=library)
    stamp = lambda page: re.sub(r"Generated [0-9: -]+ UTC", "", page)  # noqa: E731
    sid = c["sessions"][1]
    batch = session_report(sid, out=tmp_path / "batch", rows=both[sid], **kw).read_text()
    single = session_report(sid, out=tmp_path / "single", **kw).read_text()
    assert stamp(batch) == stamp(single) and "<td>warehouse" in batch
