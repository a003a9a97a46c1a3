"""The clinic's template library: ``<exercise>.bvh`` or ``<exercise>/*.bvh`` takes, optional sidecars.

Public API
----------
- :func:`load_library` : read a template folder into a :class:`Library`.
- :func:`library_version` : the version :func:`load_library` gives a folder, from its bytes alone.
- :class:`Library`, :class:`Template`, :class:`TemplateSettings`.
- :func:`active_span` : the frames of a recording between its idle lead-in and idle tail.

The library's ``version`` is the content hash of its template files and sidecars (what the
therapist recorded and wrote); :func:`pipeline.config.analysis_version` adds the settings and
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

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from pipeline.bvh import Motion, read_bvh
from pipeline.config import TemplateConfig
from pipeline.errors import BvhError, LibraryError
from pipeline.joints import rotating_joints
from pipeline.rotations import mean_rotation, quat_angle

__all__ = ["TemplateSettings", "Template", "Library", "load_library", "active_span"]

_KEYS = {"description", "key_joints", "joints", "weights", "state_velocity", "cyclic", "trim_idle"}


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
        if self.start == 0 and self.stop == self.motion.n_frames:
            return self.motion
        m = self.motion
        return Motion(m.skeleton, m.frame_time, m.values[self.start : self.stop], m.source, m.sha256)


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


def _read_sidecar(path: Path) -> tuple[dict, bytes]:
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode()) if path.suffix == ".toml" else json.loads(raw)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LibraryError(f"{path}: cannot parse sidecar: {exc}") from exc
    if not isinstance(data, dict):
        raise LibraryError(f"{path}: sidecar must be a table/object")
    unknown = set(data) - _KEYS
    if unknown:
        raise LibraryError(f"{path}: unknown sidecar keys {sorted(unknown)}; known keys are {sorted(_KEYS)}")
    return data, raw


def _settings(data: dict, path: Path, motion: Motion) -> TemplateSettings:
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


def _template_files(root: Path) -> list[tuple[Path, str, str]]:
    """``(file, template name, exercise)`` of every template, by name; LibraryError for a
    missing or empty folder and an exercise that is both a file and a folder of takes."""
    if not root.is_dir():
        raise LibraryError(f"{root}: template folder not found")

    def bvh(folder: Path) -> list[Path]:
        return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".bvh" and not p.name.startswith("."))

    files = [(f, f.stem, f.stem) for f in bvh(root)]
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if sub.name in {stem for _, stem, _ in files}:
            raise LibraryError(f"{root}: exercise {sub.name!r} is both {sub.name}.bvh and a folder of takes; keep one")
        files += [(f, f"{sub.name}/{f.stem}", sub.name) for f in bvh(sub)]
    files.sort(key=lambda x: x[1])  # exercises and their takes by name, files and folders alike
    if not files:
        raise LibraryError(f"{root}: no <exercise>.bvh templates (or <exercise>/*.bvh takes) found")
    return files


def _sidecar(root: Path, f: Path, name: str, exercise: str) -> Path | None:
    """The sidecar of template ``f``: its own ``.toml``/``.json``; for a take in a folder, else
    the exercise's."""
    candidates = [f.with_suffix(ext) for ext in (".toml", ".json")]
    if name != exercise:
        candidates += [root / f"{exercise}{ext}" for ext in (".toml", ".json")]
    return next((c for c in candidates if c.is_file()), None)


def _version_entry(name: str, file_sha256: str, sidecar: bytes) -> bytes:
    """One template's share of :attr:`Library.version` (both :func:`load_library` and
    :func:`library_version` hash these, in name order)."""
    return f"{name}\n{file_sha256}\n".encode() + hashlib.sha256(sidecar).digest()


def library_version(path: str | Path) -> str:
    """The :attr:`Library.version` :func:`load_library` would give ``path``, from the files'
    bytes alone: nothing is parsed or checked (a night with nothing to analyse asks only this).

    Raises
    ------
    LibraryError
        the folder is missing or holds no template (as :func:`load_library`).
    """
    from pipeline.bvh import DEFAULT_MAX_BYTES
    from pipeline.files import sha256_regular

    root = Path(path)
    h = hashlib.sha256()
    for f, name, exercise in _template_files(root):
        side = _sidecar(root, f, name, exercise)
        raw = side.read_bytes() if side is not None else b""
        digest = sha256_regular(f, max_bytes=DEFAULT_MAX_BYTES)
        h.update(_version_entry(name, digest, raw))
    return h.hexdigest()[:12]


def load_library(path: str | Path, *, max_bytes: int | None = None, config: TemplateConfig | None = None) -> Library:
    """Read every ``<exercise>.bvh`` and ``<exercise>/*.bvh`` in ``path`` as the library.

    ``config`` says how idle lead-ins and tails are trimmed (default :class:`TemplateConfig`).
    Hidden files and folders (``.name``) are ignored.

    Raises
    ------
    LibraryError
        Naming the file, for an empty folder, a bad BVH, a bad sidecar or templates of
        different skeleton families (no joint in common).
    """
    root = Path(path)
    files = _template_files(root)
    config = config or TemplateConfig()
    h = hashlib.sha256()
    templates = []
    for f, name, exercise in files:
        try:
            motion = read_bvh(f) if max_bytes is None else read_bvh(f, max_bytes=max_bytes)
        except BvhError as exc:
            raise LibraryError(f"template {exc}") from exc
        data, raw, where = {}, b"", f
        side = _sidecar(root, f, name, exercise)
        if side is not None:
            data, raw = _read_sidecar(side)
            where = side
        settings = _settings(data, where, motion)
        trim = {"threshold_deg": config.trim_threshold_deg, "margin_s": config.trim_margin_s, "rest_s": config.trim_rest_s}
        start, stop = active_span(motion, **trim) if settings.trim_idle else (0, motion.n_frames)
        templates.append(Template(name, motion, settings, start, stop, exercise))
        h.update(_version_entry(name, motion.sha256, raw))
    names = [set(t.motion.skeleton.names) for t in templates]
    if not set.intersection(*names):
        raise LibraryError(f"{root}: templates share no joint; keep one skeleton family per library")
    return Library(tuple(templates), h.hexdigest()[:12], str(root), config)

