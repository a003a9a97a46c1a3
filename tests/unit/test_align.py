"""Alignment on real takes re-timed with known warps, and the paper's model against its formulas."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.align import AlignConfig, align, joint_weights, pose_features, resample_index
from pipeline.bvh import read_bvh
from pipeline.errors import ParameterError
from pipeline.motion import Motion
from pipeline.warps import Warp, flip_euler, warp_motion
from tests.conftest import real_file
from tests.unit.reference import (
    difference_euler_ref,
    forward_filter_ref,
    transition_ref,
    viterbi_ref,
)


def _take(rel: str, drop_first: bool = True) -> Motion:
    m = read_bvh(real_file(rel))
    if drop_first:  # CMU takes start with a T-pose frame
        m = Motion(m.skeleton, m.frame_time, m.values[1:], m.source, m.sha256)
    return m


def _errors(path, truth):
    ok = truth >= 0
    e = np.abs(path[ok] - truth[ok])
    return float(np.median(e)), float(np.percentile(e, 90))


WARPS = {
    "speed": lambda n, other: Warp(name="speed", speed=((0, 1.3), (0.5, 0.75))),
    "step_back": lambda n, other: Warp(name="step_back", step_back=(int(n * 0.6), int(n * 0.25))),
    "corrupt": lambda n, other: Warp(name="corrupt", corrupt=(n // 3, 90)),
    "flips": lambda n, other: Warp(name="flips", flips=0.1),
    "lead_in": lambda n, other: Warp(name="lead_in", lead_in=(other, 360)),
    "early_stop": lambda n, other: Warp(name="early_stop", early_stop=0.6),
    "pause": lambda n, other: Warp(name="pause", pause=(n // 2, 240)),
    "fps30": lambda n, other: Warp(name="fps30", exercise_fps=30),
    "noise3": lambda n, other: Warp(name="noise3", noise_deg=3.0),
}
# p90 bound in template frames (120 fps takes, analysed at 30 fps: 4 frames is one analysis
# frame). Measured: median 0-1 and p90 0-4 for every warp on both pairs.
P90 = {k: 6 for k in ("speed", "step_back", "corrupt", "flips", "lead_in", "early_stop", "pause", "fps30", "noise3")}
PAIRS = {
    "cmu-05_20": ("cmu-cgspeed-mb/05_20.bvh", "cmu-cgspeed-mb/walk.bvh"),
    "wave_hello_1": ("animated-drawings-27j/wave_hello_1.bvh", "animated-drawings-27j/jumping.bvh"),
}


@pytest.fixture(scope="module")
def pairs():
    out = {}
    for key, (t, o) in PAIRS.items():
        out[key] = (_take(t), _take(o))
    return out


@pytest.mark.parametrize("pair", sorted(PAIRS))
@pytest.mark.parametrize("kind", sorted(WARPS))
def test_default_path_stays_near_the_truth(pairs, pair, kind):
    tpl, other = pairs[pair]
    ex, truth = warp_motion(tpl, WARPS[kind](tpl.n_frames, other))
    a = align(tpl, ex)
    med, p90 = _errors(a.viterbi_path, truth)
    assert med <= 2, f"median error {med} frames"
    assert p90 <= P90[kind], f"p90 error {p90} frames"


@pytest.mark.parametrize("kind", ["step_back", "lead_in", "corrupt"])
def test_beats_dtw_where_the_paper_says(pairs, kind):
    """Section 6.1.1: DTW cannot go back in time, is led astray by a late start and by corrupted data."""
    tpl, other = pairs["wave_hello_1"]
    ex, truth = warp_motion(tpl, WARPS[kind](tpl.n_frames, other))
    a = align(tpl, ex)
    _, p90_hmm = _errors(a.viterbi_path, truth)
    _, p90_dtw = _errors(a.dtw_path, truth)
    assert p90_hmm < p90_dtw


def test_euler_flips_break_the_papers_model_not_ours(pairs):
    tpl, other = pairs["wave_hello_1"]
    ex, truth = warp_motion(tpl, WARPS["flips"](tpl.n_frames, other))
    med_paper, _ = _errors(align(tpl, ex, AlignConfig.paper()).viterbi_path, truth)
    med_ours, _ = _errors(align(tpl, ex).viterbi_path, truth)
    assert med_paper > 100 and med_ours <= 2


def test_flip_euler_is_the_same_rotation(rng):
    from pipeline.rotations import EULER_ORDERS, euler_to_quat, quat_angle

    a = rng.uniform(-180, 180, size=(100, 3))
    for order in EULER_ORDERS:
        assert np.all(quat_angle(euler_to_quat(a, order), euler_to_quat(flip_euler(a), order)) < 1e-4)


def test_paper_model_equals_its_formulas():
    """--paper against a dense reference written from eqs. 3, 7, 9, 10, 11, 13, 14 and appendix B."""
    tpl = _take("xia-cmu-skeleton/neutral_01_000.bvh")
    ex = _take("xia-cmu-skeleton/sexy_01_000.bvh")
    tpl = Motion(tpl.skeleton, tpl.frame_time, tpl.values[::3], tpl.source, tpl.sha256)
    ex = Motion(ex.skeleton, ex.frame_time, ex.values[::3], ex.source, ex.sha256)
    a = align(tpl, ex, AlignConfig.paper(), keep_matrices=True)
    joints = [j.name for j in tpl.skeleton.joints if j.parent >= 0 and j.has_rotation]
    assert list(a.joints) == joints  # every rotating joint but the root
    f_t, f_e = pose_features(tpl, a.joints), pose_features(ex, a.joints)
    D = difference_euler_ref(f_t.euler, f_e.euler)  # equal weights, raw Euler differences
    np.testing.assert_allclose(a.D, D, rtol=1e-9)
    E = 1.0 / np.maximum(D, 1e-6)
    E /= E.sum(axis=0, keepdims=True)  # eq. 11
    T = transition_ref(tpl.n_frames, sigma2=5.0, alpha=1.0)  # eq. 10, columns renormalised
    np.testing.assert_allclose(T.sum(axis=0), 1.0)
    P, argmax, _, _ = forward_filter_ref(E, T)  # prior E[:, 0] (eq. 9), then eq. 13
    np.testing.assert_allclose(a.posterior, P, atol=1e-5)
    np.testing.assert_array_equal(a.filtered_path, argmax)  # eq. 14
    np.testing.assert_array_equal(argmax, np.argmax(P, axis=0))
    path, _ = viterbi_ref(np.log(E), T)
    np.testing.assert_array_equal(a.viterbi_path, path)
    mean = (np.arange(P.shape[0])[:, None] * P).sum(0)
    var = ((np.arange(P.shape[0])[:, None] - mean) ** 2 * P).sum(0)
    np.testing.assert_allclose(a.confidence, 1 / np.maximum(var, 1e-6), rtol=1e-3)  # eq. 16
    assert a.path_cost == pytest.approx(D[path, np.arange(D.shape[1])].sum(), rel=1e-9)


def test_paper_model_parks_on_the_template_end(pairs):
    """FINDINGS.md 1, reproduced: renormalised edge columns trap the paper's path on the last frame."""
    tpl = _take("animated-drawings-27j/wave_hello_1.bvh", drop_first=False)
    ex = _take("animated-drawings-27j/wave_hello_2.bvh", drop_first=False)
    paper = align(tpl, ex, AlignConfig.paper())
    ours = align(tpl, ex)
    assert np.mean(paper.viterbi_path == tpl.n_frames - 1) > 0.5
    assert np.mean(ours.viterbi_path == tpl.n_frames - 1) < 0.05


