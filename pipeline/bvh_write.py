"""Write BVH (BioVision Hierarchy) files that :func:`pipeline.bvh.read_bvh` reads back exactly.

Public API
----------
- :func:`format_bvh` : a :class:`~pipeline.motion.Motion` (or a Skeleton, values and a frame time)
  as BVH text.
- :func:`write_bvh` : the same, written to a path (atomically, mode 0o660:
  :func:`pipeline.files.write_bytes_atomic`) or to an open file.

Conventions
-----------
- Layout: ``HIERARCHY``, one ``ROOT``/``JOINT`` block per joint in file (depth-first) order,
  indented with tabs, ``End Site`` blocks after a joint's child joints, then ``MOTION``,
  ``Frames:``, ``Frame Time:`` and one row per frame (time is axis 0), values separated by single
  spaces, ``\\n`` line ends.
- Offsets and the frame time are written with the shortest decimal that reads back as the same
  float (``-0`` stays ``-0``: the skeleton id formats it as ``-0.000000``), so the skeleton (and :attr:`Skeleton.skeleton_id`) round-trips exactly. MOTION values are
  written in fixed point with ``precision`` decimals (``-0`` is written as ``0``), so a read-back
  value differs from the written one by at most ``0.5 * 10**-precision``.
- Any channel layout is accepted: any count and order of the six channel names on any joint,
  joints without channels (written ``CHANNELS 0``), several roots, several End Sites per joint.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import IO

import numpy as np

from pipeline.bvh import CHANNEL_NAMES
from pipeline.errors import ParameterError
from pipeline.files import DIR_MODE, FILE_MODE, write_bytes_atomic
from pipeline.motion import Motion, Skeleton

__all__ = ["format_bvh", "write_bvh"]

_MAX_PRECISION = 15


def _num(x: float) -> str:
    """Shortest positional decimal that reads back as exactly ``x`` (sign of zero kept)."""
    return np.format_float_positional(float(x), unique=True, trim="-")


def _preorder(skeleton: Skeleton) -> list[int]:
    """Depth-first preorder of the hierarchy (children in index order)."""
    children: dict[int, list[int]] = {}
    roots = []
    for i, j in enumerate(skeleton.joints):
        if j.parent == -1:
            roots.append(i)
        else:
            children.setdefault(j.parent, []).append(i)
    order: list[int] = []
    stack = list(reversed(roots))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children.get(i, [])))
    return order


def _validate_skeleton(skeleton: Skeleton) -> None:
    joints = skeleton.joints
    if not joints:
        raise ParameterError("skeleton has no joints")
    seen: set[str] = set()
    for i, j in enumerate(joints):
        name = j.name
        if (
            not isinstance(name, str)
            or not name
            or " ".join(name.split()) != name
            or any(c in name for c in "{}")
            or not all(" " < c <= "\xff" for c in name.replace(" ", "!"))
        ):
            raise ParameterError(
                f"joint {i} name={name!r}, must be non-empty Latin-1 text without braces or "
                "control characters, using single spaces only (the reader splits names on whitespace)"
            )
        if j.name in seen:
            raise ParameterError(f"joint name {j.name!r} repeats; joint names must be unique")
        seen.add(j.name)
        if not (j.parent == -1 or 0 <= j.parent < i):
            raise ParameterError(
                f"joint {j.name!r} parent={j.parent}, must be -1 (a root) or the index of an earlier joint"
            )
        if i == 0 and j.parent != -1:
            raise ParameterError(f"joint 0 ({j.name!r}) parent={j.parent}, the first joint must be a root")
        bad = [c for c in j.channels if c not in CHANNEL_NAMES]
        if bad:
            raise ParameterError(f"joint {j.name!r} channels {bad!r}, must be among {sorted(CHANNEL_NAMES)}")
        if len(set(j.channels)) != len(j.channels):
            raise ParameterError(f"joint {j.name!r} channels {j.channels!r} repeat a channel")
        for vec in (j.offset, *j.end_sites):
            arr = np.asarray(vec, dtype=np.float64)
            if arr.shape != (3,) or not np.isfinite(arr).all():
                raise ParameterError(f"joint {j.name!r} offset/end site {vec!r}, must be 3 finite numbers")
    order = _preorder(skeleton)
    if order != list(range(len(joints))):
        raise ParameterError(
            "joints are not in depth-first file order (each joint's subtree must directly follow it); "
            f"expected order {[joints[i].name for i in order]}"
        )


def _columns(skeleton: Skeleton) -> np.ndarray:
    """Columns of ``values`` in the order they are written (joint order, channel order)."""
    cols = [j.channel_start + k for j in skeleton.joints for k in range(len(j.channels))]
    return np.asarray(cols, dtype=np.int64)


def _hierarchy(skeleton: Skeleton) -> list[str]:
    joints = skeleton.joints
    children: dict[int, list[int]] = {}
    for i, j in enumerate(joints):
        if j.parent != -1:
            children.setdefault(j.parent, []).append(i)
    lines = ["HIERARCHY"]
    # Iterative walk: ("open", i, depth) writes the header, ("close", i, depth) the End Sites and "}".
    stack: list[tuple[str, int, int]] = []
    for i in reversed([i for i, j in enumerate(joints) if j.parent == -1]):
        stack.append(("open", i, 0))
    while stack:
        kind, i, depth = stack.pop()
        j = joints[i]
        ind = "\t" * depth
        if kind == "open":
            lines.append(f"{ind}{'ROOT' if j.parent == -1 else 'JOINT'} {j.name}")
            lines.append(f"{ind}{{")
            lines.append(f"{ind}\tOFFSET " + " ".join(_num(v) for v in j.offset))
            lines.append(f"{ind}\tCHANNELS {len(j.channels)}" + "".join(f" {c}" for c in j.channels))
            stack.append(("close", i, depth))
            for c in reversed(children.get(i, [])):
                stack.append(("open", c, depth + 1))
        else:
            for end in j.end_sites:
                lines.append(f"{ind}\tEnd Site")
                lines.append(f"{ind}\t{{")
                lines.append(f"{ind}\t\tOFFSET " + " ".join(_num(v) for v in end))
                lines.append(f"{ind}\t}}")
            lines.append(f"{ind}}}")
    return lines


def _resolve(
    motion: Motion | Skeleton, values: np.ndarray | None, frame_time: float | None
) -> tuple[Skeleton, np.ndarray, float]:
    if isinstance(motion, Motion):
        if values is not None or frame_time is not None:
            raise ParameterError("values/frame_time are given with a Motion; pass a Skeleton instead")
        return motion.skeleton, np.asarray(motion.values, dtype=np.float64), float(motion.frame_time)
    if isinstance(motion, Skeleton):
        if values is None or frame_time is None:
            raise ParameterError("with a Skeleton, values and frame_time are required")
        return motion, np.asarray(values, dtype=np.float64), float(frame_time)
    raise ParameterError(f"motion={type(motion).__name__}, must be a Motion or a Skeleton")


def format_bvh(
    motion: Motion | Skeleton,
    *,
    values: np.ndarray | None = None,
    frame_time: float | None = None,
    precision: int = 6,
) -> str:
    """Format a recording as BVH text.

    Parameters
    ----------
    motion : Motion or Skeleton
        The recording; with a Skeleton, ``values`` and ``frame_time`` are required.
    values : ndarray [shape=(n_frames, n_channels)], optional
        MOTION rows (degrees and length units), columns laid out by each joint's
        ``channel_start``; only with a Skeleton.
    frame_time : float, optional
        Seconds per frame, > 0; only with a Skeleton.
    precision : int
        Decimals written for each MOTION value, 0 to 15.

    Returns
    -------
    text : str

    Raises
    ------
    ParameterError
        For a skeleton that BVH cannot express as given (joints not in depth-first order,
        duplicate or unwritable names, unknown channels), values of the wrong shape or not
        finite, no frames, or a bad frame time or precision.
    """
    skeleton, vals, ft = _resolve(motion, values, frame_time)
    if isinstance(precision, bool) or not isinstance(precision, (int, np.integer)) or not (
        0 <= precision <= _MAX_PRECISION
    ):
        raise ParameterError(f"precision={precision!r}, must be an integer in [0, {_MAX_PRECISION}]")
    _validate_skeleton(skeleton)
    n_ch = skeleton.n_channels
    if n_ch == 0:
        raise ParameterError("the skeleton has no channels; BVH needs at least one")
    if vals.ndim != 2 or vals.shape[1] != n_ch:
        raise ParameterError(f"values.shape={vals.shape}, must be (n_frames, {n_ch})")
    if vals.shape[0] == 0:
        raise ParameterError("values has 0 frames; BVH needs at least one")
    if not np.isfinite(vals).all():
        bad = np.argwhere(~np.isfinite(vals))[0]
        raise ParameterError(f"values[{bad[0]}, {bad[1]}]={float(vals[bad[0], bad[1]])!r}, must be finite")
    if not (np.isfinite(ft) and ft > 0):
        raise ParameterError(f"frame_time={ft!r}, must be > 0 seconds")
    cols = _columns(skeleton)
    if sorted(cols.tolist()) != list(range(n_ch)):
        raise ParameterError("joint channel_start values do not tile the value columns exactly once")
    ordered = vals[:, cols]
    # Round first and add 0.0 so that tiny negatives are written as 0, not -0.
    ordered = np.round(ordered, precision) + 0.0
    row = " ".join([f"%.{precision}f"] * n_ch) + "\n"
    body = (row * ordered.shape[0]) % tuple(ordered.ravel().tolist())
    head = _hierarchy(skeleton)
    head += ["MOTION", f"Frames: {ordered.shape[0]}", f"Frame Time: {_num(ft)}"]
    return "\n".join(head) + "\n" + body


def write_bvh(
    motion: Motion | Skeleton,
    path_or_file: str | os.PathLike | IO,
    *,
    values: np.ndarray | None = None,
    frame_time: float | None = None,
    precision: int = 6,
    file_mode: int = FILE_MODE,
    dir_mode: int = DIR_MODE,
) -> Path | None:
    """Write a recording as a BVH file.

    Parameters
    ----------
    motion : Motion or Skeleton
        As for :func:`format_bvh`.
    path_or_file : path or open file
        A path is written atomically: the text goes to a temporary file in the same folder which
        is then renamed into place, so a crash leaves either the old file or the new one. An open
        file (text or binary) is written to at its position and not closed.
    values, frame_time, precision
        As for :func:`format_bvh`.
    file_mode, dir_mode : int
        Permission bits of a written path and of the missing folders created for it: owner and
        group only by default (recordings are patient data), whatever the umask.

    Returns
    -------
    path : Path or None
        The path written, ``None`` for an open file.
    """
    text = format_bvh(motion, values=values, frame_time=frame_time, precision=precision)
    if hasattr(path_or_file, "write"):
        f = path_or_file
        if isinstance(f, io.TextIOBase):
            f.write(text)
        else:
            f.write(text.encode("latin-1"))
        return None
    path = Path(path_or_file)
    write_bytes_atomic(path, text.encode("latin-1"), file_mode=file_mode, dir_mode=dir_mode)
    return path
