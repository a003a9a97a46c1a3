"""Streamed decoding within a memory budget (issue 13) against the whole-matrix decoders and the
dense references: bit for bit, at every block length, with and without checkpoints."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from pipeline.align import (
    AlignConfig,
    DifferenceBlocks,
    auto_tau,
    decode,
    features,
    resample_index,
)
from pipeline.bvh import read_bvh
from pipeline.distance import difference_band, difference_euler, difference_quaternion
from pipeline.errors import ParameterError
from pipeline.hmm import (
    evidence_exponential,
    evidence_inverse,
    forward_filter,
    forward_viterbi,
    log_evidence_exponential,
    log_evidence_inverse,
    transition_dense,
    transition_gaussian,
    viterbi,
)
from pipeline.joints import pair_joints
from pipeline.motion import Motion
from tests.conftest import real_file
from tests.unit.reference import forward_filter_ref, viterbi_ref

CASES = {
    "floor": dict(n=150, m=450, sigma2=2.0, alpha=1.3, floor=1e-3),
    "paper": dict(n=120, m=300, sigma2=5.0, alpha=1.0, floor=0.0),
    "library": dict(n=200, m=333, sigma2=1.0, alpha=1.0, floor=1e-4, segments=[0, 60, 130], cyclic=[False, True, False], edge="leak"),
    "one_frame": dict(n=40, m=1, sigma2=1.0, alpha=1.0, floor=1e-3),
}


def _whole(D, band, kind, tau):
    if kind == "inverse":
        ev, le = evidence_inverse(D), log_evidence_inverse(D)
    else:
        ev, le = evidence_exponential(D, tau=tau), log_evidence_exponential(D, tau=tau)
    return forward_filter(ev, band, keep_posterior=True), viterbi(le, band), ev, le


def _band(c):
    kw = {k: v for k, v in c.items() if k not in ("n", "m")}
    return transition_gaussian(c["n"], **kw)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("kind", ["inverse", "exponential"])
@pytest.mark.parametrize("plan", [(None, 1 << 28), (64, 1 << 28), (128, 1), (64, 1)], ids=["auto", "b64", "ckpt128", "ckpt64"])
def test_streamed_equals_whole_matrix(rng, case, kind, plan):
    c = CASES[case]
    D = rng.uniform(0.05, 40.0, size=(c["n"], c["m"])).astype(np.float32)
    band = _band(c)
    f, (vp, lp), _, _ = _whole(D, band, kind, 4.0)
    bf, budget = plan
    for source, n_frames in ((D, None), (lambda a, b: D[:, a:b], c["m"])):
        r = forward_viterbi(source, band, n_frames=n_frames, evidence=kind, tau=4.0, block_frames=bf, memory_budget=budget, keep_posterior=True)
        assert r.checkpointed == (budget == 1)
        np.testing.assert_array_equal(r.viterbi_path, vp)
        assert r.log_prob == lp
        np.testing.assert_array_equal(r.filter.filtered_path, f.filtered_path)
        np.testing.assert_array_equal(r.filter.confidence, f.confidence)
        np.testing.assert_array_equal(r.filter.max_probability, f.max_probability)
        np.testing.assert_array_equal(r.filter.posterior, f.posterior)


@pytest.mark.parametrize("case", ["floor", "paper", "library"])
def test_streamed_equals_dense_reference(rng, case):
    c = dict(CASES[case], m=90)
    D = rng.uniform(0.05, 40.0, size=(c["n"], c["m"]))
    band = _band(c)
    E = evidence_inverse(D).astype(np.float64)
    T = transition_dense(band)
    P, argmax, pmax, conf = forward_filter_ref(E, T)
    path, _ = viterbi_ref(log_evidence_inverse(D).astype(np.float64), T)
    r = forward_viterbi(D, band, block_frames=64, memory_budget=1)
    assert r.checkpointed
    np.testing.assert_array_equal(r.viterbi_path, path)
    np.testing.assert_array_equal(r.filter.filtered_path, argmax)
    np.testing.assert_allclose(r.filter.max_probability, pmax, rtol=1e-6)
    np.testing.assert_allclose(r.filter.confidence, conf, rtol=1e-5)


def test_budget_bounds_the_work(rng):
    D = rng.uniform(0.1, 10, size=(500, 3000)).astype(np.float32)
    band = transition_gaussian(500, sigma2=1.0, floor=1e-4)
    small = forward_viterbi(D, band, memory_budget=2 << 20)
    big = forward_viterbi(D, band, memory_budget=1 << 30)
    assert small.checkpointed and not big.checkpointed
    assert small.work_bytes <= 2 << 20
    np.testing.assert_array_equal(small.viterbi_path, big.viterbi_path)


def test_bad_inputs(rng):
    band = transition_gaussian(10)
    D = rng.uniform(0.1, 1, size=(10, 70))
    with pytest.raises(ParameterError, match="n_frames"):
        forward_viterbi(lambda a, b: D[:, a:b], band)
    with pytest.raises(ParameterError, match="shape"):
        forward_viterbi(D[:5], band)
    with pytest.raises(ParameterError, match="tau"):
        forward_viterbi(D, band, evidence="exponential")
    with pytest.raises(ParameterError, match="evidence"):
        forward_viterbi(D, band, evidence="gauss")
    with pytest.raises(ParameterError, match="block_frames"):
        forward_viterbi(D, band, block_frames=100)
    with pytest.raises(ParameterError, match="memory_budget"):
        forward_viterbi(D, band, memory_budget=0)
    bad = D.copy()
    bad[3, 65] = np.nan
    with pytest.raises(ParameterError, match="block at frame 64 contains NaN"):
        forward_viterbi(bad, band, block_frames=64)
    with pytest.raises(ParameterError, match="must be >= 0"):
        forward_viterbi(-D, band)
    with pytest.raises(ParameterError, match=r"must be \(10, 64\)"):
        forward_viterbi(lambda a, b: D[:3, a:b], band, n_frames=70, block_frames=64)


def test_difference_band_is_the_matrix_band(rng):
    q1, q2 = rng.normal(size=(80, 6, 4)), rng.normal(size=(150, 6, 4))
    e1, e2 = rng.uniform(-180, 180, (80, 6, 3)), rng.uniform(-180, 180, (150, 6, 3))
    w = rng.uniform(0.1, 1, 6)
    lo = rng.integers(0, 80 - 9, 150)
    take = (lo[:, None] + np.arange(9)[None]), np.arange(150)[:, None]
    np.testing.assert_array_equal(difference_band(q1, q2, lo, 9, weights=w), difference_quaternion(q1, q2, weights=w)[take])
    for dt in (np.float32, np.float64):
        got = difference_band(e1, e2, lo, 9, distance="euler", weights=w, dtype=dt)
        np.testing.assert_allclose(got, difference_euler(e1, e2, weights=w, dtype=dt)[take], rtol=1e-6 if dt == np.float32 else 1e-12)
    with pytest.raises(ParameterError, match="lo"):
        difference_band(q1, q2, lo + 80, 9)
    with pytest.raises(ParameterError, match="width"):
        difference_band(q1, q2, lo, 0)
    with pytest.raises(ParameterError, match="distance"):
        difference_band(q1, q2, lo, 9, distance="cosine")


# ------------------------------------------------------------------------------ real takes


def _take(rel):
    m = read_bvh(real_file(rel))
    return Motion(m.skeleton, m.frame_time, m.values[1:], m.source, m.sha256)


def _old_decode(D, config, alpha, segments=None, cyclic=None):
    """align.decode as it was before issue 13: whole-matrix evidence, then the two decoders."""
    band = transition_gaussian(D.shape[0], sigma2=config.sigma2, alpha=alpha, floor=config.floor,
                               cyclic=config.cyclic if cyclic is None else cyclic, edge=config.edge, segments=segments)
    tau = None
    if config.evidence == "inverse":
        ev = evidence_inverse(D, eps=config.eps)
    else:
        tau = config.tau if config.tau is not None else auto_tau(D, fraction=config.tau_fraction, min_deg=config.tau_min_deg)
        ev = evidence_exponential(D, tau=tau)
    filt = forward_filter(ev, band, keep_posterior=True)
    le = log_evidence_inverse(D, eps=config.eps) if tau is None else log_evidence_exponential(D, tau=tau)
    return viterbi(le, band), filt, tau


@pytest.mark.parametrize("model", ["default", "paper"])
def test_real_library_streamed_equals_before(model):
    """Two real templates stacked against a third take, as recognition does: DifferenceBlocks,
    streamed and checkpointed, gives the old decode's results exactly."""
    a = _take("animated-drawings-27j/wave_hello_1.bvh")
    b = _take("animated-drawings-27j/jumping.bvh")
    s = _take("animated-drawings-27j/wave_hello_2.bvh")
    cfg = AlignConfig() if model == "default" else AlignConfig.paper()
    joints = pair_joints(a, s, cfg.joints)
    tpl = []
    for t in (a, b):
        f = features(t, joints, cfg)
        idx = resample_index(f.n_frames, f.fps, cfg.analysis_fps)
        tpl.append(f.take(idx, cfg.analysis_fps or f.fps))
    fe = features(s, joints, cfg)
    idx = resample_index(fe.n_frames, fe.fps, cfg.analysis_fps)
    ex = fe.take(idx, cfg.analysis_fps or fe.fps)
    w = np.ones(len(joints)) / len(joints)
    blocks = DifferenceBlocks(tuple(tpl), (w, w), ex, cfg.distance)
    D = blocks.materialise()
    assert D.shape == blocks.shape
    t1 = min(200, D.shape[1])
    np.testing.assert_array_equal(blocks(64, t1), D[:, 64:t1])
    segs = [0, tpl[0].n_frames]
    (vp, lp), filt, tau = _old_decode(D, cfg, 1.0, segments=segs, cyclic=[False, False])
    for src, budget in ((D, 1 << 28), (blocks, 1 << 28), (blocks, 1 << 16)):
        dec = decode(src, cfg, alpha=1.0, segments=segs, cyclic=[False, False], memory_budget=budget)
        assert dec.tau == tau
        np.testing.assert_array_equal(dec.viterbi_path, vp)
        assert dec.log_prob == lp
        np.testing.assert_array_equal(dec.filter.filtered_path, filt.filtered_path)
        np.testing.assert_array_equal(dec.filter.confidence, filt.confidence)
    np.testing.assert_array_equal(blocks.along(vp), D[vp, np.arange(D.shape[1])].astype(np.float64))


