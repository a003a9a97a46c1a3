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
GaussianBand, transition_gaussian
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
Kernels
    The numba kernels are private, in :mod:`pipeline._hmm_kernels`; the
    public functions here validate every input and hand them contiguous
    arrays of the right dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline._hmm_kernels import (
    _MONOTONE,
    _NO_SOURCE,
    _UNIFORM,
    VAR_FLOOR,
    _band_matvec,
    _evidence_kernel,
    _ff_finish,
    _ff_run,
    _viterbi_run,
)
from pipeline.errors import ParameterError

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
    "OnlineTracker",
]

#: Edge handling of :func:`transition_gaussian`.
EDGE_MODES = frozenset({"renormalize", "leak"})
#: Evidence kinds of :class:`OnlineTracker`.
EVIDENCE_KINDS = frozenset({"inverse", "exponential"})
# VAR_FLOOR (public, imported above) is defined beside the kernel that applies it, in
# pipeline._hmm_kernels: the floor on the state-index variance (states^2) in the confidence
# 1 / var, so a delta distribution gets confidence 1 / VAR_FLOOR = 1e6. So are the tile flags
# _UNIFORM and _MONOTONE and _NO_SOURCE, which transition_gaussian writes and the kernels read.
#: Dropped Gaussian mass at the default band radius, relative: exp(-62) ~ 1.2e-27.
_TAIL_EXPONENT = 62.0
_TILE = 512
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


def _check_positive(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}={value!r}, must be a finite number > 0") from None
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(f"{name}={value!r}, must be finite and > 0")
    return v


def _evidence(D, kind, eps, tau, log, dtype):
    out = np.empty(D.shape, dtype=dtype)
    _evidence_kernel(D, kind, eps, tau, log, out)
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


# --------------------------------------------------------------------------- transition


@dataclass(frozen=True, eq=False)
class GaussianBand:
    """A banded Gaussian transition (paper eq. 10), never stored dense.

    Build it with :func:`transition_gaussian`. The band is stored by target
    state: slot ``j`` of target ``r`` holds the source ``src[j, r]`` (or
    ``int32 max`` for an empty slot), ``log_weight[j, r] = log T[r, src]``
    (floor included) and ``weight[j, r] = (1 - floor) * B[r, src]`` (band
    part only). Slots run over offsets ``k = r - src`` from ``k_hi`` down
    to ``k_hi - width + 1``.

    Attributes
    ----------
    n_states : int
    sigma2 : float, states^2
    alpha : float, states per exercise frame
    floor : float in [0, 1]
    edge : {"renormalize", "leak"}
    radius : float, states; the band keeps offsets with ``|k - alpha| <= radius`` (and k = 0)
    segments : tuple of int, segment start states (first is 0)
    cyclic : tuple of bool, one per segment
    """

    n_states: int
    sigma2: float
    alpha: float
    floor: float
    edge: str
    radius: float
    segments: tuple
    cyclic: tuple
    k_hi: int
    width: int
    src: np.ndarray = field(repr=False)
    log_weight: np.ndarray = field(repr=False)
    weight: np.ndarray = field(repr=False)
    ext_src: np.ndarray = field(repr=False)
    tiles: np.ndarray = field(repr=False)


def _logsumexp0(a):
    m = np.max(a, axis=0)
    m_safe = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return m_safe + np.log(np.sum(np.exp(a - m_safe), axis=0))


