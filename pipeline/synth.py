"""Synthetic physiotherapy recordings on the standard CMU 31-joint skeleton, with ground truth.

Public API
----------
- :func:`cmu_skeleton` : the CMU (cgspeed "Motionbuilder-friendly") 31-joint hierarchy.
- :class:`Curve`, :class:`ExerciseSpec`, :data:`EXERCISES`, :data:`EXTRA_ACTIONS`,
  :func:`rep_frames` : the exercise catalogue (:mod:`pipeline.synth_exercises`).
- :data:`REST_POSE` : the idle standing pose.
- :func:`make_template` : the therapist's template recording of an exercise.
- :func:`make_session` : a patient's session (several repetitions, speed and range-of-motion
  variation, idle, pause, glitch, Euler flips, noise, root drift) and its :class:`SessionTruth`.

Generators only: they return :class:`~pipeline.motion.Motion` and arrays and write no file
(:func:`pipeline.bvh_write.write_bvh` writes a motion; :mod:`flows.demo_clinic` writes the demo
clinic from these).

Conventions
-----------
- Skeleton frame: +X is the subject's left, +Y up, +Z forward (toes point to +Z); lengths in the
  CMU files' unit (about 5.6 cm: 1/0.45 inch); the rest pose is a T-pose with straight vertical
  legs. Every joint has ``Zrotation Yrotation Xrotation`` (intrinsic, ``R = Rz @ Ry @ Rx``);
  Hips also ``Xposition Yposition Zposition`` first.
- Anatomical signs on this skeleton (local axes of the joint that rotates):
  hip flexion = ``UpLeg`` X negative, knee flexion = ``Leg`` X positive, ankle dorsiflexion =
  ``Foot`` X negative, left hip abduction = ``LeftUpLeg`` Z positive, left shoulder abduction =
  ``LeftArm`` Z positive, left elbow flexion = ``LeftForeArm`` Y negative, trunk forward flexion
  = X positive, trunk side bend to the left = Z negative, head turn to the left = Y positive.
  Right-side joints mirror the left (Y and Z angles change sign, X does not).
- One repetition follows a smooth profile over normalised phase ``u`` in [0, 1): raised-cosine
  rise, hold at the peak, raised-cosine return (:attr:`ExerciseSpec.rise`, ``hold``).
- Root translation keeps the planted feet where they stand at rest (the feet do not slide);
  root drift is added on top.
- Everything is deterministic from ``seed`` (``numpy.random.default_rng``). Time is axis 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.errors import ParameterError
from pipeline.kinematics import kinematics
from pipeline.motion import Joint, Motion, Skeleton
from pipeline.synth_exercises import (
    AXES,
    CURVE_SHAPES,
    EXERCISES,
    EXTRA_ACTIONS,
    REST_POSE,
    Curve,
    ExerciseSpec,
    _spec,
    rep_frames,
)

__all__ = [
    "AXES",
    "CURVE_SHAPES",
    "Curve",
    "ExerciseSpec",
    "EXERCISES",
    "EXTRA_ACTIONS",
    "REST_POSE",
    "SessionTruth",
    "cmu_skeleton",
    "rep_frames",
    "make_template",
    "make_session",
]

_AX = {"X": 0, "Y": 1, "Z": 2}
_ROT = ("Zrotation", "Yrotation", "Xrotation")
_ROOT_CH = ("Xposition", "Yposition", "Zposition") + _ROT

# --------------------------------------------------------------------------- skeleton

# (name, parent name, offset, end site or None). Offsets in the CMU unit (~5.64 cm) for an adult
# about 1.75 m tall: pelvis 1.00 m, thigh 41 cm, shank 42 cm, ankle height 7 cm, upper arm 30 cm,
# forearm 26 cm, shoulders 40 cm apart.
_CMU = [
    ("Hips", None, (0.0, 0.0, 0.0), None),
    ("LHipJoint", "Hips", (0.0, 0.0, 0.0), None),
    ("LeftUpLeg", "LHipJoint", (1.6, -1.7, 0.8), None),
    ("LeftLeg", "LeftUpLeg", (0.0, -7.3, 0.0), None),
    ("LeftFoot", "LeftLeg", (0.0, -7.4, 0.0), None),
    ("LeftToeBase", "LeftFoot", (0.0, -1.25, 2.4), (0.0, 0.0, 1.0)),
    ("RHipJoint", "Hips", (0.0, 0.0, 0.0), None),
    ("RightUpLeg", "RHipJoint", (-1.6, -1.7, 0.8), None),
    ("RightLeg", "RightUpLeg", (0.0, -7.3, 0.0), None),
    ("RightFoot", "RightLeg", (0.0, -7.4, 0.0), None),
    ("RightToeBase", "RightFoot", (0.0, -1.25, 2.4), (0.0, 0.0, 1.0)),
    ("LowerBack", "Hips", (0.0, 0.0, 0.0), None),
    ("Spine", "LowerBack", (0.0, 2.3, -0.1), None),
    ("Spine1", "Spine", (0.0, 2.3, -0.05), None),
    ("Neck", "Spine1", (0.0, 0.0, 0.0), None),
    ("Neck1", "Neck", (0.0, 3.2, 0.1), None),
    ("Head", "Neck1", (0.0, 1.9, 0.2), (0.0, 3.5, 0.1)),
    ("LeftShoulder", "Spine1", (0.0, 0.0, 0.0), None),
    ("LeftArm", "LeftShoulder", (3.5, 3.0, -0.2), None),
    ("LeftForeArm", "LeftArm", (5.3, 0.0, 0.0), None),
    ("LeftHand", "LeftForeArm", (4.6, 0.0, 0.0), None),
    ("LeftFingerBase", "LeftHand", (0.0, 0.0, 0.0), None),
    ("LeftHandIndex1", "LeftFingerBase", (0.8, 0.0, 0.0), (0.7, 0.0, 0.0)),
    ("LThumb", "LeftHand", (0.0, 0.0, 0.0), (0.6, 0.0, 0.6)),
    ("RightShoulder", "Spine1", (0.0, 0.0, 0.0), None),
    ("RightArm", "RightShoulder", (-3.5, 3.0, -0.2), None),
    ("RightForeArm", "RightArm", (-5.3, 0.0, 0.0), None),
    ("RightHand", "RightForeArm", (-4.6, 0.0, 0.0), None),
    ("RightFingerBase", "RightHand", (0.0, 0.0, 0.0), None),
    ("RightHandIndex1", "RightFingerBase", (-0.8, 0.0, 0.0), (-0.7, 0.0, 0.0)),
    ("RThumb", "RightHand", (0.0, 0.0, 0.0), (-0.6, 0.0, 0.6)),
]


def cmu_skeleton() -> Skeleton:
    """The standard CMU 31-joint hierarchy (names and topology of the cgspeed MB-friendly files).

    Returns
    -------
    Skeleton
        31 joints in file order; Hips has 6 channels (``Xposition Yposition Zposition Zrotation
        Yrotation Xrotation``), every other joint ``Zrotation Yrotation Xrotation``; End Sites on
        the five leaves (toes, head, index fingers, thumbs). Rest pose: T-pose, vertical legs.
    """
    index = {name: i for i, (name, *_rest) in enumerate(_CMU)}
    joints = []
    start = 0
    for name, parent, offset, end in _CMU:
        channels = _ROOT_CH if parent is None else _ROT
        joints.append(
            Joint(
                name=name,
                parent=-1 if parent is None else index[parent],
                offset=tuple(float(v) for v in offset),
                channels=channels,
                channel_start=start,
                end_sites=() if end is None else (tuple(float(v) for v in end),),
            )
        )
        start += len(channels)
    return Skeleton(tuple(joints))


# --------------------------------------------------------------------------- kinematics


def _forward_kinematics(
    skeleton: Skeleton, values: np.ndarray, only: tuple[int, ...] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World positions of the joints and End Sites for MOTION rows on ``skeleton``.

    :func:`pipeline.kinematics.kinematics` with the root's motion kept, on a bare
    :class:`~pipeline.motion.Motion` of ``values`` (degrees, intrinsic rotations in written order).
    Its root position channels replace the root OFFSET on their axes; on :func:`cmu_skeleton` the
    root OFFSET is zero, so they are the root's world position.

    Parameters
    ----------
    skeleton : Skeleton
    values : ndarray [shape=(n_frames, n_channels)]
    only : tuple of int, optional
        Compute just these joints and their ancestors (the other positions are left 0): the
        hierarchy is cut down to them first, so the rotations of the rest are never formed.

    Returns
    -------
    positions : ndarray [shape=(n_frames, n_joints, 3)]
    end_sites : ndarray [shape=(n_frames, n_end_sites, 3)]
        End Sites of the computed joints, in joint order.
    """
    if only is None:
        k = kinematics(Motion(skeleton=skeleton, frame_time=1.0, values=values), include_root_motion=True)
        return k.positions, k.end_sites
    keep: set[int] = set()
    for j in only:
        while j >= 0 and j not in keep:
            keep.add(j)
            j = skeleton.joints[j].parent
    order = sorted(keep)  # file order: every parent before its children
    new_index = {j: i for i, j in enumerate(order)}
    joints, cols = [], []
    for j in order:
        joint = skeleton.joints[j]
        joints.append(replace(joint, parent=new_index.get(joint.parent, -1), channel_start=len(cols)))
        cols += range(joint.channel_start, joint.channel_start + len(joint.channels))
    sub = Motion(skeleton=Skeleton(tuple(joints)), frame_time=1.0, values=values[:, cols])
    k = kinematics(sub, include_root_motion=True)
    pos = np.zeros((values.shape[0], skeleton.n_joints, 3))
    pos[:, order] = k.positions
    return pos, k.end_sites