def test_real_align_unchanged_paper_and_default():
    """align() on a real pair: the streamed decode inside it gives the whole-matrix decoders' paths."""
    from pipeline.align import align

    tpl = _take("animated-drawings-27j/wave_hello_1.bvh")
    ex = _take("animated-drawings-27j/wave_hello_2.bvh")
    # the default's hindsight path is refined at full rate (tested below); the analysis-rate
    # path is what the decode gives
    for cfg in (AlignConfig.paper(), replace(AlignConfig(), hindsight="analysis"), replace(AlignConfig(), analysis_fps=None)):
        a = align(tpl, ex, cfg, keep_matrices=True)
        (vp, _), filt, _ = _old_decode(a.D, cfg, a.alpha)
        if len(a.exercise_index) != ex.n_frames:
            back = np.minimum(np.round(np.arange(ex.n_frames) * cfg.analysis_fps / ex.fps).astype(np.int64), len(vp) - 1)
        else:
            back = np.arange(ex.n_frames)
        np.testing.assert_array_equal(a.viterbi_path, a.template_index[vp][back])
        np.testing.assert_array_equal(a.filtered_path, a.template_index[filt.filtered_path][back])
        np.testing.assert_array_equal(a.posterior, filt.posterior)


# ------------------------------------------------------------------------------ coarse-to-fine


