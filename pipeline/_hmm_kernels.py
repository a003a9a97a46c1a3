"""Numba kernels of :mod:`pipeline.hmm` (private: call them through its public functions).

Every kernel is ``@njit(cache=True, nogil=True)`` (``parallel=True`` where it spreads work with ``prange``)
and trusts its inputs: the public functions of :mod:`pipeline.hmm` validate them and pass
contiguous arrays of the right dtype. Matrices are ``[n_states, n_frames]``, as in the paper;
the band arrays are those of a :class:`~pipeline.hmm.GaussianBand` (``weight``, ``log_weight``
and ``src`` ``[width, n_states]`` by band slot and target state, ``ext_src`` the extended source
buffer, ``tiles`` rows ``(r0, r1, offset, flags)``). Each has a slow NumPy twin the tests hold it
to (``tests/unit/reference.py``, ``transition_dense``).

Kernels
-------
Evidence (validated by :func:`~pipeline.hmm.evidence_inverse`,
:func:`~pipeline.hmm.log_evidence_inverse`, :func:`~pipeline.hmm.evidence_exponential`,
:func:`~pipeline.hmm.log_evidence_exponential` and :meth:`~pipeline.hmm.OnlineTracker.update`)

- :func:`_evidence_kernel` : column-normalised evidence of ``D`` (kind 0: ``1 / max(D, eps)``,
  paper eq. 11; kind 1: ``exp(-(D - colmin) / tau)``) or its log, ``_BLOCK`` columns per
  parallel chunk, float64 column sums in row order.

Band product (the band is built by :func:`~pipeline.hmm.transition_gaussian` and checked by each
caller)

- :func:`_band_matvec` : ``(1 - floor) * B @ p``, the band part of ``T @ p`` (the caller adds
  ``floor / n_states``): gathers ``p`` through ``ext_src``, then one tile at a time
  (:func:`_matvec_tile`, or :func:`_matvec_parallel` over threads).

Forward filter (validated by :func:`~pipeline.hmm.forward_filter` and, one frame at a time,
:class:`~pipeline.hmm.OnlineTracker`)

- :func:`_ff_finish` : one filtered column ``normalise((pred + floor/n) * e)``, restarting from the
  evidence (or uniform) when that is all zero; returns argmax (lowest on ties), max and the
  confidence ``1 / max(var, VAR_FLOOR)`` (paper eqs. 13-16).
- :func:`_ff_run` : the filter over every frame: :func:`_band_matvec` then :func:`_ff_finish`,
  the evidence read ``_BLOCK`` frames at a time through :func:`_load_block`; path, max
  probability, confidence and (``keep``) the posterior.

Viterbi (validated by :func:`~pipeline.hmm.viterbi`)

- :func:`_maxplus_uniform`, :func:`_maxplus_rows` : max-plus over a tile's band slots with one
  weight per slot or per row; the first slot reaching the maximum wins.
- :func:`_vit_tile_fast` (tiles whose sources rise with the slot), :func:`_vit_tile_general`
  (wrapping tiles, explicit lowest-source tie-break), :func:`_vit_tile` (either, then the floor
  candidate) and :func:`_vit_parallel` (tiles over threads).
- :func:`_viterbi_step` : one max-plus step, in-band sources plus the floor candidate
  ``max(delta) + log(floor / n)`` shared by every target; backpointer = band slot, or -1 for a
  floor jump from the returned source.
- :func:`_viterbi_run` : the recursion over every frame and the backtrace; returns the final
  log probability.

Layout constants (written by :func:`~pipeline.hmm.transition_gaussian`, read here)
-------------------------------------------------------------------------------------
:data:`_UNIFORM` (tile flag: every row has the same weights), :data:`_MONOTONE` (tile flag:
sources rise with the slot, no wrap), :data:`_NO_SOURCE` (``src`` of an empty slot),
:data:`_BLOCK` (frames transposed at a time from ``[N, T]`` inputs) and :data:`VAR_FLOOR`
(public as :data:`pipeline.hmm.VAR_FLOOR`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from pipeline.threads import serial_twin

#: Floor on the state-index variance (states^2) in the confidence ``1 / var``:
#: a delta distribution gets confidence ``1 / VAR_FLOOR = 1e6``.
VAR_FLOOR = 1e-6
_UNIFORM = 1
_MONOTONE = 2
_NO_SOURCE = np.iinfo(np.int32).max
_BLOCK = 64  # exercise frames transposed at a time from [N, T] inputs


# --------------------------------------------------------------------------- evidence


@njit(cache=True, nogil=True, parallel=True)
def _evidence_kernel(D, kind, eps, tau, log, out):
    """Column-normalised evidence of D [N, T] into out [N, T].

    kind 0: 1 / max(D, eps); kind 1: exp(-(D - colmin) / tau). Column sums are
    float64 accumulated in row order, the same for any number of columns.
    """
    n, m = D.shape
    n_blocks = (m + _BLOCK - 1) // _BLOCK
    for b in prange(n_blocks):
        t0 = b * _BLOCK
        t1 = min(m, t0 + _BLOCK)
        w = t1 - t0
        cmin = np.zeros(w)
        if kind == 1:
            for t in range(w):
                cmin[t] = np.inf
            for r in range(n):
                for t in range(w):
                    v = np.float64(D[r, t0 + t])
                    if v < cmin[t]:
                        cmin[t] = v
        s = np.zeros(w)
        for r in range(n):
            for t in range(w):
                v = np.float64(D[r, t0 + t])
                if kind == 0:
                    s[t] += 1.0 / max(v, eps)
                else:
                    s[t] += np.exp(-(v - cmin[t]) / tau)
        for t in range(w):
            s[t] = np.log(s[t]) if log else 1.0 / s[t]
        for r in range(n):
            for t in range(w):
                v = np.float64(D[r, t0 + t])
                if kind == 0:
                    if log:
                        out[r, t0 + t] = -np.log(max(v, eps)) - s[t]
                    else:
                        out[r, t0 + t] = (1.0 / max(v, eps)) * s[t]
                else:
                    x = -(v - cmin[t]) / tau
                    if log:
                        out[r, t0 + t] = x - s[t]
                    else:
                        out[r, t0 + t] = np.exp(x) * s[t]


# --------------------------------------------------------------------------- band product and forward filter


@njit(cache=True, nogil=True)
def _load_block(X, t0, buf):
    """buf[tt, r] = X[r, t0 + tt] for tt < buf.shape[0] (within X), as float64."""
    n = X.shape[0]
    nb = min(buf.shape[0], X.shape[1] - t0)
    for r in range(n):
        for tt in range(nb):
            buf[tt, r] = X[r, t0 + tt]


@njit(cache=True, nogil=True)
def _matvec_tile(weight, tiles, ext, out, ti):
    r0 = tiles[ti, 0]
    r1 = tiles[ti, 1]
    base = tiles[ti, 2] + r0
    nt = r1 - r0
    uniform = (tiles[ti, 3] & _UNIFORM) != 0
    acc = out[r0:r1]
    acc[:] = 0.0
    for j in range(weight.shape[0]):
        e = ext[base + j: base + j + nt]
        if uniform:
            w = weight[j, r0]
            if w != 0.0:
                for i in range(nt):
                    acc[i] += e[i] * w
        else:
            wj = weight[j, r0:r1]
            for i in range(nt):
                acc[i] += e[i] * wj[i]


serial_twin(_evidence_kernel)  # what threaded() calls on one thread


@njit(cache=True, nogil=True, parallel=True)
def _matvec_parallel(weight, tiles, ext, out):
    for ti in prange(tiles.shape[0]):
        _matvec_tile(weight, tiles, ext, out, np.int64(ti))  # one specialisation: prange counts unsigned


@njit(cache=True, nogil=True)
def _band_matvec(weight, ext_src, tiles, p, ext, out, parallel):
    """out = (1 - floor) * B @ p, the band part of T @ p (floor added by the caller).

    Tiles are independent; ``parallel`` spreads them over threads (worth it only
    for large bands: every step is one fork/join).
    """
    for i in range(ext_src.shape[0]):
        s = ext_src[i]
        ext[i] = p[s] if s >= 0 else 0.0
    if parallel:
        _matvec_parallel(weight, tiles, ext, out)
    else:
        for ti in range(tiles.shape[0]):
            _matvec_tile(weight, tiles, ext, out, ti)


@njit(cache=True, nogil=True)
def _ff_finish(pred, floor_n, e_col, p_out):
    """p_out = normalise((pred + floor/n) * e); returns (argmax, max, confidence).

    Frame 0 passes pred = ones and floor 0, so p_out = normalise(e).

    A zero total (all evidence zero where the prediction lives) restarts from the
    normalised evidence, or uniform if the evidence column is all zero.
    """
    n = pred.shape[0]
    total = 0.0
    for r in range(n):
        v = (pred[r] + floor_n) * np.float64(e_col[r])
        p_out[r] = v
        total += v
    if not (total > 0.0) or not np.isfinite(total):
        total = 0.0
        for r in range(n):
            v = np.float64(e_col[r])
            p_out[r] = v
            total += v
        if not (total > 0.0) or not np.isfinite(total):
            for r in range(n):
                p_out[r] = 1.0
            total = float(n)
    inv = 1.0 / total
    best = -1.0
    arg = 0
    mean = 0.0
    for r in range(n):
        v = p_out[r] * inv
        p_out[r] = v
        mean += v * r
        if v > best:
            best = v
            arg = r
    var = 0.0
    for r in range(n):
        d = r - mean
        var += p_out[r] * d * d
    return arg, best, 1.0 / max(var, VAR_FLOOR)


@njit(cache=True, nogil=True)
def _ff_block(evidence, first, prior, use_prior, weight, ext_src, tiles, floor_n, keep,
              path, pmax, conf, post, parallel, p, pred, ext, buf):
    """The filter over one block of frames ``evidence [N, b]``; ``p`` carries the filtered
    column from the previous block (``first``: the block starts at frame 0). ``path``, ``pmax``,
    ``conf`` (and ``post [b, N]`` with ``keep``) are the block's slices."""
    n, m = evidence.shape
    one = np.ones(n)
    for t in range(m):
        tt = t % _BLOCK
        if tt == 0:
            _load_block(evidence, t, buf)
        if t == 0 and first:
            if use_prior:
                a, b, c = _ff_finish(one, 0.0, prior, p)
            else:
                a, b, c = _ff_finish(one, 0.0, buf[0], p)
        else:
            _band_matvec(weight, ext_src, tiles, p, ext, pred, parallel)
            a, b, c = _ff_finish(pred, floor_n, buf[tt], p)
        path[t] = a
        pmax[t] = b
        conf[t] = c
        if keep:
            for r in range(n):
                post[t, r] = p[r]


