"""Slow, obvious, dense NumPy references the fast kernels are held to.

Written from the paper's formulas independently of pipeline/, O(N^2) or
O(N * T * J) memory: small inputs only.
"""

from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------- distances


def difference_euler_ref(template, exercise, weights=None, wrap=False):
    """D[n, t] = sum_j w_j ||template[n, j] - exercise[t, j]||_2 (eq. 3, 7), float64."""
    a = np.asarray(template, dtype=np.float64)
    b = np.asarray(exercise, dtype=np.float64)
    w = np.ones(a.shape[1]) if weights is None else np.asarray(weights, dtype=np.float64)
    diff = a[:, None, :, :] - b[None, :, :, :]  # (N, T, J, 3)
    if wrap:
        diff = (diff + 180.0) % 360.0 - 180.0
    return (np.linalg.norm(diff, axis=-1) * w).sum(axis=-1)


def difference_quaternion_ref(template, exercise, weights=None):
    """D[n, t] = sum_j w_j 2 arccos(min(1, |q . q'|)) in degrees (eq. 6), float64."""
    a = np.asarray(template, dtype=np.float64)
    b = np.asarray(exercise, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    w = np.ones(a.shape[1]) if weights is None else np.asarray(weights, dtype=np.float64)
    dot = np.abs(np.einsum("njc,tjc->ntj", a, b))
    ang = np.degrees(2.0 * np.arccos(np.minimum(dot, 1.0)))
    return (ang * w).sum(axis=-1)


# ---------------------------------------------------------------- transition


def transition_ref(n_states, sigma2=5.0, alpha=1.0, floor=0.0, cyclic=False,
                   edge="renormalize", segments=None):
    """Dense T[r, c] = P(next r | current c) from eq. 10, built cell by cell.

    Within c's segment, B[r, c] ~ exp(-(r - c - alpha)^2 / (2 sigma2)); a cyclic
    segment sums the Gaussian over all wrapped images r - c + m L. Columns are
    divided by their in-segment sum (renormalize) or by the full discrete
    Gaussian sum_k exp(-(k - alpha)^2 / (2 sigma2)) (leak). Then
    T = (1 - floor) B + floor / n_states.
    """
    starts = [0] if segments is None else [int(s) for s in segments]
    ends = starts[1:] + [n_states]
    cyc = [bool(cyclic)] * len(starts) if np.ndim(cyclic) == 0 else [bool(c) for c in cyclic]
    ks = np.arange(-2000, 2001)
    z_full = np.exp(-((ks - alpha) ** 2) / (2 * sigma2)).sum()
    B = np.zeros((n_states, n_states))
    for a, b, cy in zip(starts, ends, cyc, strict=True):
        length = b - a
        for c in range(a, b):
            for r in range(a, b):
                if cy:
                    m = np.arange(-60, 61)
                    k = (r - c) + m * length
                    B[r, c] = np.exp(-((k - alpha) ** 2) / (2 * sigma2)).sum()
                else:
                    B[r, c] = np.exp(-((r - c - alpha) ** 2) / (2 * sigma2))
            if edge == "renormalize":
                B[a:b, c] /= B[a:b, c].sum()
            else:
                B[a:b, c] /= z_full
    return (1.0 - floor) * B + floor / n_states


# ---------------------------------------------------------------- decoders


def forward_filter_ref(evidence, T, prior=None):
    """Appendix B: P[:, 0] = prior (default E[:, 0]); P[:, t] = normalise((T P[:, t-1]) E[:, t])."""
    E = np.asarray(evidence, dtype=np.float64)
    n, m = E.shape
    P = np.zeros((n, m))
    p0 = E[:, 0] if prior is None else np.asarray(prior, dtype=np.float64)
    P[:, 0] = p0 / p0.sum()
    for t in range(1, m):
        p = (T @ P[:, t - 1]) * E[:, t]
        P[:, t] = p / p.sum()
    idx = np.arange(n)
    mean = (P * idx[:, None]).sum(axis=0)
    var = (P * (idx[:, None] - mean) ** 2).sum(axis=0)
    return P, np.argmax(P, axis=0), P.max(axis=0), 1.0 / np.maximum(var, 1e-6)


def viterbi_ref(log_evidence, T, log_prior=None):
    """Dense log-space Viterbi. Ties: lowest previous state, lowest final state (np.argmax)."""
    le = np.asarray(log_evidence, dtype=np.float64)
    n, m = le.shape
    with np.errstate(divide="ignore"):
        log_T = np.log(T)
    delta = le[:, 0].copy() if log_prior is None else np.asarray(log_prior, dtype=np.float64)
    back = np.zeros((m, n), dtype=np.int64)
    for t in range(1, m):
        cand = delta[None, :] + log_T  # [target r, source s]
        back[t] = np.argmax(cand, axis=1)
        delta = cand[np.arange(n), back[t]] + le[:, t]
    path = np.zeros(m, dtype=np.int64)
    path[-1] = np.argmax(delta)
    for t in range(m - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, float(delta[path[-1]])


def dtw_ref(D, open_begin=True, open_end=True):
    """Plain DTW over D[n_states, n_frames]; steps (1,0), (0,1), (1,1) in (state, frame).

    Returns (path, cost) with path[t] the last state visited in frame t (the
    highest, as steps never go down). Ties: diagonal, then frame step
    (0,1), then state step (1,0).
    """
    D = np.asarray(D, dtype=np.float64)
    n, m = D.shape
    C = np.full((n, m), np.inf)
    move = np.full((n, m), -1)
    for t in range(m):
        for r in range(n):
            if t == 0 and (r == 0 or open_begin):
                C[r, t] = D[r, t]
                continue
            options = [
                C[r - 1, t - 1] if r > 0 and t > 0 else np.inf,  # diagonal
                C[r, t - 1] if t > 0 else np.inf,  # frame step
                C[r - 1, t] if r > 0 else np.inf,  # state step
            ]
            k = int(np.argmin(options))
            C[r, t] = D[r, t] + options[k]
            move[r, t] = k
    r = int(np.argmin(C[:, -1])) if open_end else n - 1
    cost = float(C[r, -1])
    path = np.zeros(m, dtype=np.int64)
    t = m - 1
    path[t] = r
    while True:
        k = move[r, t]
        if k < 0:
            break
        if k == 0:
            r, t = r - 1, t - 1
            path[t] = r
        elif k == 1:
            t = t - 1
            path[t] = r
        else:
            r = r - 1
    return path, cost


# ---------------------------------------------------------------- summaries


def deviation_summary_ref(dev):
    """Per (session, version, segment, joint) of joint_deviations rows, by a loop over the groups: rows,
    sure rows, mean and max angle and mean flexion over the sure rows (NaN where none)."""
    import pandas as pd

    keys = [k for k in ("session_id", "analysis_version", "segment") if k in dev.columns] + ["joint"]
    rows = []
    for key, g in dev.groupby(keys, sort=False):
        sure = g[~g.unsure.astype(bool)]
        rows.append({
            **dict(zip(keys, key, strict=True)),
            "anatomical": g.anatomical.iloc[0], "n_frames": len(g), "n_sure": len(sure),
            "mean_angle_deg": sure.angle_deg.astype(float).mean(),  # NaN: no sure frame
            "max_angle_deg": sure.angle_deg.astype(float).max(),
            "mean_flexion_deg": sure.flexion_deg.astype(float).mean(),  # NaN: not a hinge
        })  # fmt: skip
    return pd.DataFrame(rows)
