"""Forward kinematics: joint positions and global rotations from a BVH motion.

Public API
----------
- :func:`forward_kinematics` : joint positions ``[n_frames, n_joints, 3]``.
- :func:`kinematics` : positions, global rotation matrices and End Site positions together.
- :class:`Kinematics` : what :func:`kinematics` returns.
- :func:`local_rotations` : every joint's local rotation matrix per frame.
- :func:`body_kinematics`, :func:`world_positions` : every frame's kinematics (body frame) and
  positions with the roots' motion, memoised on the Motion.

Conventions
-----------
- Local rotations are the BVH rotation channels as intrinsic rotations in written order
  (``Zrotation Yrotation Xrotation`` is ``R = Rz @ Ry @ Rx``), column vectors.
- ``world_R[j] = world_R[parent] @ R_local[j]`` and
  ``world_p[j] = world_p[parent] + world_R[parent] @ t[j]``, where ``t[j]`` is the joint's local
  translation (below).
- Local translation of a joint: its OFFSET, except where the joint has position channels; those
  channels then *replace* the offset on their axes. That is the convention of the exporters in the
  data set (Bandai-Namco, Brekel, Perception Neuron and misc/walk-cycle write each non-root joint's
  offset again in its position channels, so adding them would double every bone). A non-root
  joint whose position channels would put it more than ``3 x |offset| + 1`` length units from its
  parent in most frames holds world positions, not local ones (animated-drawings-cmu-asf
  ``thorax``/``head``); those channels are ignored and the offset is used.
- By default the body roots' translation and rotation are removed (``include_root_motion=False``):
  each body root (:func:`pipeline.joints.body_roots`: the roots, and the translating only child
  of a static root, Bandai's ``Hips`` under ``joint_Root``) sits at its OFFSET with identity
  orientation, so positions are in the body frame. A body root below a root always takes its
  position channels (they are where the body is), however far from the origin.
- Time is axis 0; lengths are in the file's unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.errors import ParameterError
from pipeline.joints import body_roots
from pipeline.motion import Motion

__all__ = ["Kinematics", "forward_kinematics", "kinematics", "local_rotations"]

_AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass(frozen=True)
class Kinematics:
    """Forward-kinematics result.

    Attributes
    ----------
    positions : ndarray [shape=(n_frames, n_joints, 3)], file length unit
    rotations : ndarray [shape=(n_frames, n_joints, 3, 3)]
        Global rotation of each joint's frame (``world_R``).
    end_sites : ndarray [shape=(n_frames, n_end_sites, 3)]
        End Site positions, in joint order (a joint's End Sites in file order).
    end_site_joints : ndarray [shape=(n_end_sites,)], int64
        The joint each End Site hangs from.
    frames : ndarray [shape=(n_frames,)], int64
        The MOTION rows these frames are.
    """

    positions: np.ndarray
    rotations: np.ndarray
    end_sites: np.ndarray
    end_site_joints: np.ndarray
    frames: np.ndarray


def _frame_index(motion: Motion, frames) -> np.ndarray:
    if frames is None:
        return np.arange(motion.n_frames)
    if isinstance(frames, slice):
        return np.arange(motion.n_frames)[frames]
    idx = np.asarray(frames)
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise ParameterError(f"frames must be a 1-D integer array or a slice, got dtype {idx.dtype} shape {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= motion.n_frames):
        raise ParameterError(
            f"frames range [{idx.min()}, {idx.max()}], must lie in [0, {motion.n_frames - 1}]"
        )
    return idx.astype(np.int64)


def local_rotations(motion: Motion, *, frames=None) -> np.ndarray:
    """Local rotation matrices of every joint.

    Returns
    -------
    rot : ndarray [shape=(n_frames, n_joints, 3, 3)]
        ``R = R_axis1 @ R_axis2 @ R_axis3`` for the written channel order; identity for joints
        without rotation channels.
    """
    idx = _frame_index(motion, frames)
    quat = motion.quaternions()[idx]
    mats = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix()
    return mats.reshape(len(idx), motion.n_joints, 3, 3)


def _local_translations(motion: Motion, idx: np.ndarray) -> np.ndarray:
    """``[n_frames, n_joints, 3]`` local translations (offset, or position channels replacing it)."""
    n = len(idx)
    sk = motion.skeleton
    roots = body_roots(motion)
    out = np.empty((n, sk.n_joints, 3))
    for j, joint in enumerate(sk.joints):
        t = np.broadcast_to(np.asarray(joint.offset, dtype=np.float64), (n, 3)).copy()
        cols = [(k, ch) for k, ch in enumerate(joint.channels) if ch.endswith("position")]
        if cols and joint.parent >= 0:
            chan = t.copy()
            for k, ch in cols:
                chan[:, _AXIS[ch[0]]] = motion.values[idx, joint.channel_start + k]
            limit = 3.0 * float(np.linalg.norm(joint.offset)) + 1.0
            far = np.linalg.norm(chan, axis=1) > limit
            # local translations; else world positions of a joint deep in the body: ignore them,
            # except on a body root, whose channels are where the whole body is
            if n == 0 or far.mean() <= 0.5 or joint.name in roots:
                t = chan
        out[:, j] = t
    return out


def kinematics(motion: Motion, *, frames=None, include_root_motion: bool = False) -> Kinematics:
    """Compose local rotations down the hierarchy.

    Parameters
    ----------
    motion : Motion
    frames : None, slice or ndarray [shape=(n,)] of int
        MOTION rows to compute (default all).
    include_root_motion : bool
        Keep the body roots' position and rotation channels (world frame). Default ``False``: body
        frame.

    Returns
    -------
    Kinematics
    """
    idx = _frame_index(motion, frames)
    sk = motion.skeleton
    n = len(idx)
    r_local = local_rotations(motion, frames=idx)
    t_local = _local_translations(motion, idx)
    world_r = np.empty_like(r_local)
    world_p = np.empty((n, sk.n_joints, 3))
    roots = body_roots(motion)
    for j, joint in enumerate(sk.joints):
        p = joint.parent
        if p >= 0 and joint.name in roots and not include_root_motion:
            # a body root below a static root (Bandai Hips): the body frame removes its motion too
            world_r[:, j] = np.eye(3)
            world_p[:, j] = world_p[:, p] + np.asarray(joint.offset, dtype=np.float64)
            continue
        if p < 0:
            if include_root_motion:
                world_r[:, j] = r_local[:, j]
                pos = np.broadcast_to(np.asarray(joint.offset, dtype=np.float64), (n, 3)).copy()
                for k, ch in enumerate(joint.channels):
                    if ch.endswith("position"):
                        pos[:, _AXIS[ch[0]]] = motion.values[idx, joint.channel_start + k]
                world_p[:, j] = pos
            else:
                world_r[:, j] = np.eye(3)
                world_p[:, j] = np.asarray(joint.offset, dtype=np.float64)
            continue
        world_r[:, j] = world_r[:, p] @ r_local[:, j]
        world_p[:, j] = world_p[:, p] + np.einsum("fab,fb->fa", world_r[:, p], t_local[:, j])
    ends, owners = [], []
    for j, joint in enumerate(sk.joints):
        for off in joint.end_sites:
            ends.append(world_p[:, j] + world_r[:, j] @ np.asarray(off, dtype=np.float64))
            owners.append(j)
    end_sites = np.stack(ends, axis=1) if ends else np.zeros((n, 0, 3))
    return Kinematics(
        positions=world_p,
        rotations=world_r,
        end_sites=end_sites,
        end_site_joints=np.asarray(owners, dtype=np.int64),
        frames=idx,
    )


def body_kinematics(motion: Motion) -> Kinematics:
    """:func:`kinematics` of every frame in the body frame (root motion removed), memoised on
    the Motion (its values never change)."""
    if "kinematics" not in motion._cache:
        motion._cache["kinematics"] = kinematics(motion)
    return motion._cache["kinematics"]


def world_positions(motion: Motion) -> np.ndarray:
    """Joint positions with the body roots' motion (:func:`kinematics` with
    ``include_root_motion=True``), ``[n_frames, n_joints, 3]``, read-only.

    Memoised on the Motion (its values never change), and shared with its parts
    (:meth:`pipeline.motion.Motion.part`): a part's positions are the whole's frames, so whether
    a joint's position channels hold world positions is decided once, on the whole recording."""
    if "world_positions" not in motion._cache:
        pos = kinematics(motion, include_root_motion=True).positions
        pos.setflags(write=False)
        motion._cache["world_positions"] = pos
    return motion._cache["world_positions"]


def forward_kinematics(motion: Motion, *, frames=None, include_root_motion: bool = False) -> np.ndarray:
    """Joint positions by forward kinematics.

    Returns
    -------
    positions : ndarray [shape=(n_frames, n_joints, 3)], file length unit
        Body frame (roots at their OFFSET, unrotated) unless ``include_root_motion``.
        See :func:`kinematics` for rotations and End Sites.
    """
    return kinematics(motion, frames=frames, include_root_motion=include_root_motion).positions