@njit(cache=True, nogil=True)
def _ff_run(evidence, prior, use_prior, weight, ext_src, tiles, floor_n, keep,
            path, pmax, conf, post, parallel):
    n = evidence.shape[0]
    p = np.empty(n)
    pred = np.zeros(n)
    ext = np.empty(ext_src.shape[0])
    buf = np.empty((_BLOCK, n))
    _ff_block(evidence, True, prior, use_prior, weight, ext_src, tiles, floor_n, keep,
              path, pmax, conf, post, parallel, p, pred, ext, buf)


# --------------------------------------------------------------------------- viterbi

# The kernels below slice views so that inner loops run from 0 over a known
# length: LLVM then vectorises them (indexing ext[o + i] directly does not).


@njit(cache=True, nogil=True)
def _maxplus_uniform(ext, base, w, nt, best, bj):
    """best[i] = max_j ext[base + i + j] + w[j]; bj[i] = first j reaching it (strict >)."""
    b = best[:nt]
    k = bj[:nt]
    e = ext[base: base + nt]
    w0 = w[0]
    for i in range(nt):
        b[i] = e[i] + w0
        k[i] = 0
    for j in range(1, w.shape[0]):
        wj = w[j]
        e = ext[base + j: base + j + nt]
        for i in range(nt):
            c = e[i] + wj
            take = c > b[i]
            b[i] = c if take else b[i]
            k[i] = j if take else k[i]


