"""Known-answer range-of-motion cases: one joint changed at a time, on two skeleton families.

Public API
----------
- :func:`bandai_skeleton` : a 22-joint hierarchy with the structure of the Bandai-Namco motion
  dataset (names, topology, offsets along each bone's local X, six channels per joint).
- :data:`SKELETONS` : ``{"cmu": cmu_skeleton, "bandai": bandai_skeleton}`` and their frame rates
  (:data:`SKELETON_FPS`).
- :data:`MOVEMENTS` : the four movements of the grid (elbow flexion, knee flexion, shoulder
  abduction, hip abduction) as :class:`Movement`.
- :class:`RomCase` : one case (skeleton, movement, true deficit, noise, repetitions, speed).
- :class:`RomTruth` : what the case's recordings truly do, by forward kinematics.
- :func:`make_rom_case` : the template and session recordings of a case, and its truth.
- :func:`rom_grid` : the cases of a grid (by default the full 576-case grid of issue 11).
- :func:`bone_excursion` : the angle a bone has turned from its rest direction, per frame.
- :data:`GRID_DEFICITS`, :data:`GRID_NOISES`, :data:`GRID_REPS`, :data:`GRID_SPEEDS`.

Generators only: they return :class:`~pipeline.motion.Motion` objects and arrays and write no file
(:func:`pipeline.bvh_write.write_bvh` writes them).

The movement
------------
Each recording stands still in the skeleton's rest pose (arms hanging 10 degrees from the body,
elbows bent 5 degrees, legs straight) for ``lead_s`` seconds, performs its repetitions and stands
still again for ``tail_s`` seconds. A repetition turns the moved joint about a fixed anatomical
axis of its parent segment (the elbow's and knee's hinge axis, the forward axis for abduction)
through ``peak * bump(u)``: raised-cosine rise over 40% of the repetition, hold over 20%,
raised-cosine return (:func:`pipeline.synth.make_session`'s profile). The template reaches
:attr:`Movement.template_peak_deg` (90 degrees; the knee 70) at speed 1; the session reaches
``template_peak_deg - deficit_deg`` at ``speed`` (``rep_s / speed`` seconds per repetition).
The axis is fixed in the body, not in the file's local axes, so the same anatomical movement is
made on both skeleton families (the Bandai files' local axes run along the bones, the CMU files'
along the body's axes).

Truth
-----
:attr:`RomTruth.template_peak_deg` and :attr:`RomTruth.session_peak_deg` are measured on the
noiseless recordings by forward kinematics: the largest angle between the moved bone (from the
joint to its child) and its rest direction (:func:`bone_excursion`), not read from the channels.
``deficit_deg`` = template peak minus session peak: > 0 the patient moves too little.

Noise
-----
``noise_deg`` is the size of two capture errors on the orientation of every segment (each
non-root joint's frame, in the world, independently: optical and inertial capture measure
segments, so a segment's error shows in its own local rotation and, reversed, in its
children's), drawn independently for the template and the session: jitter, independent per
frame, of ``noise_deg`` rms rotation angle; and drift, a random walk whose rms angle reaches
``noise_deg`` after :data:`DRIFT_S` seconds (so about half of it over a 20 s session). Each is a
rotation vector with per-axis standard deviation ``noise_deg / sqrt(3)`` (times
``sqrt(t / DRIFT_S)`` for the drift). The truth is measured without them.

Conventions: body frame +X the subject's left, +Y up, +Z forward; angles in degrees, times in
seconds; time is axis 0; everything is deterministic from the case's ``seed``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.errors import ParameterError
from pipeline.geometry import angle_between
from pipeline.joints import body_roots
from pipeline.kinematics import forward_kinematics
from pipeline.motion import Joint, Motion, Skeleton
from pipeline.rotations import quat_to_euler
from pipeline.synth import REST_POSE, _bump, cmu_skeleton

__all__ = [
    "DRIFT_S",
    "GRID_DEFICITS",
    "GRID_NOISES",
    "GRID_REPS",
    "GRID_SPEEDS",
    "MOVEMENTS",
    "SKELETONS",
    "SKELETON_FPS",
    "Movement",
    "RomCase",
    "RomTruth",
    "bandai_skeleton",
    "bone_excursion",
    "make_rom_case",
    "rom_grid",
]

GRID_DEFICITS = (-30.0, -10.0, 10.0, 25.0, 45.0, 60.0)
GRID_NOISES = (0.0, 1.0, 3.0)
GRID_REPS = (1, 3)
GRID_SPEEDS = (0.7, 1.3)
#: Correlation time of the drifting noise, seconds (the standard deviation of its Gaussian kernel).
#: The drift's rms reaches ``noise_deg`` after this many seconds (a random walk: sqrt(t / DRIFT_S)).
DRIFT_S = 60.0

_X, _Y, _Z = np.eye(3)

# --------------------------------------------------------------------------- Bandai-like skeleton

# (name, parent, offset) in centimetres: the structure of the Bandai-Namco dataset's files (every
# bone along its joint's local +X or -X, the legs apart along the hips' local Y, the shoulders
# along the chest's local Z), rounded.
_BANDAI = [
    ("joint_Root", None, (0.0, 0.0, 0.0)),
    ("Hips", "joint_Root", (-0.73, 93.31, -2.0)),
    ("Spine", "Hips", (15.74, 0.0, 0.0)),
    ("Chest", "Spine", (8.98, -0.41, 0.0)),
    ("Neck", "Chest", (16.38, 0.0, 0.0)),
    ("Head", "Neck", (6.46, 0.0, 0.0)),
    ("Shoulder_L", "Chest", (12.99, -0.24, 4.98)),
    ("UpperArm_L", "Shoulder_L", (5.35, 0.0, 0.0)),
    ("LowerArm_L", "UpperArm_L", (24.33, 0.0, 0.0)),
    ("Hand_L", "LowerArm_L", (22.29, 0.0, 0.0)),
    ("Shoulder_R", "Chest", (12.99, -0.24, -4.98)),
    ("UpperArm_R", "Shoulder_R", (-5.35, 0.0, 0.0)),
    ("LowerArm_R", "UpperArm_R", (-24.33, 0.0, 0.0)),
    ("Hand_R", "LowerArm_R", (-22.29, 0.0, 0.0)),
    ("UpperLeg_L", "Hips", (-2.19, -6.47, 0.0)),
    ("LowerLeg_L", "UpperLeg_L", (39.08, 0.0, 0.0)),
    ("Foot_L", "LowerLeg_L", (40.99, 0.0, 0.0)),
    ("Toes_L", "Foot_L", (11.75, 0.0, 0.0)),
    ("UpperLeg_R", "Hips", (-2.19, 6.47, 0.0)),
    ("LowerLeg_R", "UpperLeg_R", (-39.08, 0.0, 0.0)),
    ("Foot_R", "LowerLeg_R", (-40.99, 0.0, 0.0)),
    ("Toes_R", "Foot_R", (-11.75, 0.0, 0.0)),
]
_BANDAI_CH = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_BANDAI_LEAVES = frozenset({"Head", "Hand_L", "Hand_R", "Toes_L", "Toes_R"})


def bandai_skeleton() -> Skeleton:
    """A 22-joint hierarchy with the structure of the Bandai-Namco motion dataset.

    Returns
    -------
    Skeleton
        ``joint_Root`` (static, at the origin) -> ``Hips`` -> spine, arms and legs, with the
        dataset's names (``UpperArm_L``, ``LowerArm_L``, ``UpperLeg_L``, ``LowerLeg_L``, ...),
        its topology and its offsets (centimetres, rounded; every bone along its joint's local
        +X or -X). Every joint has the dataset's six channels ``Xposition Yposition Zposition
        Zrotation Xrotation Yrotation``; the position channels hold the offsets again, as the
        dataset's files do. End Sites (zero offset) on the head, hands and toes.
    """
    index = {name: i for i, (name, *_rest) in enumerate(_BANDAI)}
    joints = []
    for k, (name, parent, offset) in enumerate(_BANDAI):
        joints.append(
            Joint(
                name=name,
                parent=-1 if parent is None else index[parent],
                offset=tuple(float(v) for v in offset),
                channels=_BANDAI_CH,
                channel_start=6 * k,
                end_sites=((0.0, 0.0, 0.0),) if name in _BANDAI_LEAVES else (),
            )
        )
    return Skeleton(tuple(joints))


#: skeleton family -> skeleton constructor; and the frame rate each family's files are taken at
SKELETONS: Mapping[str, Callable[[], Skeleton]] = {"cmu": cmu_skeleton, "bandai": bandai_skeleton}
SKELETON_FPS: Mapping[str, float] = {"cmu": 120.0, "bandai": 30.0}


# --------------------------------------------------------------------------- rest pose

_HANG_DEG = 10.0  # the upper arms hang this far from the body (CMU REST_POSE: 90 - 80)
_ELBOW_DEG = 5.0  # and the elbows are bent this far


def _frame_from(primary_local, primary_world, secondary_local, secondary_world) -> np.ndarray:
    """The rotation taking ``primary_local`` to ``primary_world`` and the parts of the secondary
    vectors orthogonal to them onto each other."""

    def basis(p, s):
        p = np.asarray(p, dtype=np.float64)
        p = p / np.linalg.norm(p)
        s = np.asarray(s, dtype=np.float64)
        s = s - np.dot(s, p) * p
        s = s / np.linalg.norm(s)
        return np.stack([p, s, np.cross(p, s)], axis=1)

    return basis(primary_world, secondary_world) @ basis(primary_local, secondary_local).T


def _bandai_rest_world(skeleton: Skeleton) -> np.ndarray:
    """World rotation of each Bandai joint in the standing rest pose, ``[n_joints, 3, 3]``.

    Each joint's local +-X (the way its bone runs) is turned onto the bone's rest direction and
    its local Y onto a chosen side direction, so the hips' local Y points to the subject's right
    and the chest's local Z to the left (where the dataset's offsets put the legs and shoulders),
    and no local rotation sits at the ZXY order's gimbal lock (X = +-90).
    """
    s, c = math.sin(math.radians(_HANG_DEG)), math.cos(math.radians(_HANG_DEG))
    e = math.radians(_ELBOW_DEG)
    foot = np.array([0.0, -0.5, math.sqrt(0.75)])
    # name -> (world direction of the joint's bone, world direction of its local Y)
    want: dict[str, tuple[np.ndarray, np.ndarray]] = {
        "Hips": (_Y, -_X),
        "Spine": (_Y, (_Z - _X) / math.sqrt(2.0)),  # half-way: the chest turns 45 degrees twice
        "Chest": (_Y, _Z),
        "Neck": (_Y, _Z),
        "Head": (_Y, _Z),
    }
    for side, sign in (("L", 1.0), ("R", -1.0)):
        hang = np.array([sign * s, -c, 0.0])
        forearm = hang * math.cos(e) + _Z * math.sin(e)
        want[f"Shoulder_{side}"] = (sign * _X, _Y)
        for name, direction in (("UpperArm", hang), ("LowerArm", forearm), ("Hand", forearm),
                                ("UpperLeg", -_Y), ("LowerLeg", -_Y), ("Foot", foot), ("Toes", _Z)):  # fmt: skip
            want[f"{name}_{side}"] = (direction, sign * _X)
    children: dict[int, list[int]] = {}
    for i, j in enumerate(skeleton.joints):
        children.setdefault(j.parent, []).append(i)
    out = np.empty((skeleton.n_joints, 3, 3))
    for i, joint in enumerate(skeleton.joints):
        if joint.parent < 0:
            out[i] = np.eye(3)  # joint_Root: static at the origin
            continue
        kids = children.get(i, [])
        main = max(kids, key=lambda k: abs(skeleton.joints[k].offset[0])) if kids else i
        along = np.array([math.copysign(1.0, skeleton.joints[main].offset[0]), 0.0, 0.0])
        direction, side = want[joint.name]
        out[i] = _frame_from(along, direction, _Y, side)
    return out


def _rest_local(skeleton: Skeleton, family: str) -> np.ndarray:
    """Local rotation matrices of the rest pose, ``[n_joints, 3, 3]``."""
    if family == "cmu":
        out = np.tile(np.eye(3), (skeleton.n_joints, 1, 1))
        axis = {"X": 0, "Y": 1, "Z": 2}
        for (name, ax), deg in REST_POSE.items():
            rv = np.zeros(3)
            rv[axis[ax]] = math.radians(deg)
            j = skeleton.index(name)
            out[j] = out[j] @ Rotation.from_rotvec(rv).as_matrix()
        return out
    world = _bandai_rest_world(skeleton)
    out = np.empty_like(world)
    for i, joint in enumerate(skeleton.joints):
        parent = world[joint.parent] if joint.parent >= 0 else np.eye(3)
        out[i] = parent.T @ world[i]
    return out


def _rest_world(skeleton: Skeleton, local: np.ndarray) -> np.ndarray:
    out = np.empty_like(local)
    for i, joint in enumerate(skeleton.joints):
        out[i] = local[i] if joint.parent < 0 else out[joint.parent] @ local[i]
    return out


def _rest_positions(skeleton: Skeleton, world: np.ndarray) -> np.ndarray:
    pos = np.zeros((skeleton.n_joints, 3))
    for i, joint in enumerate(skeleton.joints):
        if joint.parent >= 0:
            pos[i] = pos[joint.parent] + world[joint.parent] @ np.asarray(joint.offset, dtype=np.float64)
    return pos


# --------------------------------------------------------------------------- movements


@dataclass(frozen=True)
class Movement:
    """One movement of the grid.

    Attributes
    ----------
    name : str
    anatomical : str
        The joint that moves, as :mod:`pipeline.anatomy` names it (``"left elbow"``).
    joints : dict
        Skeleton family -> ``(moved joint, child joint)``: the joint whose rotation moves the
        bone from it to the child.
    template_peak_deg : float
        The template's peak, degrees from the rest pose.
    """

    name: str
    anatomical: str
    joints: Mapping[str, tuple[str, str]]
    template_peak_deg: float = 90.0

    def axis(self, rest_dir: np.ndarray, parent_dir: np.ndarray) -> np.ndarray:
        """The rotation axis in the body frame: positive angles move the bone as named.

        ``rest_dir`` is the moved bone's rest direction, ``parent_dir`` the parent bone's.
        """
        if self.name == "elbow_flexion":  # the forearm swings forward and up
            a = np.cross(parent_dir, _Z)
        elif self.name == "knee_flexion":  # the shank swings backward
            a = np.cross(parent_dir, -_Z)
        else:  # abduction: the limb swings out to the side, about the forward axis
            a = _Z if self.anatomical.startswith("left") else -_Z
        return a / np.linalg.norm(a)


MOVEMENTS: Mapping[str, Movement] = {
    m.name: m
    for m in (
        Movement("elbow_flexion", "left elbow", {"cmu": ("LeftForeArm", "LeftHand"), "bandai": ("LowerArm_L", "Hand_L")}),
        Movement("knee_flexion", "left knee", {"cmu": ("LeftLeg", "LeftFoot"), "bandai": ("LowerLeg_L", "Foot_L")}, 70.0),
        Movement("shoulder_abduction", "left shoulder", {"cmu": ("LeftArm", "LeftForeArm"), "bandai": ("UpperArm_L", "LowerArm_L")}),
        Movement("hip_abduction", "left hip", {"cmu": ("LeftUpLeg", "LeftLeg"), "bandai": ("UpperLeg_L", "LowerLeg_L")}),
    )
}


# --------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class RomCase:
    """One known-answer case.

    Attributes
    ----------
    skeleton : {"cmu", "bandai"}
    movement : str
        A key of :data:`MOVEMENTS`.
    deficit_deg : float
        True deficit: template peak minus session peak (> 0: too little), degrees.
    noise_deg : float
        Rms angle of the jitter, and of the drift after :data:`DRIFT_S` seconds, degrees, in
        [0, 20].
    n_reps : int
        Session repetitions (the template has one).
    speed : float
        Session tempo relative to the template's.
    seed : int
    fps : float or None
        Frame rate of both recordings (``None``: the family's, :data:`SKELETON_FPS`).
    lead_s, tail_s : float
        Standing still before the first and after the last repetition, seconds.
    rep_s : float
        Seconds per repetition at speed 1.
    """

    skeleton: str
    movement: str
    deficit_deg: float
    noise_deg: float = 0.0
    n_reps: int = 1
    speed: float = 1.0
    seed: int = 0
    fps: float | None = None
    lead_s: float = 2.0
    tail_s: float = 2.0
    rep_s: float = 4.0

    def __post_init__(self) -> None:
        if self.skeleton not in SKELETONS:
            raise ParameterError(f"skeleton={self.skeleton!r}, must be one of {sorted(SKELETONS)}")
        if self.movement not in MOVEMENTS:
            raise ParameterError(f"movement={self.movement!r}, must be one of {sorted(MOVEMENTS)}")
        peak = MOVEMENTS[self.movement].template_peak_deg
        if not (math.isfinite(self.deficit_deg) and peak - 170.0 <= self.deficit_deg < peak):
            raise ParameterError(
                f"deficit_deg={self.deficit_deg!r}, must leave a session peak in (0, 170] degrees "
                f"(the template's peak is {peak:g})"
            )
        if not (math.isfinite(self.noise_deg) and 0.0 <= self.noise_deg <= 20.0):
            raise ParameterError(f"noise_deg={self.noise_deg!r}, must be in [0, 20] degrees")
        if isinstance(self.n_reps, bool) or not isinstance(self.n_reps, int) or not 1 <= self.n_reps <= 20:
            raise ParameterError(f"n_reps={self.n_reps!r}, must be an integer in [1, 20]")
        for name in ("speed", "rep_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.1 <= v <= 10.0):
                raise ParameterError(f"{name}={v!r}, must be in [0.1, 10]")
        for name in ("lead_s", "tail_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 60.0):
                raise ParameterError(f"{name}={v!r}, must be in [0, 60] seconds")
        if self.fps is not None and not (math.isfinite(self.fps) and 10.0 <= self.fps <= 1000.0):
            raise ParameterError(f"fps={self.fps!r}, must be in [10, 1000] or None")

    @property
    def rate(self) -> float:
        """Frames per second of both recordings."""
        return float(self.fps if self.fps is not None else SKELETON_FPS[self.skeleton])

    @property
    def label(self) -> str:
        return (f"{self.skeleton}/{self.movement}/d={self.deficit_deg:+g}/noise={self.noise_deg:g}/"
                f"reps={self.n_reps}/speed={self.speed:g}")  # fmt: skip


@dataclass(frozen=True, eq=False)
class RomTruth:
    """What the two recordings of a case truly do (noiseless, by forward kinematics).

    Attributes
    ----------
    joint, child : str
        The moved skeleton joint and the child its bone ends at.
    anatomical : str
    template_peak_deg : float
        The template bone's largest angle from its rest direction.
    session_peak_deg : ndarray [shape=(n_reps,)]
        The session bone's, per repetition.
    deficit_deg : ndarray [shape=(n_reps,)]
        ``template_peak_deg - session_peak_deg``.
    rep_bounds : ndarray [shape=(n_reps, 2)], int64
        ``[start, stop)`` session frames of each repetition.
    template_rep : (int, int)
        ``[start, stop)`` template frames of its repetition.
    """

    joint: str
    child: str
    anatomical: str
    template_peak_deg: float
    session_peak_deg: np.ndarray
    deficit_deg: np.ndarray
    rep_bounds: np.ndarray
    template_rep: tuple[int, int]

    @property
    def n_reps(self) -> int:
        return int(self.rep_bounds.shape[0])


def bone_excursion(motion: Motion, joint: str, child: str, *, rest_frame: int = 0) -> np.ndarray:
    """The angle between the bone ``joint -> child`` and its direction at ``rest_frame``.

    Positions by forward kinematics in the body frame; the direction is taken in the world
    (body) frame, so it is the bone's own movement only while its ancestors keep still (as on
    the noiseless recordings of :func:`make_rom_case`).

    Returns
    -------
    ndarray [shape=(n_frames,)], degrees in [0, 180]
    """
    sk = motion.skeleton
    for name in (joint, child):
        if name not in sk:
            raise ParameterError(f"joint {name!r} is not in the skeleton; joints are {sk.names}")
    pos = forward_kinematics(motion)
    v = pos[:, sk.index(child)] - pos[:, sk.index(joint)]
    if not 0 <= rest_frame < motion.n_frames:
        raise ParameterError(f"rest_frame={rest_frame!r}, must be in [0, {motion.n_frames - 1}]")
    return angle_between(v, v[rest_frame])


def _profile(n_lead: int, n_rep: Sequence[int], n_tail: int) -> tuple[np.ndarray, np.ndarray]:
    """``(bump [n_frames], rep bounds [n_reps, 2])`` of a recording."""
    parts, bounds, t = [np.zeros(n_lead)], [], n_lead
    for m in n_rep:
        parts.append(_bump(np.arange(m) / m, 0.4, 0.2))
        bounds.append((t, t + m))
        t += m
    parts.append(np.zeros(n_tail))
    return np.concatenate(parts), np.asarray(bounds, dtype=np.int64).reshape(-1, 2)


def _noise(rng: np.random.Generator, n: int, n_joints: int, noise_deg: float, fps: float) -> np.ndarray:
    """Rotation vectors ``[n, n_joints, 3]`` (radians) of the capture error: jitter of
    ``noise_deg`` rms plus a random-walk drift that reaches ``noise_deg`` rms after
    :data:`DRIFT_S` seconds."""
    if noise_deg == 0:
        return np.zeros((n, n_joints, 3))
    axis_sd = math.radians(noise_deg) / math.sqrt(3.0)  # per axis
    jitter = axis_sd * rng.standard_normal((n, n_joints, 3))
    steps = rng.standard_normal((n, n_joints, 3)) * (axis_sd / math.sqrt(fps * DRIFT_S))
    return jitter + np.cumsum(steps, axis=0)


def _recording(skeleton: Skeleton, family: str, joint: str, axis_local: np.ndarray, angle_deg: np.ndarray,
               noise: np.ndarray, fps: float, source: str) -> Motion:  # fmt: skip
    """MOTION rows: the rest pose, ``joint`` turned by ``angle_deg`` about ``axis_local`` (in its
    own rest frame), then the noise on every non-root joint's local rotation."""
    n = angle_deg.shape[0]
    rest = _rest_local(skeleton, family)
    local = np.broadcast_to(rest, (n, *rest.shape)).copy()
    j = skeleton.index(joint)
    turn = Rotation.from_rotvec(np.radians(angle_deg)[:, None] * axis_local[None, :]).as_matrix()
    local[:, j] = rest[j] @ turn
    if noise.any():
        # the capture errs on each segment's orientation (world frame), independently
        probe = Motion(skeleton=skeleton, frame_time=1.0 / fps, values=np.zeros((1, skeleton.n_channels)))
        roots = body_roots(probe) | {jt.name for jt in skeleton.joints if jt.parent < 0}
        world = np.empty_like(local)
        for i, jt in enumerate(skeleton.joints):
            world[:, i] = local[:, i] if jt.parent < 0 else world[:, jt.parent] @ local[:, i]
        seen = world.copy()
        for i, jt in enumerate(skeleton.joints):
            if jt.name not in roots and jt.has_rotation:
                seen[:, i] = world[:, i] @ Rotation.from_rotvec(noise[:, i]).as_matrix()
        for i, jt in enumerate(skeleton.joints):
            if jt.parent >= 0:
                local[:, i] = np.swapaxes(seen[:, jt.parent], 1, 2) @ seen[:, i]
    values = np.zeros((n, skeleton.n_channels))
    quat = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_quat().reshape(n, skeleton.n_joints, 4)
    world = _rest_world(skeleton, rest)
    height = -_rest_positions(skeleton, world)[:, 1].min()
    for i, jt in enumerate(skeleton.joints):
        rot = [k for k, ch in enumerate(jt.channels) if ch.endswith("rotation")]
        if rot:
            values[:, [jt.channel_start + k for k in rot]] = quat_to_euler(quat[:, i], jt.rotation_order)
        for k, ch in enumerate(jt.channels):
            if ch.endswith("position"):
                axis = "XYZ".index(ch[0])
                v = jt.offset[axis]
                if jt.parent < 0 and family == "cmu" and axis == 1:
                    v = height  # the CMU root stands at the legs' height above the floor
                values[:, jt.channel_start + k] = v
    values.setflags(write=False)
    return Motion(skeleton=skeleton, frame_time=1.0 / fps, values=values, source=source)


