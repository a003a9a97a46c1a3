"""pipeline.synth: anatomically right exercises (checked by forward kinematics), truthful ground truth
and deterministic output (the demo clinic written from them: tests/flows/test_demo_clinic.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.bvh import read_bvh
from pipeline.bvh_write import format_bvh
from pipeline.errors import ParameterError
from pipeline.synth import (
    EXERCISES,
    EXTRA_ACTIONS,
    Curve,
    ExerciseSpec,
    _forward_kinematics,
    cmu_skeleton,
    make_session,
    make_template,
    rep_frames,
)

SHARED_BVH = Path(__file__).parents[2].parent / "shared" / "data" / "bvh"

CMU_NAMES = [
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb",
]  # fmt: skip


# --------------------------------------------------------------------------- an independent FK


def fk(motion) -> dict[str, np.ndarray]:
    """World joint positions by name, composing scipy Rotations (independent of synth's kernel)."""
    skel = motion.skeleton
    pos: list[np.ndarray] = []
    rot: list[Rotation] = []
    for j, joint in enumerate(skel.joints):
        order = joint.rotation_order
        local = Rotation.from_euler(order, motion.euler_ordered(j), degrees=True)
        if joint.parent < 0:
            pos.append(np.asarray(joint.offset) + motion.positions(j))
            rot.append(local)
        else:
            p = joint.parent
            pos.append(pos[p] + rot[p].apply(joint.offset))
            rot.append(rot[p] * local)
    return {name: pos[i] for i, name in enumerate(skel.names)}


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between vectors ``a`` and ``b`` (``[n, 3]``)."""
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def clean(name: str, **kw):
    """A noise-free template (one repetition) and its FK positions."""
    m = make_template(name, noise_deg=0.0, **kw)
    return m, fk(m)


def peak_frame(name: str, fps: float = 30.0) -> int:
    spec = EXERCISES.get(name) or EXTRA_ACTIONS[name]
    n = rep_frames(spec, fps)
    return int(round(fps)) + int((spec.rise + spec.hold / 2) * n)


# --------------------------------------------------------------------------- skeleton


def test_cmu_skeleton_layout():
    skel = cmu_skeleton()
    assert skel.names == CMU_NAMES
    assert skel.n_channels == 6 + 30 * 3
    assert skel.joints[0].channels == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert all(j.channels == ("Zrotation", "Yrotation", "Xrotation") for j in skel.joints[1:])
    leaves = {j.name for i, j in enumerate(skel.joints) if i not in set(skel.parents.tolist())}
    assert leaves == {"LeftToeBase", "RightToeBase", "Head", "LeftHandIndex1", "LThumb", "RightHandIndex1", "RThumb"}
    assert {j.name for j in skel.joints if j.end_sites} == leaves
    parent = {j.name: skel.names[j.parent] for j in skel.joints[1:]}
    assert parent["LeftForeArm"] == "LeftArm" and parent["LThumb"] == "LeftHand" and parent["Neck"] == "Spine1"
    # Mirror symmetric, in a plausible unit: about 1.75 m at ~5.64 cm per unit.
    m, p = clean("elbow_flexion")
    height = p["Head"][0, 1] + 3.5
    assert 29 < height < 33
    for left, right in [("LeftHand", "RightHand"), ("LeftFoot", "RightFoot"), ("LeftArm", "RightArm")]:
        np.testing.assert_allclose(p[left][0] * [-1, 1, 1], p[right][0], atol=1e-9)


def test_cmu_skeleton_matches_real_topology():
    real = SHARED_BVH / "cmu-cgspeed-mb" / "05_20.bvh"
    if not real.is_file():
        pytest.skip(f"real CMU file not found at {real}")
    r = read_bvh(real).skeleton
    s = cmu_skeleton()
    assert r.names == s.names
    assert r.parents.tolist() == s.parents.tolist()
    assert [j.channels for j in r.joints] == [j.channels for j in s.joints]
    assert [len(j.end_sites) for j in r.joints] == [len(j.end_sites) for j in s.joints]


def test_internal_fk_matches_scipy():
    m, _ = make_session("squat", n_reps=1, seed=2)
    pos, _ = _forward_kinematics(m.skeleton, m.values)
    ref = fk(m)
    for i, name in enumerate(m.skeleton.names):
        np.testing.assert_allclose(pos[:, i], ref[name], atol=1e-9)


# --------------------------------------------------------------------------- anatomy by FK


def test_elbow_flexion_bends_left_elbow_to_120_forward():
    m, p = clean("elbow_flexion")
    upper = p["LeftForeArm"] - p["LeftArm"]
    fore = p["LeftHand"] - p["LeftForeArm"]
    bend = angle(upper, fore)
    k = peak_frame("elbow_flexion")
    assert bend[0] < 8
    assert 115 < bend[k] < 125
    assert bend.max() == pytest.approx(bend[k], abs=0.5)
    # The hand comes forward and up, in front of the body (not hyperextension backwards).
    assert p["LeftHand"][k, 2] - p["LeftForeArm"][k, 2] > 3.5
    assert p["LeftHand"][k, 1] > p["LeftForeArm"][k, 1]
    # The right arm does not move.
    assert np.ptp(p["RightHand"], axis=0).max() < 1e-9


def test_shoulder_abduction_lifts_hands_above_shoulders_sideways():
    m, p = clean("shoulder_abduction")
    k = peak_frame("shoulder_abduction")
    for side, sign in (("Left", 1), ("Right", -1)):
        hand, shoulder = p[f"{side}Hand"], p[f"{side}Arm"]
        assert hand[0, 1] < shoulder[0, 1] - 8  # arms hang at rest
        assert hand[k, 1] > shoulder[k, 1] + 1  # raised above shoulder height
        assert sign * (hand[k, 0] - shoulder[k, 0]) > 8  # out to the side, not forward
        assert abs(hand[k, 2] - shoulder[k, 2]) < 1
        raise_deg = angle(p[f"{side}ForeArm"][[0]] - shoulder[[0]], p[f"{side}ForeArm"][[k]] - shoulder[[k]])
        assert 90 < raise_deg[0] < 110


def test_squat_knees_90_hips_80_feet_planted():
    m, p = clean("squat")
    k = peak_frame("squat")
    for side in ("Left", "Right"):
        thigh = p[f"{side}Leg"] - p[f"{side}UpLeg"]
        shank = p[f"{side}Foot"] - p[f"{side}Leg"]
        trunk = p["Spine"] - p["Hips"]
        knee = angle(thigh, shank)
        hip = 180 - angle(trunk, thigh)
        assert knee[0] < 1
        assert 85 < knee[k] < 95
        assert 75 < hip[k] - hip[0] < 90  # the spine bone leans 2.5 degrees back at rest
        # The knee goes forward, over the toes; the feet do not move.
        assert p[f"{side}Leg"][k, 2] > p[f"{side}Foot"][k, 2] + 2
        assert np.ptp(p[f"{side}Foot"], axis=0).max() < 1e-9
        assert np.ptp(p[f"{side}ToeBase"], axis=0).max() < 1e-9
    assert p["Hips"][k, 1] < p["Hips"][0, 1] - 3  # the pelvis goes down
    assert p["LeftToeBase"][0, 1] == pytest.approx(0.0, abs=1e-9)


def test_hip_abduction_moves_left_leg_out_35():
    m, p = clean("hip_abduction")
    k = peak_frame("hip_abduction")
    # The right (standing) thigh stays along the pelvis' vertical: the angle between the thighs.
    abduction = angle(p["LeftLeg"] - p["LeftUpLeg"], p["RightLeg"] - p["RightUpLeg"])
    assert abduction[0] < 1
    assert 32 < abduction[k] < 38
    assert p["LeftFoot"][k, 0] - p["LeftFoot"][0, 0] > 4  # out to the left (+X)
    assert abs(p["LeftFoot"][k, 2] - p["LeftFoot"][0, 2]) < 0.5  # not forward
    assert np.ptp(p["RightFoot"], axis=0).max() < 1e-9  # standing leg planted


def test_trunk_side_bend_to_the_left_30():
    m, p = clean("trunk_side_bend")
    k = peak_frame("trunk_side_bend")
    tilt = angle(p["Neck1"] - p["LowerBack"], np.array([[0.0, 1.0, 0.0]]))
    assert tilt[0] < 3
    assert 15 < tilt[k] < 30
    assert p["Head"][k, 0] > p["Head"][0, 0] + 2
    assert np.ptp(p["LeftFoot"], axis=0).max() < 1e-9


def test_neck_rotation_turns_head_left():
    m = make_template(EXTRA_ACTIONS["neck_rotation"], noise_deg=0.0)
    q = Rotation.from_quat(m.quaternions()[:, m.skeleton.index("Head")])
    face = (Rotation.from_quat(m.quaternions()[:, m.skeleton.index("Neck1")]) * q).apply([0, 0, 1])
    k = peak_frame("neck_rotation")
    assert face[k, 0] > 0.9  # facing +X, the subject's left


# --------------------------------------------------------------------------- templates and sessions


def test_template_shape_idle_and_noise():
    spec = EXERCISES["elbow_flexion"]
    m = make_template(spec, fps=30, n_reps=2, idle_s=1.0, seed=4)
    assert m.n_frames == 30 + 2 * rep_frames(spec, 30) + 30
    assert m.fps == pytest.approx(30)
    clean_m = make_template(spec, fps=30, n_reps=2, idle_s=1.0, noise_deg=0.0)
    rot_cols = [c for j in m.skeleton.joints for c in range(j.channel_start + len(j.channels) - 3, j.channel_start + len(j.channels))]
    noise = (m.values - clean_m.values)[:, rot_cols]
    assert 0.25 < noise.std() < 0.35
    # Idle frames of the clean template are the rest pose.
    np.testing.assert_allclose(clean_m.values[:30], clean_m.values[[0] * 30])


@pytest.mark.parametrize("name", sorted({**EXERCISES, **EXTRA_ACTIONS}))
def test_deterministic_and_seed_dependent(name):
    a, ta = make_session(name, n_reps=3, glitch=(3.0, 0.5), euler_flip=True, pause_s=1.0, seed=11)
    b, tb = make_session(name, n_reps=3, glitch=(3.0, 0.5), euler_flip=True, pause_s=1.0, seed=11)
    c, _ = make_session(name, n_reps=3, glitch=(3.0, 0.5), euler_flip=True, pause_s=1.0, seed=12)
    assert format_bvh(a) == format_bvh(b)
    assert format_bvh(a) != format_bvh(c)
    np.testing.assert_array_equal(ta.template_frame, tb.template_frame)
    assert format_bvh(make_template(name, seed=1)) == format_bvh(make_template(name, seed=1))


def test_truth_phase_monotone_and_reps_contiguous():
    m, t = make_session("squat", n_reps=5, pause_s=2.0, idle_start_s=1.5, idle_end_s=2.5, seed=7)
    assert t.n_frames == m.n_frames
    assert t.n_reps == 5
    b = t.rep_bounds
    assert b[0, 0] == round(1.5 * 30)
    assert m.n_frames - b[-1, 1] == round(2.5 * 30)
    assert (b[:, 1] > b[:, 0]).all() and (b[1:, 0] >= b[:-1, 1]).all()
    assert (t.label == "pause").sum() == 60
    for r, (s, e) in enumerate(b):
        ph = t.phase[s:e]
        assert (np.diff(ph) > 0).all() and ph[0] == 0 and ph[-1] < 1
        tf = t.template_frame[s:e]
        assert (np.diff(tf) >= 0).all()
        assert tf[0] == t.template_idle_frames and tf[-1] <= t.template_idle_frames + t.template_rep_frames - 1
        assert (t.rep[s:e] == r).all()
    outside = t.rep == -1
    assert np.isnan(t.phase[outside]).all() and (t.template_frame[outside] == -1).all()
    assert set(np.unique(t.label[outside])) == {"idle", "pause"}


def test_truth_template_frame_matches_template_pose():
    """At template_frame[f] the template holds the pose the session holds at f (no noise, full ROM)."""
    spec = EXERCISES["elbow_flexion"]
    tmpl = make_template(spec, noise_deg=0.0)
    m, t = make_session(spec, n_reps=3, rom_jitter=0.0, noise_deg=0.0, drift=0.0, speed=0.7, seed=3)
    j = m.skeleton.index("LeftForeArm")
    col = m.skeleton.joints[j].column("Yrotation")
    ok = t.template_frame >= 0
    diff = m.values[ok, col] - tmpl.values[t.template_frame[ok], col]
    # One template frame of 4 s x 30 fps is at most ~4.5 degrees of elbow travel.
    assert np.abs(diff).max() < 5
    assert np.abs(diff).mean() < 1.5


def test_rom_scale_and_speed():
    spec = EXERCISES["elbow_flexion"]
    col = cmu_skeleton().joints[cmu_skeleton().index("LeftForeArm")].column("Yrotation")
    full, tf = make_session(spec, n_reps=4, rom_jitter=0.0, noise_deg=0.0, seed=1)
    half, th = make_session(spec, n_reps=4, rom_jitter=0.0, noise_deg=0.0, rom_scale=0.5, seed=1)
    assert full.values[:, col].min() == pytest.approx(-120, abs=0.5)
    assert half.values[:, col].min() == pytest.approx(-5 - 57.5, abs=0.5)
    assert th.rom_scale == 0.5 and np.allclose(th.rep_rom, 0.5)
    fast, tfast = make_session(spec, n_reps=4, speed=2.0, speed_jitter=0.0, seed=1)
    assert (np.diff(tfast.rep_bounds, axis=1) == round(4.0 / 2 * 30)).all()
    hi, thi = make_session(spec, n_reps=4, fps=60, speed_jitter=0.0, seed=1)
    assert hi.fps == pytest.approx(60) and (np.diff(thi.rep_bounds, axis=1) == 240).all()
    assert thi.template_frame.max() < thi.template_idle_frames + thi.template_rep_frames


def test_glitch_frames_corrupted_and_marked():
    clean_m, _ = make_session("squat", n_reps=3, seed=9)
    m, t = make_session("squat", n_reps=3, glitch=(4.0, 0.5), seed=9)
    g0, g1 = t.glitch_frames
    assert (g0, g1) == (120, 135)
    assert (t.label[g0:g1] == "glitch").all() and (t.template_frame[g0:g1] == -1).all()
    assert np.isnan(t.phase[g0:g1]).all()
    d = np.abs(m.values - clean_m.values)
    assert d[g0:g1].max() > 90
    assert d[:g0].max() == 0 and d[g1:].max() == 0


def test_euler_flip_changes_angles_not_rotations():
    a, ta = make_session("elbow_flexion", n_reps=3, seed=5)
    b, tb = make_session("elbow_flexion", n_reps=3, euler_flip=True, seed=5)
    assert not ta.flipped.any() and tb.flipped.any()
    j = a.skeleton.index("LeftForeArm")
    assert tb.flipped[:, j].any()
    jumps = np.abs(np.diff(b.euler_xyz()[:, j], axis=0)).max()
    assert jumps > 90
    qa, qb = a.quaternions(), b.quaternions()
    dot = np.abs(np.sum(qa * qb, axis=-1))
    np.testing.assert_allclose(dot, 1.0, atol=1e-9)


def test_root_drift_and_planting():
    m, t = make_session("shoulder_abduction", n_reps=3, drift=2.0, noise_deg=0.0, seed=2)
    p = fk(m)
    # Drift moves the whole body slowly; the feet slide with it but nothing jumps.
    step = np.linalg.norm(np.diff(p["LeftFoot"], axis=0), axis=1)
    assert step.max() < 0.1
    assert np.ptp(p["LeftFoot"][:, [0, 2]], axis=0).max() > 0.5
    assert np.ptp(p["LeftFoot"][:, 1]) < 0.05  # yaw and slide, the feet stay on the floor
    still, _ = make_session("shoulder_abduction", n_reps=3, drift=0.0, noise_deg=0.0, seed=2)
    ps = fk(still)
    assert np.ptp(ps["LeftFoot"], axis=0).max() < 1e-9


def test_custom_spec_and_curve_validation():
    spec = ExerciseSpec("wrist", "wrist flexion", (Curve("LeftHand", "Z", -60.0),), rep_s=2.0, key_joints=("LeftHand",))
    m, t = make_session(spec, n_reps=2, seed=0)
    assert t.exercise == "wrist" and t.n_reps == 2
    with pytest.raises(ParameterError, match="axis='W'"):
        Curve("LeftHand", "W", 1.0)
    with pytest.raises(ParameterError, match="shape='square'"):
        Curve("LeftHand", "X", 1.0, "square")
    with pytest.raises(ParameterError, match="rise"):
        ExerciseSpec("x", "x", (Curve("LeftHand", "X", 1.0),), rise=0.7, hold=0.4)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"fps": 0}, "fps=0, must be > 0"),
        ({"n_reps": 0}, r"n_reps=0, must be an integer in \[1, 100\]"),
        ({"n_reps": 2.5}, "n_reps=2.5"),
        ({"speed": -1}, "speed=-1, must be > 0"),
        ({"rom_scale": 3}, r"rom_scale=3.0, must be in \(0, 2\]"),
        ({"warp": 1.0}, "warp=1.0"),
        ({"noise_deg": -0.1}, "noise_deg=-0.1, must be >= 0"),
        ({"glitch": (1.0,)}, "glitch="),
        ({"glitch": (1.0, 0.0)}, "dur_s > 0"),
    ],
)
def test_make_session_bad_inputs(kw, match):
    with pytest.raises(ParameterError, match=match):
        make_session("squat", **kw)


def test_unknown_exercise_name():
    with pytest.raises(ParameterError, match="exercise='jogging'"):
        make_template("jogging")
