"""The clinic site's pure rendering: pages from DataFrames, escaping, charts, paths, writing."""

from __future__ import annotations

import datetime as dt
import os
import re
import stat
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import ParameterError
from pipeline.site import (
    ClinicData,
    patient_page,
    prune_pages,
    render_index,
    render_patient,
    render_session_placeholder,
    session_page,
    site_pages,
    sparkline,
    trend_chart,
    write_pages,
)

SID = ["0123456789abcdef", "fedcba9876543210", "00000000000000aa"]
EVIL = "<script>alert('x')</script>&"


class _Collect(HTMLParser):
    """Tags, attributes and text of a page; fails on nothing, records everything."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def parse(page: str) -> _Collect:
    p = _Collect()
    p.feed(page)
    return p


def data(*, patient="p001", notes="sore knee", worse=False, exercise="elbow_flexion") -> ClinicData:
    w = [dt.date(2025, 3, 3), dt.date(2025, 3, 10)]
    overview = pd.DataFrame([{
        "patient_id": patient, "n_sessions": 3, "n_recognised": 2, "first_recorded_on": w[0],
        "last_recorded_on": w[1] + dt.timedelta(days=1), "last_session_id": SID[2],
        "exercises": exercise, "n_needs_attention": 1, "n_worse": int(worse),
    }])  # fmt: skip
    trends = pd.DataFrame([{
        "patient_id": patient, "exercise": exercise, "n_sessions": 2, "n_weeks": 2,
        "first_week": w[0], "last_week": w[1], "last_recorded_on": w[1], "last_session_id": SID[1],
        "first_rom_deg": 60.0, "previous_rom_deg": 60.0, "last_rom_deg": 52.25, "rom_change_deg": -7.75,
        "template_rom_deg": 110.0, "last_deficit_deg": 57.75, "first_coverage": 0.6,
        "previous_coverage": 0.6, "last_coverage": 0.55, "coverage_change": -0.05, "worse": worse,
    }])  # fmt: skip
    weekly = pd.DataFrame([
        {"patient_id": patient, "exercise": exercise, "week": w[0], "iso_week": "2025-W10", "n_sessions": 1,
         "coverage": 0.6, "rom_deg": 60.0, "template_rom_deg": 110.0},
        {"patient_id": patient, "exercise": exercise, "week": w[1], "iso_week": "2025-W11", "n_sessions": 1,
         "coverage": 0.55, "rom_deg": 52.25, "template_rom_deg": 110.0},
    ])  # fmt: skip
    needs = pd.DataFrame([
        {"severity": 1, "kind": "ingest error", "patient_id": None, "session_id": None, "recorded_on": None,
         "source_path": f"/inbox/{patient}/bad{EVIL}.bvh", "detail": f"line 3: {EVIL}"},
        {"severity": 3, "kind": "not recognised", "patient_id": patient, "session_id": SID[2],
         "recorded_on": w[1] + dt.timedelta(days=1), "source_path": "/inbox/x.bvh", "detail": "moves too little"},
    ])  # fmt: skip
    sessions = pd.DataFrame([
        {"patient_id": patient, "session_id": SID[0], "recorded_on": w[0], "week": w[0], "exercise": exercise,
         "prescribed_exercise": exercise, "coverage": 0.6, "mean_session_range_deg": 60.0,
         "mean_deficit_deg": 50.0, "unsure_share": 0.2, "n_feedback": 2, "notes": notes},
        {"patient_id": patient, "session_id": SID[1], "recorded_on": w[1], "week": w[1], "exercise": exercise,
         "prescribed_exercise": None, "coverage": 0.55, "mean_session_range_deg": 52.25,
         "mean_deficit_deg": 57.75, "unsure_share": 0.3, "n_feedback": 1, "notes": None},
        {"patient_id": patient, "session_id": SID[2], "recorded_on": w[1] + dt.timedelta(days=1), "week": w[1],
         "exercise": None, "prescribed_exercise": None, "coverage": 0.1, "mean_session_range_deg": np.nan,
         "mean_deficit_deg": np.nan, "unsure_share": 1.0, "n_feedback": 0, "notes": None},
    ])  # fmt: skip
    return ClinicData(overview, trends, weekly, needs, sessions,
                      as_of=pd.Timestamp("2025-03-12 02:00", tz="UTC"))  # fmt: skip


def values(page: str, col: str) -> list[str]:
    return re.findall(rf'data-col="{col}" data-value="([^"]*)"', page)


def test_index_shows_every_patient_trend_and_the_needs_list():
    page = render_index(data(worse=True))
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert 'href="patients/p001.html"' in page
    assert f'href="sessions/session-{SID[2]}.html"' in page  # the last session and the needs row
    assert values(page, "last_rom_deg") == ["52.25"] and ">52.2°<" in page
    assert values(page, "rom_change_deg") == ["-7.75"] and "-7.8°" in page
    assert values(page, "last_coverage") == ["0.55"] and "55%" in page
    assert values(page, "worse") == ["1"] and 'class="badge worse"' in page
    assert 'data-needs="2"' in page and page.count("<tr data-kind=") == 2
    assert "data as of 2025-03-12 02:00 UTC" in page
    assert page.count('<svg class="spark"') == 2


def test_no_flag_when_not_worse():
    page = render_index(data(worse=False))
    assert values(page, "worse") == ["0"] and 'class="badge worse"' not in page


def test_everything_from_the_warehouse_is_escaped():
    d = data(notes=EVIL, exercise=f"ex{EVIL}")
    for page in site_pages(d).values():
        assert "<script>alert" not in page
        assert page.count("<script>") <= 1  # only the index's own filter
    patient = render_patient(d, "p001")
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;&amp;" in patient
    index = render_index(d)
    assert "bad&lt;script&gt;" in index


def test_pages_are_self_contained():
    for rel, page in site_pages(data()).items():
        tags = parse(page).tags
        srcs = [a.get("src") for t, a in tags if "src" in a]
        assert all(s.startswith("data:") for s in srcs), (rel, srcs)
        hrefs = [a["href"] for t, a in tags if t in ("a", "link") and "href" in a]
        assert all(not h.startswith(("http:", "https:", "//")) for h in hrefs), (rel, hrefs)
        assert "Content-Security-Policy" in page and "default-src 'none'" in page
        assert 'name="viewport"' in page


def test_patient_page_links_every_session_newest_first():
    page = render_patient(data(), "p001")
    links = re.findall(r'href="\.\./sessions/session-([0-9a-f]{16})\.html">report', page)
    assert links == [SID[2], SID[1], SID[0]]
    assert 'href="../index.html"' in page
    assert values(page, "n_sessions") == ["3"]
    assert values(page, "mean_session_range_deg")[1:] == ["52.25", "60.0"]
    assert "sore knee" in page and "none recognised" in page
    assert page.count('<svg class="chart"') == 2  # range of motion and coverage of one exercise


def test_a_routine_shows_its_timeline_above_its_segments():
    d = data()
    first = d.sessions.iloc[0].to_dict()
    # the first session was a routine: elbow flexions, then a stretch of no exercise
    seg0 = {**first, "segment": 0, "n_segments": 2, "segment_start_s": 1.0, "segment_end_s": 9.5, "duration_s": 20.0, "n_repetitions": 4}
    seg1 = {**first, "segment": 1, "n_segments": 2, "segment_start_s": 11.0, "segment_end_s": 18.0, "duration_s": 20.0,
            "n_repetitions": None, "exercise": None, "coverage": 0.1}  # fmt: skip
    d = ClinicData(d.overview, d.trends, d.weekly, d.needs, pd.concat([pd.DataFrame([seg0, seg1]), d.sessions.iloc[1:]], ignore_index=True),
                   as_of=d.as_of)  # fmt: skip
    page = render_patient(d, "p001")
    assert page.count('<tr class="routine"') == 1
    routine = page.index(f'<tr class="routine" data-routine="{SID[0]}">')
    rows = [m.start() for m in re.finditer(f'<tr data-session="{SID[0]}"', page)]
    assert len(rows) == 2 and routine < rows[0]  # the timeline, then each segment's row
    assert re.findall(r'<rect class="segment" data-exercise="([^"]*)"', page) == ["elbow_flexion", ""]
    assert "1.0–9.5 s elbow flexion ×4; 11.0–18.0 s no exercise" in page
    assert "1.0–9.5 s, 4 repetitions" in page


def test_same_rows_give_the_same_bytes():
    a, b = site_pages(data()), site_pages(data())
    assert a == b


def test_empty_clinic():
    empty = pd.DataFrame()
    d = ClinicData(empty, empty, empty, empty, empty, as_of=None)
    page = render_index(d)
    assert "Nothing needs a look." in page and "No sessions in the warehouse yet." in page
    assert set(site_pages(d)) == {"index.html"}


def test_paths_never_leave_the_site_folder():
    assert patient_page("p001") == "patients/p001.html"
    assert patient_page(None) == patient_page(float("nan")) == "patients/_unassigned.html"
    odd = patient_page("../../etc/passwd")
    assert re.fullmatch(r"patients/_[0-9a-f]{16}\.html", odd)
    assert session_page(SID[0]) == f"sessions/session-{SID[0]}.html"
    with pytest.raises(ValueError, match="16 lowercase hex"):
        session_page("../x")


def test_placeholder_says_why():
    page = render_session_placeholder({"session_id": SID[0], "patient_id": "p001", "source_path": "a.bvh"},
                                      f"BvhError: {EVIL}")  # fmt: skip
    assert 'data-placeholder="1"' in page and "BvhError: &lt;script&gt;" in page
    assert 'href="../patients/p001.html"' in page and 'href="../index.html"' in page


def test_sparkline_gaps_and_labels():
    svg = sparkline([1.0, None, 3.0, 4.0], label="range <deg>")
    assert svg.count("<polyline") == 2  # the gap splits the line
    assert 'aria-label="range &lt;deg&gt;: 1.0, none, 3.0, 4.0"' in svg
    assert "<circle" in svg
    assert "<polyline" not in sparkline([None, float("nan")], label="x")
    flat = sparkline([2.0, 2.0], label="x")
    assert "nan" not in flat.lower().replace('aria-label', '')


def test_trend_chart_draws_reference_and_points():
    svg = trend_chart(["W10", "W11"], [50.0, 60.0], label="rom", unit="°", points=[(0, 49.0), (1, 61.0)],
                      reference=110.0, reference_label="template")  # fmt: skip
    assert "stroke-dasharray" in svg and "template 110.0°" in svg
    assert svg.count("<circle") == 4 and "W10" in svg and "W11" in svg
    assert "no values" in trend_chart([], [], label="x", unit="%")


def test_write_pages_skips_unchanged_and_keeps_modes(tmp_path):
    old = os.umask(0o022)
    try:
        pages = {"index.html": "<p>a</p>", "patients/p1.html": "<p>b</p>"}
        written, unchanged = write_pages(pages, tmp_path / "site")
        assert sorted(written) == ["index.html", "patients/p1.html"] and unchanged == []
        f = tmp_path / "site" / "patients" / "p1.html"
        assert stat.S_IMODE(f.stat().st_mode) == 0o660
        assert stat.S_IMODE(f.parent.stat().st_mode) == 0o770
        mtime = f.stat().st_mtime_ns
        written, unchanged = write_pages({**pages, "index.html": "<p>c</p>"}, tmp_path / "site")
        assert written == ["index.html"] and unchanged == ["patients/p1.html"]
        assert f.stat().st_mtime_ns == mtime
    finally:
        os.umask(old)
    with pytest.raises(ParameterError, match="plain relative path"):
        write_pages({"../x.html": "no"}, tmp_path / "site")


def test_prune_removes_only_stale_generated_pages(tmp_path):
    write_pages({"patients/a.html": "a", "patients/b.html": "b", f"sessions/session-{SID[0]}.html": "s",
                 "notes.txt": "mine"}, tmp_path)  # fmt: skip
    removed = prune_pages(tmp_path, {"patients/a.html"})
    assert removed == ["patients/b.html", f"sessions/session-{SID[0]}.html"]
    assert (tmp_path / "patients/a.html").is_file() and (tmp_path / "notes.txt").is_file()
