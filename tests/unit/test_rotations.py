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


def test_quat_angle_is_exact_near_zero_where_arccos_is_not(rng):
    from scipy.spatial.transform import Rotation

    for deg in (1e-7, 1e-4, 0.01, 1.0, 90.0, 179.9):
        q = Rotation.from_rotvec(np.radians(deg) * np.array([0.0, 0.6, 0.8])).as_quat()
        assert quat_angle(q, np.array([0.0, 0.0, 0.0, 1.0])) == pytest.approx(deg, rel=1e-9)
    a, b = Rotation.random(500, random_state=3).as_quat(), Rotation.random(500, random_state=4).as_quat()
    ref = np.degrees((Rotation.from_quat(b).inv() * Rotation.from_quat(a)).magnitude())
    np.testing.assert_allclose(quat_angle(a, b), ref, atol=1e-10)
    np.testing.assert_allclose(quat_angle(a, -a), 0.0, atol=1e-12)  # q and -q are one rotation


def test_multiply_and_relative_match_scipy(rng):
    from scipy.spatial.transform import Rotation

    from pipeline.rotations import quat_multiply, quat_relative

    a, b = Rotation.random(50, random_state=5), Rotation.random(50, random_state=6)
    np.testing.assert_allclose(
        quat_angle(quat_multiply(a.as_quat(), b.as_quat()), (a * b).as_quat()), 0.0, atol=1e-9
    )
    rel = quat_relative(a.as_quat(), b.as_quat())  # a^-1 b
    np.testing.assert_allclose(quat_angle(rel, (a.inv() * b).as_quat()), 0.0, atol=1e-9)


def test_mean_median_and_rest_rotation():
    from scipy.spatial.transform import Rotation

    from pipeline.rotations import mean_rotation, median_rotation, rest_rotation, smooth_quaternions

    base = Rotation.from_euler("ZYX", [30, 10, -20], degrees=True)
    jitter = Rotation.from_rotvec(np.radians(2.0) * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]))
    q = (base * jitter).as_quat()
    q[1] *= -1  # the sign of a quaternion must not matter
    assert quat_angle(mean_rotation(q), base.as_quat()) < 0.01
    outlier = np.vstack([np.repeat(base.as_quat()[None], 5, axis=0), Rotation.from_euler("X", [170], degrees=True).as_quat()])
    assert quat_angle(median_rotation(outlier), base.as_quat()) < 1e-9  # a glitch does not move the median
    assert quat_angle(mean_rotation(outlier), base.as_quat()) > 5
    # rest: frame 0 (a T-pose) is skipped, then the first half second counts
    t_pose = np.array([[0.0, 0.0, 0.0, 1.0]])
    series = np.vstack([Rotation.from_euler("X", [90], degrees=True).as_quat(), np.repeat(t_pose, 40, axis=0)])
    assert quat_angle(rest_rotation(series, fps=30.0), t_pose[0]) < 1e-9
    sm = smooth_quaternions(np.vstack([q, -q]), 3)
    np.testing.assert_allclose(np.linalg.norm(sm, axis=-1), 1.0)


def _relative_numpy(ref, quat):
    """The slow obvious reference: conj(ref) quat by quat_multiply's NumPy expressions."""
    from pipeline.rotations import quat_conjugate, quat_multiply

    return quat_multiply(quat_conjugate(ref), np.asarray(quat, dtype=np.float64))


def _angle_numpy(q1, q2):
    r = _relative_numpy(q2, q1)
    return np.degrees(2.0 * np.arctan2(np.sqrt(np.sum(r[..., :3] ** 2, axis=-1)), np.abs(r[..., 3])))


@pytest.mark.parametrize("shapes", [((300, 17, 4), (1, 17, 4)), ((299, 17, 4), (299, 17, 4)), ((4,), (4,)),
                                    ((4,), (50, 4)), ((0, 3, 4), (1, 3, 4)), ((7, 1, 4), (1, 5, 4))])  # fmt: skip
