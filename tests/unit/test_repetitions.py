"""Repetition segmentation: one segment per repetition, whatever the path does at a hold.

Measured against ground truth: synthetic sessions (pipeline.synth, known repetition bounds) and a
real take repeated at three tempos. A segment must overlap its repetition by IoU >= 0.8 and its
session peak (from its rest pose) within 3 degrees of the repetition's true peak (the real take:
of the template's own peak, which it repeats).
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.align import align
from pipeline.bvh import read_bvh
from pipeline.config import CompareConfig
from pipeline.motion import Motion
from pipeline.repetitions import repetitions as segments
from pipeline.rom import range_of_motion
from pipeline.synth import EXERCISES, make_session, make_template
from pipeline.warps import Warp, warp_motion
from tests.conftest import real_file


def iou(seg: tuple[int, int], rep: tuple[int, int]) -> float:
    """``seg`` inclusive, ``rep`` [start, stop)."""
    (s0, e0), (s1, e1) = seg, (rep[0], rep[1] - 1)
    inter = max(0, min(e0, e1) - max(s0, s1) + 1)
    return inter / (max(e0, e1) - min(s0, s1) + 1)


def ramp(a: int, b: int, n: int) -> np.ndarray:
    return np.round(np.linspace(a, b, n)).astype(np.int64)


# ------------------------------------------------------------------------------- paths


def rep_with_deficit() -> np.ndarray:
    """Rest at 42, rise to 60, hold (session never reaches the peak), jump to 120, return to 139."""
    return np.concatenate([np.full(10, 42), ramp(42, 60, 30), np.full(25, 60), ramp(120, 139, 30)])


SPAN = dict(active=(37, 143), n_template_frames=180, gap_frames=8, min_frames=9, smooth_frames=9)


def test_one_segment_per_repetition_through_holds_back_steps_and_unsure_runs():
    rep = rep_with_deficit()
    path = np.concatenate([np.full(60, 41), rep, rep, rep, np.full(60, 138)])
    unsure = np.zeros(len(path), bool)
    starts = [60, 60 + len(rep), 60 + 2 * len(rep)]
    for s in starts:
        unsure[s + 12 : s + 22] = True  # unsure while rising
        unsure[s + 45 : s + 62] = True  # unsure at the hold and across the jump
    back = path.copy()
    b = starts[1] + 50
    back[b : b + 3] = 10  # a brief step back at the hold (more than 40 % of the span)
    back[starts[2] + 70 : starts[2] + 73] = 179  # and a brief forward spike
    got = segments(back, unsure=unsure, **SPAN)
    assert len(got) == 3
    for (f0, f1), s in zip(got, starts, strict=False):
        assert iou((f0, f1), (s, s + len(rep))) >= 0.85  # its first 10 frames at rest may go


def test_idle_before_and_after_is_not_a_repetition():
    rep = rep_with_deficit()
    idle = np.full(90, 138)  # parked at the template's end: looks like a finished repetition
    path = np.concatenate([np.full(90, 40), idle, rep, np.full(90, 40), rep, idle])
    got = segments(path, **SPAN)
    assert len(got) == 2
    assert iou(got[0], (180, 180 + len(rep))) >= 0.85
    assert iou(got[1], (270 + len(rep), 270 + 2 * len(rep))) >= 0.85


def test_pause_mid_repetition_stays_in_one_segment():
    path = np.concatenate([np.full(30, 40), ramp(40, 90, 40), np.full(90, 90), ramp(90, 142, 40), np.full(30, 142)])
    assert segments(path, **SPAN) == [(30, 199)]  # from where it leaves the rest pose


def test_cyclic_wraps_and_fragments():
    cyc = np.tile(np.arange(100), 3)
    assert segments(cyc, n_template_frames=100, gap_frames=8, min_frames=9) == [(0, 99), (100, 199), (200, 299)]
    # A pass that gets through less than 30 % of the span is a fragment, not a repetition.
    frag = np.concatenate([np.arange(100), np.arange(100), np.arange(25)])
    assert segments(frag, n_template_frames=100, gap_frames=8, min_frames=9) == [(0, 99), (100, 199)]
    assert segments(np.full(50, -1), n_template_frames=100) == []


# ------------------------------------------------------------------------------- synthetic sessions

CASES = [
    dict(seed=3, rom_scale=0.55),  # the measured failure: 10 segments for 4 repetitions
    dict(seed=5, rom_scale=1.0),
    dict(seed=6, rom_scale=0.7, speed=0.7),
    dict(seed=6, rom_scale=0.7, speed=1.3),
    dict(seed=7, rom_scale=0.6, pause_s=2.0),
    dict(seed=12, rom_scale=0.8, glitch=(7.0, 0.3)),  # the glitch hits the elbow mid-repetition
    dict(seed=9, rom_scale=0.6, fps=60),
]


@pytest.fixture(scope="module")
def elbow_template():
    return make_template(EXERCISES["elbow_flexion"])


@pytest.mark.parametrize("case", CASES, ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
def test_synthetic_repetitions_match_the_truth(elbow_template, case):
    spec = EXERCISES["elbow_flexion"]
    session, truth = make_session(spec, n_reps=4, **case)
    a = align(elbow_template, session)
    rom = range_of_motion(session, elbow_template, a.viterbi_path, exercise="x", unsure=a.unsure, config=CompareConfig(rom_reference="active"))
    elbow = rom[rom["joint"] == "LeftForeArm"]
    assert len(elbow) == truth.n_reps
    peak = -spec.peak("LeftForeArm", "Y")  # the elbow's hinge turns this far at full range
    for row, (b0, b1), rom_k in zip(elbow.itertuples(), truth.rep_bounds, truth.rep_rom, strict=False):
        assert iou((row.frame_start, row.frame_end), (b0, b1)) >= 0.8
        assert row.session_peak_deg == pytest.approx(peak * rom_k, abs=3.0)
    assert (elbow["frame_start"].to_numpy()[1:] > elbow["frame_end"].to_numpy()[:-1]).all()


# ------------------------------------------------------------------------------- a real take


def test_real_take_repeated_three_times_gives_three_repetitions():
    take = read_bvh(real_file("bandai-namco/dataset-2_raise-up-both-hands_normal_001.bvh"))
    parts, bounds, t = [np.repeat(take.values[:1], 30, axis=0)], [], 30  # 1 s standing first
    for k, speed in enumerate((1.0, 0.8, 1.25)):
        ex, _ = warp_motion(take, Warp(speed=speed, noise_deg=0.5, seed=k))
        parts.append(ex.values)
        bounds.append((t, t + ex.n_frames))
        t += ex.n_frames
    parts.append(np.repeat(take.values[-1:], 30, axis=0))  # and 1 s after
    session = Motion(skeleton=take.skeleton, frame_time=take.frame_time, values=np.concatenate(parts))
    a = align(take, session)
    rom = range_of_motion(session, take, a.viterbi_path, exercise="raise", unsure=a.unsure, config=CompareConfig(rom_reference="active"))
    for joint in ("UpperArm_L", "UpperArm_R"):
        rows = rom[rom["joint"] == joint]
        assert len(rows) == 3, rows[["frame_start", "frame_end"]]
        for row, (b0, b1) in zip(rows.itertuples(), bounds, strict=False):
            assert iou((row.frame_start, row.frame_end), (b0, b1)) >= 0.8
            # each repetition is the template itself (warped in time, 0.5 degrees of noise)
            assert row.template_peak_deg > 60 and abs(row.deficit_deg) <= 3.0


# ------------------------------------------------------------------------------- rests, cycles


def test_rests_end_a_repetition_and_their_frames_belong_to_none():
    # a pass, a rest matched to the template's end, and a pass that starts too far on for the
    # path's fall to be a restart (38 of the span's 107 frames; a restart needs 40 %)
    path = np.concatenate([ramp(37, 143, 60), np.full(15, 143), ramp(105, 143, 30)])
    assert len(segments(path, **SPAN)) == 1
    got = segments(path, rests=[(60, 75)], **SPAN)
    assert len(got) == 2
    assert got[0][1] < 60 and got[1][0] >= 75  # the rest's frames are in neither


def test_one_per_stretch_counts_stretches_between_rests_not_passes():
    cycle = np.concatenate([ramp(37, 143, 25), ramp(37, 143, 25)])  # two passes of a cyclic template
    stuck = np.full(60, 90)  # and a stretch whose path stays on one cycle
    path = np.concatenate([cycle, cycle, np.full(15, 143), stuck, np.full(15, 143), cycle])
    rests = [(100, 115), (175, 190)]
    assert len(segments(path, rests=rests, **SPAN)) == 6  # passes: 4, then none, then 2
    got = segments(path, rests=rests, one_per_stretch=True, **SPAN)
    assert got == [(0, 99), (115, 174), (190, 239)]


def test_a_cyclic_template_is_one_whose_key_joint_turns_back_again_and_again():
    from pipeline.rom import _cyclic

    t = np.linspace(0, 1, 120)
    cfg = CompareConfig()
    raise_ = 90 * np.sin(np.pi * t) ** 2  # up and down: turns back once
    wave = 60 + 15 * np.sin(2 * np.pi * 4 * t)  # an arm held up, the forearm waving 4 times
    small = 60 + 3 * np.sin(2 * np.pi * 4 * t)  # the same, smaller than cycle_deg: a tremor
    two = 90 * np.sin(2 * np.pi * t) ** 2  # two raises in the take: up, down, up, down
    assert not _cyclic([raise_], cfg) and not _cyclic([small, raise_], cfg)
    assert _cyclic([raise_, wave], cfg) and _cyclic([two], cfg)


def _composed(takes: list[Motion], hold: int = 15) -> Motion:
    """The takes back to back as the Bandai protocol composes them: each next take's root
    path shifted in X/Z to go on from the last frame, ``hold`` frames holding the last pose."""
    sk = takes[0].skeleton
    cols = [(j.column("Xposition"), j.column("Zposition")) for j in sk.joints if j.has_position]
    parts = [takes[0].values]
    for take in takes[1:]:
        v = take.values.copy()
        for cx, cz in cols:
            v[:, cx] += parts[-1][-1, cx] - v[0, cx]
            v[:, cz] += parts[-1][-1, cz] - v[0, cz]
        parts += [np.repeat(parts[-1][-1:], hold, axis=0), v]
    return Motion(skeleton=sk, frame_time=takes[0].frame_time, values=np.concatenate(parts))


@pytest.mark.parametrize(
    "content, style",
    [
        ("wave-left-hand", "masculine"),  # the path jumps among the wave's cycles (16 counted before)
        ("walk-turn-left", "elderly"),  # a take walks the template through almost twice (17 before)
        ("raise-up-both-hands", "feminine"),  # raises the forearms, not the arms (5 before)
    ],
)
def test_three_real_takes_back_to_back_are_three_repetitions(content, style):
    from pipeline.analysis import analyse_session
    from pipeline.templates import load_library
    from tests.conftest import bandai_file

    lib = load_library(bandai_file("templates/walk.bvh").parent)
    a, b = (read_bvh(bandai_file(f"sessions/{content}/{style}_{n}.bvh")) for n in ("002", "003"))
    want = content.replace("-", "_")
    for session, n in ((a, 1), (_composed([a, b, a]), 3)):
        res = analyse_session(session, lib, session_id="s" * 16)
        assert res.recognition.exercise == want
        rom = res.tables["range_of_motion"].to_pandas()
        assert rom.groupby("joint").size().tolist() == [n] * rom["joint"].nunique()
