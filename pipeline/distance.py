"""Frame difference matrices between a template and an exercise (paper section 5.2.2).

A difference matrix ``D`` has shape ``(n_states, n_frames)``: template frames
(the HMM states) are rows, exercise frames are columns, as in the paper.
Entry ``D[n, t]`` is the weighted sum over joints of a per-joint difference
between template frame ``n`` and exercise frame ``t`` (paper eq. 2 and 7).

Public API
----------
difference_euler
    Per-joint 2-norm of the Euler angle difference (eq. 3), degrees.
difference_quaternion
    Per-joint geodesic angle ``2 * arccos(|q1 . q2|)`` (eq. 6 without the sign
    ambiguity), degrees.
difference_band
    The same differences only for a window of template frames per exercise frame
    (``lo[t] .. lo[t] + width - 1``): a band of ``D`` around a path, or ``D`` along it
    (``width=1``), without the whole matrix. Bit for bit the entries of
    :func:`difference_quaternion` (the same float64 arithmetic per cell); Euler within float
    rounding (that kernel is ``fastmath``).
acos_approx
    The vectorisable arccos used by :func:`difference_quaternion`, exposed so
    its error bound can be checked.

Time is axis 0 of every per-frame input. Quaternions are scalar-last
``(x, y, z, w)`` like :mod:`scipy.spatial.transform`.

Performance
-----------
The kernels are numba, parallel over template rows, with the exercise stored
joint-major (``[n_joints, 3 or 4, n_frames]``) so that the inner loop over
exercise frames is contiguous and vectorises. ``arccos`` from libm is scalar
and would dominate the quaternion matrix, so :func:`acos_approx` uses the
Abramowitz & Stegun 4.4.46 form ``acos(x) = sqrt(1 - x) * p7(x)`` on
``[0, 1]`` (absolute error <= 2e-8 rad, i.e. <= 2.3e-6 degrees on the doubled
angle), evaluated in float64.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from pipeline.errors import ParameterError
from pipeline.threads import serial_twin, threaded

__all__ = ["difference_euler", "difference_quaternion", "difference_band", "acos_approx", "ACOS_MAX_ERROR_RAD"]

#: Documented bound of :func:`acos_approx` on [-1, 1] (A&S 4.4.46 is 2e-8; we add float64 slack).
ACOS_MAX_ERROR_RAD = 3e-8

_DTYPES = frozenset({np.dtype(np.float32), np.dtype(np.float64)})

# Abramowitz & Stegun 4.4.46: acos(x) = sqrt(1 - x) * sum_k a_k x^k + e, |e| <= 2e-8, 0 <= x <= 1.
_A0 = 1.5707963050
_A1 = -0.2145988016
_A2 = 0.0889789874
_A3 = -0.0501743046
_A4 = 0.0308918810
_A5 = -0.0170881256
_A6 = 0.0066700901
_A7 = -0.0012624911
_RAD2DEG = 180.0 / np.pi


@njit(cache=True, nogil=True, inline="always")
def _acos01(x):
    """arccos on [0, 1] (A&S 4.4.46); branch-free so the caller's loop vectorises."""
    p = _A7
    p = p * x + _A6
    p = p * x + _A5
    p = p * x + _A4
    p = p * x + _A3
    p = p * x + _A2
    p = p * x + _A1
    p = p * x + _A0
    return np.sqrt(1.0 - x) * p


@njit(cache=True, nogil=True)
def _acos_approx_kernel(x, out):
    for i in range(x.shape[0]):
        v = x[i]
        a = _acos01(abs(v))
        out[i] = np.pi - a if v < 0.0 else a


def acos_approx(x):
    """Vectorisable arccos, absolute error <= ``ACOS_MAX_ERROR_RAD`` (3e-8 rad).

    Parameters
    ----------
    x : array_like, values in [-1, 1]
        Cosines; values outside are a :class:`ParameterError`.

    Returns
    -------
    ndarray [shape=x.shape], float64, radians
    """
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or (arr.size and (arr.min() < -1.0 or arr.max() > 1.0)):
        raise ParameterError("x must be finite and within [-1, 1]")
    flat = np.ascontiguousarray(arr).ravel()
    out = np.empty_like(flat)
    _acos_approx_kernel(flat, out)
    return out.reshape(arr.shape)


