"""Euler angles <-> unit quaternions for any intrinsic rotation order.

Public API
----------
- :func:`euler_to_quat` : BVH Euler angles (degrees, intrinsic, written order) to quaternions.
- :func:`quat_to_euler` : the inverse, for a given order.
- :func:`quat_angle` : geodesic angle between two rotations, degrees (the one the package uses).
- :func:`quat_multiply`, :func:`quat_conjugate`, :func:`quat_relative` : quaternion algebra.
- :func:`mean_rotation`, :func:`median_rotation`, :func:`rest_rotation` : reference poses.
- :func:`smooth_quaternions` : a centred moving average over time, sign-continuous.
- :func:`continuous_sign` : each frame's sign chosen so consecutive frames share a hemisphere.
- :data:`EULER_ORDERS` : the six Tait-Bryan orders.

BVH rotation channels are intrinsic rotations in the written order, so ``"ZYX"`` means
``R = Rz @ Ry @ Rx``: scipy's uppercase order string. Quaternions are scalar-last ``(x, y, z, w)``
and time is axis 0 of every per-frame array.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from pipeline.errors import ParameterError

__all__ = [
    "EULER_ORDERS",
    "euler_to_quat",
    "quat_to_euler",
    "quat_angle",
    "quat_multiply",
    "quat_conjugate",
    "quat_relative",
    "quat_rotvec",
    "mean_rotation",
    "median_rotation",
    "rest_rotation",
    "smooth_quaternions",
    "continuous_sign",
]

EULER_ORDERS = frozenset({"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"})


def _check_order(order: str) -> str:
    if not order or any(c not in "XYZ" for c in order) or len(order) > 3:
        raise ParameterError(f"order={order!r}, must be 1 to 3 of the letters X, Y, Z")
    return order


def euler_to_quat(angles: np.ndarray, order: str) -> np.ndarray:
    """Convert Euler angles to unit quaternions.

    Parameters
    ----------
    angles : ndarray [shape=(..., len(order))], degrees
        Intrinsic rotations about the axes of ``order``, in that order.
    order : str
        Axes as written in the BVH CHANNELS line, e.g. ``"ZYX"``.

    Returns
    -------
    quat : ndarray [shape=(..., 4)], scalar-last
    """
    order = _check_order(order)
    angles = np.asarray(angles, dtype=np.float64)
    if angles.shape[-1] != len(order):
        raise ParameterError(f"angles.shape={angles.shape}, last axis must be {len(order)} for order {order!r}")
    # the product of the axis rotations, first axis outermost (intrinsic): the arithmetic
    # scipy's Rotation.from_euler does, without its per-call overhead (10x faster on 95,000)
    half = np.radians(angles) / 2.0
    q = None
    for k, axis in enumerate(order):
        step = np.zeros(angles.shape[:-1] + (4,))
        step[..., "XYZ".index(axis)] = np.sin(half[..., k])
        step[..., 3] = np.cos(half[..., k])
        q = step if q is None else quat_multiply(q, step)
    return q


def quat_to_euler(quat: np.ndarray, order: str) -> np.ndarray:
    """Convert scalar-last unit quaternions to intrinsic Euler angles (degrees) in ``order``."""
    order = _check_order(order)
    if len(order) != 3:
        raise ParameterError(f"order={order!r}, quat_to_euler needs three axes")
    quat = np.asarray(quat, dtype=np.float64)
    if quat.shape[-1] != 4:
        raise ParameterError(f"quat.shape={quat.shape}, last axis must be 4")
    e = Rotation.from_quat(quat.reshape(-1, 4)).as_euler(order, degrees=True)
    return e.reshape(quat.shape[:-1] + (3,))


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotations ``q1`` and ``q2`` (``[..., 4]``, broadcast), degrees in
    [0, 180].

    The angle of ``conj(q2) q1`` as ``2 atan2(|v|, |w|)``: exact near 0, where
    ``2 arccos(|q1 . q2|)`` loses half its digits (an angle of 1e-4 degrees comes out as ~0.03).
    ``q`` and ``-q`` are one rotation. The product and ``|v|`` are one compiled pass, the
    operations of :func:`quat_relative` in its order (the same bits as the NumPy formula, tested).
    """
    ref, quat, shape = _broadcast_rows(q2, q1)
    v = np.empty(ref.shape[0])
    w = np.empty(ref.shape[0])
    _relative_vw(ref, quat, v, w)
    return np.degrees(2.0 * np.arctan2(v, w)).reshape(shape[:-1])[()]


