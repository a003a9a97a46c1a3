"""Session and progress reports gathered from the warehouse, the lake and the template library.

What ``vtrainer report``, ``vtrainer demo`` and the nightly job's ``--reports`` write; the
figures and pages themselves are :mod:`pipeline.report`. No argument parsing here
(:mod:`flows.commands.report` is the command line) and no Prefect.

Public API
----------
- :func:`session_report` : one session's page from its warehouse rows (read-only), the lake's
  pictures of its matrices (``session_views``) and its motion (for the poses); the analysis is
  run again only when those are missing or of another library or model; writes
  ``<out>/session-<session_id>.html``.
- :func:`predraw_report` : the same page from an analysis just run, its tables in memory (what a
  night's worker stores in the lake's ``report_pages`` for the site to copy), with
  :func:`page_inputs` (the session facts and report code it was drawn with, for the site to
  compare), :func:`report_meta` (those facts), :func:`report_code_digest` and
  :func:`report_file` (the page's file name).
- :func:`report_rows` : what many sessions' reports read from the warehouse, one query per table.
- :func:`progress_report` : one patient's page from ``patient_progress`` and the key joints'
  range of motion; writes ``<out>/patient-<patient_id>.html``.

Both return the written path and raise ``LookupError`` for a session or patient the warehouse
does not hold.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np

__all__ = ["cached_library", "page_inputs", "predraw_report", "progress_report", "report_code_digest", "report_file",
           "report_meta", "report_rows", "session_report"]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def _rows(con, sql: str, params):
    """Rows through Arrow: numpy and object columns, fast to read; dates as ``datetime.date``
    (they print as 2025-03-04)."""
    return con.sql(sql, params=params).to_arrow_table().to_pandas(date_as_object=True)


def _files_key(folder: Path) -> tuple:
    """What a template folder's files are now: names, sizes and modification times."""
    return tuple(sorted((str(p.relative_to(folder)), st.st_size, st.st_mtime_ns)
                        for p in folder.rglob("*") if p.is_file() for st in [p.stat()]))  # fmt: skip


@functools.lru_cache(maxsize=4)
def _load_library(folder: str, key: tuple):
    from pipeline.templates import load_library

    return load_library(Path(folder))


@functools.lru_cache(maxsize=1)
def report_code_digest() -> str:
    """Digest of the code that gathers and draws a session report (this module,
    :mod:`pipeline.report`), its raw bytes (:func:`pipeline.versions.bytes_digest`): a change
    redraws every report. Once per process: the code a process runs does not change under it."""
    import pipeline.report
    from pipeline.versions import bytes_digest

    files = sorted(Path(pipeline.report.__file__).parent.glob("*.py")) + [Path(__file__)]
    return bytes_digest(files)[:16]


def cached_library(templates):
    """The template library in ``templates``, loaded once per process while its files stay the
    same (a site draws many reports from one library; a changed file loads it again)."""
    folder = Path(templates)
    if not folder.is_dir():
        raise FileNotFoundError(f"template library {str(folder)!r} does not exist (set --templates)")
    return _load_library(str(folder.resolve()), _files_key(folder))


def _main_segment(segs) -> int | None:
    """The main segment's index from SESSION_SEGMENTS rows, as :func:`pipeline.segments.main_segment`
    picks it: most frames, of two as long an accepted one."""
    if segs is None or not len(segs):
        return None
    segs = segs.sort_values("segment")
    frames = segs["end_frame"].to_numpy(np.int64) - segs["start_frame"].to_numpy(np.int64) + 1
    named = segs["exercise"].notna().to_numpy()
    best = max(range(len(segs)), key=lambda k: (frames[k], named[k]))  # the first of equals, as max does
    return int(segs["segment"].iloc[best])


