"""Read BVH (BioVision Hierarchy) motion capture files exactly.

Public API
----------
- :func:`read_bvh` : parse a file (path or bytes) into a :class:`~pipeline.motion.Motion`
  (the recording's data model, :mod:`pipeline.motion`, with :class:`~pipeline.motion.Joint`
  and :class:`~pipeline.motion.Skeleton`).
- :data:`CHANNEL_NAMES` : the six channel names BVH knows.
- :data:`DEFAULT_MAX_BYTES` : files larger than this are refused (counted while reading).

The values are kept exactly as written (the conventions they follow: :mod:`pipeline.motion`).
The whole HIERARCHY grammar is accepted: several ROOTs, JOINT and End Site at any depth (parsed
iteratively, so depth is not limited by Python's recursion), CHANNELS with any count and order on
any joint, tabs or runs of spaces, CRLF/CR/LF line ends, numbers with or without a leading zero
and in scientific notation. Joint names must be unique: recordings are compared joint by joint by
name, so a duplicate would silently compare the wrong joints; a duplicate raises :class:`BvhError`.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

from pipeline.errors import BvhError, InputFileError
from pipeline.motion import Joint, Motion, Skeleton

__all__ = ["CHANNEL_NAMES", "DEFAULT_MAX_BYTES", "read_bvh"]

CHANNEL_NAMES = frozenset(
    {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}
)
_CANONICAL = {name.lower(): name for name in CHANNEL_NAMES}
DEFAULT_MAX_BYTES = 512 * 1024 * 1024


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
