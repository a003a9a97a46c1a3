"""Peak memory and time of the HMM decode against a template library, and the full-rate
hindsight path: today's implementation beside the streamed one, in one run (issue 13).

Usage: ``python benchmarks/bench_memory.py [--quick] [--no-big] [--out PATH]`` (``--quick``: one
run per case instead of three below 1e8 cells, one timing per hindsight mode).

Memory: each (implementation, size) runs in its own child process (numba kernels loaded from the
cache and warmed on a tiny case first); the child reports its peak RSS above its RSS after the
warm-up (``/proc/self/clear_refs`` resets the high-water mark) and the tracemalloc peak (NumPy
arrays; numba's own small buffers are not traced). Sizes are session frames at the analysis rate
against a library of 3,500 states (five templates) and 50,000 frames against 10,000 states.
The difference matrix is the default model's (quaternion, float32, 20 joints, smooth synthetic
motion); the decode is recognition's: the stacked library, segments, exponential evidence with
``tau`` picked from ``D``, forward filter and Viterbi.

- ``before``: the decode as it was (``D`` stacked from per-template blocks, whole-matrix
  evidence, :func:`~pipeline.hmm.forward_filter` then :func:`~pipeline.hmm.viterbi`).
- ``stream-D``: :func:`pipeline.align.decode` on the same stacked ``D`` (what
  ``recognize`` gets today without changes: evidence and backpointers streamed).
- ``stream``: :func:`pipeline.align.decode` on a :class:`~pipeline.align.DifferenceBlocks`
  (``D`` never whole; default 256 MiB budget, checkpointed backpointers past it).

Hindsight: real takes re-timed with the known warps of ``tests/unit/test_align.py`` at 120 fps,
aligned at 30 fps (``hindsight="analysis"``, today), refined coarse-to-fine (``"refined"``) and
decoded at the full rate (``"full"``): share of frames right (within 3 template frames or 3
degrees of the truth) and the median time of ``align`` per mode.

Writes ``benchmarks/results/memory.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.align import AlignConfig, DifferenceBlocks, PoseFeatures, auto_tau, decode, difference  # noqa: E402
from pipeline.hmm import (  # noqa: E402
    evidence_exponential,
    forward_filter,
    log_evidence_exponential,
    transition_gaussian,
    viterbi,
)

N_JOINTS = 20
N_TEMPLATES = 5


def _status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    return 0


def smooth_quats(rng, n, n_joints):
    """Smooth random joint rotations [n, n_joints, 4], scalar-last."""
    from scipy.spatial.transform import Rotation

    t = np.linspace(0, n / 30.0 * 0.8, n)[:, None, None]
    ang = np.zeros((n, n_joints, 3))
    for _ in range(3):
        f = rng.uniform(0.3, 2, size=(1, n_joints, 3))
        ph = rng.uniform(0, 2 * np.pi, size=(1, n_joints, 3))
        ang += rng.uniform(5, 40, size=(1, n_joints, 3)) * np.sin(f * t + ph)
    return Rotation.from_euler("ZYX", ang.reshape(-1, 3), degrees=True).as_quat().reshape(n, n_joints, 4)


def feats(q):
    return PoseFeatures(tuple(f"j{i}" for i in range(q.shape[1])), np.zeros(q.shape[:2] + (3,)), np.ascontiguousarray(q), 30.0)


def library_case(n_states, n_frames, seed=13):
    rng = np.random.default_rng(seed)
    sizes = [n_states // N_TEMPLATES] * N_TEMPLATES
    sizes[-1] += n_states - sum(sizes)
    templates = tuple(feats(smooth_quats(rng, s, N_JOINTS)) for s in sizes)
    session = feats(smooth_quats(rng, n_frames, N_JOINTS))
    w = np.full(N_JOINTS, 1.0 / N_JOINTS)
    return templates, (w,) * N_TEMPLATES, session


def decode_before(templates, weights, session, cfg, segments):
    """The decode as it was before issue 13 (recognize's vstack, whole-matrix evidence)."""
    blocks = [difference(t, session, w, cfg.distance) for t, w in zip(templates, weights, strict=True)]
    D = np.vstack(blocks)
    del blocks
    band = transition_gaussian(D.shape[0], sigma2=cfg.sigma2, alpha=1.0, floor=cfg.floor, cyclic=[False] * len(segments), edge=cfg.edge, segments=segments)
    tau = auto_tau(D, fraction=cfg.tau_fraction, min_deg=cfg.tau_min_deg)
    ev = evidence_exponential(D, tau=tau)
    filt = forward_filter(ev, band)
    del ev
    le = log_evidence_exponential(D, tau=tau)
    path, _ = viterbi(le, band)
    return path, filt.filtered_path


def run_case(impl, n_states, n_frames):
    cfg = AlignConfig()
    # warm-up: load every kernel from numba's cache on a tiny case
    t, w, s = library_case(50 * N_TEMPLATES, 200, seed=1)
    seg = list(np.cumsum([0] + [x.n_frames for x in t])[:-1])
    decode_before(t, w, s, cfg, seg)
    decode(DifferenceBlocks(t, w, s, cfg.distance), cfg, alpha=1.0, segments=seg, cyclic=[False] * len(seg), memory_budget=1 << 16)
    templates, weights, session = library_case(n_states, n_frames)
    seg = [int(x) for x in np.cumsum([0] + [x.n_frames for x in templates])[:-1]]
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass
    rss0 = _status("VmRSS")
    tracemalloc.start()
    t0 = time.perf_counter()
    c0 = time.process_time()
    if impl == "before":
        path, fpath = decode_before(templates, weights, session, cfg, seg)
    elif impl == "stream-D":
        D = np.vstack([difference(t, session, w, cfg.distance) for t, w in zip(templates, weights, strict=True)])
        dec = decode(D, cfg, alpha=1.0, segments=seg, cyclic=[False] * len(seg))
        path, fpath = dec.viterbi_path, dec.filter.filtered_path
    else:
        dec = decode(DifferenceBlocks(templates, weights, session, cfg.distance), cfg, alpha=1.0, segments=seg, cyclic=[False] * len(seg))
        path, fpath = dec.viterbi_path, dec.filter.filtered_path
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    _, traced = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    hwm = _status("VmHWM")
    digest = int(np.sum(path * np.arange(1, len(path) + 1) % 1000003)) ^ int(np.sum(fpath * 7 % 1000003))
    return {"impl": impl, "n_states": n_states, "n_frames": n_frames, "wall_s": wall, "cpu_s": cpu,
            "traced_peak": traced, "rss_peak": max(hwm - rss0, 0), "digest": digest}


def child(impl, n_states, n_frames, repeats):
    out = []
    for _ in range(repeats):
        cmd = [sys.executable, __file__, "--case", f"{impl}:{n_states}:{n_frames}"]
        r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-3000:])
        out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return out


