"""Routines: a session cut into the exercises it holds (pipeline.segments, through recognize).

The partition kernel against brute force, the rest-pose cut candidates against a frame-by-frame
reference, synthetic routines with and without a pause between exercises, a one-exercise
session that keeps the one-segment judgement, and a routine composed from real Bandai takes.
"""

from __future__ import annotations

import itertools
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.bvh import read_bvh
from pipeline.bvh_write import write_bvh
from pipeline.config import FreezeConfig, RecognitionConfig, SegmentConfig
from pipeline.motion import Motion
from pipeline.recognize import recognize
from pipeline.segments import cheapest_partition, main_segment, rest_points, splice_points
from pipeline.signature import KEY_POINTS, activity_bouts, body_frame, freezes
from pipeline.synth import EXERCISES, make_session, make_template
from pipeline.templates import load_library

SPECS = dict(EXERCISES)


def _join(*motions: Motion) -> tuple[Motion, list[int]]:
    """One recording of ``motions`` played one after another; the first frame of each."""
    starts = np.cumsum([0, *(m.n_frames for m in motions)])[:-1]
    values = np.concatenate([m.values for m in motions])
    first = motions[0]
    return Motion(first.skeleton, first.frame_time, values, "<routine>", ""), [int(s) for s in starts]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("templates")
    for name in ("elbow_flexion", "squat", "shoulder_abduction"):
        write_bvh(make_template(SPECS[name], seed=1), root / f"{name}.bvh")
    return load_library(root)


# ------------------------------------------------------------------------ the partition kernel


def _brute_force(n, cost, join):
    best, arg = np.inf, None
    for mask in itertools.product([False, True], repeat=n - 1):
        starts = [0, *(k + 1 for k, cut in enumerate(mask) if cut)]
        runs = [(a, b - 1) for a, b in zip(starts, [*starts[1:], n], strict=True)]
        c = sum(cost(*r) + join(prev, r) for prev, r in zip([None, *runs[:-1]], runs, strict=True))
        if c < best:
            best, arg = c, runs
    return best, arg


@pytest.mark.parametrize("seed", range(16))
def test_cheapest_partition_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    table = rng.uniform(0, 10, size=(n, n)) * (1 + np.arange(n))[None, :]
    forbidden = rng.uniform(size=(n, n)) < 0.2
    np.fill_diagonal(forbidden, False)  # a single item is always allowed
    # the cost of two runs side by side depends on both (a pair may also be forbidden)
    pair = rng.uniform(0, 3, size=(n, n, n))
    no_pair = rng.uniform(size=(n, n, n)) < 0.15

    def cost(i, j):
        return np.inf if forbidden[i, j] else float(table[i, j])

    def join(prev, run):
        if prev is None:
            return float(pair[0, 0, run[1]])
        return np.inf if no_pair[prev[0], run[0], run[1]] else float(pair[prev[0], run[0], run[1]])

    want, _ = _brute_force(n, cost, join)
    if not np.isfinite(want):
        with pytest.raises(ValueError, match="no partition"):
            cheapest_partition(n, cost, join)
        return
    runs = cheapest_partition(n, cost, join)
    assert [a for a, _ in runs][0] == 0 and runs[-1][1] == n - 1
    assert all(b + 1 == c for (_, b), (c, _) in zip(runs[:-1], runs[1:], strict=True))
    got = sum(cost(*r) + join(prev, r) for prev, r in zip([None, *runs[:-1]], runs, strict=True))
    assert got == pytest.approx(want)


def test_cheapest_partition_with_no_allowed_run_is_an_error():
    with pytest.raises(ValueError, match="no partition of 2 items"):
        cheapest_partition(2, lambda i, j: np.inf, lambda before, run: 0.0)
    with pytest.raises(ValueError, match="no partition of 2 items"):  # every run allowed, no pair of them
        cheapest_partition(2, lambda i, j: np.inf if (i, j) == (0, 1) else 1.0, lambda before, run: 0.0 if before is None else np.inf)
    assert cheapest_partition(0, lambda i, j: 0.0, lambda before, run: 0.0) == []


