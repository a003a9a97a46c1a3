"""``vtrainer progress``: one patient's progress, week by week, per exercise.

Reads the ``patient_progress`` view (one row per session) and prints, for each
recognised exercise, one line per ISO week (Monday): sessions, template coverage,
share of unsure frames, mean joint deviation, mean range of motion of the key joints,
its deficit against the template, and the change of range since the first week.
Sessions whose exercise was not recognised are counted at the end.

Exit status 1 with a one-line message when the warehouse is missing or the patient
has no sessions.
"""

from __future__ import annotations

import argparse
import sys

from flows.commands._common import add_warehouse_argument

__all__ = ["add_parser", "run", "weekly"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "progress",
        help="print one patient's progress week by week",
        description="Print one patient's progress week by week, per recognised exercise.",
    )
    parser.add_argument("patient_id", metavar="PATIENT_ID", help="as in sessions.patient_id")
    add_warehouse_argument(parser)
    parser.add_argument("--exercise", metavar="E", default=None, help="only this exercise")
    parser.set_defaults(func=run)
    return parser


def weekly(sessions):
    """Aggregate ``patient_progress`` rows of one exercise by week.

    Parameters
    ----------
    sessions : pandas.DataFrame
        rows of ``patient_progress`` for one patient and exercise.

    Returns
    -------
    pandas.DataFrame
        one row per week: ``week``, ``sessions``, ``coverage``, ``unsure_share``,
        ``deviation_deg``, ``rom_deg``, ``deficit_deg``, ``rom_change_deg`` (against the
        first week with a range), means over the week's sessions.
    """
    out = (
        sessions.groupby("week", sort=True)
        .agg(
            sessions=("session_id", "count"),
            coverage=("coverage", "mean"),
            unsure_share=("unsure_share", "mean"),
            deviation_deg=("mean_deviation_deg", "mean"),
            rom_deg=("mean_session_peak_deg", "mean"),
            deficit_deg=("mean_deficit_deg", "mean"),
        )
        .reset_index()
    )
    first = out["rom_deg"].dropna()
    out["rom_change_deg"] = out["rom_deg"] - (first.iloc[0] if len(first) else float("nan"))
    return out


def _render(table) -> str:
    def num(fmt):
        return lambda v: "-" if v != v else fmt.format(v)  # NaN -> "-"

    shown = table.rename(
        columns={
            "week": "week of",
            "unsure_share": "unsure",
            "deviation_deg": "deviation°",
            "rom_deg": "ROM°",
            "deficit_deg": "deficit°",
            "rom_change_deg": "ROM change°",
        }
    )
    return shown.to_string(
        index=False,
        formatters={
            "coverage": num("{:.0%}"),
            "unsure": num("{:.0%}"),
            "deviation°": num("{:.1f}"),
            "ROM°": num("{:.1f}"),
            "deficit°": num("{:.1f}"),
            "ROM change°": num("{:+.1f}"),
        },
    )


def _default_warehouse():
    from flows.settings import get_settings

    return get_settings().path("warehouse")


def run(args: argparse.Namespace) -> int:
    from warehouse.connection import WarehouseError
    from warehouse.query import progress

    path = args.warehouse or _default_warehouse()
    try:
        df = progress(path, args.patient_id, exercise=args.exercise, date_as_object=True)
    except (WarehouseError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if df.empty:
        what = f" on exercise {args.exercise!r}" if args.exercise else ""
        print(f"error: no sessions for patient {args.patient_id!r}{what}", file=sys.stderr)
        return 1

    dates = df["recorded_on"].dropna()
    span = f", {dates.min()} to {dates.max()}" if len(dates) else ""
    lines = [f"Patient {args.patient_id}: {len(df)} session{'s' if len(df) != 1 else ''}{span}"]
    recognised = df[df["exercise"].notna()]
    for exercise, rows in recognised.groupby("exercise", sort=True):
        lines += ["", f"{exercise}", _render(weekly(rows))]
    unrecognised = df[df["exercise"].isna()]
    if len(unrecognised):
        ids = ", ".join(unrecognised["session_id"])
        lines += ["", f"not recognised: {len(unrecognised)} session(s): {ids}"]
    print("\n".join(lines))
    return 0
