"""Side-by-side timings of the alignment stages against their peers (ANCHORS.md).

Usage: ``python benchmarks/bench_align.py [--quick]``

Every stage is timed in this one process, peer and ours, as the median of
repeats (numba compile excluded: each kernel runs once on a small input
first). Quadratic peers (dense forward filter, librosa and hmmlearn Viterbi)
run on a prefix of the exercise and are scaled linearly in the number of
transitions, ``time * (n_frames - 1) / (prefix - 1)``: their per-step cost
does not depend on the step. Where peer and ours solve the same problem the
script checks they agree (paths frame by frame, costs, matrices) and says so.
Writes ``benchmarks/results/align.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline.distance import difference_euler, difference_quaternion  # noqa: E402
from pipeline.dtw import dtw_cost  # noqa: E402
from pipeline.hmm import (  # noqa: E402
    evidence_inverse,
    forward_filter,
    log_evidence_inverse,
    transition_dense,
    transition_gaussian,
    viterbi,
)


def median_time(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def smooth_angles(rng, n, n_joints):
    """Smooth random joint angles [n, n_joints, 3], degrees: a few sines per channel."""
    t = np.linspace(0, 4 * np.pi, n)[:, None, None]
    out = np.zeros((n, n_joints, 3))
    for _ in range(3):
        f = rng.uniform(0.5, 3, size=(1, n_joints, 3))
        ph = rng.uniform(0, 2 * np.pi, size=(1, n_joints, 3))
        out += rng.uniform(5, 40, size=(1, n_joints, 3)) * np.sin(f * t + ph)
    return out


def euler_to_quat_zyx(angles):
    from scipy.spatial.transform import Rotation

    flat = angles.reshape(-1, 3)
    q = Rotation.from_euler("ZYX", flat, degrees=True).as_quat()
    return q.reshape(angles.shape[:-1] + (4,))


# ----------------------------------------------------------------------- peers


def peer_euler_broadcast(a, b, chunk=64):
    out = np.empty((a.shape[0], b.shape[0]))
    for i in range(0, a.shape[0], chunk):
        d = a[i : i + chunk, None] - b[None]
        out[i : i + chunk] = np.sqrt((d * d).sum(-1)).sum(-1)
    return out


def peer_euler_cdist(a, b):
    from scipy.spatial.distance import cdist

    out = np.zeros((a.shape[0], b.shape[0]))
    for j in range(a.shape[1]):
        out += cdist(a[:, j], b[:, j])
    return out


def peer_quat_matmul(qa, qb):
    out = np.zeros((qa.shape[0], qb.shape[0]))
    for j in range(qa.shape[1]):
        dot = np.abs(qa[:, j] @ qb[:, j].T)
        out += np.degrees(2 * np.arccos(np.minimum(dot, 1.0)))
    return out


def peer_forward_dense(E, T, n_steps):
    p = E[:, 0] / E[:, 0].sum()
    path = [int(np.argmax(p))]
    for t in range(1, n_steps):
        p = (T @ p) * E[:, t]
        p /= p.sum()
        path.append(int(np.argmax(p)))
    return np.array(path)


# ----------------------------------------------------------------------- memory


def peak_memory(n, m, j):
    """Peak RSS of distance + filter + viterbi in a fresh process, MiB (and the import baseline)."""
    code = f"""
import resource, sys, numpy as np
sys.path.insert(0, {str(REPO)!r})
from pipeline.distance import difference_quaternion
from pipeline.hmm import evidence_inverse, log_evidence_inverse, forward_filter, viterbi, transition_gaussian
rng = np.random.default_rng(1)
qa = rng.normal(size=({n}, {j}, 4)); qb = rng.normal(size=({m}, {j}, 4))
band = transition_gaussian({n}, floor=1e-4)
# warm the kernels (compile or cache load) before the baseline
D0 = difference_quaternion(qa[:8], qb[:8]); b0 = transition_gaussian(8)
forward_filter(evidence_inverse(D0), b0); viterbi(log_evidence_inverse(D0), b0)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
D = difference_quaternion(qa, qb)
E = evidence_inverse(D); r = forward_filter(E, band); del E
L = log_evidence_inverse(D); p, lp = viterbi(L, band)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(base / 1024, peak / 1024)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    base, peak = (float(x) for x in out.stdout.split())
    return base, peak


