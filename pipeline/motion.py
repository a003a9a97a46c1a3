"""A motion capture recording as numbers: its joints, their hierarchy and its frames.

Public API
----------
- :class:`Joint`, :class:`Skeleton`, :class:`Motion` : the hierarchy and the frames of one
  recording (:func:`pipeline.bvh.read_bvh` parses a file into one; the lake stores them).
- :func:`check_frame_rate` : refuse a recording whose frame rate is not physical for human
  movement (``Frame Time: 10000`` parses, but no analysis of it means anything).

Conventions
-----------
- Angles are degrees, as written. A joint's rotation channels are *intrinsic* rotations applied
  in the order they are written: ``Zrotation Yrotation Xrotation`` means ``R = Rz @ Ry @ Rx``,
  which is ``scipy.spatial.transform.Rotation.from_euler("ZYX", [z, y, x], degrees=True)``
  (uppercase order string).
- Time is axis 0 of every per-frame array. Frame ``f`` is the ``f``-th row (0-based) of MOTION.
- Quaternions are scalar-last ``(x, y, z, w)``, as scipy returns them.

No file is read or written here: the analysis works on these objects alone.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pipeline.errors import BvhError
from pipeline.ids import session_id_of

__all__ = ["Joint", "Skeleton", "Motion", "check_frame_rate"]

_AXIS = {"X": 0, "Y": 1, "Z": 2}


#: Memoised results (keys of ``Motion._cache``) whose value at a frame depends on that frame
#: alone: a part of a recording (:meth:`Motion.part`) takes them from the whole, sliced.
PER_FRAME_RESULTS = ("euler_xyz", "quaternions", "world_positions")


@dataclass(frozen=True)
class Joint:
    """One ROOT or JOINT entry of the hierarchy.

    Attributes
    ----------
    name : str
    parent : int
        Index of the parent joint in :attr:`Skeleton.joints`, -1 for a root.
    offset : tuple of 3 floats
        Offset from the parent, in the file's length unit.
    channels : tuple of str
        Channel names in the order their values appear in each MOTION row.
    channel_start : int
        Column of this joint's first channel in :attr:`Motion.values`.
    end_sites : tuple of 3-tuples
        Offsets of the End Site children (usually none or one).
    """

    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    channel_start: int
    end_sites: tuple[tuple[float, float, float], ...] = ()

    @property
    def rotation_order(self) -> str:
        """Rotation axes in written order, e.g. ``"ZYX"``; ``""`` when the joint has none."""
        return "".join(c[0] for c in self.channels if c.endswith("rotation"))

    @property
    def has_position(self) -> bool:
        return any(c.endswith("position") for c in self.channels)

    @property
    def has_rotation(self) -> bool:
        return bool(self.rotation_order)

    def column(self, channel: str) -> int | None:
        """Column of ``channel`` in :attr:`Motion.values`, or ``None`` when absent."""
        try:
            return self.channel_start + self.channels.index(channel)
        except ValueError:
            return None


@dataclass(frozen=True)
class Skeleton:
    """The joints of a hierarchy, in file order (index 0 is the first ROOT)."""

    joints: tuple[Joint, ...]

    @cached_property
    def _by_name(self) -> dict[str, int]:
        return {j.name: i for i, j in enumerate(self.joints)}

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def n_channels(self) -> int:
        return sum(len(j.channels) for j in self.joints)

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def parents(self) -> np.ndarray:
        return np.array([j.parent for j in self.joints], dtype=np.int64)

    def index(self, name: str) -> int:
        """Index of the joint called ``name``; ``KeyError`` naming the known joints if absent."""
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no joint {name!r}; joints are {self.names}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    @cached_property
    def skeleton_id(self) -> str:
        """Stable id of the hierarchy: sha256 (16 hex digits) of names, parents, offsets, channels."""
        h = hashlib.sha256()
        for j in self.joints:
            off = ",".join(f"{v:.6f}" for v in j.offset)
            ends = ";".join(",".join(f"{v:.6f}" for v in e) for e in j.end_sites)
            h.update(f"{j.name}|{j.parent}|{off}|{' '.join(j.channels)}|{ends}\n".encode())
        return h.hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class Motion:
    """A parsed BVH recording.

    Attributes
    ----------
    skeleton : Skeleton
    frame_time : float
        Seconds per frame (``Frame Time``).
    values : ndarray [shape=(n_frames, n_channels)], float64
        The MOTION block exactly as written (degrees and length units).
    source : str
        Path or label of the input.
    sha256 : str
        Hex sha256 of the file's bytes.
    """

    skeleton: Skeleton
    frame_time: float
    values: np.ndarray
    source: str = "<memory>"
    sha256: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_joints(self) -> int:
        return self.skeleton.n_joints

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def session_id(self) -> str:
        """Content id of the recording: the first 16 hex digits of its sha256."""
        return session_id_of(self.sha256)

    def part(self, start: int, stop: int) -> Motion:
        """Frames ``[start, stop)`` as a recording of its own (same skeleton, rate, source and
        sha256), sharing what the whole has already computed frame by frame
        (:data:`PER_FRAME_RESULTS`, sliced: no copy). The whole itself for the whole range."""
        if not 0 <= start < stop <= self.n_frames:
            raise ValueError(f"start={start}, stop={stop}, must satisfy 0 <= start < stop <= {self.n_frames}")
        if (start, stop) == (0, self.n_frames):
            return self
        out = Motion(self.skeleton, self.frame_time, self.values[start:stop], self.source, self.sha256)
        for key in PER_FRAME_RESULTS:
            if key in self._cache:
                out._cache[key] = self._cache[key][start:stop]
        return out

    def euler_xyz(self) -> np.ndarray:
        """Rotation angles about X, Y and Z as written.

        Returns
        -------
        angles : ndarray [shape=(n_frames, n_joints, 3)], float64, degrees
            ``angles[f, j, 0]`` is joint ``j``'s ``Xrotation`` at frame ``f`` (likewise Y, Z);
            NaN where the joint has no such channel.
        """
        if "euler_xyz" not in self._cache:
            out = np.full((self.n_frames, self.n_joints, 3), np.nan)
            for j, joint in enumerate(self.skeleton.joints):
                for k, ch in enumerate(joint.channels):
                    if ch.endswith("rotation"):
                        out[:, j, _AXIS[ch[0]]] = self.values[:, joint.channel_start + k]
            out.setflags(write=False)
            self._cache["euler_xyz"] = out
        return self._cache["euler_xyz"]

    def euler_ordered(self, joint: int) -> np.ndarray:
        """Joint ``joint``'s rotation channels in written order, ``[n_frames, len(order)]`` degrees."""
        j = self.skeleton.joints[joint]
        cols = [j.channel_start + k for k, c in enumerate(j.channels) if c.endswith("rotation")]
        return self.values[:, cols]

    def quaternions(self) -> np.ndarray:
        """Unit quaternions of every joint's local rotation.

        Returns
        -------
        quat : ndarray [shape=(n_frames, n_joints, 4)], float64
            Scalar-last ``(x, y, z, w)``; identity for joints without rotation channels.
        """
        if "quaternions" not in self._cache:
            from pipeline.rotations import euler_to_quat

            out = np.zeros((self.n_frames, self.n_joints, 4))
            out[..., 3] = 1.0
            by_order: dict[str, list[int]] = {}
            for j, joint in enumerate(self.skeleton.joints):
                if joint.rotation_order:
                    by_order.setdefault(joint.rotation_order, []).append(j)
            for order, idx in by_order.items():
                ang = np.stack([self.euler_ordered(j) for j in idx], axis=1)
                out[:, idx, :] = euler_to_quat(ang, order)
            out.setflags(write=False)
            self._cache["quaternions"] = out
        return self._cache["quaternions"]

    def positions(self, joint: int) -> np.ndarray:
        """Joint ``joint``'s position channels as ``[n_frames, 3]`` (X, Y, Z), NaN where absent."""
        j = self.skeleton.joints[joint]
        out = np.full((self.n_frames, 3), np.nan)
        for k, ch in enumerate(j.channels):
            if ch.endswith("position"):
                out[:, _AXIS[ch[0]]] = self.values[:, j.channel_start + k]
        return out


def check_frame_rate(motion: Motion, *, fps_range: tuple[float, float] | None = None) -> Motion:
    """Return ``motion`` when its frame rate is within ``fps_range`` frames per second
    (default :data:`pipeline.config.FPS_RANGE`, 1 to 1000), else raise :class:`BvhError`.

    ``Frame Time: 10000`` or ``1e300`` is valid BVH, but an analysis works at a fixed rate and
    its cost grows with the ratio of the two rates (the transition band of a 0.0001 fps
    session is 300000 states wide): such a file is refused at ingest, not analysed."""
    from pipeline.config import FPS_RANGE

    lo, hi = FPS_RANGE if fps_range is None else fps_range
    fps = motion.fps
    if not (lo <= fps <= hi):
        raise BvhError(motion.source, None, f"Frame Time: {motion.frame_time:g} s is {fps:.3g} frames per second, "
                       f"outside the physical range {lo:g} to {hi:g} fps")  # fmt: skip
    return motion
