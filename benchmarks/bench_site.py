"""The clinic site's share of a night: the site stage, and what a night with the site costs more.

The same inbox (default: the demo clinic of ``make run``; ``--data DIR`` for another folder with
``inbox/`` and ``templates/``, e.g. the Bandai benchmark's 210 sessions laid out as an inbox)
through ``vtrainer nightly --json`` of this checkout with the site (the default) and with
``--no-site``, and with ``--baseline DIR`` the same nights of another checkout, each into a fresh
lake and warehouse, ``--rounds`` times in turn. Reported, medians over rounds: the night's wall,
its analysis and site stages, the site stage's share of the night, and the site's marginal share
``(wall with site - wall without) / wall with site`` (what the site really costs the night,
wherever its work runs: since the workers draw each report page while the analysis is in memory,
part of it is inside the analysis stage), and the workers' report-page seconds.

    python benchmarks/bench_site.py
    git worktree add /tmp/prev <rev> && python benchmarks/bench_site.py --baseline /tmp/prev
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_nightly import _night, load_average, write_table  # noqa: E402  (the same child-process night)


def _demo(data: Path) -> Path:
    """The demo clinic ``make run`` analyses (its default patients and weeks), made once."""
    if not (data / "inbox").is_dir():
        sys.path.insert(0, str(REPO))
        from flows.demo_clinic import make_demo_clinic

        make_demo_clinic(data)
    return data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="a folder with inbox/ and templates/ (default: the demo clinic)")
    ap.add_argument("--label", default=None, help="what --data is, for the table (default: its folder name)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", type=Path, help="another checkout (the previous release) measured beside this one")
    ap.add_argument("--warmup", action="store_true",
                    help="first one discarded night per checkout (a fresh checkout's first night compiles the numba kernels)")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "_work" / "site")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "site.md")
    args = ap.parse_args(argv)

    data = args.data.resolve() if args.data else _demo(args.work / "demo-clinic")
    label = args.label or ("demo clinic" if args.data is None else data.name)
    repos = [("previous", args.baseline.resolve())] if args.baseline else []
    repos.append(("this", REPO))
    runs: dict[tuple[str, bool], list[dict]] = {}
    for name, repo in repos if args.warmup else []:
        out = args.work / f"out-{name}-warmup"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        _night(data, out, args.workers, repo)
    for k in range(args.rounds):
        for name, repo in repos:
            for site in (True, False):
                out = args.work / f"out-{name}-{'site' if site else 'nosite'}"
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir(parents=True)
                s, wall, cpu, _ = _night(data, out, args.workers, repo, site=site)
                st = s["stage_seconds"]
                row = {"wall": wall, "night": s["seconds"], "analyse": st.get("analyse", 0.0), "site": st.get("site", 0.0),
                       "report_s": s["task_seconds"].get("report", 0.0), "cpu": cpu, "analysed": s["analysed"]}  # fmt: skip
                runs.setdefault((name, site), []).append(row)
                print(f"bench: round {k + 1} {name} {'site' if site else 'no site'}: {row}", flush=True)

    def med(name, site, key):
        return statistics.median(r[key] for r in runs[(name, site)])

    load = load_average()
    lines = [
        "# The clinic site's share of a night",
        "",
        f"`python benchmarks/bench_site.py{' --data ' + str(args.data) if args.data else ''} --rounds {args.rounds}`"
        + (" `--baseline <previous release>`" if args.baseline else ""),
        "",
        f"{label}: {runs[('this', True)][0]['analysed']} sessions through `vtrainer nightly` with the site and with "
        f"`--no-site`, {args.workers} local workers, fresh lake and warehouse each; {platform.machine()}, {os.cpu_count()} CPUs, "
        f"load average at the end {load}; {dt.date.today()}; medians of {args.rounds} round(s). Night = the flow's own seconds "
        "(the summary's); the marginal share = (night with site - night without) / night with site; worker report s = "
        "the seconds the workers spent drawing report pages (inside the analysis stage).",
        "",
        "| code | night s (site) | night s (no site) | analysis stage s (site / no site) | site stage s | site stage / night "
        "| marginal share | worker report s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    for name, _repo in repos:
        on, off = med(name, True, "night"), med(name, False, "night")
        lines.append(
            f"| {name} | {on:.1f} | {off:.1f} | {med(name, True, 'analyse'):.1f} / {med(name, False, 'analyse'):.1f} "
            f"| {med(name, True, 'site'):.1f} | {med(name, True, 'site') / on:.1%} | {(on - off) / on:.1%} "
            f"| {med(name, True, 'report_s'):.1f} |"
        )
    write_table(args.out, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