@pytest.mark.parametrize("case", ["floor", "paper", "library"])
def test_viterbi_window_equals_viterbi_inside_the_band(rng, case):
    from pipeline.hmm import viterbi_window

    c = dict(CASES[case], m=200)
    D = rng.uniform(0.05, 40.0, size=(c["n"], c["m"]))
    band = _band(c)
    le = log_evidence_inverse(D, dtype=np.float64)
    path, lp = viterbi(le, band)
    # the whole state range as the window: the same recursion
    lo = np.zeros(c["m"], dtype=np.int64)
    got, glp = viterbi_window(le.T, lo, band)
    np.testing.assert_array_equal(got, path)
    assert glp == pytest.approx(lp, rel=1e-12)
    # a window around the true path that contains it: the same path (per-frame constants dropped)
    wdt = 41
    lo = np.clip(path - 20, 0, c["n"] - wdt)
    cells = le[lo[:, None] + np.arange(wdt)[None], np.arange(c["m"])[:, None]] + rng.normal(size=(c["m"], 1))
    got, _ = viterbi_window(cells, lo, band)
    np.testing.assert_array_equal(got, path)


def test_viterbi_window_bad_inputs(rng):
    from pipeline.hmm import viterbi_window

    band = transition_gaussian(30)
    with pytest.raises(ParameterError, match="lo"):
        viterbi_window(np.zeros((5, 10)), np.full(5, 25), band)
    with pytest.raises(ParameterError, match="shape"):
        viterbi_window(np.zeros((5, 31)), np.zeros(5, dtype=int), band)
    with pytest.raises(ParameterError, match="NaN"):
        viterbi_window(np.full((5, 3), np.nan), np.zeros(5, dtype=int), band)