@njit(cache=True, nogil=True, parallel=True, fastmath=True)
def _euler_kernel(tmpl, ex_t, weights, wrap, out):
    """tmpl [N, J, 3], ex_t [J, 3, T] (joint-major, frames contiguous), out [N, T]."""
    n_states = tmpl.shape[0]
    n_joints = tmpl.shape[1]
    n_frames = ex_t.shape[2]
    for n in prange(n_states):
        row = out[n]
        for t in range(n_frames):
            row[t] = 0.0
        for j in range(n_joints):
            w = weights[j]
            if w == 0.0:
                continue
            a0 = tmpl[n, j, 0]
            a1 = tmpl[n, j, 1]
            a2 = tmpl[n, j, 2]
            e0 = ex_t[j, 0]
            e1 = ex_t[j, 1]
            e2 = ex_t[j, 2]
            if wrap:
                for t in range(n_frames):
                    d0 = a0 - e0[t]
                    d1 = a1 - e1[t]
                    d2 = a2 - e2[t]
                    d0 = d0 - 360.0 * np.floor((d0 + 180.0) * (1.0 / 360.0))
                    d1 = d1 - 360.0 * np.floor((d1 + 180.0) * (1.0 / 360.0))
                    d2 = d2 - 360.0 * np.floor((d2 + 180.0) * (1.0 / 360.0))
                    row[t] += w * np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            else:
                for t in range(n_frames):
                    d0 = a0 - e0[t]
                    d1 = a1 - e1[t]
                    d2 = a2 - e2[t]
                    row[t] += w * np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True, nogil=True, parallel=True)
def _quaternion_kernel(tmpl, ex_t, weights, out):
    """tmpl [N, J, 4] float64, ex_t [J, 4, T] float64, out [N, T]; degrees.

    No fastmath: the dot product near |dot| = 1 must not be reassociated
    into a worse cancellation; the loop still vectorises (min/abs/sqrt/FMA).
    """
    n_states = tmpl.shape[0]
    n_joints = tmpl.shape[1]
    n_frames = ex_t.shape[2]
    scale = 2.0 * _RAD2DEG
    for n in prange(n_states):
        acc = np.zeros(n_frames, dtype=np.float64)
        for j in range(n_joints):
            w = weights[j] * scale
            if w == 0.0:
                continue
            x = tmpl[n, j, 0]
            y = tmpl[n, j, 1]
            z = tmpl[n, j, 2]
            s = tmpl[n, j, 3]
            ex = ex_t[j, 0]
            ey = ex_t[j, 1]
            ez = ex_t[j, 2]
            es = ex_t[j, 3]
            for t in range(n_frames):
                d = abs(x * ex[t] + y * ey[t] + z * ez[t] + s * es[t])
                d = min(d, 1.0)
                acc[t] += w * _acos01(d)
        row = out[n]
        for t in range(n_frames):
            row[t] = acc[t]


serial_twin(_quaternion_kernel)  # what threaded() calls on one thread


def _check_dtype(dtype):
    dt = np.dtype(dtype)
    if dt not in _DTYPES:
        raise ParameterError(f"dtype={dtype!r}, must be float32 or float64")
    return dt


def _check_weights(weights, n_joints):
    if weights is None:
        return np.ones(n_joints, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n_joints,):
        raise ParameterError(f"weights shape={w.shape!r}, must be ({n_joints},) (one per joint)")
    if not np.all(np.isfinite(w)):
        raise ParameterError("weights must be finite")
    if np.any(w < 0):
        raise ParameterError(f"weights min={w.min()!r}, must be >= 0")
    if not np.any(w > 0):
        raise ParameterError("weights are all zero, at least one must be > 0")
    return np.ascontiguousarray(w)


def _check_pair(template, exercise, width, what):
    t = np.asarray(template)
    e = np.asarray(exercise)
    for name, a, axis0 in (("template", t, "n_states"), ("exercise", e, "n_frames")):
        if a.ndim != 3 or a.shape[2] != width:
            raise ParameterError(
                f"{name} shape={a.shape!r}, must be ({axis0}, n_joints, {width}) {what}"
            )
        if a.shape[0] == 0 or a.shape[1] == 0:
            raise ParameterError(f"{name} shape={a.shape!r}, must be non-empty")
        if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
            raise ParameterError(f"{name} dtype={a.dtype!r}, must be real")
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"{name} contains NaN or inf, must be finite")
    if t.shape[1] != e.shape[1]:
        raise ParameterError(
            f"template n_joints={t.shape[1]!r}, exercise n_joints={e.shape[1]!r}, must be equal"
        )
    return t, e


