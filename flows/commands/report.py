"""``vtrainer report``: one self-contained HTML report of a session, or of a patient's progress.

``vtrainer report SESSION_ID [--warehouse W] [--lake L] [--templates T] [--out DIR]``
    Reads the session's row, recognition, feedback and joint deviations from the warehouse
    (read-only), the motion from the lake, and the template library; re-runs the analysis with
    ``keep_matrices=True`` for the difference and probability matrices (they are never stored);
    writes ``DIR/session-<SESSION_ID>.html`` and prints its path.

``vtrainer report --patient PATIENT_ID [--warehouse W] [--out DIR]``
    Per exercise over sessions (``patient_progress``, ``range_of_motion``): coverage, mean
    confidence, mean deviation and range of motion of the key joints by date; writes
    ``DIR/patient-<PATIENT_ID>.html`` and prints its path.

Exit status 1 with a one-line message when the warehouse, session, patient or templates are
missing.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from flows.commands._common import add_warehouse_argument
from pipeline.storage import lake_root

__all__ = ["add_parser", "run", "session_report", "progress_report"]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report",
        help="write an HTML report of a session or of a patient's progress",
        description=(
            "Write one self-contained HTML page (figures embedded) about a session: difference "
            "and path probability matrices with the paths, confidence, per-joint deviation, "
            "recognition among the library and stick figures at the largest deviations; or, with "
            "--patient, a patient's progress per exercise by date. Prints the written path."
        ),
    )
    p.add_argument("session_id", nargs="?", metavar="SESSION_ID", help="as in sessions.session_id")
    p.add_argument("--patient", metavar="PATIENT_ID", default=None, help="progress report of this patient instead")
    add_warehouse_argument(p)
    p.add_argument("--lake", type=lake_root, default=None, help="lake root, a path or an fsspec URL (default: $VTRAINER_LAKE or ./data/lake)")
    p.add_argument("--templates", type=Path, default=None, help="template library (default: $VTRAINER_TEMPLATES or ./data/templates)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: $VTRAINER_REPORTS or ./data/reports)")
    p.add_argument("--model", choices=("default", "paper"), default=None, help="analysis model (default: the one stored for the session)")
    p.set_defaults(func=run)
    return p


def _warehouse(args) -> Path:
    from warehouse.query import default_warehouse_path

    if args.warehouse is not None:
        return Path(args.warehouse)
    import os

    from flows.settings import get_settings

    if os.environ.get("VTRAINER_WAREHOUSE"):
        return default_warehouse_path()
    return get_settings().path("warehouse")


def _rows(con, sql: str, params):
    return con.execute(sql, params).df()


def session_report(session_id: str, *, warehouse, lake, templates, out, model: str | None = None) -> Path:
    """Gather one session's data, re-run its analysis with the matrices and write the report.

    Returns the path of the HTML file. Raises ``LookupError`` for a session that is not in the
    warehouse or lake, ``FileNotFoundError`` for a missing templates folder.
    """
    from pipeline.analysis import analyse_session, stored_version
    from pipeline.lake import read_motion
    from pipeline.library import load_library
    from pipeline.report import session_report_data, write_session_report
    from warehouse.query import connect_readonly

    con = connect_readonly(warehouse)
    try:
        sess = _rows(con, "SELECT * FROM sessions WHERE session_id = ?", [session_id])
        if sess.empty:
            raise LookupError(f"session {session_id!r} is not in the warehouse {str(warehouse)!r}")
        rec = _rows(con, "SELECT * FROM recognitions WHERE session_id = ?", [session_id])
        stored_model = str(rec["model"].iloc[0]) if len(rec) and rec["model"].notna().iloc[0] else "default"
        stored_lib = str(rec["library_version"].iloc[0]) if len(rec) else None
        model = model or stored_model
        templates = Path(templates)
        if not templates.is_dir():
            raise FileNotFoundError(f"template library {str(templates)!r} does not exist (set --templates)")
        library = load_library(templates)
        version = stored_version(library, model)
        fb = dev = None
        if stored_lib == version:  # the stored results are of this very library and model
            args = [session_id, version]
            fb = _rows(con, "SELECT * FROM feedback WHERE session_id = ? AND library_version = ? ORDER BY frame_start", args)
            dev = _rows(con, "SELECT * FROM joint_deviations WHERE session_id = ? AND library_version = ? ORDER BY frame, joint", args)
    finally:
        con.close()

    motion = read_motion(lake, session_id)
    analysis = analyse_session(motion, library, session_id=session_id, model=model, keep_matrices=True)
    if fb is None:
        fb = analysis.tables["feedback"].to_pandas()
        dev = analysis.tables["joint_deviations"].to_pandas()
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
    avg(rom.session_range_deg)   AS session_range_deg,
    avg(rom.template_range_deg)  AS template_range_deg
FROM range_of_motion AS rom
JOIN sessions AS s USING (session_id)
JOIN recognitions AS rec
  ON rec.session_id = rom.session_id
 AND rec.library_version = rom.library_version
 AND rec.exercise = rom.exercise
WHERE s.patient_id = ?
GROUP BY rom.session_id, s.recorded_on, rom.exercise, rom.joint
ORDER BY s.recorded_on, rom.exercise, rom.joint
"""


def progress_report(patient_id: str, *, warehouse, out) -> Path:
    """Write one patient's progress report; ``LookupError`` when the patient has no sessions."""
    from pipeline.report import ProgressReportData, write_progress_report
    from warehouse.query import progress, run_sql

    sessions = progress(warehouse, patient_id)
    if sessions.empty:
        raise LookupError(f"no sessions for patient {patient_id!r} in {str(warehouse)!r}")
    rom = run_sql(warehouse, _ROM_SQL, [patient_id])
    data = ProgressReportData(patient_id=patient_id, sessions=sessions, rom=rom)
    return write_progress_report(data, Path(out) / f"patient-{_SAFE.sub('_', patient_id)}.html")


def run(args: argparse.Namespace) -> int:
    from flows.settings import get_settings
    from pipeline.errors import PipelineError
    from warehouse.loader import WarehouseError

    settings = get_settings()
    out = args.out or settings.path("reports")
    warehouse = _warehouse(args)
    if bool(args.patient) == bool(args.session_id):
        print("error: give either SESSION_ID or --patient PATIENT_ID", file=sys.stderr)
        return 2
    try:
        if args.patient:
            path = progress_report(args.patient, warehouse=warehouse, out=out)
        else:
            path = session_report(
                args.session_id,
                warehouse=warehouse,
                lake=args.lake or settings.path("lake"),
                templates=args.templates or settings.path("templates"),
                out=out,
                model=args.model,
            )
    except (WarehouseError, LookupError, FileNotFoundError, PipelineError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0
