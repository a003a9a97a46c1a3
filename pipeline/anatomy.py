"""Skeleton joints as anatomical joints, and the angles a patient understands.

Public API
----------
- :func:`anatomical_name` : one joint name -> ``"left elbow"``, ``"lower back"``, ... or ``None``.
- :func:`anatomical_names` : every joint of a skeleton, resolved with the hierarchy.
- :func:`hinge_joints` : elbows and knees as ``(proximal, hinge, distal)`` joint indices.
- :func:`elevation_joints` : shoulders and hips as ``(proximal, distal)`` joint indices.
- :func:`flexion_angles` : elbow/knee flexion in degrees (0 = straight) from joint positions.
- :func:`elevation_angles` : upper arm / thigh angle from the trunk's down axis, degrees.
- :func:`trunk_segments` : the trunk joint (chest, pelvis) each shoulder and hip is measured against.
- :func:`joint_measures` : for every joint of a skeleton, which measure describes it.
- :data:`HINGES`, :data:`ELEVATIONS` : the anatomical joints each function covers.

Naming families covered (see ``../shared/data/bvh/MANIFEST.md``): CMU Motionbuilder-friendly
(``LeftUpLeg``/``LeftLeg``/``LeftArm``/``LeftForeArm``), 3dsMax-friendly (``LeftHip``/``LeftKnee``/
``LeftShoulder``/``LeftElbow``/``LeftCollar``), the 27-joint ``Spine..Spine3`` skeleton, CMU-ASF
(``lfemur``/``ltibia``/``lhumerus``/``lradius``/``lclavicle``), Bandai-Namco (``UpperLeg_L``/
``LowerLeg_L``/``UpperArm_L``/``LowerArm_L``/``Shoulder_L``), Daz (``lThigh``/``lShin``/``lShldr``/
``lForeArm``/``lCollar``), Perception Neuron, Rokoko/Mixamo, OptiTrack, Brekel, Perfume, emotion-walk.

``LeftShoulder`` (and Bandai ``Shoulder_L``) is the collarbone in the Motionbuilder and Bandai
families (its child is the upper arm, ``LeftArm``/``UpperArm_L``) but the shoulder joint in the
3dsMax family (its child is ``LeftElbow``); only the hierarchy can tell, so
:func:`anatomical_names` resolves it and :func:`anatomical_name` without a skeleton assumes the
shoulder joint.

Angles are computed from forward-kinematics positions, so they do not depend on how a file
orients its joints' local axes. Time is axis 0.
"""

from __future__ import annotations

import functools
import re

import numpy as np

from pipeline.errors import ParameterError
from pipeline.geometry import angle_between
from pipeline.motion import Motion, Skeleton

__all__ = [
    "HINGES",
    "ELEVATIONS",
    "anatomical_name",
    "anatomical_names",
    "hinge_joints",
    "elevation_joints",
    "flexion_angles",
    "elevation_angles",
    "trunk_segments",
    "joint_measures",
]

HINGES = ("left elbow", "right elbow", "left knee", "right knee")
ELEVATIONS = ("left shoulder", "right shoulder", "left hip", "right hip")

# Sided parts: stem (lower-case, letters and digits only, side removed) -> part.
_SIDED = [
    (r"(hipjoint|buttock|pelvis)", "pelvis"),
    (r"(upleg|upperleg|hip|thigh|femur)", "hip"),
    (r"(leg|knee|lowerleg|lowleg|shin|tibia|calf)", "knee"),
    (r"(foot|ankle)", "ankle"),
    (r"(toebase|toes?\d*|toeend|footend)", "toes"),
    (r"(collar|clavicle|collarbone)", "collarbone"),
    (r"shoulder", "shoulder?"),
    (r"(arm|upperarm|uparm|humerus|shldr)", "shoulder"),
    (r"(forearm|elbow|lowerarm|lowarm|radius)", "elbow"),
    (r"wrist", "wrist"),
    (r"hand", "hand?"),
    (r"(handend|handtip)", "hand"),
    (r"(handthumb\d*|thumb\d*)", "thumb"),
    (r"(fingers?\d*|fingerbase|(in)?hand(index|middle|ring|pinky)\d*|index\d*|mid\d*|middle\d*|ring\d*|pinky\d*)", "fingers"),
    (r"eye", "eye"),
]
_CENTRAL = [
    (r"(hips?|pelvis|root|jointroot)", "pelvis"),
    (r"(lowerback|abdomen|ab)", "spine-lower"),
    (r"(upperback|thorax)", "spine-upper"),
    (r"(spine\d*|chest\d*|torso|waist)", "spine"),
    (r"(lowerneck|upperneck|neck\d*)", "neck"),
    (r"head", "head"),
]
_SIDED_RE = [(re.compile(p + r"$"), part) for p, part in _SIDED]
_CENTRAL_RE = [(re.compile(p + r"$"), part) for p, part in _CENTRAL]