@njit(cache=True, nogil=True)
def _maxplus_rows(ext, base, log_weight, r0, nt, best, bj):
    """As _maxplus_uniform with per-row weights log_weight[j, r0 + i]."""
    b = best[:nt]
    k = bj[:nt]
    e = ext[base: base + nt]
    lw = log_weight[0, r0: r0 + nt]
    for i in range(nt):
        b[i] = e[i] + lw[i]
        k[i] = 0
    for j in range(1, log_weight.shape[0]):
        e = ext[base + j: base + j + nt]
        lw = log_weight[j, r0: r0 + nt]
        for i in range(nt):
            c = e[i] + lw[i]
            take = c > b[i]
            b[i] = c if take else b[i]
            k[i] = j if take else k[i]


@njit(cache=True, nogil=True)
def _vit_tile_fast(log_weight, ext, r0, r1, off, uniform, best, bj):
    """Max-plus over slots for a tile whose sources rise with the slot.

    Slots run in ascending source order and only a strictly better candidate
    replaces the incumbent, so ties keep the lowest source.
    """
    nt = r1 - r0
    if uniform:
        w = np.ascontiguousarray(log_weight[:, r0])
        _maxplus_uniform(ext, off + r0, w, nt, best, bj)
    else:
        _maxplus_rows(ext, off + r0, log_weight, r0, nt, best, bj)
    for i in range(nt):
        if best[i] == -np.inf:  # every candidate was -inf: keep the first real slot
            bj[i] = 0
            for j in range(log_weight.shape[0]):
                if log_weight[j, r0 + i] > -np.inf:
                    bj[i] = j
                    break


