"""``vtrainer demo [--run] [--data DIR]``: a demo clinic, and (``--run``) a night over it.

When ``DIR/inbox`` holds no recordings, writes the synthetic demo clinic there
(:func:`flows.demo_clinic.make_demo_clinic`: five exercise templates with sidecars, patients'
sessions for some weeks, one truncated file and one session sidecar). With ``--run`` it then
runs the nightly flow and prints what was recognised, each patient's progress per week, how to
query the warehouse, and last the path of the clinic site's index page (the night writes the
site unless ``VTRAINER_NIGHTLY_SITE=0``). ``make run`` is ``vtrainer demo --run``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_parser", "run", "vtrainer_command", "RECOGNITIONS_SQL", "PROGRESS_SQL", "LATEST_SQL"]

#: one row per session: what the night recognised
RECOGNITIONS_SQL = """
SELECT s.session_id, s.patient_id, s.recorded_on,
       coalesce(r.exercise, '(not recognised)') AS exercise,
       r.best_candidate, round(r.score, 3) AS score
FROM sessions AS s
LEFT JOIN recognitions AS r USING (session_id)
ORDER BY s.patient_id, s.recorded_on, s.session_id
"""

#: a patient's latest session with a recognised exercise (the one the demo draws a report of)
LATEST_SQL = """
SELECT s.session_id
FROM sessions AS s JOIN recognitions AS r USING (session_id)
WHERE s.patient_id = ? AND r.exercise IS NOT NULL
ORDER BY s.recorded_on DESC, s.session_id
LIMIT 1
"""

#: per patient, exercise and ISO week: sessions, coverage, key-joint range of motion, deficit
PROGRESS_SQL = """
SELECT patient_id, exercise, iso_week,
       count(*)                               AS sessions,
       round(avg(coverage), 2)                AS coverage,
       round(avg(mean_session_peak_deg), 1)   AS rom_deg,       -- degrees: peak from neutral
       round(avg(mean_deficit_deg), 1)        AS deficit_deg,   -- template minus session peak
       round(avg(mean_deviation_deg), 1)      AS deviation_deg
FROM patient_progress
WHERE exercise IS NOT NULL
GROUP BY patient_id, exercise, iso_week
ORDER BY patient_id, exercise, iso_week
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="make a synthetic demo clinic under ./data and (--run) run the nightly job on it",
        description=(
            "Write a synthetic demo clinic (templates and an inbox of patient sessions) under "
            "--data when its inbox is empty or absent; with --run, run the nightly job over it "
            "and print the recognitions and each patient's weekly progress."
        ),
    )
    p.add_argument("--run", action="store_true", help="run the nightly job after making the data")
    p.add_argument("--data", type=Path, default=None, help="data folder (default: $VTRAINER_DATA_DIR or ./data)")
    p.add_argument("--patients", type=int, default=4, help="patients in a new demo clinic (default 4)")
    p.add_argument("--weeks", type=int, default=6, help="weeks of sessions per patient (default 6)")
    p.add_argument("--seed", type=int, default=0, help="random seed of a new demo clinic (default 0)")
    p.add_argument("--workers", type=int, default=None, help="local Dask worker processes (default: $VTRAINER_WORKERS or 2)")
    p.set_defaults(func=run)


def vtrainer_command() -> tuple[str, str | None]:
    """How to run ``vtrainer`` from a new shell, and the activate script when that helps.

    ``("vtrainer", None)`` when the ``vtrainer`` on ``PATH`` is this one; else the path of the
    entry point beside this interpreter, relative to the working folder when it is below it
    (``make run`` prints ``.venv/bin/vtrainer``), and that environment's ``bin/activate``."""
    import os
    import shutil

    here = Path(sys.executable).parent / "vtrainer"
    found = shutil.which("vtrainer")
    if found and here.exists() and Path(found).resolve() == here.resolve():
        return "vtrainer", None
    if not here.exists():
        return f"{sys.executable} -m flows.cli", None

    def short(p: Path) -> str:
        rel = os.path.relpath(p)
        return rel if not rel.startswith("..") else str(p)

    activate = here.parent / "activate"
    return short(here), (short(activate) if activate.exists() else None)


def _has_recordings(inbox: Path) -> bool:
    return inbox.is_dir() and any(p.suffix.lower() == ".bvh" for p in inbox.rglob("*") if p.is_file())


