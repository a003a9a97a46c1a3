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
import os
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

MINS = {}


def median_time(fn, repeats):
    """Median wall time of ``repeats`` calls and the last output; the minimum goes to MINS[fn]."""
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    MINS["last"] = min(times)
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
    """Peak RSS of distance + filter + viterbi in a fresh process, MiB, and the RSS before.

    The kernels are warmed first (cache load or compile: LLVM's own peak would
    hide ours), then the kernel's high-water mark is reset through
    /proc/self/clear_refs so VmHWM measures only the pipeline.
    """
    code = f"""
import sys, numpy as np
sys.path.insert(0, {str(REPO)!r})
from pipeline.distance import difference_quaternion
from pipeline.hmm import evidence_inverse, log_evidence_inverse, forward_filter, viterbi, transition_gaussian
def status(key):
    for line in open('/proc/self/status'):
        if line.startswith(key):
            return float(line.split()[1]) / 1024
rng = np.random.default_rng(1)
qa = rng.normal(size=({n}, {j}, 4)); qb = rng.normal(size=({m}, {j}, 4))
D0 = difference_quaternion(qa[:8], qb[:8]); b0 = transition_gaussian(8)
forward_filter(evidence_inverse(D0), b0); viterbi(log_evidence_inverse(D0), b0)
forward_filter(evidence_inverse(D0), b0, threads=True); viterbi(log_evidence_inverse(D0), b0, threads=True)
band = transition_gaussian({n}, floor=1e-4)
with open('/proc/self/clear_refs', 'w') as f:
    f.write('5')
base = status('VmRSS')
D = difference_quaternion(qa, qb)
E = evidence_inverse(D); r = forward_filter(E, band); del E
L = log_evidence_inverse(D); p, lp = viterbi(L, band)
print(base, status('VmHWM'))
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
    forward_filter(evidence_inverse(D_small), b_small, threads=True)
    viterbi(log_evidence_inverse(D_small), b_small, threads=True)
    try:  # peers that compile on first use (librosa, tslearn use numba)
        import librosa

        librosa.sequence.viterbi(np.full((3, 4), 0.5), np.full((3, 3), 1 / 3))
    except ImportError:
        pass
    try:
        from tslearn.metrics import dtw_path_from_metric

        dtw_path_from_metric(np.ones((3, 4)), metric="precomputed")
    except ImportError:
        pass

    rows = []
    notes = []

    def row(stage, peer, t_peer, t_ours, target, agree, ours_min):
        rows.append((stage, peer, t_peer, t_ours, ours_min, target, agree))
        ratio = t_peer / t_ours if t_ours > 0 else float("nan")
        print(f"{stage:24s} {peer:48s} {t_peer:9.3f} s  ours {t_ours:8.4f} s (min {ours_min:.4f})"
              f"  x{ratio:7.1f}  {agree}", flush=True)

    def ours(fn):
        t, out = median_time(fn, reps)
        return t, MINS["last"], out

    # Euler
    t_ours, t_min, D_e = ours(lambda: difference_euler(tmpl, ex))
    t_b, D_b = median_time(lambda: peer_euler_broadcast(tmpl, ex), 1 if not args.quick else reps)
    row("Euler D (float32)", "numpy broadcast", t_b, t_ours, 0.25,
        f"max abs diff {np.abs(D_b - D_e).max():.2g} deg", t_min)
    t_c, D_c = median_time(lambda: peer_euler_cdist(tmpl, ex), reps if args.quick else 2)
    row("Euler D (float32)", "scipy cdist per joint", t_c, t_ours, 0.25,
        f"max abs diff {np.abs(D_c - D_e).max():.2g} deg", t_min)
    del D_b, D_c

    # Quaternion
    t_ours, t_min, D_q = ours(lambda: difference_quaternion(qa, qb))
    t_p, D_p = median_time(lambda: peer_quat_matmul(qa, qb), 1 if not args.quick else reps)
    row("quaternion D (float32)", "numpy matmul + arccos", t_p, t_ours, 0.6,
        f"max abs diff {np.abs(D_p - D_q).max():.2g} deg", t_min)
    del D_p

    # Forward filter (ours: serial, the default)
    band = transition_gaussian(n, floor=1e-4)  # renormalize: rows of T.T sum to 1 (librosa checks)
    E = evidence_inverse(D_q)
    log_E = log_evidence_inverse(D_q)
    t_ours, t_min, res = ours(lambda: forward_filter(E, band))
    t_thr, t_thr_min, res_t = ours(lambda: forward_filter(E, band, threads=True))
    assert np.array_equal(res_t.filtered_path, res.filtered_path)
    T = transition_dense(band)
    E64 = E.astype(np.float64)
    t_pref, path_dense = median_time(lambda: peer_forward_dense(E64, T, prefix_ff), 1)
    t_dense = t_pref * (m - 1) / (prefix_ff - 1)
    same = np.array_equal(path_dense, res.filtered_path[:prefix_ff])
    row("forward filter", f"dense numpy gemv ({prefix_ff}-frame prefix, scaled)", t_dense, t_ours,
        float("nan"), f"paths equal on prefix: {same}", t_min)
    row("forward filter", "ours threads=True (peer column) vs serial", t_thr, t_ours,
        float("nan"), f"identical output; threaded min {t_thr_min:.4f} s", t_min)

    # Viterbi
    t_ours, t_min, (path, lp) = ours(lambda: viterbi(log_E, band))
    t_thr, t_thr_min, (path_t, lp_t) = ours(lambda: viterbi(log_E, band, threads=True))
    assert np.array_equal(path_t, path) and lp_t == lp
    row("Viterbi", "ours threads=True (peer column) vs serial", t_thr, t_ours, 0.2,
        f"identical output; threaded min {t_thr_min:.4f} s", t_min)
    path_pref, lp_pref = viterbi(log_E[:, :prefix], band)
    trans = np.ascontiguousarray(T.T)  # [from, to], as librosa and hmmlearn expect
    try:
        import librosa

        prob = np.ascontiguousarray(E64[:, :prefix])
        p_init = np.full(n, 1.0 / n)  # librosa multiplies p_init by prob[:, 0]: a constant shift
        t_lib, lib_path = median_time(
            lambda: librosa.sequence.viterbi(prob, trans, p_init=p_init), 1
        )
        row("Viterbi", f"librosa.sequence.viterbi ({prefix}-frame prefix, scaled)",
            t_lib * (m - 1) / (prefix - 1), t_ours, 0.2,
            f"paths equal on prefix: {np.array_equal(lib_path, path_pref)}", t_min)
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
            f"paths equal on prefix: {same}; log p diff {dlp:.1e}", t_min)
    except ImportError:
        notes.append("hmmlearn not installed: its row is missing")
    T = trans = None  # free the dense matrices

    # DTW
    D64 = D_q.astype(np.float64)
    t_ours, t_min, cost = ours(lambda: dtw_cost(D_q, open_begin=False, open_end=False))
    try:
        from tslearn.metrics import dtw_path_from_metric

        t_ts, (ts_path, ts_cost) = median_time(
            lambda: dtw_path_from_metric(D64, metric="precomputed"), reps
        )
        row("DTW (closed ends)", "tslearn precomputed", t_ts, t_ours, float("nan"),
            f"cost rel diff {abs(ts_cost - cost) / ts_cost:.1e}", t_min)
    except ImportError:
        notes.append("tslearn not installed: its row is missing")

    # memory
    base, peak = peak_memory(n, m, j)
    notes.append(
        f"Peak RSS of quaternion D + evidence + forward filter + log evidence + Viterbi at "
        f"{n} x {m} x {j}: {peak - base:.0f} MiB above the {base:.0f} MiB of a process with "
        f"the kernels loaded (fresh subprocess, VmHWM after clear_refs). Float32 D, E and "
        f"log E are {3 * n * m * 4 / 2**20:.0f} MiB; Viterbi backpointers int8, "
        f"{n * m / 2**20:.0f} MiB."
    )
    print(notes[-1])

    lines = [
        "# Alignment benchmark",
        "",
        f"`python benchmarks/bench_align.py{' --quick' if args.quick else ''}`, "
        f"N x T = {n} x {m} (states x frames), {j} joints, random smooth angles, "
        f"exercise a time-warped noisy copy. Band sigma2 = 5, alpha = 1, floor = 1e-4, "
        f"renormalize. Medians (and minima) of {reps} repeats for ours, serial HMM kernels "
        f"(the default; numba compile excluded); 1-2 runs for peers over 1 s. "
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, load average {os.getloadavg()[0]:.1f} at the end "
        f"(the machine is shared: medians are inflated by other processes).",
        "",
        "| stage | peer | peer s | ours s (median) | ours s (min) | peer/ours | target s | agreement |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for stage, peer, tp, to, tmin, tgt, agree in rows:
        tgt_s = "" if np.isnan(tgt) else f"{tgt:g}"
        lines.append(f"| {stage} | {peer} | {tp:.3f} | {to:.4f} | {tmin:.4f} | {tp / to:.1f} | "
                     f"{tgt_s} | {agree} |")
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
