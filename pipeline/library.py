"""The clinic's template library: the therapist's recordings, one or more takes per exercise.

Public API
----------
- :class:`Library`, :class:`Template`, :class:`TemplateSettings`.
- :func:`make_template` : one take as the analysis uses it: its sidecar's settings checked,
  its idle lead-in and tail trimmed.
- :func:`make_library` : the takes of one folder as a :class:`Library`.
- :func:`active_span` : the frames of a recording between its idle lead-in and idle tail.
- :data:`SIDECAR_KEYS` : what a sidecar may hold.

Reading a template folder (its files, sidecars and content hash) is
:func:`pipeline.templates.load_library`; everything here works on parsed recordings and sidecar
values, so the analysis (and its :func:`~pipeline.versions.code_version`) never reads a file.
The library's ``version`` is the content hash of its template files and sidecars (what the
therapist recorded and wrote); :func:`pipeline.versions.analysis_version` adds the settings and
the code to it.

An exercise may have several takes (a therapist records two or three): ``<exercise>/*.bvh``
in a folder of its own; each take is a template of that exercise, recognition compares a
session with all of them, and the library version covers them all. A take uses its own
sidecar (``<exercise>/<take>.toml``) or, without one, the exercise's (``<exercise>.toml``
beside the folder).

A sidecar ``<exercise>.toml`` (or ``.json``) may hold::

    description = "Left elbow flexion, 3 repetitions"
    key_joints = ["LeftForeArm"]          # joints whose range of motion matters
    joints = ["LeftArm", "LeftForeArm"]   # compared joints (default: every rotating non-root joint)
    weights = { LeftForeArm = 3.0 }       # explicit joint weights (default: derived from motion)
    state_velocity = 1.0                  # template time per exercise time
    cyclic = false
    trim_idle = true                      # cut the therapist's idle standing before and after

Without a sidecar everything is derived: weights from how much each joint moves in the template
(:func:`pipeline.align.joint_weights`), key joints from the joints that move most, and the idle
lead-in and tail are trimmed (:func:`active_span`) so a template recorded with the therapist
standing still before and after does not attract every standing session.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pipeline.config import TemplateConfig
from pipeline.errors import LibraryError
from pipeline.joints import rotating_joints
from pipeline.motion import Motion
from pipeline.rotations import mean_rotation, quat_angle

__all__ = ["SIDECAR_KEYS", "TemplateSettings", "Template", "Library", "active_span", "make_library", "make_template"]

#: the keys a template's sidecar may hold
SIDECAR_KEYS = frozenset({"description", "key_joints", "joints", "weights", "state_velocity", "cyclic", "trim_idle"})


@dataclass(frozen=True)
class TemplateSettings:
    description: str = ""
    key_joints: tuple[str, ...] | None = None
    joints: tuple[str, ...] | None = None
    weights: dict | None = None
    state_velocity: float = 1.0
    cyclic: bool = False
    trim_idle: bool = True


@dataclass(frozen=True)
class Template:
    """One take of an exercise of the library.

    Attributes
    ----------
    name : str
        The take's name: the file stem for ``<exercise>.bvh``, ``<exercise>/<stem>`` in a folder.
    motion : Motion
        The whole recording.
    settings : TemplateSettings
    start, stop : int
        The active span ``[start, stop)`` (idle lead-in and tail trimmed when enabled).
    """

    name: str
    motion: Motion
    settings: TemplateSettings
    start: int
    stop: int
    exercise: str = ""

    def __post_init__(self) -> None:
        if not self.exercise:
            object.__setattr__(self, "exercise", self.name)

    @cached_property
    def active(self) -> Motion:
        """The active span as a Motion of its own (made once, so its caches persist)."""
        return self.motion.part(self.start, self.stop)


@dataclass(frozen=True)
class Library:
    """The templates of one folder.

    Attributes
    ----------
    templates : tuple of Template
    version : str
        12 hex digits of the sha256 over every template's name, bytes and sidecar.
    path : str
    config : TemplateConfig
        How the templates' idle lead-ins and tails were trimmed.
    names : tuple of str
        The templates' (takes') names, in order.
    exercises : tuple of str
        The exercises, in order of their first take.
    """

    templates: tuple[Template, ...]
    version: str
    path: str = ""
    config: TemplateConfig = field(default_factory=TemplateConfig)
    names: tuple[str, ...] = field(init=False)
    exercises: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(t.name for t in self.templates))
        object.__setattr__(self, "exercises", tuple(dict.fromkeys(t.exercise for t in self.templates)))

    def __getitem__(self, name: str) -> Template:
        """The template called ``name``, or the first take of the exercise ``name``."""
        for t in self.templates:
            if t.name == name:
                return t
        for t in self.templates:
            if t.exercise == name:
                return t
        raise KeyError(f"no exercise {name!r} in the library; exercises are {list(self.exercises)}")

    def takes(self, exercise: str) -> tuple[Template, ...]:
        """Every template of ``exercise``."""
        out = tuple(t for t in self.templates if t.exercise == exercise)
        if not out:
            raise KeyError(f"no exercise {exercise!r} in the library; exercises are {list(self.exercises)}")
        return out

    def __len__(self) -> int:
        return len(self.templates)


def active_span(
    motion: Motion,
    *,
    threshold_deg: float = TemplateConfig.trim_threshold_deg,
    margin_s: float = TemplateConfig.trim_margin_s,
    rest_s: float = TemplateConfig.trim_rest_s,
    smooth_s: float = 0.0,
) -> tuple[int, int]:
    """Frames ``[start, stop)`` between the idle lead-in and the idle tail of a recording.

    A frame is active when any rotating joint (body roots left out) is more than ``threshold_deg`` (geodesic)
    away from its rest pose: the pose in the middle of the first ``rest_s`` seconds (for the
    start) or the last (for the end); with ``smooth_s`` > 0 the rest pose is the mean over those
    seconds and the distance is averaged over ``smooth_s``, so capture jitter on a patient's
    session does not count as movement. The span is widened by ``margin_s`` on each side. A
    recording with no idle time is returned whole. The defaults suit templates (a therapist's
    clean recording, :class:`~pipeline.config.TemplateConfig`); recognition uses
    ``RecognitionConfig.session_activity_deg`` and ``session_activity_s`` on sessions.
    """
    from scipy.ndimage import uniform_filter1d

    sk = motion.skeleton
    joints = [sk.index(n) for n in rotating_joints(motion)]
    if not joints or motion.n_frames < 4:
        return 0, motion.n_frames
    q = motion.quaternions()[:, joints, :]
    k = max(1, int(round(rest_s * motion.fps)))
    width = max(1, int(round(smooth_s * motion.fps))) if smooth_s > 0 else 1

    def away(ref: np.ndarray) -> np.ndarray:
        ang = quat_angle(q, ref[None])
        if width > 1:
            ang = uniform_filter1d(ang, size=width, axis=0, mode="nearest")
        return ang.max(axis=1) > threshold_deg

    if smooth_s > 0:
        first = mean_rotation(q[: min(k, motion.n_frames)])
        last = mean_rotation(q[max(motion.n_frames - k, 0) :])
    else:
        first = q[min(k // 2, motion.n_frames - 1)]
        last = q[max(motion.n_frames - 1 - k // 2, 0)]
    a_start, a_end = np.flatnonzero(away(first)), np.flatnonzero(away(last))
    if len(a_start) == 0 or len(a_end) == 0:
        return 0, motion.n_frames
    margin = int(round(margin_s * motion.fps))
    start = max(0, int(a_start[0]) - margin)
    stop = min(motion.n_frames, int(a_end[-1]) + 1 + margin)
    if stop - start < max(8, motion.n_frames // 10):
        return 0, motion.n_frames
    return start, stop


def _settings(data: dict, path: str, motion: Motion) -> TemplateSettings:
    unknown = set(data) - SIDECAR_KEYS
    if unknown:
        raise LibraryError(f"{path}: unknown sidecar keys {sorted(unknown)}; known keys are {sorted(SIDECAR_KEYS)}")
    def joints(key):
        v = data.get(key)
        if v is None:
            return None
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise LibraryError(f"{path}: {key} must be a list of joint names")
        missing = [x for x in v if x not in motion.skeleton]
        if missing:
            raise LibraryError(f"{path}: {key} names joints not in the template: {missing}")
        return tuple(v)

    weights = data.get("weights")
    if weights is not None:
        if not isinstance(weights, dict) or not all(isinstance(v, (int, float)) and v >= 0 for v in weights.values()):
            raise LibraryError(f"{path}: weights must map joint names to numbers >= 0")
        missing = [x for x in weights if x not in motion.skeleton]
        if missing:
            raise LibraryError(f"{path}: weights name joints not in the template: {missing}")
        sk = motion.skeleton
        fixed = [x for x in weights if sk.joints[sk.index(x)].parent < 0 or not sk.joints[sk.index(x)].has_rotation]
        if fixed:
            raise LibraryError(f"{path}: weights name joints that are never compared (roots or joints without rotation channels): {fixed}")
    chosen = joints("joints")
    if weights is not None and chosen is not None and set(weights) - set(chosen):
        raise LibraryError(f"{path}: weights name joints outside 'joints': {sorted(set(weights) - set(chosen))}")
    sv = data.get("state_velocity", 1.0)
    if isinstance(sv, bool) or not isinstance(sv, (int, float)) or not 0 < sv <= 100:
        raise LibraryError(f"{path}: state_velocity={sv!r}, must be a number in (0, 100]")
    for key in ("cyclic", "trim_idle"):
        if key in data and not isinstance(data[key], bool):
            raise LibraryError(f"{path}: {key}={data[key]!r}, must be true or false (not a string or number)")
    if "description" in data and not isinstance(data["description"], str):
        raise LibraryError(f"{path}: description={data['description']!r}, must be a string")
    return TemplateSettings(
        description=str(data.get("description", "")),
        key_joints=joints("key_joints"),
        joints=chosen,
        weights=dict(weights) if weights is not None else None,
        state_velocity=float(sv),
        cyclic=data.get("cyclic", False),
        trim_idle=data.get("trim_idle", True),
    )


def make_template(name: str, exercise: str, motion: Motion, sidecar: dict, *, where: str = "",
                  config: TemplateConfig | None = None) -> Template:  # fmt: skip
    """One take as the analysis uses it.

    Parameters
    ----------
    name, exercise : str
        the take's name (``<exercise>`` or ``<exercise>/<take>``) and its exercise.
    motion : Motion
        the take's recording.
    sidecar : dict
        the values of its sidecar (``{}`` without one): :data:`SIDECAR_KEYS`, checked here.
    where : str
        what errors name (the sidecar's path, else the recording's).
    config : TemplateConfig, optional
        how an idle lead-in and tail are trimmed (:func:`active_span`).

    Raises
    ------
    LibraryError
        a sidecar value that does not fit the take (an unknown key, a joint it lacks, ...).
    """
    config = config or TemplateConfig()
    settings = _settings(sidecar, where or motion.source, motion)
    trim = {"threshold_deg": config.trim_threshold_deg, "margin_s": config.trim_margin_s, "rest_s": config.trim_rest_s}
    start, stop = active_span(motion, **trim) if settings.trim_idle else (0, motion.n_frames)
    return Template(name, motion, settings, start, stop, exercise)


def make_library(templates, version: str, *, path: str = "", config: TemplateConfig | None = None) -> Library:
    """The takes of one folder as a :class:`Library`; :class:`LibraryError` when they share no
    joint (one skeleton family per library)."""
    templates = tuple(templates)
    names = [set(t.motion.skeleton.names) for t in templates]
    if not names or not set.intersection(*names):
        raise LibraryError(f"{path}: templates share no joint; keep one skeleton family per library")
    return Library(templates, version, path, config or TemplateConfig())
