"""Exact one-pass parser for the MOTION block of a BVH file (private to :mod:`pipeline.bvh`).

:func:`_parse_block` reads whitespace-separated decimal numbers (spaces/tabs between values,
one row per line, blank lines skipped; LF, CRLF and lone CR all end a line, as after the
reader's normalisation) into a ``float64[n_rows, n_cols]`` array.
Every value it writes is bit-identical to Python's ``float()`` (and so to ``np.loadtxt``): a
number is converted on Clinger's fast path, ``mantissa / 10**k`` or ``mantissa * 10**k`` with an
integer ``mantissa < 2**53`` and ``0 <= k <= 22``; both operands are exact, so the one IEEE
operation is correctly rounded.

A well-formed decimal outside that range (more than 18 digits, or a decimal exponent beyond
+-22) is not guessed at: the kernel leaves NaN in its slot and :func:`parse_rows` converts that
token with ``float()``. Any other token (``nan``, ``inf``, ``1,5``, ``abc``, a byte other
than space, tab, CR or LF between values) gives :data:`FALLBACK`, and the caller takes its slow exact
path.

Status codes
------------
- :data:`OK` : ``values`` holds every row.
- :data:`FALLBACK` : a token the fast path does not handle, at line ``bad_line`` (0-based).
- :data:`BAD_ROW` : line ``bad_line`` (0-based) has a number of values other than ``n_cols``.
"""

from __future__ import annotations

import hashlib
import math
import threading

import numpy as np
from numba import njit

OK = 0
FALLBACK = 1
BAD_ROW = 2

# 10**k for k = 0..22, all exactly representable in float64 (5**22 < 2**53).
_POW10 = np.array([float(10**k) for k in range(23)], dtype=np.float64)
_TWO53 = 1 << 53
_MAX_DIGITS = 18  # digits accumulated in the int64 mantissa (10**18 < 2**63)
_SPLIT_MIN = 1 << 20  # blocks from 1 MiB are parsed as two halves on two threads


