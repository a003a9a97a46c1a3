"""Range of motion per repetition: the peak each joint reaches from its recording's neutral pose.

Public API
----------
- :func:`range_of_motion` : per aligned repetition and key joint, the peak the joint reaches
  from each recording's own neutral pose, session against template (RANGE_OF_MOTION columns
  without ``session_id``/``analysis_version``).
- :data:`ROM_COLUMNS`, :data:`MEASURES`.

Pose-similarity alignment pairs a patient's 45-degree elbow with the template's 45-degree frame,
so a deficit at the template's peak never shows as a frame deviation (FINDINGS 7): the range of
motion compares the peaks of aligned repetitions instead, each measured from its own recording's
neutral pose (FINDINGS 5, 9). All angles are degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.ndimage import median_filter, uniform_filter1d

from pipeline.anatomy import (
    _trunk_down,
    elevation_joints,
    hinge_joints,
    joint_measures,
    trunk_segments,
)
from pipeline.config import CompareConfig, FreezeConfig
from pipeline.deviations import check_inputs
from pipeline.errors import ParameterError
from pipeline.geometry import angle_between, true_runs
from pipeline.joints import pair_joints, rotating_joints
from pipeline.kinematics import body_kinematics
from pipeline.motion import Motion
from pipeline.repetitions import _odd, repetitions
from pipeline.rotations import continuous_sign, median_rotation, quat_angle
from pipeline.signature import freezes, reversals
from schemas.lake import ROM_MEASURES

__all__ = ["MEASURES", "ROM_COLUMNS", "range_of_motion"]

ROM_COLUMNS = (
    "exercise", "repetition", "frame_start", "frame_end", "joint", "anatomical", "measure",
    "template_neutral_deg", "session_neutral_deg", "template_peak_deg", "session_peak_deg",
    "template_range_deg", "session_range_deg", "deficit_deg",
)
#: what a range-of-motion row measured (schemas.lake.ROM_MEASURES, one of its accepted values)
MEASURES = ROM_MEASURES

# ------------------------------------------------------------------------------------ range of motion


@dataclass(frozen=True)
class _Track:
    """One joint's measure on one recording, from that recording's own neutral pose.

    ``excursion`` [n_frames] degrees, smoothed: how far the joint is from neutral; ``raw`` the
    same without the smoothing and ``noise_deg`` its capture jitter (robust standard deviation); ``neutral_deg`` the reading at rest
    (flexion or elevation angle; None for rotation); ``moving`` the first and last frame that
    leave the neutral pose by more than the tolerance (None when none does); ``reading`` the
    smoothed flexion/elevation angle per frame (None for rotation).
    """

    excursion: np.ndarray
    raw: np.ndarray
    noise_deg: float
    neutral_deg: float | None
    moving: tuple[int, int] | None
    reading: np.ndarray | None


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _kind(motion: Motion, name: str) -> tuple[str | None, str]:
    """(anatomical, measure kind) of a joint: "flexion", "elevation" or "rotation"."""
    anat, measure = joint_measures(motion.skeleton)[motion.skeleton.index(name)]
    if measure == "elevation" and anat not in trunk_segments(motion.skeleton):
        measure = "rotation"
    return anat, measure


def _in_frame(motion: Motion, frame_joint: int, a: int, b: int) -> np.ndarray:
    """Unit vectors from joint ``a`` to joint ``b`` in joint ``frame_joint``'s frame, per frame."""
    k = body_kinematics(motion)
    return _unit(np.einsum("fij,fi->fj", k.rotations[:, frame_joint], k.positions[:, b] - k.positions[:, a]))


