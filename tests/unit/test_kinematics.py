"""Forward kinematics: hand-computed chains, conventions, and bone lengths on real takes."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.bvh import read_bvh
from pipeline.errors import ParameterError
from pipeline.kinematics import forward_kinematics, kinematics, local_rotations
from tests.conftest import real_file

CHAIN = """HIERARCHY
ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT A
  {
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT B
    {
      OFFSET 1 0 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 1 0 0
      }
    }
  }
}
MOTION
Frames: {n}
Frame Time: 0.1
{rows}
"""


def chain(*rows: list[float]):
    text = CHAIN.replace("{n}", str(len(rows))).replace("{rows}", "\n".join(" ".join(map(str, r)) for r in rows))
    return read_bvh(text.encode())


def test_rest_pose_is_the_offsets():
    m = chain([0] * 12)
    k = kinematics(m)
    np.testing.assert_allclose(k.positions[0], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(k.end_sites[0], [[3, 0, 0]], atol=1e-12)
    assert k.end_site_joints.tolist() == [2]
    np.testing.assert_allclose(k.rotations[0], np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)


def test_chain_rotated_90_degrees():
    # A turns 90 degrees about Z: B swings from (2,0,0) to (1,1,0), the end site to (1,2,0).
    # B turns another 90: the end site points back along -X, to (0,1,0).
    m = chain([0, 0, 0, 0, 0, 0, 90, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 90, 0, 0, 90, 0, 0])
    k = kinematics(m)
    np.testing.assert_allclose(k.positions[0], [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(k.end_sites[0, 0], [1, 2, 0], atol=1e-12)
    np.testing.assert_allclose(k.positions[1, 2], [1, 1, 0], atol=1e-12)
    np.testing.assert_allclose(k.end_sites[1, 0], [0, 1, 0], atol=1e-12)


def test_channels_are_intrinsic_in_written_order():
    # A: "Zrotation Yrotation Xrotation" = 90 0 90 -> R = Rz(90) @ Rx(90). B's offset (0,0,1)
    # tells intrinsic (Rz @ Rx) from extrinsic (Rx @ Rz), which would give (0,-1,0).
    text = CHAIN.replace("OFFSET 1 0 0\n      CHANNELS", "OFFSET 0 0 1\n      CHANNELS")
    text = text.replace("{n}", "1").replace("{rows}", "0 0 0 0 0 0 90 0 90 0 0 0")
    m = read_bvh(text.encode())
    pos = forward_kinematics(m)
    # intrinsic Z then X: Rz(90) @ Rx(90) @ (0,0,1) = Rz(90) @ (0,-1,0) = (1,0,0)
    np.testing.assert_allclose(pos[0, 2] - pos[0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(local_rotations(m)[0, 1] @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_root_motion_removed_by_default():
    m = chain([5, 6, 7, 0, 90, 0, 0, 0, 0, 0, 0, 0])
    body = forward_kinematics(m)
    world = forward_kinematics(m, include_root_motion=True)
    np.testing.assert_allclose(body[0, 1], [1, 0, 0], atol=1e-12)
    # Ry(90) @ (1,0,0) = (0,0,-1)
    np.testing.assert_allclose(world[0, 0], [5, 6, 7], atol=1e-12)
    np.testing.assert_allclose(world[0, 1], [5, 6, 6], atol=1e-12)


def test_position_channels_replace_the_offset():
    text = """HIERARCHY
ROOT R
{
  OFFSET 0 0 0
  CHANNELS 3 Zrotation Yrotation Xrotation
  JOINT A
  {
    OFFSET 1 0 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  }
}
MOTION
Frames: 2
Frame Time: 0.1
0 0 0 1 0 0 0 0 0
0 0 0 2 0 0 0 0 0
"""
    m = read_bvh(text.encode())
    pos = forward_kinematics(m, include_root_motion=True)
    np.testing.assert_allclose(pos[:, 1], [[1, 0, 0], [2, 0, 0]], atol=1e-12)
    # R never moves and A is its only, translating child: A is a body root, pinned in the body frame
    np.testing.assert_allclose(forward_kinematics(m)[:, 1], [[1, 0, 0], [1, 0, 0]], atol=1e-12)


def test_a_bandai_walk_travels_in_the_world_and_stays_put_in_the_body_frame():
    walk = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    hips = walk.skeleton.index("Hips")
    world = forward_kinematics(walk, include_root_motion=True)[:, hips]
    cols = walk.skeleton.joints[hips].channel_start + np.arange(3)
    # the Hips' position channels are where the actor is, even 5 m from the origin
    np.testing.assert_allclose(world, walk.values[:, cols], atol=1e-9)
    assert np.ptp(world, axis=0).max() > 500
    body = forward_kinematics(walk)
    assert np.ptp(body[:, hips], axis=0).max() < 1e-9
    head = walk.skeleton.index("Head")
    assert np.ptp(body[:, head], axis=0).max() < 60  # the head moves with the gait, not 10 m


def test_frames_subset_matches_full():
    m = read_bvh(real_file("cmu-cgspeed-mb/05_20.bvh"))
    full = forward_kinematics(m)
    idx = np.array([0, 10, 500, m.n_frames - 1])
    np.testing.assert_allclose(forward_kinematics(m, frames=idx), full[idx])
    np.testing.assert_allclose(forward_kinematics(m, frames=slice(100, 110)), full[100:110])


@pytest.mark.parametrize(
    "rel",
    [
        "cmu-cgspeed-mb/05_20.bvh",
        "cmu-cgspeed-3dsmax/131_01.bvh",
        "animated-drawings-27j/wave_hello_1.bvh",
        "bandai-namco/dataset-2_raise-up-both-hands_normal_001.bvh",
        "rokoko/jesse_dance.bvh",
    ],
)
def test_bone_lengths_preserved_on_real_takes(rel):
    m = read_bvh(real_file(rel))
    pos = forward_kinematics(m, include_root_motion=True)
    parents = m.skeleton.parents
    child = np.flatnonzero(parents >= 0)
    # Bandai's static joint_Root -> Hips carries the body's translation: not a bone.
    child = np.array([j for j in child if not m.skeleton.joints[j].has_position or m.skeleton.joints[parents[j]].parent >= 0])
    lengths = np.linalg.norm(pos[:, child] - pos[:, parents[child]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-6 * max(1, lengths.max()))
    offsets = np.array([np.linalg.norm(m.skeleton.joints[j].offset) for j in child])
    # Position channels repeat the offset in these files: replacing (not adding) keeps the bone.
    np.testing.assert_allclose(lengths[0], offsets, atol=1e-3 * max(1, offsets.max()))


def test_world_positions_in_position_channels_are_ignored():
    m = read_bvh(real_file("animated-drawings-cmu-asf/frontkick001.bvh"))
    pos = forward_kinematics(m)
    sk = m.skeleton
    t = sk.index("thorax")
    d = np.linalg.norm(pos[:, t] - pos[:, sk.joints[t].parent], axis=-1)
    np.testing.assert_allclose(d, np.linalg.norm(sk.joints[t].offset), atol=1e-9)


def test_bad_frames_raise():
    m = chain([0] * 12)
    with pytest.raises(ParameterError, match=r"frames range \[0, 3\], must lie in \[0, 0\]"):
        forward_kinematics(m, frames=np.array([0, 3]))
    with pytest.raises(ParameterError, match="1-D integer"):
        forward_kinematics(m, frames=np.array([0.5]))
