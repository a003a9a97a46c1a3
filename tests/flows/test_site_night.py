"""The clinic site of a fresh small demo night, checked against SQL and opened in a real browser.

One module-scoped night: ``vtrainer nightly`` (the CLI, so the site is written by default), on
Dask alone as ``make run`` runs it (test_nightly's D writes the site of a Prefect night), over a
two-patient demo clinic with a rejected session and a truncated file. Then:

- the site holds a page per patient and a real report per session, files 0o660;
- the "needs a look" list is exactly the demo's rejected and failed recordings;
- the numbers on the pages equal the views' (patient_overview, patient_trends, patient_progress);
- a second build rewrites nothing;
- in headless Chromium (Debian's package, driven by playwright): the index, a patient and a
  session report load with no console error, no failed request, no broken image or link; every
  patient and session is reachable from the index in at most two clicks; the patient filter
  works; screenshots are saved. Without playwright or a Chromium these skip with the reason
  (``VTRAINER_REQUIRE_BROWSER=1``, set by ``.ci/run``, turns the skip into a failure).
"""

from __future__ import annotations

import functools
import hashlib
import http.server
import os
import re
import stat
import threading
from pathlib import Path

import pytest

from scripts.site_screenshots import TABLET, chromium_path, launch_chromium

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(900),
    pytest.mark.filterwarnings("ignore:The opentelemetry._logs module is deprecated:DeprecationWarning"),
]



# ---------------------------------------------------------------------------- the night


@pytest.fixture(scope="module")
def night(tmp_path_factory):
    from flows.cli import main
    from flows.demo_clinic import make_demo_clinic

    root = tmp_path_factory.mktemp("site-night")
    manifest = make_demo_clinic(root, n_patients=2, n_weeks=1, seed=3)
    argv = ["nightly", "--inbox", str(root / "inbox"), "--templates", str(root / "templates"),
            "--lake", str(root / "lake"), "--warehouse", str(root / "clinic.duckdb"), "--workers", "1"]  # fmt: skip
    rc = main(argv)  # on Dask alone, as `make run` (the site of a Prefect night: test_nightly's D)
    assert rc == 0
    return {"root": root, "manifest": manifest, "warehouse": root / "clinic.duckdb", "site": root / "site"}


def sql(night, query, params=None):
    from warehouse import run_sql

    return run_sql(night["warehouse"], query, params, date_as_object=True)


def values(page: str, col: str) -> list[float]:
    return [float(v) for v in re.findall(rf'data-col="{col}" data-value="([^"]+)"', page)]


def test_the_night_writes_the_site(night):
    site = night["site"]
    sessions = sql(night, "SELECT session_id, patient_id FROM sessions ORDER BY session_id")
    assert len(sessions) >= 4
    assert (site / "index.html").is_file()
    for pid in sessions.patient_id.unique():
        assert (site / "patients" / f"{pid}.html").is_file()
    recognised = set(sql(night, "SELECT session_id FROM recognitions WHERE exercise IS NOT NULL").session_id)
    assert 0 < len(recognised) < len(sessions)
    for sid in sessions.session_id:
        page = (site / "sessions" / f"session-{sid}.html").read_text()
        assert 'data-placeholder="1"' not in page, sid
        assert page.count('<svg class="figure"') == 7, sid  # the seven figures of a report
        # the matrices drawn from the analysis' stored pictures (no analysis is run for a
        # report): the library's, and for an aligned session its D, posterior and deviations
        assert page.count("data:image/png;base64,") == (4 if sid in recognised else 1), sid
        assert "feedback and deviations from</td><td>warehouse" in page, sid
    for f in site.rglob("*"):
        if f.is_file():
            assert stat.S_IMODE(f.stat().st_mode) == 0o660, f


