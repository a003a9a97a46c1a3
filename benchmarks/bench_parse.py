"""Parse throughput: pipeline.bvh.read_bvh against pybvh, side by side, on the real BVH set.

    python benchmarks/bench_parse.py [--repeats 5] [--dir ../shared/data/bvh]

Reports MB/s of BVH text (median of repeats, each over every file) for both readers and the
ratio, and writes benchmarks/results/parse.md. Without ../shared it generates a synthetic
31-joint file of ~20 MB instead.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.bvh import read_bvh  # noqa: E402


def _synthetic(dir_: Path) -> list[Path]:
    lines = ["HIERARCHY", "ROOT Hips", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"]
    for i in range(30):
        lines += [f"JOINT J{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Yrotation Xrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * 31
    rng = np.random.default_rng(0)
    vals = rng.uniform(-180, 180, size=(20000, 96))
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in vals)
    p = dir_ / "synthetic.bvh"
    p.write_text("\n".join(lines) + f"\nMOTION\nFrames: {len(vals)}\nFrame Time: 0.008333\n" + body + "\n")
    return [p]


def _time(fn, files, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for f in files:
            fn(f)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dir", type=Path, default=ROOT.parent / "shared" / "data" / "bvh")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    files = sorted(args.dir.rglob("*.bvh")) if args.dir.is_dir() else _synthetic(Path(tmp.name))
    # Only files both readers accept are timed, so the comparison is like for like.
    import pybvh

    def peer(f):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return pybvh.read_bvh_file(f)

    usable = []
    for f in files:
        try:
            peer(f)
            usable.append(f)
        except Exception as exc:  # noqa: BLE001 - a peer failure only excludes the file
            print(f"pybvh cannot read {f.name}: {type(exc).__name__}: {exc}"[:160])
    mb = sum(f.stat().st_size for f in usable) / 1e6
    for f in usable[:2]:  # warm up: numba import and cached kernels load (~1 s) stay out of the timing
        read_bvh(f)
        peer(f)
    ours = _time(read_bvh, usable, args.repeats)
    theirs = _time(peer, usable, args.repeats)
    rows = [
        ("pipeline.bvh.read_bvh", mb / ours, ours),
        ("pybvh.read_bvh_file", mb / theirs, theirs),
    ]
    out = [
        f"Parse throughput over {len(usable)} files, {mb:.1f} MB of BVH text, median of {args.repeats} runs.",
        "",
        "| reader | MB/s | seconds | ratio (pybvh time / ours) |",
        "|---|---|---|---|",
    ]
    for name, rate, secs in rows:
        out.append(f"| {name} | {rate:.0f} | {secs:.3f} | {theirs / secs:.2f} |")
    text = "\n".join(out)
    print(text)
    res = ROOT / "benchmarks" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "parse.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