# ------------------------------------------------------------------------ rest-pose candidates


def _rest_points_reference(motion, bouts, still, config):
    """Frame by frame: the limbs' mean distance from their median resting pose, its local
    minima deep enough and far enough from the bout's ends, the deepest first."""
    sc = config.segments
    pts = body_frame(motion, smooth_s=config.motion.smooth_s).points
    limbs = [k for k, name in enumerate(KEY_POINTS) if name != "head"]
    still_frames = [f for a, b in still for f in range(a, b)]
    if len(still_frames) < 3:  # no freeze: the stillest 5 % of frames
        speed = [0.0] + [sum(np.linalg.norm(pts[f, k] - pts[f - 1, k]) for k in limbs) for f in range(1, motion.n_frames)]
        still_frames = [f for f in range(motion.n_frames) if speed[f] <= np.percentile(speed, 5)]
    rest = np.median(pts[still_frames][:, limbs], axis=0)
    dist = [float(np.mean([np.linalg.norm(pts[f, k] - rest[i]) for i, k in enumerate(limbs)])) for f in range(motion.n_frames)]
    gap = round(sc.min_s * motion.fps)
    out = []
    for a, b in bouts:
        d = dist[a:b]
        if len(d) < 2 * gap + 1:
            continue
        top = np.percentile(d, 95)
        cands = [p for p in range(1, len(d) - 1) if d[p] <= d[p - 1] and d[p] < d[p + 1] and d[p] <= sc.rest_depth * top and gap <= p <= len(d) - gap]
        kept = []
        for p in sorted(cands, key=lambda p: (d[p], p)):
            if all(abs(p - q) >= gap for q in kept):
                kept.append(p)
        out += sorted(a + p for p in kept)
    return out


def test_rest_points_match_the_frame_by_frame_reference():
    squats, _ = make_session(SPECS["squat"], n_reps=4, idle_start_s=1.5, idle_end_s=0.0, speed_jitter=0.0, seed=3)
    arms, _ = make_session(SPECS["shoulder_abduction"], n_reps=3, idle_start_s=0.0, idle_end_s=1.5, seed=4)
    motion, starts = _join(squats, arms)
    config = RecognitionConfig()
    freeze = FreezeConfig()
    bouts = activity_bouts(motion, freeze, min_bout_s=config.motion.min_bout_s)
    idle = [(0, int(1.5 * motion.fps)), (motion.n_frames - int(1.5 * motion.fps), motion.n_frames)]
    for still in (freezes(motion, freeze), idle, []):
        assert rest_points(motion, bouts, still, config) == _rest_points_reference(motion, bouts, still, config)
    got = rest_points(motion, bouts, idle, config)
    # the squats pass through standing between repetitions and into the arm raises
    assert any(abs(f - starts[1]) <= 0.5 * motion.fps for f in got), (got, starts)


# ------------------------------------------------------------------------ synthetic routines


@pytest.mark.parametrize("pause_s", [2.0, 0.0])
def test_a_synthetic_routine_is_cut_into_its_exercises(library, pause_s):
    half = pause_s / 2
    squats, _ = make_session(SPECS["squat"], n_reps=4, idle_start_s=1.5, idle_end_s=half, seed=21)
    arms, _ = make_session(SPECS["shoulder_abduction"], n_reps=3, idle_start_s=half, idle_end_s=1.0, seed=22)
    elbows, _ = make_session(SPECS["elbow_flexion"], n_reps=3, idle_start_s=half, idle_end_s=1.5, seed=23)
    motion, starts = _join(squats, arms, elbows)
    r = recognize(motion, library)
    named = [s for s in r.segments if s.exercise is not None]
    assert [s.exercise for s in named] == ["squat", "shoulder_abduction", "elbow_flexion"], [(s.start, s.stop, s.exercise, s.decision.reason) for s in r.segments]
    # boundaries within half a second of where the next exercise starts moving
    # (anywhere in the idle between them, the idle standing of the last repetition included)
    for seg, start in zip(named[1:], starts[1:], strict=True):
        idle = (start - (half + 1.0) * motion.fps, start + half * motion.fps)
        assert idle[0] - 0.5 * motion.fps <= seg.start <= idle[1] + 0.5 * motion.fps, (seg.start, start)
    # the spans tile the recording; recognitions keeps the longest (the four squats)
    assert r.segments[0].span_start == 0 and r.segments[-1].span_stop == motion.n_frames
    assert all(a.span_stop == b.span_start for a, b in itertools.pairwise(r.segments))
    assert main_segment(r.segments).exercise == r.exercise == "squat"