#: The result tables a report reads: (columns, None for all; order within a session). Per-frame
#: tables: only the columns the figures draw. The warehouse's queries (:func:`report_rows`) and
#: an analysis in memory (:func:`_analysis_tables`) give the report the same frames from it.
_RESULT_QUERIES: dict[str, tuple[tuple[str, ...] | None, tuple[str, ...]]] = {
    "session_segments": (None, ("segment",)),
    "feedback": (None, ("frame_start",)),
    "recognition_scores": (None, ("exercise",)),
    "joint_deviations": (("frame", "joint", "anatomical", "angle_deg"), ("frame", "joint")),
    "frame_paths": (("segment", "frame", "confidence", "unsure", "template_frame", "filtered_template_frame"), ("frame",)),
}


def _by_session(df, ids) -> dict:
    """Rows of ``df`` per session id, each with a fresh index (as a query of one session gives)."""
    groups = {sid: g.reset_index(drop=True) for sid, g in df.groupby("session_id", sort=False)} if len(df) else {}
    return {sid: groups.get(sid, df.iloc[:0].reset_index(drop=True)) for sid in ids}


def report_rows(con, session_ids, library, *, model: str | None = None) -> dict[str, dict]:
    """What :func:`session_report` reads from the warehouse, for many sessions at once: one
    query per table, not per session and table.

    Returns ``{session_id: {"sessions", "recognitions", "model", "version", "stored_version",
    "tables"}}`` for the
    sessions the warehouse holds; ``tables`` is ``None`` where the stored results are not of
    ``library``'s version and the session's model (``model``: default each session's stored one).
    """
    from pipeline.config import AnalysisConfig
    from pipeline.versions import analysis_version

    ids = list(dict.fromkeys(session_ids))
    any_of = "session_id IN (SELECT unnest(?::VARCHAR[]))"
    sess = _by_session(_rows(con, f"SELECT * FROM sessions WHERE {any_of} ORDER BY session_id", [ids]), ids)
    recs = _by_session(_rows(con, f"SELECT * FROM recognitions WHERE {any_of} ORDER BY session_id", [ids]), ids)
    out = {}
    for sid in ids:
        if sess[sid].empty:
            continue
        rec = recs[sid]
        stored_model = str(rec["model"].iloc[0]) if len(rec) and rec["model"].notna().iloc[0] else "default"
        m = model or stored_model
        version = analysis_version(library.version, AnalysisConfig.for_model(m))
        stored = str(rec["analysis_version"].iloc[0]) if len(rec) else None
        out[sid] = {"sessions": sess[sid], "recognitions": rec, "model": m, "version": version, "stored_version": stored,
                    "tables": {"recognitions": rec} if stored == version else None}  # fmt: skip
    current = [sid for sid, r in out.items() if r["tables"] is not None]
    if current:
        versions = sorted({out[sid]["version"] for sid in current})
        for name, (cols, order) in _RESULT_QUERIES.items():
            select = "*" if cols is None else ", ".join(("session_id", "analysis_version", *cols))
            df = _rows(con, f"SELECT {select} FROM {name} WHERE {any_of} AND analysis_version IN (SELECT unnest(?::VARCHAR[])) "
                            f"ORDER BY session_id, {', '.join(order)}", [current, versions])  # fmt: skip
            parts = _by_session(df, current)
            for sid in current:
                part = parts[sid]
                part = part[part["analysis_version"] == out[sid]["version"]].reset_index(drop=True) if len(versions) > 1 else part
                out[sid]["tables"][name] = part if cols is None else part.drop(columns=["session_id", "analysis_version"])
    return out


