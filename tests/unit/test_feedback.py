"""Feedback wording, merging, and the paper's section 8.4 correction cases on its skeleton."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from pipeline.anatomy import elevation_angles, flexion_angles
from pipeline.deviations import joint_deviations
from pipeline.errors import ParameterError
from pipeline.feedback import FEEDBACK_COLUMNS, feedback_messages, round_degrees, summarise
from schemas.lake import FEEDBACK
from tests.unit.test_anatomy import paper_motion

N = 8  # frames each static pose is held


def paper_case(template: dict, exercise: dict, joints: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    t = paper_motion(template, n_frames=N)
    e = paper_motion(exercise, n_frames=N)
    dev = joint_deviations(e, t, np.arange(N), joints=joints)
    return dev, feedback_messages(dev, None)


# --------------------------------------------------------------------- paper section 8.4


def test_paper_8_4_1_flexing_left_elbow():
    # T = [0, 0, 0], E = [0.2, -73.3, 1.1]: the paper says "Stretch your left arm 73 degrees".
    dev, msgs = paper_case({}, {"LeftForeArm": (0.2, -73.3, 1.1)}, ["LeftForeArm"])
    flex = dev["flexion_deg"].iloc[0]
    assert flex == pytest.approx(73.30, abs=0.01)  # measured: 73.303 degrees more flexed by FK
    assert len(msgs) == 1
    m = msgs.iloc[0]
    assert m.text == "Straighten your left elbow by 75 degrees"
    assert (m.joint, m.skeleton_joint, m.frame_start, m.frame_end) == ("left elbow", "LeftForeArm", 0, N - 1)
    assert m.degrees == pytest.approx(73.30, abs=0.01)


def test_paper_8_4_2_flexing_right_knee():
    # T = [0, 0, 0], E = [77.1, -12.9, -17.1]: the paper says "stretch right knee 77 degrees".
    dev, msgs = paper_case({}, {"RightLeg": (77.1, -12.9, -17.1)}, ["RightLeg"])
    flex = dev["flexion_deg"].iloc[0]
    assert flex == pytest.approx(77.52, abs=0.01)  # measured: 77.52 degrees by FK (geodesic 77.68)
    assert dev["angle_deg"].iloc[0] == pytest.approx(77.68, abs=0.01)
    assert msgs["text"].tolist() == ["Straighten your right knee by 80 degrees"]
    assert msgs["joint"].tolist() == ["right knee"]


def test_paper_8_4_3_both_arms():
    # T_right = [0, 0, 8], T_left = [0, 0, -8]; E_right = [0.2, 1.3, 57.3], E_left = [-0.1, 0.3, -56.8].
    # The paper concludes "Lower right arm 49 degrees and lower left arm 48 degrees", but by its own
    # axis rule (+Z raises the left arm, -Z raises the right) and by forward kinematics the
    # exercise arms are ~49 degrees LOWER than the template's (elevation 34/33 against 82/82), so
    # the correction is to raise them.
    t = {"RightArm": (0.0, 0.0, 8.0), "LeftArm": (0.0, 0.0, -8.0)}
    e = {"RightArm": (0.2, 1.3, 57.3), "LeftArm": (-0.1, 0.3, -56.8)}
    t_el = {k: v[0] for k, v in elevation_angles(paper_motion(t)).items()}
    e_el = {k: v[0] for k, v in elevation_angles(paper_motion(e)).items()}
    assert t_el["left shoulder"] == pytest.approx(82.49, abs=0.01)
    assert t_el["right shoulder"] == pytest.approx(81.61, abs=0.01)
    assert e_el["left shoulder"] == pytest.approx(34.23, abs=0.01)
    assert e_el["right shoulder"] == pytest.approx(32.58, abs=0.01)
    dev, msgs = paper_case(t, e, ["LeftArm", "RightArm"])
    by_joint = dev.groupby("anatomical")["flexion_deg"].first()
    assert by_joint["left shoulder"] == pytest.approx(-48.25, abs=0.01)
    assert by_joint["right shoulder"] == pytest.approx(-49.04, abs=0.01)
    assert sorted(msgs["text"]) == ["Raise your left arm 50 degrees higher", "Raise your right arm 50 degrees higher"]
    # And the other way round (template arms down, exercise arms up) it says "Lower".
    dev, msgs = paper_case(e, t, ["LeftArm", "RightArm"])
    assert sorted(msgs["text"]) == ["Lower your left arm by 50 degrees", "Lower your right arm by 50 degrees"]


def test_paper_template_pose_is_straight():
    assert flexion_angles(paper_motion({}))["left elbow"][0] == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------- merging and filtering


def frame_rows(flex: np.ndarray, *, joint="LeftForeArm", anat="left elbow", angle=None, unsure=None) -> pd.DataFrame:
    n = len(flex)
    return pd.DataFrame(
        {
            "frame": np.arange(n, dtype=np.int32),
            "template_frame": np.arange(n, dtype=np.int32),
            "joint": joint,
            "anatomical": anat,
            "dx": 0.0,
            "dy": 0.0,
            "dz": 0.0,
            "angle_deg": np.abs(flex) if angle is None else angle,
            "flexion_deg": flex,
            "unsure": np.zeros(n, bool) if unsure is None else unsure,
        }
    )


def test_consecutive_frames_merge_and_gaps_split():
    flex = np.zeros(60)
    flex[5:20] = -30.0
    flex[21] = -30.0  # one-frame gap at 20: bridged
    flex[22:30] = -34.0
    flex[45:55] = -30.0  # separate fault after a long gap
    msgs = feedback_messages(frame_rows(flex), None)
    assert msgs[["frame_start", "frame_end"]].values.tolist() == [[5, 29], [45, 54]]
    assert msgs["text"].tolist() == ["Bend your left elbow 30 degrees more"] * 2
    assert msgs["degrees"].iloc[0] == pytest.approx(30.0)
    assert tuple(msgs.columns) == FEEDBACK_COLUMNS
    strict = feedback_messages(frame_rows(flex), None, max_gap=0)
    assert strict[["frame_start", "frame_end"]].values.tolist() == [[5, 19], [21, 29], [45, 54]]


def test_direction_change_is_a_new_fault():
    flex = np.zeros(40)
    flex[0:10] = -20.0
    flex[10:20] = 25.0
    msgs = feedback_messages(frame_rows(flex), None)
    assert msgs["text"].tolist() == ["Bend your left elbow 20 degrees more", "Straighten your left elbow by 25 degrees"]


def test_threshold_min_frames_and_unsure():
    flex = np.zeros(30)
    flex[0:10] = -9.0  # below threshold
    flex[12:15] = -40.0  # too short
    flex[20:30] = -40.0
    unsure = np.zeros(30, bool)
    unsure[20:30] = True  # never a pose message from unsure frames
    assert len(feedback_messages(frame_rows(flex, unsure=unsure), None)) == 0
    low = feedback_messages(frame_rows(flex), None, threshold_deg=5.0)
    # 0-9 and 12-14 are one fault (gap of 2 bridged), 20-29 another.
    assert low[["frame_start", "frame_end"]].values.tolist() == [[0, 14], [20, 29]]


def test_turn_message_for_other_joints_and_twists():
    angle = np.zeros(20)
    angle[:10] = 22.0
    rows = frame_rows(np.full(20, np.nan), joint="Neck1", anat="neck", angle=angle)
    assert feedback_messages(rows, None)["text"].tolist() == ["Turn your neck closer to the template (off by 20 degrees)"]
    unmapped = frame_rows(np.full(20, np.nan), joint="Bone_7", anat=None, angle=angle)
    m = feedback_messages(unmapped, None).iloc[0]
    assert (m.joint, m.text) == ("Bone_7", "Turn your Bone_7 closer to the template (off by 20 degrees)")


def test_rounding_and_schema():
    assert [round_degrees(x) for x in (73.3, 77.5, 48.2, 12.4, 1.0, -26.0)] == [75, 80, 50, 10, 5, 25]
    flex = np.full(10, -47.6)
    msgs = feedback_messages(frame_rows(flex), None)
    assert msgs["degrees"].iloc[0] == pytest.approx(47.6)
    pa.Table.from_pandas(msgs.assign(session_id="s" * 16, analysis_version="v1", segment=np.int32(0)), schema=FEEDBACK, preserve_index=False)


def rom_rows(rows: list[dict], **base) -> pd.DataFrame:
    """RANGE_OF_MOTION-like rows: each dict's peaks and deficit, the rest from ``base``."""
    defaults = {
        "exercise": "curl", "joint": "LeftForeArm", "anatomical": "left elbow", "measure": "flexion",
        "template_neutral_deg": 5.0, "session_neutral_deg": 5.0, "template_peak_deg": 90.0,
    }
    out = []
    for k, r in enumerate(rows):
        row = {**defaults, **base, "repetition": k, "frame_start": 60 * k, "frame_end": 60 * k + 59, **r}
        row.setdefault("session_peak_deg", row["template_peak_deg"] - row.get("deficit_deg", 0.0))
        row.setdefault("deficit_deg", row["template_peak_deg"] - row["session_peak_deg"])
        row.setdefault("template_range_deg", row["template_peak_deg"])
        row.setdefault("session_range_deg", row["session_peak_deg"])
        out.append(row)
    return pd.DataFrame(out)


