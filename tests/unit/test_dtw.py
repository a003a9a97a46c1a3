"""DTW baseline against a slow reference and tslearn."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pipeline.dtw import dtw, dtw_cost
from pipeline.errors import ParameterError
from tests.unit.reference import dtw_ref

OPEN = list(itertools.product([False, True], [False, True]))


@pytest.mark.parametrize(("open_begin", "open_end"), OPEN)
def test_dtw_matches_reference(rng, open_begin, open_end):
    for n, m in [(1, 1), (1, 7), (9, 1), (23, 31), (40, 12)]:
        D = rng.uniform(0, 10, size=(n, m))
        path = dtw(D, open_begin=open_begin, open_end=open_end)
        cost = dtw_cost(D, open_begin=open_begin, open_end=open_end)
        path_ref, cost_ref = dtw_ref(D, open_begin, open_end)
        np.testing.assert_array_equal(path, path_ref)
        assert cost == pytest.approx(cost_ref, rel=1e-12)
        assert np.all(np.diff(path) >= 0)
        if not open_begin:
            assert path[0] >= 0
        if not open_end:
            assert path[-1] == n - 1


@pytest.mark.parametrize(("open_begin", "open_end"), OPEN)
def test_dtw_ties_match_reference(rng, open_begin, open_end):
    D = rng.integers(0, 3, size=(15, 18)).astype(np.float64)  # many exact ties
    path_ref, cost_ref = dtw_ref(D, open_begin, open_end)
    np.testing.assert_array_equal(dtw(D, open_begin=open_begin, open_end=open_end), path_ref)
    assert dtw_cost(D, open_begin=open_begin, open_end=open_end) == cost_ref


def test_dtw_closed_cost_equals_tslearn(rng):
    tslearn_metrics = pytest.importorskip("tslearn.metrics")
    for n, m in [(20, 30), (57, 41)]:
        D = rng.uniform(0, 5, size=(n, m))
        _, sim = tslearn_metrics.dtw_path_from_metric(D, metric="precomputed")
        assert dtw_cost(D, open_begin=False, open_end=False) == pytest.approx(float(sim), rel=1e-10)


def test_dtw_subsequence_finds_the_piece(rng):
    n = 60
    x = np.sin(np.linspace(0, 6, n))
    ex = x[20:35]
    D = np.abs(x[:, None] - ex[None, :])
    path = dtw(D)
    np.testing.assert_array_equal(path, np.arange(20, 35))
    assert dtw_cost(D) == pytest.approx(0.0, abs=1e-12)


def test_dtw_float32_input(rng):
    D = rng.uniform(0, 5, size=(20, 25)).astype(np.float32)
    path_ref, _ = dtw_ref(D.astype(np.float64))
    np.testing.assert_array_equal(dtw(D), path_ref)


@pytest.mark.parametrize(
    ("D", "match"),
    [
        (np.ones(4), r"D shape=\(4,\)"),
        (np.ones((0, 3)), r"must be non-empty"),
        (-np.ones((3, 3)), r"D min=-1.0, must be >= 0"),
        (np.full((3, 3), np.inf), r"NaN or inf"),
    ],
)
def test_dtw_bad_inputs(D, match):
    with pytest.raises(ParameterError, match=match):
        dtw(D)
