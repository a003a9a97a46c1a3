"""``vtrainer sql``: run one read-only SQL query on the warehouse and print the result.

Examples::

    vtrainer sql "SELECT * FROM patient_progress WHERE patient_id = 'P001'"
    vtrainer sql --format csv - < query.sql

The warehouse is ``--warehouse``, else the settings' warehouse (``$VTRAINER_WAREHOUSE``,
else ``$VTRAINER_DATA_DIR/clinic.duckdb``, else ``./data/clinic.duckdb``). Exit status 1 with a one-line message on stderr when the
warehouse is missing or busy, or the query fails or tries to change data.
"""

from __future__ import annotations

import argparse
import re
import sys

from flows.commands._common import add_warehouse_argument

__all__ = ["add_parser", "run", "FORMATS", "escape_controls", "format_frame"]

#: output formats of ``--format``
FORMATS = frozenset({"table", "csv", "json"})


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sql",
        help="run a read-only SQL query on the warehouse",
        description=(
            "Run one read-only SQL query on the warehouse (tables sessions, recognitions, "
            "recognition_scores, joint_deviation_summary, range_of_motion, feedback, "
            "frame_paths, joint_deviations, ingest_errors, session_history, analysis_errors, current_analysis; views "
            "patient_progress, range_of_motion_progress, analysis_backlog, weekly_progress, patient_trends, "
            "needs_attention, patient_overview). Only SELECT, EXPLAIN, PRAGMA and CALL "
            "statements run; see docs/warehouse.md."
        ),
    )
    parser.add_argument("query", help="the SQL query, or '-' to read it from stdin")
    add_warehouse_argument(parser)
    parser.add_argument(
        "--format", choices=sorted(FORMATS), default="table", help="output format (default table)"
    )
    parser.set_defaults(func=run)
    return parser


def _json_value(value):
    import math

    if value is None:
        return None
    if isinstance(value, float) and math.isnan(value):
        return None
    if hasattr(value, "isoformat"):
        return value.isoformat()
    if hasattr(value, "item"):  # numpy scalar
        return _json_value(value.item())
    return value


#: C0 and C1 control characters and DEL: a note holding ESC [ 2 J must not clear the terminal
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
#: in CSV, line ends and tabs inside a quoted field are data, the rest is escaped
_CONTROL_CSV = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]")
_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def escape_controls(text: str, *, keep_line_ends: bool = False) -> str:
    """``text`` with control characters written as escapes (``\\n``, ``\\t``, ``\\x1b``), so
    a value can never drive the terminal; with ``keep_line_ends`` (CSV) newlines, carriage
    returns and tabs stay."""
    pattern = _CONTROL_CSV if keep_line_ends else _CONTROL
    return pattern.sub(lambda m: _NAMED.get(m.group(0), f"\\x{ord(m.group(0)):02x}"), text)


def _escaped(df, *, keep_line_ends: bool = False):
    """``df`` with every text value (and column name) passed through :func:`escape_controls`."""
    def fix(v):
        return escape_controls(v, keep_line_ends=keep_line_ends) if isinstance(v, str) else v

    import pandas as pd

    out = df.copy()
    for c in out.columns:
        if pd.api.types.is_object_dtype(out[c]) or pd.api.types.is_string_dtype(out[c]):
            out[c] = out[c].map(fix)
    out.columns = [fix(str(c)) for c in df.columns]
    return out


def format_frame(df, fmt: str) -> str:
    """Render a query result as ``table``, ``csv`` or ``json`` text (newline-terminated).

    Control characters in values are escaped (:func:`escape_controls`): the table shows
    ``\\n`` and ``\\x1b`` instead of writing them to the terminal, CSV keeps line ends and
    tabs (quoted), JSON escapes them as JSON does."""
    import json

    if fmt == "csv":
        return _escaped(df, keep_line_ends=True).to_csv(index=False)
    if fmt == "json":
        records = [
            {str(k): _json_value(v) for k, v in row.items()}
            for row in df.astype(object).to_dict(orient="records")
        ]
        return json.dumps(records, indent=2) + "\n"
    n = len(df)
    if len(df.columns) == 0:
        return "OK\n"
    df = _escaped(df)
    if n:
        shown = df.astype(object).where(df.notna(), "NULL")  # NaT, NaN and None alike
        body = shown.to_string(index=False)
    else:
        body = "  ".join(map(str, df.columns))
    return f"{body}\n({n} row{'s' if n != 1 else ''})\n"


def _default_warehouse():
    from flows.settings import get_settings

    return get_settings().path("warehouse")


def run(args: argparse.Namespace) -> int:
    from warehouse.connection import WarehouseError
    from warehouse.query import run_sql

    query = sys.stdin.read() if args.query == "-" else args.query
    if not query.strip():
        print("error: empty query", file=sys.stderr)
        return 1
    path = args.warehouse or _default_warehouse()
    try:
        df = run_sql(path, query, date_as_object=True)
    except WarehouseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sys.stdout.write(format_frame(df, args.format))
    note = night_waiting(path)
    if note:
        print(f"note: {note}", file=sys.stderr)
    return 0


def night_waiting(path) -> str | None:
    """When the nightly load is waiting for readers of this warehouse: how long, in one line."""
    import json
    import os
    import time

    from warehouse.connection import waiting_marker

    try:
        info = json.loads(waiting_marker(path).read_text())
        since, pid = float(info["since"]), int(info["pid"])
        os.kill(pid, 0)
    except (OSError, ValueError, KeyError, TypeError):
        return None  # no night waiting (or it is gone)
    return (f"the nightly load (pid {pid}) has been waiting {time.time() - since:.0f} s for readers of this "
            "warehouse to close it; close long-running connections (duckdb, notebooks) so it can load")  # fmt: skip
