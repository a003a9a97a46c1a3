"""The routine benchmark's segment figures in a minute: for trying segmentation rules.

`../shared/bandai-bench/routines` runs two full nights (about 3 minutes) and reads
`session_segments` from the warehouses. This script composes the same seeded routines with
that script's own functions (its truth, its score), cuts each one in-process with
:func:`pipeline.recognize.recognize` (segments only: no alignment, so no repetition counts) on
two processes, and prints frame accuracy, blocks found, unknown blocks rejected, extra
segments and boundary errors per set, and the blocks it misses. On 2026-12-24 it gave exactly
the benchmark's figures for those (open 95.0%, 89/94, 55/55, 5 extra; closed 93.7%, 138/149,
10 extra) in 52 s. The benchmark itself stays the measure; run it before claiming a figure.

    python benchmarks/routines_fast.py [open] [closed] [--work DIR]

Needs ../shared/bandai-bench (skips with a message when absent).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from importlib.machinery import SourceFileLoader
from multiprocessing import Pool
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO.parent / "shared" / "bandai-bench" / "routines"

_LIBRARIES: dict[str, object] = {}


def _segments(job: tuple[str, str]) -> tuple[str, list[dict]]:
    """One routine's segments as the benchmark reads them (first and last frame, inclusive)."""
    from pipeline.bvh import read_bvh
    from pipeline.config import AnalysisConfig
    from pipeline.recognize import recognize
    from pipeline.templates import load_library

    path, templates = job
    if templates not in _LIBRARIES:
        _LIBRARIES[templates] = load_library(templates)
    cfg = AnalysisConfig()
    r = recognize(read_bvh(path), _LIBRARIES[templates], cfg.recognition, freeze=cfg.freeze)
    sha = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return sha, [{"start": s.start, "end": s.stop - 1, "exercise": s.decision.exercise, "n_rep": None} for s in r.segments]


def _templates(rt, work: Path, name: str, library: list[str]) -> Path:
    """The set's template folder as the benchmark lays it out: the library's takes, no sidecars."""
    out = work / f"templates-{name}"
    if not out.is_dir():
        out.mkdir(parents=True)
        for e in library:
            (out / f"{e}.bvh").write_bytes((rt.ev.DATA / "templates" / f"{e}.bvh").read_bytes())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sets", nargs="*", help="open, closed or both (default both)")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "_work" / "routines_fast")
    args = ap.parse_args(argv)
    args.sets = args.sets or ["open", "closed"]
    if set(args.sets) - {"open", "closed"}:
        ap.error(f"sets must be open or closed, not {sorted(set(args.sets) - {'open', 'closed'})}")
    if not BENCH.is_file():
        print(f"skipped: {BENCH} is absent (../shared/bandai-bench)")
        return 0
    sys.path.insert(0, str(REPO))
    rt = SourceFileLoader("routines_bench", str(BENCH)).load_module()
    ev = rt.ev
    args.work.mkdir(parents=True, exist_ok=True)
    truth_file = args.work / "truth.json"
    if not truth_file.is_file():
        truth_file.write_text(json.dumps(rt.build_inbox(args.work, rt.make_routines(ev.list_sessions(ev.DATA / "sessions")))))
    truth = json.loads(truth_file.read_text())
    all_exercises = sorted(p.stem for p in (ev.DATA / "templates").glob("*.bvh"))
    for name in args.sets:
        library = list(ev.DEV_LIBRARY) if name == "open" else all_exercises
        templates = _templates(rt, args.work, name, library)
        jobs = [(str(args.work / "inbox" / t["inbox"]), str(templates)) for t in truth.values()]
        with Pool(2) as pool:
            segs = dict(pool.map(_segments, jobs))
        s = rt.score(truth, segs, library)
        found, n_known, rej, n_unknown, _, extra, n = s["counts"]
        print(f"{name}: frames {s['frame']:.1%}, blocks found {found}/{n_known}, unknown rejected {rej}/{n_unknown}, "
              f"extra segments {extra} in {n} routines, boundary error median {s['bound_med']:.2f} s, p90 {s['bound_p90']:.2f} s")  # fmt: skip
        for miss in s["misses"]:
            if "counted" not in miss:  # no repetition counts here
                print("   ", miss)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