def make_rom_case(case: RomCase, *, skeleton: Skeleton | None = None) -> tuple[Motion, Motion, RomTruth]:
    """The template and session of a known-answer case, and its truth.

    Parameters
    ----------
    case : RomCase
    skeleton : Skeleton, optional
        The hierarchy to move (default: the family's, :data:`SKELETONS`), e.g. one read from a
        real file of the family: it must have the family's joint names and topology.

    Returns
    -------
    template : Motion
        ``lead_s`` still, one repetition of ``rep_s`` seconds reaching the movement's template
        peak, ``tail_s`` still; noise with its own seed.
    session : Motion
        ``lead_s`` still, ``n_reps`` repetitions of ``rep_s / speed`` seconds reaching
        ``template_peak_deg - deficit_deg``, ``tail_s`` still.
    truth : RomTruth
        Peaks measured on the noiseless recordings (:func:`bone_excursion`).
    """
    if not isinstance(case, RomCase):
        raise ParameterError(f"case={case!r}, must be a RomCase")
    family = case.skeleton
    made = SKELETONS[family]()
    if skeleton is None:
        skeleton = made
    elif not isinstance(skeleton, Skeleton) or skeleton.names != made.names or [
        j.parent for j in skeleton.joints
    ] != [j.parent for j in made.joints]:
        raise ParameterError(f"skeleton must be a Skeleton with the {family!r} family's joints {made.names}")
    move = MOVEMENTS[case.movement]
    joint, child = move.joints[family]
    fps = case.rate
    rest_local = _rest_local(skeleton, family)
    world = _rest_world(skeleton, rest_local)
    pos = _rest_positions(skeleton, world)
    j, c = skeleton.index(joint), skeleton.index(child)
    parent = skeleton.joints[j].parent
    rest_dir = pos[c] - pos[j]
    parent_dir = pos[j] - pos[parent] if np.linalg.norm(pos[j] - pos[parent]) > 1e-9 else rest_dir
    axis_world = move.axis(rest_dir / np.linalg.norm(rest_dir), parent_dir / np.linalg.norm(parent_dir))
    axis_local = world[j].T @ axis_world

    n_lead, n_tail = round(case.lead_s * fps), round(case.tail_s * fps)
    t_prof, t_bounds = _profile(n_lead, [max(2, round(case.rep_s * fps))], n_tail)
    m = max(2, round(case.rep_s / case.speed * fps))
    s_prof, s_bounds = _profile(n_lead, [m] * case.n_reps, n_tail)
    t_peak = move.template_peak_deg
    s_peak = t_peak - case.deficit_deg
    rng = np.random.default_rng([case.seed, 11])
    tag = f"<synth-rom:{case.label}:seed={case.seed}>"
    clean, noisy = {}, {}
    for role, prof, peak in (("template", t_prof, t_peak), ("session", s_prof, s_peak)):
        n = prof.shape[0]
        for kind in ("clean", "noisy"):
            noise = _noise(rng, n, skeleton.n_joints, case.noise_deg, fps) if kind == "noisy" else np.zeros((n, skeleton.n_joints, 3))
            rec = _recording(skeleton, family, joint, axis_local, peak * prof, noise, fps, f"{tag}:{role}")
            (noisy if kind == "noisy" else clean)[role] = rec
    t_exc = bone_excursion(clean["template"], joint, child)
    s_exc = bone_excursion(clean["session"], joint, child)
    t_true = float(t_exc[t_bounds[0, 0] : t_bounds[0, 1]].max())
    s_true = np.array([s_exc[b0:b1].max() for b0, b1 in s_bounds])
    truth = RomTruth(
        joint=joint,
        child=child,
        anatomical=move.anatomical,
        template_peak_deg=t_true,
        session_peak_deg=s_true,
        deficit_deg=t_true - s_true,
        rep_bounds=s_bounds,
        template_rep=(int(t_bounds[0, 0]), int(t_bounds[0, 1])),
    )
    return noisy["template"], noisy["session"], truth


def rom_grid(
    *,
    skeletons: Sequence[str] = tuple(SKELETONS),
    movements: Sequence[str] = tuple(MOVEMENTS),
    deficits: Sequence[float] = GRID_DEFICITS,
    noises: Sequence[float] = GRID_NOISES,
    reps: Sequence[int] = GRID_REPS,
    speeds: Sequence[float] = GRID_SPEEDS,
    seed: int = 0,
) -> tuple[RomCase, ...]:
    """Every combination of the given values, one :class:`RomCase` each, seeds ``seed, seed + 1, ...``.

    The defaults make the full grid: 2 skeletons x 4 movements x 6 deficits x 3 noise levels x
    1 or 3 repetitions x 0.7 or 1.3 speed = 576 cases.
    """
    combos = itertools.product(skeletons, movements, deficits, noises, reps, speeds)
    return tuple(
        RomCase(skeleton=sk, movement=mv, deficit_deg=float(d), noise_deg=float(nz), n_reps=int(r), speed=float(sp), seed=seed + k)
        for k, (sk, mv, d, nz, r, sp) in enumerate(combos)
    )
