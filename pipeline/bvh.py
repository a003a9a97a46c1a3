"""Read BVH (BioVision Hierarchy) motion capture files exactly.

Public API
----------
- :func:`read_bvh` : parse a file (path or bytes) into a :class:`Motion`.
- :class:`Joint`, :class:`Skeleton`, :class:`Motion` : the parsed hierarchy and its frames.
- :data:`CHANNEL_NAMES` : the six channel names BVH knows.
- :func:`check_frame_rate` : refuse a recording whose frame rate is not physical for human
  movement (``Frame Time: 10000`` parses, but no analysis of it means anything).
- :data:`DEFAULT_MAX_BYTES` : files larger than this are refused (counted while reading).

Conventions
-----------
- Angles are degrees, as written. A joint's rotation channels are *intrinsic* rotations applied
  in the order they are written: ``Zrotation Yrotation Xrotation`` means ``R = Rz @ Ry @ Rx``,
  which is ``scipy.spatial.transform.Rotation.from_euler("ZYX", [z, y, x], degrees=True)``
  (uppercase order string).
- Time is axis 0 of every per-frame array. Frame ``f`` is the ``f``-th row (0-based) of MOTION.
- Quaternions are scalar-last ``(x, y, z, w)``, as scipy returns them.

The whole HIERARCHY grammar is accepted: several ROOTs, JOINT and End Site at any depth (parsed
iteratively, so depth is not limited by Python's recursion), CHANNELS with any count and order on
any joint, tabs or runs of spaces, CRLF/CR/LF line ends, numbers with or without a leading zero
and in scientific notation. Joint names must be unique: recordings are compared joint by joint by
name, so a duplicate would silently compare the wrong joints; a duplicate raises :class:`BvhError`.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from pipeline.errors import BvhError, InputFileError

__all__ = [
    "CHANNEL_NAMES",
    "DEFAULT_MAX_BYTES",
    "Joint",
    "Skeleton",
    "Motion",
    "check_frame_rate",
    "read_bvh",
]

CHANNEL_NAMES = frozenset(
    {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}
)
_CANONICAL = {name.lower(): name for name in CHANNEL_NAMES}
DEFAULT_MAX_BYTES = 512 * 1024 * 1024
_AXIS = {"X": 0, "Y": 1, "Z": 2}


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
        return self.sha256[:16]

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


# --------------------------------------------------------------------------- parsing


_TOKEN = re.compile(r"\S+")
_FLOAT = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _number(tok: str, path: str, line: int, what: str) -> float:
    if not _FLOAT.match(tok):
        raise BvhError(path, line, f"{what}: {tok!r} is not a number")
    return float(tok)


def _tokens(header: str) -> list[tuple[str, int]]:
    out = []
    for lineno, text in enumerate(header.split("\n"), start=1):
        for m in _TOKEN.finditer(text):
            out.append((m.group(0), lineno))
    return out


def _parse_hierarchy(header: str, path: str) -> tuple[Skeleton, int]:
    """Parse HIERARCHY ... up to MOTION; returns the skeleton and the line of MOTION."""
    toks = _tokens(header)
    if not toks:
        raise BvhError(path, 1, "empty file: expected 'HIERARCHY'")
    if toks[0][0].upper() != "HIERARCHY":
        raise BvhError(path, toks[0][1], f"expected 'HIERARCHY', found {toks[0][0][:40]!r}: not a BVH file")
    joints: list[dict] = []
    names: dict[str, int] = {}
    # Stack of open blocks: ("joint", index, open_line) or ("end", parent_index, open_line).
    stack: list[tuple[str, int, int]] = []
    pending: tuple[str, int, int] | None = None  # a block header waiting for its "{"
    n_channels = 0
    i = 1
    n = len(toks)

    def current_joint(line: int) -> int:
        if not stack or stack[-1][0] != "joint":
            raise BvhError(path, line, "OFFSET/CHANNELS outside a JOINT block")
        return stack[-1][1]

    while i < n:
        tok, line = toks[i]
        up = tok.upper()
        if pending is not None and tok != "{":
            raise BvhError(path, line, f"expected '{{' after {pending[0]} on line {pending[2]}, found {tok!r}")
        if up in ("ROOT", "JOINT"):
            if up == "ROOT" and stack:
                raise BvhError(path, line, "ROOT inside another block")
            if up == "JOINT" and not stack:
                raise BvhError(path, line, "JOINT outside any ROOT block (unbalanced braces?)")
            if up == "JOINT" and stack[-1][0] != "joint":
                raise BvhError(path, line, "JOINT inside an End Site block")
            name_parts = []
            i += 1
            while i < n and toks[i][1] == line and toks[i][0] != "{":
                name_parts.append(toks[i][0])
                i += 1
            if not name_parts:
                raise BvhError(path, line, f"{up} without a name")
            name = " ".join(name_parts)
            if name in names:
                first = joints[names[name]]["line"]
                raise BvhError(path, line, f"duplicate joint name {name!r} (first defined on line {first}); joint names must be unique")
            parent = stack[-1][1] if stack else -1
            names[name] = len(joints)
            joints.append(dict(name=name, parent=parent, offset=None, channels=None, line=line, ends=[]))
            pending = ("joint", len(joints) - 1, line)
            continue
        if up == "END":
            if i + 1 >= n or toks[i + 1][0].upper() != "SITE":
                raise BvhError(path, line, "expected 'End Site'")
            if not stack or stack[-1][0] != "joint":
                raise BvhError(path, line, "End Site outside a JOINT block")
            pending = ("end", stack[-1][1], line)
            i += 2
            continue
        if tok == "{":
            if pending is None:
                raise BvhError(path, line, "'{' without ROOT, JOINT or End Site before it")
            stack.append(pending)
            pending = None
            i += 1
            continue
        if tok == "}":
            if not stack:
                raise BvhError(path, line, "unbalanced braces: '}' closes nothing")
            kind, idx, open_line = stack.pop()
            if kind == "joint":
                j = joints[idx]
                if j["offset"] is None:
                    raise BvhError(path, j["line"], f"joint {j['name']!r} has no OFFSET")
                if j["channels"] is None:
                    j["channels"] = ()
                    j["start"] = n_channels
            elif kind == "end" and joints[idx]["ends"] and joints[idx]["ends"][-1] is None:
                raise BvhError(path, open_line, "End Site has no OFFSET")
            i += 1
            continue
        if up == "OFFSET":
            vals = []
            for k in range(3):
                if i + 1 + k >= n:
                    raise BvhError(path, line, "OFFSET needs 3 numbers")
                vals.append(_number(toks[i + 1 + k][0], path, toks[i + 1 + k][1], "OFFSET"))
            if stack and stack[-1][0] == "end":
                joints[stack[-1][1]]["ends"].append(tuple(vals))
            else:
                j = joints[current_joint(line)]
                if j["offset"] is not None:
                    raise BvhError(path, line, f"second OFFSET in joint {j['name']!r}")
                j["offset"] = tuple(vals)
            i += 4
            continue
        if up == "CHANNELS":
            j = joints[current_joint(line)]
            if j["channels"] is not None:
                raise BvhError(path, line, f"second CHANNELS in joint {j['name']!r}")
            if i + 1 >= n:
                raise BvhError(path, line, "CHANNELS without a count")
            count_tok = toks[i + 1][0]
            if not count_tok.isdigit():
                raise BvhError(path, line, f"CHANNELS count {count_tok!r} is not a non-negative integer")
            count = int(count_tok)
            chans = []
            k = i + 2
            while k < n and toks[k][1] == line and toks[k][0].lower() in _CANONICAL:
                chans.append(_CANONICAL[toks[k][0].lower()])
                k += 1
            # Channel names may continue on following lines while the count is not reached.
            while len(chans) < count and k < n and toks[k][0].lower() in _CANONICAL:
                chans.append(_CANONICAL[toks[k][0].lower()])
                k += 1
            if k < n and toks[k][1] == line and toks[k][0] not in ("{", "}"):
                bad = toks[k][0]
                if len(chans) >= count and bad.lower() not in _CANONICAL:
                    raise BvhError(path, line, f"unknown channel name {bad!r}; expected one of {sorted(CHANNEL_NAMES)}")
                raise BvhError(path, line, f"unknown channel name {bad!r}; expected one of {sorted(CHANNEL_NAMES)}")
            if len(chans) != count:
                raise BvhError(path, line, f"CHANNELS declares {count} channels but names {len(chans)}")
            if len(set(chans)) != len(chans):
                raise BvhError(path, line, f"CHANNELS repeats a channel: {' '.join(chans)}")
            rot = "".join(c[0] for c in chans if c.endswith("rotation"))
            j["channels"] = tuple(chans)
            j["start"] = n_channels
            j["rot"] = rot
            n_channels += count
            i = k
            continue
        if up == "MOTION":
            break
        raise BvhError(path, line, f"unexpected {tok[:40]!r} in HIERARCHY")
    else:
        last = toks[-1][1]
        if stack:
            raise BvhError(path, last, f"unbalanced braces: {len(stack)} block(s) still open at end of file (opened on line {stack[-1][2]})")
        raise BvhError(path, last, "no MOTION section")
    motion_line = toks[i][1]
    if pending is not None:
        raise BvhError(path, pending[2], "block header without '{'")
    if stack:
        raise BvhError(path, motion_line, f"unbalanced braces: {len(stack)} block(s) still open at MOTION (innermost opened on line {stack[-1][2]})")
    if not joints:
        raise BvhError(path, motion_line, "HIERARCHY defines no ROOT")
    if n_channels == 0:
        raise BvhError(path, motion_line, "the skeleton has no channels")
    built = tuple(
        Joint(
            name=j["name"],
            parent=j["parent"],
            offset=j["offset"],
            channels=j["channels"],
            channel_start=j["start"],
            end_sites=tuple(j["ends"]),
        )
        for j in joints
    )
    return Skeleton(built), motion_line


def _motion_header(lines: list[bytes], first_line: int, path: str) -> tuple[int, float, int, int]:
    """Read 'Frames:' and 'Frame Time:'; returns (declared frames, frame time, lines used, Frames line)."""
    used = 0
    found: dict[str, tuple[str, int]] = {}
    k = 0
    while k < len(lines) and len(found) < 2:
        raw = lines[k].decode("latin-1").strip()
        lineno = first_line + k
        k += 1
        if not raw:
            continue
        low = raw.lower()
        if low.startswith("frames"):
            found["frames"] = (raw[len("frames"):].lstrip(" \t:").strip(), lineno)
        elif low.startswith("frame time"):
            found["time"] = (raw[len("frame time"):].lstrip(" \t:").strip(), lineno)
        else:
            missing = "Frames:" if "frames" not in found else "Frame Time:"
            raise BvhError(path, lineno, f"expected {missing!r} after MOTION, found {raw[:40]!r}")
    used = k
    if "frames" not in found:
        raise BvhError(path, first_line, "MOTION without a 'Frames:' line")
    if "time" not in found:
        raise BvhError(path, found["frames"][1], "MOTION without a 'Frame Time:' line")
    ftok, fline = found["frames"]
    if not re.fullmatch(r"[+-]?\d+", ftok):
        raise BvhError(path, fline, f"Frames: {ftok!r} is not an integer")
    n_declared = int(ftok)
    if n_declared <= 0:
        raise BvhError(path, fline, f"Frames: {n_declared}, must be > 0")
    ttok, tline = found["time"]
    frame_time = _number(ttok, path, tline, "Frame Time")
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise BvhError(path, tline, f"Frame Time: {ttok}, must be > 0 seconds")
    return n_declared, frame_time, used, fline


def _locate_row_problem(block: bytes, first_line: int, n_channels: int, path: str) -> BvhError:
    """Slow exact scan used only when the vectorised read failed: find the first bad row."""
    for k, raw in enumerate(block.split(b"\n")):
        toks = raw.split()
        if not toks:
            continue
        lineno = first_line + k
        if len(toks) != n_channels:
            return BvhError(path, lineno, f"row has {len(toks)} values, expected {n_channels} (one per channel)")
        for c, t in enumerate(toks):
            try:
                v = float(t)
            except ValueError:
                return BvhError(path, lineno, f"value {c + 1} {t.decode('latin-1')[:40]!r} is not a number")
            if not np.isfinite(v):
                return BvhError(path, lineno, f"value {c + 1} is {t.decode('latin-1')!r}, must be finite")
    return BvhError(path, first_line, "MOTION data could not be read")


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


def read_bvh(
    source: str | os.PathLike | bytes,
    *,
    label: str | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> Motion:
    """Parse a BVH file.

    Parameters
    ----------
    source : path or bytes
        A file path, or the file's bytes.
    label : str, optional
        Name used in errors and as :attr:`Motion.source` (defaults to the path, or ``"<memory>"``).
    max_bytes : int
        Files larger than this are refused (counted while reading: no more than
        ``max_bytes + 1`` bytes are read). Only regular files are read: a FIFO or a device is
        refused without blocking.

    Returns
    -------
    Motion

    Raises
    ------
    BvhError
        Naming the file, the line and the problem, for any malformed input.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        path = label or "<memory>"
        if len(data) > max_bytes:
            raise BvhError(path, None, f"{len(data)} bytes exceeds the size limit of {max_bytes} bytes")
    else:
        from pipeline.files import read_regular

        p = Path(source)
        path = label or str(p)
        try:
            data = read_regular(p, max_bytes=max_bytes)  # regular files only, limit while reading
        except InputFileError as exc:
            raise BvhError(path, None, str(exc).removeprefix(f"{p}: ")) from None
    return _parse(data, path)