def test_an_unknown_exercise_inside_a_routine_is_no_exercise(library):
    from pipeline.synth import EXTRA_ACTIONS

    squats, _ = make_session(SPECS["squat"], n_reps=4, idle_start_s=1.5, idle_end_s=1.0, seed=31)
    necks, _ = make_session(EXTRA_ACTIONS["neck_rotation"], n_reps=3, idle_start_s=1.0, idle_end_s=1.5, seed=32)
    motion, starts = _join(squats, necks)
    r = recognize(motion, library)
    assert [s.exercise for s in r.segments] == ["squat", None], [(s.start, s.stop, s.exercise, s.decision.reason) for s in r.segments]
    assert r.segments[1].start >= starts[1]


def test_one_exercise_keeps_the_one_segment_judgement(library):
    s, _ = make_session(SPECS["elbow_flexion"], n_reps=5, pause_s=1.5, seed=41)
    on = recognize(s, library)
    off = recognize(s, library, RecognitionConfig(segments=SegmentConfig(enabled=False)))
    assert len(on.segments) == len(off.segments) == 1
    assert on.exercise == off.exercise == "elbow_flexion"
    np.testing.assert_equal(on.scores, off.scores)  # (NaN ratios of incompatible exercises equal too)
    assert on.segments[0].bouts == off.segments[0].bouts
    paper = recognize(s, library, RecognitionConfig.paper())
    assert len(paper.segments) == 1 and (paper.segments[0].start, paper.segments[0].stop) == (0, s.n_frames)


def test_a_long_set_prices_few_pieces(library, monkeypatch):
    """A set passes through its resting pose at every repetition; those are no candidate cut
    when the movement on both sides looks the same, so a long set costs signatures in
    proportion to its repetitions, not to their square (issue 23: 1,383 signatures, 58 s of
    CPU for a 3,000-frame set before)."""
    import pipeline.segments as S

    s, _ = make_session(SPECS["elbow_flexion"], n_reps=30, idle_start_s=2.0, idle_end_s=2.0, seed=43)
    calls = []
    real = S.bout_signatures
    monkeypatch.setattr(S, "bout_signatures", lambda *a, **k: calls.append(1) or real(*a, **k))
    rests = rest_points(s, activity_bouts(s, FreezeConfig()) or [(0, s.n_frames)], freezes(s, FreezeConfig()), RecognitionConfig())
    r = recognize(s, library)
    assert len(rests) >= 20  # a resting pose at (nearly) every repetition
    assert [g.exercise for g in r.segments] == ["elbow_flexion"]
    assert len(calls) <= 4 * len(rests), (len(calls), len(rests))


@pytest.mark.parametrize("seed", [52, 3, 5])
def test_a_glitch_inside_one_exercise_is_no_segment_of_its_own(library, seed):
    # a dropout of half a second (random angles) in the middle of a set, no pause around it: the
    # set stays one segment. Its frames jump (splices), so the glitch is cut off at its own
    # edges, and a refused stretch that short between two parts of one set is the set's (seeds 3
    # and 5). Without the jumps the stretch around the dropout moved other limbs, unlike every
    # exercise, and was cut off as no exercise, 4 s of it (seed 52)
    s, truth = make_session(SPECS["shoulder_abduction"], n_reps=6, idle_start_s=1.0, idle_end_s=1.0, glitch=(6.0, 0.5), seed=seed)
    assert truth.glitch_frames is not None
    r = recognize(s, library)
    assert [g.exercise for g in r.segments] == ["shoulder_abduction"], [(g.start, g.stop, g.exercise, g.decision.best) for g in r.segments]
    if seed == 52:
        off = recognize(s, library, RecognitionConfig(segments=SegmentConfig(splice_deg=0.0)))
        assert [g.exercise for g in off.segments] == ["shoulder_abduction", None, "shoulder_abduction"]


