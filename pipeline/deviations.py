"""Compare an aligned session with its template: frame deviations and range of motion.

Public API
----------
- :func:`joint_deviations` : per matched frame and joint, session minus template
  (JOINT_DEVIATIONS columns without ``session_id``/``analysis_version``).
- :func:`range_of_motion` : per aligned repetition and key joint, the session's range of the
  joint's measure against the template's (RANGE_OF_MOTION columns without the two ids).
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

from pipeline.anatomy import (
    elevation_angles,
    elevation_joints,
    flexion_angles,
    hinge_joints,
    joint_measures,
)
from pipeline.bvh import Motion
from pipeline.config import CompareConfig
from pipeline.errors import ParameterError
from pipeline.joints import compared_joints, rotating_joints
from pipeline.kinematics import forward_kinematics
from pipeline.repetitions import _odd, repetitions
from pipeline.rotations import quat_angle

__all__ = [
    "DEVIATION_COLUMNS",
    "ROM_COLUMNS",
    "MEASURES",
    "joint_deviations",
    "range_of_motion",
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


def _compared_joints(session: Motion, template: Motion, joints) -> list[str]:
    return list(compared_joints(session, template, joints=joints, roles=("session", "template")))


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
    ang = quat_angle(session.quaternions()[frames][:, s_idx], template.quaternions()[tf][:, t_idx])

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


def _pose_spikes(quat: np.ndarray, motion: Motion, max_speed_deg_s: float) -> np.ndarray:
    """Frames where some rotating joint turns faster than ``max_speed_deg_s`` into or out of them."""
    n = quat.shape[0]
    out = np.zeros(n, dtype=bool)
    joints = [motion.skeleton.index(j) for j in rotating_joints(motion)]
    if n < 2 or not joints:
        return out
    q = quat[:, joints, :]
    step = quat_angle(q[1:], q[:-1]).max(axis=1) > max_speed_deg_s * motion.frame_time
    out[1:] |= step
    out[:-1] |= step
    return out


def _moving(series: list[tuple[np.ndarray, float]], corrupt: np.ndarray, frame_time: float, config: CompareConfig) -> np.ndarray:
    """Frames where some key measure, median-filtered over 0.2 s, changes by more than
    ``config.edge_fraction`` of its template range over ``config.edge_s`` seconds centred on the
    frame; never on corrupt frames. ``series``: (session measure, template range) per key joint."""
    n = corrupt.shape[0]
    out = np.zeros(n, dtype=bool)
    h = max(1, int(round(config.edge_s / frame_time / 2)))
    w = _odd(round(0.2 / frame_time))
    idx = np.arange(n)
    hi, lo = np.minimum(idx + h, n - 1), np.maximum(idx - h, 0)
    for x, t_range in series:
        xs = median_filter(np.asarray(x, dtype=np.float64), size=w, mode="nearest")
        out |= np.abs(xs[hi] - xs[lo]) > max(1.0, config.edge_fraction * t_range)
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
    return quat_angle(quat, ref)


def range_of_motion(
    session: Motion,
    template: Motion,
    path,
    *,
    exercise: str,
    key_joints=None,
    unsure=None,
    config: CompareConfig | None = None,
) -> pd.DataFrame:
    """Range of motion per aligned repetition and key joint, session against template.

    Alignment by pose similarity hides range deficits (FINDINGS 7): a patient who bends the elbow
    to 45 degrees is matched to the template's 45-degree frame. So each aligned segment's range
    of the joint's measure is compared with the template's range over the template frames the
    segment covered (``config.rom_reference="covered"``: every template frame between the smallest
    and the largest matched one, so skipped peak frames count) or over the template's whole
    active span (``"active"``, the default).

    Parameters
    ----------
    session, template : Motion
    path, unsure : see :func:`joint_deviations`.
    exercise : str
        Exercise name written to every row.
    key_joints : sequence of str, optional
        Joint names. Default: joints whose measure moves more than
        ``config.min_template_range_deg`` in the template's active span.
    config : CompareConfig, optional
        The reference range, key-joint and glitch rules, and the repetition cutting
        (``config.repetitions``: :func:`pipeline.repetitions.repetitions` at the session's rate).

    Notes
    -----
    Each segment's edges are then grown into the idle frames next to it while a key measure
    is still changing (the path crosses the template's idle frames at its own pace, so it may
    mark a repetition's slow first and last frames as idle), and the session range is taken over
    all of the segment's frames except unsure frames where some joint turns faster than
    ``config.max_speed_deg_s`` (a capture glitch). Unsure frames otherwise count: a hold at the peak is often
    unsure because its frames look alike.

    Returns
    -------
    DataFrame
        Columns :data:`ROM_COLUMNS`. ``deficit_deg = template_range_deg - session_range_deg``:
        > 0 too little movement, < 0 overshoot. Peaks are the largest value of the measure.
    """
    config = config or CompareConfig()
    reference = config.rom_reference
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
                          template.n_frames, tol_deg=config.key_tol_deg)
    if key_joints is None:
        a0, a1 = active
        keys = [n for n in candidates if np.ptp(t_all[n][2][a0 : a1 + 1]) > config.min_template_range_deg]
    else:
        keys = candidates
    rc = config.repetitions
    segs = repetitions(
        p,
        unsure=u,
        active=active,
        n_template_frames=template.n_frames,
        gap_frames=max(1, int(round(rc.gap_s / session.frame_time))),
        min_frames=max(2, int(round(rc.min_segment_s / session.frame_time))),
        smooth_frames=max(1, int(round(rc.smooth_s / session.frame_time))),
        min_cover=rc.min_cover,
        park=rc.park,
        bridge=rc.bridge,
        back_jump_share=rc.back_jump,
    )
    corrupt = u & _pose_spikes(s_quat, session, config.max_speed_deg_s)
    a0, a1 = active
    moving = _moving(
        [(s_series[n][2], float(np.ptp(t_all[n][2][a0 : a1 + 1])))
         for n in keys if n in s_series and s_series[n][1] == t_all[n][1]],
        corrupt,
        session.frame_time,
        config,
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
