"""The banded Gaussian transition of the paper's HMM (eq. 10), never stored dense.

Public API
----------
- :class:`GaussianBand`, :func:`transition_gaussian` : the band, with a uniform floor, cyclic
  segments, a concatenated-library segmentation and two edge modes (the conventions:
  :mod:`pipeline.hmm`).
- :func:`transition_dense` : the band as the dense ``N x N`` matrix, for references and small
  cases only.
- :data:`EDGE_MODES`.

:func:`transition_gaussian` is three steps: its arguments checked (:func:`_arguments`), the band
maths (:func:`_band`: each target state's sources and weights, edges and short cyclic segments
included) and the layout the kernels of :mod:`pipeline._hmm_kernels` read (:func:`_tiles`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline._hmm_kernels import _MONOTONE, _NO_SOURCE, _UNIFORM
from pipeline.errors import ParameterError

__all__ = ["EDGE_MODES", "GaussianBand", "transition_dense", "transition_gaussian"]

#: Edge handling of :func:`transition_gaussian`.
EDGE_MODES = frozenset({"renormalize", "leak"})
#: Dropped Gaussian mass at the default band radius, relative: exp(-62) ~ 1.2e-27.
_TAIL_EXPONENT = 62.0
#: Target rows per tile of the kernels' layout.
_TILE = 512


def _check_positive(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}={value!r}, must be a finite number > 0") from None
    if not (math.isfinite(v) and v > 0):
        raise ParameterError(f"{name}={value!r}, must be finite and > 0")
    return v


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
    n, sigma2, alpha_f, floor_f, radius_f, starts, cyc = _arguments(n_states, sigma2, alpha, floor, cyclic, edge,
                                                                    segments, radius)  # fmt: skip
    k_hi, width, src, log_w, weight = _band(n, sigma2, alpha_f, floor_f, edge, radius_f, starts, cyc)
    ext_src, tiles_arr = _tiles(n, k_hi, width, starts, cyc, log_w, weight)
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


def _arguments(n_states, sigma2, alpha, floor, cyclic, edge, segments, radius):
    """:func:`transition_gaussian`'s arguments checked: (n, sigma2, alpha, floor, radius,
    segment starts, cyclic flags)."""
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
    return n, sigma2, alpha_f, floor_f, radius_f, starts, cyc.astype(bool)


def _band(n, sigma2, alpha_f, floor_f, edge, radius_f, starts, cyc):
    """The band maths: per target state and slot its source, log weight (floor included) and
    band weight; (k_hi, width, src, log_w, weight)."""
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
    return k_hi, width, src, log_w, weight


def _tiles(n, k_hi, width, starts, cyc, log_w, weight):
    """The kernels' layout: the extended source buffer (per segment the virtual sources
    ``a - k_hi .. b - 1 - k_lo``) and the tiles of target rows with their flags."""
    k_lo = k_hi - width + 1
    ends = np.append(starts[1:], n)
    lengths = ends - starts
    n_seg = starts.size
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
    return ext_src, tiles_arr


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