@pytest.mark.parametrize("seed", [2, 8, 10])
def test_a_pause_inside_a_set_is_part_of_the_set(library, seed):
    # five squats with a 4 s pause after the third, capture noise over it (no freeze): the
    # pause moves no limb and was judged a refused segment of its own, between two of squats
    s, _ = make_session(SPECS["squat"], n_reps=5, speed=1.09, rom_scale=0.76, pause_s=4.0, seed=seed)
    r = recognize(s, library)
    assert [g.exercise for g in r.segments] == ["squat"], [(g.start, g.stop, g.exercise) for g in r.segments]


def test_segment_settings_are_checked():
    from pipeline.errors import ParameterError

    with pytest.raises(ParameterError, match="rest_depth"):
        SegmentConfig(rest_depth=1.5)
    with pytest.raises(ParameterError, match="max_cuts"):
        SegmentConfig(max_cuts=-1)
    assert RecognitionConfig.paper().segments.enabled is False


# ------------------------------------------------------------------------ real takes


def _compose(motions: list[Motion], holds) -> tuple[Motion, list[int]]:
    """Takes played one after another as the routines benchmark composes them: each root path
    starts where the previous one ended, each take's last pose held ``holds[k]`` frames."""
    root = next(cols for j in motions[0].skeleton.joints if {"Xposition", "Zposition"} <= set(j.channels)
                for cols in [[j.channel_start + j.channels.index(c) for c in ("Xposition", "Zposition")]]
                if np.ptp(motions[0].values[:, cols], axis=0).max() > 0)  # fmt: skip
    parts, offset = [], np.zeros(2)
    for m, hold in zip(motions, holds, strict=True):
        v = m.values.copy()
        v[:, root] += offset - v[0, root]
        v = np.concatenate([v, np.repeat(v[-1:], hold, axis=0)])
        offset = v[-1, root]
        parts.append(Motion(m.skeleton, m.frame_time, v))
    return _join(*parts)


_CLOSED_SET = ("raise_up_right_hand", "wave_right_hand", "raise_up_left_hand", "wave_left_hand", "raise_up_both_hands",
               "wave_both_hands", "walk", "run", "walk_turn_left", "walk_turn_right")  # fmt: skip


def _bandai_library(names) -> object:
    from tests.conftest import bandai_file

    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            os.symlink(bandai_file(f"templates/{name}.bvh"), Path(tmp) / f"{name}.bvh")
        return load_library(tmp)


