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
import sys

from flows.commands._common import add_warehouse_argument

__all__ = ["add_parser", "run", "FORMATS"]

#: output formats of ``--format``
FORMATS = frozenset({"table", "csv", "json"})


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sql",
        help="run a read-only SQL query on the warehouse",
        description=(
            "Run one read-only SQL query on the warehouse (tables sessions, recognitions, "
            "recognition_scores, frame_paths, joint_deviations, range_of_motion, feedback, "
            "ingest_errors; views patient_progress, range_of_motion_progress)."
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


def format_frame(df, fmt: str) -> str:
    """Render a query result as ``table``, ``csv`` or ``json`` text (newline-terminated)."""
    import json

    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "json":
        records = [
            {str(k): _json_value(v) for k, v in row.items()}
            for row in df.astype(object).to_dict(orient="records")
        ]
        return json.dumps(records, indent=2) + "\n"
    n = len(df)
    if len(df.columns) == 0:
        return "OK\n"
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
    from warehouse.loader import WarehouseError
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
    return 0
