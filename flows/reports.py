"""Session and progress reports gathered from the warehouse, the lake and the template library.

What ``vtrainer report``, ``vtrainer demo`` and the nightly job's ``--reports`` write; the
figures and pages themselves are :mod:`pipeline.report`. No argument parsing here
(:mod:`flows.commands.report` is the command line) and no Prefect.

Public API
----------
- :func:`session_report` : one session's page: its warehouse rows (read-only), its motion from
  the lake and the analysis re-run with ``keep_matrices=True`` (the difference and probability
  matrices are never stored); writes ``<out>/session-<session_id>.html``.
- :func:`progress_report` : one patient's page from ``patient_progress`` and the key joints'
  range of motion; writes ``<out>/patient-<patient_id>.html``.

Both return the written path and raise ``LookupError`` for a session or patient the warehouse
does not hold.
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["progress_report", "session_report"]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def _rows(con, sql: str, params):
    return con.execute(sql, params).df(date_as_object=True)  # dates print as 2025-03-04


def session_report(session_id: str, *, warehouse, lake, templates, out, model: str | None = None) -> Path:
    """Gather one session's data, re-run its analysis with the matrices and write the report.

    Returns the path of the HTML file. Raises ``LookupError`` for a session that is not in the
    warehouse or lake, ``FileNotFoundError`` for a missing templates folder.
    """
    from pipeline.analysis import analyse_session
    from pipeline.config import AnalysisConfig
    from pipeline.lake import read_motion
    from pipeline.report import session_report_data, write_session_report
    from pipeline.templates import load_library
    from pipeline.versions import analysis_version
    from warehouse.query import connect_readonly

    con = connect_readonly(warehouse)
    try:
        sess = _rows(con, "SELECT * FROM sessions WHERE session_id = ?", [session_id])
        if sess.empty:
            raise LookupError(f"session {session_id!r} is not in the warehouse {str(warehouse)!r}")
        rec = _rows(con, "SELECT * FROM recognitions WHERE session_id = ?", [session_id])
        stored_model = str(rec["model"].iloc[0]) if len(rec) and rec["model"].notna().iloc[0] else "default"
        stored_lib = str(rec["analysis_version"].iloc[0]) if len(rec) else None
        model = model or stored_model
        templates = Path(templates)
        if not templates.is_dir():
            raise FileNotFoundError(f"template library {str(templates)!r} does not exist (set --templates)")
        library = load_library(templates)
        version = analysis_version(library.version, AnalysisConfig.for_model(model))
        fb = dev = segs = None
        if stored_lib == version:  # the stored results are of this very library and model
            args = [session_id, version]
            segs = _rows(con, "SELECT * FROM session_segments WHERE session_id = ? AND analysis_version = ? ORDER BY segment", args)
            fb = _rows(con, "SELECT * FROM feedback WHERE session_id = ? AND analysis_version = ? ORDER BY frame_start", args)
            dev = _rows(con, "SELECT * FROM joint_deviations WHERE session_id = ? AND analysis_version = ? ORDER BY frame, joint", args)
    finally:
        con.close()

    motion = read_motion(lake, session_id)
    analysis = analyse_session(motion, library, session_id=session_id, model=model, keep_matrices=True)
    if fb is None:
        fb = analysis.tables["feedback"].to_pandas()
        dev = analysis.tables["joint_deviations"].to_pandas()
        segs = analysis.tables["session_segments"].to_pandas()
        source = f"re-run (warehouse holds {stored_lib or 'no'} results, library is {version})"
    else:
        source = "warehouse"
    s = sess.iloc[0]
    tpl = analysis.template
    meta = {
        "patient": s.get("patient_id"),
        "recorded on": s.get("recorded_on"),
        "prescribed exercise": s.get("prescribed_exercise"),
        "source file": s.get("source_path"),
        "library version": version,
        "model": model,
        "feedback and deviations from": source,
    }
    if analysis.exercise is None:
        meta["not recognised because"] = analysis.recognition.reason
    data = session_report_data(
        motion,
        tpl.motion if tpl is not None else None,
        analysis.alignment,
        session_id=session_id,
        template_name=tpl.name if tpl is not None else None,
        template_start=tpl.start if tpl is not None else 0,
        deviations=dev if dev is not None and len(dev) else None,
        recognition=analysis.recognition,
        recognised=analysis.exercise,
        feedback=fb,
        segments=segs,
        frame_offset=analysis.main.segment.span_start,
        meta={k: v for k, v in meta.items() if v is not None and str(v) not in ("", "NaT", "nan", "None")},
    )
    return write_session_report(data, Path(out) / f"session-{_SAFE.sub('_', session_id)}.html")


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