def test_a_routine_of_real_bandai_takes():
    # a patient in the elderly style: two right-hand raises, a pause, a walk, straight into the
    # both-hands raise; the library holds the therapist's normal takes of three of them
    from tests.conftest import bandai_file

    takes = [
        ("raise_up_right_hand", "sessions/raise-up-right-hand/elderly_002.bvh"),
        ("raise_up_right_hand", "sessions/raise-up-right-hand/elderly_003.bvh"),
        # (elderly_002's walk bends left before it ends: a walk that turns, which this library
        # does not hold; see test_a_walk_that_turns_is_not_cut_into_a_walk)
        ("walk", "sessions/walk/elderly_003.bvh"),
        ("raise_up_both_hands", "sessions/raise-up-both-hands/elderly_002.bvh"),
    ]
    motions = [read_bvh(bandai_file(f)) for _, f in takes]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("raise_up_right_hand", "walk", "raise_up_both_hands"):
            os.symlink(bandai_file(f"templates/{name}.bvh"), Path(tmp) / f"{name}.bvh")
        lib = load_library(tmp)
    # as the routines benchmark composes them: the last pose held 15 frames between the takes
    # of a set, 45 frames between exercises, none before the last (it starts at once)
    motion, starts = _compose(motions, (15, 45, 0, 0))
    r = recognize(motion, lib)
    named = [s.exercise for s in r.segments if s.exercise is not None]
    assert named == ["raise_up_right_hand", "walk", "raise_up_both_hands"], [(s.start, s.stop, s.exercise, s.decision.reason) for s in r.segments]
    # nine frames in ten of the takes (the holds between exercises left out) in a segment of
    # their exercise, and each exercise's first segment within a second of where it starts
    truth = np.full(motion.n_frames, "", dtype=object)
    for (exercise, _), start, m in zip(takes, starts, motions, strict=True):
        truth[start : start + m.n_frames + (15 if start == 0 else 0)] = exercise
    said = np.full(motion.n_frames, None, dtype=object)
    for seg in r.segments:
        said[seg.start : seg.stop] = seg.exercise
    scored = truth != ""
    assert np.mean(said[scored] == truth[scored]) >= 0.9
    for exercise, start in (("walk", starts[2]), ("raise_up_both_hands", starts[3])):
        first = next(s for s in r.segments if s.exercise == exercise)
        assert abs(first.start - start) <= 1.5 * motion.fps, (exercise, first.start, start)


@pytest.mark.parametrize("take", ["active_002", "feminine_002", "masculine_003", "youthful_002"])
def test_a_walk_that_turns_is_not_cut_into_a_walk(take):
    # the library (the benchmark's open set) has a straight walk and no walk turning right: a
    # turning walk is no exercise of it, even where its straight stretches look like the walk
    from tests.conftest import bandai_file

    motion = read_bvh(bandai_file(f"sessions/walk-turn-right/{take}.bvh"))
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("walk", "run", "wave_both_hands", "wave_left_hand", "raise_up_both_hands", "raise_up_left_hand", "walk_turn_left"):
            os.symlink(bandai_file(f"templates/{name}.bvh"), Path(tmp) / f"{name}.bvh")
        lib = load_library(tmp)
    r = recognize(motion, lib)
    assert r.exercise is None, [(g.start, g.stop, g.exercise) for g in r.segments]
    assert [g.exercise for g in r.segments] == [None]


_ARM_CONTENTS = ("raise-up-right-hand", "wave-right-hand", "raise-up-left-hand", "wave-left-hand", "raise-up-both-hands", "wave-both-hands")
_STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")


@pytest.mark.parametrize("content", _ARM_CONTENTS)
def test_a_wave_waves_and_a_raise_does_not_in_every_style(content):
    # the rule behind SegmentConfig.wave_reversals, on every dev take and the template: a
    # moving arm of a wave changes direction many times a repetition, a raise's few times
    from pipeline.config import RecognitionConfig
    from pipeline.segments import _structure, _waving, bout_signatures
    from tests.conftest import bandai_file

    cfg = RecognitionConfig()
    want = (content.startswith("wave"),)
    template = bandai_file(f"templates/{content.replace('-', '_')}.bvh")
    # every take of the content, two or more in each style (the takes' numbers differ by style)
    files = [template] + sorted((template.parents[1] / "sessions" / content).glob("*.bvh"))
    assert {f.stem.split("_")[0] for f in files[1:]} == set(_STYLES)
    got = {}
    for f in files:
        sig = bout_signatures(read_bvh(f), cfg)[0]
        got[f] = _waving(sig, _structure(sig, cfg.motion), cfg.segments)
    assert {f: w for f, w in got.items() if w != want} == {}
    assert _waving(sig, _structure(sig, cfg.motion), SegmentConfig(wave_reversals=0.0)) == ()  # off


def test_real_waves_of_another_dataset_wave():
    # animated-drawings-27j's waves (another capture, other people): each waves with the arm it
    # waves with, far above the threshold of the Bandai takes
    from pipeline.config import RecognitionConfig
    from pipeline.segments import _structure, _waving, bout_signatures
    from tests.conftest import real_file

    cfg = RecognitionConfig()
    for name in ("wave_hello_1", "wave_hello_2", "fair1_wave_hello"):
        sig = bout_signatures(read_bvh(real_file(f"animated-drawings-27j/{name}.bvh")), cfg)[0]
        assert _waving(sig, _structure(sig, cfg.motion), cfg.segments) == (True,), name


