"""Dynamic time warping baseline (paper section 6.1).

Public API
----------
dtw
    One template frame per exercise frame along the cheapest warping path.
dtw_cost
    The cost of that path.
dtw_streamed
    :func:`dtw` of a matrix given a block of exercise frames at a time (the whole matrix is never
    held: two bits a cell of moves, one block of ``D``).

The difference matrix is ``D[n_states, n_frames]`` (template frames as rows,
exercise frames as columns). Steps, in (state, frame) terms: ``(1, 1)``
diagonal, ``(0, 1)`` next exercise frame on the same template frame, and
``(1, 0)`` next template frame on the same exercise frame. The path covers
every exercise frame. With ``open_begin`` / ``open_end`` it may start / end at
any template frame (subsequence DTW); otherwise it starts at ``(0, 0)`` and
ends at ``(n_states - 1, n_frames - 1)``.

Ties between predecessors break to the diagonal, then the frame step
``(0, 1)``, then the state step ``(1, 0)``; an open end picks the lowest
template frame among equal costs. ``path[t]`` is the last (highest) template
frame the path visits in exercise frame ``t``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pipeline.errors import ParameterError

__all__ = ["dtw", "dtw_cost", "dtw_streamed"]

_DIAG = 0
_FRAME = 1
_STATE = 2
_START = 3


@njit(cache=True, nogil=True)
def _dtw_kernel(D, open_begin, open_end, path):
    """Row-wise accumulated cost with int8 moves; fills path, returns the cost."""
    n, m = D.shape
    move = np.empty((n, m), dtype=np.int8)
    prev = np.empty(m)
    cur = np.empty(m)
    m2 = np.empty(m)
    code2 = np.empty(m, dtype=np.int8)
    last = np.empty(n)
    inf = np.inf
    for r in range(n):
        row = D[r]
        mv = move[r]
        if r == 0:
            for t in range(m):
                m2[t] = inf
                code2[t] = _STATE
        else:
            # Vectorisable part: the better of diagonal (prev[t-1]) and state step (prev[t]).
            m2[0] = prev[0]
            code2[0] = _STATE
            pd = prev[: m - 1]
            ps = prev[1:]
            mm = m2[1:]
            cc = code2[1:]
            for t in range(m - 1):
                d = pd[t]
                s = ps[t]
                take_d = d <= s
                mm[t] = d if take_d else s
                cc[t] = _DIAG if take_d else _STATE
        # t = 0: start cell or a state step.
        if r == 0 or open_begin:
            cur[0] = np.float64(row[0])
            mv[0] = _START
        else:
            cur[0] = np.float64(row[0]) + m2[0]
            mv[0] = _STATE
        f = cur[0]
        for t in range(1, m):
            a = m2[t]
            c = code2[t]
            if a < f or (a == f and c == _DIAG):
                f = np.float64(row[t]) + a
                mv[t] = c
            else:
                f = np.float64(row[t]) + f
                mv[t] = _FRAME
            cur[t] = f
        last[r] = cur[m - 1]
        prev, cur = cur, prev
    if open_end:
        r = 0
        best = last[0]
        for i in range(1, n):
            if last[i] < best:
                best = last[i]
                r = i
    else:
        r = n - 1
        best = last[n - 1]
    t = m - 1
    path[t] = r
    while True:
        k = move[r, t]
        if k == _START:
            break
        if k == _DIAG:
            r -= 1
            t -= 1
            path[t] = r
        elif k == _FRAME:
            t -= 1
            path[t] = r
        else:
            r -= 1
    return best


def _check_D(D):
    arr = np.asarray(D)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ParameterError(f"D shape={arr.shape!r}, must be non-empty (n_states, n_frames)")
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ParameterError("D contains NaN or inf, must be finite")
    if arr.min() < 0:
        raise ParameterError(f"D min={float(arr.min())!r}, must be >= 0")
    return np.ascontiguousarray(arr)


def _run(D, open_begin, open_end):
    arr = _check_D(D)
    path = np.empty(arr.shape[1], dtype=np.int64)
    cost = _dtw_kernel(arr, bool(open_begin), bool(open_end), path)
    return path, float(cost)


def dtw(D, *, open_begin=True, open_end=True):
    """Template frame matched to each exercise frame by DTW.

    Parameters
    ----------
    D : ndarray [shape=(n_states, n_frames)], finite, >= 0
        Difference matrix (template frames x exercise frames).
    open_begin, open_end : bool
        Let the path start / end at any template frame (subsequence DTW).

    Returns
    -------
    path : ndarray [shape=(n_frames,)], int64
        ``path[t]``: the last template frame visited in exercise frame t;
        non-decreasing.
    """
    return _run(D, open_begin, open_end)[0]


def dtw_cost(D, *, open_begin=True, open_end=True):
    """Sum of ``D`` along the path :func:`dtw` returns (every cell it visits), float."""
    return _run(D, open_begin, open_end)[1]


@njit(cache=True, nogil=True, inline="always")
def _put(move, r, t, code):
    move[r, t >> 2] |= np.uint8(code << ((t & 3) * 2))


@njit(cache=True, nogil=True)
def _dtw_columns(D, t0, open_begin, prev, cur, move):
    """Columns ``t0 ...`` of the accumulated cost, a block ``D [n, k]`` at a time, column by
    column: the same cells, sums and tie order as :func:`_dtw_kernel` (diagonal, then the frame
    step, then the state step). ``prev`` holds the previous column's cost and ends holding this
    block's last; ``move [n, ceil(n_frames / 4)]`` uint8, zeroed, gets the block's moves at two
    bits a cell."""
    n, k = D.shape
    for j in range(k):
        t = t0 + j
        for r in range(n):
            d = np.float64(D[r, j])
            if t == 0:
                if r == 0 or open_begin:
                    cur[r] = d
                    _put(move, r, t, _START)
                else:
                    cur[r] = d + cur[r - 1]
                    _put(move, r, t, _STATE)
                continue
            f = prev[r]  # frame step: same template frame, previous exercise frame
            if r == 0:
                cur[r] = d + f
                _put(move, r, t, _FRAME)
                continue
            dg = prev[r - 1]
            st = cur[r - 1]
            # the row-wise kernel: a = better of diagonal and state step (diagonal on ties), then
            # a against the frame step (a on "<", or on "==" when a is the diagonal)
            if dg <= st:
                a, c = dg, _DIAG
            else:
                a, c = st, _STATE
            if a < f or (a == f and c == _DIAG):
                cur[r] = d + a
                _put(move, r, t, c)
            else:
                cur[r] = d + f
                _put(move, r, t, _FRAME)
        for r in range(n):
            prev[r] = cur[r]


@njit(cache=True, nogil=True)
def _dtw_back(move, m, last, open_end, path):
    n = move.shape[0]
    if open_end:
        r = 0
        best = last[0]
        for i in range(1, n):
            if last[i] < best:
                best = last[i]
                r = i
    else:
        r = n - 1
        best = last[n - 1]
    t = m - 1
    path[t] = r
    while True:
        k = (move[r, t >> 2] >> ((t & 3) * 2)) & 3
        if k == _START:
            break
        if k == _DIAG:
            r -= 1
            t -= 1
            path[t] = r
        elif k == _FRAME:
            t -= 1
            path[t] = r
        else:
            r -= 1
    return best


def dtw_streamed(source, n_states: int, n_frames: int, *, block_frames: int = 256, open_begin=True, open_end=True):
    """:func:`dtw` (and its cost) of the matrix ``source(t0, t1) -> D[:, t0:t1]``, asked for
    once, in increasing blocks of ``block_frames`` exercise frames: memory is two bits a cell
    (the moves) and one block, not the float matrix (50,000 x 10,000 frames: 125 MB). Equal to
    :func:`dtw` on the whole matrix (the same sums in the same order, the same ties).

    Returns
    -------
    path : ndarray [shape=(n_frames,)], int64
    cost : float
    """
    if n_states < 1 or n_frames < 1 or block_frames < 1:
        raise ParameterError(f"n_states={n_states}, n_frames={n_frames}, block_frames={block_frames}: each must be >= 1")
    move = np.zeros((n_states, (n_frames + 3) // 4), dtype=np.uint8)
    prev, cur = np.empty(n_states), np.empty(n_states)
    for t0 in range(0, n_frames, block_frames):
        t1 = min(n_frames, t0 + block_frames)
        block = _check_D(source(t0, t1))
        if block.shape != (n_states, t1 - t0):
            raise ParameterError(f"block at frame {t0} has shape {block.shape!r}, expected ({n_states}, {t1 - t0})")
        _dtw_columns(block, t0, bool(open_begin), prev, cur, move)
    path = np.empty(n_frames, dtype=np.int64)
    cost = _dtw_back(move, n_frames, prev, bool(open_end), path)
    return path, float(cost)
