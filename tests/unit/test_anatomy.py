"""Anatomical names, hinge joints and angles on every skeleton family of the real set."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.anatomy import (
    ELEVATIONS,
    HINGES,
    anatomical_name,
    anatomical_names,
    elevation_angles,
    elevation_joints,
    flexion_angles,
    hinge_joints,
    joint_measures,
)
from pipeline.bvh import read_bvh
from pipeline.errors import ParameterError
from pipeline.kinematics import forward_kinematics
from pipeline.motion import Motion
from tests.conftest import SHARED_BVH, real_file

# ------------------------------------------------ the paper's appendix-C skeleton (shared by the
# deviation and feedback tests)

# (joint, parent, offset) in file order; every joint "Zrotation Yrotation Xrotation", the root
# also "Xposition Yposition Zposition" first. The paper prints "RightLeg III": a typo for RightLeg.
TREE = [
    ("Hips", None, (0, 0, 0)),
    ("LHipJoint", "Hips", (0, 0, 0)),
    ("LeftUpLeg", "LHipJoint", (1.28858, -1.83292, 1.03970)),
    ("LeftLeg", "LeftUpLeg", (2.47846, -6.80952, 0.0)),
    ("LeftFoot", "LeftLeg", (2.75274, -7.56311, 0.0)),
    ("LeftToeBase", "LeftFoot", (0.12848, -0.35301, 1.68223)),
    ("RHipJoint", "Hips", (0, 0, 0)),
    ("RightUpLeg", "RHipJoint", (-1.31183, -1.83292, 1.03970)),
    ("RightLeg", "RightUpLeg", (-2.44740, -6.72417, 0.0)),
    ("RightFoot", "RightLeg", (-2.67343, -7.34519, 0.0)),
    ("RightToeBase", "RightFoot", (-0.16914, -0.46471, 1.77626)),
    ("LowerBack", "Hips", (0, 0, 0)),
    ("Spine", "LowerBack", (0.01249, 2.14252, 0.03842)),
    ("Spine1", "Spine", (-0.02957, 2.14199, -0.03751)),
    ("Neck", "Spine1", (0, 0, 0)),
    ("Neck1", "Neck", (-0.01678, 1.65709, -0.05476)),
    ("Head", "Neck1", (0.07912, 1.58331, -0.11843)),
    ("LeftShoulder", "Spine1", (0, 0, 0)),
    ("LeftArm", "LeftShoulder", (3.39556, 1.16496, 0.08673)),
    ("LeftForeArm", "LeftArm", (5.23910, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (3.31467, 0.0, 0.0)),
    ("LeftFingerBase", "LeftHand", (0, 0, 0)),
    ("LeftHandIndex1", "LeftFingerBase", (0.96590, 0.0, 0.0)),
    ("LThumb", "LeftHand", (0, 0, 0)),
    ("RightShoulder", "Spine1", (0, 0, 0)),
    ("RightArm", "RightShoulder", (-3.27193, 1.31331, 0.33940)),
    ("RightForeArm", "RightArm", (-5.30252, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-3.67875, 0.0, 0.0)),
    ("RightFingerBase", "RightHand", (0, 0, 0)),
    ("RightHandIndex1", "RightFingerBase", (-0.59481, 0.0, 0.0)),
    ("RThumb", "RightHand", (0, 0, 0)),
]
END_SITES = {
    "LeftToeBase": (0, 0, 0.87311),
    "RightToeBase": (0, 0, 0.92777),
    "Head": (0.03298, 1.73940, -0.04271),
    "LeftHandIndex1": (0.77873, 0, 0),
    "LThumb": (0.79062, 0, 0.79062),
    "RightHandIndex1": (-0.47955, 0, 0),
    "RThumb": (-0.48687, 0, 0.48687),
}
N_CHANNELS = 6 + 3 * (len(TREE) - 1)


def hierarchy() -> str:
    kids: dict = {}
    for n, p, _ in TREE:
        kids.setdefault(p, []).append(n)
    off = {n: o for n, _, o in TREE}
    out = ["HIERARCHY"]

    def emit(n: str, depth: int) -> None:
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {n}")
        out.append(pad + "{")
        out.append(pad + "  OFFSET " + " ".join(f"{v:.5f}" for v in off[n]))
        pos = "Xposition Yposition Zposition " if depth == 0 else ""
        out.append(pad + f"  CHANNELS {6 if depth == 0 else 3} {pos}Zrotation Yrotation Xrotation")
        for c in kids.get(n, []):
            emit(c, depth + 1)
        if n in END_SITES:
            end = " ".join(f"{v:.5f}" for v in END_SITES[n])
            out.extend([pad + "  End Site", pad + "  {", pad + "    OFFSET " + end, pad + "  }"])
        out.append(pad + "}")

    emit("Hips", 0)
    return "\n".join(out) + "\n"


def paper_values(frames: list[dict[str, tuple[float, float, float]]]) -> np.ndarray:
    """MOTION rows from per-frame ``{joint: (rx, ry, rz)}`` (degrees about X, Y, Z); others 0."""
    skel = paper_motion({}).skeleton
    rows = np.zeros((len(frames), N_CHANNELS))
    for f, setting in enumerate(frames):
        for name, xyz in setting.items():
            j = skel.joints[skel.index(name)]
            for k, ch in enumerate(j.channels):
                if ch.endswith("rotation"):
                    rows[f, j.channel_start + k] = xyz["XYZ".index(ch[0])]
    return rows


_BASE: list[Motion] = []


def paper_motion(setting: dict[str, tuple[float, float, float]] | None = None, *, n_frames: int = 1,
                 values: np.ndarray | None = None) -> Motion:
    """A motion on the appendix-C skeleton: ``setting`` held for ``n_frames``, or explicit ``values``."""
    if not _BASE:
        text = hierarchy() + "MOTION\nFrames: 1\nFrame Time: 0.0083333\n" + " ".join(["0"] * N_CHANNELS) + "\n"
        _BASE.append(read_bvh(text.encode()))
    base = _BASE[0]
    if values is None:
        values = paper_values([setting or {}] * n_frames) if setting else np.zeros((n_frames, N_CHANNELS))
    return Motion(skeleton=base.skeleton, frame_time=base.frame_time, values=np.asarray(values, dtype=np.float64),
                  source="paper-appendix-C")


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("LeftForeArm", "left elbow"),
        ("RightLeg", "right knee"),
        ("LeftUpLeg", "left hip"),
        ("LeftArm", "left shoulder"),
        ("LeftElbow", "left elbow"),
        ("RightKnee", "right knee"),
        ("LeftHip", "left hip"),
        ("lradius", "left elbow"),
        ("rtibia", "right knee"),
        ("lhumerus", "left shoulder"),
        ("lfemur", "left hip"),
        ("lclavicle", "left collarbone"),
        ("LowerArm_L", "left elbow"),
        ("LowerLeg_R", "right knee"),
        ("UpperArm_R", "right shoulder"),
        ("UpperLeg_L", "left hip"),
        ("lForeArm", "left elbow"),
        ("rShin", "right knee"),
        ("lShldr", "left shoulder"),
        ("rThigh", "right hip"),
        ("LeftCollar", "left collarbone"),
        ("LeftWrist", "left wrist"),
        ("LeftAnkle", "left ankle"),
        ("LeftFoot", "left ankle"),
        ("LeftToeBase", "left toes"),
        ("LowerBack", "lower back"),
        ("lowerback", "lower back"),
        ("abdomen", "lower back"),
        ("upperback", "upper back"),
        ("Neck", "neck"),
        ("lowerneck", "neck"),
        ("Head", "head"),
        ("Hips", "pelvis"),
        ("pelvis", "pelvis"),
        ("LeftHandIndex1", "left fingers"),
        ("RThumb", "right thumb"),
        ("mixamorig:LeftForeArm", "left elbow"),
        ("Unknown_Bone_7", None),
    ],
)
def test_anatomical_name_by_name(name, expected):
    assert anatomical_name(name) == expected


def test_left_shoulder_is_the_collarbone_only_where_the_hierarchy_says_so():
    mb = read_bvh(real_file("cmu-cgspeed-mb/05_20.bvh")).skeleton
    max3 = read_bvh(real_file("cmu-cgspeed-3dsmax/131_01.bvh")).skeleton
    bandai = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh")).skeleton
    assert anatomical_name("LeftShoulder", mb) == "left collarbone"
    assert anatomical_name("LeftArm", mb) == "left shoulder"
    assert anatomical_name("LeftShoulder", max3) == "left shoulder"
    assert anatomical_name("LeftCollar", max3) == "left collarbone"
    assert anatomical_name("Shoulder_L", bandai) == "left collarbone"
    # 3dsMax lhand hangs below LeftWrist: it is the hand, not the wrist.
    assert anatomical_names(max3)["lhand"] == "left hand"
    assert anatomical_names(mb)["LeftHand"] == "left wrist"
    names = anatomical_names(mb)
    assert (names["LowerBack"], names["Spine"], names["Spine1"]) == ("lower back", "mid back", "upper back")
    # found once per hierarchy: a caller's changes to its copy do not reach the next caller
    names["Spine"] = "changed"
    assert anatomical_names(mb)["Spine"] == "mid back"


HINGE_NAMES = {
    "cmu-cgspeed-mb": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "xia-cmu-skeleton": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "cmu-cgspeed-3dsmax": ("LeftElbow", "RightElbow", "LeftKnee", "RightKnee"),
    "cmu-cgspeed-daz": ("lForeArm", "rForeArm", "lShin", "rShin"),
    "animated-drawings-27j": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "animated-drawings-cmu-asf": ("lradius", "rradius", "ltibia", "rtibia"),
    "bandai-namco": ("LowerArm_L", "LowerArm_R", "LowerLeg_L", "LowerLeg_R"),
    "brekel-kinect": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "misc": ("LeftElbow", "RightElbow", "LeftKnee", "RightKnee"),
    "optitrack-arena": ("LeftElbow", "RightElbow", "LeftKnee", "RightKnee"),
    "perception-neuron": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "emotion-walk": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "rokoko": ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg"),
    "perfume": ("LeftElbow", "RightElbow", "LeftKnee", "RightKnee"),
}
# Families in the set that lack elbows or knees: none (every file maps all four).
EXCEPTIONS: dict[str, set[str]] = {}


def _all_files():
    if not SHARED_BVH.is_dir():
        return []
    return sorted(SHARED_BVH.glob("*/*.bvh"))


def test_every_real_file_maps_elbows_and_knees(shared_bvh):
    files = _all_files()
    assert len(files) >= 30
    for f in files:
        family = f.parent.name
        m = read_bvh(f)
        sk = m.skeleton
        hinges = hinge_joints(sk)
        expected = set(HINGES) - EXCEPTIONS.get(family, set())
        assert set(hinges) == expected, f"{f.name}: {sorted(hinges)}"
        got = tuple(sk.names[hinges[a][1]] for a in HINGES)
        assert got == HINGE_NAMES[family], f"{family}/{f.name}: {got}"
        assert set(elevation_joints(sk)) == set(ELEVATIONS), f.name
        flex = flexion_angles(m)
        elev = elevation_angles(m)
        for anat, v in {**flex, **elev}.items():
            assert v.shape == (m.n_frames,)
            assert np.all((v >= 0) & (v <= 180)), f"{f.name} {anat}"
        for anat, v in flex.items():
            # Plausible: a real elbow/knee rarely passes 160 degrees and is not bent beyond 110
            # for a whole take (the least straight is the punching guard of depressed_18_000,
            # right elbow 97-104 degrees).
            assert np.percentile(v, 95) < 160, f"{f.name} {anat} p95={np.percentile(v, 95):.0f}"
            assert v.min() < 110, f"{f.name} {anat} min={v.min():.0f}"


@pytest.mark.parametrize("rel", ["cmu-cgspeed-mb/05_20.bvh", "cmu-cgspeed-mb/walk.bvh", "perfume/A_test.bvh"])
def test_rest_frame_has_straight_limbs_and_horizontal_arms(rel):
    # These takes begin with a T-pose frame (MANIFEST): limbs straight, arms out to the side.
    m = read_bvh(real_file(rel))
    pos = forward_kinematics(m, frames=np.array([0]))
    flex = flexion_angles(pos, m.skeleton)
    elev = elevation_angles(pos, m.skeleton)
    for anat in HINGES:
        assert flex[anat][0] < 5, (anat, flex[anat][0])
    for anat in ("left shoulder", "right shoulder"):
        assert 75 < elev[anat][0] < 105, (anat, elev[anat][0])


def test_flexion_ignores_local_axes():
    # Paper skeleton: bending the left elbow 60 degrees about Y or about Z gives 60 either way.
    about_y = paper_motion({"LeftForeArm": (0, -60, 0)})
    about_z = paper_motion({"LeftForeArm": (0, 0, 60)})
    assert flexion_angles(about_y)["left elbow"][0] == pytest.approx(60, abs=1e-9)
    assert flexion_angles(about_z)["left elbow"][0] == pytest.approx(60, abs=1e-9)
    # Twisting about the forearm's own axis (X) bends nothing.
    assert flexion_angles(paper_motion({"LeftForeArm": (70, 0, 0)}))["left elbow"][0] == pytest.approx(0, abs=1e-9)


def test_elevation_of_the_paper_arm():
    # Left upper arm lies along +X: +Z raises it, -Z lowers it (paper section 8.4.3).
    rest = elevation_angles(paper_motion({}))["left shoulder"][0]
    up = elevation_angles(paper_motion({"LeftArm": (0, 0, 30)}))["left shoulder"][0]
    down = elevation_angles(paper_motion({"LeftArm": (0, 0, -30)}))["left shoulder"][0]
    assert 85 < rest < 95
    assert up == pytest.approx(rest + 30, abs=1.5)
    assert down == pytest.approx(rest - 30, abs=1.5)


def test_joint_measures_labels():
    sk = paper_motion({}).skeleton
    meas = joint_measures(sk)
    by_name = {sk.names[i]: v for i, v in meas.items()}
    assert by_name["LeftForeArm"] == ("left elbow", "flexion")
    assert by_name["RightLeg"] == ("right knee", "flexion")
    assert by_name["LeftArm"] == ("left shoulder", "elevation")
    assert by_name["RightUpLeg"] == ("right hip", "elevation")
    assert by_name["Neck"] == ("neck", "rotation")


def test_bad_inputs():
    m = paper_motion({})
    with pytest.raises(ParameterError, match="skeleton is required"):
        flexion_angles(np.zeros((1, m.n_joints, 3)))
    with pytest.raises(ParameterError, match=r"positions.shape=\(1, 3, 3\), must be \(n_frames, 31, 3\)"):
        flexion_angles(np.zeros((1, 3, 3)), m.skeleton)
    other = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    with pytest.raises(ParameterError, match="does not match"):
        flexion_angles(m, other.skeleton)