def _stem(text: str) -> str:
    return re.sub(r"[^a-z0-9]", "", text.lower())


def _sided_part(stem: str) -> str | None:
    for rx, part in _SIDED_RE:
        if rx.match(stem):
            return part
    return None


def _parse(name: str) -> tuple[str | None, str | None]:
    """(side, part) of a joint name; part is None when the name is not recognised."""
    raw = name.strip()
    low = raw.lower()
    # Namespaces such as "mixamorig:LeftArm" or "Character1_LeftArm".
    low = low.rsplit(":", 1)[-1]
    for side in ("left", "right"):
        k = low.find(side)
        if k >= 0:
            stem = _stem(low[:k] + low[k + len(side) :])
            for prefix in ("character", "bip", "mixamorig"):
                stem = re.sub(rf"^{prefix}\d*", "", stem)
            part = _sided_part(stem)
            if part is not None:
                return side, part
    m = re.match(r"^(.*?)[_.\s-](l|r)$", low)
    if m:
        part = _sided_part(_stem(m.group(1)))
        if part is not None:
            return ("left" if m.group(2) == "l" else "right"), part
    m = re.match(r"^(l|r)[_.]?(.+)$", low)
    if m:
        part = _sided_part(_stem(m.group(2)))
        # "lowerback"/"lowerneck" start with "l": only a sided part counts.
        if part is not None and part != "eye" or (part == "eye" and m.group(2).startswith("eye")):
            return ("left" if m.group(1) == "l" else "right"), part
    stem = _stem(low)
    for rx, part in _CENTRAL_RE:
        if rx.match(stem):
            return None, part
    return None, None


_PLAIN = {
    "pelvis": "pelvis",
    "hip": "hip",
    "knee": "knee",
    "ankle": "ankle",
    "toes": "toes",
    "collarbone": "collarbone",
    "shoulder": "shoulder",
    "elbow": "elbow",
    "wrist": "wrist",
    "hand": "hand",
    "thumb": "thumb",
    "fingers": "fingers",
    "eye": "eye",
    "neck": "neck",
    "head": "head",
}


def anatomical_name(joint_name: str, skeleton: Skeleton | None = None) -> str | None:
    """Anatomical joint a skeleton joint stands for.

    Parameters
    ----------
    joint_name : str
    skeleton : Skeleton, optional
        Resolves names that depend on the hierarchy (``LeftShoulder``: collarbone or shoulder;
        ``lhand`` below ``LeftWrist``: hand; spine segments: lower/mid/upper back).

    Returns
    -------
    str or None
        ``"left elbow"``, ``"right knee"``, ``"lower back"``, ``"neck"``, ... ``None`` when unknown.
    """
    if skeleton is not None:
        return anatomical_names(skeleton).get(joint_name)
    side, part = _parse(joint_name)
    if part is None:
        return None
    part = {"shoulder?": "shoulder", "hand?": "wrist"}.get(part, part)
    if part.startswith("spine"):
        return {"spine-lower": "lower back", "spine-upper": "upper back"}.get(part, "lower back")
    if side is None and part == "pelvis":
        return "pelvis"
    word = _PLAIN[part]
    return f"{side} {word}" if side else word


def anatomical_names(skeleton: Skeleton) -> dict[str, str | None]:
    """Anatomical name of every joint of ``skeleton`` (joint name -> name or ``None``)."""
    return dict(_anatomical_names(skeleton.joints))  # a copy: the caller may change it


@functools.lru_cache(maxsize=64)
def _anatomical_names(joints: tuple) -> dict[str, str | None]:
    """:func:`anatomical_names`, found once per hierarchy."""
    parsed = [_parse(j.name) for j in joints]
    children: dict[int, list[int]] = {}
    for i, j in enumerate(joints):
        children.setdefault(j.parent, []).append(i)
    depth = []
    for j in joints:
        depth.append(0 if j.parent < 0 else depth[j.parent] + 1)
    out: dict[str, str | None] = {}
    spine = [i for i, (s, p) in enumerate(parsed) if s is None and p and p.startswith("spine")]
    spine.sort(key=lambda i: depth[i])
    for i, (side, part) in enumerate(parsed):
        name = joints[i].name
        if part is None:
            out[name] = None
            continue
        if part == "shoulder?":
            below = [parsed[c][1] for c in children.get(i, [])]
            part = "collarbone" if "shoulder" in below or "shoulder?" in below else "shoulder"
        elif part == "hand?":
            parent = joints[i].parent
            part = "hand" if parent >= 0 and parsed[parent][1] == "wrist" else "wrist"
        if side is None and part == "pelvis":
            out[name] = "pelvis" if joints[i].parent < 0 or depth[i] <= 1 else None
            continue
        if part.startswith("spine"):
            if part == "spine-lower":
                out[name] = "lower back"
            elif part == "spine-upper":
                out[name] = "upper back"
            else:
                k = spine.index(i)
                n = len(spine)
                out[name] = "lower back" if k == 0 else ("upper back" if k == n - 1 else "mid back")
            continue
        word = _PLAIN[part]
        out[name] = f"{side} {word}" if side else word
    return out