def difference_euler(template, exercise, *, weights=None, wrap=False, dtype=np.float32):
    """Euler angle difference matrix (paper eq. 3 and 7).

    ``D[n, t] = sum_j w_j * || template[n, j] - exercise[t, j] ||_2``.

    Parameters
    ----------
    template : ndarray [shape=(n_states, n_joints, 3)], degrees
        Template Euler angles, the same joints in the same order and the same
        channel order as ``exercise``. Must be finite.
    exercise : ndarray [shape=(n_frames, n_joints, 3)], degrees
        Exercise Euler angles. Must be finite.
    weights : ndarray [shape=(n_joints,)], optional
        Per-joint weights (eq. 7), finite, >= 0, not all zero. Default all ones.
    wrap : bool
        If True, each component difference is wrapped into [-180, 180) before
        the norm (the paper does not wrap).
    dtype : float32 or float64
        Computation and output dtype.

    Returns
    -------
    D : ndarray [shape=(n_states, n_frames)], ``dtype``, degrees
    """
    dt = _check_dtype(dtype)
    t, e = _check_pair(template, exercise, 3, "Euler angles in degrees")
    w = _check_weights(weights, t.shape[1]).astype(dt)
    tmpl = np.ascontiguousarray(t, dtype=dt)
    ex_t = np.ascontiguousarray(np.transpose(np.asarray(e, dtype=dt), (1, 2, 0)))
    out = np.empty((tmpl.shape[0], ex_t.shape[2]), dtype=dt)
    _euler_kernel(tmpl, ex_t, w, bool(wrap), out)
    return out


def _unit(q, name):
    q = np.asarray(q, dtype=np.float64)
    norm = np.sqrt(np.einsum("...i,...i->...", q, q))
    if np.any(norm < 1e-12):
        raise ParameterError(f"{name} has a zero-norm quaternion, must be non-zero")
    return q / norm[..., None]