def session_report(session_id: str, *, warehouse, lake, templates, out, model: str | None = None, library=None,
                   con=None, rows: dict | None = None) -> Path:  # fmt: skip
    """Gather one session's stored results and draw its report: no analysis is run when the
    warehouse holds this library's and model's results and the lake their pictures
    (``session_views``); otherwise the analysis is run again here, and the page says so.

    ``library`` is the loaded template library when the caller holds it (default: the one in
    ``templates``, loaded once per process by :func:`cached_library`); ``con`` a read-only
    connection to ``warehouse`` the caller holds open for many reports (default: one opened and
    closed here); ``rows`` this session's entry of :func:`report_rows` when the caller fetched
    many sessions' rows at once (then no query is run here). Returns the path of the HTML file. Raises ``LookupError`` for a
    session that is not in the warehouse or lake, ``FileNotFoundError`` for a missing templates
    folder.
    """
    from pipeline.lake import read_motion, read_result
    from pipeline.report import write_session_report
    from warehouse.query import connect_readonly

    if library is None:
        library = cached_library(templates)
    if rows is None:
        own = con is None
        con = connect_readonly(warehouse) if own else con
        try:
            rows = report_rows(con, [session_id], library, model=model).get(session_id)
        finally:
            if own:
                con.close()
    if rows is None:
        raise LookupError(f"session {session_id!r} is not in the warehouse {str(warehouse)!r}")
    sess, model, version, stored_lib, tables = (rows[k] for k in ("sessions", "model", "version", "stored_version", "tables"))

    motion = read_motion(lake, session_id)
    views = read_result(lake, "session_views", version, session_id) if tables is not None else None
    if tables is None or views is None:
        from pipeline.analysis import analyse_session

        analysis = analyse_session(motion, library, session_id=session_id, model=model)
        tables = {k: t.to_pandas() for k, t in analysis.tables.items()}
        views = tables["session_views"]
        source = f"re-run (warehouse holds {stored_lib or 'no'} results, library is {version})"
    else:
        views = views.to_pandas()
        source = "warehouse"
    meta = report_meta(sess.iloc[0], version=version, model=model, source=source)
    data = _report_data(session_id, motion, library, tables, views, model=model, meta=meta)
    return write_session_report(data, Path(out) / report_file(session_id))


def report_file(session_id: str) -> str:
    """A session report's file name: ``session-<session_id>.html`` (unsafe characters as ``_``)."""
    return f"session-{_SAFE.sub('_', session_id)}.html"


#: the session columns a report's page shows (its "meta" table)
_META_COLUMNS = {"patient": "patient_id", "recorded on": "recorded_on", "prescribed exercise": "prescribed_exercise",
                 "source file": "source_path"}  # fmt: skip


def report_meta(session, *, version: str, model: str, source: str) -> dict:
    """The facts a session report lists above its figures, from the session's row (a warehouse
    ``sessions`` row or the lake's: any mapping with ``get``), the analysis version and model,
    and where the results came from; missing values left out."""
    meta = {label: session.get(col) for label, col in _META_COLUMNS.items()}
    meta.update({"library version": version, "model": model, "feedback and deviations from": source})
    return {k: v for k, v in meta.items() if _shown(v)}


def _shown(value) -> bool:
    """A value a report's facts list shows: not missing (None, NaN, NaT) nor empty."""
    return value is not None and str(value) not in ("", "NaT", "nan", "None")


def _report_data(session_id: str, motion, library, tables: dict, views, *, model: str, meta: dict):
    """:class:`pipeline.report.SessionReportData` of one session from its result tables
    (pandas, as :func:`report_rows` gives them), its pictures and its motion."""
    from pipeline.config import AnalysisConfig
    from pipeline.report import session_report_data

    meta = dict(meta)
    segs = tables["session_segments"]
    main = _main_segment(segs)
    row = segs[segs["segment"] == main].iloc[0] if main is not None else None
    tpl = None
    if row is not None and isinstance(row["template"], str):
        tpl = next((t for t in library.templates if t.name == row["template"]), None)
    r0 = tables["recognitions"].iloc[0] if len(tables["recognitions"]) else None
    exercise = r0["exercise"] if r0 is not None and isinstance(r0["exercise"], str) else None
    if exercise is None and r0 is not None and _shown(r0["reason"]):
        meta["not recognised because"] = r0["reason"]
    align_cfg = AnalysisConfig.for_model(model).alignment
    # the warehouse's order (frame, joint) whichever way the rows came: the figure's joint rows alike
    dev = tables["joint_deviations"].sort_values(["frame", "joint"], kind="stable").reset_index(drop=True)
    return session_report_data(
        motion,
        tpl.motion if tpl is not None else None,
        None,
        session_id=session_id,
        template_name=tpl.name if tpl is not None else None,
        template_start=tpl.start if tpl is not None else 0,
        deviations=dev if len(dev) else None,
        scores=tables["recognition_scores"],
        recognised=exercise,
        feedback=tables["feedback"],
        segments=segs,
        frame_paths=tables["frame_paths"],
        views=views,
        segment=main,
        confidence_threshold=align_cfg.confidence_threshold,
        meta=meta,
    )


