"""How a body moves: positions in its own heading frame, activity bouts, a motion signature.

Public API
----------
- :func:`body_frame` : :class:`BodyFrame`, the key points of a recording (head, shoulders,
  elbows, wrists, hips, knees, ankles) relative to the pelvis in the body's heading frame and
  in body sizes, the pelvis velocity in that frame and the heading.
- :func:`activity_bouts` : the stretches of a recording between freezes (every joint still).
- :func:`freezes` : the freezes themselves.
- :func:`reversals` : changes of direction of a series (with hysteresis).
- :func:`signature` : :class:`MotionSignature` of a stretch: which limbs move, how far, how high,
  how often they change direction, how fast and which way the body travels and turns, how long.
- :func:`structure` : :class:`Structure`, the categorical part of a signature (which limbs are
  active, whether the body travels, which way it turns); :func:`limb_shares`, how far each limb
  is from being active.
- :data:`KEY_POINTS`, :data:`LIMBS`, :data:`SIGNATURE_GROUPS`.

Why these features
------------------
Recognition must hold when the patient is not the therapist: another body size, another
posture, smaller or bigger, slower or faster (FINDINGS.md 8). Joint rotations depend on how a
file orients its local axes and on the person; positions by forward kinematics, expressed
relative to the pelvis in the heading frame (the body's own left/up/forward, so walking north
or east is the same) and divided by the body's size (ankle to head along the skeleton), do not.
How the whole body travels and turns lives in the pelvis velocity and the heading, where a walk
and a walk with a turn differ. A signature then summarises a stretch in terms that survive
style: the share of the most active limb's excursion each key point reaches (amplitude-free),
the number of times each limb joint changes direction (a wave is many, a raise one or two,
whatever their size), travel speed and heading change, and duration.

Conventions: time is axis 0; positions in body sizes; velocities in body sizes per second;
angles in radians unless a name says ``_deg``. The up axis is found from the data (the mean
pelvis-to-head direction, snapped to the nearest coordinate axis), so Y-up and Z-up files both
work.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.ndimage import uniform_filter1d

from pipeline.anatomy import anatomical_names
from pipeline.config import FreezeConfig, MotionConfig
from pipeline.errors import ParameterError
from pipeline.geometry import true_runs
from pipeline.joints import body_roots, rotating_joints
from pipeline.kinematics import world_positions
from pipeline.motion import Motion
from pipeline.rotations import (
    median_rotation,
    quat_angle,
    quat_relative,
    quat_rotvec,
    smooth_quaternions,
)

__all__ = [
    "KEY_POINTS",
    "LIMBS",
    "LIMB_JOINTS",
    "SIGNATURE_GROUPS",
    "BodyFrame",
    "MotionSignature",
    "Structure",
    "body_frame",
    "activity_bouts",
    "freezes",
    "reversals",
    "signature",
    "structure",
    "limb_shares",
]

#: The key points, by anatomical name (:func:`pipeline.anatomy.anatomical_names`).
KEY_POINTS = (
    "head",
    "left shoulder", "left elbow", "left wrist",
    "right shoulder", "right elbow", "right wrist",
    "left hip", "left knee", "left ankle",
    "right hip", "right knee", "right ankle",
)  # fmt: skip
#: Limb -> the key points whose excursion says whether it is active (elbow and wrist, knee and
#: ankle: the shoulder and hip joints themselves barely move in the body frame).
LIMBS = {
    "left arm": ("left elbow", "left wrist"),
    "right arm": ("right elbow", "right wrist"),
    "left leg": ("left knee", "left ankle"),
    "right leg": ("right knee", "right ankle"),
}
#: The joints whose local rotation's changes of direction are counted.
LIMB_JOINTS = (
    "left shoulder", "left elbow", "left wrist", "right shoulder", "right elbow", "right wrist",
    "left hip", "left knee", "left ankle", "right hip", "right knee", "right ankle",
)  # fmt: skip
#: The feature groups of a signature, each weighing the same in a distance.
SIGNATURE_GROUPS = ("excursion", "height", "pattern", "reversals", "reversal_rate", "speed", "bounce", "turn", "duration")


@dataclass(frozen=True)
class BodyFrame:
    """Key points of a recording in its own heading frame.

    Attributes
    ----------
    points : ndarray [shape=(n_frames, len(KEY_POINTS), 3)], body sizes
        Relative to the pelvis; axes (left, up, forward) of the body's heading at that frame.
    velocity : ndarray [shape=(n_frames, 3)], body sizes per second
        Pelvis velocity in the same axes.
    heading : ndarray [shape=(n_frames,)], radians, unwrapped
        The body's facing direction about the up axis (increasing = turning left).
    height : ndarray [shape=(n_frames,)], body sizes
        The pelvis's height in the world (a jump's rise and fall).
    size : float
        Ankle-to-head length along the skeleton, file units.
    fps : float
    """

    points: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    height: np.ndarray
    size: float
    fps: float

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]


def _key_joints(motion: Motion) -> dict[str, int]:
    names = anatomical_names(motion.skeleton)
    out: dict[str, int] = {}
    for j, joint in enumerate(motion.skeleton.joints):
        a = names.get(joint.name)
        if a in KEY_POINTS and a not in out:
            out[a] = j
    sk = motion.skeleton
    # a limb's middle or end joint with a name anatomy does not know: take it from the hierarchy
    for side in ("left", "right"):
        for upper, middle, lower in (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle")):
            u, m, lo = (f"{side} {upper}", f"{side} {middle}", f"{side} {lower}")
            if m not in out and lo in out and sk.joints[out[lo]].parent >= 0:
                out[m] = sk.joints[out[lo]].parent
            if m not in out and u in out:
                kids = [j for j, joint in enumerate(sk.joints) if joint.parent == out[u]]
                if len(kids) == 1:
                    out[m] = kids[0]
            if lo not in out and m in out:
                kids = [j for j, joint in enumerate(sk.joints) if joint.parent == out[m]]
                if len(kids) == 1:
                    out[lo] = kids[0]
    if "head" not in out:  # e.g. CMU-ASF cartwheel: the highest joint of the spine chain stands in
        central = [j for j, joint in enumerate(motion.skeleton.joints) if names.get(joint.name) in ("neck", "spine-upper", "spine")]
        if central:
            out["head"] = max(central, key=lambda j: _depth(motion, j))
    missing = [k for k in KEY_POINTS if k not in out]
    if missing:
        raise ParameterError(
            f"{motion.source}: no joint found for {missing}; the recognition needs a whole body "
            "(head, arms and legs) with joint names pipeline.anatomy understands"
        )
    return out


def _depth(motion: Motion, j: int) -> int:
    d = 0
    while motion.skeleton.joints[j].parent >= 0:
        j = motion.skeleton.joints[j].parent
        d += 1
    return d


def _chain_length(motion: Motion, j: int, stop: int) -> float:
    sk = motion.skeleton
    length = 0.0
    while j >= 0 and j != stop:
        length += float(np.linalg.norm(sk.joints[j].offset))
        j = sk.joints[j].parent
    return length


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    return uniform_filter1d(x, size=n, axis=0, mode="nearest") if n > 1 and x.shape[0] > 1 else x


def body_frame(motion: Motion, *, smooth_s: float = MotionConfig.smooth_s) -> BodyFrame:
    """Key points of ``motion`` relative to the pelvis in the heading frame, in body sizes.

    Parameters
    ----------
    motion : Motion
    smooth_s : float, seconds
        World positions are averaged over this window first (capture jitter).

    Returns
    -------
    BodyFrame

    Raises
    ------
    ParameterError
        When the skeleton lacks a key point (see :data:`KEY_POINTS`).

    Notes
    -----
    Memoised on the Motion (its values never change).
    """
    key = ("body_frame", float(smooth_s))
    if key in motion._cache:
        return motion._cache[key]
    idx = _key_joints(motion)
    sk = motion.skeleton
    pelvis = max((sk.index(n) for n in body_roots(motion)), key=lambda j: _depth(motion, j))
    size = _chain_length(motion, idx["left ankle"], pelvis) + _chain_length(motion, idx["head"], pelvis)
    if not size > 0:
        raise ParameterError(f"{motion.source}: the skeleton has no length between ankle and head")
    # only the joints used are smoothed (each joint's track on its own: the same numbers)
    used = sorted({pelvis, *idx.values()})
    col = {j: c for c, j in enumerate(used)}
    idx = {k: col[j] for k, j in idx.items()}
    pos = _smooth(world_positions(motion)[:, used], max(1, int(round(smooth_s * motion.fps))))
    pel = pos[:, col[pelvis]]
    up_vec = (pos[:, idx["head"]] - pel).mean(axis=0)
    axis = int(np.argmax(np.abs(up_vec)))
    up = np.zeros(3)
    up[axis] = 1.0 if up_vec[axis] >= 0 else -1.0
    lateral = (pos[:, idx["left hip"]] - pos[:, idx["right hip"]]) + (pos[:, idx["left shoulder"]] - pos[:, idx["right shoulder"]])
    lateral = lateral - np.outer(lateral @ up, up)
    norm = np.linalg.norm(lateral, axis=1, keepdims=True)
    lateral = np.where(norm > 1e-9, lateral / np.maximum(norm, 1e-12), np.roll(up, 1))
    forward = np.cross(lateral, up)
    basis = np.stack([lateral, np.broadcast_to(up, lateral.shape), forward], axis=1)  # rows: left, up, forward
    rel = pos[:, [idx[k] for k in KEY_POINTS]] - pel[:, None]
    points = np.einsum("fij,fkj->fki", basis, rel) / size
    vel = np.gradient(pel, motion.frame_time, axis=0) if motion.n_frames > 1 else np.zeros_like(pel)
    velocity = np.einsum("fij,fj->fi", basis, vel) / size
    e1 = np.roll(up, 1)
    e2 = np.cross(up, e1)
    heading = np.unwrap(np.arctan2(lateral @ e2, lateral @ e1))
    height = (pel @ up) / size
    for a in (points, velocity, heading, height):
        a.setflags(write=False)
    out = BodyFrame(points, velocity, heading, height, float(size), motion.fps)
    motion._cache[key] = out
    return out


def freezes(motion: Motion, config: FreezeConfig | None = None) -> list[tuple[int, int]]:
    """Runs ``[start, stop)`` of ``motion`` in which every rotating joint is still.

    Still (:class:`~pipeline.config.FreezeConfig`): slower than ``still_deg_s`` degrees per
    second, rotations averaged over ``smooth_s`` against capture jitter, for at least
    ``still_s``. The averaging blurs a freeze's edges by its window; each run is grown by the
    window on both sides to take them back, so a jump right after a freeze (the next take of a
    set) falls inside it. Found once per recording and settings (recognition and the
    repetitions both ask).
    """
    config = config or FreezeConfig()
    key = ("freezes", config)
    if key in motion._cache:
        return list(motion._cache[key])
    joints = [motion.skeleton.index(n) for n in rotating_joints(motion)]
    n = motion.n_frames
    if not joints or n < 3:
        return []
    w = max(1, int(round(config.smooth_s * motion.fps)))
    q = smooth_quaternions(motion.quaternions()[:, joints], w)
    speed = np.zeros(n)
    speed[1:] = quat_angle(q[1:], q[:-1]).max(axis=1) * motion.fps
    cut = np.zeros(n, dtype=bool)
    for a, b in true_runs(speed < config.still_deg_s):
        if b - a >= config.still_s * motion.fps:
            cut[max(0, a - w) : b + w] = True
    motion._cache[key] = tuple(true_runs(cut))
    return list(motion._cache[key])


def activity_bouts(motion: Motion, freeze: FreezeConfig | None = None, *,
                   min_bout_s: float = MotionConfig.min_bout_s) -> list[tuple[int, int]]:  # fmt: skip
    """Stretches ``[start, stop)`` of ``motion`` between freezes (:func:`freezes` with
    ``freeze``): a patient pausing between repetitions or sets. A person holding the top of a
    raise still breathes and sways, and is not that still; a noise-free hold (synthetic data)
    is a freeze and splits its repetition. Stretches shorter than ``min_bout_s`` are dropped; a
    recording without freezes is one bout.
    """
    n = motion.n_frames
    cut = np.zeros(n, dtype=bool)
    for a, b in freezes(motion, freeze):
        cut[a:b] = True
    out = [(a, b) for a, b in true_runs(~cut) if b - a >= min_bout_s * motion.fps]
    return out or [(0, n)]


def reversals(x: np.ndarray, threshold: float) -> int:
    """Changes of direction of ``x`` that undo at least ``threshold`` (hysteresis)."""
    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    return int(_reversals(x, float(threshold))) if x.size else 0


@njit(cache=True, nogil=True)
def _reversals(x: np.ndarray, threshold: float) -> int:
    count, direction = 0, 0
    extreme = x[0]
    for i in range(1, x.shape[0]):
        v = x[i]
        if direction >= 0 and v < extreme - threshold:
            if direction > 0:
                count += 1
            direction, extreme = -1, v
        elif direction <= 0 and v > extreme + threshold:
            if direction < 0:
                count += 1
            direction, extreme = 1, v
        elif (direction > 0 and v > extreme) or (direction < 0 and v < extreme):
            extreme = v
    return count


def _joint_reversals(quat: np.ndarray, fps: float, threshold_deg: float) -> np.ndarray:
    """Per joint of ``quat [n_frames, n_joints, 4]``: the most changes of direction, along any
    principal axis of its local rotation, that undo at least ``threshold_deg`` (a wave's
    oscillations however small, a raise's one). All joints at once; each joint's numbers are
    those it would have alone (the steps are per element, per joint or order statistics)."""
    n, n_joints = quat.shape[:2]
    counts = np.zeros(n_joints, dtype=np.float64)
    if n < 3 or n_joints == 0:
        return counts
    rel = quat_relative(median_rotation(quat)[None], quat)
    rv = np.degrees(quat_rotvec(rel))
    rv = _smooth(rv, max(1, int(round(0.1 * fps))))
    x = rv - rv.mean(axis=0)
    moving = np.any(x != 0, axis=(0, 2))
    if not moving.any():
        return counts
    xs = np.ascontiguousarray(x[:, moving].transpose(1, 0, 2))  # [joints, frames, 3]
    _, _, vt = np.linalg.svd(xs, full_matrices=False)
    ys = [x_j @ vt_j.T for x_j, vt_j in zip(xs, vt, strict=True)]
    counts[moving] = [max(reversals(y[:, k], threshold_deg) for k in range(y.shape[1])) for y in ys]
    return counts


def _repetitions(track: np.ndarray, share: float, range_pct: float = MotionConfig.repetition_range_pct) -> int:
    """Repetitions in a key point's track ``[n, 3]``: full-range passes along its main axis.

    A turning point counts when the point goes back at least ``share`` of the main axis's
    range between its ``range_pct`` and ``100 - range_pct`` percentiles; ``(turning points +
    1) // 2``, at least 1. A raise is one (up, then down),
    three raises in a row three, a wave one however long it waves (its oscillation is across
    the main axis, and small), a walk one per stride.
    """
    x = track - track.mean(axis=0)
    if x.shape[0] < 3 or not np.any(x):
        return 1
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    y = x @ vt[0]
    rng = float(np.subtract(*np.percentile(y, [100 - range_pct, range_pct])))
    return max(1, (reversals(y, share * rng) + 1) // 2) if rng > 0 else 1


@dataclass(frozen=True)
class MotionSignature:
    """What a stretch of movement does, in terms that survive a change of style.

    Attributes
    ----------
    excursion : ndarray [len(KEY_POINTS) * 3], body sizes
        95th minus 5th percentile of each key point's left/up/forward coordinate.
    height : ndarray [len(KEY_POINTS)], body sizes
        95th percentile of each key point's height above the pelvis.
    pattern : ndarray [len(KEY_POINTS)]
        Each key point's excursion (3-D length) over the largest one (at least the minimum
        excursion): which parts move, amplitude-free.
    reversals : ndarray [len(LIMB_JOINTS)]
        log(1 + changes of direction per repetition) of each limb joint's local rotation.
    reversal_rate : ndarray [len(LIMB_JOINTS)]
        log(1 + changes of direction per second).
    speed : ndarray [1], body sizes per second
        Median horizontal pelvis speed.
    bounce : ndarray [1], body sizes
        95th minus 5th percentile of the pelvis's height (a jump, a squat).
    turn : ndarray [1], radians
        Heading change from the first frame to the last (> 0: to the left).
    duration : ndarray [1]
        log of the seconds per repetition.
    frames : int
        Length of the stretch (a bout's weight).
    repetitions : int
        Full-range passes of the key point that moves most (see :func:`_repetitions`): a raise
        is one, three raises in a row three, a wave one however long it waves.
    """

    excursion: np.ndarray
    height: np.ndarray
    pattern: np.ndarray
    reversals: np.ndarray
    reversal_rate: np.ndarray
    speed: np.ndarray
    bounce: np.ndarray
    turn: np.ndarray
    duration: np.ndarray
    frames: int
    repetitions: int = 1

    def vector(self) -> np.ndarray:
        return np.concatenate([getattr(self, g) for g in SIGNATURE_GROUPS])

    @staticmethod
    def group_sizes() -> dict[str, int]:
        k, j = len(KEY_POINTS), len(LIMB_JOINTS)
        return {"excursion": 3 * k, "height": k, "pattern": k, "reversals": j, "reversal_rate": j,
                "speed": 1, "bounce": 1, "turn": 1, "duration": 1}  # fmt: skip


def signature(
    motion: Motion,
    start: int = 0,
    stop: int | None = None,
    *,
    smooth_s: float = MotionConfig.smooth_s,
    reversal_deg: float = MotionConfig.reversal_deg,
    repetition_share: float = MotionConfig.repetition_share,
    min_excursion: float = MotionConfig.min_excursion,
    repetition_range_pct: float = MotionConfig.repetition_range_pct,
) -> MotionSignature:
    """The :class:`MotionSignature` of frames ``[start, stop)`` of ``motion``.

    Parameters
    ----------
    motion : Motion
    start, stop : int
        The stretch (default: the whole recording).
    smooth_s : float, seconds
        Position smoothing (:func:`body_frame`).
    reversal_deg : float, degrees
        A change of direction of a joint counts once it undoes this much rotation.
    repetition_share : float
        A repetition's turning point undoes this share of the most-moving key point's range.
    repetition_range_pct : float, percent
        That range is between these percentiles of the point's main axis (and 100 minus them).
    min_excursion : float, body sizes
        ``pattern`` divides by the largest excursion, but never by less than this: a recording
        in which nothing moves further has no active part (standing still, turning the head).
    """
    stop = motion.n_frames if stop is None else stop
    if not 0 <= start < stop <= motion.n_frames:
        raise ParameterError(f"start={start}, stop={stop}, must satisfy 0 <= start < stop <= {motion.n_frames}")
    bf = body_frame(motion, smooth_s=smooth_s)
    pts = bf.points[start:stop]
    lo, hi = np.percentile(pts, [5, 95], axis=0)  # one partition for both: the same numbers
    excursion = hi - lo
    reach = np.linalg.norm(excursion, axis=1)
    pattern = reach / max(float(reach.max()), min_excursion)
    height = hi[:, 1]
    names = anatomical_names(motion.skeleton)
    by_name = {}
    for j, joint in enumerate(motion.skeleton.joints):
        by_name.setdefault(names.get(joint.name), j)
    present = [k for k, a in enumerate(LIMB_JOINTS) if a in by_name]
    counts = np.zeros(len(LIMB_JOINTS), dtype=np.float64)
    q = motion.quaternions()[start:stop][:, [by_name[LIMB_JOINTS[k]] for k in present]]
    counts[present] = _joint_reversals(q, motion.fps, reversal_deg)
    reps = _repetitions(pts[:, int(np.argmax(reach))], repetition_share, repetition_range_pct)
    seconds = (stop - start) / motion.fps
    speed = float(np.median(np.linalg.norm(bf.velocity[start:stop][:, [0, 2]], axis=1)))
    turn = float(bf.heading[stop - 1] - bf.heading[start])
    return MotionSignature(
        excursion=excursion.ravel(),
        height=height,
        pattern=pattern,
        reversals=np.log1p(counts / reps),
        reversal_rate=np.log1p(counts / max(seconds, 1e-9)),
        speed=np.array([speed]),
        bounce=np.array([float(np.subtract(*np.percentile(bf.height[start:stop], [95, 5])))]),
        turn=np.array([turn]),
        duration=np.array([np.log(max(seconds / reps, 1e-3))]),
        frames=stop - start,
        repetitions=int(reps),
    )


@dataclass(frozen=True)
class Structure:
    """The categorical part of a signature: what a change of style does not change.

    Attributes
    ----------
    limbs : tuple of (str, bool)
        Whether each of :data:`LIMBS` is active: its elbow/wrist (knee/ankle) reaches at least
        the active share of the most active key point's excursion, and the minimum excursion.
    travels : bool
        The pelvis moves faster than the travel speed.
    turns : int
        -1 (right), 0 or 1 (left): the heading changes by more than the turn angle while the
        body travels (a walk that bends is another exercise; facing another way while jumping
        on the spot is not: that change stays in the signature's ``turn``).
    """

    limbs: tuple[tuple[str, bool], ...]
    travels: bool
    turns: int

    def describe(self) -> str:
        active = [name for name, on in self.limbs if on]
        parts = [("moves " + ", ".join(active)) if active else "moves no limb"]
        parts.append("travels" if self.travels else "stays in place")
        if self.turns:
            parts.append("turns " + ("left" if self.turns > 0 else "right"))
        return ", ".join(parts)


def limb_shares(sig: MotionSignature, *, min_excursion: float = MotionConfig.min_excursion) -> list[float]:
    """Per limb of :data:`LIMBS`, in order: the largest ``pattern`` share of its key points whose
    excursion reaches ``min_excursion`` body sizes (-inf when none does). A limb is active
    (:func:`structure`) where this reaches ``active_share``."""
    index = {k: i for i, k in enumerate(KEY_POINTS)}
    reach = np.linalg.norm(sig.excursion.reshape(-1, 3), axis=1)
    return [max((float(sig.pattern[index[p]]) for p in pts if reach[index[p]] >= min_excursion), default=-np.inf) for pts in LIMBS.values()]


def structure(
    sig: MotionSignature,
    *,
    active_share: float = MotionConfig.active_share,
    min_excursion: float = MotionConfig.min_excursion,
    travel_speed: float = MotionConfig.travel_speed,
    turn_deg: float = MotionConfig.turn_deg,
) -> Structure:
    """The :class:`Structure` of ``sig`` (see the attributes for the three rules; a limb's
    excursion must also reach ``min_excursion`` body sizes)."""
    limbs = tuple((name, share >= active_share) for name, share in zip(LIMBS, limb_shares(sig, min_excursion=min_excursion), strict=True))
    travels = bool(sig.speed[0] >= travel_speed)
    t = float(sig.turn[0])
    turns = 0 if (abs(t) < np.radians(turn_deg) or not travels) else (1 if t > 0 else -1)
    return Structure(limbs, travels, turns)
