"""Issue 21: a changed analysis re-analyses the history as a nightly backlog; a session over its
time budget is recorded once; every write of a night is under its lock.

Real nights on Dask alone (no Prefect API) over a clinic of short synthetic sessions.
"""

from __future__ import annotations

import datetime as dt
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def _clinic(root: Path, n_sessions: int) -> None:
    """The demo library and ``n_sessions`` one-repetition sessions, one a day, two patients."""
    from flows.demo_clinic import make_demo_clinic
    from pipeline.bvh_write import write_bvh
    from pipeline.synth import make_session

    make_demo_clinic(root / "demo", n_patients=1, n_weeks=1, seed=3)
    (root / "templates").symlink_to(root / "demo" / "templates")
    day0 = dt.date(2025, 1, 6)
    for k in range(n_sessions):
        motion, _ = make_session(("squat", "elbow_flexion")[k % 2], n_reps=1, idle_start_s=0.5, idle_end_s=0.5, seed=k)
        path = root / "inbox" / f"p{k % 2 + 1:03d}" / f"{day0 + dt.timedelta(days=k)}.bvh"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bvh(motion, path)


def _night(root: Path, **kw) -> dict:
    from flows.night import night

    return night(str(root / "inbox"), str(root / "templates"), str(root / "lake"), str(root / "clinic.duckdb"),
                 workers=1, prefect=False, **kw)  # fmt: skip


def _versions(root: Path) -> dict[str, tuple]:
    """Per session (from a plain read-only client): its recognitions version, its recording
    date, and how many frame_paths, joint_deviations and range_of_motion rows it has at it."""
    con = duckdb.connect(str(root / "clinic.duckdb"), read_only=True)
    try:
        rows = con.execute("""
            SELECT s.session_id, r.analysis_version, s.recorded_on,
                   (SELECT count(*) FROM frame_paths AS f
                     WHERE f.session_id = s.session_id AND f.analysis_version = r.analysis_version),
                   (SELECT count(*) FROM frame_paths AS f WHERE f.session_id = s.session_id),
                   s.n_frames
            FROM sessions AS s LEFT JOIN recognitions AS r USING (session_id)
        """).fetchall()  # fmt: skip
        waiting = con.execute("SELECT count(*) FROM analysis_backlog").fetchone()[0]
    finally:
        con.close()
    return {sid: (v, day, n_at, n_all, n) for sid, v, day, n_at, n_all, n in rows}, waiting


def test_a_changed_setting_reanalyses_the_history_newest_first_within_a_nightly_budget(tmp_path):
    """12 sessions, a changed setting, a budget of 3 a night: four nights drain the backlog,
    newest recordings first, tonight's new session first of all; after every night every session
    has its whole results (at the old version or the new), and the summary, the warehouse and
    the site say how many still wait."""
    _clinic(tmp_path, 12)
    first = _night(tmp_path)
    assert first["analysed"] == 12 and first["analysis_failed"] == 0 and first["backlog_waiting"] == 0
    old = first["analysis_version"]
    cfg = tmp_path / "analysis.toml"
    cfg.write_text("[compare]\nthreshold_deg = 12.0\n")
    # a new recording arrives with the new setting: it is analysed on top of the budget
    from flows.site import clinic_data
    from pipeline.bvh_write import write_bvh
    from pipeline.site import render_index
    from pipeline.synth import make_session

    write_bvh(make_session("squat", n_reps=1, idle_start_s=0.5, idle_end_s=0.5, seed=99)[0],
              tmp_path / "inbox" / "p003" / "2025-03-01.bvh")  # fmt: skip
    new_version = None
    reanalysed: list[set] = []
    for night_no, waiting in enumerate((9, 6, 3, 0), start=1):
        before, _ = _versions(tmp_path) if night_no > 1 else (None, None)
        s = _night(tmp_path, config=str(cfg), backlog=3)
        assert s["analysis_failed"] == 0, s["problems"]
        new_version = s["analysis_version"]
        assert new_version != old and s["backlog_analysed"] == 3 and s["backlog_waiting"] == waiting
        assert s["analysed"] == 3 + (night_no == 1)  # the new recording, the first night only
        rows, in_view = _versions(tmp_path)
        assert in_view == waiting == sum(1 for v in rows.values() if v[0] == old)
        # every session has all of its results, at exactly one version
        for sid, (v, _day, n_at, n_all, n_frames) in rows.items():
            assert v in (old, new_version) and n_at == n_all == n_frames, sid
        now = {sid for sid, r in rows.items() if r[0] == new_version}
        if before is not None:
            reanalysed.append(now - {sid for sid, r in before.items() if r[0] == new_version})
        index = render_index(clinic_data(tmp_path / "clinic.duckdb")[0])  # the site's front page
        if waiting:
            assert f'data-col="analysis_backlog" data-value="{waiting}"' in index
        else:
            assert 'data-col="analysis_backlog"' not in index
    # newest first: every night's sessions were recorded after the ones left waiting
    rows, _ = _versions(tmp_path)
    for earlier, later in zip(reanalysed, reanalysed[1:], strict=False):
        assert min(rows[s][1] for s in earlier) > max(rows[s][1] for s in later)
    # the lake keeps one analysis a session, the warehouse's: the old version's files are gone
    lake = tmp_path / "lake"
    assert not list(lake.glob(f"results/*/{old}/*.parquet"))
    assert len(list(lake.glob(f"results/recognitions/{new_version}/*.parquet"))) == 13
    again = _night(tmp_path, config=str(cfg), backlog=3)
    assert again["analysed"] == 0 and again["backlog_waiting"] == 0 and again["loaded_sessions"] == 0


