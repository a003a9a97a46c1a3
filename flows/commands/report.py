"""``vtrainer report``: one self-contained HTML report of a session, or of a patient's progress.

``vtrainer report SESSION_ID [--warehouse W] [--lake L] [--templates T] [--out DIR]``
    Reads the session's rows (segments, paths, scores, feedback, joint deviations) from the
    warehouse (read-only), the pictures of its matrices and its motion from the lake, and the
    template library; runs no analysis unless the stored results are of another library or
    model (or older than the pictures), and then says so on the page; writes
    ``DIR/session-<SESSION_ID>.html`` and prints its path.

``vtrainer report --patient PATIENT_ID [--warehouse W] [--out DIR]``
    Per exercise over sessions (``patient_progress``, ``range_of_motion``): coverage, mean
    confidence, mean deviation and range of motion of the key joints by date; writes
    ``DIR/patient-<PATIENT_ID>.html`` and prints its path.

Exit status 1 with a one-line message when the warehouse, session, patient or templates are
missing.

The gathering and writing are :mod:`flows.reports`; this module parses the arguments and turns
the errors into that exit status.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flows.commands._common import add_warehouse_argument
from flows.reports import progress_report, session_report
from pipeline.storage import lake_root

__all__ = ["add_parser", "run"]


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
    p.add_argument("--out", type=Path, default=None, help="output folder (default: $VTRAINER_REPORTS, else a 'reports' folder beside the warehouse)")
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


def run(args: argparse.Namespace) -> int:
    from flows.settings import get_settings
    from pipeline.errors import PipelineError
    from warehouse.connection import WarehouseError

    settings = get_settings()
    warehouse = _warehouse(args)
    out = args.out or settings.reports_beside(warehouse)  # $VTRAINER_REPORTS, else beside the warehouse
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