def quat_rotvec(quat: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis times angle, radians, angle in [0, pi]) of quaternions
    ``[..., 4]`` (scalar-last, normalised here): what ``Rotation.from_quat(q).as_rotvec()``
    gives, by its formula (``q`` of scipy's sign; ``2 atan2(|v|, w) / sin(angle / 2)`` times
    ``v``, the Taylor series below 1e-3 rad), without its per-call cost (about four times faster on a
    span's joints, which the segmentation prices by the hundred)."""
    q = np.asarray(quat, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ParameterError(f"quat.shape={q.shape}, last axis must be 4")
    q = q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    # the sign scipy picks: w > 0, else the first non-zero of x, y, z positive
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    flip = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    q = np.where(flip[..., None], -q, q)
    v = q[..., :3]
    angle = 2.0 * np.arctan2(np.sqrt(np.sum(v * v, axis=-1, keepdims=True)), q[..., 3:])
    small = angle <= 1e-3
    a2 = angle * angle
    scale = np.where(small, 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0, angle / (np.sin(angle / 2.0) + small))
    return scale * v


def quat_conjugate(quat: np.ndarray) -> np.ndarray:
    """The inverse of unit quaternions ``[..., 4]`` (scalar-last)."""
    q = np.array(quat, dtype=np.float64, copy=True)
    q[..., :3] *= -1.0
    return q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of scalar-last quaternions, broadcast: rotation ``b`` then ``a``."""
    x1, y1, z1, w1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    x2, y2, z2, w2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def quat_relative(ref: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``conj(ref) quat`` (scalar-last), broadcast over frames: rotation relative to ``ref``.

    :func:`quat_multiply` of :func:`quat_conjugate` in one compiled pass, the same operations in
    the same order (the same bits, tested), without its temporaries: the segmentation takes
    hundreds a session."""
    ref, quat, shape = _broadcast_rows(ref, quat)
    out = np.empty((ref.shape[0], 4))
    _relative(ref, quat, out)
    return out.reshape(shape)


def _broadcast_rows(a, b) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """``a`` and ``b`` (float64 ``[..., 4]``) broadcast to one shape, as contiguous ``[n, 4]``
    rows, and that shape."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
        raise ParameterError(f"quaternion shapes {a.shape} and {b.shape}: the last axis must be 4")
    shape = np.broadcast_shapes(a.shape, b.shape)
    a, b = (np.ascontiguousarray(np.broadcast_to(x, shape)).reshape(-1, 4) for x in (a, b))
    return a, b, shape


@njit(cache=True, nogil=True)
def _product_conj(ref, quat, i):
    """Components of ``conj(ref[i]) quat[i]``: :func:`quat_multiply`'s expressions, term by term."""
    x1, y1, z1, w1 = -ref[i, 0], -ref[i, 1], -ref[i, 2], ref[i, 3]
    x2, y2, z2, w2 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
    return (
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    )


@njit(cache=True, nogil=True)
def _relative(ref, quat, out):
    for i in range(ref.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _product_conj(ref, quat, i)


@njit(cache=True, nogil=True)
def _relative_vw(ref, quat, v, w):
    """``|v|`` (summed x, y, z in that order, as NumPy's sum over the last axis) and ``|w|`` of
    ``conj(ref) quat``, row by row."""
    for i in range(ref.shape[0]):
        x, y, z, s = _product_conj(ref, quat, i)
        v[i] = np.sqrt(x * x + y * y + z * z)
        w[i] = abs(s)


def _sign_aligned(quat: np.ndarray) -> np.ndarray:
    """``quat [n, ..., 4]`` with each entry's sign chosen to agree with the middle frame's."""
    ref = quat[quat.shape[0] // 2]
    sign = np.sign(np.sum(quat * ref, axis=-1, keepdims=True))
    sign[sign == 0] = 1
    return quat * sign


def _normalised(q: np.ndarray) -> np.ndarray:
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def mean_rotation(quat: np.ndarray) -> np.ndarray:
    """Mean rotation over axis 0 of ``quat [n_frames, ..., 4]``: the sign-aligned, renormalised
    component-wise mean (the chordal mean: close to the geodesic mean for the spread of one
    joint's poses)."""
    return _normalised(_sign_aligned(np.asarray(quat, dtype=np.float64)).mean(axis=0))


def median_rotation(quat: np.ndarray) -> np.ndarray:
    """Like :func:`mean_rotation` with the component-wise median: a pose held most of the time
    wins over a few frames far from it."""
    return _normalised(np.median(_sign_aligned(np.asarray(quat, dtype=np.float64)), axis=0))


def rest_rotation(quat: np.ndarray, fps: float, *, seconds: float = 0.5) -> np.ndarray:
    """Reference pose: the mean rotation over the first ``seconds`` of ``quat [n_frames, ..., 4]``
    (frame 0 skipped when there are more than two: CMU takes start with a T-pose)."""
    n = quat.shape[0]
    lo = 1 if n > 2 else 0
    hi = min(n, lo + max(1, int(round(seconds * fps))))
    return mean_rotation(quat[lo:hi])


def continuous_sign(quat: np.ndarray) -> np.ndarray:
    """``quat [n_frames, ..., 4]`` (a copy, float64) with each frame's sign chosen so that
    consecutive frames lie in the same hemisphere (``q_t . q_{t-1} >= 0``): ``q`` and ``-q`` are
    one rotation, but a filter along time must not average them into zero."""
    q = np.array(quat, dtype=np.float64, copy=True)
    if q.shape[0] < 2:
        return q
    flip = np.sum(q[1:] * q[:-1], axis=-1) < 0
    q[1:] *= np.where(np.cumsum(flip, axis=0) % 2 == 1, -1.0, 1.0)[..., None]
    return q


def smooth_quaternions(quat: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of ``n`` frames over axis 0, sign-continuous, renormalised."""
    if n <= 1 or quat.shape[0] < 2:
        return quat
    from scipy.ndimage import uniform_filter1d

    q = uniform_filter1d(continuous_sign(quat), size=n, axis=0, mode="nearest")
    return _normalised(q)