def _analysis_tables(analysis) -> dict:
    """An analysis's result tables as :func:`report_rows` reads them from the warehouse: the
    same columns, in the same order within the session."""
    out = {}
    for name, table in analysis.tables.items():
        df = table.to_pandas(date_as_object=True)
        if name in _RESULT_QUERIES:
            cols, order = _RESULT_QUERIES[name]
            df = df.sort_values(list(order), kind="stable").reset_index(drop=True)
            if cols is not None:
                df = df[list(cols)]
        out[name] = df
    return out


def page_inputs(meta: dict, code: str) -> str:
    """What a pre-drawn page was drawn from beyond its analysis's results (the session facts it
    lists, the report code's digest), as the text a site compares before it uses the page."""
    import json

    return json.dumps({"meta": {k: str(v) for k, v in meta.items()}, "code": code}, sort_keys=True)


def predraw_report(analysis, motion, library, session: dict, *, model: str, code: str) -> dict:
    """The session report of an analysis just run, drawn from its tables in memory (no query,
    no lake read): what the site would draw from the warehouse once the night has loaded them.

    ``session`` is the lake's sessions row; ``code`` the report code's digest
    (:func:`report_code_digest`). Returns one REPORT_PAGES row as a dict; the site
    uses the page when the warehouse holds this analysis and ``inputs`` still match
    (:func:`page_inputs`)."""
    from pipeline.report import render_session_report

    tables = _analysis_tables(analysis)
    meta = report_meta(session, version=analysis.analysis_version, model=model, source="warehouse")
    page = render_session_report(_report_data(analysis.session_id, motion, library, tables, tables["session_views"],
                                              model=model, meta=meta))  # fmt: skip
    return {"session_id": analysis.session_id, "analysis_version": analysis.analysis_version,
            "inputs": page_inputs(meta, code), "html": page}  # fmt: skip


_ROM_SQL = """
-- key-joint range of motion per session (degrees, mean over repetitions) of the recognised exercise
SELECT
    rom.session_id,
    s.recorded_on,
    rom.exercise,
    rom.joint,
    any_value(rom.anatomical)    AS anatomical,
    avg(rom.session_peak_deg)    AS session_peak_deg,    -- the range of motion: peak from neutral
    avg(rom.template_peak_deg)   AS template_peak_deg
FROM range_of_motion AS rom
JOIN sessions AS s USING (session_id)
JOIN recognitions AS rec
  ON rec.session_id = rom.session_id
 AND rec.analysis_version = rom.analysis_version
 AND rec.exercise = rom.exercise
WHERE s.patient_id = ?
GROUP BY rom.session_id, s.recorded_on, rom.exercise, rom.joint
ORDER BY s.recorded_on, rom.exercise, rom.joint
"""


def progress_report(patient_id: str, *, warehouse, out) -> Path:
    """Write one patient's progress report; ``LookupError`` when the patient has no sessions."""
    from pipeline.report import ProgressReportData, write_progress_report
    from warehouse.query import progress, run_sql

    sessions = progress(warehouse, patient_id, date_as_object=True)  # dates print as 2025-03-04
    if sessions.empty:
        raise LookupError(f"no sessions for patient {patient_id!r} in {str(warehouse)!r}")
    rom = run_sql(warehouse, _ROM_SQL, [patient_id], date_as_object=True)
    data = ProgressReportData(patient_id=patient_id, sessions=sessions, rom=rom)
    return write_progress_report(data, Path(out) / f"patient-{_SAFE.sub('_', patient_id)}.html")