@pytest.mark.parametrize("take", ["youthful_002", "youthful_003"])
def test_a_raise_after_a_wave_of_the_same_hand_is_an_exercise_of_its_own(take):
    # a wave of the left hand, 1.5 s holding its last pose, then a raise of the left hand (as the
    # routines benchmark composes them), against the ten dev templates: a raise is a wave without
    # the waving, near it in signature, and was taken into the wave (still so with the rule off)
    files = [f"sessions/wave-left-hand/{take}.bvh", f"sessions/raise-up-left-hand/{take}.bvh"]
    from tests.conftest import bandai_file

    motion, starts = _compose([read_bvh(bandai_file(f)) for f in files], (45, 0))
    lib = _bandai_library(_CLOSED_SET)
    r = recognize(motion, lib)
    named = [(s.start, s.stop, s.exercise) for s in r.segments]
    assert [e for _, _, e in named] == ["wave_left_hand", "raise_up_left_hand"], named
    assert abs(r.segments[1].start - starts[1]) <= 0.5 * motion.fps, (named, starts)
    off = recognize(motion, lib, RecognitionConfig(segments=SegmentConfig(wave_reversals=0.0)))
    assert [s.exercise for s in off.segments] == ["wave_left_hand"]


def test_no_real_take_jumps_but_at_a_t_pose_first_frame(shared_bvh):
    # the splice rule's claim: no body turns 45 degrees between two frames (every real take of
    # every family and frame rate here turns at most 22 a frame; a T-pose first frame jumps)
    config = RecognitionConfig()
    seen = 0
    for path in sorted(shared_bvh.rglob("*.bvh")):
        motion = read_bvh(path)
        assert set(splice_points(motion, [(0, motion.n_frames)], config)) <= {1}, path
        seen += 1
    assert seen >= 30


def test_takes_spliced_without_a_pause_are_found_where_they_meet():
    from tests.conftest import bandai_file

    files = ["sessions/walk-turn-right/normal_002.bvh", "sessions/walk-turn-right/normal_003.bvh", "sessions/walk/normal_003.bvh"]
    motion, starts = _compose([read_bvh(bandai_file(f)) for f in files], (15, 0, 0))
    whole = [(0, motion.n_frames)]
    # each take starts facing its own way: after a walk that turns, the heading jumps
    assert splice_points(motion, whole, RecognitionConfig()) == starts[1:]
    assert splice_points(motion, [(0, starts[2])], RecognitionConfig()) == [starts[1]]  # inside bouts only
    assert splice_points(motion, whole, RecognitionConfig(segments=SegmentConfig(splice_deg=0.0))) == []


def test_a_walk_that_turns_spliced_into_a_walk_keeps_its_turn():
    # two takes of a walk that turns right (half a second apart), then straight into a walk, as
    # the routines benchmark composes a routine with no rest between two exercises. A piece that
    # reached two frames across the jump measured its turn from the walk's heading: the second
    # take was taken into the walk (so with the rule off)
    from tests.conftest import bandai_file

    files = ["sessions/walk-turn-right/normal_002.bvh", "sessions/walk-turn-right/normal_003.bvh", "sessions/walk/normal_003.bvh"]
    motion, starts = _compose([read_bvh(bandai_file(f)) for f in files], (15, 0, 0))
    lib = _bandai_library(_CLOSED_SET)
    r = recognize(motion, lib)
    named = [(s.start, s.stop, s.exercise) for s in r.segments]
    assert [e for _, _, e in named] == ["walk_turn_right", "walk"], named
    assert abs(r.segments[1].start - starts[2]) <= 0.2 * motion.fps, (named, starts)
    assert r.segments[0].start <= 0.2 * motion.fps, named
    off = recognize(motion, lib, RecognitionConfig(segments=SegmentConfig(splice_deg=0.0)))
    assert off.segments[-1].exercise == "walk" and off.segments[-1].start < starts[2] - motion.fps, \
        [(s.start, s.stop, s.exercise) for s in off.segments]


