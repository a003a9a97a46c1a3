"""Report pages: one self-contained HTML file per session or patient, written atomically.

Public API
----------
- :func:`render_session_report` / :func:`write_session_report` : the session page.
- :func:`render_progress_report` / :func:`write_progress_report` : the progress page.

Every figure is embedded as a base64 PNG in an ``<img>`` inside ``<figure data-figure=ID>``, so
the page needs no other file; every text is HTML-escaped. Pages are written to a temporary name
and renamed into place, owner and group only (they hold patient data).
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from pipeline.report._canvas import figure_png
from pipeline.report.data import ProgressReportData, SessionReportData
from pipeline.report.progress import progress_figures
from pipeline.report.session import session_figures

__all__ = [
    "render_progress_report",
    "render_session_report",
    "write_progress_report",
    "write_session_report",
]


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.15em;margin-top:1.8em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.9em;margin:.5em 0}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f2f2f2}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figure svg.figure{width:100%;max-width:900px;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#555;margin-top:.3em}.meta td:first-child{font-weight:600}
"""


def _svg_figure(fig_id: str, title: str, caption: str, svg: str) -> str:
    e = html.escape
    return (f'<figure data-figure="{e(fig_id)}" id="fig-{e(fig_id)}" aria-label="{e(title)}">\n{svg}\n'
            f"<figcaption>{e(caption)}</figcaption>\n</figure>")  # fmt: skip


def _img(fig_id: str, title: str, caption: str, fig: Figure) -> str:
    b64 = base64.b64encode(figure_png(fig)).decode("ascii")
    e = html.escape
    return (
        f'<figure data-figure="{e(fig_id)}" id="fig-{e(fig_id)}">\n'
        f'<img alt="{e(title)}" data-figure="{e(fig_id)}" src="data:image/png;base64,{b64}">\n'
        f"<figcaption>{e(caption)}</figcaption>\n</figure>"
    )


def _meta_table(rows: dict) -> str:
    e = html.escape
    body = "".join(f"<tr><td>{e(str(k))}</td><td>{e(str(v))}</td></tr>" for k, v in rows.items() if v is not None)
    return f'<table class="meta">{body}</table>'


def _routine(data: SessionReportData) -> pd.DataFrame | None:
    """The session's segments when it holds more than one (a routine), in time order."""
    segs = data.segments
    if segs is None or len(segs) < 2:
        return None
    return segs.sort_values("start_frame").reset_index(drop=True)


def _routine_html(data: SessionReportData, segs: pd.DataFrame) -> str:
    """A routine at a glance: the timeline of its segments, then one row of figures each."""
    from pipeline.site.svg import timeline

    e = html.escape

    def num(v, fmt):
        return "–" if pd.isna(v) else format(float(v), fmt)

    rows, boxes = [], []
    fb = data.feedback if data.feedback is not None else pd.DataFrame(columns=["segment"])
    for r in segs.to_dict("records"):
        ex = None if pd.isna(r.get("exercise")) else str(r["exercise"])
        reps = None if pd.isna(r.get("n_repetitions")) else int(r["n_repetitions"])
        boxes.append({"start_s": r["start_s"], "end_s": r["end_s"], "exercise": ex, "n_repetitions": reps})
        n_msg = int((fb["segment"] == r["segment"]).sum()) if "segment" in fb else 0
        rows.append(
            f'<tr data-segment="{int(r["segment"])}"><td class="num">{int(r["segment"])}</td>'
            f'<td class="num">{float(r["start_s"]):.1f}–{float(r["end_s"]):.1f}</td>'
            f"<td>{e(ex.replace('_', ' ')) if ex else '<em>no exercise</em>'}</td>"
            f'<td class="num">{"–" if reps is None else reps}</td>'
            f'<td class="num">{num(r.get("coverage"), ".0%")}</td>'
            f'<td class="num">{num(r.get("mean_confidence"), ".3g")}</td>'
            f'<td class="num">{n_msg}</td>'
            f"<td>{e(str(r.get('reason') or ''))}</td></tr>"
        )
    bar = timeline(data.n_frames / data.fps, boxes, label=f"session {data.session_id}")
    head = ("<tr><th>segment</th><th>time (s)</th><th>exercise</th><th>repetitions</th><th>coverage</th>"
            "<th>confidence</th><th>messages</th><th>decision</th></tr>")  # fmt: skip
    return (f'<section data-routine="{len(segs)}"><h2>Routine: {len(segs)} segments</h2>\n<figure data-figure="timeline">{bar}'
            "<figcaption>The recording from start to end; each box a segment, coloured by exercise, with its "
            "repetitions; grey: movement that is no exercise of the library.</figcaption></figure>\n"
            f"<table>{head}{''.join(rows)}</table>\n"
            "<p><small>The feedback below is listed per segment; the figures after it are drawn for the "
            "segment with most frames.</small></p></section>")  # fmt: skip


def _feedback_html(data: SessionReportData) -> str:
    fb = data.feedback
    if fb is None or len(fb) == 0:
        return '<p data-feedback="none">No corrective messages for this session.</p>'
    segs = _routine(data)
    if segs is not None and "segment" in fb:  # a routine: each segment's messages under its heading
        out = []
        for r in segs.to_dict("records"):
            name = "no exercise" if pd.isna(r.get("exercise")) else str(r["exercise"]).replace("_", " ")
            mine = fb[fb["segment"] == r["segment"]]
            out.append(f"<h3>Segment {int(r['segment'])}: {html.escape(name)}, {float(r['start_s']):.1f}–{float(r['end_s']):.1f} s</h3>")
            out.append(_feedback_table(mine, data.fps) if len(mine) else
                       f'<p data-feedback="none" data-segment="{int(r["segment"])}">No corrective messages.</p>')  # fmt: skip
        return "\n".join(out)
    return _feedback_table(fb, data.fps)


