"""HMM: banded transition, evidence, forward filter and Viterbi against dense references."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.special import logsumexp

from pipeline import _hmm_kernels, hmm
from pipeline.distance import difference_euler
from pipeline.errors import ParameterError
from pipeline.hmm import (
    OnlineTracker,
    evidence_exponential,
    evidence_inverse,
    forward_filter,
    log_evidence_exponential,
    log_evidence_inverse,
    transition_dense,
    transition_gaussian,
    unsure_frames,
    viterbi,
)
from tests.unit.reference import forward_filter_ref, transition_ref, viterbi_ref

# (alpha, sigma2, floor, edge, segments, cyclic)
CASES = [
    (1.0, 5.0, 0.0, "renormalize", None, False),
    (1.0, 5.0, 1e-3, "renormalize", None, False),
    (1.0, 5.0, 0.0, "leak", None, False),
    (0.25, 5.0, 1e-4, "leak", None, False),
    (4.0, 2.0, 0.0, "renormalize", None, False),
    (2.5, 5.0, 1e-3, "leak", None, True),
    (1.0, 5.0, 0.0, "renormalize", None, True),
    (1.0, 5.0, 1e-3, "renormalize", [0, 13, 30], False),
    (1.5, 3.0, 1e-2, "leak", [0, 13, 30], [True, False, True]),
    (1.0, 5.0, 0.0, "leak", [0, 13, 30], [False, True, False]),
    (0.0, 0.5, 0.05, "renormalize", [0, 20], True),
]
CASE_IDS = [f"a{c[0]}-s{c[1]}-f{c[2]}-{c[3]}-seg{c[4] is not None}-cyc{c[5]}" for c in CASES]


def _band(n, case):
    alpha, sigma2, floor, edge, segments, cyclic = case
    kw = dict(sigma2=sigma2, alpha=alpha, floor=floor, edge=edge, segments=segments, cyclic=cyclic)
    return transition_gaussian(n, **kw), transition_ref(n, **kw)


# ------------------------------------------------------------------ transition


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_transition_matches_eq10(case):
    band, T_ref = _band(45, case)
    T = transition_dense(band)
    np.testing.assert_allclose(T, T_ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_transition_column_sums(case):
    band, _ = _band(45, case)
    sums = transition_dense(band).sum(axis=0)
    if band.edge == "renormalize" or all(band.cyclic):
        np.testing.assert_allclose(sums, 1.0, atol=1e-12)
    else:
        assert np.all(sums <= 1.0 + 1e-12)
        assert sums.min() < 0.99  # a non-cyclic end leaks
        if band.segments == (0,):
            np.testing.assert_allclose(sums[20], 1.0, atol=1e-12)  # interior columns keep 1


def test_transition_paper_shape():
    T = transition_dense(transition_gaussian(100, sigma2=5.0, alpha=10.0))
    assert np.argmax(T[:, 40]) == 50  # column c peaks at row c + alpha
    assert np.all(T >= 0)


def test_transition_default_radius_drops_nothing():
    band = transition_gaussian(300, sigma2=5.0, alpha=1.0)
    assert band.radius == math.ceil(math.sqrt(124 * 5.0))
    ks = np.arange(-1000, 1001)
    g = np.exp(-((ks - 1.0) ** 2) / 10.0)
    inside = np.abs(ks - 1.0) <= band.radius
    assert g[~inside].sum() / g.sum() < 1e-25


def test_segments_only_floor_connects():
    band = transition_gaussian(30, segments=[0, 10], floor=0.0, alpha=1.0)
    T = transition_dense(band)
    assert np.all(T[10:, :10] == 0) and np.all(T[:10, 10:] == 0)
    T2 = transition_dense(transition_gaussian(30, segments=[0, 10], floor=0.03))
    np.testing.assert_allclose(T2[25, 3], 0.03 / 30)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigma2": 0.0}, r"sigma2=0.0, must be finite and > 0"),
        ({"sigma2": -1.0}, r"sigma2=-1.0"),
        ({"alpha": -0.5}, r"alpha=-0.5, must be finite and >= 0"),
        ({"alpha": np.nan}, r"alpha=nan"),
        ({"floor": 1.5}, r"floor=1.5, must be in \[0, 1\]"),
        ({"edge": "wrap"}, r"edge='wrap'"),
        ({"segments": [1, 5]}, r"must start at 0"),
        ({"segments": [0, 5, 5]}, r"increase strictly"),
        ({"segments": [0, 25]}, r"stay < n_states"),
        ({"segments": [0, 5], "cyclic": [True]}, r"one entry per segment"),
        ({"radius": 0}, r"radius=0"),
    ],
)
def test_transition_bad_options(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        transition_gaussian(20, **kwargs)


def test_transition_bad_n_states():
    with pytest.raises(ParameterError, match=r"n_states=0"):
        transition_gaussian(0)
    with pytest.raises(ParameterError, match=r"n_states=2.5"):
        transition_gaussian(2.5)


# ------------------------------------------------------------------ evidence


def test_evidence_inverse_matches_eq11(rng):
    D = rng.uniform(0, 50, size=(30, 20))
    D[3, 4] = 0.0
    E = evidence_inverse(D, eps=1e-6, dtype=np.float64)
    ref = 1.0 / np.maximum(D, 1e-6)
    np.testing.assert_allclose(E, ref / ref.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(E.sum(axis=0), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        log_evidence_inverse(D, dtype=np.float64), np.log(ref / ref.sum(axis=0)), atol=1e-9
    )
    assert evidence_inverse(D).dtype == np.float32


def test_evidence_exponential_is_stable(rng):
    D = rng.uniform(5000, 6000, size=(25, 10))  # exp(-D) underflows naively
    E = evidence_exponential(D, tau=1.0, dtype=np.float64)
    assert np.all(np.isfinite(E))
    np.testing.assert_allclose(E.sum(axis=0), 1.0, atol=1e-12)
    ref = np.exp(-(D - D.min(axis=0)) / 1.0)
    np.testing.assert_allclose(E, ref / ref.sum(axis=0), rtol=1e-10)
    logE = log_evidence_exponential(D, tau=1.0, dtype=np.float64)
    np.testing.assert_allclose(logsumexp(logE, axis=0), 0.0, atol=1e-10)


@pytest.mark.parametrize(
    ("fn", "kwargs", "D", "match"),
    [
        (evidence_inverse, {"eps": 0.0}, np.ones((3, 3)), r"eps=0.0"),
        (evidence_inverse, {}, -np.ones((3, 3)), r"D min=-1.0, must be >= 0"),
        (evidence_inverse, {}, np.full((3, 3), np.nan), r"NaN"),
        (evidence_inverse, {}, np.ones(3), r"D shape"),
        (evidence_exponential, {"tau": -1.0}, np.ones((3, 3)), r"tau=-1.0"),
        (log_evidence_inverse, {"dtype": np.int64}, np.ones((3, 3)), r"dtype="),
    ],
)
def test_evidence_bad_inputs(fn, kwargs, D, match):
    with pytest.raises(ParameterError, match=match):
        fn(D, **kwargs)


# ------------------------------------------------------------------ Viterbi


def test_viterbi_wikipedia_dense_and_banded():
    """The Healthy/Fever example: path Healthy, Healthy, Fever; probability 0.01512."""
    # states ordered [Fever, Healthy]; observations normal, cold, dizzy
    emit = np.array([[0.1, 0.3, 0.6], [0.5, 0.4, 0.1]])
    start = np.array([0.4, 0.6])
    T = np.array([[0.6, 0.3], [0.4, 0.7]])  # T[r, c] = P(r | c)
    log_e = np.log(emit)
    log_prior = np.log(start) + log_e[:, 0]
    path, lp = viterbi_ref(log_e, T, log_prior)
    assert path.tolist() == [1, 1, 0]
    assert math.exp(lp) == pytest.approx(0.01512)
    # The same chain as a renormalised Gaussian band: P(stay|F) = 0.6, P(stay|H) = 0.7.
    u = (math.log(1.5) + math.log(7 / 3)) / 2
    alpha = (math.log(7 / 3) - math.log(1.5)) / (4 * u)
    band = transition_gaussian(2, sigma2=1 / (2 * u), alpha=alpha)
    np.testing.assert_allclose(transition_dense(band), T, atol=1e-12)
    path_b, lp_b = viterbi(log_e, band, log_prior=log_prior)
    assert path_b.tolist() == [1, 1, 0]
    assert lp_b == pytest.approx(lp, abs=1e-9)


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_viterbi_banded_equals_dense_random(rng, case):
    n, m = 45, 40
    band, T_ref = _band(n, case)
    D = rng.uniform(1, 60, size=(n, m))
    le = log_evidence_inverse(D, dtype=np.float64)
    path, lp = viterbi(le, band)
    path_ref, lp_ref = viterbi_ref(le, T_ref)
    np.testing.assert_array_equal(path, path_ref)
    assert abs(lp - lp_ref) < 1e-9
    # a given prior
    lprior = np.log(rng.dirichlet(np.ones(n)))
    path, lp = viterbi(le, band, log_prior=lprior)
    path_ref, lp_ref = viterbi_ref(le, T_ref, lprior)
    np.testing.assert_array_equal(path, path_ref)
    assert abs(lp - lp_ref) < 1e-9


def _smooth_motion(rng, n, j):
    t = np.linspace(0, 2 * np.pi, n)
    phase = rng.uniform(0, 2 * np.pi, size=(1, j, 3))
    amp = rng.uniform(10, 60, size=(1, j, 3))
    return amp * np.sin(t[:, None, None] * rng.integers(1, 3, size=(1, j, 3)) + phase)


@pytest.mark.parametrize("floor", [0.0, 1e-3])
@pytest.mark.parametrize("edge", ["renormalize", "leak"])
def test_viterbi_structured_warped_copy(rng, floor, edge):
    n, j = 120, 6
    tmpl = _smooth_motion(rng, n, j)
    warp = np.clip(np.round(np.cumsum(rng.uniform(0.5, 1.5, size=100))), 0, n - 1).astype(int)
    ex = tmpl[warp] + rng.normal(0, 1.0, size=(warp.size, j, 3))
    D = difference_euler(tmpl, ex, dtype=np.float64)
    le = log_evidence_exponential(D, tau=5.0, dtype=np.float64)
    band = transition_gaussian(n, floor=floor, edge=edge)
    path, lp = viterbi(le, band)
    path_ref, lp_ref = viterbi_ref(le, transition_ref(n, floor=floor, edge=edge))
    np.testing.assert_array_equal(path, path_ref)
    assert abs(lp - lp_ref) < 1e-9
    assert np.median(np.abs(path - warp)) <= 2


def test_threaded_and_serial_steps_agree(rng, monkeypatch):
    monkeypatch.setattr(hmm, "_PARALLEL_CELLS", 1)
    n, m = 700, 30
    band = transition_gaussian(n, alpha=1.2, floor=1e-4)
    D = rng.uniform(1, 60, size=(n, m))
    res = {}
    for threads in (True, False):
        res[threads] = (viterbi(log_evidence_inverse(D), band, threads=threads),
                        forward_filter(evidence_inverse(D), band, keep_posterior=True,
                                       threads=threads))
    (p1, lp1), f1 = res[True]
    (p2, lp2), f2 = res[False]
    np.testing.assert_array_equal(p1, p2)
    assert lp1 == lp2
    np.testing.assert_array_equal(f1.posterior, f2.posterior)


def test_viterbi_medium_equality(rng):
    n, m = 400, 150
    band = transition_gaussian(n, alpha=1.7, floor=1e-4, edge="leak", segments=[0, 150, 260],
                               cyclic=[False, True, False])
    T_ref = transition_ref(n, alpha=1.7, floor=1e-4, edge="leak", segments=[0, 150, 260],
                           cyclic=[False, True, False])
    le = log_evidence_inverse(rng.uniform(1, 80, size=(n, m)), dtype=np.float64)
    path, lp = viterbi(le, band)
    path_ref, lp_ref = viterbi_ref(le, T_ref)
    np.testing.assert_array_equal(path, path_ref)
    assert abs(lp - lp_ref) < 1e-9


def test_viterbi_ties_break_to_lowest_state():
    n = 12
    band = transition_gaussian(n, floor=1.0)  # uniform T: every source ties
    le = np.zeros((n, 6))
    path, lp = viterbi(le, band)
    assert path.tolist() == [0] * 6
    le[[3, 7], :] = 1.0  # two equal best states per frame
    path, lp = viterbi(le, band)
    path_ref, lp_ref = viterbi_ref(le, np.full((n, n), 1.0 / n))
    assert path.tolist() == path_ref.tolist() == [3] * 6
    assert lp == pytest.approx(lp_ref, abs=1e-12)


def test_viterbi_float32_input_and_bad_inputs(rng):
    band = transition_gaussian(10)
    le = log_evidence_inverse(rng.uniform(1, 9, size=(10, 7)))
    assert le.dtype == np.float32
    path, _ = viterbi(le, band)
    assert path.dtype == np.int64 and path.shape == (7,)
    with pytest.raises(ParameterError, match=r"log_evidence n_states=9, must equal band.n_states=10"):
        viterbi(le[:9], band)
    bad = le.astype(np.float64)
    bad[0, 0] = np.nan
    with pytest.raises(ParameterError, match=r"NaN or \+inf"):
        viterbi(bad, band)
    with pytest.raises(ParameterError, match=r"log_prior shape"):
        viterbi(le, band, log_prior=np.zeros(3))
    with pytest.raises(ParameterError, match=r"band=ndarray, must be a GaussianBand"):
        viterbi(le, np.eye(10))


# ------------------------------------------------------------------ forward filter


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_forward_filter_equals_dense(rng, case):
    n, m = 45, 40
    band, T_ref = _band(n, case)
    E = evidence_inverse(rng.uniform(1, 60, size=(n, m)), dtype=np.float64)
    res = forward_filter(E, band, keep_posterior=True)
    P, path, pmax, conf = forward_filter_ref(E, T_ref)
    np.testing.assert_allclose(res.posterior, P, atol=2e-7)
    np.testing.assert_allclose(res.posterior.sum(axis=0), 1.0, atol=1e-5)
    np.testing.assert_array_equal(res.filtered_path, path)
    np.testing.assert_allclose(res.max_probability, pmax, rtol=1e-10)
    np.testing.assert_allclose(res.confidence, conf, rtol=1e-8)
    assert res.posterior.dtype == np.float32 and res.posterior.shape == (n, m)


def test_forward_filter_prior_and_defaults(rng):
    n, m = 30, 12
    band = transition_gaussian(n)
    E = evidence_inverse(rng.uniform(1, 60, size=(n, m)))
    res = forward_filter(E, band)
    assert res.posterior is None
    prior = rng.dirichlet(np.ones(n))
    res = forward_filter(E, band, prior=prior * 3, keep_posterior=True)
    P, *_ = forward_filter_ref(E, transition_dense(band), prior)
    np.testing.assert_allclose(res.posterior, P, atol=2e-7)
    np.testing.assert_allclose(res.posterior[:, 0], prior, atol=1e-7)  # no double counting


def test_forward_filter_confidence_of_delta_is_finite():
    n = 20
    E = np.full((n, 3), 1e-300)
    E[5] = 1.0
    res = forward_filter(E, transition_gaussian(n, floor=0.0), keep_posterior=True)
    assert res.filtered_path[0] == 5
    assert np.isfinite(res.confidence).all() and res.confidence[0] == pytest.approx(1e6)


def test_forward_filter_bad_inputs(rng):
    band = transition_gaussian(10)
    E = evidence_inverse(rng.uniform(1, 9, size=(10, 7)))
    with pytest.raises(ParameterError, match=r"evidence min=-1.0, must be >= 0"):
        forward_filter(-np.ones((10, 3)), band)
    with pytest.raises(ParameterError, match=r"evidence n_states=9"):
        forward_filter(E[:9], band)
    with pytest.raises(ParameterError, match=r"prior shape"):
        forward_filter(E, band, prior=np.ones(4))
    with pytest.raises(ParameterError, match=r"positive sum"):
        forward_filter(E, band, prior=np.zeros(10))


def test_unsure_frames():
    mask = unsure_frames(np.array([0.01, 1.0, 0.2]), 0.1)
    assert mask.tolist() == [True, False, False]
    with pytest.raises(ParameterError, match=r"threshold=0, must be finite and > 0"):
        unsure_frames(np.ones(3), 0)
    with pytest.raises(ParameterError, match=r"confidence shape"):
        unsure_frames(np.ones((3, 2)), 0.1)


# ------------------------------------------------------------------ online


@pytest.mark.parametrize(("kind", "tau"), [("inverse", None), ("exponential", 4.0)])
def test_online_tracker_equals_batch(rng, kind, tau):
    n, m = 60, 35
    band = transition_gaussian(n, alpha=1.3, floor=1e-3, edge="leak")
    D = rng.uniform(0, 50, size=(n, m)).astype(np.float32)
    E = evidence_inverse(D) if kind == "inverse" else evidence_exponential(D, tau=tau)
    res = forward_filter(E, band, keep_posterior=True)
    tracker = OnlineTracker(band, evidence=kind, tau=tau)
    for t in range(m):
        frame, conf = tracker.update(D[:, t])
        assert frame == res.filtered_path[t]
        assert conf == res.confidence[t]
        np.testing.assert_array_equal(tracker.probability.astype(np.float32), res.posterior[:, t])
    assert tracker.n_frames == m


def test_online_tracker_bad_inputs():
    band = transition_gaussian(10)
    with pytest.raises(ParameterError, match=r"evidence='soft'"):
        OnlineTracker(band, evidence="soft")
    with pytest.raises(ParameterError, match=r"tau=None, must be > 0"):
        OnlineTracker(band, evidence="exponential")
    tr = OnlineTracker(band)
    with pytest.raises(ParameterError, match=r"d_column shape=\(9,\), must be \(10,\)"):
        tr.update(np.ones(9))
    with pytest.raises(ParameterError, match=r"d_column contains NaN"):
        tr.update(np.full(10, np.nan))


# ------------------------------------------------------------------ kernels vs twins


def test_band_matvec_equals_dense_product(rng):
    for case in CASES:
        band, _ = _band(45, case)
        p = rng.dirichlet(np.ones(45))
        T = transition_dense(band)
        for parallel in (False, True):
            out = np.empty(45)
            ext = np.empty(band.ext_src.shape[0])
            _hmm_kernels._band_matvec(band.weight, band.ext_src, band.tiles, p, ext, out, parallel)
            np.testing.assert_allclose(out + band.floor / 45, T @ p, rtol=1e-12, atol=1e-15)


def test_band_tiles_flags():
    band = transition_gaussian(3000)
    flags = band.tiles[:, 3]
    assert np.all(flags & _hmm_kernels._MONOTONE)
    assert np.any(flags & _hmm_kernels._UNIFORM)
    assert band.tiles[0, 0] == 0 and band.tiles[-1, 1] == 3000
    cyc = transition_gaussian(10, cyclic=True)  # shorter than the band: wraps everywhere
    assert not np.any(cyc.tiles[:, 3] & _hmm_kernels._MONOTONE)


def test_evidence_kernel_matches_numpy_twin(rng):
    D = rng.uniform(0, 10, size=(17, 130))
    for kind, log in itertools.product((0, 1), (False, True)):
        out = np.empty_like(D)
        _hmm_kernels._evidence_kernel(D, kind, 1e-6, 2.0, log, out)
        x = 1 / np.maximum(D, 1e-6) if kind == 0 else np.exp(-(D - D.min(axis=0)) / 2.0)
        ref = x / x.sum(axis=0)
        np.testing.assert_allclose(out, np.log(ref) if log else ref, rtol=1e-10, atol=1e-12)