def difference_quaternion(template, exercise, *, weights=None, dtype=np.float32):
    """Quaternion geodesic difference matrix (paper eq. 6, sign ambiguity removed).

    ``D[n, t] = sum_j w_j * 2 * arccos(min(1, |q_n,j . q_t,j|))``, in degrees
    (0 to 180 per joint). Quaternions are normalised first.

    Parameters
    ----------
    template : ndarray [shape=(n_states, n_joints, 4)]
        Template joint rotations, scalar-last ``(x, y, z, w)``. Must be finite and non-zero.
    exercise : ndarray [shape=(n_frames, n_joints, 4)]
        Exercise joint rotations, scalar-last.
    weights : ndarray [shape=(n_joints,)], optional
        Per-joint weights, finite, >= 0, not all zero. Default all ones.
    dtype : float32 or float64
        Output dtype; the dot product, arccos and the sum are float64.

    Returns
    -------
    D : ndarray [shape=(n_states, n_frames)], ``dtype``, degrees

    Notes
    -----
    arccos is :func:`acos_approx`'s polynomial (error <= 3e-8 rad, so <= 3.5e-6
    degrees per joint before weighting).
    """
    dt = _check_dtype(dtype)
    t, e = _check_pair(template, exercise, 4, "scalar-last quaternions")
    w = _check_weights(weights, t.shape[1])
    tmpl = np.ascontiguousarray(_unit(t, "template"))
    ex_t = np.ascontiguousarray(np.transpose(_unit(e, "exercise"), (1, 2, 0)))
    out = np.empty((tmpl.shape[0], ex_t.shape[2]), dtype=dt)
    threaded(_quaternion_kernel)(tmpl, ex_t, w, out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _quaternion_band_kernel(tmpl_t, ex, weights, lo, out):
    """tmpl_t [J, 4, N] (joint-major, states contiguous), ex [T, J, 4] (unit, float64), lo [T],
    out [T, W]: the cells of :func:`_quaternion_kernel` at (lo[t] + k, t), with its arithmetic
    (the same products summed in the same order, float64, no fastmath)."""
    n_frames = ex.shape[0]
    n_joints = ex.shape[1]
    width = out.shape[1]
    scale = 2.0 * _RAD2DEG
    for t in prange(n_frames):
        acc = np.zeros(width)
        a = lo[t]
        for j in range(n_joints):
            w = weights[j] * scale
            if w == 0.0:
                continue
            e0 = ex[t, j, 0]
            e1 = ex[t, j, 1]
            e2 = ex[t, j, 2]
            e3 = ex[t, j, 3]
            x = tmpl_t[j, 0, a: a + width]
            y = tmpl_t[j, 1, a: a + width]
            z = tmpl_t[j, 2, a: a + width]
            s = tmpl_t[j, 3, a: a + width]
            for k in range(width):
                d = abs(x[k] * e0 + y[k] * e1 + z[k] * e2 + s[k] * e3)
                d = min(d, 1.0)
                acc[k] += w * _acos01(d)
        o = out[t]
        for k in range(width):
            o[k] = acc[k]


serial_twin(_quaternion_band_kernel)  # what threaded() calls on one thread


@njit(cache=True, nogil=True, parallel=True, fastmath=True)
def _euler_band_kernel(tmpl, ex, weights, lo, out):
    """tmpl [N, J, 3], ex [T, J, 3], lo [T], out [T, W]: the cells of :func:`_euler_kernel`
    (no wrap) at (lo[t] + k, t), in the output dtype."""
    n_frames = ex.shape[0]
    n_joints = ex.shape[1]
    width = out.shape[1]
    for t in prange(n_frames):
        for k in range(width):
            n = lo[t] + k
            out[t, k] = 0.0
            for j in range(n_joints):
                w = weights[j]
                if w == 0.0:
                    continue
                d0 = tmpl[n, j, 0] - ex[t, j, 0]
                d1 = tmpl[n, j, 1] - ex[t, j, 1]
                d2 = tmpl[n, j, 2] - ex[t, j, 2]
                out[t, k] += w * np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


def difference_band(template, exercise, lo, width, *, distance="quaternion", weights=None, dtype=np.float32):
    """Difference of template frames ``lo[t] .. lo[t] + width - 1`` to each exercise frame ``t``.

    Parameters
    ----------
    template : ndarray [shape=(n_states, n_joints, 4 or 3)]
        Scalar-last quaternions (``distance="quaternion"``) or Euler angles in degrees
        (``"euler"``, as :func:`difference_euler` without wrap).
    exercise : ndarray [shape=(n_frames, n_joints, 4 or 3)]
    lo : ndarray [shape=(n_frames,)], int, template frames
        First template frame of each exercise frame's window; ``0 <= lo[t]`` and
        ``lo[t] + width <= n_states``.
    width : int >= 1, template frames
    distance : {"quaternion", "euler"}
    weights : ndarray [shape=(n_joints,)], optional
    dtype : float32 or float64

    Returns
    -------
    ndarray [shape=(n_frames, width)], ``dtype``, degrees
        ``out[t, k] = D[lo[t] + k, t]`` of :func:`difference_quaternion` /
        :func:`difference_euler` (time on axis 0, as every per-frame array).
    """
    dt = _check_dtype(dtype)
    if distance not in ("quaternion", "euler"):
        raise ParameterError(f"distance={distance!r}, must be 'quaternion' or 'euler'")
    k = 4 if distance == "quaternion" else 3
    t, e = _check_pair(template, exercise, k, "scalar-last quaternions" if k == 4 else "Euler angles in degrees")
    w = _check_weights(weights, t.shape[1])
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or not 1 <= width <= t.shape[0]:
        raise ParameterError(f"width={width!r}, must be an int in [1, n_states={t.shape[0]}]")
    lo_a = np.asarray(lo)
    if lo_a.shape != (e.shape[0],) or not np.issubdtype(lo_a.dtype, np.integer):
        raise ParameterError(f"lo shape={lo_a.shape!r} dtype={lo_a.dtype}, must be ({e.shape[0]},) integers")
    if lo_a.size and (lo_a.min() < 0 or lo_a.max() + width > t.shape[0]):
        raise ParameterError(f"lo in [{lo_a.min()}, {lo_a.max()}] with width={width}, must keep lo + width <= n_states={t.shape[0]}")
    lo_a = np.ascontiguousarray(lo_a, dtype=np.int64)
    out = np.empty((e.shape[0], int(width)), dtype=dt)
    if k == 4:
        tmpl_t = np.ascontiguousarray(np.transpose(_unit(t, "template"), (1, 2, 0)))
        threaded(_quaternion_band_kernel)(tmpl_t, np.ascontiguousarray(_unit(e, "exercise")), w, lo_a, out)
    else:
        _euler_band_kernel(np.ascontiguousarray(t, dtype=dt), np.ascontiguousarray(e, dtype=dt), w.astype(dt), lo_a, out)
    return out