def test_range_wording_follows_the_corrected_number():
    none = frame_rows(np.zeros(5))
    cases = [
        (dict(), [{"deficit_deg": 40.0}, {"deficit_deg": 38.0}, {"deficit_deg": 44.0}],
         "Bend your left elbow 40 degrees further at the top of each repetition", 40.0),
        (dict(), [{"deficit_deg": -22.0}], "Bend your left elbow 20 degrees less far at the top of each repetition", 22.0),
        (dict(joint="LeftArm", anatomical="left shoulder", measure="elevation"), [{"deficit_deg": 31.0}],
         "Raise your left arm 30 degrees higher at the top of each repetition", 31.0),
        (dict(joint="LeftArm", anatomical="left shoulder", measure="elevation"), [{"deficit_deg": -12.5}],
         "Raise your left arm 10 degrees less high at the top of each repetition", 12.5),
        (dict(joint="RightLeg", anatomical="right knee", measure="extension"), [{"deficit_deg": 15.0}],
         "Straighten your right knee 15 degrees further in each repetition", 15.0),
        (dict(joint="Neck", anatomical="neck", measure="rotation", template_neutral_deg=None, session_neutral_deg=None),
         [{"deficit_deg": -20.0}], "Move your neck 20 degrees less far in each repetition", 20.0),
    ]
    for base, rows, text, degrees in cases:
        msgs = feedback_messages(none, rom_rows(rows, **base))
        assert msgs["text"].tolist() == [text]
        m = msgs.iloc[0]
        assert m.kind == "range" and m.degrees == pytest.approx(degrees) and m.threshold_deg == 10.0
        assert (m.frame_start, m.frame_end) == (0, 60 * len(rows) - 1)