def _raw(motion: Motion, name: str, anat: str | None, kind: str) -> np.ndarray:
    """Per frame, what the joint's excursion is measured on: for a hinge the distal bone's
    direction in the proximal segment's frame (the frame the hinge's offset is written in), for
    a shoulder/hip the limb's direction in the frame of the trunk segment it hangs from
    (:func:`pipeline.anatomy.trunk_segments`), else the local rotation (sign-continuous
    quaternions)."""
    sk = motion.skeleton
    if kind == "flexion":
        _, hinge, distal = hinge_joints(sk)[anat]
        return _in_frame(motion, sk.joints[hinge].parent, hinge, distal)
    if kind == "elevation":
        a, b = elevation_joints(sk)[anat]
        return _in_frame(motion, trunk_segments(sk)[anat], a, b)
    return continuous_sign(motion.quaternions()[:, sk.index(name)])  # one sign along time, so the median can work


def _centre(x: np.ndarray, kind: str) -> np.ndarray:
    """The pose a window of frames holds: the median (renormalised for directions/rotations)."""
    if kind == "rotation":
        return median_rotation(x)
    return _unit(np.median(x, axis=0))


def _distance(x: np.ndarray, kind: str, ref: np.ndarray) -> np.ndarray:
    """Degrees from ``ref``: the angle between the two directions (rotations)."""
    if kind == "rotation":
        return quat_angle(x, ref)
    return angle_between(x, ref)


def _smooth(x: np.ndarray, w: int) -> np.ndarray:
    """A median over ``w`` frames (odd) along time, then a mean over as many, renormalised:
    glitches of a few frames go with the median, the jitter left with the mean."""
    if w <= 1 or x.shape[0] < 2:
        return x
    size = (w,) + (1,) * (x.ndim - 1)
    out = median_filter(x, size=size, mode="nearest")
    return _unit(uniform_filter1d(out, w, axis=0, mode="nearest"))


