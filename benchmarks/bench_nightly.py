"""Nightly job cost: CPU per session by stage, fixed cost per night, peak memory, storage.

For each night ``SESSIONSxFRAMES`` (synthetic sessions of pipeline.synth: CMU 31 joints,
30 fps, five exercises plus idle time) a fresh lake and warehouse, one ``vtrainer nightly``
as a child process (what a clinic runs), then a second night with nothing new (the fixed cost
every night pays). ``--baseline DIR`` runs another checkout (a worktree of the previous
release) on the same inbox in the same run, so the two rows compare under the same load.

    python benchmarks/bench_nightly.py                                   # 25/100/400 x 3k, 12k, 48k frames
    python benchmarks/bench_nightly.py --nights 25x3000 --baseline /tmp/prev
    python benchmarks/bench_nightly.py --nights 20x3000,20x3000r --repeat 3  # a routine against one exercise
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def make_night(root: Path, n_sessions: int, n_frames: int, seed: int = 7, routines: bool = False) -> int:
    """Templates (five exercises) and ``n_sessions`` inbox sessions; returns total frames.
    ``routines``: each session three exercises one after another (2 s of standing between),
    the same frames in all."""
    import numpy as np

    from flows.demo_clinic import make_demo_clinic
    from pipeline.bvh_write import write_bvh
    from pipeline.motion import Motion
    from pipeline.synth import EXERCISES, make_session, rep_frames

    make_demo_clinic(root, n_patients=1, n_weeks=1, seed=seed)  # templates + sidecars
    shutil.rmtree(root / "inbox")
    rng = np.random.default_rng(seed)
    names = sorted(EXERCISES)
    total = 0
    start = dt.date(2025, 1, 6)
    for i in range(n_sessions):
        idle = 3.0
        parts = []
        exercises = [names[(i + k) % len(names)] for k in range(3)] if routines else [names[i % len(names)]]
        for k, ex in enumerate(exercises):
            frames = n_frames / len(exercises)
            reps = max(1, min(100, round((frames - 2 * idle * 30) / rep_frames(ex))))
            m, _ = make_session(ex, n_reps=reps, idle_start_s=idle if k == 0 else 1.0, idle_end_s=idle if k == len(exercises) - 1 else 1.0,
                                rom_scale=float(rng.uniform(0.6, 1.0)), seed=seed * 10_000 + i * 10 + k)  # fmt: skip
            parts.append(m)
        motion = parts[0] if len(parts) == 1 else Motion(parts[0].skeleton, parts[0].frame_time, np.concatenate([m.values for m in parts]))
        p = root / "inbox" / f"p{i % 20 + 1:03d}" / f"{start + dt.timedelta(days=i // 20)}_{i:04d}.bvh"
        p.parent.mkdir(parents=True, exist_ok=True)
        write_bvh(motion, p)
        total += motion.n_frames
    return total


#: runs a command and prints the peak RSS (KiB) of its largest process: RUSAGE_CHILDREN keeps the
#: maximum over every child a process ever waited for, so each night gets a fresh parent
_PEAK_OF = """
import resource, subprocess, sys
code = subprocess.run(sys.argv[1:]).returncode
print("bench-peak-kib", resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr)
sys.exit(code)
"""


def _night(data: Path, out: Path, workers: int, repo: Path = REPO, site: bool = False) -> tuple[dict, float, float, int]:
    """One ``vtrainer nightly --no-site --json`` (``site``: with the site) of ``repo`` as a child process: (summary, wall
    seconds, CPU seconds of the whole process tree, peak RSS of its largest process in KiB).
    The tree's CPU is read from ``RUSAGE_CHILDREN``: the flow process and every process it
    waited for (the local cluster's workers), so nothing the night spent is missed; the peak
    from a small parent of this night alone (:data:`_PEAK_OF`)."""
    import json
    import re
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    env = {**os.environ, "PYTHONPATH": str(repo), "PREFECT_HOME": str(out / "prefect-home")}
    cmd = [str(REPO / ".venv" / "bin" / "vtrainer"), "nightly", "--inbox", str(data / "inbox"),
           "--templates", str(data / "templates"), "--lake", str(out / "lake"), "--warehouse", str(out / "clinic.duckdb"),
           "--workers", str(workers), "--json"] + ([] if site else ["--no-site"])  # fmt: skip
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _PEAK_OF, *cmd], capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode:
        raise SystemExit(f"vtrainer nightly exited {r.returncode}:\n{r.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    peak = re.findall(r"^bench-peak-kib (\d+)$", r.stderr, re.MULTILINE)
    return json.loads(r.stdout.strip().splitlines()[-1]), wall, cpu, int(peak[-1]) if peak else after.ru_maxrss


def load_average() -> str:
    """The machine's 1, 5 and 15 minute load averages, for a result's header ("n/a" where unknown)."""
    try:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def write_table(out: Path, lines: list[str]) -> None:
    """Print a benchmark's Markdown result and write it to ``out`` (its folder made)."""
    text = "\n".join(lines) + "\n"
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


def _frames(inbox: Path) -> int:
    """Frames of motion in every BVH under ``inbox`` (its ``Frames:`` lines)."""
    total = 0
    for f in inbox.rglob("*.bvh"):
        with f.open() as fh:
            total += next(int(line.split(":")[1]) for line in fh if line.startswith("Frames:"))
    return total


def _size(*paths: Path, seen: set | None = None) -> int:
    """Bytes on disk under ``paths``, each file once: a hard link (the warehouse's links to the
    lake's joint_deviations files) counts where it was first seen, in ``seen`` when given."""
    seen = set() if seen is None else seen
    total = 0
    for p in paths:
        for f in (p.rglob("*") if p.is_dir() else [p] if p.exists() else []):
            st = f.stat()
            if f.is_file() and (st.st_dev, st.st_ino) not in seen:
                seen.add((st.st_dev, st.st_ino))
                total += st.st_size
    return total


def measure(work: Path, n_sessions: int, n_frames: int, workers: int, repo: Path = REPO, routines: bool = False) -> dict:
    """A night of ``n_sessions`` new sessions, then a night with nothing new (the fixed cost)."""
    kind = "r" if routines else ""
    data = work / f"clinic-{n_sessions}x{n_frames}{kind}"
    if not (data / "inbox").is_dir():
        make_night(data, n_sessions, n_frames, routines=routines)
    motion_min = _frames(data / "inbox") / 30.0 / 60.0
    out = work / f"out-{n_sessions}x{n_frames}{kind}-{repo.name}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    s, wall, cpu, rss = _night(data, out, workers, repo)
    s2, wall2, cpu2, _ = _night(data, out, workers, repo)  # nothing new: what every night pays
    ts = s["task_seconds"]
    nan = float("nan")
    if "analysis_cpu" not in ts:  # a release before the tasks counted their own CPU: not known
        ts = {**ts, "ingest_cpu": nan, "analysis_cpu": nan}
    task_cpu = ts["ingest_cpu"] + ts["analysis_cpu"]
    load = s["stage_seconds"].get("load", 0.0)
    n = max(1, s["analysed"])
    bvh = _size(data / "inbox")
    return {
        "sessions": n_sessions, "frames": n_frames, "routines": routines, "analysed": s["analysed"], "wall": wall, "cpu": cpu,
        "analysis_cpu_per_min": ts["analysis_cpu"] / motion_min,
        "ingest_cpu": ts["ingest_cpu"] / n, "analysis_cpu": ts["analysis_cpu"] / n,
        "load": load / n, "load_share": load / cpu, "orchestration": max(0.0, cpu - task_cpu - load - cpu2) / cpu if not math.isnan(task_cpu) else nan,
        "fixed_wall": wall2, "fixed_cpu": cpu2, "peak_mib": rss / 1024, "cores_used": cpu / wall / workers,
        "storage": _size(out / "lake", out / "clinic.duckdb", out / "clinic.duckdb.files") / bvh, "bvh_mb": bvh / n_sessions / 1e6,
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nights", default="25x3000,100x3000,400x3000,4x12000,2x48000",
                    help="comma-separated SESSIONSxFRAMES nights (default: 25, 100, 400 sessions of 3k frames; 12k and 48k frames); "
                         "a trailing r (25x3000r) makes each session a routine of three exercises")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", type=Path, help="another checkout (the previous release) measured beside this one")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "_work" / "nightly")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "nightly.md")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run every night this many times, interleaved (all nights once, then again), and report the medians; "
                         "with a routine night beside its one-exercise night, also the median of the rounds' ratios")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")

    specs = [s.strip().lower() for s in args.nights.split(",")]
    runs: dict[tuple[str, str], list[dict]] = {}
    for k in range(args.repeat):
        for spec in specs:
            routines = spec.endswith("r")
            n_s, n_f = (int(x) for x in spec.rstrip("r").split("x"))
            for label, repo in [("previous", args.baseline), ("this", REPO)]:
                if repo is None:
                    continue
                m = measure(args.work, n_s, n_f, args.workers, repo.resolve(), routines)
                runs.setdefault((label, spec), []).append(m)
                print(f"bench: round {k + 1} of {args.repeat}, {label} {spec}: {m}", flush=True)
    rows = [(label, _median_row(ms)) for (label, _), ms in runs.items()]
    ratios = _routine_ratios(runs)

    load = load_average()
    lines = [
        "# Nightly job: CPU, fixed cost, memory and storage per session",
        "",
        f"`python benchmarks/bench_nightly.py --nights {args.nights} --workers {args.workers}"
        + (f" --repeat {args.repeat}`" if args.repeat > 1 else "`")
        + (" `--baseline <previous release>`" if args.baseline else ""),
        "",
        f"Synthetic sessions (CMU 31 joints, 30 fps, five exercises) through `vtrainer nightly --no-site`, "
        f"{args.workers} local workers; {platform.machine()}, {os.cpu_count()} CPUs, load average at the end {load}; "
        f"{dt.date.today()}; " + (f"medians of {args.repeat} interleaved rounds. " if args.repeat > 1 else "") + "CPU seconds come from the whole process tree (flow, scheduler, workers); "
        "per-session figures are the tasks' own CPU; the load is the flow process's wall seconds of the warehouse "
        "load (one writer, no worker busy meanwhile), over tree CPU in `load / tree CPU`; orchestration = tree CPU minus task CPU, the load and "
        "the fixed cost, over tree CPU; fixed cost = a second night with nothing new.",
        "",
        "| code | sessions x frames | wall s | tree CPU s | ingest CPU s/session | analysis CPU s/session | analysis CPU s/min of motion "
        "| load s/session | load / tree CPU "
        "| orchestration | fixed cost s (wall / CPU) | peak MiB (largest process) | CPU / wall / workers | lake + warehouse / BVH |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    for label, m in rows:
        lines.append(
            f"| {label} | {m['sessions']} x {m['frames']}{' routines' if m['routines'] else ''} | {m['wall']:.1f} | {m['cpu']:.1f} | {m['ingest_cpu']:.3f} | "
            f"{m['analysis_cpu']:.3f} | {m['analysis_cpu_per_min']:.2f} | {m['load']:.3f} | {m['load_share']:.1%} | {m['orchestration']:.1%} | {m['fixed_wall']:.1f} / {m['fixed_cpu']:.1f} | "
            f"{m['peak_mib']:.0f} | {m['cores_used']:.2f} | {m['storage']:.2f}x |"
        )  # fmt: skip
    for label, (each, med) in ratios.items():
        lines += ["", f"Routine / one exercise, analysis CPU per minute of motion ({label}): **{med:.2f}x** (median of the rounds; "
                      f"each round's {', '.join(f'{r:.2f}' for r in each)})"]  # fmt: skip
    write_table(args.out, lines)
    return 0


def _median_row(ms: list[dict]) -> dict:
    """The rounds of one night as one row: each figure's median."""
    return {k: (statistics.median(m[k] for m in ms) if isinstance(v, float) else v) for k, v in ms[0].items()}


def _routine_ratios(runs: dict[tuple[str, str], list[dict]]) -> dict[str, tuple[list[float], float]]:
    """Per code, a routine night's analysis CPU per minute over that of the one-exercise night of
    the same size in the same round (machine drift between rounds cancels), and their median."""
    out = {}
    for (label, spec), ms in runs.items():
        one = runs.get((label, spec.rstrip("r")))
        if spec.endswith("r") and one:
            each = [r["analysis_cpu_per_min"] / o["analysis_cpu_per_min"] for r, o in zip(ms, one, strict=True)]
            out[f"{label}, {spec.rstrip('r')}"] = (each, statistics.median(each))
    return out


if __name__ == "__main__":
    sys.exit(main())