# ----------------------------------------------------------------------- main


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, < 30 s")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "align.md"))
    args = ap.parse_args(argv)

    if args.quick:
        n, m, j, reps, prefix, prefix_ff = 500, 200, 31, 3, 20, 50
    else:
        n, m, j, reps, prefix, prefix_ff = 5000, 2000, 31, 5, 20, 100
    rng = np.random.default_rng(2026)
    tmpl = smooth_angles(rng, n, j)
    warp = np.clip(np.cumsum(rng.uniform(0.5, 1.5, size=m)), 0, n - 1).astype(int)
    ex = tmpl[warp] + rng.normal(0, 2.0, size=(m, j, 3))
    qa, qb = euler_to_quat_zyx(tmpl), euler_to_quat_zyx(ex)

    # compile / cache-load everything once
    difference_euler(tmpl[:4], ex[:4])
    difference_euler(tmpl[:4], ex[:4], wrap=True)
    D_small = difference_quaternion(qa[:8], qb[:8])
    b_small = transition_gaussian(8, floor=1e-4)
    forward_filter(evidence_inverse(D_small), b_small)
    viterbi(log_evidence_inverse(D_small), b_small)
    dtw_cost(D_small)

    rows = []
    notes = []

    def row(stage, peer, t_peer, t_ours, target, agree):
        rows.append((stage, peer, t_peer, t_ours, target, agree))
        ratio = t_peer / t_ours if t_ours > 0 else float("nan")
        print(f"{stage:28s} {peer:34s} {t_peer:9.3f} s  ours {t_ours:8.4f} s  x{ratio:7.1f}  {agree}",
              flush=True)

    # Euler
    t_ours, D_e = median_time(lambda: difference_euler(tmpl, ex), reps)
    t_b, D_b = median_time(lambda: peer_euler_broadcast(tmpl, ex), 1 if not args.quick else reps)
    agree = f"max |diff| {np.abs(D_b - D_e).max():.2g} deg"
    row("Euler D (float32)", "numpy broadcast", t_b, t_ours, 0.25, agree)
    t_c, D_c = median_time(lambda: peer_euler_cdist(tmpl, ex), reps if args.quick else 2)
    row("Euler D (float32)", "scipy cdist per joint", t_c, t_ours, 0.25,
        f"max |diff| {np.abs(D_c - D_e).max():.2g} deg")
    del D_b, D_c

    # Quaternion
    t_ours, D_q = median_time(lambda: difference_quaternion(qa, qb), reps)
    t_p, D_p = median_time(lambda: peer_quat_matmul(qa, qb), 1 if not args.quick else reps)
    row("quaternion D (float32)", "numpy matmul + arccos", t_p, t_ours, 0.6,
        f"max |diff| {np.abs(D_p - D_q).max():.2g} deg")
    del D_p

    # Forward filter
    band = transition_gaussian(n, floor=1e-4)  # renormalize: rows of T.T sum to 1 (librosa checks)
    E = evidence_inverse(D_q)
    log_E = log_evidence_inverse(D_q)
    t_ours, res = median_time(lambda: forward_filter(E, band), reps)
    T = transition_dense(band)
    E64 = E.astype(np.float64)
    t_pref, path_dense = median_time(lambda: peer_forward_dense(E64, T, prefix_ff), 1)
    t_dense = t_pref * (m - 1) / (prefix_ff - 1)
    same = np.array_equal(path_dense, res.filtered_path[:prefix_ff])
    row("forward filter", f"dense numpy gemv ({prefix_ff}-frame prefix, scaled)", t_dense, t_ours,
        float("nan"), f"paths equal on prefix: {same}")

    # Viterbi
    t_ours, (path, lp) = median_time(lambda: viterbi(log_E, band), reps)
    path_pref, lp_pref = viterbi(log_E[:, :prefix], band)
    try:
        import librosa

        prob = np.ascontiguousarray(E64[:, :prefix])
        trans = np.ascontiguousarray(T.T)
        p_init = np.full(n, 1.0 / n)  # librosa multiplies p_init by prob[:, 0]: a constant shift
        t_lib, lib_path = median_time(
            lambda: librosa.sequence.viterbi(prob, trans, p_init=p_init), 1
        )
        row("Viterbi", f"librosa.sequence.viterbi ({prefix}-frame prefix, scaled)",
            t_lib * (m - 1) / (prefix - 1), t_ours, 0.2,
            f"paths equal on prefix: {np.array_equal(lib_path, path_pref)}")
    except ImportError:
        notes.append("librosa not installed: its row is missing")
    try:
        from hmmlearn import _hmmc

        frame_lp = np.ascontiguousarray(log_E[:, :prefix].T, dtype=np.float64)
        start = np.full(n, 1.0 / n)
        t_hmm, (hmm_lp, hmm_path) = median_time(lambda: _hmmc.viterbi(start, trans, frame_lp), 1)
        same = np.array_equal(hmm_path, path_pref)
        dlp = abs((hmm_lp - np.log(1.0 / n)) - lp_pref)
        row("Viterbi", f"hmmlearn _hmmc.viterbi ({prefix}-frame prefix, scaled)",
            t_hmm * (m - 1) / (prefix - 1), t_ours, 0.2,
            f"paths equal on prefix: {same}; |d log p| {dlp:.1e}")
    except ImportError:
        notes.append("hmmlearn not installed: its row is missing")
    del T

    # DTW
    D64 = D_q.astype(np.float64)
    t_ours, cost = median_time(lambda: dtw_cost(D_q, open_begin=False, open_end=False), reps)
    try:
        from tslearn.metrics import dtw_path_from_metric

        t_ts, (ts_path, ts_cost) = median_time(
            lambda: dtw_path_from_metric(D64, metric="precomputed"), reps
        )
        row("DTW (closed ends)", "tslearn precomputed", t_ts, t_ours, float("nan"),
            f"cost rel diff {abs(ts_cost - cost) / ts_cost:.1e}")
    except ImportError:
        notes.append("tslearn not installed: its row is missing")

    # memory
    base, peak = peak_memory(n, m, j)
    notes.append(
        f"Peak RSS of quaternion D + evidence + forward filter + log evidence + Viterbi at "
        f"{n} x {m} x {j}: {peak:.0f} MiB ({peak - base:.0f} MiB above the {base:.0f} MiB of a "
        f"process with the kernels loaded; fresh subprocess, ru_maxrss)."
    )
    print(notes[-1])

    lines = [
        "# Alignment benchmark",
        "",
        f"`python benchmarks/bench_align.py{' --quick' if args.quick else ''}`, "
        f"N x T = {n} x {m} (states x frames), {j} joints, random smooth angles, "
        f"exercise a time-warped noisy copy. Band sigma2 = 5, alpha = 1, floor = 1e-4, "
        f"renormalize. Medians of {reps} repeats for ours (numba compile excluded); "
        f"1-2 runs for peers over 1 s. Machine: {platform.machine()}, "
        f"{__import__('os').cpu_count()} cores, Python {platform.python_version()}.",
        "",
        "| stage | peer | peer s | ours s | peer/ours | target s | agreement |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for stage, peer, tp, to, tgt, agree in rows:
        tgt_s = "" if np.isnan(tgt) else f"{tgt:g}"
        lines.append(f"| {stage} | {peer} | {tp:.3f} | {to:.4f} | {tp / to:.1f} | {tgt_s} | {agree} |")
    lines += [""] + [f"- {x}" for x in notes] + [
        "- Prefix scaling: time on a prefix x (n_frames - 1) / (prefix - 1); the per-step cost "
        "of a dense step does not depend on t. ANCHORS.md checked this to within 7%.",
        "",
    ]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    print(json.dumps({"rows": len(rows)}))


if __name__ == "__main__":
    main()