def _session_id(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def test_needs_a_look_is_exactly_the_rejected_and_failed_recordings(night):
    root, manifest = night["root"], night["manifest"]
    rejected = {_session_id(root / s["path"]) for s in manifest["sessions"] if not s["in_library"]}
    failed = {str(root / p) for p in manifest["bad_files"]}
    assert len(rejected) == 1 and len(failed) == 1
    index = (night["site"] / "index.html").read_text()
    rows = re.findall(r'<tr data-kind="([^"]*)" data-session="([^"]*)" data-source="([^"]*)"', index)
    assert sorted((k, s or src) for k, s, src in rows) == sorted(
        [("ingest error", *failed), ("not recognised", *rejected)]
    )
    view = sql(night, "SELECT kind, coalesce(session_id, source_path) AS what FROM needs_attention")
    assert sorted(zip(view.kind, view.what, strict=True)) == sorted((k, s or src) for k, s, src in rows)


def test_page_numbers_equal_sql(night):
    site = night["site"]
    index = (site / "index.html").read_text()
    over = sql(night, "SELECT * FROM patient_overview ORDER BY patient_id NULLS LAST")
    trends = sql(night, "SELECT * FROM patient_trends ORDER BY patient_id NULLS LAST, exercise")
    cells = [float(v) for v in re.findall(r'<td class="num" data-col="n_sessions" data-value="([^"]+)"', index)]
    assert cells == list(over.n_sessions)
    assert values(index, "clinic_sessions") == [over.n_sessions.sum()]
    assert values(index, "clinic_patients") == [len(over)]
    assert values(index, "n_needs_attention") == list(over.n_needs_attention)
    assert values(index, "last_rom_deg") == pytest.approx(list(trends.last_rom_deg), abs=1e-12)
    assert values(index, "last_coverage") == pytest.approx(list(trends.last_coverage), abs=1e-12)
    shown = re.findall(r'data-col="last_rom_deg" data-value="[^"]+">([^<]+)<', index)
    assert shown == [f"{v:.1f}°" for v in trends.last_rom_deg]
    for pid in over.patient_id:
        page = (site / "patients" / f"{pid}.html").read_text()
        rows = sql(night, "SELECT * FROM patient_progress WHERE patient_id = ? "
                          "ORDER BY recorded_on DESC, session_id DESC", [pid])  # fmt: skip
        assert re.findall(r'<tr data-session="([0-9a-f]{16})"', page) == list(rows.session_id)
        cov = [v for v in rows.coverage]
        assert values(page, "coverage") == pytest.approx(cov, abs=1e-12)
        shown = re.findall(r'data-col="coverage" data-value="[^"]*">([^<]+)<', page)
        assert shown == [f"{100 * v:.0f}%" for v in cov]


_STAMP = re.compile(r"Generated \d{4}-\d\d-\d\d \d\d:\d\d UTC")


def test_the_site_pages_are_the_ones_the_workers_drew_and_equal_the_warehouse_report(night, tmp_path):
    """The workers draw each report while its analysis is in memory; the site copies those pages,
    and each is the page `vtrainer report` draws from the warehouse (but its time stamp)."""
    from flows.reports import session_report
    from pipeline.lake import read_page

    root = night["root"]
    rows = sql(night, "SELECT session_id, analysis_version FROM recognitions ORDER BY session_id")
    assert len(rows) >= 4
    for sid, version in rows.itertuples(index=False):
        page = read_page(root / "lake", "report_pages", version, sid)
        assert page is not None, sid
        on_site = (night["site"] / "sessions" / f"session-{sid}.html").read_text(encoding="utf-8")
        assert on_site == page["html"]
        drawn = session_report(sid, warehouse=night["warehouse"], lake=root / "lake", templates=root / "templates",
                               out=tmp_path).read_text(encoding="utf-8")  # fmt: skip
        assert "<td>feedback and deviations from</td><td>warehouse</td>" in drawn
        assert _STAMP.sub("", drawn) == _STAMP.sub("", on_site), sid


def test_a_page_drawn_for_other_session_facts_is_drawn_again(night, tmp_path):
    """A pre-drawn page whose inputs no longer match (here: tampered, as a changed sidecar would
    leave it) is not copied: the site draws that report from the warehouse."""
    from flows.site import build_site
    from pipeline.lake import read_page, write_page

    root = night["root"]
    sid, version = sql(night, "SELECT session_id, analysis_version FROM recognitions ORDER BY session_id").iloc[0]
    page = read_page(root / "lake", "report_pages", version, sid)
    said = []
    try:
        write_page(root / "lake", "report_pages", {**page, "inputs": page["inputs"].replace("warehouse", "elsewhere"),
                                                    "html": "STALE"})  # fmt: skip
        r = build_site(night["warehouse"], tmp_path / "site", lake=root / "lake", templates=root / "templates",
                       say=said.append)  # fmt: skip
    finally:
        write_page(root / "lake", "report_pages", page)
    n = len(sql(night, "SELECT * FROM sessions"))
    assert len(r.reports_written) == n and not r.placeholders
    assert f"site: {n - 1} session report(s) as the night's workers drew them" in said
    assert "site: drawing 1 session report(s)" in said
    drawn = (tmp_path / "site" / "sessions" / f"session-{sid}.html").read_text(encoding="utf-8")
    assert "STALE" not in drawn and _STAMP.sub("", drawn) == _STAMP.sub("", page["html"])


def test_a_second_build_rewrites_nothing(night):
    from flows.site import build_site

    site = night["site"]
    before = {f: f.stat().st_mtime_ns for f in site.rglob("*.html")}
    r = build_site(night["warehouse"], site, lake=night["root"] / "lake", templates=night["root"] / "templates")
    assert r.pages_written == [] and r.reports_written == [] and not r.placeholders
    assert r.reports_kept == len(sql(night, "SELECT * FROM sessions"))
    assert {f: f.stat().st_mtime_ns for f in site.rglob("*.html")} == before


def test_make_run_ends_with_the_index_page(tmp_path, capsys, monkeypatch):
    """``make run`` is ``vtrainer demo --run`` in the checkout, with the default ``./data``: on a
    fresh data folder its last line names the clinic site's index, which exists (the issue: a
    therapist must be told where to look). The default is relative; the night's paths are made
    absolute (a fresh clone's `make run` once stopped there, comparing the two). No Prefect API,
    as in `make run`: the night's steps on Dask alone."""
    from flows.cli import main

    for k in [k for k in os.environ if k.startswith("VTRAINER_")]:
        monkeypatch.delenv(k)
    monkeypatch.chdir(tmp_path)
    data = tmp_path / "data"
    rc = main(["demo", "--run", "--patients", "1", "--weeks", "1", "--workers", "1"])
    out = capsys.readouterr().out
    assert rc == 0, out
    last = out.strip().splitlines()[-1]
    assert last == f"clinic site (open it in a browser): {(data / 'site' / 'index.html').resolve()}", last
    assert (data / "site" / "index.html").is_file()


# ---------------------------------------------------------------------------- the browser


def _skip_or_fail(reason: str):
    if os.environ.get("VTRAINER_REQUIRE_BROWSER") == "1":
        pytest.fail(f"{reason} (VTRAINER_REQUIRE_BROWSER=1)")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError:
        _skip_or_fail("playwright is not installed (pip install -e '.[dev]')")
    exe = chromium_path()
    if exe is None:
        _skip_or_fail("no Chromium found: apt-get install chromium (Debian), or set VTRAINER_CHROMIUM")
    with sync_playwright() as p:
        try:
            b = launch_chromium(p, exe)
        except Error as exc:
            _skip_or_fail(f"Chromium at {exe} does not start: {' '.join(str(exc).split())[:300]}")
        yield b
        b.close()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # keep the test output clean
        pass


@pytest.fixture(scope="module")
def served(night):
    """The site folder behind a plain web server on 127.0.0.1 (any web server must do)."""
    handler = functools.partial(_Quiet, directory=str(night["site"]))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/"
    finally:
        server.shutdown()
        server.server_close()


class Visit:
    """One tab that records console errors, page errors and failed requests."""

    def __init__(self, browser):
        self.context = browser.new_context(viewport=TABLET)
        self.page = self.context.new_page()
        self.problems: list[str] = []
        self.page.on("console", lambda m: m.type == "error" and self.problems.append(f"console: {m.text}"))
        self.page.on("pageerror", lambda e: self.problems.append(f"page error: {e}"))
        self.page.on("requestfailed", lambda r: self.problems.append(f"request failed: {r.url} {r.failure}"))
        self.page.on("response", lambda r: r.status >= 400 and self.problems.append(f"HTTP {r.status}: {r.url}"))

    def open(self, url: str):
        response = self.page.goto(url, wait_until="load")
        assert response is None or response.ok, url
        return self.page

    def check(self):
        """No problem so far, and every image on the page decoded."""
        broken = self.page.evaluate(
            "Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0).map(i => i.alt || i.src.slice(0, 60))"
        )
        assert broken == [], f"broken images on {self.page.url}: {broken}"
        assert self.problems == [], self.problems

    def links(self) -> list[str]:
        return self.page.evaluate("Array.from(document.querySelectorAll('a[href]')).map(a => a.href)")

    def close(self):
        self.context.close()


def _page_url(url: str) -> str:
    return url.split("#", 1)[0]


def test_browser_index_patient_and_report(browser, served, night, tmp_path):
    v = Visit(browser)
    try:
        index = v.open(served + "index.html")
        assert index.title() == "Clinic overview"
        v.check()
        index.screenshot(path=str(tmp_path / "index.png"), full_page=True)
        n_needs = index.locator("table.needs tbody tr").count()
        assert n_needs == len(sql(night, "SELECT * FROM needs_attention"))

        first = sql(night, "SELECT min(patient_id) AS p FROM sessions")["p"].iloc[0]
        index.get_by_role("link", name=first, exact=True).first.click()
        index.wait_for_load_state("load")
        assert index.url.endswith(f"patients/{first}.html")
        assert index.locator("h1").inner_text() == f"Patient {first}"
        assert index.locator("svg.chart").count() >= 2
        v.check()
        index.screenshot(path=str(tmp_path / "patient.png"), full_page=True)

        index.locator("table.sessions a").first.click()
        index.wait_for_load_state("load")
        assert "/sessions/session-" in index.url and index.title().startswith("Session report")
        figures = index.locator("figure svg.figure")
        assert figures.count() == 7
        assert all(figures.nth(k).bounding_box()["width"] > 300 for k in range(7))
        v.check()
        index.screenshot(path=str(tmp_path / "report.png"))
    finally:
        v.close()
    for name in ("index", "patient", "report"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000


def test_browser_a_routine_at_a_glance(browser, served, night):
    # the demo's routine: both of a patient's exercises in one recording, cut into two segments
    routine = next(e for e in night["manifest"]["sessions"] if e.get("routine"))
    sid = sql(night, "SELECT session_id FROM sessions WHERE source_path LIKE ?", [f"%{routine['path']}"])["session_id"].iloc[0]
    segs = sql(night, "SELECT * FROM session_segments WHERE session_id = ? ORDER BY segment", [sid])
    assert list(segs.exercise.dropna()) == [r["exercise"] for r in routine["routine"]]
    v = Visit(browser)
    try:
        page = v.open(served + f"patients/{routine['patient_id']}.html")
        bar = page.locator(f'tr.routine[data-routine="{sid}"] svg.timeline')
        assert bar.is_visible() and bar.bounding_box()["width"] > 300
        assert bar.locator("rect.segment").count() == len(segs)
        assert page.locator(f'tr[data-session="{sid}"]').count() == len(segs)
        v.check()
        page.locator(f'tr[data-session="{sid}"] a').first.click()
        page.wait_for_load_state("load")
        assert page.url.endswith(f"session-{sid}.html")
        section = page.locator("section[data-routine]")
        assert section.locator("svg.timeline rect.segment").count() == len(segs)
        assert section.locator("tr[data-segment]").count() == len(segs)
        names = [r["exercise"].replace("_", " ") for r in routine["routine"]]
        headings = page.locator("h3").all_inner_texts()
        said = [h.split(": ")[1].split(",")[0] for h in headings]
        assert [h for h in said if h != "no exercise"] == names and len(said) == len(segs), headings
        v.check()
    finally:
        v.close()


def test_browser_every_patient_and_session_within_two_clicks(browser, served, night):
    """Breadth-first over links from the index: each page opens cleanly, none is missing, and
    depth two reaches every patient's page and every session's report."""
    v = Visit(browser)
    seen: dict[str, int] = {}
    try:
        frontier = [served + "index.html"]
        seen[frontier[0]] = 0
        for depth in (1, 2):
            nxt = []
            for url in frontier:
                v.open(url)
                v.check()
                for link in v.links():
                    target = _page_url(link)
                    assert target.startswith(served), f"{url} links outside the site: {link}"
                    if target not in seen:
                        seen[target] = depth
                        nxt.append(target)
            frontier = [u for u in nxt if u.endswith(".html") and "/sessions/" not in u]
            for url in nxt:
                if "/sessions/" in url:  # open each report once: it must exist and load cleanly
                    v.open(url)
                    v.check()
    finally:
        v.close()
    sessions = sql(night, "SELECT session_id, patient_id FROM sessions")
    for pid in sessions.patient_id.unique():
        assert seen.get(served + f"patients/{pid}.html", 9) <= 1
    for sid in sessions.session_id:
        assert seen.get(served + f"sessions/session-{sid}.html", 9) <= 2, sid


def test_browser_from_a_file_share(browser, night):
    """Opened as a file (no web server): clean, and the patient filter hides the others."""
    v = Visit(browser)
    try:
        page = v.open((night["site"] / "index.html").resolve().as_uri())
        v.check()
        rows = page.locator("#patients tbody tr")
        assert rows.count() == 2
        box = page.locator("#filter")
        assert box.is_visible()
        box.fill("p002")
        assert page.locator("#patients tbody tr:visible").count() == 1
        assert page.locator("#patients tbody tr:visible").get_attribute("data-patient") == "p002"
        box.fill("")
        assert page.locator("#patients tbody tr:visible").count() == 2
        v.check()
    finally:
        v.close()


def test_browser_pages_fit_a_tablet_held_upright(browser, served, night):
    """Readable on a tablet: held upright (768 px wide) no page scrolls sideways; wide tables
    scroll inside their own box."""
    first = sql(night, "SELECT min(patient_id) AS p FROM sessions")["p"].iloc[0]
    sid = sql(night, "SELECT min(session_id) AS s FROM sessions")["s"].iloc[0]
    context = browser.new_context(viewport={"width": 768, "height": 1024})
    try:
        page = context.new_page()
        for rel in ("index.html", f"patients/{first}.html", f"sessions/session-{sid}.html"):
            page.goto(served + rel, wait_until="load")
            width = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
            assert width[0] <= width[1], f"{rel} is {width[0]} px wide on a {width[1]} px tablet"
    finally:
        context.close()