@pytest.mark.parametrize("warp", ["speed", "step_back", "pause"])
def test_refined_hindsight_equals_the_full_rate_decode(warp):
    from pipeline.align import align
    from pipeline.warps import Warp, warp_motion

    tpl = _take("animated-drawings-27j/wave_hello_1.bvh")
    n = tpl.n_frames
    w = {"speed": Warp(name="speed", speed=((0, 1.3), (0.5, 0.75))),
         "step_back": Warp(name="step_back", step_back=(int(n * 0.6), int(n * 0.25))),
         "pause": Warp(name="pause", pause=(n // 2, 240))}[warp]
    ex, truth = warp_motion(tpl, w)
    full = align(tpl, ex, replace(AlignConfig(), hindsight="full"))
    ref = align(tpl, ex)  # the default (issue 24)
    coarse = align(tpl, ex, replace(AlignConfig(), hindsight="analysis"))
    assert AlignConfig().hindsight == "refined" and full.hindsight == "full" and ref.hindsight.startswith("refined") and coarse.hindsight == "analysis"
    assert np.mean(ref.viterbi_path == full.viterbi_path) >= 0.99
    ok = truth >= 0
    err = lambda a: np.mean(np.abs(a.viterbi_path[ok] - truth[ok]) <= 3)  # noqa: E731
    assert err(ref) >= err(coarse)
    # the filter and the analysis-rate outputs do not change
    np.testing.assert_array_equal(ref.filtered_path, coarse.filtered_path)
    assert ref.path_cost == coarse.path_cost


def test_paper_model_has_no_refinement():
    from pipeline.align import align

    tpl = _take("animated-drawings-27j/wave_hello_1.bvh")
    ex = _take("animated-drawings-27j/wave_hello_2.bvh")
    a = align(tpl, ex, AlignConfig.paper())
    b = align(tpl, ex, AlignConfig.paper(hindsight="refined"))
    assert a.hindsight == b.hindsight == "analysis"
    np.testing.assert_array_equal(a.viterbi_path, b.viterbi_path)


def test_hindsight_config_is_validated():
    with pytest.raises(ParameterError, match="hindsight"):
        AlignConfig(hindsight="fine")
    with pytest.raises(ParameterError, match="refine_radius_s"):
        AlignConfig(refine_radius_s=0)
    with pytest.raises(ParameterError, match="refine_widen"):
        AlignConfig(refine_widen=-1)


# ------------------------------------------------------------------------------ a whole alignment streamed


def test_dtw_streamed_equals_the_whole_matrix_dtw(rng):
    from pipeline.dtw import dtw, dtw_cost, dtw_streamed

    for _ in range(120):
        n, m = int(rng.integers(1, 40)), int(rng.integers(1, 60))
        D = rng.integers(0, 4, size=(n, m)).astype(np.float32)  # small integers: many ties
        for ob, oe in itertools.product((True, False), repeat=2):
            path, cost = dtw_streamed(lambda a, b, D=D: D[:, a:b], n, m, block_frames=int(rng.integers(1, 9)), open_begin=ob, open_end=oe)
            np.testing.assert_array_equal(path, dtw(D, open_begin=ob, open_end=oe))
            assert cost == dtw_cost(D, open_begin=ob, open_end=oe)
    with pytest.raises(ParameterError, match="block at frame 0"):
        dtw_streamed(lambda a, b: np.zeros((3, 2)), 4, 2)


@pytest.mark.parametrize("model", ["default", "paper"])
def test_align_streamed_when_the_matrix_does_not_fit_equals_the_whole_matrix(monkeypatch, model):
    """Past a quarter of the decode's budget, align() never makes D whole: every output is the same."""
    import pipeline.align as A

    tpl = _take("animated-drawings-27j/wave_hello_1.bvh")
    ex = _take("animated-drawings-27j/wave_hello_2.bvh")
    cfg = AlignConfig.paper() if model == "paper" else AlignConfig()
    whole = A.align(tpl, ex, cfg)
    made = []
    real = A.DifferenceBlocks.__call__
    monkeypatch.setattr(A.DifferenceBlocks, "__call__", lambda self, a, b: made.append(b - a) or real(self, a, b))
    monkeypatch.setattr(A, "MEMORY_BUDGET", 1 << 16)
    streamed = A.align(tpl, ex, cfg)
    assert made and max(made) < len(whole.exercise_index)  # blocks of analysis frames, never the whole matrix
    for f in ("viterbi_path", "filtered_path", "confidence", "max_probability", "unsure", "difference", "dtw_path"):
        np.testing.assert_array_equal(getattr(streamed, f), getattr(whole, f), err_msg=f)
    assert streamed.path_cost == whole.path_cost and streamed.log_prob == whole.log_prob
