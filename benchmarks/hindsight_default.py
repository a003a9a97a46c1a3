"""Which hindsight path is the default: frames right on re-timed real takes, and a session's CPU.

The 16 re-timed real takes of ``bench_memory.py``'s hindsight table (two real takes, eight known
warps each: speed changes, a step back, corrupted frames, Euler flips, a lead-in, an early
stop, a pause, noise): for each hindsight mode, the share of frames whose path is right (within
3 template frames of the truth, or a pose within 3 degrees of it), over all and on the worst
take; and what a whole session's analysis costs in each mode (``analyse_session`` with a
library of that take and the other one as a second exercise: CPU seconds, median of
``--repeat``, ratio against the 30 fps path in the same run). Needs ``../shared/data/bvh``.

    python benchmarks/hindsight_default.py
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "hindsight.md")
    args = ap.parse_args(argv)

    import numpy as np
    from bench_memory import hindsight

    from pipeline.analysis import analyse_session
    from pipeline.bvh_write import write_bvh
    from pipeline.config import AnalysisConfig
    from pipeline.motion import Motion
    from pipeline.templates import load_library
    from pipeline.warps import Warp, warp_motion

    rows, tot, _, _, _ = hindsight(quick=True)
    modes = ("analysis", "refined", "full")
    right = {m: tot[m][0] / tot[m][1] for m in modes}
    worst = {m: min(r[4 + k] for r in rows) for k, m in enumerate(modes)}

    # a session's whole analysis in each mode
    from pipeline.bvh import read_bvh

    base = REPO.parent / "shared" / "data" / "bvh"
    if not base.is_dir():
        base = Path("/work/shared/data/bvh")
    pairs = {"cmu-05_20": ("cmu-cgspeed-mb/05_20.bvh", "cmu-cgspeed-mb/walk.bvh"),
             "wave_hello_1": ("animated-drawings-27j/wave_hello_1.bvh", "animated-drawings-27j/jumping.bvh")}  # fmt: skip
    cpu = {m: [] for m in ("analysis", "refined")}
    for tr, orr in pairs.values():
        tmp = Path(tempfile.mkdtemp())
        try:
            for k, rel in enumerate((tr, orr)):
                shutil.copy(base / rel, tmp / f"exercise{k}.bvh")
            library = load_library(tmp)
            m = read_bvh(base / tr)
            tpl = Motion(m.skeleton, m.frame_time, m.values[1:], m.source, m.sha256)
            for w in (Warp(name="speed", speed=((0, 1.3), (0.5, 0.75))), Warp(name="pause", pause=(tpl.n_frames // 2, 240))):
                ex, _ = warp_motion(tpl, w)
                write_bvh(ex, tmp / "session.bvh")
                session = read_bvh(tmp / "session.bvh")
                for mode in cpu:
                    cfg = AnalysisConfig()
                    cfg = replace(cfg, alignment=replace(cfg.alignment, hindsight=mode))
                    analyse_session(session, library, config=cfg)  # warm
                    ts = []
                    for _ in range(args.repeat):
                        t = time.process_time()
                        analyse_session(session, library, config=cfg)
                        ts.append(time.process_time() - t)
                    cpu[mode].append(statistics.median(ts))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    ratio = float(np.median(np.array(cpu["refined"]) / np.array(cpu["analysis"])))
    lines = [
        "# Hindsight path: 30 fps against refined full rate",
        "",
        f"{len(rows)} re-timed real takes (bench_memory.py's hindsight set); frames right: within 3 template frames of "
        "the truth or a pose within 3 degrees of it.",
        "",
        "| hindsight | frames right | worst take | session analysis CPU s (median of 4 sessions) | CPU vs 30 fps |",
        "|---|---:|---:|---:|---:|",
        f"| 30 fps (`analysis`) | {right['analysis']:.2%} | {worst['analysis']:.2%} | {statistics.median(cpu['analysis']):.2f} | 1.00x |",
        f"| refined (`refined`) | {right['refined']:.2%} | {worst['refined']:.2%} | {statistics.median(cpu['refined']):.2f} | {ratio:.2f}x |",
        f"| full rate (`full`) | {right['full']:.2%} | {worst['full']:.2%} | | |",
        "",
        "Reproduce: `python benchmarks/hindsight_default.py` (needs ../shared/data/bvh).",
    ]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