def transition_gaussian(
    n_states,
    *,
    sigma2=5.0,
    alpha=1.0,
    floor=0.0,
    cyclic=False,
    edge="renormalize",
    segments=None,
    radius=None,
):
    """Gaussian transition band, paper eq. 10.

    ``T[r, c] = (1 - floor) * exp(-(r - c - alpha)^2 / (2 sigma2)) / Z_c + floor / n_states``
    for ``r`` in ``c``'s segment (offset wrapped modulo the segment length if
    that segment is cyclic), ``T[r, c] = floor / n_states`` otherwise.

    Parameters
    ----------
    n_states : int >= 1
        Number of template frames.
    sigma2 : float > 0, states^2
        Variance of the Gaussian (paper: 5).
    alpha : float >= 0, states per exercise frame
        Mean forward shift (state velocity); any real, e.g. 0.25 or 4 when
        the frame rates differ.
    floor : float in [0, 1]
        Uniform probability mass spread over all states ("any state can reach
        any other", section 6.2.4); the only link between segments.
    cyclic : bool or sequence of bool (one per segment)
        Wrap from a segment's last state to its first.
    edge : {"renormalize", "leak"}
        ``Z_c`` as the in-segment band sum (the paper: stochastic columns) or
        the full Gaussian's sum (sub-stochastic columns near non-cyclic ends).
    segments : sequence of int, optional
        Segment start states of a concatenated template library
        (section 6.4); strictly increasing, first 0. Default one segment.
    radius : float > 0, optional, states
        Half-width of the band around ``alpha``. Default
        ``ceil(sqrt(124 sigma2))``: dropped mass ``exp(-62) ~ 1e-27`` relative.

    Returns
    -------
    GaussianBand
    """
    if isinstance(n_states, bool) or not isinstance(n_states, (int, np.integer)) or n_states < 1:
        raise ParameterError(f"n_states={n_states!r}, must be an int >= 1")
    n = int(n_states)
    sigma2 = _check_positive("sigma2", sigma2)
    try:
        alpha_f = float(alpha)
    except (TypeError, ValueError):
        raise ParameterError(f"alpha={alpha!r}, must be a finite number >= 0") from None
    if not (math.isfinite(alpha_f) and alpha_f >= 0):
        raise ParameterError(f"alpha={alpha!r}, must be finite and >= 0")
    try:
        floor_f = float(floor)
    except (TypeError, ValueError):
        raise ParameterError(f"floor={floor!r}, must be a number in [0, 1]") from None
    if not (0.0 <= floor_f <= 1.0):
        raise ParameterError(f"floor={floor!r}, must be in [0, 1]")
    if edge not in EDGE_MODES:
        raise ParameterError(f"edge={edge!r}, must be one of {sorted(EDGE_MODES)}")
    if radius is None:
        radius_f = float(math.ceil(math.sqrt(2.0 * _TAIL_EXPONENT * sigma2)))
    else:
        radius_f = _check_positive("radius", radius)
    if segments is None:
        starts = np.array([0], dtype=np.int64)
    else:
        starts = np.asarray(segments)
        if starts.ndim != 1 or starts.size == 0 or not np.issubdtype(starts.dtype, np.integer):
            raise ParameterError(f"segments={segments!r}, must be a non-empty 1-D int array")
        starts = starts.astype(np.int64)
        if starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= n:
            raise ParameterError(
                f"segments={segments!r}, must start at 0, increase strictly and stay < n_states={n}"
            )
    n_seg = starts.size
    cyc = np.asarray(cyclic)
    if cyc.ndim == 0:
        cyc = np.full(n_seg, bool(cyc))
    elif cyc.shape != (n_seg,) or cyc.dtype != np.bool_:
        raise ParameterError(
            f"cyclic={cyclic!r}, must be a bool or a bool array with one entry per segment ({n_seg})"
        )
    cyc = cyc.astype(bool)

    k_lo = min(math.ceil(alpha_f - radius_f), 0)
    k_hi = max(math.floor(alpha_f + radius_f), 0)
    width = k_hi - k_lo + 1
    ends = np.append(starts[1:], n)
    lengths = ends - starts

    r = np.arange(n, dtype=np.int64)
    seg = np.searchsorted(starts, r, side="right") - 1
    a = starts[seg]
    length = lengths[seg]
    is_cyc = cyc[seg]
    k = (k_hi - np.arange(width, dtype=np.int64))[:, None]  # (W, 1), descending
    log_g = -((k - alpha_f) ** 2) / (2.0 * sigma2)  # (W, 1)
    log_z = float(_logsumexp0(log_g)[0])

    # Column normalisers, indexed by source column c (same segment layout as r).
    tgt = r[None, :] + k
    in_seg = (tgt >= a) & (tgt < a + length)
    if edge == "renormalize":
        col_mask = in_seg | is_cyc[None, :]
        log_norm = _logsumexp0(np.where(col_mask, log_g, -np.inf))
    else:
        log_norm = np.full(n, log_z)

    v = r[None, :] - k  # virtual source of target r in slot j
    valid = (v >= a) | is_cyc[None, :]
    valid &= (v < a + length) | is_cyc[None, :]
    src = np.where(is_cyc[None, :], a + np.mod(v - a, length), v)
    src = np.where(valid, src, 0)
    with np.errstate(invalid="ignore"):
        lw = np.where(valid, log_g - log_norm[src], -np.inf)

    # Short cyclic segments: several offsets reach the same (r, src); merge them.
    for g in np.flatnonzero(cyc & (lengths < width)):
        for rr in range(starts[g], ends[g]):
            col_src = src[:, rr]
            col_lw = lw[:, rr]
            seen = {}
            for jj in range(width):
                s_ = int(col_src[jj])
                if s_ in seen:
                    j0 = seen[s_]
                    col_lw[j0] = np.logaddexp(col_lw[j0], col_lw[jj])
                    col_lw[jj] = -np.inf
                    valid[jj, rr] = False
                else:
                    seen[s_] = jj

    with np.errstate(divide="ignore"):
        if floor_f > 0:
            log_w = np.logaddexp(np.log1p(-floor_f) + lw, math.log(floor_f / n))
        else:
            log_w = lw.copy()
        weight = (1.0 - floor_f) * np.exp(lw)
    log_w = np.where(valid, log_w, -np.inf)
    weight = np.where(valid, weight, 0.0)
    src = np.where(valid, src, _NO_SOURCE).astype(np.int32)

    # Extended source buffer: per segment the virtual sources a - k_hi .. b - 1 - k_lo.
    ext_parts = []
    tiles = []
    base = 0
    for g in range(n_seg):
        a_g, b_g, len_g = int(starts[g]), int(ends[g]), int(lengths[g])
        vv = np.arange(a_g - k_hi, b_g - k_lo, dtype=np.int64)
        if cyc[g]:
            ext_parts.append(a_g + np.mod(vv - a_g, len_g))
        else:
            ext_parts.append(np.where((vv >= a_g) & (vv < b_g), vv, -1))
        # Edge zones (one band width at each end) get their own tiles, so that
        # interior tiles have the same weights in every row (flag 1) and can use
        # one scalar per slot; tiles whose sources rise with the slot (no wrap)
        # get flag 2, which lets the kernels break ties by slot order.
        cuts = {a_g, b_g, min(b_g, a_g + width), max(a_g, b_g - width)}
        cuts = sorted(cuts)
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
            for r0 in range(lo, hi, _TILE):
                r1 = min(hi, r0 + _TILE)
                flags = 0
                lw_t = log_w[:, r0:r1]
                w_t = weight[:, r0:r1]
                if np.all(lw_t == lw_t[:, :1]) and np.all(w_t == w_t[:, :1]):
                    flags |= _UNIFORM
                if not cyc[g] or (r0 - k_hi >= a_g and r1 - 1 - k_lo < b_g):
                    flags |= _MONOTONE
                tiles.append((r0, r1, base - a_g, flags))
        base += vv.size
    ext_src = np.concatenate(ext_parts).astype(np.int64)
    tiles_arr = np.array(tiles, dtype=np.int64)

    arrays = {}
    for name, arr in (
        ("src", src),
        ("log_weight", np.ascontiguousarray(log_w, dtype=np.float64)),
        ("weight", np.ascontiguousarray(weight, dtype=np.float64)),
        ("ext_src", ext_src),
        ("tiles", tiles_arr),
    ):
        arr = np.ascontiguousarray(arr)
        arr.setflags(write=False)
        arrays[name] = arr
    return GaussianBand(
        n_states=n,
        sigma2=sigma2,
        alpha=alpha_f,
        floor=floor_f,
        edge=edge,
        radius=radius_f,
        segments=tuple(int(s) for s in starts),
        cyclic=tuple(bool(c) for c in cyc),
        k_hi=int(k_hi),
        width=int(width),
        **arrays,
    )