# --------------------------------------------------------------------------- rendering


def _bump(u: np.ndarray, rise: float, hold: float) -> np.ndarray:
    """0 -> 1 -> 0 over ``u`` in [0, 1]: raised-cosine rise, hold, raised-cosine fall; 0 outside."""
    fall = 1.0 - rise - hold
    out = np.zeros_like(u)
    a = (u >= 0) & (u < rise)
    out[a] = 0.5 * (1 - np.cos(np.pi * u[a] / rise))
    b = (u >= rise) & (u < rise + hold)
    out[b] = 1.0
    c = (u >= rise + hold) & (u <= 1)
    out[c] = 0.5 * (1 + np.cos(np.pi * (u[c] - rise - hold) / fall))
    return out


def _pose_angles(skeleton: Skeleton, spec: ExerciseSpec, u: np.ndarray, rom: np.ndarray) -> np.ndarray:
    """Angles ``[n_frames, n_joints, 3]`` (about X, Y, Z) of the rest pose plus the exercise.

    ``u`` is the phase in [0, 1] (NaN where idle), ``rom`` the range-of-motion scale per frame.
    """
    n = u.shape[0]
    ang = np.zeros((n, skeleton.n_joints, 3))
    for (name, axis), deg in REST_POSE.items():
        ang[:, skeleton.index(name), _AX[axis]] += deg
    active = np.isfinite(u)
    uu = np.where(active, u, 0.0)
    env = np.where(active, _bump(uu, spec.rise, spec.hold), 0.0)
    for c in spec.curves:
        if c.shape == "bump":
            prof = env
        elif c.shape == "sin":
            prof = env * np.sin(2 * np.pi * c.cycles * uu)
        else:
            prof = env * np.cos(2 * np.pi * c.cycles * uu)
        ang[:, skeleton.index(c.joint), _AX[c.axis]] += c.peak_deg * rom * prof
    return ang


