"""Session report drawing time: CPU and wall per report, this checkout against another one.

One night of ``--sessions`` synthetic sessions of ~``--frames`` frames (the inbox of
``bench_nightly.py``) through ``vtrainer nightly --no-site`` of this checkout and, with
``--baseline DIR``, of another checkout (a worktree of the previous release) on the same inbox in
the same run. Then each checkout draws every session's report from its own warehouse and lake,
in one child process per checkout (the template library loaded once there, as the site does),
``--repeat`` times: the figures are the medians over sessions and repeats of CPU seconds
(``time.process_time``: every thread of the process) and wall seconds per report, and the size
of a page. The first report of a process (imports, the library) is reported on its own.

    python benchmarks/bench_report.py
    git worktree add /tmp/prev <rev> && python benchmarks/bench_report.py --baseline /tmp/prev
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_nightly import _night, make_night, write_table  # noqa: E402  (the same inbox and night)

_DRAW = r"""
import json, sys, time
from pathlib import Path
from flows.reports import session_report
import duckdb
wh, lake, templates, out, repeat = sys.argv[1], sys.argv[2], sys.argv[3], Path(sys.argv[4]), int(sys.argv[5])
con = duckdb.connect(wh, read_only=True)
sids = [r[0] for r in con.execute("SELECT session_id FROM sessions ORDER BY session_id").fetchall()]
con.close()
rows = []
for k in range(repeat):
    for sid in sids:
        c, w = time.process_time(), time.perf_counter()
        p = session_report(sid, warehouse=wh, lake=lake, templates=templates, out=out)
        rows.append({"session": sid, "round": k, "cpu": time.process_time() - c, "wall": time.perf_counter() - w,
                     "bytes": Path(p).stat().st_size})
print(json.dumps(rows))
"""


def draw(repo: Path, out: Path, data: Path, repeat: int) -> list[dict]:
    """Every session's report drawn by ``repo`` from the night in ``out``: one row per report."""
    env = {**os.environ, "PYTHONPATH": str(repo), "PREFECT_HOME": str(out / "prefect-home")}
    r = subprocess.run([sys.executable, "-c", _DRAW, str(out / "clinic.duckdb"), str(out / "lake"), str(data / "templates"),
                        str(out / "reports"), str(repeat)], capture_output=True, text=True, env=env, check=False,
                       cwd=repo)  # fmt: skip  (cwd: `python -c` puts it first on sys.path)
    if r.returncode:
        raise SystemExit(f"drawing the reports with {repo} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def summarise(rows: list[dict]) -> dict:
    rest = rows[1:] or rows
    return {
        "n": len(rows),
        "first_cpu": rows[0]["cpu"],
        "cpu": statistics.median(r["cpu"] for r in rest),
        "wall": statistics.median(r["wall"] for r in rest),
        "kib": statistics.median(r["bytes"] for r in rest) / 1024,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=4)
    ap.add_argument("--frames", type=int, default=3000, help="approximate frames per session")
    ap.add_argument("--repeat", type=int, default=3, help="times each report is drawn")
    ap.add_argument("--workers", type=int, default=2, help="the nights' workers")
    ap.add_argument("--baseline", type=Path, help="another checkout (the previous release) measured on the same inbox")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "_work" / "report")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "report.md")
    args = ap.parse_args(argv)

    shutil.rmtree(args.work, ignore_errors=True)
    data = args.work / "clinic"
    frames = make_night(data, args.sessions, args.frames)
    checkouts = [("this checkout", REPO)] + ([("baseline " + args.baseline.name, args.baseline.resolve())] if args.baseline else [])
    results = {}
    for name, repo in checkouts:
        out = args.work / ("out-" + name.replace(" ", "-"))
        print(f"{name}: night of {args.sessions} sessions ({frames} frames)", flush=True)
        _night(data, out, args.workers, repo=repo)
        print(f"{name}: drawing {args.sessions} reports x {args.repeat}", flush=True)
        results[name] = summarise(draw(repo, out, data, args.repeat))
    mine = results["this checkout"]
    lines = [
        "# Session report drawing time",
        "",
        f"{args.sessions} synthetic sessions, {frames / args.sessions:.0f} frames each (CMU skeleton, 30 fps), "
        f"each report drawn {args.repeat} times by one process per checkout; medians after the process's first report.",
        "",
        "| checkout | CPU s / report | wall s / report | first report CPU s | page KiB | CPU vs this checkout |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        lines.append(f"| {name} | {r['cpu']:.3f} | {r['wall']:.3f} | {r['first_cpu']:.2f} | {r['kib']:.0f} | {r['cpu'] / mine['cpu']:.1f}x |")
    lines += ["", f"Reproduce: `python benchmarks/bench_report.py{' --baseline DIR' if args.baseline else ''}`"]
    write_table(args.out, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