def run(args: argparse.Namespace) -> int:
    from flows.commands.nightly import absolute, flow_parameters, quiet_prefect
    from flows.settings import get_settings

    settings = get_settings()
    # absolute as flow_parameters makes the inbox and templates, so the two compare
    data = Path(absolute(args.data if args.data is not None else settings.data_dir))
    ns = argparse.Namespace(inbox=None, templates=None, lake=None, warehouse=None, workers=args.workers,
                            dask_address=None, reports=False, paper=False, site=None)  # fmt: skip
    if args.data is not None:  # --data wins over VTRAINER_INBOX etc.
        ns.inbox, ns.templates = data / "inbox", data / "templates"
        ns.lake, ns.warehouse = data / "lake", data / "clinic.duckdb"
    params = flow_parameters(ns, data_dir=data)
    inbox, templates = Path(params["inbox"]), Path(params["templates"])

    if _has_recordings(inbox):
        print(f"demo: {inbox} already holds recordings; using them as they are")
    else:
        from flows.demo_clinic import make_demo_clinic

        if inbox != data / "inbox" or templates != data / "templates":
            print(f"error: the demo clinic is written to {data}/inbox and {data}/templates; "
                  "unset VTRAINER_INBOX/VTRAINER_TEMPLATES or pass --data", file=sys.stderr)  # fmt: skip
            return 2
        print(f"demo: writing a demo clinic ({args.patients} patients, {args.weeks} weeks) under {data} ...", flush=True)
        m = make_demo_clinic(data, n_patients=args.patients, n_weeks=args.weeks, seed=args.seed)
        print(f"demo: {len(m['templates'])} templates in {templates}, {len(m['sessions'])} recordings "
              f"in {inbox} ({len(m['bad_files'])} deliberately broken)")  # fmt: skip
    if not args.run:
        flag = f" --data {data}" if args.data is not None else ""
        print(f"demo: now run the nightly job:  vtrainer demo --run{flag}")
        return 0

    quiet_prefect(warehouse=params["warehouse"])
    from flows.commands.sql import format_frame
    from flows.night import run_nightly
    from warehouse.query import run_sql

    summary = run_nightly(**params)
    wh = params["warehouse"]
    print("\nRecognitions")
    print(format_frame(run_sql(wh, RECOGNITIONS_SQL, date_as_object=True), "table"), end="")
    print("\nProgress per patient, exercise and week (patient_progress)")
    print(format_frame(run_sql(wh, PROGRESS_SQL), "table"), end="")
    first = run_sql(wh, "SELECT min(patient_id) AS p FROM sessions")["p"].iloc[0]
    report_path = progress_path = None
    from flows.site import default_site_dir
    from pipeline.site import session_page

    site = Path(params["site_dir"]) if params["site_dir"] else default_site_dir(wh)
    try:  # one session report (the site's, when the night drew it) and one progress report
        from flows.reports import progress_report, session_report

        latest = run_sql(wh, LATEST_SQL, [first])
        out = data / "reports"
        if len(latest):
            sid = latest["session_id"].iloc[0]
            drawn = site / session_page(sid)
            report_path = drawn if params["site"] and drawn.is_file() else session_report(
                sid, warehouse=wh, lake=params["lake"], templates=templates, out=out)  # fmt: skip
        progress_path = progress_report(first, warehouse=wh, out=out)
    except Exception as exc:  # a report is a bonus: never fail the demo for it
        print(f"demo: report not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    print(f"\nwarehouse: {wh}")
    if report_path:
        print(f"session report:  {report_path}")
    if progress_path:
        print(f"progress report: {progress_path}")
    v, activate = vtrainer_command()
    print("try" + (f" (or first `source {activate}`, then plain `vtrainer`)" if activate else "") + ":")
    print(f"  {v} sql --warehouse {wh} \"SELECT * FROM patient_progress WHERE patient_id = '{first}'\"")
    print(f"  {v} sql --warehouse {wh} \"SELECT source_path, error FROM ingest_errors\"")
    print(f"  {v} progress {first} --warehouse {wh}")
    print(f"  {v} report --patient {first} --warehouse {wh} --out {data / 'reports'}")
    if report_path:
        sid = Path(report_path).stem.removeprefix("session-")
        print(f"  {v} report {sid} --warehouse {wh} --lake {params['lake']} --templates {templates} --out {data / 'reports'}")
    print(f"  {v} site --warehouse {wh} --out {site}")
    index = site / "index.html"
    if params["site"] and index.is_file():
        print(f"\nclinic site (open it in a browser): {index.resolve()}")
    from flows.night import summary_ok

    return 0 if summary_ok(summary) else 1