def test_a_session_over_its_time_budget_is_recorded_once(tmp_path):
    """``TimeLimitExceeded`` was an ``OSError`` ("the lake could not be read"): a session over
    its time budget was never recorded and spent its whole budget again every night."""
    from flows.night.plans import plan_analysis
    from flows.night.tasks import analyse_one
    from flows.state import failures_in_lake
    from pipeline.config import AnalysisConfig
    from pipeline.lake import ingest_file
    from pipeline.templates import library_version

    _clinic(tmp_path, 1)
    (bvh,) = (tmp_path / "inbox").rglob("*.bvh")
    sid = ingest_file(bvh, tmp_path / "lake").session_id
    templates = tmp_path / "templates"
    cfg = AnalysisConfig()
    result = analyse_one.fn(sid, str(tmp_path / "lake"), str(templates), library_version(templates), cfg.to_dict(),
                            time_budget_s=0.001)  # fmt: skip
    assert result["kind"] == "time" and result["recorded"] is True, result
    assert "time budget of 0.001 s" in result["error"]
    from pipeline.templates import load_library
    from pipeline.versions import analysis_version

    version = analysis_version(load_library(templates).version, cfg)
    failed = failures_in_lake(tmp_path / "lake", version)
    assert failed[sid]["kind"] == "time" and failed[sid]["time_budget_s"] == 0.001
    # the next night does not try it again under the same budget; a larger one does
    assert plan_analysis([sid], set(), {}, failed, time_budget_s=0.001).new == []
    assert plan_analysis([sid], set(), {}, failed, time_budget_s=60.0).new == [sid]


def test_the_worker_draws_the_report_page_and_a_page_it_cannot_draw_costs_the_analysis_nothing(tmp_path, monkeypatch):
    """With ``predraw`` the worker stores the session's report page beside its results; when
    drawing it fails the results stand (the site draws that page) and no older page is left."""
    import flows.reports
    from flows.night.tasks import analyse_one
    from pipeline.config import AnalysisConfig
    from pipeline.lake import read_page, results_complete, superseded_files
    from pipeline.templates import library_version, load_library
    from pipeline.versions import analysis_version

    _clinic(tmp_path, 1)
    (bvh,) = (tmp_path / "inbox").rglob("*.bvh")
    from pipeline.lake import ingest_file

    lake, templates, cfg = tmp_path / "lake", tmp_path / "templates", AnalysisConfig()
    sid = ingest_file(bvh, lake).session_id
    version = analysis_version(load_library(templates).version, cfg)
    args = (sid, str(lake), str(templates), library_version(templates), cfg.to_dict())
    plain = analyse_one.fn(*args)
    assert plain["error"] is None and "report" not in plain["seconds"]
    assert read_page(lake, "report_pages", version, sid) is None
    drawn = analyse_one.fn(*args, predraw=True)
    assert drawn["error"] is None and drawn["seconds"]["report"] > 0
    page = read_page(lake, "report_pages", version, sid)
    assert page["session_id"] == sid and page["analysis_version"] == version
    assert page["html"].startswith("<!DOCTYPE html>") and f"Session report: {sid}" in page["html"]
    # the page goes with its analysis when a newer one replaces it
    assert any("report_pages" in str(f) for f in superseded_files(lake, sid, [version]))

    def broken(*a, **k):
        raise RuntimeError("a figure failed")

    monkeypatch.setattr(flows.reports, "predraw_report", broken)
    failed = analyse_one.fn(*args, predraw=True)
    assert failed["error"] is None and results_complete(lake, version, sid)
    assert read_page(lake, "report_pages", version, sid) is None


_TRY_LOCK = """
import fcntl, sys
fd = open(sys.argv[1], "a")
try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
except OSError:
    print("held")
else:
    print("free")
"""


def test_the_reports_and_the_site_are_written_under_the_night_lock(tmp_path, monkeypatch):
    """A second night (a scheduled one, ``vtrainer serve``) must not write the same report and
    site files while the first is still writing them: those steps run inside the night's lock."""
    import flows.night
    import flows.night.steps
    import flows.site
    from flows.lock import lock_paths

    seen = {}

    def probe(step):
        def run(*args, **kwargs):
            for path in lock_paths(tmp_path / "clinic.duckdb", tmp_path / "lake"):
                out = subprocess.run([sys.executable, "-c", _TRY_LOCK, str(path)], capture_output=True, text=True, check=True)
                seen.setdefault(step, []).append(out.stdout.strip())
            return 0

        return run

    monkeypatch.setattr(flows.night.steps, "_write_reports", probe("reports"))
    monkeypatch.setattr(flows.site, "build_site", probe("site"))
    (tmp_path / "inbox").mkdir()
    _clinic(tmp_path / "c", 0)
    s = flows.night.night(str(tmp_path / "inbox"), str(tmp_path / "c" / "templates"), str(tmp_path / "lake"),
                            str(tmp_path / "clinic.duckdb"), prefect=False, reports=True, site=True)  # fmt: skip
    assert s["fatal"] is None
    assert seen == {"reports": ["held", "held"], "site": ["held", "held"]}
