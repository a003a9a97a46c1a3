"""Small geometric and array rules the analysis uses in many places, each with one home.

Public API
----------
- :func:`angle_between` : the angle between vectors (two bones, a bone and an axis), degrees.
- :func:`true_runs` : the runs of True in a boolean mask, as ``[start, stop)`` pairs.

The quaternion sign rule (a rotation's sign made continuous along time) is
:func:`pipeline.rotations.continuous_sign`, beside the other rotation rules.
"""

from __future__ import annotations

import numpy as np

__all__ = ["angle_between", "true_runs"]


def angle_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between vectors, degrees in [0, 180].

    Parameters
    ----------
    u, v : ndarray [shape=(..., 3)]
        vectors of any length (broadcast against each other).

    Returns
    -------
    ndarray [shape=(...)]
        ``atan2(|u x v|, u . v)`` in degrees: exact near 0 and 180, where ``arccos`` of the
        normalised dot product loses half its digits.
    """
    cross = np.linalg.norm(np.cross(u, v), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(u * v, axis=-1)))


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True in ``mask`` (1-D), in order, as Python ints."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist(), strict=True))
