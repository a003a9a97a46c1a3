"""Body frame, activity bouts, motion signatures and structure (pipeline.signature)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation

from pipeline.bvh import read_bvh
from pipeline.config import FreezeConfig
from pipeline.errors import ParameterError
from pipeline.kinematics import world_positions
from pipeline.motion import Joint, Motion, Skeleton
from pipeline.signature import (
    KEY_POINTS,
    _joint_reversals,
    _repetitions,
    activity_bouts,
    body_frame,
    reversals,
    signature,
    structure,
)
from pipeline.synth import EXERCISES, EXTRA_ACTIONS, make_session, make_template
from tests.conftest import real_file


def _turned_and_moved(m: Motion, yaw_deg: float, shift, scale: float = 1.0) -> Motion:
    """The same movement facing another way, somewhere else, by a body ``scale`` times as big."""
    sk = m.skeleton
    root = sk.joints[0]
    v = m.values.copy()
    turn = Rotation.from_euler("Y", yaw_deg, degrees=True)
    pos_cols = [root.channel_start + root.channels.index(f"{a}position") for a in "XYZ"]
    v[:, pos_cols] = turn.apply(v[:, pos_cols]) * scale + np.asarray(shift)
    order = root.rotation_order
    rot_cols = [root.channel_start + root.channels.index(f"{a}rotation") for a in order]
    r = turn * Rotation.from_euler(order, v[:, rot_cols], degrees=True)
    v[:, rot_cols] = r.as_euler(order, degrees=True)
    joints = tuple(Joint(j.name, j.parent, tuple(o * scale for o in j.offset), j.channels, j.channel_start,
                         tuple(tuple(x * scale for x in e) for e in j.end_sites)) for j in sk.joints)  # fmt: skip
    return Motion(Skeleton(joints), m.frame_time, v, "turned", m.sha256)


def test_body_frame_ignores_where_the_body_faces_stands_and_how_big_it_is():
    m, _ = make_session(EXERCISES["squat"], n_reps=2, seed=5)
    a = body_frame(m)
    b = body_frame(_turned_and_moved(m, 90.0, (300.0, 0.0, -150.0), scale=1.3))
    assert a.points.shape == (m.n_frames, len(KEY_POINTS), 3)
    np.testing.assert_allclose(b.points, a.points, atol=1e-9)
    np.testing.assert_allclose(b.velocity, a.velocity, atol=1e-9)
    np.testing.assert_allclose(b.height - b.height[0], a.height - a.height[0], atol=1e-9)
    turned = (np.degrees(b.heading - a.heading) + 180.0) % 360.0 - 180.0
    np.testing.assert_allclose(turned, turned[0], atol=1e-6)
    assert abs(abs(turned[0]) - 90.0) < 1e-6
    assert b.size == pytest.approx(1.3 * a.size)


def test_body_frame_needs_a_whole_body():
    m = make_template(EXERCISES["elbow_flexion"], seed=1)
    keep = [j for j in m.skeleton.joints]
    renamed = tuple(Joint("Xyz" + str(k) if j.name.startswith("Left") else j.name, j.parent, j.offset, j.channels, j.channel_start, j.end_sites)
                    for k, j in enumerate(keep))  # fmt: skip
    with pytest.raises(ParameterError, match="no joint found for .*left"):
        body_frame(Motion(Skeleton(renamed), m.frame_time, m.values, "odd.bvh", ""))


def test_reversals_count_changes_of_direction_past_the_threshold():
    t = np.linspace(0, 5 * 2 * np.pi, 500)
    assert reversals(10 * np.sin(t), 5.0) == 10
    assert reversals(2 * np.sin(t), 5.0) == 0  # smaller than the hysteresis: noise, no reversal
    assert reversals(np.linspace(0, 90, 50), 5.0) == 0


def test_repetitions_are_full_range_passes_of_the_main_axis():
    u = np.linspace(0, 1, 300)
    three = np.stack([np.zeros(300), np.sin(np.pi * 3 * u) ** 2, np.zeros(300)], axis=1)
    assert _repetitions(three, 0.8) == 3
    # one raise with a wave on top: a small lateral oscillation is not a repetition
    wave = np.stack([0.08 * np.sin(2 * np.pi * 12 * u) * np.sin(np.pi * u), np.sin(np.pi * u), np.zeros(300)], axis=1)
    assert _repetitions(wave, 0.8) == 1
    assert _repetitions(np.zeros((10, 3)), 0.8) == 1


def test_a_freeze_between_repetitions_splits_the_bouts():
    m, _ = make_session(EXERCISES["elbow_flexion"], n_reps=1, idle_start_s=0.5, idle_end_s=0.5, noise_deg=0.0, drift=0.0, seed=2)
    frozen = np.repeat(m.values[-1:], 20, axis=0)
    two = Motion(m.skeleton, m.frame_time, np.vstack([m.values, frozen, m.values]), "two", "")
    bouts = activity_bouts(two, FreezeConfig(still_deg_s=5.0, still_s=0.3), min_bout_s=0.6)
    # the pause at rest between the copies cuts; so does each copy's noise-free hold at the top
    # (20 % of the repetition): four bouts, the rest at either end none
    assert len(bouts) == 4 and bouts[1][1] <= m.n_frames + 20 <= bouts[2][0]
    assert bouts[0][0] > 0 and bouts[3][1] < two.n_frames


def test_capture_noise_keeps_a_hold_inside_its_repetition():
    # with a degree of jitter (real capture) some joint always turns faster than 5 deg/s
    m, _ = make_session(EXERCISES["elbow_flexion"], n_reps=3, noise_deg=1.0, seed=2)
    assert len(activity_bouts(m, FreezeConfig(still_deg_s=5.0, still_s=0.3), min_bout_s=0.6)) == 1


@pytest.mark.parametrize(
    ("spec", "limbs"),
    [
        (EXERCISES["elbow_flexion"], {"left arm"}),
        (EXERCISES["shoulder_abduction"], {"left arm", "right arm"}),
        (EXERCISES["squat"], {"left leg", "right leg"}),
        (EXTRA_ACTIONS["neck_rotation"], set()),
    ],
)
def test_structure_says_which_limbs_move(spec, limbs):
    for rom in (1.0, 0.5):  # half the range: the same limbs are active
        m, _ = make_session(spec, n_reps=2, rom_scale=rom, seed=4)
        st = structure(signature(m))
        assert {name for name, on in st.limbs if on} == limbs
        assert not st.travels and st.turns == 0


def test_signature_counts_repetitions_and_per_repetition_duration():
    one = signature(make_session(EXERCISES["elbow_flexion"], n_reps=1, seed=3, idle_start_s=0, idle_end_s=0)[0])
    three = signature(make_session(EXERCISES["elbow_flexion"], n_reps=3, seed=3, idle_start_s=0, idle_end_s=0)[0])
    assert one.repetitions == 1 and three.repetitions == 3
    assert abs(three.duration[0] - one.duration[0]) < 0.2  # seconds per repetition (log)
    with pytest.raises(ParameterError, match="start=5, stop=3"):
        signature(make_template(EXERCISES["squat"], seed=1), 5, 3)


def _reversals_loop(x, threshold):
    """The obvious reference: hysteresis on a plain Python loop."""
    count, direction, extreme = 0, 0, float(x[0])
    for v in map(float, x[1:]):
        if direction >= 0 and v < extreme - threshold:
            count += direction > 0
            direction, extreme = -1, v
        elif direction <= 0 and v > extreme + threshold:
            count += direction < 0
            direction, extreme = 1, v
        elif (direction > 0 and v > extreme) or (direction < 0 and v < extreme):
            extreme = v
    return count


@pytest.mark.parametrize("seed", range(5))
def test_reversals_equal_the_plain_loop(seed):
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(size=2000))
    steps = np.round(walk)  # plateaus and exact ties at the threshold
    for x in (walk, steps, walk.astype(np.float32)):
        for threshold in (0.0, 0.5, 1.0, 3.0, 10.0):
            assert reversals(x, threshold) == _reversals_loop(x, threshold)
    assert reversals(np.array([]), 1.0) == 0


def _joint_reversals_one(quat, fps, threshold_deg):
    """One joint ``[n, 4]`` at a time, the way the signature first counted them."""
    from pipeline.rotations import median_rotation, quat_relative

    rel = quat_relative(median_rotation(quat)[None], quat)
    rv = np.degrees(Rotation.from_quat(rel).as_rotvec())
    w = max(1, int(round(0.1 * fps)))
    rv = uniform_filter1d(rv, size=w, axis=0, mode="nearest") if w > 1 else rv
    x = rv - rv.mean(axis=0)
    if x.shape[0] < 3 or not np.any(x):
        return 0
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    ys = x @ vt.T
    return max(_reversals_loop(ys[:, k], threshold_deg) for k in range(3))


def test_joint_reversals_all_joints_at_once_equal_one_by_one():
    m = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    q = m.quaternions()[10:260]
    q = np.concatenate([q, np.broadcast_to(q[:1, :1], (q.shape[0], 1, 4))], axis=1)  # a still joint: 0
    got = _joint_reversals(q, m.fps, 10.0)
    want = [_joint_reversals_one(q[:, j], m.fps, 10.0) for j in range(q.shape[1])]
    np.testing.assert_array_equal(got, want)
    assert got[-1] == 0 and got.max() >= 4  # a walk's hips and knees swing back and forth


def test_a_part_of_a_recording_is_judged_as_a_recording_of_its_own():
    m = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    m.quaternions(), world_positions(m)  # the whole's per-frame results, shared with its parts
    part = m.part(20, 250)
    alone = Motion(m.skeleton, m.frame_time, m.values[20:250].copy(), m.source, m.sha256)
    assert np.shares_memory(part.quaternions(), m.quaternions())
    np.testing.assert_array_equal(part.quaternions(), alone.quaternions())
    np.testing.assert_array_equal(world_positions(part), world_positions(alone))
    a, b = signature(part), signature(alone)
    np.testing.assert_array_equal(a.vector(), b.vector())
    assert (a.frames, a.repetitions) == (b.frames, b.repetitions) == (230, b.repetitions)
    assert m.part(0, m.n_frames) is m
    with pytest.raises(ValueError, match="start=5, stop=5"):
        m.part(5, 5)