@njit(cache=True, nogil=True)
def _vit_tile_general(log_weight, src, ext, r0, r1, off, best, bj):
    """Max-plus over slots with an explicit lowest-source tie-break (wrapping tiles)."""
    width = log_weight.shape[0]
    nt = r1 - r0
    bsrc = np.full(nt, _NO_SOURCE, dtype=np.int32)
    for i in range(nt):
        best[i] = -np.inf
        bj[i] = 0
    for j in range(width):
        lw = log_weight[j]
        sj = src[j]
        o = off + j
        for i in range(nt):
            r = r0 + i
            c = ext[o + r] + lw[r]
            s = sj[r]
            if (c > best[i]) or (c == best[i] and s < bsrc[i]):
                best[i] = c
                bsrc[i] = s
                bj[i] = j


@njit(cache=True, nogil=True)
def _vit_tile(log_weight, src, tiles, ext, fv, garg, le_col, out, bp_row, ti):
    r0 = tiles[ti, 0]
    r1 = tiles[ti, 1]
    off = tiles[ti, 2]
    flags = tiles[ti, 3]
    nt = r1 - r0
    best = np.empty(nt)
    bj = np.empty(nt, dtype=np.int32)
    if (flags & _MONOTONE) != 0:
        _vit_tile_fast(log_weight, ext, r0, r1, off, (flags & _UNIFORM) != 0, best, bj)
    else:
        _vit_tile_general(log_weight, src, ext, r0, r1, off, best, bj)
    ob = out[r0:r1]
    lc = le_col[r0:r1]
    bpr = bp_row[r0:r1]
    for i in range(nt):  # the floor candidate, shared by every target
        b = best[i]
        take = fv > b
        ob[i] = (fv if take else b) + np.float64(lc[i])
        bpr[i] = -1 if take else bj[i]
    if fv > -np.inf:  # exact ties with it: lowest source wins
        for i in range(nt):
            if best[i] == fv and garg < src[bj[i], r0 + i]:
                bpr[i] = -1