def test_range_threshold_acts_on_the_median_over_repetitions():
    none = frame_rows(np.zeros(5))
    # one repetition past the threshold, the session's median below it: nothing to say
    assert len(feedback_messages(none, rom_rows([{"deficit_deg": 6.0}, {"deficit_deg": 14.0}, {"deficit_deg": 8.0}]))) == 0
    got = feedback_messages(none, rom_rows([{"deficit_deg": 6.0}, {"deficit_deg": 14.0}, {"deficit_deg": 8.0}]), threshold_deg=7.5)
    assert got["degrees"].tolist() == [8.0] and got["threshold_deg"].tolist() == [7.5]


def test_bottom_only_when_it_truly_differs():
    none = frame_rows(np.zeros(5))
    # same peak, but the elbow stops 30 degrees short of straight between repetitions
    stuck = [{"deficit_deg": 0.0, "session_range_deg": 60.0}] * 3
    assert feedback_messages(none, rom_rows(stuck))["text"].tolist() == [
        "Straighten your left elbow 30 degrees further at the bottom of each repetition"
    ]
    arm = dict(joint="LeftArm", anatomical="left shoulder", measure="elevation")
    assert feedback_messages(none, rom_rows([{"deficit_deg": 0.0, "session_range_deg": 70.0}], **arm))["text"].tolist() == [
        "Lower your left arm 20 degrees further at the bottom of each repetition"
    ]
    # a smaller peak is not a bottom fault, and a bottom lower than the template's is none
    assert feedback_messages(none, rom_rows([{"deficit_deg": 25.0}]))["text"].tolist() == [
        "Bend your left elbow 25 degrees further at the top of each repetition"
    ]
    deeper = [{"deficit_deg": 0.0, "template_range_deg": 70.0}]  # the template stops 20 short, the session does not
    assert len(feedback_messages(none, rom_rows(deeper))) == 0