def test_frame_rates_are_handled_by_time(pairs):
    """A 30 fps copy of a 120 fps take: state velocity is template time per exercise time."""
    tpl, _ = pairs["cmu-05_20"]
    ex, truth = warp_motion(tpl, Warp(exercise_fps=30))
    a = align(tpl, ex, replace(AlignConfig(), analysis_fps=None))
    assert a.alpha == pytest.approx(tpl.fps / 30, rel=1e-6)
    assert _errors(a.viterbi_path, truth)[1] <= 4


def test_resampling_is_as_accurate_and_maps_back(pairs):
    tpl, other = pairs["cmu-05_20"]
    ex, truth = warp_motion(tpl, WARPS["speed"](tpl.n_frames, other))
    full = align(tpl, ex, replace(AlignConfig(), analysis_fps=None))
    fast = align(tpl, ex)
    assert len(fast.viterbi_path) == ex.n_frames
    assert _errors(fast.viterbi_path, truth)[1] <= _errors(full.viterbi_path, truth)[1] + 4


def test_motion_weights_favour_moving_joints(pairs):
    tpl = _take("animated-drawings-27j/wave_hello_1.bvh")
    joints = tuple(j.name for j in tpl.skeleton.joints if j.parent >= 0 and j.has_rotation)
    w = dict(zip(joints, joint_weights(pose_features(tpl, joints)), strict=True))
    assert w["RightForeArm"] > 5 * w["LeftUpLeg"] or w["LeftForeArm"] > 5 * w["LeftUpLeg"]
    assert sum(w.values()) == pytest.approx(1.0)


def test_resample_index():
    np.testing.assert_array_equal(resample_index(8, 120, 30), [0, 4])
    np.testing.assert_array_equal(resample_index(5, 30, 60), np.arange(5))
    np.testing.assert_array_equal(resample_index(10, 120, 30), [0, 4, 8])  # the tail keeps its frame
    idx = resample_index(1000, 125, 30)
    assert len(idx) == 240 and idx[-1] <= 999 and np.all(np.diff(idx) > 0)


def test_bad_config():
    with pytest.raises(ParameterError, match="sigma2=0"):
        AlignConfig(sigma2=0).validate()
    with pytest.raises(ParameterError, match="distance='manhattan'"):
        AlignConfig(distance="manhattan").validate()
    with pytest.raises(ParameterError, match="weights="):
        AlignConfig(weights="heavy").validate()