def _cmu_14_14() -> tuple[Motion, list[tuple[int, int, str]], object]:
    """The real routine 14_14, its human labels (mocap6, frames inclusive) and a library of
    templates cut from it as the routines benchmark cuts them: 0.5 s to 3.0 s into each run."""
    from tests.conftest import SHARED_BVH, real_file

    motion = read_bvh(real_file("cmu-cgspeed-3dsmax/14_14.bvh"))
    labels_csv = SHARED_BVH.parent / "routines" / "cmu-14_14.labels.csv"
    if not labels_csv.is_file():
        pytest.skip(f"labels of 14_14 not found at {labels_csv} (../shared is not part of a fresh clone)")
    rows = [line.split(",") for line in labels_csv.read_text().splitlines()[1:] if line.strip()]
    labels = [(int(a), int(b), "".join("_" + c.lower() if c.isupper() else c for c in name.strip()).lstrip("_")) for a, b, name in rows]
    with tempfile.TemporaryDirectory() as tmp:
        for a, _, ex in labels:
            lo = a + round(0.5 * motion.fps)
            write_bvh(motion.part(lo, lo + round(2.5 * motion.fps)), Path(tmp) / f"{ex}.bvh")
        lib = load_library(tmp)
    return motion, labels, lib


def test_jumping_jacks_then_jogging_are_two_exercises():
    # 14_14 starts with 3.8 s of jumping jacks and runs straight into jogging: both move every
    # limb in place, and the two as one stretch lie nearer the jog's take (0.58 spreads) than the
    # jumping jacks do on their own to it (1.2): a stretch from the segment's start clearly the
    # jumping jacks (0.1) keeps them apart (SegmentConfig.clear_ratio)
    motion, labels, lib = _cmu_14_14()
    r = recognize(motion, lib)
    first, second = r.segments[:2]
    assert (first.exercise, second.exercise) == ("jump_jack", "jog")
    assert abs(first.stop - (labels[0][1] + 1)) <= 0.5 * motion.fps  # where the labels change
    truth = np.empty(motion.n_frames, dtype=object)
    for a, b, ex in labels:
        truth[a : b + 1] = ex
    got = np.empty(motion.n_frames, dtype=object)
    for s in r.segments:
        got[s.span_start : s.span_stop] = s.exercise
    assert (got == truth).mean() >= 0.95
    assert [s.exercise for s in r.segments] == [ex for _, _, ex in labels]  # every run of the routine, in order
    off = recognize(motion, lib, RecognitionConfig(segments=SegmentConfig(clear_ratio=0.0)))
    assert off.segments[0].exercise == "jog" and off.segments[0].stop > labels[1][0] + motion.fps  # taken into the jog


def test_a_limb_near_the_activity_threshold_is_not_another_exercise():
    # the first 500 frames of 14_14 at 30 fps (AnimatedDrawings' resample): jumping jacks, whose
    # legs move about a third as far as the arms; over its first 1.6 s the right leg reaches
    # 0.279 of the largest excursion, under the 0.3 that makes a limb active, so that stretch
    # "moves other limbs" than the rest, and was refused as no exercise
    # (SegmentConfig.limb_margin: a limb differs only where it is clearly inactive in one)
    from tests.conftest import real_file

    _, _, lib = _cmu_14_14()
    motion = read_bvh(real_file("cmu-cgspeed-3dsmax/jumping_jacks.bvh"))
    r = recognize(motion, lib)
    assert [(s.start, s.stop, s.exercise) for s in r.segments] == [(0, motion.n_frames, "jump_jack")]
    off = recognize(motion, lib, RecognitionConfig(segments=SegmentConfig(limb_margin=0.0)))
    assert [s.exercise for s in off.segments] == [None, "jump_jack"]