def test_a_range_fault_is_not_repeated_as_pose_faults():
    flex = np.zeros(60)
    flex[10:40] = -30.0  # frames far below the template's flexion: "bend more"...
    dev = frame_rows(flex)
    lean = frame_rows(np.full(60, np.nan), joint="LowerBack", anat="lower back", angle=np.where(np.arange(60) >= 20, 15.0, 0.0))
    both = pd.concat([dev, lean], ignore_index=True)
    msgs = feedback_messages(both, rom_rows([{"deficit_deg": 30.0}]))
    # ...the range says it once, and the compensation the range cannot see stays
    assert msgs["text"].tolist() == [
        "Bend your left elbow 30 degrees further at the top of each repetition",
        "Turn your lower back closer to the template (off by 15 degrees)",
    ]
    # a key joint with no range fault gets no bend/raise pose message either: the range speaks for it
    assert feedback_messages(dev, rom_rows([{"deficit_deg": 4.0}]))["kind"].tolist() == []
    # but a different plane (rotation the flexion does not explain) is said
    twist = frame_rows(np.full(60, 3.0), angle=np.full(60, 20.0))
    assert feedback_messages(twist, rom_rows([{"deficit_deg": 4.0}]))["text"].tolist() == [
        "Turn your left elbow closer to the template (off by 20 degrees)"
    ]


def test_summarise():
    assert summarise(feedback_messages(frame_rows(np.zeros(5)), None)) == [
        "No corrections: the exercise matches the template."
    ]
    flex = np.zeros(60)
    flex[0:10] = -30.0
    flex[30:40] = -30.0
    lines = summarise(feedback_messages(frame_rows(flex), None))
    assert lines == ["Bend your left elbow 30 degrees more (x2, first at frame 0)"]


def test_bad_inputs():
    rows = frame_rows(np.zeros(5))
    with pytest.raises(ParameterError, match="threshold_deg=0, must be > 0"):
        feedback_messages(rows, None, threshold_deg=0)
    with pytest.raises(ParameterError, match="min_frames=0"):
        feedback_messages(rows, None, min_frames=0)
    with pytest.raises(ParameterError, match=r"deviations_df lacks columns \['flexion_deg'\]"):
        feedback_messages(rows.drop(columns="flexion_deg"), None)
    with pytest.raises(ParameterError, match="rom_df lacks columns"):
        feedback_messages(rows, pd.DataFrame({"repetition": [0]}))
    with pytest.raises(ParameterError, match="max_items=0"):
        summarise(feedback_messages(rows, None), max_items=0)


def test_message_kinds_per_row_equal_the_rule_per_name():
    from pipeline.feedback import _kind_of, _kinds

    names = pd.Series(["left elbow", None, "right hip", "head", "left elbow", np.nan, "right knee", "left shoulder"] * 50)
    np.testing.assert_array_equal(_kinds(names), names.map(_kind_of).to_numpy())
