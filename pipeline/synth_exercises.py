"""The synthetic exercise catalogue: what each exercise of the demo library moves, and how far.

Public API
----------
- :class:`Curve`, :class:`ExerciseSpec` : what an exercise moves, about which axis, how far.
- :data:`EXERCISES` : the five template exercises; :data:`EXTRA_ACTIONS` : actions with no
  template (``"arm_circles"``, ``"neck_rotation"``); :data:`REST_POSE` : the idle standing pose.
- :func:`rep_frames` : frames in one repetition of a template.
- :data:`AXES`, :data:`CURVE_SHAPES`.

The recordings themselves are :mod:`pipeline.synth`'s (the conventions of the skeleton and the
signs of each anatomical movement are there).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from pipeline.errors import ParameterError

__all__ = ["AXES", "CURVE_SHAPES", "Curve", "EXERCISES", "EXTRA_ACTIONS", "ExerciseSpec", "REST_POSE", "rep_frames"]

AXES = frozenset({"X", "Y", "Z"})
CURVE_SHAPES = frozenset({"bump", "sin", "cos"})


@dataclass(frozen=True)
class Curve:
    """One joint rotating about one of its local axes during a repetition.

    Attributes
    ----------
    joint : str
        Skeleton joint name.
    axis : {"X", "Y", "Z"}
        Local rotation axis (the joint's ``Xrotation`` / ``Yrotation`` / ``Zrotation`` channel).
    peak_deg : float
        Degrees added to the rest pose at the peak (signed; see the module's sign conventions).
    shape : {"bump", "sin", "cos"}
        ``"bump"``: 0 -> peak -> 0 with a hold; ``"sin"``/``"cos"``: ``peak * sin/cos(2 pi cycles u)``
        under the bump's envelope (circling movements).
    cycles : float
        Oscillations per repetition for ``"sin"``/``"cos"``.
    """

    joint: str
    axis: str
    peak_deg: float
    shape: str = "bump"
    cycles: float = 1.0

    def __post_init__(self) -> None:
        if self.axis not in AXES:
            raise ParameterError(f"axis={self.axis!r}, must be one of {sorted(AXES)}")
        if self.shape not in CURVE_SHAPES:
            raise ParameterError(f"shape={self.shape!r}, must be one of {sorted(CURVE_SHAPES)}")
        if not math.isfinite(self.peak_deg):
            raise ParameterError(f"peak_deg={self.peak_deg!r}, must be finite")


@dataclass(frozen=True)
class ExerciseSpec:
    """An exercise: which joints rotate about which local axis through what range per repetition.

    Attributes
    ----------
    name, description : str
    curves : tuple of Curve
    rep_s : float
        Seconds per repetition at speed 1.
    rise, hold : float
        Fractions of a repetition spent rising to the peak and holding it; the return takes
        ``1 - rise - hold``.
    key_joints : tuple of str
        Joints whose range of motion matters (written to the template sidecar).
    weights : tuple of (joint, weight) pairs
        Per-joint weights for the sidecar (unlisted joints weigh 1).
    planted : tuple of str
        Joints held fixed in the world by the root translation (the standing foot or feet).
    """

    name: str
    description: str
    curves: tuple[Curve, ...]
    rep_s: float = 4.0
    rise: float = 0.4
    hold: float = 0.2
    key_joints: tuple[str, ...] = ()
    weights: tuple[tuple[str, float], ...] = ()
    planted: tuple[str, ...] = ("LeftFoot", "RightFoot")

    def __post_init__(self) -> None:
        if not (self.rep_s > 0):
            raise ParameterError(f"rep_s={self.rep_s!r}, must be > 0 seconds")
        if not (0 < self.rise and 0 <= self.hold and self.rise + self.hold < 1):
            raise ParameterError(f"rise={self.rise!r}, hold={self.hold!r}: need rise > 0, hold >= 0, rise + hold < 1")
        if not self.curves:
            raise ParameterError(f"exercise {self.name!r} has no curves")

    def peak(self, joint: str, axis: str) -> float:
        """Summed ``peak_deg`` of the bump curves on ``joint`` about ``axis`` (0 when none)."""
        return float(sum(c.peak_deg for c in self.curves if c.joint == joint and c.axis == axis and c.shape == "bump"))


def _both(left: str, axis: str, peak: float) -> tuple[Curve, Curve]:
    """A left-side curve and its mirror image on the right (Y and Z change sign, X does not)."""
    right = left.replace("Left", "Right", 1) if left.startswith("Left") else "R" + left[1:]
    return Curve(left, axis, peak), Curve(right, axis, peak if axis == "X" else -peak)


#: Idle standing pose added under every exercise: arms hanging by the sides, elbows slightly bent.
REST_POSE: Mapping[tuple[str, str], float] = {
    ("LeftArm", "Z"): -80.0,
    ("RightArm", "Z"): 80.0,
    ("LeftForeArm", "Y"): -5.0,
    ("RightForeArm", "Y"): 5.0,
}

EXERCISES: Mapping[str, ExerciseSpec] = {
    s.name: s
    for s in (
        ExerciseSpec(
            "elbow_flexion",
            "Standing left elbow flexion: bend the left elbow from straight to about 120 degrees, hold, lower.",
            (Curve("LeftForeArm", "Y", -115.0), Curve("LeftArm", "Z", 4.0)),
            rep_s=4.0,
            key_joints=("LeftForeArm",),
            weights=(("LeftForeArm", 3.0), ("LeftArm", 1.5)),
        ),
        ExerciseSpec(
            "squat",
            "Bodyweight squat: knees to about 90 degrees, hips flexed about 80, trunk leaning slightly forward.",
            (
                *_both("LeftUpLeg", "X", -80.0),
                *_both("LeftLeg", "X", 90.0),
                *_both("LeftFoot", "X", -30.0),
                Curve("Hips", "X", 20.0),
                Curve("LowerBack", "X", 6.0),
                Curve("Spine", "X", 6.0),
            ),
            rep_s=5.0,
            key_joints=("LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg"),
            weights=(("LeftLeg", 2.0), ("RightLeg", 2.0), ("LeftUpLeg", 2.0), ("RightUpLeg", 2.0)),
        ),
        ExerciseSpec(
            "shoulder_abduction",
            "Bilateral shoulder abduction: raise both straight arms sideways to just above shoulder height, hold, lower.",
            (*_both("LeftArm", "Z", 90.0), *_both("LeftShoulder", "Z", 10.0)),
            rep_s=4.5,
            key_joints=("LeftArm", "RightArm"),
            weights=(("LeftArm", 2.0), ("RightArm", 2.0)),
        ),
        ExerciseSpec(
            "hip_abduction",
            "Standing left hip abduction: lift the straight left leg out to the side about 35 degrees, hold, lower.",
            (Curve("LeftUpLeg", "Z", 35.0), Curve("Hips", "Z", -4.0), Curve("LowerBack", "Z", 4.0)),
            rep_s=4.0,
            key_joints=("LeftUpLeg",),
            weights=(("LeftUpLeg", 3.0),),
            planted=("RightFoot",),
        ),
        ExerciseSpec(
            "trunk_side_bend",
            "Standing trunk side bend to the left, about 30 degrees through the lower back and spine, hold, return.",
            (Curve("LowerBack", "Z", -10.0), Curve("Spine", "Z", -10.0), Curve("Spine1", "Z", -10.0)),
            rep_s=5.0,
            key_joints=("LowerBack", "Spine", "Spine1"),
            weights=(("LowerBack", 2.0), ("Spine", 2.0), ("Spine1", 2.0)),
        ),
    )
}

EXTRA_ACTIONS: Mapping[str, ExerciseSpec] = {
    s.name: s
    for s in (
        ExerciseSpec(
            "arm_circles",
            "Arm circles: both arms out to the sides, three small circles, arms down.",
            (
                *_both("LeftArm", "Z", 75.0),
                Curve("LeftArm", "Z", 20.0, "sin", 3.0),
                Curve("RightArm", "Z", -20.0, "sin", 3.0),
                Curve("LeftArm", "Y", 20.0, "cos", 3.0),
                Curve("RightArm", "Y", -20.0, "cos", 3.0),
            ),
            rep_s=6.0,
            rise=0.15,
            hold=0.7,
            key_joints=("LeftArm", "RightArm"),
        ),
        ExerciseSpec(
            "neck_rotation",
            "Neck rotation: turn the head to the left about 70 degrees, hold, return.",
            (Curve("Neck1", "Y", 30.0), Curve("Head", "Y", 40.0)),
            rep_s=3.0,
            key_joints=("Neck1", "Head"),
        ),
    )
}


def _all_actions() -> dict[str, ExerciseSpec]:
    return {**EXERCISES, **EXTRA_ACTIONS}


def _spec(spec: ExerciseSpec | str) -> ExerciseSpec:
    if isinstance(spec, ExerciseSpec):
        return spec
    actions = _all_actions()
    if spec not in actions:
        raise ParameterError(f"exercise={spec!r}, must be an ExerciseSpec or one of {sorted(actions)}")
    return actions[spec]


def rep_frames(spec: ExerciseSpec | str, fps: float = 30.0) -> int:
    """Frames in one repetition of ``spec`` at speed 1 and ``fps`` (at least 2)."""
    return max(2, int(round(_spec(spec).rep_s * fps)))
