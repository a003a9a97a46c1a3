"""The clinic site's pages: warehouse rows in (DataFrames), self-contained HTML out.

Public API
----------
- :class:`ClinicData` : the rows every page is drawn from (the warehouse's views, unchanged).
- :func:`render_index` : every patient and the "needs a look" list.
- :func:`render_patient` : one patient: trends per exercise and every session, linked to its
  report.
- :func:`render_session_placeholder` : the page a session's link leads to when its report
  cannot be drawn (says why).
- :func:`site_pages` : ``{relative path: html}`` of the index and every patient page.
- :func:`patient_page`, :func:`session_page` : where a patient's page and a session's report
  live, relative to the site folder.

Pages carry no script but a small patient filter on the index, load nothing (a
Content-Security-Policy allows only inline styles, inline script and ``data:`` images), use
inline SVG for charts, and escape every text from the warehouse. A page holds no time of its
own making: the same rows give the same bytes, so unchanged pages are not rewritten. Numbers
shown carry their exact value in ``data-value`` (and the view's column in ``data-col``), so a
test can hold a page to SQL.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import html
import math
from dataclasses import dataclass

import pandas as pd

from pipeline.ids import is_patient_id, is_session_id
from pipeline.site.svg import sparkline, timeline, trend_chart

__all__ = [
    "ClinicData",
    "patient_page",
    "render_index",
    "render_patient",
    "render_session_placeholder",
    "session_page",
    "site_pages",
]


#: badge colour class per needs_attention kind (unknown kinds get the neutral one)
_KIND_CLASS = {
    "ingest error": "bad",
    "analysis error": "bad",
    "not analysed": "bad",
    "not recognised": "warn",
    "not the prescribed exercise": "warn",
    "low confidence": "info",
}

_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"

_CSS = """
:root{--ink:#1a202c;--muted:#4a5568;--line:#e2e8f0;--bg:#fff;--head:#f7fafc;--link:#2b6cb0}
*{box-sizing:border-box}
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1200px;
padding:1rem 1.25rem 3rem;color:var(--ink);background:var(--bg);line-height:1.45;font-size:16px}
h1{font-size:1.6rem;margin:.4rem 0 .2rem}h2{font-size:1.2rem;margin:2rem 0 .6rem;padding-bottom:.25rem;
border-bottom:2px solid var(--line)}h3{font-size:1.05rem;margin:1.2rem 0 .4rem}
a{color:var(--link)}a:focus-visible{outline:3px solid #90cdf4}
.sub{color:var(--muted);margin:0 0 .6rem}.crumbs{margin:.2rem 0 .6rem}.crumbs a{display:inline-block;padding:.4rem 0}
nav.jump a{display:inline-block;margin-right:1rem;padding:.4rem 0}
.wrap{overflow-x:auto;-webkit-overflow-scrolling:touch;border:1px solid var(--line);border-radius:6px}
table{border-collapse:collapse;width:100%;font-size:.95rem}
th,td{padding:.55rem .7rem;text-align:left;vertical-align:top;border-bottom:1px solid var(--line)}
th{background:var(--head);font-weight:600;white-space:nowrap}th.wide{white-space:normal}tbody tr:last-child td{border-bottom:0}
td.num,th.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
td a{display:inline-block;padding:.15rem 0;min-height:1.6rem}
.badge{display:inline-block;border-radius:999px;padding:.1rem .6rem;font-size:.85rem;font-weight:600;
white-space:nowrap;border:1px solid transparent}
.badge.bad{background:#fed7d7;color:#822727;border-color:#feb2b2}
.badge.warn{background:#fefcbf;color:#744210;border-color:#faf089}
.badge.info{background:#e2e8f0;color:#2d3748;border-color:#cbd5e0}
.badge.worse{background:#c53030;color:#fff}.badge.ok{background:#c6f6d5;color:#22543d}
.trend{display:flex;flex-wrap:wrap;gap:.3rem 1.2rem;align-items:center;padding:.3rem 0}
.trend>div:first-child{flex:0 0 10.5rem}.trend+.trend{border-top:1px dashed var(--line)}
.trend .ex{font-weight:600}.metric{display:flex;align-items:center;gap:.4rem;white-space:nowrap}
.metric .k{color:var(--muted);font-size:.85rem;width:4.2rem}.chg{color:var(--muted);font-size:.85rem}
svg.spark{vertical-align:middle}svg.timeline{width:100%;max-width:640px;height:auto;display:block}svg.chart{width:100%;max-width:640px;height:auto;display:block}
svg .axis{font-size:13px;fill:#4a5568}
.charts{display:grid;grid-template-columns:repeat(auto-fit,minmax(300px,1fr));gap:1rem}
.facts{display:flex;flex-wrap:wrap;gap:.5rem 1.5rem;margin:.4rem 0 .8rem;padding:0;list-style:none}
.facts .k{color:var(--muted);font-size:.85rem;display:block}.facts li{font-size:1.05rem}
figure{margin:0}figcaption{color:var(--muted);font-size:.85rem;margin-top:.2rem}td.date{white-space:nowrap}
.detail{max-width:38rem}code{font-size:.85rem;word-break:break-all}
.empty{padding:.8rem 1rem;color:var(--muted)}
.note{margin:.4rem 0 .8rem;padding:.5rem .8rem;border-left:3px solid var(--muted);color:var(--muted)}
input[type=search]{font:inherit;padding:.5rem .7rem;width:min(100%,22rem);margin:0 0 .6rem;
border:1px solid #a0aec0;border-radius:6px}
footer{margin-top:2.5rem;color:var(--muted);font-size:.85rem}
@media (max-width:900px){body{padding:.75rem}th,td{padding:.5rem .45rem}.trend>div:first-child{flex-basis:100%}}
"""

_FILTER_JS = """
(function(){var f=document.getElementById("filter");if(!f)return;f.hidden=false;
f.addEventListener("input",function(){var q=f.value.trim().toLowerCase();
document.querySelectorAll("#patients tbody tr").forEach(function(r){
r.hidden=q!==""&&(r.getAttribute("data-patient")||"").toLowerCase().indexOf(q)<0;});});})();
"""


@dataclass(frozen=True)
class ClinicData:
    """What the site shows, as the warehouse's views return it.

    Attributes
    ----------
    overview : DataFrame
        ``patient_overview`` rows, in page order.
    trends : DataFrame
        ``patient_trends`` rows.
    weekly : DataFrame
        ``weekly_progress`` rows, oldest week first.
    needs : DataFrame
        ``needs_attention`` rows, in page order.
    sessions : DataFrame
        ``patient_progress`` rows with the session's ``notes``.
    as_of : datetime or None
        the newest time the warehouse records (ingest, decision or error), shown as "data as of".
    backlog : int
        sessions whose stored analysis waits to be re-analysed with the current one
        (``analysis_backlog``): they show their earlier results meanwhile.
    """

    overview: pd.DataFrame
    trends: pd.DataFrame
    weekly: pd.DataFrame
    needs: pd.DataFrame
    sessions: pd.DataFrame
    as_of: object = None
    backlog: int = 0


# ------------------------------------------------------------------ paths


def patient_page(patient_id) -> str:
    """The patient's page relative to the site folder: ``patients/<id>.html`` for an id of
    ``[A-Za-z0-9][A-Za-z0-9_-]{0,63}``, ``patients/_unassigned.html`` for sessions without a
    patient, and ``patients/_<hash>.html`` for any other id (never a path outside the folder)."""
    if _missing(patient_id):
        return "patients/_unassigned.html"
    pid = str(patient_id)
    if is_patient_id(pid):
        return f"patients/{pid}.html"
    return f"patients/_{hashlib.sha256(pid.encode()).hexdigest()[:16]}.html"


def session_page(session_id: str) -> str:
    """The session's report relative to the site folder: ``sessions/session-<id>.html`` (the
    name :func:`flows.reports.session_report` gives it)."""
    if not is_session_id(session_id):
        raise ValueError(f"session_id={session_id!r}, must be 16 lowercase hex digits")
    return f"sessions/session-{session_id}.html"


# ------------------------------------------------------------------ formatting


def _missing(v) -> bool:
    if v is None or v is pd.NaT or v is pd.NA:
        return True
    try:
        return isinstance(v, float) and math.isnan(v)
    except TypeError:
        return False


def _num(v) -> float | None:
    if _missing(v):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _e(v) -> str:
    return html.escape("–" if _missing(v) else str(v))


def _date(v) -> str:
    if _missing(v):
        return "–"
    if isinstance(v, pd.Timestamp):
        v = v.date()
    if isinstance(v, _dt.datetime):
        v = v.date()
    return html.escape(str(v))


def _when(v) -> str:
    if _missing(v):
        return "–"
    ts = pd.Timestamp(v)
    if ts.tzinfo is not None:
        ts = ts.tz_convert("UTC")
    return html.escape(ts.strftime("%Y-%m-%d %H:%M") + " UTC")


def _exercise(name) -> str:
    return "–" if _missing(name) else html.escape(str(name).replace("_", " "))


def _fmt(v, kind: str) -> str:
    f = _num(v)
    if f is None:
        return "–"
    return {
        "deg": f"{f:.1f}°",
        "dchg": f"{f:+.1f}°",
        "share": f"{100 * f:.0f}%",
        "pchg": f"{100 * f:+.0f} pts",
        "int": f"{int(round(f))}",
        "score": f"{f:.2f}",
    }[kind]


def _value_attr(v, kind: str = "") -> str:
    """The exact value for ``data-value``: ``repr`` of the float, a count as an integer."""
    f = _num(v)
    if f is None:
        return ""
    return str(int(f)) if kind == "int" and f.is_integer() else repr(f)


def _cell(col: str, v, kind: str) -> str:
    """A number cell: the shown text, the exact value and the view's column."""
    return f'<td class="num" data-col="{col}" data-value="{_value_attr(v, kind)}">{_fmt(v, kind)}</td>'


def _span(col: str, v, kind: str, cls: str = "v") -> str:
    return f'<span class="{cls}" data-col="{col}" data-value="{_value_attr(v, kind)}">{_fmt(v, kind)}</span>'


def _rows(df: pd.DataFrame | None) -> list[dict]:
    if df is None or len(df) == 0:
        return []
    return df.to_dict("records")


def _same(a, b) -> bool:
    return (_missing(a) and _missing(b)) or (not _missing(a) and not _missing(b) and str(a) == str(b))


def _page(title: str, body: str, *, script: str = "") -> str:
    tail = f"<script>{script}</script>\n" if script else ""
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">\n'
        '<link rel="icon" href="data:,">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"{body}\n{tail}</body>\n</html>\n"
    )


def _badge(kind) -> str:
    k = "" if _missing(kind) else str(kind)
    return f'<span class="badge {_KIND_CLASS.get(k, "info")}">{html.escape(k)}</span>'


def _worse_badge(worse) -> str:
    if not _missing(worse) and bool(worse):
        return '<span class="badge worse" data-col="worse" data-value="1">▼ worse</span>'
    return '<span data-col="worse" data-value="0"></span>'


# ------------------------------------------------------------------ parts


def _detail(detail, source_path) -> str:
    """The problem's text, escaped; an error that starts with its file's path loses the path
    (the row shows the file beside it): ``/in/p1/x.bvh:186: Frames...`` -> ``line 186: Frames...``."""
    if _missing(detail):
        return "–"
    text = str(detail)
    if not _missing(source_path) and text.startswith(f"{source_path}:"):
        rest = text[len(str(source_path)) + 1 :].lstrip()
        text = f"line {rest}" if rest[:1].isdigit() else rest
    return html.escape(text)


def _needs_table(rows: list[dict], *, prefix: str, show_patient: bool = True) -> str:
    if not rows:
        return '<p class="empty" data-needs="0">Nothing needs a look.</p>'
    head = ["What"] + (["Patient"] if show_patient else []) + ["Recorded", "Session or file", "Details"]
    out = []
    for r in rows:
        sid = r.get("session_id")
        cells = [f"<td>{_badge(r.get('kind'))}</td>"]
        if show_patient:
            pid = r.get("patient_id")
            cells.append("<td>–</td>" if _missing(pid) and _missing(sid) else
                         f'<td><a href="{prefix}{patient_page(pid)}">{_e(pid if not _missing(pid) else "no patient")}</a></td>')  # fmt: skip
        cells.append(f'<td class="date">{_date(r.get("recorded_on"))}</td>')
        if not _missing(sid) and is_session_id(str(sid)):
            cells.append(f'<td><a href="{prefix}{session_page(str(sid))}">session {_e(sid)}</a></td>')
        else:
            src = r.get("source_path")
            short = "/".join(str(src).replace("\\", "/").split("/")[-2:]) if not _missing(src) else src
            cells.append(f'<td><code title="{_e(src)}">{_e(short)}</code></td>')
        cells.append(f'<td class="detail">{_detail(r.get("detail"), r.get("source_path"))}</td>')
        attrs = (f'data-kind="{_e(r.get("kind"))}" data-session="{"" if _missing(sid) else _e(sid)}" '
                 f'data-source="{_e(r.get("source_path"))}"')  # fmt: skip
        out.append(f"<tr {attrs}>" + "".join(cells) + "</tr>")
    ths = "".join(f"<th>{h}</th>" for h in head)
    return (f'<div class="wrap"><table class="needs" data-needs="{len(rows)}"><thead><tr>{ths}</tr></thead>'
            f"<tbody>{''.join(out)}</tbody></table></div>")  # fmt: skip


def _weekly_of(data: ClinicData, patient_id, exercise) -> pd.DataFrame:
    w = data.weekly
    if w is None or len(w) == 0:
        return pd.DataFrame()
    pid_ok = w["patient_id"].isna() if _missing(patient_id) else (w["patient_id"] == patient_id)
    return w[pid_ok & (w["exercise"] == exercise)].sort_values("week")


def _trend_block(t: dict, weekly: pd.DataFrame) -> str:
    worse = not _missing(t.get("worse")) and bool(t.get("worse"))
    ex = t.get("exercise")
    rom = sparkline(list(weekly.get("rom_deg", [])), label=f"{ex}: range of motion by week, degrees",
                    worse=worse, width=100)  # fmt: skip
    cov = sparkline([None if _num(v) is None else 100 * float(v) for v in weekly.get("coverage", [])],
                    label=f"{ex}: coverage by week, percent", fmt=".0f", worse=worse, width=100)  # fmt: skip
    return (
        f'<div class="trend" data-patient="{_e(t.get("patient_id"))}" data-exercise="{_e(ex)}">'
        f'<div><span class="ex">{_exercise(ex)}</span> {_worse_badge(t.get("worse"))}<br>'
        f'<span class="chg">{_span("n_sessions", t.get("n_sessions"), "int", "n")} sessions, '
        f'{_span("n_weeks", t.get("n_weeks"), "int", "n")} weeks</span></div>'
        f'<div class="metric"><span class="k">range</span>{rom}{_span("last_rom_deg", t.get("last_rom_deg"), "deg")}'
        f' <span class="chg">({_span("rom_change_deg", t.get("rom_change_deg"), "dchg", "c")})</span></div>'
        f'<div class="metric"><span class="k">coverage</span>{cov}{_span("last_coverage", t.get("last_coverage"), "share")}'
        f' <span class="chg">({_span("coverage_change", t.get("coverage_change"), "pchg", "c")})</span></div>'
        "</div>"
    )


def _trends_of(data: ClinicData, patient_id) -> list[dict]:
    return [t for t in _rows(data.trends) if _same(t.get("patient_id"), patient_id)]


def _needs_of(data: ClinicData, patient_id) -> list[dict]:
    return [r for r in _rows(data.needs) if not _missing(r.get("session_id")) and _same(r.get("patient_id"), patient_id)]


def _as_of(data: ClinicData) -> str:
    return f"data as of {_when(data.as_of)}" if not _missing(data.as_of) else "no data loaded yet"


# ------------------------------------------------------------------ pages


def render_index(data: ClinicData) -> str:
    """The clinic's front page: the "needs a look" list, then every patient with their last
    session, exercises, the trend of range of motion and coverage, and a flag when worse."""
    patients = _rows(data.overview)
    needs = _rows(data.needs)
    n_sessions = sum(int(_num(p.get("n_sessions")) or 0) for p in patients)
    parts = [
        "<header><h1>Clinic overview</h1>",
        f'<p class="sub">{_as_of(data)} · <span data-col="clinic_patients" data-value="{len(patients)}">{len(patients)}</span> '
        f'patients · <span data-col="clinic_sessions" data-value="{n_sessions}">{n_sessions}</span> sessions</p>',
        '<nav class="jump"><a href="#needs">Needs a look</a><a href="#patients">Patients</a></nav></header>',
        *_backlog_note(data.backlog),
        f'<section id="needs"><h2>Needs a look ({len(needs)})</h2>',
        _needs_table(needs, prefix=""),
        "</section>",
        '<section id="patients"><h2>Patients</h2>',
        '<input id="filter" type="search" placeholder="Find a patient" aria-label="Find a patient" hidden>',
    ]
    if not patients:
        parts.append('<p class="empty">No sessions in the warehouse yet.</p>')
    else:
        rows = []
        for p in patients:
            pid = p.get("patient_id")
            href = patient_page(pid)
            last = p.get("last_session_id")
            last_cell = (f'<a href="{session_page(str(last))}">{_date(p.get("last_recorded_on"))}</a>'
                         if not _missing(last) and is_session_id(str(last)) else _date(p.get("last_recorded_on")))  # fmt: skip
            trends = _trends_of(data, pid)
            blocks = "".join(_trend_block(t, _weekly_of(data, pid, t.get("exercise"))) for t in trends)
            if not blocks:
                blocks = '<span class="chg">no recognised session yet</span>'
            n_need = _num(p.get("n_needs_attention")) or 0
            need = (f'<a href="{href}#needs"><span class="badge warn">{int(n_need)}</span></a>' if n_need
                    else '<span class="badge ok">0</span>')  # fmt: skip
            name = _e(pid) if not _missing(pid) else "no patient"
            rows.append(
                f'<tr data-patient="{_e(pid) if not _missing(pid) else ""}">'
                f'<td><a href="{href}"><strong>{name}</strong></a></td>'
                f'{_cell("n_sessions", p.get("n_sessions"), "int")}'
                f'<td class="date">{last_cell}</td>'
                f'<td class="num" data-col="n_needs_attention" data-value="{_value_attr(n_need, "int")}">{need}</td>'
                f"<td>{blocks}</td>"
                "</tr>"
            )
        parts.append(
            '<div class="wrap"><table class="patients"><thead><tr><th>Patient</th><th class="num">Sessions</th>'
            '<th>Last session</th><th class="num">Needs a look</th>'
            f'<th class="wide">Exercises: latest week (change on the week before)</th></tr></thead><tbody>{"".join(rows)}</tbody></table></div>'
        )
    parts.append("</section>")
    parts.append(
        "<footer>Range of motion: the recognised exercise's key joints, degrees, mean of the week's "
        "sessions. Coverage: share of the template the patient went through. ▼ worse: the latest week "
        "is clearly below the week before (view <code>patient_trends</code>). Every number comes from "
        "the clinic warehouse (views <code>patient_overview</code>, <code>patient_trends</code>, "
        "<code>weekly_progress</code>, <code>needs_attention</code>).</footer>"
    )
    return _page("Clinic overview", "\n".join(parts), script=_FILTER_JS)


def _backlog_note(n: int) -> list[str]:
    """The index's line on the re-analysis backlog (none when nothing waits)."""
    if not n:
        return []
    return [f'<p class="note"><span data-col="analysis_backlog" data-value="{int(n)}">{int(n)}</span> '
            f"session{'s' if n != 1 else ''} wait to be re-analysed with the current templates, settings or "
            "analysis code (a share each night, newest first); until then they show their earlier results "
            "(view <code>analysis_backlog</code>).</p>"]  # fmt: skip


def _status(sid, needs: list[dict]) -> str:
    kinds = [r.get("kind") for r in needs if _same(r.get("session_id"), sid)]
    return " ".join(_badge(k) for k in kinds) if kinds else '<span class="badge ok">ok</span>'


def render_patient(data: ClinicData, patient_id) -> str:
    """One patient's page: facts, what needs a look, per exercise the weekly trend of range of
    motion and coverage, and every session (newest first) linked to its report."""
    over = next((p for p in _rows(data.overview) if _same(p.get("patient_id"), patient_id)), {})
    s = data.sessions
    if s is not None and len(s):
        mine = s[s["patient_id"].isna()] if _missing(patient_id) else s[s["patient_id"] == patient_id]
        mine = mine.sort_values(["recorded_on", "session_id"], ascending=False, na_position="last")
    else:
        mine = pd.DataFrame()
    needs = _needs_of(data, patient_id)
    title = f"Patient {patient_id}" if not _missing(patient_id) else "Sessions without a patient"
    parts = [
        '<nav class="crumbs"><a href="../index.html">← Clinic overview</a></nav>',
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="sub">{_as_of(data)}</p>',
        '<ul class="facts">',
        f'<li><span class="k">sessions</span>{_span("n_sessions", over.get("n_sessions"), "int", "n")}</li>',
        f'<li><span class="k">recognised</span>{_span("n_recognised", over.get("n_recognised"), "int", "n")}</li>',
        f'<li><span class="k">first session</span>{_date(over.get("first_recorded_on"))}</li>',
        f'<li><span class="k">last session</span>{_date(over.get("last_recorded_on"))}</li>',
        f'<li><span class="k">exercises</span>{_exercise(over.get("exercises"))}</li>',
        "</ul>",
        f'<section id="needs"><h2>Needs a look ({len(needs)})</h2>',
        _needs_table(needs, prefix="../", show_patient=False),
        "</section>",
    ]
    for t in _trends_of(data, patient_id):
        ex = t.get("exercise")
        w = _weekly_of(data, patient_id, ex)
        weeks = [str(v) for v in w.get("iso_week", [])]
        index_of = {str(wk): i for i, wk in enumerate(w.get("week", []))}
        worse = not _missing(t.get("worse")) and bool(t.get("worse"))
        sess = mine[mine["exercise"] == ex] if len(mine) else mine
        pts_rom, pts_cov = [], []
        for r in _rows(sess):
            wk = r.get("week")
            key = str(wk.date() if isinstance(wk, pd.Timestamp) else wk)
            if key in index_of:
                pts_rom.append((index_of[key], r.get("mean_session_range_deg")))
                cv = _num(r.get("coverage"))
                pts_cov.append((index_of[key], None if cv is None else 100 * cv))
        rom = trend_chart(weeks, list(w.get("rom_deg", [])), label=f"{ex}: range of motion, weekly mean",
                          unit="°", points=pts_rom, reference=_num(t.get("template_rom_deg")),
                          reference_label="template", worse=worse)  # fmt: skip
        cov = trend_chart(weeks, [None if _num(v) is None else 100 * float(v) for v in w.get("coverage", [])],
                          label=f"{ex}: coverage of the template, weekly mean", unit="%", fmt=".0f",
                          points=pts_cov, y_min=0, y_max=100, worse=worse)  # fmt: skip
        parts += [
            f'<section class="exercise" data-exercise="{_e(ex)}"><h2>{_exercise(ex)} {_worse_badge(t.get("worse"))}</h2>',
            '<ul class="facts">',
            f'<li><span class="k">range, latest week</span>{_span("last_rom_deg", t.get("last_rom_deg"), "deg")}</li>',
            f'<li><span class="k">on the week before</span>{_span("rom_change_deg", t.get("rom_change_deg"), "dchg")}</li>',
            f'<li><span class="k">range, first week</span>{_span("first_rom_deg", t.get("first_rom_deg"), "deg")}</li>',
            f'<li><span class="k">template range</span>{_span("template_rom_deg", t.get("template_rom_deg"), "deg")}</li>',
            f'<li><span class="k">coverage, latest week</span>{_span("last_coverage", t.get("last_coverage"), "share")}</li>',
            f'<li><span class="k">on the week before</span>{_span("coverage_change", t.get("coverage_change"), "pchg")}</li>',
            "</ul>",
            f'<div class="charts"><figure>{rom}<figcaption>Range of motion of the key joints: weekly mean '
            f"(line), sessions (dots), the template's range (dashed)</figcaption></figure>"
            f"<figure>{cov}<figcaption>Coverage: share of the template the patient went through, weekly "
            "mean (line) and sessions (dots)</figcaption></figure></div>",
            "</section>",
        ]
    parts.append(f'<section id="sessions"><h2>Sessions ({len(mine)})</h2>')
    if not len(mine):
        parts.append('<p class="empty">No sessions.</p>')
    else:
        rows = []
        shown: set = set()
        for r in _rows(mine):
            sid = str(r.get("session_id"))
            n_seg = _num(r.get("n_segments"))
            if sid not in shown and n_seg is not None and n_seg > 1:  # a routine: its timeline first
                segs = sorted(_rows(mine[mine["session_id"] == sid]), key=lambda g: _num(g.get("segment_start_s")) or 0.0)
                bar = timeline(_num(r.get("duration_s")) or 0.0,
                               [{"start_s": _num(g.get("segment_start_s")), "end_s": _num(g.get("segment_end_s")),
                                 "exercise": None if _missing(g.get("exercise")) else g.get("exercise"),
                                 "n_repetitions": _num(g.get("n_repetitions"))} for g in segs],
                               label=f"routine recorded {r.get('recorded_on')}")  # fmt: skip
                rows.append(f'<tr class="routine" data-routine="{html.escape(sid)}"><td colspan="10">'
                            f"Routine, {int(n_seg)} segments: {bar}</td></tr>")  # fmt: skip
            shown.add(sid)
            link = f'<a href="../{session_page(sid)}">report {html.escape(sid)}</a>' if is_session_id(sid) else _e(sid)
            ex = r.get("exercise")
            pres = r.get("prescribed_exercise")
            what = _exercise(ex) if not _missing(ex) else "<em>none recognised</em>"
            if n_seg is not None and n_seg > 1:
                a, b = _num(r.get("segment_start_s")), _num(r.get("segment_end_s"))
                reps = _num(r.get("n_repetitions"))
                what += (f'<br><span class="chg">{a or 0:.1f}–{b or 0:.1f} s'
                         f'{f", {int(reps)} repetitions" if reps is not None else ""}</span>')  # fmt: skip
            if not _missing(pres):
                what += f'<br><span class="chg">prescribed {_exercise(pres)}</span>'
            rows.append(
                f'<tr data-session="{html.escape(sid)}">'
                f'<td class="date">{_date(r.get("recorded_on"))}</td><td>{link}</td><td>{what}</td>'
                f"{_cell('coverage', r.get('coverage'), 'share')}"
                f"{_cell('mean_session_range_deg', r.get('mean_session_range_deg'), 'deg')}"
                f"{_cell('mean_deficit_deg', r.get('mean_deficit_deg'), 'deg')}"
                f"{_cell('unsure_share', r.get('unsure_share'), 'share')}"
                f"{_cell('n_feedback', r.get('n_feedback'), 'int')}"
                f"<td>{_status(sid, needs)}</td>"
                f'<td class="detail">{_e(r.get("notes")) if not _missing(r.get("notes")) else ""}</td>'
                "</tr>"
            )
        parts.append(
            '<div class="wrap"><table class="sessions"><thead><tr><th>Recorded</th><th>Session</th>'
            '<th>Exercise</th><th class="num">Coverage</th><th class="num">Range</th>'
            '<th class="num">Deficit</th><th class="num">Unsure</th><th class="num">Messages</th>'
            f"<th>Status</th><th>Notes</th></tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
        )
    parts.append("</section>")
    parts.append(
        "<footer>Range: mean over repetitions of the key joints' range of motion, degrees; deficit: "
        "the template's range minus the patient's. Unsure: share of frames the alignment is unsure "
        "of. Every number comes from the clinic warehouse (views <code>patient_progress</code>, "
        "<code>weekly_progress</code>, <code>patient_trends</code>, <code>needs_attention</code>).</footer>"
    )
    return _page(title, "\n".join(parts))


def render_session_placeholder(session: dict, reason: str) -> str:
    """The page at a session's report link when the report cannot be drawn: the session's
    warehouse row and why there is no report."""
    sid = session.get("session_id")
    pid = session.get("patient_id")
    facts = [
        ("patient", _e(pid) if not _missing(pid) else "no patient"),
        ("recorded on", _date(session.get("recorded_on"))),
        ("recognised exercise", _exercise(session.get("exercise")) if not _missing(session.get("exercise")) else "none"),
        ("prescribed exercise", _exercise(session.get("prescribed_exercise"))),
        ("source file", f"<code>{_e(session.get('source_path'))}</code>"),
    ]
    body = "".join(f'<li><span class="k">{k}</span>{v}</li>' for k, v in facts)
    parts = [
        f'<nav class="crumbs"><a href="../index.html">← Clinic overview</a> · '
        f'<a href="../{patient_page(pid)}">{_e(pid) if not _missing(pid) else "no patient"}</a></nav>',
        f"<h1>Session {_e(sid)}</h1>",
        f'<ul class="facts">{body}</ul>',
        f'<p class="empty" data-placeholder="1">No report for this session: {html.escape(str(reason))}</p>',
    ]
    return _page(f"Session {sid}", "\n".join(parts))


def site_pages(data: ClinicData) -> dict[str, str]:
    """``{relative path: html}``: ``index.html`` and one page per patient of ``data.overview``."""
    pages = {"index.html": render_index(data)}
    for p in _rows(data.overview):
        pages[patient_page(p.get("patient_id"))] = render_patient(data, p.get("patient_id"))
    return pages

