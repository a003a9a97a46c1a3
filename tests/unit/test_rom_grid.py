"""Range of motion on known answers (issue 11): a fixed subset of the 576-case grid.

Each case (:mod:`pipeline.synth_rom`) changes one joint of one skeleton family by a known
deficit; the template and the session go through the path ``vtrainer feedback`` takes (write
BVH, read it back, :func:`pipeline.align.align` with the default model,
:func:`pipeline.analysis.compare` with the default :class:`~pipeline.config.CompareConfig`). The
truth is the moved bone's angle from its rest direction by forward kinematics on the noiseless
recordings. The full grid and its table: ``python benchmarks/rom_grid.py``.

The subset: both skeleton families x the four movements x two cases each, every deficit of the
grid on each family, noise 0, 1 and 3 degrees (jitter and drift), 1 and 3 repetitions, 0.7x
and 1.3x speed. Asserted as in the issue's "Done when": mean absolute error <= 1 degree and
worst <= 5; no message in the wrong direction; every true deficit >= threshold + 2 said; no
message on a joint nobody changed; at most one message on the changed joint; the repetitions
counted right.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.align import AlignConfig, align
from pipeline.analysis import compare
from pipeline.bvh import read_bvh
from pipeline.bvh_write import write_bvh
from pipeline.config import CompareConfig
from pipeline.errors import ParameterError
from pipeline.rotations import quat_angle
from pipeline.synth import cmu_skeleton
from pipeline.synth_rom import (
    GRID_DEFICITS,
    MOVEMENTS,
    RomCase,
    bandai_skeleton,
    bone_excursion,
    make_rom_case,
    rom_grid,
)
from tests.conftest import real_file

THRESHOLD = CompareConfig().threshold_deg

# (skeleton, movement, deficit, noise, reps, speed): each family sees every deficit, each
# movement a case with 3 degrees of noise and 3 repetitions
SUBSET = [
    ("bandai", "elbow_flexion", 45.0, 3.0, 3, 0.7),
    ("bandai", "elbow_flexion", -10.0, 0.0, 1, 1.3),
    ("bandai", "knee_flexion", 10.0, 3.0, 3, 1.3),
    ("bandai", "knee_flexion", 60.0, 1.0, 1, 0.7),
    ("bandai", "shoulder_abduction", -30.0, 3.0, 3, 0.7),
    ("bandai", "shoulder_abduction", 25.0, 1.0, 1, 1.3),
    ("bandai", "hip_abduction", 25.0, 3.0, 3, 1.3),
    ("bandai", "hip_abduction", 45.0, 0.0, 1, 0.7),
    ("cmu", "elbow_flexion", 10.0, 3.0, 1, 1.3),
    ("cmu", "elbow_flexion", 45.0, 0.0, 1, 0.7),
    ("cmu", "knee_flexion", -30.0, 3.0, 1, 0.7),
    ("cmu", "shoulder_abduction", 60.0, 3.0, 3, 1.3),
    ("cmu", "shoulder_abduction", 25.0, 1.0, 1, 0.7),
    ("cmu", "hip_abduction", -10.0, 1.0, 1, 1.3),
]


def direction(text: str) -> int:
    """+1: the message asks for more range, -1: for less, 0: a bottom or another fault."""
    t = text.lower()
    if "at the bottom" in t or "between repetitions" in t or t.startswith("turn"):
        return 0
    if " less " in t or t.startswith(("straighten", "lower")):
        return -1
    return 1 if ("further" in t or "higher" in t or " more" in t) else 0


def judge(case: RomCase, tmp_path) -> dict:
    template, session, truth = make_rom_case(case)
    write_bvh(template, tmp_path / "template.bvh")
    write_bvh(session, tmp_path / "session.bvh")
    t, s = read_bvh(tmp_path / "template.bvh"), read_bvh(tmp_path / "session.bvh")
    a = align(t, s, AlignConfig())
    _, rom, fb = compare(s, t, a.viterbi_path, a.unsure, exercise="x")
    rows = rom[rom["joint"] == truth.joint]
    mine = fb[fb["skeleton_joint"] == truth.joint]
    return {
        "truth": float(np.median(truth.deficit_deg)),
        "measured": float(np.median(rows["deficit_deg"])) if len(rows) else math.nan,
        "per_rep": (rows["deficit_deg"].to_numpy(), truth.deficit_deg),
        "n_segments": len(rows),
        "n_reps": truth.n_reps,
        "mine": mine,
        "others": fb[fb["skeleton_joint"] != truth.joint],
    }


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = {}
    for k, (sk, mv, d, nz, reps, sp) in enumerate(SUBSET):
        case = RomCase(skeleton=sk, movement=mv, deficit_deg=d, noise_deg=nz, n_reps=reps, speed=sp, seed=100 + k)
        out[case.label] = judge(case, tmp_path_factory.mktemp(f"case{k}"))
    return out


def test_the_subset_covers_the_grid_axes():
    assert {(sk, mv) for sk, mv, *_ in SUBSET} == {(sk, mv) for sk in ("cmu", "bandai") for mv in MOVEMENTS}
    for sk in ("cmu", "bandai"):
        assert {d for s, _, d, *_ in SUBSET if s == sk} == set(GRID_DEFICITS)
    assert {nz for *_, nz, _, _ in SUBSET} == {0.0, 1.0, 3.0}
    assert {r for *_, r, _ in SUBSET} == {1, 3} and {sp for *_, sp in SUBSET} == {0.7, 1.3}


def test_deficit_error_bounds(results):
    err = np.array([r["measured"] - r["truth"] for r in results.values()])
    assert np.isfinite(err).all(), {k: r["measured"] for k, r in results.items()}
    assert np.mean(np.abs(err)) <= 1.0, dict(zip(results, np.round(err, 2), strict=True))
    assert np.max(np.abs(err)) <= 5.0, dict(zip(results, np.round(err, 2), strict=True))
    for label, r in results.items():  # every repetition, not only the median
        measured, truth = r["per_rep"]
        if len(measured) == len(truth):
            assert np.max(np.abs(measured - truth)) <= 5.0, (label, measured, truth)


def test_messages_point_the_right_way_once_and_only_on_the_changed_joint(results):
    for label, r in results.items():
        texts = r["mine"]["text"].tolist()
        assert len(texts) <= 1, (label, texts)
        assert r["others"].empty, (label, r["others"]["text"].tolist())
        sign = int(np.sign(r["truth"]))
        assert all(direction(t) == sign for t in texts), (label, r["truth"], texts)
        if abs(r["truth"]) >= THRESHOLD + 2:
            assert len(texts) == 1, (label, r["truth"], r["measured"])
            m = r["mine"].iloc[0]
            assert m.kind == "range" and m.threshold_deg == THRESHOLD
            assert m.degrees == pytest.approx(abs(r["measured"]), abs=1e-9)


def test_repetitions_are_counted(results):
    assert {k: r["n_segments"] for k, r in results.items()} == {k: r["n_reps"] for k, r in results.items()}


def test_a_third_of_the_range_still_counts_every_repetition(tmp_path):
    # The grid case the path alone cut into one repetition: the session reaches 30 of the
    # template's 90 degrees, so pose-similarity alignment walks a sixth of the template and
    # back; each excursion of the elbow from neutral is a repetition.
    case = RomCase(skeleton="cmu", movement="elbow_flexion", deficit_deg=60.0, noise_deg=3.0, n_reps=3, speed=1.3, seed=71)
    r = judge(case, tmp_path)
    assert r["n_segments"] == 3
    measured, truth = r["per_rep"]
    np.testing.assert_allclose(measured, truth, atol=2.0)
    assert r["mine"]["text"].tolist() == ["Bend your left elbow 60 degrees further at the top of each repetition"]


# ------------------------------------------------------------------------------ the generator


def test_grid_size_and_truth_by_forward_kinematics():
    grid = rom_grid()
    assert len(grid) == 576 and len({c.label for c in grid}) == 576
    for sk in ("cmu", "bandai"):
        for mv, move in MOVEMENTS.items():
            template, session, truth = make_rom_case(RomCase(skeleton=sk, movement=mv, deficit_deg=25.0, n_reps=3))
            # the requested angle is the bone's: the truth is measured, and agrees
            assert truth.template_peak_deg == pytest.approx(move.template_peak_deg, abs=0.1), (sk, mv)
            np.testing.assert_allclose(truth.session_peak_deg, move.template_peak_deg - 25.0, atol=0.1)
            assert truth.n_reps == 3
            lead = round(2.0 * session.fps)
            assert np.max(bone_excursion(session, truth.joint, truth.child)[:lead]) < 1e-6  # 2 s standing


def test_noise_jitters_and_drifts():
    case = RomCase(skeleton="bandai", movement="elbow_flexion", deficit_deg=10.0, noise_deg=3.0, seed=4)
    clean = RomCase(skeleton="bandai", movement="elbow_flexion", deficit_deg=10.0, noise_deg=0.0, seed=4)
    noisy, clean_t = make_rom_case(case)[1], make_rom_case(clean)[1]
    q = noisy.quaternions()[:, noisy.skeleton.index("Chest")]
    q0 = clean_t.quaternions()[:, clean_t.skeleton.index("Chest")]
    err = quat_angle(q, q0)
    jump = quat_angle(q[1:], q[:-1])
    assert 1.5 < np.sqrt(np.mean(jump**2)) / np.sqrt(2) < 6.0  # frame-to-frame jitter ~ 3 degrees
    slow = np.convolve(err, np.ones(30) / 30, mode="valid")
    assert slow[-1] > 0.3  # and a slow part that does not average away


def test_bad_cases():
    with pytest.raises(ParameterError, match="skeleton='xia'"):
        RomCase(skeleton="xia", movement="elbow_flexion", deficit_deg=10.0)
    with pytest.raises(ParameterError, match=r"deficit_deg=90.0, must leave a session peak in \(0, 170\]"):
        RomCase(skeleton="cmu", movement="elbow_flexion", deficit_deg=90.0)
    with pytest.raises(ParameterError, match="noise_deg=-1"):
        RomCase(skeleton="cmu", movement="elbow_flexion", deficit_deg=10.0, noise_deg=-1.0)


# ------------------------------------------------------------------------------ the real families


@pytest.mark.shared
@pytest.mark.parametrize(
    ("family", "rel"),
    [("bandai", "bandai-namco/dataset-2_raise-up-both-hands_normal_001.bvh"), ("cmu", "xia-cmu-skeleton/neutral_01_000.bvh")],
)
def test_generator_skeletons_are_the_real_families(family, rel):
    real = read_bvh(real_file(rel)).skeleton
    made = {"bandai": bandai_skeleton, "cmu": cmu_skeleton}[family]()
    assert made.names == real.names
    assert [j.parent for j in made.joints] == [j.parent for j in real.joints]
    assert [j.channels for j in made.joints] == [j.channels for j in real.joints]
    if family == "bandai":  # the offsets as the dataset writes them, rounded to 0.1 mm
        np.testing.assert_allclose([j.offset for j in made.joints], [j.offset for j in real.joints], atol=0.05)


@pytest.mark.shared
def test_a_case_on_the_real_bandai_hierarchy(tmp_path):
    real = read_bvh(real_file("bandai-namco/dataset-2_raise-up-both-hands_normal_001.bvh")).skeleton
    case = RomCase(skeleton="bandai", movement="shoulder_abduction", deficit_deg=25.0, noise_deg=1.0, n_reps=3, seed=7)
    template, session, truth = make_rom_case(case, skeleton=real)
    assert template.skeleton is real and session.skeleton is real
    write_bvh(template, tmp_path / "t.bvh")
    write_bvh(session, tmp_path / "s.bvh")
    t, s = read_bvh(tmp_path / "t.bvh"), read_bvh(tmp_path / "s.bvh")
    a = align(t, s)
    _, rom, fb = compare(s, t, a.viterbi_path, a.unsure, exercise="x")
    rows = rom[rom["joint"] == truth.joint]
    assert len(rows) == 3
    np.testing.assert_allclose(rows["deficit_deg"], truth.deficit_deg, atol=3.0)
    assert fb["text"].tolist() == ["Raise your left arm 25 degrees higher at the top of each repetition"]