def _feedback_table(fb: pd.DataFrame, fps: float) -> str:
    e = html.escape
    rows = []
    for r in fb.sort_values(["frame_start", "frame_end"]).itertuples(index=False):
        d = r._asdict()
        a, b = int(d["frame_start"]), int(d["frame_end"])
        rows.append(
            "<tr>"
            f'<td class="num">{a}–{b}</td>'
            f'<td class="num">{a / fps:.2f}–{b / fps:.2f}</td>'
            f"<td>{e(str(d.get('joint', '')))}</td>"
            f'<td class="num">{float(d.get("degrees", float("nan"))):.1f}</td>'
            f"<td>{e(str(d.get('kind', '')))}</td>"
            f"<td>{e(str(d.get('text', '')))}</td>"
            "</tr>"
        )
    head = "<tr><th>frames</th><th>time (s)</th><th>joint</th><th>degrees</th><th>kind</th><th>message</th></tr>"
    return f'<table data-feedback="{len(rows)}">{head}{"".join(rows)}</table>'


def _page(title: str, body: str) -> str:
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        '<link rel="icon" href="data:,">\n'  # no favicon request: a web server would answer 404
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def render_session_report(data: SessionReportData) -> str:
    """The session report as one self-contained HTML page (figures as inline SVG)."""
    unsure = int(data.unsure.sum())
    meta = {
        "session": data.session_id,
        **{k: v for k, v in data.meta.items()},
        "aligned to template": data.template_name,
        "recognised exercise": data.recognised if data.recognised else "none",
        "frames": f"{data.n_frames} at {data.fps:g} fps ({data.n_frames / data.fps:.1f} s)",
        "unsure frames": f"{unsure} ({unsure / max(data.n_frames, 1):.0%}) below confidence {data.confidence_threshold:g}",
    }
    parts = [f"<h1>Session report: {html.escape(data.session_id)}</h1>", _meta_table(meta)]
    segs = _routine(data)
    if segs is not None:
        parts.append(_routine_html(data, segs))
    # what a therapist acts on first: the messages, then the figures that explain them
    parts.append('<h2 id="feedback">Feedback</h2>')
    parts.append(_feedback_html(data))
    figs = session_figures(data)
    sections = [
        ("Recognition", ["scores", "library"]),
        ("Alignment to the template", ["difference", "posterior", "confidence"]),
        ("How the patient differs from the template", ["deviation", "poses"]),
    ]
    for heading, ids in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>")
        for i in ids:
            t, c, f = figs[i]
            parts.append(_svg_figure(i, t, c, f))
    parts.append(f"<p><small>Generated {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC by vtrainer report.</small></p>")
    return _page(f"Session report {data.session_id}", "\n".join(parts))


def _write(text: str, path, *, file_mode: int = 0o660, dir_mode: int = 0o770) -> Path:
    """Write atomically; reports hold patient data, so owner and group only by default."""
    from pipeline.files import write_bytes_atomic

    return write_bytes_atomic(path, text.encode("utf-8"), file_mode=file_mode, dir_mode=dir_mode)


def write_session_report(data: SessionReportData, path) -> Path:
    """Write :func:`render_session_report` to ``path`` (temp name, then renamed). Returns the path."""
    return _write(render_session_report(data), path)


def render_progress_report(data: ProgressReportData) -> str:
    """One patient's progress report as a self-contained HTML page."""
    e = html.escape
    s = data.sessions if data.sessions is not None else pd.DataFrame()
    parts = [f"<h1>Progress report: patient {e(data.patient_id)}</h1>"]
    dates = s["recorded_on"].dropna() if "recorded_on" in s else pd.Series([], dtype=object)
    parts.append(_meta_table({
        "patient": data.patient_id,
        "sessions": len(s),
        "period": f"{dates.min()} to {dates.max()}" if len(dates) else "no dates",
        "exercises": ", ".join(sorted(map(str, s["exercise"].dropna().unique()))) if "exercise" in s else "",
    }))
    figs = progress_figures(data)
    for fid, (t, c, f) in figs.items():
        parts.append(f"<h2>{e(t)}</h2>")
        parts.append(_img(fid, t, c, f))
    if not figs:
        parts.append("<p>No recognised sessions to plot.</p>")
    if len(s):
        cols = [c for c in ("recorded_on", "session_id", "exercise", "coverage", "mean_confidence",
                            "unsure_share", "mean_deviation_deg", "mean_session_peak_deg", "n_feedback") if c in s]
        head = "".join(f"<th>{e(c)}</th>" for c in cols)
        body = []
        for r in s[cols].itertuples(index=False):
            cells = []
            for v in r:
                if isinstance(v, float):
                    cells.append(f'<td class="num">{"–" if v != v else f"{v:.3g}"}</td>')
                else:
                    cells.append(f"<td>{e('–' if v is None or v is pd.NaT else str(v))}</td>")
            body.append("<tr>" + "".join(cells) + "</tr>")
        parts.append("<h2>Sessions</h2>")
        parts.append(f"<table>{'<tr>' + head + '</tr>'}{''.join(body)}</table>")
    return _page(f"Progress report {data.patient_id}", "\n".join(parts))


def write_progress_report(data: ProgressReportData, path) -> Path:
    """Write :func:`render_progress_report` to ``path``. Returns the path."""
    return _write(render_progress_report(data), path)
