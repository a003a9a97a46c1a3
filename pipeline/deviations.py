"""Compare an aligned session with its template: frame deviations and range of motion.

Public API
----------
- :func:`joint_deviations` : per matched frame and joint, session minus template
  (JOINT_DEVIATIONS columns without ``session_id``/``library_version``).
- :func:`range_of_motion` : per aligned repetition and key joint, the session's range of the
  joint's measure against the template's (RANGE_OF_MOTION columns without the two ids).
- :func:`segments` : the aligned repetitions ``[(frame_start, frame_end), ...]`` of a path.
- :func:`joint_series` : each joint's measure per frame (flexion, elevation or rotation).
- :data:`DEVIATION_COLUMNS`, :data:`ROM_COLUMNS`, :data:`MEASURES`.

Inputs
------
``path[f]`` is the template frame matched to session frame ``f`` (``-1``: unmatched) and
``unsure[f]`` marks frames whose alignment confidence is below threshold; both have one entry per
session frame (time is axis 0). Joints are matched by name, so session and template may be
different files of one skeleton family.

Measures (column ``flexion_deg`` of the deviations, ``measure`` of the range of motion)
---------------------------------------------------------------------------------------
- ``"flexion"``: elbows and knees, 180 minus the angle between the two bones (0 = straight),
- ``"elevation"``: the joint that moves the upper arm / thigh, the bone's angle from the trunk's
  down axis (0 = hanging, 90 = T-pose arm, 180 = overhead),
- ``"rotation"``: every other joint, the quaternion angle (from the segment's first pose in the
  range of motion).

``flexion_deg`` holds session minus template flexion on hinge rows and session minus template
elevation on shoulder/hip rows (the ``anatomical`` column says which: ``"... shoulder"``/
``"... hip"`` are elevation), NULL elsewhere. All angles are degrees.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation

from pipeline.anatomy import (
    elevation_angles,
    elevation_joints,
    flexion_angles,
    hinge_joints,
    joint_measures,
)
from pipeline.bvh import Motion
from pipeline.errors import ParameterError
from pipeline.kinematics import forward_kinematics

__all__ = [
    "DEVIATION_COLUMNS",
    "ROM_COLUMNS",
    "MEASURES",
    "joint_deviations",
    "range_of_motion",
    "segments",
    "joint_series",
]

DEVIATION_COLUMNS = (
    "frame", "template_frame", "joint", "anatomical", "dx", "dy", "dz", "angle_deg", "flexion_deg", "unsure",
)
ROM_COLUMNS = (
    "exercise", "segment", "frame_start", "frame_end", "joint", "anatomical", "measure",
    "template_range_deg", "session_range_deg", "template_peak_deg", "session_peak_deg", "deficit_deg",
)
MEASURES = frozenset({"flexion", "elevation", "rotation"})


# ------------------------------------------------------------------------------------ validation


def _check_inputs(session: Motion, template: Motion, path, unsure) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(session, Motion) or not isinstance(template, Motion):
        raise ParameterError(
            f"session and template must be Motion, got {type(session).__name__} and {type(template).__name__}"
        )
    p = np.asarray(path)
    if p.ndim != 1 or p.shape[0] != session.n_frames:
        raise ParameterError(f"path.shape={p.shape}, must be ({session.n_frames},): one entry per session frame")
    if p.size and not np.issubdtype(p.dtype, np.integer):
        if not np.all(np.isfinite(p)) or not np.all(p == np.round(p)):
            raise ParameterError(f"path dtype {p.dtype} holds non-integer values; expected template frame indices")
    p = p.astype(np.int64)
    bad = (p < -1) | (p >= template.n_frames)
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise ParameterError(
            f"path[{f}]={p[f]} out of range, must be -1 (unmatched) or in [0, {template.n_frames - 1}]"
        )
    if unsure is None:
        u = np.zeros(session.n_frames, dtype=bool)
    else:
        u = np.asarray(unsure)
        if u.shape != (session.n_frames,):
            raise ParameterError(f"unsure.shape={u.shape}, must be ({session.n_frames},)")
        u = u.astype(bool)
    return p, u


def _body_roots(motion: Motion) -> set[int]:
    """Roots, plus a static root's only child when that child carries the translation (Bandai)."""
    sk = motion.skeleton
    out = set()
    for i, j in enumerate(sk.joints):
        if j.parent >= 0:
            continue
        out.add(i)
        kids = [k for k, c in enumerate(sk.joints) if c.parent == i]
        cols = list(range(j.channel_start, j.channel_start + len(j.channels)))
        static = not cols or np.ptp(motion.values[:, cols], axis=0).max() < 1e-9
        if static and len(kids) == 1 and sk.joints[kids[0]].has_position:
            out.add(kids[0])
    return out