@njit(cache=True, nogil=True, parallel=True)
def _vit_parallel(log_weight, src, tiles, ext, fv, garg, le_col, out, bp_row):
    for ti in prange(tiles.shape[0]):
        _vit_tile(log_weight, src, tiles, ext, fv, garg, le_col, out, bp_row, np.int64(ti))  # as above


@njit(cache=True, nogil=True)
def _viterbi_step(log_weight, src, ext_src, tiles, delta, ext, log_floor, le_col,
                  out, bp_row, parallel):
    """One max-plus step into out and bp_row. Returns the floor-jump source.

    The jump source is the lowest argmax of delta; bp_row holds the winning
    slot, or -1 where the floor candidate wins (ties: lowest source).
    """
    n = delta.shape[0]
    gmax = -np.inf
    garg = np.int64(0)  # not a literal: one specialisation of the callees
    for s in range(n):
        if delta[s] > gmax:
            gmax = delta[s]
            garg = s
    for i in range(ext_src.shape[0]):
        s = ext_src[i]
        ext[i] = delta[s] if s >= 0 else 0.0
    fv = gmax + log_floor
    if parallel:
        _vit_parallel(log_weight, src, tiles, ext, fv, garg, le_col, out, bp_row)
    else:
        for ti in range(tiles.shape[0]):
            _vit_tile(log_weight, src, tiles, ext, fv, garg, le_col, out, bp_row, ti)
    return garg


@njit(cache=True, nogil=True)
def _vit_block(log_evidence, first, log_prior, use_prior, log_weight, src, ext_src, tiles,
               log_floor, bp, jump, parallel, dbuf, cur, ext, buf):
    """The Viterbi recursion over one block of frames ``log_evidence [N, b]``.

    ``dbuf [2, N]`` holds delta in row ``cur`` on entry (ignored when ``first``: the block
    starts at frame 0); returns the row holding it after the block's last frame. ``bp [b, N]``
    and ``jump [b]`` get the block's backpointers (row 0 of a first block is not written).
    """
    n, m = log_evidence.shape
    for t in range(m):
        tt = t % _BLOCK
        if tt == 0:
            _load_block(log_evidence, t, buf)
        if t == 0 and first:
            d = dbuf[cur]
            for r in range(n):
                d[r] = log_prior[r] if use_prior else buf[0, r]
        else:
            jump[t] = _viterbi_step(log_weight, src, ext_src, tiles, dbuf[cur], ext, log_floor,
                                    buf[tt], dbuf[1 - cur], bp[t], parallel)
            cur = 1 - cur
    return cur


@njit(cache=True, nogil=True)
def _argmax_first(x):
    """(lowest index of the maximum, the maximum) of x."""
    best = -np.inf
    arg = 0
    for r in range(x.shape[0]):
        if x[r] > best:
            best = x[r]
            arg = r
    return arg, best


@njit(cache=True, nogil=True)
def _backtrace(bp, jump, src, t0, path):
    """path[t - 1] from path[t] for t = t0 + bp.shape[0] - 1 down to max(t0, 1); bp and jump
    hold frames t0 .. t0 + bp.shape[0] - 1 (global frame numbers in path)."""
    for tt in range(bp.shape[0] - 1, -1, -1):
        t = t0 + tt
        if t == 0:
            break
        j = bp[tt, path[t]]
        path[t - 1] = jump[tt] if j < 0 else src[j, path[t]]


