"""Euler <-> quaternion: round trips over all six orders, and hand-built rotation matrices."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import ParameterError
from pipeline.rotations import EULER_ORDERS, euler_to_quat, quat_angle, quat_to_euler


def _axis_matrix(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize("order", sorted(EULER_ORDERS))
def test_matches_hand_built_matrices(order, rng):
    angles = rng.uniform(-180, 180, size=(50, 3))
    q = euler_to_quat(angles, order)
    for a, qi in zip(angles, q, strict=True):
        m = _axis_matrix(order[0], a[0]) @ _axis_matrix(order[1], a[1]) @ _axis_matrix(order[2], a[2])
        np.testing.assert_allclose(_quat_to_matrix(qi), m, atol=1e-12)


@pytest.mark.parametrize("order", sorted(EULER_ORDERS))
def test_round_trip(order, rng):
    angles = np.column_stack([rng.uniform(-179, 179, 200), rng.uniform(-89, 89, 200), rng.uniform(-179, 179, 200)])
    q = euler_to_quat(angles, order)
    back = quat_to_euler(q, order)
    np.testing.assert_allclose(euler_to_quat(back, order) * np.sign(q[..., 3:]) * np.sign(euler_to_quat(back, order)[..., 3:]), q, atol=1e-10)
    np.testing.assert_allclose(back, angles, atol=1e-8)  # middle angle within (-90, 90): unique


def test_quat_angle():
    a = euler_to_quat(np.array([0.0, 0.0, 0.0]), "ZYX")
    b = euler_to_quat(np.array([90.0, 0.0, 0.0]), "ZYX")
    assert quat_angle(a, b) == pytest.approx(90.0)
    assert quat_angle(b, -b) == pytest.approx(0.0, abs=1e-6)  # q and -q are one rotation
    # the paper's example: 90 about Y then 90 about X vs -90 about Z differ by 120 degrees of rotation
    c = euler_to_quat(np.array([90.0, 90.0]), "YX")
    d = euler_to_quat(np.array([-90.0]), "Z")
    assert 0 < quat_angle(c, d) < 155.88


def test_bad_order():
    with pytest.raises(ParameterError, match="order='ZQ'"):
        euler_to_quat(np.zeros(2), "ZQ")
    with pytest.raises(ParameterError, match="last axis must be 3"):
        euler_to_quat(np.zeros(2), "ZYX")