def _use_threads(band, threads=False):
    """Thread the per-step kernels when asked and a step is big enough to pay its fork/join."""
    return bool(threads) and band.n_states * band.width >= _PARALLEL_CELLS and band.tiles.shape[0] > 1


def _check_band(band):
    if not isinstance(band, GaussianBand):
        raise ParameterError(f"band={type(band).__name__}, must be a GaussianBand")
    return band


def transition_dense(band):
    """The dense ``T [n_states, n_states]`` of a band; ``T[r, c] = P(next r | current c)``.

    For references, tests and small cases only: it is O(n_states^2) memory.
    Never use it in production paths.
    """
    band = _check_band(band)
    n = band.n_states
    T = np.full((n, n), band.floor / n)
    valid = band.src != _NO_SOURCE
    jj, rr = np.nonzero(valid)
    T[rr, band.src[jj, rr]] = np.exp(band.log_weight[jj, rr])
    return T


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
    _ff_run(ev, pr, use_prior, band.weight, band.ext_src, band.tiles, band.floor / n,
            bool(keep_posterior), path, pmax, conf, post, _use_threads(band, threads))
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
    log_prob = _viterbi_run(le, lp, use_prior, band.log_weight, band.src, band.ext_src,
                            band.tiles, log_floor, bp, jump, path, _use_threads(band, threads))
    return path, float(log_prob)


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
        _evidence_kernel(d, self._kind, self._eps, self._tau, False, e)
        e_col = np.ascontiguousarray(e[:, 0])
        if self.n_frames == 0:
            arg, _, conf = _ff_finish(np.ones(n), 0.0, e_col, self._p)
        else:
            b = self.band
            _band_matvec(b.weight, b.ext_src, b.tiles, self._p, self._ext, self._pred, False)
            arg, _, conf = _ff_finish(self._pred, b.floor / n, e_col, self._p)
        self.n_frames += 1
        return int(arg), float(conf)