# ------------------------------------------------------------------------------------ hindsight


def hindsight(quick):
    from pipeline.align import align, config_weights, features
    from pipeline.bvh import read_bvh
    from pipeline.distance import difference_band
    from pipeline.joints import pair_joints
    from pipeline.motion import Motion
    from pipeline.warps import Warp, warp_motion

    base = Path(os.environ.get("VT_SHARED_BVH", REPO.parent / "shared" / "data" / "bvh"))
    if not base.is_dir():
        base = Path("/work/shared/data/bvh")
    pairs = {"cmu-05_20": ("cmu-cgspeed-mb/05_20.bvh", "cmu-cgspeed-mb/walk.bvh"),
             "wave_hello_1": ("animated-drawings-27j/wave_hello_1.bvh", "animated-drawings-27j/jumping.bvh")}

    def take(rel):
        m = read_bvh(base / rel)
        return Motion(m.skeleton, m.frame_time, m.values[1:], m.source, m.sha256)

    warps = {
        "speed": lambda n, o: Warp(name="speed", speed=((0, 1.3), (0.5, 0.75))),
        "step_back": lambda n, o: Warp(name="step_back", step_back=(int(n * 0.6), int(n * 0.25))),
        "corrupt": lambda n, o: Warp(name="corrupt", corrupt=(n // 3, 90)),
        "flips": lambda n, o: Warp(name="flips", flips=0.1),
        "lead_in": lambda n, o: Warp(name="lead_in", lead_in=(o, 360)),
        "early_stop": lambda n, o: Warp(name="early_stop", early_stop=0.6),
        "pause": lambda n, o: Warp(name="pause", pause=(n // 2, 240)),
        "noise3": lambda n, o: Warp(name="noise3", noise_deg=3.0),
    }
    modes = ("analysis", "refined", "full")
    rows = []
    tot = {m: [0, 0] for m in modes}
    times = {m: [] for m in modes}
    agree = [0, 0]
    hows = {}
    for pname, (tr, orr) in pairs.items():
        tpl, other = take(tr), take(orr)
        for wname, mk in warps.items():
            ex, truth = warp_motion(tpl, mk(tpl.n_frames, other))
            cfg0 = AlignConfig()
            joints = pair_joints(tpl, ex, cfg0.joints)
            ft = features(tpl, joints, cfg0)
            w = config_weights(ft, cfg0)
            ok = truth >= 0
            res = {}
            for mode in modes:
                cfg = replace(cfg0, hindsight=mode)
                align(tpl, ex, cfg)  # warm (features are memoised on the Motion)
                ts = []
                for _ in range(1 if quick else 3):
                    t0 = time.perf_counter()
                    a = align(tpl, ex, cfg)
                    ts.append(time.perf_counter() - t0)
                times[mode].append(statistics.median(ts))
                p = a.viterbi_path
                frames = np.flatnonzero(ok)
                dpose = difference_band(ft.quat, ft.quat[truth[frames]], p[frames], 1, weights=w)[:, 0]
                right = (np.abs(p[frames] - truth[frames]) <= 3) | (dpose <= 3.0)
                res[mode] = (int(right.sum()), int(frames.size), p, a.hindsight)
                tot[mode][0] += int(right.sum())
                tot[mode][1] += int(frames.size)
                if mode == "refined":
                    hows[a.hindsight] = hows.get(a.hindsight, 0) + 1
            same = int(np.sum(res["refined"][2] == res["full"][2]))
            agree[0] += same
            agree[1] += len(res["full"][2])
            rows.append((pname, wname, tpl.n_frames, ex.n_frames, *(res[m][0] / res[m][1] for m in modes), same / len(res["full"][2]), res["refined"][3],
                         *(times[m][-1] for m in modes)))
    return rows, tot, times, agree, hows


def fmt_mb(b):
    return f"{b / 2**20:,.0f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-big", action="store_true", help="skip the 50k x 10k case")
    ap.add_argument("--no-hindsight", action="store_true")
    ap.add_argument("--sizes", help="comma list of STATESxFRAMES (default 3500x3000,3500x12000,3500x48000,10000x50000)")
    ap.add_argument("--impls", default="before,stream-D,stream", help="comma list of before, stream-D, stream")
    ap.add_argument("--append", action="store_true", help="append the rows to --out instead of writing it")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "memory.md"))
    args = ap.parse_args(argv)
    if args.case:
        impl, n, m = args.case.split(":")
        print(json.dumps(run_case(impl, int(n), int(m))))
        return 0
    sizes = [(3500, 3000), (3500, 12000), (3500, 48000)]
    if not args.no_big:
        sizes.append((10000, 50000))
    if args.sizes:
        sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    impls = tuple(args.impls.split(","))
    lines = ["# Memory and time of the library decode; full-rate hindsight (issue 13)", "",
             f"`python benchmarks/bench_memory.py{' --quick' if args.quick else ''}` on {platform.machine()}, "
             f"{os.cpu_count()} cores (shared with other work: wall times are noisy, CPU seconds steadier), "
             f"python {platform.python_version()}, numpy {np.__version__}.", "",
             "Peak memory is the child process's peak RSS above its RSS after warm-up (MiB) and the "
             "tracemalloc peak of NumPy arrays (MiB); time is the median over separate processes.", "",
             "| states x frames | impl | runs | peak RSS MiB | traced peak MiB | wall s | CPU s | wall / before | same paths |",
             "|---|---|---|---|---|---|---|---|---|"]
    for n, m in sizes:
        reps = 1 if n * m > 1e8 else (1 if args.quick else 3)
        res = {impl: child(impl, n, m, reps) for impl in impls}
        tb = statistics.median(r["wall_s"] for r in res["before"]) if "before" in res else float("nan")
        for impl, rs in res.items():
            wall = statistics.median(r["wall_s"] for r in rs)
            cpu = statistics.median(r["cpu_s"] for r in rs)
            rss = max(r["rss_peak"] for r in rs)
            tr = max(r["traced_peak"] for r in rs)
            same = ("yes" if rs[0]["digest"] == res["before"][0]["digest"] else "NO") if "before" in res else "n/a"
            lines.append(f"| {n:,} x {m:,} | {impl} | {len(rs)} | {fmt_mb(rss)} | {fmt_mb(tr)} | {wall:.2f} | {cpu:.2f} | {wall / tb:.2f} | {same} |")
            print(lines[-1], flush=True)
    if not args.no_hindsight:
        rows, tot, times, agree, hows = hindsight(args.quick)
        lines += ["", "## Hindsight path at the recordings' own rate", "",
                  "Real takes (120 fps) re-timed with known warps, analysed at 30 fps. Right: within 3 template "
                  "frames or 3 degrees (weighted pose difference) of the truth, over frames with a truth. "
                  "`refined = full`: share of frames where the coarse-to-fine path equals the full-rate decode's. "
                  "Times: median `align` wall seconds (warm).", "",
                  "| pair | warp | template frames | exercise frames | right: 30 fps | right: refined | right: full | refined = full | refined how | s: 30 fps | s: refined | s: full |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.1%} | {r[5]:.1%} | {r[6]:.1%} | {r[7]:.1%} | {r[8]} | {r[9]:.3f} | {r[10]:.3f} | {r[11]:.3f} |")
        ta = sum(times["analysis"])
        lines += ["", "| mode | right (all frames) | total align s | cost / 30 fps |", "|---|---|---|---|"]
        for mode in ("analysis", "refined", "full"):
            lines.append(f"| {mode} | {tot[mode][0] / tot[mode][1]:.2%} | {sum(times[mode]):.2f} | {sum(times[mode]) / ta:.2f} |")
        lines += ["", f"Refined path equal to the full-rate decode on {agree[0] / agree[1]:.2%} of frames; "
                  f"how the refined paths were made: {hows}."]
        print("\n".join(lines[-8:]))
    if args.append:
        with open(args.out, "a") as fh:
            fh.write("\n".join(line for line in lines[8:]) + "\n")
    else:
        Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
