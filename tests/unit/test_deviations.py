"""Deviations and range of motion on real skeletons with known edits, and the bad inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from scipy.spatial.transform import Rotation

from pipeline.anatomy import flexion_angles, hinge_joints
from pipeline.bvh import read_bvh
from pipeline.config import CompareConfig
from pipeline.deviations import DEVIATION_COLUMNS, joint_deviations
from pipeline.errors import ParameterError
from pipeline.feedback import feedback_messages
from pipeline.kinematics import kinematics
from pipeline.motion import Motion
from pipeline.repetitions import repetitions
from pipeline.rom import ROM_COLUMNS, range_of_motion
from pipeline.rotations import quat_to_euler
from schemas.lake import JOINT_DEVIATIONS, RANGE_OF_MOTION
from tests.conftest import real_file
from tests.unit.test_anatomy import paper_motion, paper_values

#: the first release's default reference range
COVERED = CompareConfig(rom_reference="covered")

SPAN = (300, 399)


def with_flexion_change(motion: Motion, anatomical: str, theta_deg: float, frames: np.ndarray) -> Motion:
    """Copy of ``motion`` whose hinge bends ``theta_deg`` more (exactly) on ``frames``.

    The hinge's local rotation is pre-multiplied by a rotation about the normal of the plane of
    its two bones, so the angle between the bones grows by theta and nothing else moves.
    """
    sk = motion.skeleton
    prox, hinge, dist = hinge_joints(sk)[anatomical]
    joint = sk.joints[hinge]
    k = kinematics(motion, frames=frames)
    r_parent = k.rotations[:, joint.parent]
    r_local = np.einsum("fba,fbc->fac", r_parent, k.rotations[:, hinge])  # parent^T @ world
    a = np.asarray(joint.offset)  # upper bone, in the parent's frame
    c = np.einsum("fab,fb->fa", r_parent.transpose(0, 2, 1), k.positions[:, dist] - k.positions[:, hinge])
    n = np.cross(np.broadcast_to(a, c.shape), c)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r_new = Rotation.from_rotvec(n * np.radians(theta_deg)).as_matrix() @ r_local
    euler = quat_to_euler(Rotation.from_matrix(r_new).as_quat(), joint.rotation_order)
    values = motion.values.copy()
    cols = [joint.channel_start + i for i, ch in enumerate(joint.channels) if ch.endswith("rotation")]
    values[np.ix_(frames, cols)] = euler
    return Motion(skeleton=sk, frame_time=motion.frame_time, values=values, source="edited")


@pytest.fixture(scope="module")
def dance() -> Motion:
    return read_bvh(real_file("cmu-cgspeed-mb/05_20.bvh"))


def test_known_elbow_edit_shows_at_that_joint_and_span_only(dance):
    frames = np.arange(SPAN[0], SPAN[1] + 1)
    session = with_flexion_change(dance, "left elbow", 40.0, frames)
    np.testing.assert_allclose(
        flexion_angles(session)["left elbow"][frames] - flexion_angles(dance)["left elbow"][frames], 40.0, atol=1e-6
    )
    path = np.arange(dance.n_frames)
    dev = joint_deviations(session, dance, path)
    assert tuple(dev.columns) == DEVIATION_COLUMNS
    assert len(dev) == dance.n_frames * 30  # 31 joints, all rotating, minus the root
    elbow = dev[dev["joint"] == "LeftForeArm"]
    assert (elbow["anatomical"] == "left elbow").all()
    inside = elbow["frame"].between(*SPAN)
    np.testing.assert_allclose(elbow.loc[inside, "flexion_deg"], 40.0, atol=1e-6)
    np.testing.assert_allclose(elbow.loc[inside, "angle_deg"], 40.0, atol=1e-6)
    np.testing.assert_allclose(elbow.loc[~inside, "angle_deg"], 0.0, atol=1e-6)
    np.testing.assert_allclose(elbow.loc[~inside, "flexion_deg"], 0.0, atol=1e-6)
    others = dev[dev["joint"] != "LeftForeArm"]
    assert others["angle_deg"].max() < 1e-6
    assert np.nanmax(np.abs(others["flexion_deg"])) < 1e-6

    msgs = feedback_messages(dev, None)
    assert len(msgs) == 1
    m = msgs.iloc[0]
    assert (m.frame_start, m.frame_end) == SPAN
    assert m.text == "Straighten your left elbow by 40 degrees"
    assert (m.joint, m.skeleton_joint, m.kind) == ("left elbow", "LeftForeArm", "pose")
    assert m.degrees == pytest.approx(40.0, abs=1e-6)


def test_known_knee_edit_less_bent_asks_to_bend_more():
    walk = read_bvh(real_file("xia-cmu-skeleton/neutral_01_000.bvh"))
    knee = flexion_angles(walk)["right knee"]
    frames = np.flatnonzero(knee > 40)
    frames = frames[: np.argmax(np.diff(frames) > 1)] if np.any(np.diff(frames) > 1) else frames
    assert len(frames) >= 10
    session = with_flexion_change(walk, "right knee", -25.0, frames)
    dev = joint_deviations(session, walk, np.arange(walk.n_frames), joints=["RightLeg", "LeftLeg", "RightUpLeg"])
    msgs = feedback_messages(dev, None)
    assert len(msgs) == 1
    assert msgs.iloc[0].text == "Bend your right knee 25 degrees more"
    assert (msgs.iloc[0].frame_start, msgs.iloc[0].frame_end) == (frames[0], frames[-1])


def test_euler_differences_wrap_and_match_by_name(dance):
    values = dance.values.copy()
    j = dance.skeleton.joints[dance.skeleton.index("Head")]
    col = j.column("Yrotation")
    values[:, col] += 350.0  # the same rotation written 350 degrees on: -10 after wrapping
    session = Motion(skeleton=dance.skeleton, frame_time=dance.frame_time, values=values)
    dev = joint_deviations(session, dance, np.arange(dance.n_frames), joints=["Head"])
    np.testing.assert_allclose(dev["dy"], -10.0, atol=1e-9)
    np.testing.assert_allclose(dev["dx"], 0.0, atol=1e-9)
    assert (dev["anatomical"] == "head").all()
    assert dev["flexion_deg"].isna().all()


def test_unmatched_frames_give_no_rows_and_unsure_is_copied(dance):
    path = np.arange(dance.n_frames)
    path[:10] = -1
    unsure = np.zeros(dance.n_frames, dtype=bool)
    unsure[20:30] = True
    dev = joint_deviations(dance, dance, path, unsure=unsure, joints=["LeftForeArm"])
    assert dev["frame"].min() == 10
    assert dev.loc[dev["unsure"], "frame"].tolist() == list(range(20, 30))


def test_output_fits_the_lake_schemas(dance):
    path = np.arange(dance.n_frames)
    dev = joint_deviations(dance, dance, path, joints=["LeftForeArm", "Head"])
    ids = {"session_id": "s" * 16, "analysis_version": "v1", "segment": np.int32(0)}
    pa.Table.from_pandas(dev.assign(**ids), schema=JOINT_DEVIATIONS, preserve_index=False)
    rom = range_of_motion(dance, dance, path, exercise="dance", config=COVERED)
    assert tuple(rom.columns) == ROM_COLUMNS
    assert len(rom) > 0
    pa.Table.from_pandas(rom.assign(**ids), schema=RANGE_OF_MOTION, preserve_index=False)
    np.testing.assert_allclose(rom["deficit_deg"], 0.0, atol=1e-9)


# ------------------------------------------------------------------------------- range of motion

REP = 240  # frames per repetition: 2 s at the paper skeleton's 120 fps
REST = 120  # frames standing still before and after


def elbow_curve(peaks: list[float], *, rest: float = 0.0, bottoms: list[float] | None = None) -> np.ndarray:
    """Left elbow rotation (degrees about -Y) per frame: ``REST`` frames at ``rest``, one
    raised-sine repetition per peak (from ``rest`` or the previous bottom to the peak and down
    to the next bottom), ``REST`` frames at ``rest`` again."""
    t = np.linspace(0.0, np.pi, REP)
    lows = [rest] + list(bottoms or [rest] * (len(peaks) - 1)) + [rest]
    parts = [np.full(REST, rest)]
    for k, p in enumerate(peaks):
        up = lows[k] + (p - lows[k]) * np.sin(t[: REP // 2])
        down = lows[k + 1] + (p - lows[k + 1]) * np.sin(t[REP // 2 :])
        parts += [up, down]
    parts.append(np.full(REST, rest))
    return np.concatenate(parts)


def elbow_motion(curve: np.ndarray) -> Motion:
    return paper_motion(values=paper_values([{"LeftForeArm": (0.0, -v, 0.0)} for v in curve]))


def pose_path(session: Motion, template: Motion) -> np.ndarray:
    """Pose-similarity alignment (FINDINGS 7): each session frame is matched to the template frame
    with the closest elbow flexion on the same side of the peak (rising or falling)."""
    t_flex = flexion_angles(template)["left elbow"]
    s_flex = flexion_angles(session)["left elbow"]
    peak = int(np.argmax(t_flex))
    rising = np.concatenate([[True], np.diff(s_flex) >= 0])
    path = np.empty(session.n_frames, dtype=np.int64)
    for f in range(session.n_frames):
        side = np.arange(0, peak + 1) if rising[f] else np.arange(peak, template.n_frames)
        path[f] = side[np.argmin(np.abs(t_flex[side] - s_flex[f]))]
    return path


def test_rom_deficit_hidden_from_frame_deviations_is_reported():
    template = elbow_motion(elbow_curve([90.0]))
    session = elbow_motion(elbow_curve([45.0, 45.0, 45.0]))
    path = pose_path(session, template)
    dev = joint_deviations(session, template, path)
    assert np.nanmax(np.abs(dev["flexion_deg"])) < 5  # the frames match: the deficit is hidden there
    rom = range_of_motion(session, template, path, exercise="elbow curl")
    elbow = rom[rom["joint"] == "LeftForeArm"]
    assert elbow["repetition"].tolist() == [0, 1, 2]
    for row, k in zip(elbow.itertuples(), range(3), strict=True):
        # within the 0.2 s the measures are smoothed over
        assert abs(row.frame_start - (REST + k * REP)) <= 24 and abs(row.frame_end - (REST + (k + 1) * REP - 1)) <= 24
    assert (elbow["measure"] == "flexion").all()
    np.testing.assert_allclose(elbow["template_neutral_deg"], 0.0, atol=1e-6)
    np.testing.assert_allclose(elbow["session_neutral_deg"], 0.0, atol=1e-6)
    np.testing.assert_allclose(elbow["template_peak_deg"], 90.0, atol=0.01)
    np.testing.assert_allclose(elbow["session_peak_deg"], 45.0, atol=0.01)
    np.testing.assert_allclose(elbow["deficit_deg"], 45.0, atol=0.02)
    np.testing.assert_allclose(elbow["session_range_deg"], elbow["session_peak_deg"], atol=0.01)  # back to rest
    assert set(rom["joint"]) == {"LeftForeArm"}  # key joints default: only the elbow moves
    msgs = feedback_messages(dev, rom)
    assert msgs["kind"].tolist() == ["range"]
    m = msgs.iloc[0]
    assert m.text == "Bend your left elbow 45 degrees further at the top of each repetition"
    assert (m.frame_start, m.frame_end) == (elbow.frame_start.iloc[0], elbow.frame_end.iloc[-1])
    assert m.degrees == pytest.approx(45.0, abs=0.02) and m.threshold_deg == 10.0


def test_rom_overshoot_says_less_and_no_pose_message_repeats_it():
    template = elbow_motion(elbow_curve([60.0]))
    session = elbow_motion(elbow_curve([100.0, 100.0]))
    path = pose_path(session, template)
    rom = range_of_motion(session, template, path, exercise="elbow curl", key_joints=["LeftForeArm"])
    np.testing.assert_allclose(rom["deficit_deg"], -40.0, atol=0.02)
    dev = joint_deviations(session, template, path)
    assert (np.abs(dev.loc[dev.joint == "LeftForeArm", "flexion_deg"]) > 30).any()  # the path runs out of template
    msgs = feedback_messages(dev, rom)
    assert msgs["text"].tolist() == ["Bend your left elbow 40 degrees less far at the top of each repetition"]


def test_peaks_are_measured_from_each_recordings_own_neutral():
    # the patient stands with the elbow bent 20 degrees and bends it 90 further, as the template
    template = elbow_motion(elbow_curve([90.0]))
    session = elbow_motion(elbow_curve([110.0, 110.0], rest=20.0))
    rom = range_of_motion(session, template, pose_path(session, template), exercise="curl", key_joints=["LeftForeArm"])
    np.testing.assert_allclose(rom["session_neutral_deg"], 20.0, atol=1e-6)
    np.testing.assert_allclose(rom["template_neutral_deg"], 0.0, atol=1e-6)
    np.testing.assert_allclose(rom["session_peak_deg"], 90.0, atol=0.01)
    np.testing.assert_allclose(rom["deficit_deg"], 0.0, atol=0.02)


def test_a_repetition_that_stops_short_of_neutral_has_a_high_bottom():
    template = elbow_motion(elbow_curve([90.0]))
    session = elbow_motion(elbow_curve([90.0, 90.0, 90.0], bottoms=[30.0, 30.0]))
    path = pose_path(session, template)
    rom = range_of_motion(session, template, path, exercise="curl", key_joints=["LeftForeArm"])
    assert len(rom) == 3
    np.testing.assert_allclose(rom["deficit_deg"], 0.0, atol=0.02)
    np.testing.assert_allclose(rom["session_peak_deg"] - rom["session_range_deg"], 30.0, atol=0.05)  # the bottoms
    msgs = feedback_messages(joint_deviations(session, template, path), rom)
    assert msgs["text"].tolist() == ["Straighten your left elbow 30 degrees further at the bottom of each repetition"]


def test_a_capture_glitch_makes_no_peak():
    curve = elbow_curve([90.0])
    template = elbow_motion(curve)
    values = elbow_motion(elbow_curve([60.0])).values.copy()
    j = template.skeleton.joints[template.skeleton.index("LeftForeArm")]
    values[60:66, j.channel_start : j.channel_start + 3] = [170.0, -150.0, 80.0]  # 50 ms of nonsense at rest
    session = Motion(skeleton=template.skeleton, frame_time=template.frame_time, values=values)
    rom = range_of_motion(session, template, pose_path(session, template), exercise="curl", key_joints=["LeftForeArm"])
    np.testing.assert_allclose(rom["session_peak_deg"], 60.0, atol=0.05)
    np.testing.assert_allclose(rom["session_neutral_deg"], 0.0, atol=1e-6)


def test_noisy_runs_need_the_same_time_at_every_frame_rate():
    cfg = CompareConfig()
    assert [cfg.min_fault_frames_at(fps) for fps in (30, 60, 120)] == [9, 18, 36]
    assert [cfg.frames_at(cfg.max_gap_s, fps) for fps in (30, 120)] == [2, 8]


def test_segments_split_on_wraps_and_idle_runs():
    path = np.concatenate([np.arange(50), np.arange(50), np.full(20, 49), np.arange(50)])
    assert repetitions(path, n_template_frames=50, gap_frames=10, min_frames=10) == [(0, 49), (50, 99), (120, 169)]
    unsure = np.zeros(len(path), bool)
    unsure[10:15] = True  # a short unsure run stays inside its repetition
    assert repetitions(path, unsure=unsure, n_template_frames=50, gap_frames=10, min_frames=10)[0] == (0, 49)
    short = np.concatenate([np.arange(50), np.arange(5)])
    assert repetitions(short, n_template_frames=50, gap_frames=10, min_frames=10) == [(0, 49)]


# ------------------------------------------------------------------------------- bad inputs


def test_bad_inputs(dance):
    n = dance.n_frames
    with pytest.raises(ParameterError, match=rf"path.shape=\(5,\), must be \({n},\)"):
        joint_deviations(dance, dance, np.arange(5))
    bad = np.arange(n)
    bad[7] = n + 3
    with pytest.raises(ParameterError, match=rf"path\[7\]={n + 3} out of range, must be -1 .* \[0, {n - 1}\]"):
        joint_deviations(dance, dance, bad)
    bad[7] = -2
    with pytest.raises(ParameterError, match="out of range"):
        range_of_motion(dance, dance, bad, exercise="x")
    with pytest.raises(ParameterError, match=r"unsure.shape=\(3,\)"):
        joint_deviations(dance, dance, np.arange(n), unsure=np.zeros(3, bool))
    bandai = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    with pytest.raises(ParameterError, match="mismatched skeletons"):
        joint_deviations(bandai, dance, np.zeros(bandai.n_frames, dtype=np.int64))
    with pytest.raises(ParameterError, match="'LowerArm_L' is not in the template's skeleton"):
        joint_deviations(bandai, dance, np.zeros(bandai.n_frames, dtype=np.int64), joints=["LowerArm_L"])
    with pytest.raises(ParameterError, match="'LeftForeArm' is not in the session's skeleton"):
        joint_deviations(bandai, dance, np.zeros(bandai.n_frames, dtype=np.int64), joints=["LeftForeArm"])
    with pytest.raises(ParameterError, match="'NoSuchJoint' is not in the template's skeleton"):
        joint_deviations(dance, dance, np.arange(n), joints=["NoSuchJoint"])
    with pytest.raises(ParameterError, match="reference='peak'"):
        range_of_motion(dance, dance, np.arange(n), exercise="x", config=CompareConfig(rom_reference="peak"))
    with pytest.raises(ParameterError, match="exercise=''"):
        range_of_motion(dance, dance, np.arange(n), exercise="")
    with pytest.raises(ParameterError, match="non-integer"):
        joint_deviations(dance, dance, np.arange(n) + 0.5)
    with pytest.raises(ParameterError, match=r"smooth_s=-1, must be a number of seconds in \[0, 10\]"):
        joint_deviations(dance, dance, np.arange(n), smooth_s=-1)


def test_summary_is_the_per_joint_reference_on_a_real_take(dance):
    """deviation_summary against the loop over joints, on a real take matched to an edited copy
    of itself: hinge joints (flexion), other joints (none), sure and unsure frames, unmatched
    frames and one joint with no sure frame at all."""
    from pipeline.deviations import SUMMARY_COLUMNS, deviation_summary
    from schemas.lake import JOINT_DEVIATION_SUMMARY
    from tests.unit.reference import deviation_summary_ref

    edited = with_flexion_change(dance, "left elbow", 30.0, np.arange(*SPAN))
    path = np.arange(dance.n_frames)
    path[:5] = -1
    unsure = np.random.default_rng(3).uniform(size=dance.n_frames) < 0.3
    dev = joint_deviations(edited, dance, path, unsure=unsure, joints=["LeftForeArm", "RightUpLeg", "Head", "LeftLeg"])
    dev.loc[dev.joint == "Head", "unsure"] = True
    got = deviation_summary(dev)
    assert tuple(got.columns) == SUMMARY_COLUMNS
    want = deviation_summary_ref(dev.assign(angle_deg=dev.angle_deg.astype(np.float32),
                                            flexion_deg=dev.flexion_deg.astype(np.float32)))  # fmt: skip
    pd.testing.assert_frame_equal(got, want[list(SUMMARY_COLUMNS)], check_dtype=False, rtol=1e-12)
    head = got.set_index("joint").loc["Head"]
    assert head.n_sure == 0 and np.isnan(head.mean_angle_deg) and np.isnan(head.max_angle_deg)
    elbow = got.set_index("joint").loc["LeftForeArm"]
    assert elbow.anatomical == "left elbow" and elbow.mean_flexion_deg > 0 and elbow.n_frames == dance.n_frames - 5
    ids = {"session_id": "s" * 16, "analysis_version": "v1", "segment": np.int32(0)}
    pa.Table.from_pandas(got.assign(**ids), schema=JOINT_DEVIATION_SUMMARY, preserve_index=False)
    assert deviation_summary(dev.iloc[:0]).empty
