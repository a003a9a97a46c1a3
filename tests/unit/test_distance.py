"""Difference matrices: numba kernels against their dense NumPy twins, and the acos bound."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.distance import (
    ACOS_MAX_ERROR_RAD,
    acos_approx,
    difference_euler,
    difference_quaternion,
)
from pipeline.errors import ParameterError
from tests.unit.reference import difference_euler_ref, difference_quaternion_ref


def _angles(rng, n, j):
    return rng.uniform(-180, 180, size=(n, j, 3))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("wrap", [False, True])
def test_euler_matches_reference(rng, dtype, wrap):
    a, b = _angles(rng, 23, 5), _angles(rng, 17, 5)
    w = rng.uniform(0, 2, size=5)
    D = difference_euler(a, b, weights=w, wrap=wrap, dtype=dtype)
    assert D.shape == (23, 17) and D.dtype == dtype
    tol = 1e-3 if dtype == np.float32 else 1e-9
    np.testing.assert_allclose(D, difference_euler_ref(a, b, w, wrap), rtol=tol / 10, atol=tol)


def test_euler_wrap_closes_the_seam():
    a = np.array([[[179.0, 0.0, 0.0]]])
    b = np.array([[[-179.0, 0.0, 0.0]]])
    assert difference_euler(a, b, dtype=np.float64)[0, 0] == pytest.approx(358.0)
    assert difference_euler(a, b, wrap=True, dtype=np.float64)[0, 0] == pytest.approx(2.0)


def test_euler_identity_diagonal(rng):
    a = _angles(rng, 12, 4)
    D = difference_euler(a, a)
    assert np.all(np.diag(D) == 0)
    np.testing.assert_allclose(D, D.T, atol=1e-3)


def test_quaternion_matches_reference(rng):
    a = rng.normal(size=(19, 6, 4))
    b = rng.normal(size=(13, 6, 4))
    w = rng.uniform(0, 2, size=6)
    D = difference_quaternion(a, b, weights=w, dtype=np.float64)
    np.testing.assert_allclose(D, difference_quaternion_ref(a, b, w), atol=1e-4)


def test_quaternion_sign_and_known_angle():
    r1 = Rotation.from_euler("z", 10, degrees=True).as_quat()
    r2 = Rotation.from_euler("z", 60, degrees=True).as_quat()
    a = np.array([[r1, r1]])
    b = np.array([[r2, -r2]])  # -q is the same rotation
    D = difference_quaternion(a, b, dtype=np.float64)
    assert D[0, 0] == pytest.approx(100.0, abs=1e-5)


def test_quaternion_near_identity_is_accurate():
    q = Rotation.from_euler("x", np.array([0.0, 1e-3, 0.01, 0.1])[:, None], degrees=True).as_quat()
    D = difference_quaternion(q[:1, None, :], q[:, None, :], dtype=np.float64)
    np.testing.assert_allclose(D[0], [0.0, 1e-3, 0.01, 0.1], atol=1e-4)


def test_acos_error_bound_dense_grid():
    x = np.concatenate([
        np.linspace(-1, 1, 2_000_001),
        1 - np.logspace(-16, 0, 20_001),
        -1 + np.logspace(-16, 0, 20_001),
        np.linspace(-1e-6, 1e-6, 2001),
    ])
    err = np.abs(acos_approx(x) - np.arccos(x))
    assert err.max() <= ACOS_MAX_ERROR_RAD
    # doubled and in degrees, as used per joint: well under 1e-4 degrees
    assert np.degrees(2 * err.max()) < 1e-5
    assert acos_approx(1.0) == 0.0 or abs(acos_approx(1.0)) < 1e-12


def test_acos_rejects_out_of_range():
    with pytest.raises(ParameterError, match=r"within \[-1, 1\]"):
        acos_approx([1.5])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"weights": np.ones(3)}, r"weights shape"),
        ({"weights": np.array([1.0, -1.0, 1.0, 1.0])}, r"must be >= 0"),
        ({"weights": np.zeros(4)}, r"all zero"),
        ({"weights": np.array([1.0, np.nan, 1.0, 1.0])}, r"finite"),
        ({"dtype": np.int32}, r"dtype="),
    ],
)
def test_euler_bad_options(rng, kwargs, match):
    a, b = _angles(rng, 3, 4), _angles(rng, 2, 4)
    with pytest.raises(ParameterError, match=match):
        difference_euler(a, b, **kwargs)


def test_bad_shapes_and_values(rng):
    a, b = _angles(rng, 3, 4), _angles(rng, 2, 4)
    with pytest.raises(ParameterError, match=r"n_joints=4.*n_joints=5"):
        difference_euler(a, _angles(rng, 2, 5))
    with pytest.raises(ParameterError, match=r"template shape"):
        difference_euler(a[..., :2], b)
    bad = b.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ParameterError, match=r"exercise contains NaN"):
        difference_euler(a, bad)
    with pytest.raises(ParameterError, match=r"must be non-empty"):
        difference_euler(a[:0], b)
    with pytest.raises(ParameterError, match=r"exercise shape"):
        difference_quaternion(rng.normal(size=(3, 4, 4)), b)
    with pytest.raises(ParameterError, match=r"zero-norm"):
        difference_quaternion(np.zeros((3, 4, 4)), rng.normal(size=(2, 4, 4)))