@njit(cache=True, nogil=True)
def _viterbi_run(log_evidence, log_prior, use_prior, log_weight, src, ext_src, tiles,
                 log_floor, bp, jump, path, parallel):
    n, m = log_evidence.shape
    dbuf = np.empty((2, n))
    ext = np.empty(ext_src.shape[0])
    buf = np.empty((_BLOCK, n))
    cur = _vit_block(log_evidence, True, log_prior, use_prior, log_weight, src, ext_src, tiles,
                     log_floor, bp, jump, parallel, dbuf, 0, ext, buf)
    arg, best = _argmax_first(dbuf[cur])
    path[m - 1] = arg
    _backtrace(bp, jump, src, 0, path)
    return best


# --------------------------------------------------------------------------- windowed viterbi


@njit(cache=True, nogil=True)
def _viterbi_window_run(log_evidence, lo, log_weight, src, log_floor, bp, jump, path):
    """Viterbi restricted to states lo[t] .. lo[t] + W - 1 at each frame t.

    log_evidence [T, W] (window cell k of frame t is state lo[t] + k), bp [T, W] int32 (window
    cell of the previous frame, -1 for a floor jump from jump[t], a global state). Ties: lowest
    source state, as :func:`_viterbi_step`. Returns the final log probability.
    """
    m, w = log_evidence.shape
    width = log_weight.shape[0]
    delta = np.empty(w)
    new = np.empty(w)
    for k in range(w):
        delta[k] = log_evidence[0, k]
    for t in range(1, m):
        p0 = lo[t - 1]
        gmax = -np.inf
        garg = 0
        for k in range(w):
            if delta[k] > gmax:
                gmax = delta[k]
                garg = k
        garg_state = p0 + garg
        fv = gmax + log_floor
        jump[t] = garg_state
        r0 = lo[t]
        for i in range(w):
            r = r0 + i
            best = -np.inf
            bsrc = _NO_SOURCE
            bk = -1
            for j in range(width):
                s = src[j, r]
                if s == _NO_SOURCE:
                    continue
                k = s - p0
                if k < 0 or k >= w:
                    continue
                c = delta[k] + log_weight[j, r]
                if c > best or (c == best and s < bsrc):
                    best = c
                    bsrc = s
                    bk = k
            if fv > best or (fv == best and fv > -np.inf and garg_state < bsrc):
                new[i] = fv + log_evidence[t, i]
                bp[t, i] = -1
            else:
                new[i] = best + log_evidence[t, i]
                bp[t, i] = bk if bk >= 0 else 0
        delta, new = new, delta
    best = -np.inf
    arg = 0
    for k in range(w):
        if delta[k] > best:
            best = delta[k]
            arg = k
    path[m - 1] = lo[m - 1] + arg
    for t in range(m - 1, 0, -1):
        k = bp[t, path[t] - lo[t]]
        path[t - 1] = jump[t] if k < 0 else lo[t - 1] + k
    return best


# --------------------------------------------------------------------------- serial twins

# The per-step kernels below with every call to a parallel=True kernel replaced by its serial
# twin (see pipeline.threads.serial_twin): what a caller uses when it does not thread the steps
# (``parallel`` false), so that a night's worker compiles no parfor it never runs. The same
# arithmetic in the same order (tests/unit/test_threads.py).
_matvec_parallel_serial = serial_twin(_matvec_parallel)
_band_matvec_serial = serial_twin(_band_matvec, {"_matvec_parallel": _matvec_parallel_serial})
_ff_block_serial = serial_twin(_ff_block, {"_band_matvec": _band_matvec_serial})
serial_twin(_ff_run, {"_ff_block": _ff_block_serial})
_vit_parallel_serial = serial_twin(_vit_parallel)
_viterbi_step_serial = serial_twin(_viterbi_step, {"_vit_parallel": _vit_parallel_serial})
_vit_block_serial = serial_twin(_vit_block, {"_viterbi_step": _viterbi_step_serial})
serial_twin(_viterbi_run, {"_vit_block": _vit_block_serial})