def _bridged(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """``x`` with the ``bad`` frames replaced by the nearest good frame before them (after, at the start)."""
    if not bad.any() or bad.all():
        return x
    idx = np.where(~bad, np.arange(len(bad)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.flatnonzero(~bad)[0])
    idx[idx < 0] = first
    return x[idx]


def _neutral(sm: np.ndarray, x: np.ndarray, kind: str, fps: float, config: CompareConfig) -> tuple[np.ndarray, tuple[int, int] | None]:
    """The recording's rest pose of one joint, and the first and last frame that leave it.

    ``sm`` is the smoothed measure, ``x`` the same unsmoothed. The joint starts in the pose of
    its first quarter window (``config.neutral_s / 4``) and starts to move where the smoothed
    measure leaves that pose by more than ``config.key_tol_deg``. The rest is the median pose
    of the unsmoothed frames over ``config.neutral_s`` seconds ending ``config.neutral_gap_s``
    before then (the standing lead-in); without a long enough lead-in, the frames before it
    moves (however few; the first frame when it moves from the start), so a recording that
    starts moving at once is measured from where it starts, as one with a lead-in is. (The
    smoothed measure is not used for the rest: at a recording's first frames the filter
    reaches into the movement.)
    """
    k = max(1, int(round(config.neutral_s * fps)))
    gap = int(round(config.neutral_gap_s * fps))
    need = max(1, k // 4)
    ref = _centre(sm[:need], kind)
    moving = np.flatnonzero(np.abs(_distance(sm, kind, ref)) > config.key_tol_deg)
    if moving.size == 0:
        return _centre(x[:k], kind), None
    a0, a1 = int(moving[0]), int(moving[-1])
    lead = x[max(0, a0 - gap - k) : max(0, a0 - gap)]
    if lead.shape[0] >= need:
        return _centre(lead, kind), (a0, a1)
    return _centre(x[: max(1, a0)], kind), (a0, a1)


def _upper_bone(motion: Motion, anat: str) -> np.ndarray:
    """The proximal bone of a hinge (pointing to the hinge), in the frame :func:`_raw` uses."""
    sk = motion.skeleton
    prox, hinge, _ = hinge_joints(sk)[anat]
    k = body_kinematics(motion)
    bone = k.positions[:, hinge] - k.positions[:, prox]
    return _unit(np.einsum("fij,fi->fj", k.rotations[:, sk.joints[hinge].parent], bone))


def _down_axis(motion: Motion, anat: str) -> np.ndarray:
    """The trunk's down axis (shoulder midpoint to hip midpoint, as
    :func:`pipeline.anatomy.elevation_angles`) in the frame :func:`_raw` uses for a shoulder or
    hip: the median over the recording, one unit vector."""
    k = body_kinematics(motion)
    down = _trunk_down(k.positions, motion.skeleton)
    local = np.einsum("fij,fi->fj", k.rotations[:, trunk_segments(motion.skeleton)[anat]], down)
    return _unit(np.median(_unit(local), axis=0))


def _track(motion: Motion, name: str, anat: str | None, kind: str, fps: float, config: CompareConfig,
           *, corrupt: np.ndarray | None = None, sign: float | None = None) -> tuple[_Track, float]:  # fmt: skip
    """The joint's :class:`_Track` on ``motion``, and the sign its flexion moves in (``sign``
    given: the template's; else: this recording's, from its largest excursion)."""
    x = _raw(motion, name, anat, kind)
    if corrupt is not None:
        x = _bridged(x, corrupt)
    sm = _smooth(x, _odd(round(config.rom_smooth_s * fps)))
    ref, moving = _neutral(sm, x, kind, fps, config)
    d = _distance(sm, kind, ref)
    raw = _distance(x, kind, ref)
    # capture jitter: from second differences (white noise of sd s has sd sqrt(6) s there; a
    # movement's own curvature is ~0 at that scale), where the angle is far from folding at 0
    d2 = (raw[2:] - 2.0 * raw[1:-1] + raw[:-2])[d[1:-1] > config.key_tol_deg]
    noise = float(1.4826 * np.median(np.abs(d2)) / np.sqrt(6.0)) if d2.size >= 3 else 0.0
    reading = None
    neutral_deg = None
    if kind != "rotation":
        if kind == "flexion":
            upper = _upper_bone(motion, anat)
            reading = angle_between(upper, sm)
            neutral_deg = float(angle_between(_unit(np.median(upper, axis=0)), ref))
        else:
            down = _down_axis(motion, anat)
            reading, neutral_deg = angle_between(sm, down), float(angle_between(ref, down))
        if sign is None:  # which way the movement goes: the reading at the largest excursion
            top = int(np.argmax(d)) if d.size else 0
            sign = 1.0 if reading.size == 0 or reading[top] >= neutral_deg else -1.0
    sign = 1.0 if sign is None else sign
    return _Track(d, raw, noise, neutral_deg, moving, reading), sign


def _measure_name(kind: str, sign: float) -> str:
    if kind == "flexion":
        return "flexion" if sign > 0 else "extension"
    if kind == "elevation":
        return "elevation" if sign > 0 else "lowering"
    return "rotation"


def _pose_spikes(quat: np.ndarray, motion: Motion, max_speed_deg_s: float, min_step_deg: float) -> np.ndarray:
    """Frames where some rotating joint turns faster than ``max_speed_deg_s``, and by at least
    ``min_step_deg``, into or out of them (capture jitter at a high frame rate is no glitch)."""
    n = quat.shape[0]
    out = np.zeros(n, dtype=bool)
    joints = [motion.skeleton.index(j) for j in rotating_joints(motion)]
    if n < 2 or not joints:
        return out
    q = quat[:, joints, :]
    step = quat_angle(q[1:], q[:-1]).max(axis=1) > max(max_speed_deg_s * motion.frame_time, min_step_deg)
    out[1:] |= step
    out[:-1] |= step
    return out


def _glitches(spikes: np.ndarray, unsure: np.ndarray) -> np.ndarray:
    """The runs of consecutive ``spikes`` frames that hold at least one ``unsure`` frame, whole.

    A glitch starts before the alignment loses confidence in it (the path holds on for a
    frame or two): all of such a run is corrupt, so no glitched frame is bridged into the
    frames after it.
    """
    out = np.zeros_like(spikes)
    if not spikes.any():
        return out
    for a, b in true_runs(spikes):
        if unsure[a:b].any():
            out[a:b] = True
    return out


def _moving(series: list[tuple[np.ndarray, float]], corrupt: np.ndarray, frame_time: float, config: CompareConfig) -> np.ndarray:
    """Frames where some key joint's smoothed excursion changes by more than
    ``config.edge_fraction`` of its template peak over ``config.edge_s`` seconds centred on the
    frame; never on corrupt frames. ``series``: (session excursion, template peak) per key joint."""
    n = corrupt.shape[0]
    out = np.zeros(n, dtype=bool)
    h = max(1, int(round(config.edge_s / frame_time / 2)))
    idx = np.arange(n)
    hi, lo = np.minimum(idx + h, n - 1), np.maximum(idx - h, 0)
    for x, t_peak in series:
        out |= np.abs(x[hi] - x[lo]) > max(1.0, config.edge_fraction * t_peak)
    return out & ~corrupt


def _cyclic(excursions: list[np.ndarray], config: CompareConfig) -> bool:
    """Whether a template's movement is cyclic: some key joint's excursion (over the active
    span) turns back at least ``config.cycle_reversals`` times by ``config.cycle_deg`` or more.
    A raise turns back once (up, then down); a wave, a walk or a take of several raises does it
    again and again."""
    return any(x.size and reversals(x, config.cycle_deg) >= config.cycle_reversals for x in excursions)


def _leave_level(x: np.ndarray, config: CompareConfig, skip: np.ndarray | None = None) -> float:
    """The excursion a joint must pass to be away from neutral: ``config.rep_leave_share`` of
    its largest (``skip``: frames left out of that, corrupt ones), at least ``key_tol_deg``."""
    ok = x if skip is None or not skip.any() or skip.all() else x[~skip]
    top = float(ok.max()) if ok.size else 0.0
    return max(config.rep_leave_share * top, config.key_tol_deg)


def _excursions(x: np.ndarray, config: CompareConfig, min_gap: int, skip: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Runs ``(first, last)`` of frames whose excursion ``x`` is above :func:`_leave_level`
    and that rise above ``config.rep_enter_share`` of the largest: one per movement away from
    neutral and back. Runs apart by fewer than ``min_gap`` frames are one (capture noise
    on a small movement dips under the level for a moment)."""
    leave = _leave_level(x, config, skip)
    ok = x if skip is None or not skip.any() or skip.all() else x[~skip]
    top = float(ok.max()) if ok.size else 0.0
    if top <= config.key_tol_deg:
        return []
    enter = max(config.rep_enter_share * top, leave)
    runs: list[tuple[int, int]] = []
    for a, b in true_runs(x > leave):
        if runs and a - runs[-1][1] - 1 < min_gap:
            runs[-1] = (runs[-1][0], b - 1)
        else:
            runs.append((a, b - 1))
    return [(a, b) for a, b in runs if x[a : b + 1].max() > enter]


def _by_excursion(x: np.ndarray, runs: list[tuple[int, int]], config: CompareConfig) -> list[tuple[int, int]]:
    """One segment per excursion run: from where the joint leaves neutral (``key_tol_deg``)
    before the first to where it is back after the last, split at the lowest frame between
    two runs."""
    n = x.shape[0]
    rest = x <= config.key_tol_deg
    before = np.flatnonzero(rest[: runs[0][0]])
    after = np.flatnonzero(rest[runs[-1][1] + 1 :])
    cuts = [int(before[-1]) + 1 if before.size else 0]
    for (_, e0), (s1, _) in zip(runs[:-1], runs[1:], strict=True):
        cuts.append(e0 + 1 + int(np.argmin(x[e0 + 1 : s1])) if s1 > e0 + 1 else s1)
    end = runs[-1][1] + int(after[0]) if after.size else n - 1
    return [(c, cuts[k + 1] - 1) for k, c in enumerate(cuts[:-1])] + [(cuts[-1], end)]


def _widen(segs: list[tuple[int, int]], moving: np.ndarray) -> list[tuple[int, int]]:
    """Segments grown into the idle frames around them while the session is still moving.

    The path crosses the template's idle lead-in and tail at its own pace, so the edges it gives
    can be late (start) or early (end) by a fraction of a second. A segment never grows into its
    neighbour: in a gap between two, the earlier one's end grows first.
    """
    out: list[tuple[int, int]] = []
    for k, (f0, f1) in enumerate(segs):
        lo = out[-1][1] + 1 if out else 0
        hi = segs[k + 1][0] - 1 if k + 1 < len(segs) else len(moving) - 1
        while f0 > lo and moving[f0 - 1]:
            f0 -= 1
        while f1 < hi and moving[f1 + 1]:
            f1 += 1
        out.append((f0, f1))
    return out


def _peak(track: _Track, lo: int, hi: int, band: float) -> tuple[float, int]:
    """The peak excursion over frames ``lo..hi`` and the frame of the smoothed maximum.

    The peak is the mean of the unsmoothed excursion over the frames whose smoothed excursion
    is within ``band`` noise standard deviations of the smoothed maximum: the level of a held
    peak, where the maximum of a noisy series would stand above it (at no noise, the maximum).
    """
    sm = track.excursion[lo : hi + 1]
    top = int(np.argmax(sm))
    near = sm >= sm[top] - band * track.noise_deg
    return float(np.mean(track.raw[lo : hi + 1][near])), lo + top


def _valley(track: _Track, lo: int, hi: int, band: float) -> float:
    """The lowest excursion over frames ``lo..hi``, estimated as :func:`_peak` estimates the highest."""
    sm = track.excursion[lo : hi + 1]
    low = sm <= sm.min() + band * track.noise_deg
    return float(np.mean(track.raw[lo : hi + 1][low]))


def _bottoms(track: _Track, peaks: list[int], band: float) -> list[float]:
    """Per peak frame, the higher of the two valleys beside it: the lowest excursion between it
    and the previous peak (the recording's start for the first) and between it and the next
    (the end for the last). About 0 when the joint goes back to neutral before and after."""
    n = track.excursion.shape[0]
    edges = [0, *peaks, n - 1]
    return [max(_valley(track, edges[k], p, band), _valley(track, p, edges[k + 2], band)) for k, p in enumerate(peaks)]


def range_of_motion(
    session: Motion,
    template: Motion,
    path,
    *,
    exercise: str,
    key_joints=None,
    unsure=None,
    config: CompareConfig | None = None,
    freeze: FreezeConfig | None = None,
):
    """Range of motion per aligned repetition and key joint, the way a clinician measures it.

    The range of motion of a repetition is the peak angle the joint reaches from the
    recording's own neutral (rest) pose, measured the same way on the template and the
    session, so a patient who stands differently is not judged on the difference (FINDINGS 5)
    and a frame-matched alignment cannot hide a deficit (FINDINGS 7):

    1. the joint's measure per frame by forward kinematics: elbow/knee flexion (the angle
       between the two bones), the upper arm's/thigh's direction in the trunk's frame
       (:func:`pipeline.anatomy.limb_directions`), or the local rotation for every other joint;
       median-filtered over ``config.rom_smooth_s`` seconds (capture jitter and glitches of a
       few frames go; unsure frames caught in a glitch, see Notes, are bridged first);
    2. the neutral pose: the median over ``config.neutral_s`` seconds of the standing lead-in,
       ending ``config.neutral_gap_s`` before the joint starts to move (the tail when there is
       no lead-in);
    3. the excursion per frame: degrees from neutral (flexion: signed, along the template's
       direction of movement; direction and rotation: the angle, in any plane);
    4. per repetition, the peak excursion (``session_peak_deg``); the template's over its active
       span (``config.rom_reference="active"``) or over the template frames the repetition's
       path covered (``"covered"``);
    5. ``deficit_deg = template_peak_deg - session_peak_deg``, signed: > 0 too little, < 0 too
       far.

    Parameters
    ----------
    session, template : Motion
    path, unsure : see :func:`joint_deviations`.
    exercise : str
        Exercise name written to every row.
    key_joints : sequence of str, optional
        Joint names. Default: joints whose template excursion peaks above
        ``config.min_template_range_deg``.
    config : CompareConfig, optional
        The smoothing, neutral, reference and key-joint rules, and the repetition cutting
        (``config.repetitions``: :func:`pipeline.repetitions.repetitions` at the session's rate).

    Notes
    -----
    Repetitions come from the alignment path; each one's edges are grown into the idle frames
    next to it while a key joint's excursion is still changing. When the template's main key
    joint (largest peak) makes one excursion from neutral and the session's more than the path
    gives repetitions (``config.rep_enter_share``, ``config.rep_leave_share``), each session
    excursion is a repetition instead: a patient who reaches a third of the range takes the
    path through too little of the template for its passes to count. A run of frames where some
    joint turns faster than ``config.max_speed_deg_s`` (and by at least
    ``config.glitch_step_deg`` in one frame) is a capture glitch when it holds an unsure frame:
    its frames take the measure of the frame before the run. The bottom of a repetition is the
    higher of the two lowest excursions between its peak and the peaks (or the recording's
    ends) on either side; ``*_range_deg`` is the peak minus that bottom, so it equals the peak
    when the joint goes back to neutral.

    Returns
    -------
    DataFrame
        Columns :data:`ROM_COLUMNS`, one row per repetition and key joint. ``measure``:
        ``"flexion"`` / ``"extension"`` (a hinge that bends / straightens from neutral),
        ``"elevation"`` / ``"lowering"`` (a limb raised / lowered from neutral), ``"rotation"``.
        ``*_neutral_deg``: the flexion or elevation reading at rest (NULL for rotation);
        ``*_peak_deg``: the peak excursion from neutral; ``*_range_deg``: peak minus the
        repetition's bottom. All degrees.
    """
    config = config or CompareConfig()
    reference = config.rom_reference
    if not isinstance(exercise, str) or not exercise:
        raise ParameterError(f"exercise={exercise!r}, must be a non-empty string")
    p, u = check_inputs(session, template, path, unsure)
    candidates = list(pair_joints(template, session, key_joints))
    s_quat = session.quaternions()
    corrupt = _glitches(_pose_spikes(s_quat, session, config.max_speed_deg_s, config.glitch_step_deg), u)

    t_tracks: dict[str, tuple[str | None, str, float, _Track]] = {}
    for name in candidates:
        anat, kind = _kind(session, name)
        if _kind(template, name)[1] != kind:
            kind = "rotation"
        track, sign = _track(template, name, anat, kind, template.fps, config)
        t_tracks[name] = (anat, kind, sign, track)
    if key_joints is None:
        keys = [n for n in candidates if t_tracks[n][3].excursion.size
                and float(t_tracks[n][3].excursion.max()) > config.min_template_range_deg]  # fmt: skip
    else:
        keys = candidates
    spans = [t_tracks[n][3].moving for n in keys if t_tracks[n][3].moving is not None]
    active = (min(a for a, _ in spans), max(b for _, b in spans)) if spans else (0, template.n_frames - 1)
    s_tracks = {}
    for name in keys:
        anat, kind, sign, _ = t_tracks[name]
        s_tracks[name] = _track(session, name, anat, kind, session.fps, config, corrupt=corrupt, sign=sign)[0]

    a0, a1 = active
    band = config.peak_band
    t_peaks = {n: _peak(t_tracks[n][3], a0, a1, band)[0] for n in keys}
    rc = config.repetitions
    s_gap = max(1, int(round(rc.min_segment_s / session.frame_time)))
    t_gap = max(1, int(round(rc.min_segment_s / template.frame_time)))
    rests: list[tuple[int, int]] = []
    t_excursions = 1
    cyclic = _cyclic([t_tracks[n][3].excursion[a0 : a1 + 1] for n in keys], config)
    if keys:
        main = max(keys, key=lambda n: t_peaks[n])
        t_excursions = len(_excursions(t_tracks[main][3].excursion, config, t_gap))
        # the session's repetitions are counted on the key joint the patient moves most (one
        # who raises the forearms instead of the whole arm still makes each repetition); the
        # level of leaving neutral grows with the joint's largest excursion
        levels = {n: _leave_level(s_tracks[n].excursion, config, corrupt) for n in keys}
        moved = max(keys, key=levels.__getitem__)
        x, level = s_tracks[moved].excursion, levels[moved]
        if rc.rests:
            # a freeze in a cyclic movement is a pause; in a single movement only at neutral
            # (a hold at the top of a raise is no rest)
            rests = [(f0, f1) for f0, f1 in freezes(session, freeze)
                     if cyclic or float(np.median(x[f0:f1])) <= level]  # fmt: skip
    segs = repetitions(
        p,
        unsure=u,
        active=active,
        n_template_frames=template.n_frames,
        gap_frames=max(1, int(round(rc.gap_s / session.frame_time))),
        min_frames=max(2, int(round(rc.min_segment_s / session.frame_time))),
        smooth_frames=max(1, int(round(rc.smooth_s / session.frame_time))),
        min_cover=rc.min_cover,
        park=rc.park,
        bridge=rc.bridge,
        back_jump_share=rc.back_jump,
        rests=rests,
        one_per_stretch=cyclic,
    )
    if keys:  # the path can miss passes a patient makes through a small part of the range
        # a pass of the path in which the main joint never leaves neutral is no repetition
        segs = [(f0, f1) for f0, f1 in segs if float(x[f0 : f1 + 1].max()) > level]
        if cyclic:  # a stretch between rests: from where the joint leaves neutral to where it is back
            segs = [(f0 + int(away[0]), f0 + int(away[-1])) for f0, f1 in segs
                    if (away := np.flatnonzero(x[f0 : f1 + 1] > level)).size]  # fmt: skip
        s_runs = _excursions(x, config, s_gap, corrupt)
        if not cyclic and len(s_runs) > len(segs) and t_excursions == 1:
            segs = _by_excursion(x, s_runs, config)
    moving = _moving([(s_tracks[n].excursion, t_peaks[n]) for n in keys], corrupt, session.frame_time, config)
    widened = _widen(segs, moving)
    per_joint = {}
    for name in keys:
        st = s_tracks[name]
        peaks = [_peak(st, f0, f1, band) for f0, f1 in widened]
        per_joint[name] = (peaks, _bottoms(st, [f for _, f in peaks], band))
    rows = []
    for k, (f0, f1) in enumerate(widened):
        covered = p[f0 : f1 + 1][p[f0 : f1 + 1] >= 0]
        t0, t1 = (int(covered.min()), int(covered.max())) if reference == "covered" and covered.size else active
        for name in keys:
            anat, kind, sign, tt = t_tracks[name]
            st = s_tracks[name]
            peaks, s_bottoms = per_joint[name]
            t_peak, t_frame = _peak(tt, t0, t1, band)
            t_bottom = _bottoms(tt, [t_frame], band)[0]
            s_peak = peaks[k][0]
            rows.append(
                {
                    "exercise": exercise,
                    "repetition": k,
                    "frame_start": f0,
                    "frame_end": f1,
                    "joint": name,
                    "anatomical": anat,
                    "measure": _measure_name(kind, sign),
                    "template_neutral_deg": tt.neutral_deg,
                    "session_neutral_deg": st.neutral_deg,
                    "template_peak_deg": t_peak,
                    "session_peak_deg": s_peak,
                    "template_range_deg": t_peak - t_bottom,
                    "session_range_deg": s_peak - s_bottoms[k],
                    "deficit_deg": t_peak - s_peak,
                }
            )
    df = pd.DataFrame(rows, columns=list(ROM_COLUMNS))
    return df.astype({"repetition": np.int32, "frame_start": np.int32, "frame_end": np.int32,
                      "template_neutral_deg": np.float64, "session_neutral_deg": np.float64})  # fmt: skip