@njit(cache=True, nogil=True, boundscheck=False)
def _parse_block(buf, n_cols):
    """Parse ``buf`` (uint8 bytes of the MOTION rows) into ``n_cols`` columns.

    ``buf`` must end with a space, tab, CR or LF (a sentinel: the number loops then need no
    bounds checks). Returns ``(values, status, bad_line, n_deferred)``: ``values`` is
    ``float64[n_rows, n_cols]`` (empty unless ``status == OK``), ``bad_line`` the 0-based line of
    the problem (-1 when OK), and ``n_deferred`` the count of well-formed numbers left for
    ``float()``; their slots in ``values`` hold NaN (the fast path never yields NaN), and
    :func:`_deferred_tokens` finds them.
    """
    n = buf.size
    if n == 0 or (buf[n - 1] != 10 and buf[n - 1] != 13 and buf[n - 1] != 32 and buf[n - 1] != 9):
        return np.empty((0, n_cols), dtype=np.float64), FALLBACK, 0, 0  # no sentinel
    n_nl = 0
    for i in range(n):
        n_nl += (buf[i] == 10) | (buf[i] == 13)
    # Rows are bounded by the lines and by the bytes: a full row needs >= 2 * n_cols bytes.
    max_rows = min(n_nl + 1, (n + 1) // (2 * n_cols) + 1)
    cap = max_rows * n_cols
    out = np.empty(cap, dtype=np.float64)
    n_def = 0
    pow10 = _POW10
    idx = 0
    col = 0
    line = 0
    i = 0
    while i < n:
        c = buf[i]
        if c == 32 or c == 9:
            i += 1
            continue
        if c == 10 or c == 13:
            if col != 0:
                if col != n_cols:
                    return out[:0].reshape(0, n_cols), BAD_ROW, line, 0
                col = 0
            line += 1
            i += 1
            if c == 13 and i < n and buf[i] == 10:  # CRLF is one line end
                i += 1
            continue
        if col >= n_cols:
            return out[:0].reshape(0, n_cols), BAD_ROW, line, 0
        if idx >= cap:
            return out[:0].reshape(0, n_cols), FALLBACK, line, 0
        neg = c == 45
        if neg or c == 43:
            i += 1
        mant = np.int64(0)
        s = i
        while True:  # stops at the trailing sentinel at the latest
            d = np.uint64(buf[i]) - np.uint64(48)
            if d > np.uint64(9):
                break
            mant = mant * 10 + np.int64(d)
            i += 1
        ndig = i - s
        nfrac = 0
        if buf[i] == 46:
            i += 1
            s = i
            while True:
                d = np.uint64(buf[i]) - np.uint64(48)
                if d > np.uint64(9):
                    break
                mant = mant * 10 + np.int64(d)
                i += 1
            nfrac = i - s
            ndig += nfrac
        if ndig == 0:
            return out[:0].reshape(0, n_cols), FALLBACK, line, 0
        exp10 = -nfrac
        if buf[i] == 101 or buf[i] == 69:
            i += 1
            eneg = False
            if buf[i] == 45:
                eneg = True
                i += 1
            elif buf[i] == 43:
                i += 1
            ev = 0
            s = i
            while True:
                d = np.uint64(buf[i]) - np.uint64(48)
                if d > np.uint64(9):
                    break
                if ev < 1000000:
                    ev = ev * 10 + np.int64(d)
                i += 1
            if i == s:
                return out[:0].reshape(0, n_cols), FALLBACK, line, 0
            exp10 += -ev if eneg else ev
        t = buf[i]
        if t != 32 and t != 9 and t != 10 and t != 13:
            return out[:0].reshape(0, n_cols), FALLBACK, line, 0
        if mant == 0 and ndig <= _MAX_DIGITS:
            out[idx] = -0.0 if neg else 0.0
        elif ndig <= _MAX_DIGITS and mant < _TWO53 and exp10 >= -22 and exp10 <= 22:
            if exp10 < 0:
                v = np.float64(mant) / pow10[-exp10]
            else:
                v = np.float64(mant) * pow10[exp10]
            out[idx] = -v if neg else v
        else:
            n_def += 1
            out[idx] = np.nan
        idx += 1
        col += 1
    if col != 0 and col != n_cols:
        return out[:0].reshape(0, n_cols), BAD_ROW, line, 0
    n_rows = idx // n_cols
    return out[: n_rows * n_cols].reshape(n_rows, n_cols), OK, -1, n_def


@njit(cache=True, nogil=True, boundscheck=False)
def _deferred_tokens(buf, flat, n_def):
    """``int64[n_def, 3]`` of ``(flat index, start, end)`` for the NaN slots of ``flat``.

    Only called after :func:`_parse_block` returned OK, so every token is a number."""
    res = np.empty((n_def, 3), dtype=np.int64)
    n = buf.size
    k = 0
    idx = 0
    i = 0
    while i < n and k < n_def:
        c = buf[i]
        if c == 32 or c == 9 or c == 10 or c == 13:
            i += 1
            continue
        s = i
        while i < n and buf[i] != 32 and buf[i] != 9 and buf[i] != 10 and buf[i] != 13:
            i += 1
        if np.isnan(flat[idx]):
            res[k, 0] = idx
            res[k, 1] = s
            res[k, 2] = i
            k += 1
        idx += 1
    return res[:k]


def parse_rows(block, n_cols: int):
    """Parse the MOTION rows in ``block`` (bytes-like) into ``float64[n, n_cols]``.

    ``block`` may keep CRLF or CR line ends. Returns ``(values, status, bad_line)``;
    ``values`` is ``None`` unless ``status == OK``, and
    then every value is finite and equal to ``float()`` of its token.
    The result may be a view into a slightly larger buffer (at most a row per blank line).
    """
    buf = np.frombuffer(block, dtype=np.uint8)
    if buf.size >= _SPLIT_MIN:
        # Two halves at a line end, the second on a helper thread (the kernel runs without the
        # GIL), so a large block takes two cores.
        mid = buf.size // 2
        ends = np.flatnonzero(buf[mid : mid + (1 << 16)] == 10)
        if ends.size:
            cut = mid + int(ends[0]) + 1
            second: list = [None]
            th = threading.Thread(target=lambda: second.__setitem__(0, _rows(buf[cut:], n_cols)), daemon=True)
            th.start()
            try:
                first = _rows(buf[:cut], n_cols)
            finally:
                th.join()
            if second[0] is None:  # the helper thread raised: do it all here instead
                return _rows(buf, n_cols)
            v1, s1, b1 = first
            v2, s2, b2 = second[0]
            if s1 != OK:
                return first
            if s2 != OK:
                return None, s2, _line_count(buf[:cut]) + b2
            return np.concatenate((v1, v2)), OK, -1
    return _rows(buf, n_cols)


def _line_count(buf) -> int:
    """Lines ended in ``buf`` as the kernel counts them (LF, CRLF and lone CR)."""
    lone_cr = np.count_nonzero((buf[:-1] == 13) & (buf[1:] != 10)) + int(buf.size > 0 and buf[-1] == 13)
    return int(np.count_nonzero(buf == 10)) + int(lone_cr)


def _rows(buf, n_cols: int):
    """:func:`parse_rows` on one uint8 array, in one kernel call."""
    if buf.size == 0 or buf[-1] not in (9, 10, 13, 32):
        buf = np.concatenate((buf, np.array([10], dtype=np.uint8)))  # the kernel's sentinel
    values, status, bad_line, n_def = _parse_block(buf, n_cols)
    if status != OK:
        return None, status, bad_line
    if n_def:
        flat = values.reshape(-1)
        mv = memoryview(buf)
        for k, start, end in _deferred_tokens(buf, flat, n_def).tolist():
            v = float(mv[start:end])
            if not math.isfinite(v):  # e.g. 1e400: the caller's general path reports it
                return None, FALLBACK, -1
            flat[k] = v
    return values, OK, -1


class Sha256:
    """Hex sha256 of ``data``, computed on a helper thread when ``data`` is large.

    hashlib releases the GIL while hashing and :func:`_parse_block` runs without it, so the
    digest of a large file costs no wall time next to parsing it. :meth:`join` before leaving
    (also on errors), so no thread outlives the call.
    """

    THREAD_MIN = 1 << 18  # 256 KiB: starting a thread (~50 us) costs less than hashing this

    def __init__(self, data: bytes) -> None:
        self._hexdigest: str | None = None
        self._thread: threading.Thread | None = None
        if len(data) >= self.THREAD_MIN:
            self._thread = threading.Thread(target=self._run, args=(data,), daemon=True)
            self._thread.start()
        else:
            self._run(data)

    def _run(self, data: bytes) -> None:
        self._hexdigest = hashlib.sha256(data).hexdigest()

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def hexdigest(self) -> str:
        self.join()
        if self._hexdigest is None:  # pragma: no cover - hashlib raised on the thread
            raise RuntimeError("sha256 failed")
        return self._hexdigest