def _compared_joints(session: Motion, template: Motion, joints) -> list[str]:
    s_names, t_names = session.skeleton.names, set(template.skeleton.names)
    if joints is not None:
        joints = [joints] if isinstance(joints, str) else list(joints)
        for name in joints:
            if name not in session.skeleton:
                raise ParameterError(f"joint {name!r} is not in the session's skeleton")
            if name not in t_names:
                raise ParameterError(f"joint {name!r} is not in the template's skeleton: mismatched skeletons")
        return joints
    roots = _body_roots(session)
    default = [n for i, n in enumerate(s_names) if i not in roots and session.skeleton.joints[i].has_rotation]
    shared = [n for n in default if n in t_names]
    if len(shared) < max(1, len(default) / 2):
        missing = [n for n in default if n not in t_names]
        raise ParameterError(
            f"mismatched skeletons: {len(missing)} of the session's {len(default)} rotating joints are not in "
            f"the template (e.g. {missing[:5]}); compare recordings of one skeleton family"
        )
    return shared


def _geodesic(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle of ``q2^-1 q1`` in degrees, [0, 180]; atan2 form, exact near 0 (arccos is not)."""
    shape = np.broadcast_shapes(q1.shape, q2.shape)[:-1]
    a = Rotation.from_quat(np.broadcast_to(q1, shape + (4,)).reshape(-1, 4))
    b = Rotation.from_quat(np.broadcast_to(q2, shape + (4,)).reshape(-1, 4))
    return np.degrees((b.inv() * a).magnitude()).reshape(shape)


def _wrap(deg: np.ndarray) -> np.ndarray:
    return (deg + 180.0) % 360.0 - 180.0


# ------------------------------------------------------------------------------------ measures


def joint_series(motion: Motion, *, positions: np.ndarray | None = None) -> dict[str, tuple[str | None, str, np.ndarray]]:
    """Each joint's anatomical measure per frame.

    Returns
    -------
    dict
        ``{joint_name: (anatomical, measure, values [n_frames] degrees)}`` for hinge (``"flexion"``)
        and shoulder/hip (``"elevation"``) joints. ``"rotation"`` joints are not listed here
        (their measure depends on a reference pose).
    """
    if positions is None and "joint_series" in motion._cache:
        return motion._cache["joint_series"]  # a Motion's values never change: compute FK once
    sk = motion.skeleton
    pos = forward_kinematics(motion) if positions is None else positions
    flex = flexion_angles(pos, sk)
    elev = elevation_angles(pos, sk)
    out = {}
    for anat, (_, h, _) in hinge_joints(sk).items():
        out[sk.joints[h].name] = (anat, "flexion", flex[anat])
    for anat, (a, _) in elevation_joints(sk).items():
        if anat in elev:
            out[sk.joints[a].name] = (anat, "elevation", elev[anat])
    if positions is None:
        for _, _, values in out.values():
            values.setflags(write=False)
        motion._cache["joint_series"] = out
    return out


def joint_deviations(
    session: Motion,
    template: Motion,
    path,
    *,
    unsure=None,
    joints=None,
) -> pd.DataFrame:
    """Per matched frame and joint, session minus template.

    Parameters
    ----------
    session, template : Motion
        Recordings of one skeleton family (joints matched by name).
    path : ndarray [shape=(n_frames,)], int
        Matched template frame per session frame; ``-1`` where unmatched (no rows).
    unsure : ndarray [shape=(n_frames,)], bool, optional
        Frames whose alignment is not trusted (copied to the ``unsure`` column).
    joints : sequence of str, optional
        Joint names to compare. Default: every rotating joint except the roots that the template
        also has.

    Returns
    -------
    DataFrame
        Columns :data:`DEVIATION_COLUMNS`, one row per matched frame and compared joint, frame-major.
        ``dx, dy, dz``: session minus template rotation about X, Y, Z as written, wrapped to
        [-180, 180), NaN where the joint has no such channel; ``angle_deg``: geodesic angle between
        the two local rotations; ``flexion_deg``: see the module docstring.
    """
    p, u = _check_inputs(session, template, path, unsure)
    names = _compared_joints(session, template, joints)
    s_idx = np.array([session.skeleton.index(n) for n in names], dtype=np.int64)
    t_idx = np.array([template.skeleton.index(n) for n in names], dtype=np.int64)
    frames = np.flatnonzero(p >= 0)
    tf = p[frames]
    n_f, n_j = len(frames), len(names)

    es = session.euler_xyz()[frames][:, s_idx]
    et = template.euler_xyz()[tf][:, t_idx]
    d = _wrap(es - et)
    ang = _geodesic(session.quaternions()[frames][:, s_idx], template.quaternions()[tf][:, t_idx])

    flex = np.full((n_f, n_j), np.nan)
    s_series = joint_series(session)
    t_series = joint_series(template)
    anat_by_joint = {session.skeleton.joints[i].name: a for i, (a, _) in joint_measures(session.skeleton).items()}
    for k, name in enumerate(names):
        if name in s_series and name in t_series and s_series[name][1] == t_series[name][1]:
            flex[:, k] = s_series[name][2][frames] - t_series[name][2][tf]

    return pd.DataFrame(
        {
            "frame": np.repeat(frames, n_j).astype(np.int32),
            "template_frame": np.repeat(tf, n_j).astype(np.int32),
            "joint": np.tile(np.array(names, dtype=object), n_f),
            "anatomical": np.tile(np.array([anat_by_joint.get(n) for n in names], dtype=object), n_f),
            "dx": d[..., 0].ravel(),
            "dy": d[..., 1].ravel(),
            "dz": d[..., 2].ravel(),
            "angle_deg": ang.ravel(),
            "flexion_deg": flex.ravel(),
            "unsure": np.repeat(u[frames], n_j),
        },
        columns=list(DEVIATION_COLUMNS),
    )


# ------------------------------------------------------------------------------------ range of motion


def _active_span(series: list[np.ndarray], n_frames: int, *, tol_deg: float = 5.0) -> tuple[int, int]:
    """First and last template frame where any measure is more than ``tol_deg`` from frame 0's."""
    if not series:
        return 0, n_frames - 1
    moving = np.zeros(n_frames, dtype=bool)
    for s in series:
        moving |= np.abs(s - s[0]) > tol_deg
    idx = np.flatnonzero(moving)
    if idx.size == 0:
        return 0, n_frames - 1
    return int(idx[0]), int(idx[-1])


def _odd(n: int) -> int:
    n = max(1, int(n))
    return n if n % 2 else n + 1


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist(), strict=False))


