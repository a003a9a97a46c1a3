"""Euler angles <-> unit quaternions for any intrinsic rotation order.

Public API
----------
- :func:`euler_to_quat` : BVH Euler angles (degrees, intrinsic, written order) to quaternions.
- :func:`quat_to_euler` : the inverse, for a given order.
- :func:`quat_angle` : geodesic angle between two rotations, degrees.
- :data:`EULER_ORDERS` : the six Tait-Bryan orders.

BVH rotation channels are intrinsic rotations in the written order, so ``"ZYX"`` means
``R = Rz @ Ry @ Rx``: scipy's uppercase order string. Quaternions are scalar-last ``(x, y, z, w)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.errors import ParameterError

__all__ = ["EULER_ORDERS", "euler_to_quat", "quat_to_euler", "quat_angle"]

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
    flat = angles.reshape(-1, len(order))
    q = Rotation.from_euler(order, flat, degrees=True).as_quat()
    return q.reshape(angles.shape[:-1] + (4,))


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
    """Geodesic angle between rotations ``q1`` and ``q2`` (``[..., 4]``), degrees in [0, 180]."""
    d = np.abs(np.sum(np.asarray(q1) * np.asarray(q2), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))