def test_relative_and_angle_are_the_numpy_formula_bit_for_bit(shapes, rng):
    """quat_relative and quat_angle run compiled (the segmentation calls them by the thousand a
    session) and give the NumPy formula's bits, broadcasting as it does: random rotations, exact
    copies (angle 0), q against -q and non-unit inputs."""
    from pipeline.rotations import quat_relative

    a = rng.normal(size=shapes[0])
    b = rng.normal(size=shapes[1])
    if shapes[0] == shapes[1] and a.size:
        b[::3] = a[::3]
        b[1::3] = -a[1::3]
    for x, y in ((a, b), (b, a)):
        got, want = quat_relative(x, y), _relative_numpy(x, y)
        assert got.shape == want.shape and got.tobytes() == want.tobytes()
        got, want = quat_angle(x, y), _angle_numpy(x, y)
        assert np.shape(got) == np.shape(want) and np.asarray(got).tobytes() == np.asarray(want).tobytes()
    with pytest.raises(ParameterError, match="last axis must be 4"):
        quat_angle(np.zeros((3, 3)), np.zeros((3, 4)))


@pytest.mark.parametrize("order", [*sorted(EULER_ORDERS), "X", "Z", "YX", "ZX"])
def test_equals_scipy_from_euler_sign_and_all(order, rng):
    from scipy.spatial.transform import Rotation

    angles = rng.uniform(-360, 360, size=(7, 11, len(order)))
    want = Rotation.from_euler(order, angles.reshape(-1, len(order)), degrees=True).as_quat().reshape(7, 11, 4)
    np.testing.assert_allclose(euler_to_quat(angles, order), want, rtol=0, atol=1e-15)


def test_rotvec_equals_scipy_and_the_axis_angle_formula(rng):
    """quat_rotvec is scipy's as_rotvec without its per-call cost: the same numbers, the signs
    it picks where w is 0 and the Taylor series near identity included; and it is axis times
    angle (the slow obvious reference) where the angle is defined. Bit for bit against scipy
    1.16 and the special cases of 1.17, which orders its arithmetic otherwise (1 ulp apart on
    8% of random quaternions): the analysis runs our formula, whatever scipy is installed."""
    from scipy.spatial.transform import Rotation

    from pipeline.rotations import quat_rotvec

    q = rng.normal(size=(6000, 4)) * rng.uniform(0.5, 2.0, size=(6000, 1))  # not unit: normalised as scipy does
    q[:50] = [0.0, 0.0, 0.0, 1.0]
    q[50:100, :3] = rng.normal(size=(50, 3)) * 1e-6  # below the series' 1e-3 rad
    q[50:100, 3] = -1.0
    q[100:150, 3] = 0.0  # half turns: the sign of x decides
    q[150:200, [0, 3]] = 0.0  # ... then y
    q[200:250, [0, 1, 3]] = 0.0  # ... then z
    got = quat_rotvec(q.reshape(-1, 6, 4)).reshape(-1, 3)
    want = Rotation.from_quat(q).as_rotvec()
    assert np.array_equal(got[:250], want[:250])  # identity, the series, the half turns' signs
    assert np.array_equal(np.sign(got), np.sign(want))
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-15)
    u = q / np.linalg.norm(q, axis=1, keepdims=True)
    u = np.where(u[:, 3:] < 0, -u, u)
    angle = 2 * np.arccos(np.clip(u[:, 3], -1, 1))
    ok = (angle > 1e-3) & (u[:, 3] > 0)  # a half turn's axis has either sign
    axis = u[ok, :3] / np.linalg.norm(u[ok, :3], axis=1, keepdims=True)
    assert np.allclose(got[ok], axis * angle[ok, None], atol=1e-9)
    assert np.all(np.linalg.norm(got, axis=1) <= np.pi + 1e-12)
    with pytest.raises(ParameterError, match="last axis must be 4"):
        quat_rotvec(np.zeros((3, 3)))