def _rest_positions(skeleton: Skeleton) -> np.ndarray:
    pos = np.zeros((skeleton.n_joints, 3))
    for i, j in enumerate(skeleton.joints):
        base = pos[j.parent] if j.parent >= 0 else np.zeros(3)
        pos[i] = base + np.asarray(j.offset, dtype=np.float64)
    return pos


def _limb_chain(skeleton: Skeleton, hinge: int, names: dict[str, str | None]) -> tuple[int, int] | None:
    """(proximal, distal) of a hinge: nearest ancestor and descendant at a distinct rest position."""
    rest = _rest_positions(skeleton)
    joints = skeleton.joints
    scale = max(float(np.ptp(rest, axis=0).max()), 1e-9)
    eps = 1e-3 * scale
    a = joints[hinge].parent
    while a >= 0 and np.linalg.norm(rest[a] - rest[hinge]) <= eps:
        a = joints[a].parent
    if a < 0:
        return None
    children: dict[int, list[int]] = {}
    for i, j in enumerate(joints):
        children.setdefault(j.parent, []).append(i)
    side = (names.get(joints[hinge].name) or "").split(" ")[0]
    want = {f"{side} wrist", f"{side} ankle", f"{side} hand"}
    d = hinge
    while True:
        kids = children.get(d, [])
        if not kids:
            return None
        pref = [c for c in kids if names.get(joints[c].name) in want]
        c = pref[0] if pref else max(kids, key=lambda k: np.linalg.norm(joints[k].offset))
        d = c
        if np.linalg.norm(rest[d] - rest[hinge]) > eps:
            return a, d


def hinge_joints(skeleton: Skeleton) -> dict[str, tuple[int, int, int]]:
    """Elbows and knees of ``skeleton``.

    Returns
    -------
    dict
        ``{"left elbow": (proximal, hinge, distal), ...}`` joint indices: the hinge is the joint
        whose rotation bends the limb (CMU ``LeftForeArm``, ASF ``lradius``, Bandai
        ``LowerArm_L``, 3dsMax ``LeftElbow``, Daz ``lForeArm``); proximal and distal are the
        nearest joints above and below it at another position (shoulder and wrist). Anatomical
        joints the skeleton lacks are absent.
    """
    names = anatomical_names(skeleton)
    out: dict[str, tuple[int, int, int]] = {}
    for i, j in enumerate(skeleton.joints):
        anat = names.get(j.name)
        if anat in HINGES and anat not in out and j.parent >= 0:
            chain = _limb_chain(skeleton, i, names)
            if chain is not None:
                out[anat] = (chain[0], i, chain[1])
    return {k: out[k] for k in HINGES if k in out}


def elevation_joints(skeleton: Skeleton) -> dict[str, tuple[int, int]]:
    """Shoulders and hips: ``{"left shoulder": (shoulder_joint, elbow_joint), ...}``.

    The bone from the first to the second joint is the upper arm (thigh); the first joint is the
    one whose rotation moves that bone (CMU ``LeftArm``, 3dsMax ``LeftShoulder``, ASF ``lhumerus``).
    """
    hinges = hinge_joints(skeleton)
    out = {}
    for anat, (prox, hinge, _) in hinges.items():
        side, limb = anat.split(" ")
        out[f"{side} {'shoulder' if limb == 'elbow' else 'hip'}"] = (prox, hinge)
    return {k: out[k] for k in ELEVATIONS if k in out}


