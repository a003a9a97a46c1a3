"""Hidden Markov model alignment of an exercise to a template (paper section 6.2 to 6.3).

States are template frames (rows of the difference matrix), time steps are
exercise frames (its columns). Every per-frame matrix here is
``[n_states, n_frames]``, as the paper's ``D``, ``E`` and ``P``.

Public API
----------
evidence_inverse, log_evidence_inverse
    Paper eq. 11: ``1 / max(D, eps)``, column-normalised (and its log).
evidence_exponential, log_evidence_exponential
    ``exp(-D / tau)``, column-normalised, computed stably (and its log).
GaussianBand, transition_gaussian (from :mod:`pipeline.transition`)
    The banded Gaussian transition of eq. 10 (never stored dense), with a
    uniform floor, cyclic segments, a concatenated-library segmentation and two
    edge modes.
transition_dense
    Materialise a band as the dense ``N x N`` matrix: for references and small
    cases only, never for production paths.
forward_filter, FilterResult
    The paper's forward filter (eq. 13, appendix B), its argmax path (eq. 14),
    max probability (eq. 15) and confidence ``1 / var`` (eq. 16).
unsure_frames
    Frames whose confidence is below a threshold.
viterbi
    Hindsight most likely state sequence, banded and exact.
forward_viterbi, ForwardViterbi, MEMORY_BUDGET
    Both decoders in one pass over the difference matrix, streamed in blocks of frames within
    a memory budget (the matrix may be a function that computes a block of columns), with the
    same results as :func:`forward_filter` and :func:`viterbi` on the whole matrix.
viterbi_window
    Viterbi restricted to a window of states per frame (a band around a coarse path): the
    refinement step of a coarse-to-fine hindsight path.
OnlineTracker
    The forward filter fed one difference column at a time.

Conventions
-----------
Transition
    Column ``c`` of ``T`` is ``P(next = r | current = c)``:
    ``B[r, c] = exp(-(r - c - alpha)^2 / (2 sigma2)) / Z_c`` inside ``c``'s
    segment and its band, then ``T = (1 - floor) * B + floor / n_states``.
    ``Z_c`` is the sum of the in-segment band (``edge="renormalize"``, the
    paper: every column sums to 1) or the sum of the whole discrete Gaussian
    (``edge="leak"``: interior columns sum to 1, columns within the band
    radius of a non-cyclic segment end sum to less; FINDINGS.md item 1).
    Cyclic segments wrap offsets modulo the segment length (their columns sum
    to 1 in both modes). The floor is the only link between segments.
Prior
    Both decoders use the evidence of frame 0 as the prior (eq. 9) and do not
    multiply it by the evidence again: ``P[:, 0] = prior``, and for
    ``t >= 1``, ``P[:, t] ~ (T @ P[:, t-1]) * E[:, t]``.
Ties
    Every argmax (path of the filter, the final Viterbi state, the Viterbi
    backpointer) picks the lowest state index among exact ties.
Cost
    Both decoders are O(n_frames * n_states * band.width) and keep no float64
    ``N x T`` array: Viterbi backpointers are int8 band slots (int16 past 127
    slots) with -1 for a floor jump, plus one jump source per frame. The
    per-step kernels are serial by default (``threads=True`` to fork/join
    each step over numba threads; identical results).
    :func:`forward_viterbi` keeps memory within a budget whatever ``n_frames x n_states``:
    difference, evidence and backpointers live one block of frames at a time, and past the
    budget the backpointers are checkpointed (delta saved per block, each block's
    backpointers recomputed on the way back: the Viterbi half then costs about twice).
Kernels
    The numba kernels are private, in :mod:`pipeline._hmm_kernels`; the
    public functions here validate every input and hand them contiguous
    arrays of the right dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline._hmm_kernels import (
    _BLOCK,
    VAR_FLOOR,
    _argmax_first,
    _backtrace,
    _band_matvec,
    _evidence_kernel,
    _ff_block,
    _ff_finish,
    _ff_run,
    _vit_block,
    _viterbi_run,
    _viterbi_window_run,
)
from pipeline.errors import ParameterError
from pipeline.threads import numba_threads, threaded
from pipeline.transition import (
    EDGE_MODES,
    GaussianBand,
    _check_band,
    _check_positive,
    transition_dense,
    transition_gaussian,
)

__all__ = [
    "EDGE_MODES",
    "EVIDENCE_KINDS",
    "VAR_FLOOR",
    "GaussianBand",
    "transition_gaussian",
    "transition_dense",
    "evidence_inverse",
    "log_evidence_inverse",
    "evidence_exponential",
    "log_evidence_exponential",
    "FilterResult",
    "forward_filter",
    "unsure_frames",
    "viterbi",
    "MEMORY_BUDGET",
    "ForwardViterbi",
    "forward_viterbi",
    "viterbi_window",
    "OnlineTracker",
]

#: Evidence kinds of :class:`OnlineTracker`.
EVIDENCE_KINDS = frozenset({"inverse", "exponential"})
# VAR_FLOOR (public, imported above) is defined beside the kernel that applies it, in
# pipeline._hmm_kernels: the floor on the state-index variance (states^2) in the confidence
# 1 / var, so a delta distribution gets confidence 1 / VAR_FLOOR = 1e6. So are the tile flags
# _UNIFORM and _MONOTONE and _NO_SOURCE, which transition_gaussian writes and the kernels read.
#: Band cells per step (n_states * width) from which the step kernels use threads.
_PARALLEL_CELLS = 1 << 17

_DTYPES = frozenset({np.dtype(np.float32), np.dtype(np.float64)})


# --------------------------------------------------------------------------- evidence


def _check_dtype(dtype):
    dt = np.dtype(dtype)
    if dt not in _DTYPES:
        raise ParameterError(f"dtype={dtype!r}, must be float32 or float64")
    return dt


def _check_difference(D, name="D"):
    arr = np.asarray(D)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ParameterError(f"{name} shape={arr.shape!r}, must be non-empty (n_states, n_frames)")
    if arr.dtype not in _DTYPES:
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} contains NaN or inf, must be finite")
    if arr.min() < 0:
        raise ParameterError(f"{name} min={float(arr.min())!r}, must be >= 0")
    return np.ascontiguousarray(arr)


def _evidence(D, kind, eps, tau, log, dtype):
    out = np.empty(D.shape, dtype=dtype)
    threaded(_evidence_kernel)(D, kind, eps, tau, log, out)
    return out


def evidence_inverse(D, *, eps=1e-6, dtype=np.float32):
    """Inverse-difference evidence, paper eq. 11: ``1 / max(D, eps)`` per column summing to 1.

    Parameters
    ----------
    D : ndarray [shape=(n_states, n_frames)], degrees, finite, >= 0
        Difference matrix.
    eps : float > 0
        Floor on D, so a perfect match gives a finite value.
    dtype : float32 or float64
        Storage dtype; the sums are float64.

    Returns
    -------
    E : ndarray [shape=(n_states, n_frames)], ``dtype``; ``E.sum(axis=0) == 1``
    """
    arr = _check_difference(D)
    return _evidence(arr, 0, _check_positive("eps", eps), 1.0, False, _check_dtype(dtype))


def log_evidence_inverse(D, *, eps=1e-6, dtype=np.float32):
    """``log`` of :func:`evidence_inverse`, computed without forming the ratio.

    Returns
    -------
    log_E : ndarray [shape=(n_states, n_frames)], ``dtype``; ``logsumexp(log_E, axis=0) == 0``
    """
    arr = _check_difference(D)
    return _evidence(arr, 0, _check_positive("eps", eps), 1.0, True, _check_dtype(dtype))


def evidence_exponential(D, *, tau, dtype=np.float32):
    """Exponential evidence ``exp(-D / tau)`` per column summing to 1.

    Computed as ``exp(-(D - min_col) / tau)`` so nothing underflows to an all-zero column.

    Parameters
    ----------
    D : ndarray [shape=(n_states, n_frames)], degrees, finite, >= 0
    tau : float > 0, degrees
        Temperature; smaller is sharper.
    dtype : float32 or float64

    Returns
    -------
    E : ndarray [shape=(n_states, n_frames)], ``dtype``
    """
    arr = _check_difference(D)
    return _evidence(arr, 1, 1.0, _check_positive("tau", tau), False, _check_dtype(dtype))


def log_evidence_exponential(D, *, tau, dtype=np.float32):
    """``log`` of :func:`evidence_exponential`: ``-(D - min_col)/tau - log(sum_col)``."""
    arr = _check_difference(D)
    return _evidence(arr, 1, 1.0, _check_positive("tau", tau), True, _check_dtype(dtype))


def _use_threads(band, threads=False):
    """Thread the per-step kernels when asked and a step is big enough to pay its fork/join."""
    return bool(threads) and band.n_states * band.width >= _PARALLEL_CELLS and band.tiles.shape[0] > 1


# --------------------------------------------------------------------------- filter


@dataclass(frozen=True, eq=False)
class FilterResult:
    """Output of :func:`forward_filter`.

    Attributes
    ----------
    filtered_path : ndarray [shape=(n_frames,)], int64
        Argmax state per exercise frame (eq. 14), lowest index on ties.
    max_probability : ndarray [shape=(n_frames,)], float64
        ``max_r P[r, t]`` (eq. 15).
    confidence : ndarray [shape=(n_frames,)], float64, 1 / states^2
        ``1 / max(var_t, VAR_FLOOR)`` with ``var_t`` the variance of the state
        index under column t (eq. 16 as section 6.3 explains); at most 1e6.
    posterior : ndarray [shape=(n_states, n_frames)], float32, or None
        The filtered ``P`` (columns sum to 1), only with ``keep_posterior=True``
        (a Fortran-ordered view: frames are contiguous per state column).
    """

    filtered_path: np.ndarray
    max_probability: np.ndarray
    confidence: np.ndarray
    posterior: np.ndarray | None = None


def _check_evidence(evidence, band, name="evidence", allow_neg_inf=False):
    arr = np.asarray(evidence)
    if arr.ndim != 2 or arr.shape[1] == 0:
        raise ParameterError(f"{name} shape={arr.shape!r}, must be non-empty (n_states, n_frames)")
    if arr.shape[0] != band.n_states:
        raise ParameterError(
            f"{name} n_states={arr.shape[0]!r}, must equal band.n_states={band.n_states!r}"
        )
    if arr.dtype not in _DTYPES:
        arr = arr.astype(np.float64)
    if allow_neg_inf:
        if np.any(np.isnan(arr)) or np.any(arr == np.inf):
            raise ParameterError(f"{name} contains NaN or +inf, must be < inf (-inf allowed)")
    else:
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{name} contains NaN or inf, must be finite")
        if arr.min() < 0:
            raise ParameterError(f"{name} min={float(arr.min())!r}, must be >= 0")
    return np.ascontiguousarray(arr)


def forward_filter(evidence, band, *, prior=None, keep_posterior=False, threads=False):
    """Banded forward filter, paper eq. 13 and appendix B.

    ``P[:, 0] = prior`` (default: evidence column 0, eq. 9), and for t >= 1
    ``P[:, t] = normalise((T @ P[:, t-1]) * evidence[:, t])``.
    O(n_frames * n_states * band.width); never forms T or a float64 N x T array.

    Parameters
    ----------
    evidence : ndarray [shape=(n_states, n_frames)], finite, >= 0
        ``P(E_t | X_t = r)`` up to a per-column factor (e.g. :func:`evidence_inverse`).
    band : GaussianBand
    prior : ndarray [shape=(n_states,)], optional, finite, >= 0, positive sum
        Normalised before use.
    keep_posterior : bool
        Also return the whole ``P`` as float32.
    threads : bool
        Spread each step's band over numba threads. Every step is then a
        fork/join: about 1.2-1.6x faster at 5000 states on an idle 2-core
        machine, but 10-20x slower when the cores are oversubscribed (other
        processes, several pipeline workers), so it is off by default.
        Results are identical either way.

    Returns
    -------
    FilterResult
    """
    band = _check_band(band)
    ev = _check_evidence(evidence, band)
    n, m = ev.shape
    use_prior = prior is not None
    if use_prior:
        pr = np.asarray(prior, dtype=np.float64)
        if pr.shape != (n,):
            raise ParameterError(f"prior shape={pr.shape!r}, must be ({n},)")
        if not np.all(np.isfinite(pr)) or pr.min() < 0 or not pr.sum() > 0:
            raise ParameterError("prior must be finite, >= 0 and have a positive sum")
        pr = np.ascontiguousarray(pr)
    else:
        pr = np.zeros(n)
    path = np.empty(m, dtype=np.int64)
    pmax = np.empty(m)
    conf = np.empty(m)
    post = np.empty((m, n) if keep_posterior else (0, n), dtype=np.float32)
    parallel = _use_threads(band, threads)
    threaded(_ff_run, parallel)(ev, pr, use_prior, band.weight, band.ext_src, band.tiles, band.floor / n,
                                bool(keep_posterior), path, pmax, conf, post, parallel)  # fmt: skip
    return FilterResult(path, pmax, conf, post.T if keep_posterior else None)


def unsure_frames(confidence, threshold):
    """Mask of frames whose confidence is below ``threshold`` (paper fig. 25).

    Parameters
    ----------
    confidence : ndarray [shape=(n_frames,)], 1 / states^2
    threshold : float > 0

    Returns
    -------
    ndarray [shape=(n_frames,)], bool; True where ``confidence < threshold``
    """
    thr = _check_positive("threshold", threshold)
    c = np.asarray(confidence, dtype=np.float64)
    if c.ndim != 1:
        raise ParameterError(f"confidence shape={c.shape!r}, must be (n_frames,)")
    if np.any(np.isnan(c)):
        raise ParameterError("confidence contains NaN")
    return c < thr


# --------------------------------------------------------------------------- viterbi


def viterbi(log_evidence, band, *, log_prior=None, threads=False):
    """Most likely state sequence in hindsight, banded and exact.

    ``delta_0 = log_prior`` (default ``log_evidence[:, 0]``), and for t >= 1
    ``delta_t[r] = max_s(delta_{t-1}[s] + log T[r, s]) + log_evidence[r, t]``.
    In-band sources are scanned explicitly; the floor adds one candidate per
    step, ``max_s delta_{t-1}[s] + log(floor / n_states)``, shared by all
    targets, which makes the banded recursion exact (ANCHORS.md).

    Parameters
    ----------
    log_evidence : ndarray [shape=(n_states, n_frames)], no NaN or +inf
        e.g. :func:`log_evidence_inverse`.
    band : GaussianBand
    log_prior : ndarray [shape=(n_states,)], optional, no NaN or +inf
    threads : bool
        As in :func:`forward_filter` (off by default); results are identical either way.

    Returns
    -------
    path : ndarray [shape=(n_frames,)], int64
    log_prob : float
        ``max_r delta_{n_frames-1}[r]``.

    Notes
    -----
    Ties break to the lowest previous state (backpointers) and to the lowest
    final state. Backpointers are int8/int16 band slots (-1 = floor jump),
    ``n_frames * n_states`` bytes at the default width.
    """
    band = _check_band(band)
    le = _check_evidence(log_evidence, band, name="log_evidence", allow_neg_inf=True)
    n, m = le.shape
    use_prior = log_prior is not None
    if use_prior:
        lp = np.asarray(log_prior, dtype=np.float64)
        if lp.shape != (n,):
            raise ParameterError(f"log_prior shape={lp.shape!r}, must be ({n},)")
        if np.any(np.isnan(lp)) or np.any(lp == np.inf):
            raise ParameterError("log_prior contains NaN or +inf")
        lp = np.ascontiguousarray(lp)
    else:
        lp = np.zeros(n)
    bp_dtype = np.int8 if band.width <= 127 else (np.int16 if band.width <= 32767 else np.int32)
    bp = np.empty((m, n), dtype=bp_dtype)
    jump = np.zeros(m, dtype=np.int64)
    path = np.empty(m, dtype=np.int64)
    log_floor = math.log(band.floor / n) if band.floor > 0 else -np.inf
    parallel = _use_threads(band, threads)
    log_prob = threaded(_viterbi_run, parallel)(le, lp, use_prior, band.log_weight, band.src, band.ext_src, band.tiles,
                                                log_floor, bp, jump, path, parallel)  # fmt: skip
    return path, float(log_prob)


# --------------------------------------------------------------------------- streamed decode

#: Default working memory of :func:`forward_viterbi`, bytes: blocks of difference and evidence
#: plus the backpointers (or their checkpoints). Never changes a result, only memory and time.
MEMORY_BUDGET = 256 * 2**20
_EVIDENCE_CODES = {"inverse": 0, "exponential": 1}


@dataclass(frozen=True, eq=False)
class ForwardViterbi:
    """Output of :func:`forward_viterbi`.

    Attributes
    ----------
    filter : FilterResult
        As :func:`forward_filter` on the whole evidence matrix.
    viterbi_path : ndarray [shape=(n_frames,)], int64
        As :func:`viterbi` on the whole log-evidence matrix.
    log_prob : float
    block_frames : int
        Frames per block used.
    checkpointed : bool
        True when the backpointers did not fit the budget and were recomputed per block
        (every block of the difference matrix was then asked for twice).
    work_bytes : int
        The working memory planned (blocks + backpointers or checkpoints; not the posterior
        of ``keep_posterior`` nor the per-frame outputs).
    """

    filter: FilterResult
    viterbi_path: np.ndarray
    log_prob: float
    block_frames: int
    checkpointed: bool
    work_bytes: int
    views: dict | None = None


def _bp_dtype(width):
    return np.int8 if width <= 127 else (np.int16 if width <= 32767 else np.int32)


def _plan(n, m, width, d_bytes, budget, block_frames):
    """(block_frames, checkpointed, work_bytes) for n states, m frames within budget bytes."""
    bp_item = np.dtype(_bp_dtype(width)).itemsize
    full_bp = n * m * bp_item
    cell = d_bytes + 4  # one block of D (as handed over) + one float32 evidence block
    checkpointed = full_bp > budget // 2
    if checkpointed:
        cell += bp_item  # backpointers of one block
    if block_frames is None:
        room = budget - (0 if checkpointed else full_bp)
        b = max(room // 2, 0) // max(n * cell, 1)
        b = max(_BLOCK, (b // _BLOCK) * _BLOCK)
    else:
        b = block_frames
    b = min(b, -(-m // _BLOCK) * _BLOCK)
    n_blocks = -(-m // b)
    work = n * b * cell + (n_blocks * n * 8 if checkpointed else full_bp)
    return int(b), bool(checkpointed), int(work)


def _check_block(arr, n, width, t0):
    a = np.asarray(arr)
    if a.shape != (n, width):
        raise ParameterError(
            f"difference block at frame {t0} shape={a.shape!r}, must be ({n}, {width})"
        )
    return _check_difference(a, name=f"difference block at frame {t0}")


def forward_viterbi(
    difference,
    band,
    *,
    n_frames=None,
    evidence="inverse",
    eps=1e-6,
    tau=None,
    keep_posterior=False,
    memory_budget=MEMORY_BUDGET,
    block_frames=None,
    threads=False,
    n_threads=None,
    view=None,
):
    """Forward filter and Viterbi of a difference matrix, streamed in blocks of frames.

    Gives what ``forward_filter(evidence_*(D), band)`` and ``viterbi(log_evidence_*(D), band)``
    give on the whole matrix, bit for bit (float32 evidence, the same kernels, blocks cut at
    multiples of 64 frames as the whole-matrix kernels cut theirs), while holding only one
    block of ``D`` and of evidence at a time: memory is ``memory_budget``, not
    ``n_states x n_frames``. Backpointers (int8 band slots) are kept whole when they take at most
    half the budget; past that, ``delta`` is saved at each block start and each block's
    backpointers are recomputed on the way back (``difference`` is then asked for every block
    twice, the Viterbi recursion runs twice).

    Parameters
    ----------
    difference : ndarray [shape=(n_states, n_frames)] or callable, degrees, finite, >= 0
        The difference matrix ``D``, or a function ``difference(t0, t1)`` returning its columns
        ``t0:t1`` as an ndarray ``[n_states, t1 - t0]`` (then ``n_frames`` is required). It is
        called with increasing, non-overlapping ranges, then (checkpointed) again backwards.
    band : GaussianBand
    n_frames : int, optional
        Number of frames when ``difference`` is a function.
    evidence : {"inverse", "exponential"}
        :func:`evidence_inverse` (``eps``) or :func:`evidence_exponential` (``tau``).
    eps : float > 0, degrees
    tau : float > 0, degrees
        Required for ``"exponential"``.
    keep_posterior : bool
        Also return the filtered ``P`` (float32 ``[n_states, n_frames]``, outside the budget).
    memory_budget : int > 0, bytes
        Working memory; sets the block length (at least 64 frames).
    block_frames : int, optional
        Force the block length (a multiple of 64, for tests).
    threads : bool
        Per-step fork/join, as in :func:`forward_filter`.
    n_threads : int or None
        numba threads of the evidence kernel (and of a ``difference`` function that uses
        numba); :func:`pipeline.threads.numba_threads`.
    view : (int, int), optional
        Also make pictures of ``D`` and of the filtered ``P``, at most ``view`` (rows, columns)
        each (:mod:`pipeline.views`), block by block: ``views`` of the result is then
        ``{"difference": MatrixView (min-pooled), "posterior": MatrixView (max-pooled)}``. It
        costs one block of ``P`` (float32) beside the budget, and changes no other output.

    Returns
    -------
    ForwardViterbi
    """
    band = _check_band(band)
    n = band.n_states
    if callable(difference):
        if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
            raise ParameterError(f"n_frames={n_frames!r}, must be an int >= 1 with a difference function")
        m = int(n_frames)
        source = difference
        d_bytes = 8
    else:
        D = np.asarray(difference)
        if D.ndim != 2 or D.shape[0] != n or D.shape[1] == 0:
            raise ParameterError(f"difference shape={D.shape!r}, must be ({n}, n_frames >= 1)")
        if n_frames is not None and n_frames != D.shape[1]:
            raise ParameterError(f"n_frames={n_frames!r}, must equal difference.shape[1]={D.shape[1]}")
        m = D.shape[1]
        source = lambda t0, t1: D[:, t0:t1]  # noqa: E731
        d_bytes = D.dtype.itemsize if D.dtype in _DTYPES else 8
    if evidence not in EVIDENCE_KINDS:
        raise ParameterError(f"evidence={evidence!r}, must be one of {sorted(EVIDENCE_KINDS)}")
    kind = _EVIDENCE_CODES[evidence]
    eps_f = _check_positive("eps", eps)
    if kind == 1:
        if tau is None:
            raise ParameterError("tau=None, must be > 0 for evidence='exponential'")
        tau_f = _check_positive("tau", tau)
    else:
        tau_f = 1.0
    if isinstance(memory_budget, bool) or not isinstance(memory_budget, (int, np.integer)) or memory_budget < 1:
        raise ParameterError(f"memory_budget={memory_budget!r}, must be an int > 0 (bytes)")
    if block_frames is not None and (
        isinstance(block_frames, bool) or not isinstance(block_frames, (int, np.integer))
        or block_frames < _BLOCK or block_frames % _BLOCK
    ):
        raise ParameterError(f"block_frames={block_frames!r}, must be a multiple of {_BLOCK}")
    b, checkpointed, work = _plan(n, m, band.width, d_bytes, int(memory_budget), block_frames)
    starts = list(range(0, m, b))

    weight, log_weight, src, ext_src, tiles = band.weight, band.log_weight, band.src, band.ext_src, band.tiles
    parallel = _use_threads(band, threads)
    floor_n = band.floor / n
    log_floor = math.log(band.floor / n) if band.floor > 0 else -np.inf
    no_prior = np.zeros(n)
    bp_dtype = _bp_dtype(band.width)

    path = np.empty(m, dtype=np.int64)
    pmax = np.empty(m)
    conf = np.empty(m)
    post = np.empty((m, n) if keep_posterior else (0, n), dtype=np.float32)
    vpath = np.empty(m, dtype=np.int64)
    jump = np.zeros(m, dtype=np.int64)
    bp = np.empty((b if checkpointed else m, n), dtype=bp_dtype)
    ckpt = np.empty((len(starts), n)) if checkpointed else None
    ev_buf = np.empty(n * b, dtype=np.float32)  # one block of (log) evidence, reshaped per block
    p = np.empty(n)
    pred = np.zeros(n)
    ext = np.empty(ext_src.shape[0])
    buf = np.empty((_BLOCK, n))
    dbuf = np.empty((2, n))
    makers = None
    if view is not None:
        from pipeline.views import ViewMaker

        makers = {"difference": ViewMaker(n, m, "min", view), "posterior": ViewMaker(n, m, "max", view)}
        # the filter writes a block's P here when the whole P is not kept
        post_blk = post if keep_posterior else np.empty((b, n), dtype=np.float32)

    def evidence_block(d, log):
        out = ev_buf[: d.size].reshape(d.shape)
        threaded(_evidence_kernel)(d, kind, eps_f, tau_f, log, out)
        return out

    ff_block, vit_block = threaded(_ff_block, parallel), threaded(_vit_block, parallel)
    with numba_threads(n_threads):
        cur = 0
        for i, t0 in enumerate(starts):
            t1 = min(m, t0 + b)
            d = _check_block(source(t0, t1), n, t1 - t0, t0)
            if makers is None:
                ff_block(evidence_block(d, False), t0 == 0, no_prior, False, weight, ext_src, tiles, floor_n, bool(keep_posterior),
                          path[t0:t1], pmax[t0:t1], conf[t0:t1], post[t0:t1] if keep_posterior else post,
                          parallel, p, pred, ext, buf)
            else:
                blk = post_blk[t0:t1] if keep_posterior else post_blk[: t1 - t0]
                ff_block(evidence_block(d, False), t0 == 0, no_prior, False, weight, ext_src, tiles, floor_n, True,
                          path[t0:t1], pmax[t0:t1], conf[t0:t1], blk, parallel, p, pred, ext, buf)
                makers["difference"].add(d, t0)
                makers["posterior"].add(blk, t0, frames_first=True)
            le = evidence_block(d, True)
            del d
            if checkpointed:
                ckpt[i] = dbuf[cur]
            rows = bp[: t1 - t0] if checkpointed else bp[t0:t1]
            cur = vit_block(le, t0 == 0, no_prior, False, log_weight, src, ext_src, tiles, log_floor,
                             rows, jump[t0:t1], parallel, dbuf, cur, ext, buf)
        arg, best = _argmax_first(dbuf[cur])
        vpath[m - 1] = arg
        if not checkpointed:
            _backtrace(bp, jump, src, 0, vpath)
        else:
            for i in range(len(starts) - 1, -1, -1):
                t0 = starts[i]
                t1 = min(m, t0 + b)
                if i < len(starts) - 1:  # the last block's backpointers are still in bp
                    le = evidence_block(_check_block(source(t0, t1), n, t1 - t0, t0), True)
                    dbuf[0] = ckpt[i]
                    vit_block(le, t0 == 0, no_prior, False, log_weight, src, ext_src, tiles, log_floor,
                               bp[: t1 - t0], jump[t0:t1], parallel, dbuf, 0, ext, buf)
                _backtrace(bp[: t1 - t0], jump[t0:t1], src, t0, vpath)
    filt = FilterResult(path, pmax, conf, post.T if keep_posterior else None)
    views = {k: v.result() for k, v in makers.items()} if makers is not None else None
    return ForwardViterbi(filt, vpath, float(best), b, checkpointed, work, views)


def viterbi_window(log_evidence, lo, band):
    """Most likely state sequence restricted to states ``lo[t] .. lo[t] + width - 1`` per frame.

    The recursion of :func:`viterbi` (in-band sources plus the floor candidate, ties to the
    lowest source state) over the window cells only: ``O(n_frames * width * band.width)``. It is
    the exact Viterbi path whenever that path stays inside the windows; a returned path that
    touches a window edge (``path == lo`` or ``lo + width - 1`` away from the state range's ends)
    may have been held in by it, and callers widen the window (see
    :func:`pipeline.align.hindsight_path`).

    Parameters
    ----------
    log_evidence : ndarray [shape=(n_frames, width)], no NaN or +inf
        Log evidence of state ``lo[t] + k`` at frame ``t`` (time on axis 0); any per-frame
        constant may be left out (it does not change the path).
    lo : ndarray [shape=(n_frames,)], int, states
        First state of each frame's window, ``0 <= lo[t] <= band.n_states - width``.
    band : GaussianBand

    Returns
    -------
    path : ndarray [shape=(n_frames,)], int64, states
    log_prob : float
    """
    band = _check_band(band)
    le = np.asarray(log_evidence)
    if le.ndim != 2 or le.shape[0] == 0 or not 1 <= le.shape[1] <= band.n_states:
        raise ParameterError(f"log_evidence shape={le.shape!r}, must be (n_frames >= 1, width in [1, {band.n_states}])")
    if le.dtype not in _DTYPES:
        le = le.astype(np.float64)
    if np.any(np.isnan(le)) or np.any(le == np.inf):
        raise ParameterError("log_evidence contains NaN or +inf")
    m, w = le.shape
    lo_a = np.asarray(lo)
    if lo_a.shape != (m,) or not np.issubdtype(lo_a.dtype, np.integer):
        raise ParameterError(f"lo shape={lo_a.shape!r}, must be ({m},) integers")
    if lo_a.min() < 0 or lo_a.max() + w > band.n_states:
        raise ParameterError(f"lo in [{lo_a.min()}, {lo_a.max()}] with width {w}, must keep lo + width <= n_states={band.n_states}")
    bp = np.empty((m, w), dtype=np.int32)
    jump = np.zeros(m, dtype=np.int64)
    path = np.empty(m, dtype=np.int64)
    log_floor = math.log(band.floor / band.n_states) if band.floor > 0 else -np.inf
    lp = _viterbi_window_run(np.ascontiguousarray(le), np.ascontiguousarray(lo_a, dtype=np.int64), band.log_weight, band.src, log_floor, bp, jump, path)
    return path, float(lp)


# --------------------------------------------------------------------------- online


class OnlineTracker:
    """The forward filter fed one exercise frame's difference column at a time.

    ``update`` on frames ``0..t`` gives what :func:`forward_filter` gives on
    ``evidence_*(D[:, :t+1])`` for frame t (same kernels, same float32 evidence).

    Parameters
    ----------
    band : GaussianBand
    evidence : {"inverse", "exponential"}
    eps : float > 0
        For ``"inverse"``.
    tau : float > 0
        Required for ``"exponential"``.
    dtype : float32 or float64
        Evidence storage dtype, as in :func:`evidence_inverse`.
    """

    def __init__(self, band, *, evidence="inverse", eps=1e-6, tau=None, dtype=np.float32):
        self.band = _check_band(band)
        if evidence not in EVIDENCE_KINDS:
            raise ParameterError(f"evidence={evidence!r}, must be one of {sorted(EVIDENCE_KINDS)}")
        self._kind = 0 if evidence == "inverse" else 1
        self._eps = _check_positive("eps", eps)
        if self._kind == 1:
            if tau is None:
                raise ParameterError("tau=None, must be > 0 for evidence='exponential'")
            self._tau = _check_positive("tau", tau)
        else:
            self._tau = 1.0
        self._dtype = _check_dtype(dtype)
        n = self.band.n_states
        self._p = np.empty(n)
        self._pred = np.zeros(n)
        self._ext = np.empty(self.band.ext_src.shape[0])
        self.n_frames = 0

    @property
    def probability(self):
        """ndarray [shape=(n_states,)], float64: the current filtered column (a copy)."""
        return self._p.copy()

    def update(self, d_column):
        """Advance one exercise frame.

        Parameters
        ----------
        d_column : ndarray [shape=(n_states,)], degrees, finite, >= 0
            This frame's column of the difference matrix.

        Returns
        -------
        template_frame : int
            Argmax state (lowest on ties).
        confidence : float
            ``1 / max(var, VAR_FLOOR)``.
        """
        n = self.band.n_states
        d = np.asarray(d_column)
        if d.shape != (n,):
            raise ParameterError(f"d_column shape={d.shape!r}, must be ({n},)")
        d = _check_difference(d.reshape(n, 1), name="d_column")
        e = np.empty((n, 1), dtype=self._dtype)
        threaded(_evidence_kernel)(d, self._kind, self._eps, self._tau, False, e)
        e_col = np.ascontiguousarray(e[:, 0])
        if self.n_frames == 0:
            arg, _, conf = _ff_finish(np.ones(n), 0.0, e_col, self._p)
        else:
            b = self.band
            threaded(_band_matvec, False)(b.weight, b.ext_src, b.tiles, self._p, self._ext, self._pred, False)
            arg, _, conf = _ff_finish(self._pred, b.floor / n, e_col, self._p)
        self.n_frames += 1
        return int(arg), float(conf)