def _values_from_angles(skeleton: Skeleton, ang: np.ndarray) -> np.ndarray:
    vals = np.zeros((ang.shape[0], skeleton.n_channels))
    for j, joint in enumerate(skeleton.joints):
        for k, ch in enumerate(joint.channels):
            if ch.endswith("rotation"):
                vals[:, joint.channel_start + k] = ang[:, j, _AX[ch[0]]]
    return vals


def _plant(skeleton: Skeleton, vals: np.ndarray, planted: tuple[str, ...]) -> None:
    """Set the root position channels so the planted joints stay where they are at rest.

    At rest the lowest point of the feet (ankles, toes, toe tips) touches Y = 0.
    """
    root = skeleton.joints[0]
    pcols = [root.column(c) for c in ("Xposition", "Yposition", "Zposition")]
    rest_ang = _pose_angles(skeleton, _IDLE_SPEC, np.full(1, np.nan), np.ones(1))
    rest = _values_from_angles(skeleton, rest_ang)
    pos0, ends0 = _forward_kinematics(skeleton, rest)
    feet = [skeleton.index(n) for n in ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")]
    low = min(pos0[0, feet, 1].min(), ends0[0, :, 1].min())
    idx = [skeleton.index(n) for n in planted]
    target = pos0[0, idx].mean(axis=0) - np.array([0.0, low, 0.0])
    vals[:, pcols] = 0.0
    pos, _ = _forward_kinematics(skeleton, vals, only=tuple(idx))
    vals[:, pcols] = target - pos[:, idx].mean(axis=1)


_IDLE_SPEC = ExerciseSpec("idle", "standing still", (Curve("Hips", "X", 0.0),))


def _wrap(deg: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-180, 180)."""
    return (deg + 180.0) % 360.0 - 180.0


def _smooth_walk(rng: np.random.Generator, n: int, dims: int, scale: float) -> np.ndarray:
    """A slow random walk ``[n, dims]`` starting at 0 whose end has standard deviation ``scale``."""
    if scale == 0 or n < 2:
        return np.zeros((n, dims))
    steps = rng.standard_normal((n, dims))
    walk = np.cumsum(steps, axis=0) / math.sqrt(n)
    k = max(1, n // 20)
    kernel = np.ones(k) / k
    walk = np.stack([np.convolve(np.pad(walk[:, d], (k, k), mode="edge"), kernel, "same")[k:-k] for d in range(dims)], axis=1)
    return (walk - walk[0]) * scale


@dataclass(frozen=True, eq=False)
class SessionTruth:
    """Ground truth of a synthetic session, per frame (time is axis 0).

    Attributes
    ----------
    exercise : str
    fps : float
    rom_scale : float
        The session's range-of-motion scale (1 = the template's full range).
    rep_rom, rep_speed : ndarray [shape=(n_reps,)]
        Range-of-motion scale and speed (1 = template tempo) of each repetition.
    phase : ndarray [shape=(n_frames,)], float
        Normalised phase within the repetition, in [0, 1); NaN for idle, pause and glitch frames.
    template_frame : ndarray [shape=(n_frames,)], int64
        Frame of ``make_template(exercise, fps=template_fps, n_reps=1, idle_s=template_idle_s)``
        this frame corresponds to (``template_idle_frames + round(phase * template_rep_frames)``);
        -1 for idle, pause and glitch frames.
    rep : ndarray [shape=(n_frames,)], int64
        Repetition (0-based) the frame lies in, -1 outside any repetition.
    rep_bounds : ndarray [shape=(n_reps, 2)], int64
        ``[start, stop)`` frames of each repetition.
    label : ndarray [shape=(n_frames,)], str
        ``"idle"``, ``"rep"``, ``"pause"`` or ``"glitch"``.
    glitch_frames : tuple (start, stop) or None
    flipped : ndarray [shape=(n_frames, n_joints)], bool
        Where the Euler triple was re-expressed (same rotation, different angles).
    template_fps : float
    template_idle_frames, template_rep_frames : int
    """

    exercise: str
    fps: float
    rom_scale: float
    rep_rom: np.ndarray
    rep_speed: np.ndarray
    phase: np.ndarray
    template_frame: np.ndarray
    rep: np.ndarray
    rep_bounds: np.ndarray
    label: np.ndarray
    glitch_frames: tuple[int, int] | None
    flipped: np.ndarray
    template_fps: float
    template_idle_frames: int
    template_rep_frames: int
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.phase.shape[0])

    @property
    def n_reps(self) -> int:
        return int(self.rep_bounds.shape[0])

    def summary(self) -> dict:
        """JSON-ready summary (no per-frame arrays)."""
        return {
            "exercise": self.exercise,
            "fps": self.fps,
            "n_frames": self.n_frames,
            "rom_scale": round(self.rom_scale, 4),
            "n_reps": self.n_reps,
            "rep_bounds": self.rep_bounds.tolist(),
            "rep_rom": [round(float(v), 4) for v in self.rep_rom],
            "rep_speed": [round(float(v), 4) for v in self.rep_speed],
            "glitch_frames": None if self.glitch_frames is None else list(self.glitch_frames),
            "euler_flip": bool(self.flipped.any()),
            "pause_frames": int((self.label == "pause").sum()),
            "idle_start_frames": int(self.rep_bounds[0, 0]) if self.n_reps else self.n_frames,
            **self.extra,
        }


def _check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise ParameterError(f"{name}={value!r}, must be {'>= 0' if allow_zero else '> 0'}")
    return v


def _render(
    spec: ExerciseSpec,
    *,
    fps: float,
    n_reps: int,
    idle_start_s: float,
    idle_end_s: float,
    pause_s: float,
    speed: float,
    speed_jitter: float,
    rom_scale: float,
    rom_jitter: float,
    warp: float,
    noise_deg: float,
    drift: float,
    glitch: tuple[float, float] | None,
    euler_flip: bool,
    template_fps: float,
    template_idle_s: float,
    seed: int,
) -> tuple[Motion, SessionTruth]:
    skeleton = cmu_skeleton()
    rng = np.random.default_rng(seed)
    n_idle0 = int(round(idle_start_s * fps))
    n_idle1 = int(round(idle_end_s * fps))
    n_pause = int(round(pause_s * fps))
    speeds = speed * np.exp(speed_jitter * rng.standard_normal(n_reps)) if speed_jitter else np.full(n_reps, speed)
    roms = rom_scale * (1 + rom_jitter * rng.standard_normal(n_reps)) if rom_jitter else np.full(n_reps, rom_scale)
    warps = rng.uniform(-warp, warp, n_reps) if warp else np.zeros(n_reps)
    pause_after = (n_reps - 1) // 2 if n_pause and n_reps > 1 else -1

    phase_parts, rom_parts, rep_parts, label_parts = [], [], [], []
    bounds = []
    t = 0

    def add_still(n: int, label: str) -> None:
        nonlocal t
        phase_parts.append(np.full(n, np.nan))
        rom_parts.append(np.zeros(n))
        rep_parts.append(np.full(n, -1, dtype=np.int64))
        label_parts.append(np.full(n, label, dtype="<U6"))
        t += n

    add_still(n_idle0, "idle")
    for i in range(n_reps):
        m = max(2, int(round(spec.rep_s / speeds[i] * fps)))
        s = np.arange(m) / m
        u = s + warps[i] * np.sin(2 * np.pi * s) / (2 * np.pi)
        phase_parts.append(u)
        rom_parts.append(np.full(m, roms[i]))
        rep_parts.append(np.full(m, i, dtype=np.int64))
        label_parts.append(np.full(m, "rep", dtype="<U6"))
        bounds.append((t, t + m))
        t += m
        if i == pause_after:
            add_still(n_pause, "pause")
    add_still(n_idle1, "idle")
    phase = np.concatenate(phase_parts)
    rom = np.concatenate(rom_parts)
    rep = np.concatenate(rep_parts)
    label = np.concatenate(label_parts)
    n = phase.shape[0]

    ang = _pose_angles(skeleton, spec, phase, rom)
    if noise_deg:
        ang += noise_deg * rng.standard_normal(ang.shape)
    root = 0
    yaw = _smooth_walk(rng, n, 1, 4.0 * drift)[:, 0]
    ang[:, root, 1] += yaw
    vals = _values_from_angles(skeleton, ang)
    _plant(skeleton, vals, spec.planted)
    pcols = [skeleton.joints[0].column(c) for c in ("Xposition", "Zposition")]
    vals[:, pcols] += _smooth_walk(rng, n, 2, drift)

    flipped = np.zeros((n, skeleton.n_joints), dtype=bool)
    if euler_flip:
        names = list(dict.fromkeys((*spec.key_joints, "Spine1")))
        j0 = int(rng.integers(0, max(1, n // 3)))
        j1 = min(n, j0 + max(1, int(rng.uniform(0.3, 0.6) * n)))
        for name in names:
            j = skeleton.index(name)
            joint = skeleton.joints[j]
            cz, cy, cx = (joint.column(c) for c in _ROT)
            sl = slice(j0, j1)
            vals[sl, cz] = _wrap(vals[sl, cz] + 180.0)
            vals[sl, cy] = _wrap(180.0 - vals[sl, cy])
            vals[sl, cx] = _wrap(vals[sl, cx] + 180.0)
            flipped[sl, j] = True

    glitch_frames = None
    if glitch is not None:
        g0 = min(n, int(round(glitch[0] * fps)))
        g1 = min(n, int(round((glitch[0] + glitch[1]) * fps)))
        if g1 > g0:
            glitch_frames = (g0, g1)
            cand = np.arange(1, skeleton.n_joints)
            k = int(rng.integers(4, 10))
            hit = rng.choice(cand, size=k, replace=False)
            for j in sorted(hit.tolist()):
                joint = skeleton.joints[j]
                cols = [joint.column(c) for c in _ROT]
                vals[g0:g1, cols] = rng.uniform(-180.0, 180.0, (g1 - g0, 3))
            label[g0:g1] = "glitch"
            phase[g0:g1] = np.nan

    n_tmpl = rep_frames(spec, template_fps)
    n_tidle = int(round(template_idle_s * template_fps))
    tf = np.full(n, -1, dtype=np.int64)
    ok = np.isfinite(phase)
    tf[ok] = n_tidle + np.minimum(np.round(phase[ok] * n_tmpl).astype(np.int64), n_tmpl - 1)

    vals.setflags(write=False)
    motion = Motion(skeleton=skeleton, frame_time=1.0 / fps, values=vals, source=f"<synth:{spec.name}:seed={seed}>")
    truth = SessionTruth(
        exercise=spec.name,
        fps=float(fps),
        rom_scale=float(rom_scale),
        rep_rom=roms,
        rep_speed=speeds,
        phase=phase,
        template_frame=tf,
        rep=rep,
        rep_bounds=np.asarray(bounds, dtype=np.int64).reshape(-1, 2),
        label=label,
        glitch_frames=glitch_frames,
        flipped=flipped,
        template_fps=float(template_fps),
        template_idle_frames=n_tidle,
        template_rep_frames=n_tmpl,
    )
    return motion, truth


def make_template(
    spec: ExerciseSpec | str,
    *,
    fps: float = 30.0,
    n_reps: int = 1,
    idle_s: float = 1.0,
    noise_deg: float = 0.3,
    seed: int = 0,
) -> Motion:
    """The therapist's template recording of an exercise.

    Parameters
    ----------
    spec : ExerciseSpec or str
        The exercise (or its name in :data:`EXERCISES` / :data:`EXTRA_ACTIONS`).
    fps : float
        Frames per second.
    n_reps : int
        Repetitions, performed at exactly the spec's tempo and full range.
    idle_s : float
        Seconds of idle standing before and after.
    noise_deg : float
        Standard deviation of white noise on every rotation channel, degrees.
    seed : int

    Returns
    -------
    Motion
        ``round(idle_s * fps) + n_reps * rep_frames(spec, fps) + round(idle_s * fps)`` frames on
        :func:`cmu_skeleton`; repetition ``r`` starts at frame ``round(idle_s * fps) + r * rep_frames``.
    """
    spec = _spec(spec)
    fps = _check_positive("fps", fps)
    n_reps = _check_reps(n_reps)
    idle_s = _check_positive("idle_s", idle_s, allow_zero=True)
    noise_deg = _check_positive("noise_deg", noise_deg, allow_zero=True)
    motion, _ = _render(
        spec, fps=fps, n_reps=n_reps, idle_start_s=idle_s, idle_end_s=idle_s, pause_s=0.0,
        speed=1.0, speed_jitter=0.0, rom_scale=1.0, rom_jitter=0.0, warp=0.0, noise_deg=noise_deg,
        drift=0.0, glitch=None, euler_flip=False, template_fps=fps, template_idle_s=idle_s, seed=seed,
    )  # fmt: skip
    return motion


def _check_reps(n_reps: int) -> int:
    if isinstance(n_reps, bool) or not isinstance(n_reps, (int, np.integer)) or not (1 <= n_reps <= 100):
        raise ParameterError(f"n_reps={n_reps!r}, must be an integer in [1, 100]")
    return int(n_reps)


def make_session(
    spec: ExerciseSpec | str,
    *,
    fps: float = 30.0,
    n_reps: int = 4,
    speed: float = 1.0,
    speed_jitter: float = 0.08,
    rom_scale: float = 1.0,
    rom_jitter: float = 0.03,
    warp: float = 0.25,
    idle_start_s: float = 2.0,
    idle_end_s: float = 2.0,
    pause_s: float = 0.0,
    glitch: tuple[float, float] | None = None,
    euler_flip: bool = False,
    noise_deg: float = 1.0,
    drift: float = 0.5,
    template_fps: float = 30.0,
    template_idle_s: float = 1.0,
    seed: int = 0,
) -> tuple[Motion, SessionTruth]:
    """A patient's session of an exercise, with its ground truth.

    Parameters
    ----------
    spec : ExerciseSpec or str
    fps : float
        Frames per second of the session (e.g. 30, 60, 120).
    n_reps : int
        Repetitions.
    speed : float
        Tempo relative to the template (2 = twice as fast).
    speed_jitter : float
        Per-repetition speed is ``speed * exp(speed_jitter * N(0, 1))``.
    rom_scale : float
        Fraction of the template's range reached (0.5 = half: a range-of-motion deficit), in (0, 2].
    rom_jitter : float
        Per-repetition range is ``rom_scale * (1 + rom_jitter * N(0, 1))``.
    warp : float
        Within each repetition, phase ``u = s + a sin(2 pi s) / (2 pi)`` with ``a ~ U(-warp, warp)``
        (non-uniform timing, monotone for ``warp < 1``).
    idle_start_s, idle_end_s : float
        Seconds standing still before the first and after the last repetition.
    pause_s : float
        Seconds standing still after repetition ``(n_reps - 1) // 2`` (none when 0 or one rep).
    glitch : (start_s, dur_s) or None
        A block of corrupted frames (uniform random angles on 4 to 9 joints), like a dropout.
    euler_flip : bool
        Re-express the key joints' (and Spine1's) ZYX angles over a block of 30 to 60 % of the
        frames as the equivalent triple ``(z + 180, 180 - y, x + 180)`` (wrapped to [-180, 180)):
        the Euler values jump, the rotations do not change.
    noise_deg : float
        Standard deviation of white noise on every rotation channel, degrees.
    drift : float
        Slow random drift of the root: horizontal position (file units) and ``4 * drift`` degrees of yaw.
    template_fps, template_idle_s : float
        The template the truth's ``template_frame`` refers to (see :class:`SessionTruth`).
    seed : int

    Returns
    -------
    motion : Motion
        On :func:`cmu_skeleton`, ``source`` ``"<synth:NAME:seed=S>"``, ``sha256`` empty.
    truth : SessionTruth
    """
    spec = _spec(spec)
    fps = _check_positive("fps", fps)
    n_reps = _check_reps(n_reps)
    speed = _check_positive("speed", speed)
    rom_scale = _check_positive("rom_scale", rom_scale)
    if rom_scale > 2:
        raise ParameterError(f"rom_scale={rom_scale!r}, must be in (0, 2]")
    if not (0 <= warp < 1):
        raise ParameterError(f"warp={warp!r}, must be in [0, 1) (larger values make the phase non-monotone)")
    for name, v in (
        ("speed_jitter", speed_jitter), ("rom_jitter", rom_jitter), ("idle_start_s", idle_start_s),
        ("idle_end_s", idle_end_s), ("pause_s", pause_s), ("noise_deg", noise_deg), ("drift", drift),
        ("template_idle_s", template_idle_s),
    ):  # fmt: skip
        _check_positive(name, v, allow_zero=True)
    _check_positive("template_fps", template_fps)
    if glitch is not None:
        try:
            g0, g1 = (float(v) for v in glitch)
        except (TypeError, ValueError):
            raise ParameterError(f"glitch={glitch!r}, must be None or (start_s, dur_s)") from None
        if not (math.isfinite(g0) and math.isfinite(g1) and g0 >= 0 and g1 > 0):
            raise ParameterError(f"glitch={glitch!r}, need start_s >= 0 and dur_s > 0")
        glitch = (g0, g1)
    return _render(
        spec, fps=fps, n_reps=n_reps, idle_start_s=idle_start_s, idle_end_s=idle_end_s,
        pause_s=pause_s, speed=speed, speed_jitter=speed_jitter, rom_scale=rom_scale,
        rom_jitter=rom_jitter, warp=warp, noise_deg=noise_deg, drift=drift, glitch=glitch,
        euler_flip=bool(euler_flip), template_fps=template_fps, template_idle_s=template_idle_s,
        seed=seed,
    )  # fmt: skip