def _filled(p: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """``p`` as float with the ``missing`` frames linearly interpolated from their neighbours."""
    q = p.astype(np.float64)
    keep = ~missing
    if keep.all() or not keep.any():
        return q
    idx = np.arange(len(p))
    q[missing] = np.interp(idx[missing], idx[keep], q[keep])
    return q


def _restarts(sm: np.ndarray, back_jump: float) -> list[int]:
    """Frames where a new pass through the template starts: progress falls > ``back_jump`` below its peak."""
    cuts = []
    start = 0
    peak, at = sm[0], 0
    for f in range(1, len(sm)):
        if sm[f] >= peak:
            peak, at = sm[f], f
        elif peak - sm[f] > back_jump:
            # The cut goes where the fall crosses half the jump (the jump itself when it is sudden).
            c = at + 1 + int(np.argmax(sm[at + 1 : f + 1] < peak - back_jump / 2))
            cuts.append(c)
            start = c
            rel = int(np.argmax(sm[start : f + 1]))
            peak, at = sm[start + rel], start + rel
    return cuts


def _trim(sm: np.ndarray, s: int, e: int, tol: float, min_park: int) -> tuple[int, int] | None:
    """``[s, e]`` without its idle lead-in and tail.

    The lead-in is the longest prefix whose smoothed path stays within ``tol`` of its parked
    level (the median of the first ``min_park`` frames); it is trimmed, up to the last frame at or
    below that level (where the path leaves it), when at least ``min_park`` frames long. The tail
    likewise, up to the first frame at or above its level. ``None`` when the piece never advances.
    """
    x = sm[s : e + 1]
    if np.ptp(x) <= tol:
        return None
    k0 = min(min_park, len(x))
    lead = float(np.median(x[:k0]))
    off = np.flatnonzero(np.abs(x - lead) > tol)
    prefix = int(off[0]) if off.size else len(x)
    at = np.flatnonzero(x[:prefix] <= lead)
    k = int(at[-1]) if at.size else 0
    s2 = s + k if k >= min_park else s
    tail = float(np.median(x[len(x) - k0 :]))
    off = np.flatnonzero(np.abs(x - tail) > tol)
    suffix = int(off[-1]) + 1 if off.size else 0
    at = np.flatnonzero(x[suffix:] >= tail)
    k = suffix + int(at[0]) if at.size else len(x) - 1
    e2 = s + k if len(x) - 1 - k >= min_park else e
    return (s2, e2) if e2 > s2 else None


def segments(
    path,
    *,
    unsure=None,
    active: tuple[int, int] | None = None,
    n_template_frames: int | None = None,
    back_jump: int | None = None,
    gap_frames: int = 10,
    min_frames: int = 10,
    smooth_frames: int | None = None,
    min_cover: float = 0.3,
) -> list[tuple[int, int]]:
    """Split an alignment path into aligned repetitions.

    A repetition is one pass of the path through the template's active span ``active``: from
    the start region to the end region, or from one restart to the next. The steps:

    1. short unmatched runs, and unsure frames whose path departs from the trusted path around
       them by more than 20 % of the span (a capture glitch throws the path about), are bridged
       (linearly interpolated); the path is clipped to the active span (the template's idle
       lead-in and tail look alike, so a path walking on through them is parked) and
       median-filtered over ``smooth_frames`` frames, so glitches, brief backward steps and
       unsure frames at a hold do not matter;
    2. a new repetition starts where the smoothed path falls more than ``back_jump`` template
       frames below the highest point it reached since the last restart (a new repetition, or the
       wrap of a cyclic template); a run of at least ``gap_frames`` unmatched frames (``path < 0``)
       also ends one, and those frames belong to no segment;
    3. each piece loses its idle lead-in and tail: runs of at least ``gap_frames`` frames parked
       (within 5 % of the active span) before the path starts to advance or after it stops. The
       frame where the path leaves (reaches) the parked pose stays in the segment. A pause inside
       a repetition is not at an edge and stays in it;
    4. pieces whose smoothed path covers less than ``min_cover`` of the active span, or shorter
       than ``min_frames`` frames, are dropped (idle stretches, fragments).

    Parameters
    ----------
    path : ndarray [shape=(n_frames,)], int
        Matched template frame per session frame, -1 where unmatched.
    unsure : ndarray [shape=(n_frames,)], bool, optional
    active : (int, int), optional
        First and last template frame of the template's active span (default: the whole template).
    n_template_frames : int, optional
        Template length (default: the largest frame in ``path`` plus one).
    back_jump : int, optional
        Template frames the path must fall back to start a new repetition (default 40 % of the
        active span).
    gap_frames : int
        Shortest unmatched run that ends a segment; shortest parked lead-in/tail that is trimmed.
    min_frames : int
        Shortest kept segment, frames.
    smooth_frames : int, optional
        Median filter width, frames (made odd; default ``gap_frames``).
    min_cover : float
        Smallest fraction of the active span a kept segment's path must cover.

    Returns
    -------
    list of (frame_start, frame_end)
        Inclusive session frame ranges, in order.
    """
    p = np.asarray(path, dtype=np.int64)
    n = len(p)
    if n == 0 or p.max() < 0:
        return []
    u = np.zeros(n, dtype=bool) if unsure is None else np.asarray(unsure, dtype=bool)
    n_t = int(n_template_frames if n_template_frames is not None else p.max() + 1)
    a0, a1 = active if active is not None else (0, n_t - 1)
    span = max(1, a1 - a0 + 1)
    if back_jump is None:
        back_jump = max(2, int(0.4 * span))
    w = _odd(smooth_frames if smooth_frames is not None else gap_frames)
    tol = max(1.0, 0.05 * span)
    gap = max(1, int(gap_frames))

    unmatched = p < 0
    blocks = []  # stretches between long unmatched runs
    f0 = 0
    for r0, r1 in _runs(unmatched):
        if r1 - r0 >= gap:
            if r0 > f0:
                blocks.append((f0, r0))
            f0 = r1
    if f0 < n:
        blocks.append((f0, n))

    out: list[tuple[int, int]] = []
    for b0, b1 in blocks:
        pb, ub = p[b0:b1], u[b0:b1]
        # Unmatched frames, and unsure frames whose path departs from the trusted path around
        # them by a large fraction of the span (a glitch throws the path about), are bridged.
        missing = (pb < 0) | ub
        if missing.all():
            missing = pb < 0
        bridge = _filled(pb, missing)
        q = np.where((pb < 0) | (ub & (np.abs(pb - bridge) > 0.2 * span)), bridge, pb.astype(np.float64))
        # Progress through the active span: the template's idle lead-in and tail look alike, so a
        # path walking on through them is parked at the span's start / end.
        q = np.clip(q, a0, a1)
        sm = median_filter(q, size=w, mode="nearest") if w > 1 and len(q) > 1 else q
        bounds = [0, *_restarts(sm, back_jump), len(sm)]
        for s, e in zip(bounds[:-1], bounds[1:], strict=False):
            seg = _trim(sm, s, e - 1, tol, gap)
            if seg is None:
                continue
            s2, e2 = seg
            if e2 - s2 + 1 < min_frames or np.ptp(sm[s2 : e2 + 1]) < min_cover * (span - 1):
                continue
            out.append((b0 + s2, b0 + e2))
    return out


_SMOOTH_S = 0.3  # median filter of the path before segmentation, seconds
_MAX_SPEED_DEG_S = 720.0  # faster local joint rotation between two frames is a capture glitch


def _pose_spikes(quat: np.ndarray, motion: Motion) -> np.ndarray:
    """Frames where some non-root joint turns faster than ``_MAX_SPEED_DEG_S`` into or out of them."""
    n = quat.shape[0]
    out = np.zeros(n, dtype=bool)
    joints = [i for i, j in enumerate(motion.skeleton.joints) if j.parent >= 0 and j.has_rotation]
    if n < 2 or not joints:
        return out
    q = quat[:, joints, :]
    d = np.abs(np.sum(q[1:] * q[:-1], axis=-1)).clip(0.0, 1.0)
    step = np.degrees(2.0 * np.arccos(d)).max(axis=1) > _MAX_SPEED_DEG_S * motion.frame_time
    out[1:] |= step
    out[:-1] |= step
    return out


_EDGE_S = 0.3  # the session still moves where a key measure changes over this window ...
_EDGE_FRACTION = 0.03  # ... by more than this fraction of the template's range (at least 1 degree)


def _moving(series: list[tuple[np.ndarray, float]], corrupt: np.ndarray, frame_time: float) -> np.ndarray:
    """Frames where some key measure, median-filtered over 0.2 s, changes by more than
    ``_EDGE_FRACTION`` of its template range over ``_EDGE_S`` seconds centred on the frame;
    never on corrupt frames. ``series``: (session measure, template range) per key joint."""
    n = corrupt.shape[0]
    out = np.zeros(n, dtype=bool)
    h = max(1, int(round(_EDGE_S / frame_time / 2)))
    w = _odd(round(0.2 / frame_time))
    idx = np.arange(n)
    hi, lo = np.minimum(idx + h, n - 1), np.maximum(idx - h, 0)
    for x, t_range in series:
        xs = median_filter(np.asarray(x, dtype=np.float64), size=w, mode="nearest")
        out |= np.abs(xs[hi] - xs[lo]) > max(1.0, _EDGE_FRACTION * t_range)
    return out & ~corrupt


def _widen(segs: list[tuple[int, int]], moving: np.ndarray) -> list[tuple[int, int]]:
    """Segments grown into the idle frames around them while the session is still moving.

    The path crosses the template's idle lead-in and tail at its own pace, so the edges it gives
    can be late (start) or early (end) by a fraction of a second, and a repetition's first and
    last frames, near the rest pose, decide its range. A segment never grows into its neighbour:
    in a gap between two, the earlier one's end grows first.
    """
    out: list[tuple[int, int]] = []
    for k, (f0, f1) in enumerate(segs):
        lo = out[-1][1] + 1 if out else 0
        hi = segs[k + 1][0] - 1 if k + 1 < len(segs) else len(moving) - 1
        while f0 > lo and moving[f0 - 1]:
            f0 -= 1
        while f1 < hi and moving[f1 + 1]:
            f1 += 1
        out.append((f0, f1))
    return out


def _rotation_from(quat: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return _geodesic(quat, ref)


def range_of_motion(
    session: Motion,
    template: Motion,
    path,
    *,
    exercise: str,
    key_joints=None,
    unsure=None,
    reference: str = "covered",
    min_template_range_deg: float = 15.0,
    gap_s: float = 0.25,
    min_segment_s: float = 0.3,
) -> pd.DataFrame:
    """Range of motion per aligned repetition and key joint, session against template.

    Alignment by pose similarity hides range deficits (FINDINGS 7): a patient who bends the elbow
    to 45 degrees is matched to the template's 45-degree frame. So each aligned segment's range
    of the joint's measure is compared with the template's range over the template frames the
    segment covered (``reference="covered"``: every template frame between the smallest and the
    largest matched one, so skipped peak frames count) or over the template's whole active span
    (``reference="active"``).

    Parameters
    ----------
    session, template : Motion
    path, unsure : see :func:`joint_deviations`.
    exercise : str
        Exercise name written to every row.
    key_joints : sequence of str, optional
        Joint names. Default: joints whose measure moves more than ``min_template_range_deg`` in
        the template's active span.
    reference : {"covered", "active"}
    gap_s, min_segment_s : float
        Shortest unmatched run that cuts a segment and shortest idle lead-in/tail trimmed from
        one; shortest kept segment; seconds of the session. See :func:`segments` (the path is
        median-filtered over 0.3 s).

    Notes
    -----
    Each segment's edges are then grown into the idle frames next to it while a key measure
    is still changing (the path crosses the template's idle frames at its own pace, so it may
    mark a repetition's slow first and last frames as idle), and the session range is taken over
    all of the segment's frames except unsure frames where some joint turns faster than
    720 degrees/s (a capture glitch). Unsure frames otherwise count: a hold at the peak is often
    unsure because its frames look alike.

    Returns
    -------
    DataFrame
        Columns :data:`ROM_COLUMNS`. ``deficit_deg = template_range_deg - session_range_deg``:
        > 0 too little movement, < 0 overshoot. Peaks are the largest value of the measure.
    """
    if reference not in ("covered", "active"):
        raise ParameterError(f"reference={reference!r}, must be 'covered' or 'active'")
    if not isinstance(exercise, str) or not exercise:
        raise ParameterError(f"exercise={exercise!r}, must be a non-empty string")
    p, u = _check_inputs(session, template, path, unsure)
    candidates = _compared_joints(session, template, key_joints)
    s_series = joint_series(session)
    t_series = joint_series(template)
    t_quat = template.quaternions()
    s_quat = session.quaternions()
    s_measures = joint_measures(session.skeleton)

    def template_measure(name: str) -> tuple[str | None, str, np.ndarray]:
        if name in t_series:
            return t_series[name]
        j = template.skeleton.index(name)
        return s_measures[session.skeleton.index(name)][0], "rotation", _rotation_from(t_quat[:, j], t_quat[0, j])

    t_all = {n: template_measure(n) for n in candidates}
    active = _active_span([m[2] for m in t_all.values() if m[1] != "rotation"] or [m[2] for m in t_all.values()],
                          template.n_frames)
    if key_joints is None:
        a0, a1 = active
        keys = [n for n in candidates if np.ptp(t_all[n][2][a0 : a1 + 1]) > min_template_range_deg]
    else:
        keys = candidates
    segs = segments(
        p,
        unsure=u,
        active=active,
        n_template_frames=template.n_frames,
        gap_frames=max(1, int(round(gap_s / session.frame_time))),
        min_frames=max(2, int(round(min_segment_s / session.frame_time))),
        smooth_frames=max(1, int(round(_SMOOTH_S / session.frame_time))),
    )
    corrupt = u & _pose_spikes(s_quat, session)
    a0, a1 = active
    moving = _moving(
        [(s_series[n][2], float(np.ptp(t_all[n][2][a0 : a1 + 1])))
         for n in keys if n in s_series and s_series[n][1] == t_all[n][1]],
        corrupt,
        session.frame_time,
    )  # fmt: skip
    rows = []
    for k, ((g0, g1), (f0, f1)) in enumerate(zip(segs, _widen(segs, moving), strict=False)):
        fr = np.arange(f0, f1 + 1)
        # Every frame of the repetition counts (a hold at the peak is often unsure: its frames
        # look alike), except unsure frames caught in a capture glitch.
        sure = fr[~corrupt[fr]] if (~corrupt[fr]).any() else fr
        covered = p[g0 : g1 + 1][p[g0 : g1 + 1] >= 0]
        t0, t1 = (int(covered.min()), int(covered.max())) if reference == "covered" else active
        for name in keys:
            anat, measure, t_vals = t_all[name]
            if name in s_series and s_series[name][1] == measure:
                s_vals = s_series[name][2][sure]
                t_span = t_vals[t0 : t1 + 1]
            else:
                j_s, j_t = session.skeleton.index(name), template.skeleton.index(name)
                measure = "rotation"
                s_vals = _rotation_from(s_quat[sure, j_s], s_quat[f0, j_s])
                t_span = _rotation_from(t_quat[t0 : t1 + 1, j_t], t_quat[t0, j_t])
            t_range = float(np.ptp(t_span))
            s_range = float(np.ptp(s_vals))
            rows.append(
                {
                    "exercise": exercise,
                    "segment": k,
                    "frame_start": f0,
                    "frame_end": f1,
                    "joint": name,
                    "anatomical": anat,
                    "measure": measure,
                    "template_range_deg": t_range,
                    "session_range_deg": s_range,
                    "template_peak_deg": float(t_span.max()),
                    "session_peak_deg": float(s_vals.max()),
                    "deficit_deg": t_range - s_range,
                }
            )
    df = pd.DataFrame(rows, columns=list(ROM_COLUMNS))
    return df.astype({"segment": np.int32, "frame_start": np.int32, "frame_end": np.int32})
