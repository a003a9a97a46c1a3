"""Nightly job throughput: a night of synthetic sessions through ``vtrainer nightly``'s flow.

A five-exercise library and ``--sessions`` sessions of about ``--frames`` frames each
(pipeline.synth: CMU 31-joint skeleton, 30 fps, repetitions of the five exercises plus idle
time), one fresh lake and warehouse per worker count, all in one process with one Prefect API.
Reports sessions per minute (analysis stage and end to end), where the time goes (ingest,
library, analysis per stage summed over tasks, warehouse load) and writes a Markdown table.

    python benchmarks/bench_nightly.py                                  # 200 x ~3000 frames, 1 and 2 workers
    python benchmarks/bench_nightly.py --sessions 24 --frames 1500      # smaller
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def make_night(root: Path, n_sessions: int, n_frames: int, seed: int = 7) -> int:
    """Templates (five exercises) and ``n_sessions`` inbox sessions; returns total frames."""
    import numpy as np

    from flows.demo_clinic import make_demo_clinic
    from pipeline.bvh_write import write_bvh
    from pipeline.synth import EXERCISES, make_session, rep_frames

    make_demo_clinic(root, n_patients=1, n_weeks=1, seed=seed)  # templates + sidecars
    shutil.rmtree(root / "inbox")
    rng = np.random.default_rng(seed)
    names = sorted(EXERCISES)
    total = 0
    start = dt.date(2025, 1, 6)
    for i in range(n_sessions):
        ex = names[i % len(names)]
        idle = 3.0
        reps = max(1, min(100, round((n_frames - 2 * idle * 30) / rep_frames(ex))))
        motion, _ = make_session(ex, n_reps=reps, idle_start_s=idle, idle_end_s=idle,
                                 rom_scale=float(rng.uniform(0.6, 1.0)), seed=seed * 10_000 + i)  # fmt: skip
        p = root / "inbox" / f"p{i % 20 + 1:03d}" / f"{start + dt.timedelta(days=i // 20)}_{i:04d}.bvh"
        p.parent.mkdir(parents=True, exist_ok=True)
        write_bvh(motion, p)
        total += motion.n_frames
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=200)
    ap.add_argument("--frames", type=int, default=3000, help="approximate frames per session")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "_work" / "nightly")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "nightly.md")
    args = ap.parse_args(argv)

    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("PREFECT_SERVER_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("PREFECT_HOME", str(args.work / "prefect-home"))
    shutil.rmtree(args.work, ignore_errors=True)
    data = args.work / "clinic"
    t0 = time.perf_counter()
    total_frames = make_night(data, args.sessions, args.frames)
    gen_s = time.perf_counter() - t0
    print(f"bench: {args.sessions} sessions, {total_frames} frames ({total_frames / args.sessions:.0f} per session) "
          f"generated in {gen_s:.0f} s", flush=True)  # fmt: skip

    from flows.nightly import nightly_flow, prefect_api

    rows = []
    with prefect_api():
        for w in [int(x) for x in args.workers.split(",")]:
            out = args.work / f"w{w}"
            t = time.perf_counter()
            s = nightly_flow(str(data / "inbox"), str(data / "templates"), str(out / "lake"),
                             str(out / "clinic.duckdb"), workers=w)  # fmt: skip
            wall = time.perf_counter() - t
            rows.append((w, s, wall))

    cpu = os.cpu_count()
    try:
        load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "n/a"
    lines = [
        "# Nightly job throughput",
        "",
        f"`python benchmarks/bench_nightly.py --sessions {args.sessions} --frames {args.frames} --workers {args.workers}`",
        "",
        f"{args.sessions} synthetic sessions ({total_frames / args.sessions:.0f} frames each on average, CMU 31 joints, "
        f"30 fps) against a five-exercise library; {platform.processor() or platform.machine()}, {cpu} CPUs, "
        f"load average at the end {load}; {dt.date.today()}. Fresh lake and warehouse per row; the same "
        "Prefect API (temporary local server) for all rows.",
        "",
        "| workers | end to end s | sessions/min end to end | analyse stage s | sessions/min analysing | ingest s | library s | load s | other s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for w, s, wall in rows:
        st = s["stage_seconds"]
        other = wall - sum(st.values())
        lines.append(
            f"| {w} | {wall:.1f} | {s['analysed'] / wall * 60:.1f} | {st['analyse']:.1f} | "
            f"{s['analysed'] / st['analyse'] * 60 if st['analyse'] else float('nan'):.1f} | {st['ingest']:.1f} | "
            f"{st['library']:.1f} | {st['load']:.1f} | {other + st.get('discover', 0):.1f} |"
        )
    lines += ["", "Where the workers' time goes (seconds summed over tasks, per session in brackets):", "",
              "| workers | " + " | ".join(sorted(rows[0][1]["task_seconds"])) + " |",
              "|---:|" + "---:|" * len(rows[0][1]["task_seconds"])]  # fmt: skip
    for w, s, _ in rows:
        ts = s["task_seconds"]
        n = max(1, s["analysed"])
        lines.append(f"| {w} | " + " | ".join(f"{ts[k]:.1f} ({ts[k] / (n if k != 'ingest' else max(1, s['ingested_new'])):.2f})" for k in sorted(ts)) + " |")
    lines += ["", "Recognised (last row): " + ", ".join(f"{k} {v}" for k, v in rows[-1][1]["recognised"].items())
              + f"; not recognised {rows[-1][1]['not_recognised']}.", ""]  # fmt: skip
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.out.exists() and "## What limits it" in args.out.read_text():
        notes = args.out.read_text().split("## What limits it", 1)[1]
        text += "\n## What limits it" + notes
    args.out.write_text(text if text.endswith("\n") else text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