def _parse(data: bytes, path: str) -> Motion:
    from pipeline._numparse import BAD_ROW, OK, Sha256, parse_rows

    if not data or data.isspace():  # same as ``not data.strip()``, without the copy
        raise BvhError(path, 1, "empty file: expected 'HIERARCHY'")
    if b"\x00" in data[:65536]:
        raise BvhError(path, None, "binary file (NUL bytes): not a BVH text file")
    # Hashed on a helper thread for large files: hashlib and the MOTION kernel release the GIL.
    hasher = Sha256(data)
    try:
        if data.startswith(b"\xef\xbb\xbf"):
            data = data[3:]

        def lf(raw: bytes) -> bytes:  # CRLF and lone CR to LF
            return raw.replace(b"\r\n", b"\n").replace(b"\r", b"\n") if b"\r" in raw else raw

        # The large MOTION block is not normalised (a copy): lines are found with CRLF, CR and
        # LF all ending a line, which gives the same lines as normalising first would.
        line_end = re.compile(rb"\r\n|\r|\n")
        # The first line that is MOTION: at the start, or after a line end (the class-led
        # pattern is scanned much faster than a ^/lookbehind one).
        m = re.compile(rb"(?i)[ \t]*MOTION[ \t]*(?=[\r\n]|\Z)").match(data)
        if m is not None:
            m_start, m_end = m.start(), m.end()
        else:
            m = re.compile(rb"(?i)[\r\n][ \t]*MOTION[ \t]*(?=[\r\n]|\Z)").search(data)
            if m is not None:
                m_start, m_end = m.start() + 1, m.end()
        if m is None:
            # Parse the hierarchy anyway so structural errors are reported first.
            text = lf(data).decode("latin-1")
            _parse_hierarchy(text, path)
            raise BvhError(path, text.count("\n") + 1, "no MOTION section")
        header = lf(data[:m_start]).decode("latin-1")
        skeleton, _ = _parse_hierarchy(header + "\nMOTION", path)
        motion_line = header.count("\n") + 1
        # Offsets into ``data`` instead of slicing copies of the (large) rest of the file.
        t = line_end.match(data, m_end)
        rest_start = m_end + 1 if t is None else t.end()
        # Split off the (at most a few) header lines; the rest is the numeric block.
        # Same lines as ``rest.split(b"\n", 8)`` minus its last piece when there are 8 line ends.
        head_lines = []
        pos = rest_start
        for _ in range(8):
            t = line_end.search(data, pos)
            if t is None:
                head_lines.append(data[pos:])
                break
            head_lines.append(data[pos : t.start()])
            pos = t.end()
        n_declared, frame_time, used, frames_line = _motion_header(head_lines, motion_line + 1, path)
        offset = rest_start
        for _ in range(used):
            t = line_end.search(data, offset)
            offset = len(data) if t is None else t.end()
        block_start = min(offset, len(data))
        first_data_line = motion_line + 1 + used
        n_ch = skeleton.n_channels
        if re.compile(rb"\S").search(data, block_start) is None:  # ``not block.strip()``
            raise BvhError(path, first_data_line, f"Frames: {n_declared} declared but the file holds no MOTION rows")
        view = memoryview(data)[block_start:]
        values, status, _ = parse_rows(view, n_ch)
        if status == BAD_ROW:
            raise _locate_row_problem(lf(bytes(view)), first_data_line, n_ch, path)
        if status != OK:
            # Tokens the exact fast path does not take (nan, inf, other text): the general reader.
            block = lf(bytes(view))
            try:
                values = np.loadtxt(io.BytesIO(block), dtype=np.float64, ndmin=2, comments=None)
            except ValueError:
                raise _locate_row_problem(block, first_data_line, n_ch, path) from None
            if values.shape[1] != n_ch:
                raise _locate_row_problem(block, first_data_line, n_ch, path)
            if not np.isfinite(values).all():
                raise _locate_row_problem(block, first_data_line, n_ch, path)
        n_rows = values.shape[0]
        if n_rows != n_declared:
            raise BvhError(
                path,
                frames_line,
                f"Frames: {n_declared} declared but the file holds {n_rows} MOTION rows",
            )
        values.setflags(write=False)
        return Motion(skeleton=skeleton, frame_time=frame_time, values=values, source=path, sha256=hasher.hexdigest())
    finally:
        hasher.join()