def _positions(motion_or_positions, skeleton: Skeleton | None) -> tuple[np.ndarray, Skeleton]:
    if isinstance(motion_or_positions, Motion):
        from pipeline.kinematics import forward_kinematics

        if skeleton is not None and skeleton.names != motion_or_positions.skeleton.names:
            raise ParameterError("skeleton does not match the motion's skeleton (joint names differ)")
        return forward_kinematics(motion_or_positions), motion_or_positions.skeleton
    if skeleton is None:
        raise ParameterError("skeleton is required when positions are given")
    pos = np.asarray(motion_or_positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (skeleton.n_joints, 3):
        raise ParameterError(
            f"positions.shape={pos.shape}, must be (n_frames, {skeleton.n_joints}, 3) for this skeleton"
        )
    return pos, skeleton


def flexion_angles(motion_or_positions, skeleton: Skeleton | None = None) -> dict[str, np.ndarray]:
    """Elbow and knee flexion.

    Parameters
    ----------
    motion_or_positions : Motion or ndarray [shape=(n_frames, n_joints, 3)]
        A motion (forward kinematics is run) or joint positions from :mod:`pipeline.kinematics`.
    skeleton : Skeleton
        Required with positions; optional with a motion.

    Returns
    -------
    dict
        ``{"left elbow": ndarray [shape=(n_frames,)], ...}`` degrees in [0, 180]:
        180 minus the angle between the two bones at the hinge, so 0 is a straight limb.
    """
    pos, sk = _positions(motion_or_positions, skeleton)
    out = {}
    for anat, (a, h, d) in hinge_joints(sk).items():
        out[anat] = angle_between(pos[:, h] - pos[:, a], pos[:, d] - pos[:, h])
    return out


def _trunk_down(pos: np.ndarray, sk: Skeleton) -> np.ndarray | None:
    ev = elevation_joints(sk)
    shoulders = [ev[k][0] for k in ("left shoulder", "right shoulder") if k in ev]
    hips = [ev[k][0] for k in ("left hip", "right hip") if k in ev]
    if not shoulders:
        return None
    top = pos[:, shoulders].mean(axis=1)
    if hips:
        bottom = pos[:, hips].mean(axis=1)
    else:
        roots = [i for i, j in enumerate(sk.joints) if j.parent < 0]
        bottom = pos[:, roots[0]]
    return bottom - top


def elevation_angles(motion_or_positions, skeleton: Skeleton | None = None) -> dict[str, np.ndarray]:
    """Shoulder and hip elevation: upper arm (thigh) angle from the trunk's down axis.

    The down axis runs from the midpoint of the two shoulder joints to the midpoint of the two hip
    joints, so it follows the trunk (a bent-over patient's arms hanging down are at ~90 degrees
    from it only if they are really raised relative to the body, not to the room).

    Returns
    -------
    dict
        ``{"left shoulder": ndarray [shape=(n_frames,)], ...}`` degrees in [0, 180]: 0 = hanging
        along the trunk, 90 = horizontal in a T-pose, 180 = straight overhead. Empty when the
        skeleton has no arms.
    """
    pos, sk = _positions(motion_or_positions, skeleton)
    down = _trunk_down(pos, sk)
    if down is None:
        return {}
    out = {}
    for anat, (a, b) in elevation_joints(sk).items():
        out[anat] = angle_between(pos[:, b] - pos[:, a], down)
    return out


def trunk_segments(skeleton: Skeleton) -> dict[str, int]:
    """The trunk segment each shoulder and hip is measured against.

    For the joint that moves the upper arm (thigh), the nearest ancestor that is not a sided
    part (collarbone, a ``LHipJoint``-style pelvis joint, an unnamed helper): the chest for an
    arm (CMU ``Spine1``, Bandai ``Chest``), the pelvis for a leg (``Hips``). So collarbone
    movement counts as shoulder movement, as a goniometer against the trunk sees it.

    Returns
    -------
    dict
        ``{"left shoulder": joint_index, ...}`` for the shoulders and hips of
        :func:`elevation_joints` that have such an ancestor.
    """
    names = anatomical_names(skeleton)
    out = {}
    for anat, (a, _) in elevation_joints(skeleton).items():
        j = skeleton.joints[a].parent
        while j >= 0:
            name = names.get(skeleton.joints[j].name)
            if isinstance(name, str) and not name.startswith(("left ", "right ")):
                out[anat] = j
                break
            j = skeleton.joints[j].parent
    return out


def joint_measures(skeleton: Skeleton) -> dict[int, tuple[str | None, str]]:
    """Which measure describes each joint: ``{joint_index: (anatomical, measure)}``.

    ``measure`` is ``"flexion"`` for elbow/knee hinge joints, ``"elevation"`` for the joint that
    moves the upper arm or thigh, ``"rotation"`` (quaternion angle) for every other joint.
    """
    names = anatomical_names(skeleton)
    hinge = {h: anat for anat, (_, h, _) in hinge_joints(skeleton).items()}
    elev = {a: anat for anat, (a, _) in elevation_joints(skeleton).items()}
    out = {}
    for i, j in enumerate(skeleton.joints):
        if i in hinge:
            out[i] = (hinge[i], "flexion")
        elif i in elev:
            out[i] = (elev[i], "elevation")
        else:
            out[i] = (names.get(j.name), "rotation")
    return out
