"""Compare an aligned session with its template frame by frame: joint deviations.

Public API
----------
- :func:`joint_deviations` : per matched frame and joint, session minus template
  (JOINT_DEVIATIONS columns without ``session_id``/``analysis_version``).
- :func:`deviation_summary` : the deviations summed up per compared joint (JOINT_DEVIATION_SUMMARY
  columns without the two ids): what a session's progress row reads instead of every frame.
- :func:`joint_series` : each joint's measure per frame (flexion, elevation or rotation).
- :func:`check_inputs` : an alignment path and unsure mask checked against the recordings.
- :data:`DEVIATION_COLUMNS`, :data:`SUMMARY_COLUMNS`.

The range of motion per repetition, what frame deviations cannot show (FINDINGS 7), is
:mod:`pipeline.rom`.

Inputs
------
``path[f]`` is the template frame matched to session frame ``f`` (``-1``: unmatched) and
``unsure[f]`` marks frames whose alignment confidence is below threshold; both have one entry per
session frame (time is axis 0). Joints are matched by name, so session and template may be
different files of one skeleton family.

Measures (column ``flexion_deg`` of the deviations)
---------------------------------------------------
- ``"flexion"``: elbows and knees, 180 minus the angle between the two bones (0 = straight),
- ``"elevation"``: the joint that moves the upper arm / thigh, the bone's angle from the trunk's
  down axis (0 = hanging, 90 = T-pose arm, 180 = overhead),
- ``"rotation"``: every other joint, the quaternion angle.

``flexion_deg`` holds session minus template flexion on hinge rows and session minus template
elevation on shoulder/hip rows (the ``anatomical`` column says which: ``"... shoulder"``/
``"... hip"`` are elevation), NULL elsewhere. The range of motion's ``measure`` (:data:`pipeline.rom.MEASURES`)
says which movement was measured; see :func:`pipeline.rom.range_of_motion`. All angles are degrees.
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
from pipeline.errors import ParameterError
from pipeline.joints import pair_joints
from pipeline.kinematics import forward_kinematics
from pipeline.motion import Motion
from pipeline.repetitions import _odd
from pipeline.rotations import continuous_sign, quat_angle

__all__ = [
    "DEVIATION_COLUMNS",
    "SUMMARY_COLUMNS",
    "check_inputs",
    "deviation_summary",
    "joint_deviations",
    "joint_series",
]

DEVIATION_COLUMNS = (
    "frame", "template_frame", "joint", "anatomical", "dx", "dy", "dz", "angle_deg", "flexion_deg", "unsure",
)
SUMMARY_COLUMNS = (
    "joint", "anatomical", "n_frames", "n_sure", "mean_angle_deg", "max_angle_deg", "mean_flexion_deg",
)


# ------------------------------------------------------------------------------------ validation


def check_inputs(session: Motion, template: Motion, path, unsure) -> tuple[np.ndarray, np.ndarray]:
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


def _wrap(deg: np.ndarray) -> np.ndarray:
    return (deg + 180.0) % 360.0 - 180.0


# ------------------------------------------------------------------------------------ measures


def _median(x: np.ndarray, w: int) -> np.ndarray:
    return x if w <= 1 or x.shape[0] < 2 else median_filter(x, size=w, mode="nearest")


def _smooth_quats(q: np.ndarray, w: int) -> np.ndarray:
    """Quaternions ``[n_frames, n_joints, 4]`` median-filtered over ``w`` frames per component
    (signs made continuous along time first), renormalised."""
    if w <= 1 or q.shape[0] < 2:
        return q
    out = median_filter(continuous_sign(q), size=(w, 1, 1), mode="nearest")
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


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
    smooth_s: float = 0.0,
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
    smooth_s : float
        ``angle_deg`` and ``flexion_deg`` compare each recording's rotations and measures
        median-filtered over this many seconds of its own frames (0: as written), so capture
        jitter is not a deviation.

    Returns
    -------
    DataFrame
        Columns :data:`DEVIATION_COLUMNS`, one row per matched frame and compared joint, frame-major.
        ``dx, dy, dz``: session minus template rotation about X, Y, Z as written, wrapped to
        [-180, 180), NaN where the joint has no such channel; ``angle_deg``: geodesic angle between
        the two local rotations; ``flexion_deg``: see the module docstring.
    """
    p, u = check_inputs(session, template, path, unsure)
    if isinstance(smooth_s, bool) or not isinstance(smooth_s, (int, float)) or not (0.0 <= smooth_s <= 10.0):
        raise ParameterError(f"smooth_s={smooth_s!r}, must be a number of seconds in [0, 10]")
    w_s = _odd(round(smooth_s * session.fps)) if smooth_s > 0 else 1
    w_t = _odd(round(smooth_s * template.fps)) if smooth_s > 0 else 1
    names = list(pair_joints(template, session, joints))
    s_idx = np.array([session.skeleton.index(n) for n in names], dtype=np.int64)
    t_idx = np.array([template.skeleton.index(n) for n in names], dtype=np.int64)
    frames = np.flatnonzero(p >= 0)
    tf = p[frames]
    n_f, n_j = len(frames), len(names)

    es = session.euler_xyz()[frames][:, s_idx]
    et = template.euler_xyz()[tf][:, t_idx]
    d = _wrap(es - et)
    ang = quat_angle(_smooth_quats(session.quaternions()[:, s_idx], w_s)[frames],
                     _smooth_quats(template.quaternions()[:, t_idx], w_t)[tf])  # fmt: skip

    flex = np.full((n_f, n_j), np.nan)
    s_series = joint_series(session)
    t_series = joint_series(template)
    anat_by_joint = {session.skeleton.joints[i].name: a for i, (a, _) in joint_measures(session.skeleton).items()}
    for k, name in enumerate(names):
        if name in s_series and name in t_series and s_series[name][1] == t_series[name][1]:
            flex[:, k] = _median(s_series[name][2], w_s)[frames] - _median(t_series[name][2], w_t)[tf]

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


def deviation_summary(dev: pd.DataFrame) -> pd.DataFrame:
    """Per compared joint of :func:`joint_deviations` rows, the pose error over the session.

    Parameters
    ----------
    dev : DataFrame
        columns :data:`DEVIATION_COLUMNS` (more are ignored), one session's rows.

    Returns
    -------
    DataFrame
        Columns :data:`SUMMARY_COLUMNS`, one row per joint in order of first appearance:
        ``n_frames`` rows, ``n_sure`` of them not ``unsure``; over those sure rows the mean and
        maximum ``angle_deg`` and the mean ``flexion_deg`` (NaN where none, or where the joint
        has no flexion reading); ``anatomical`` of the joint's first row. The angles are taken
        as the lake stores them (float32), so the summary is the one computed from its rows.
    """
    codes, joints = pd.factorize(dev["joint"], sort=False)
    k = len(joints)
    sure = ~dev["unsure"].to_numpy(dtype=bool)
    angle = dev["angle_deg"].to_numpy(dtype=np.float32).astype(np.float64)
    flexion = dev["flexion_deg"].to_numpy(dtype=np.float32, na_value=np.nan).astype(np.float64)
    flexed = sure & np.isfinite(flexion)
    n_frames = np.bincount(codes, minlength=k)
    n_sure = np.bincount(codes[sure], minlength=k)
    n_flexed = np.bincount(codes[flexed], minlength=k)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_angle = np.bincount(codes[sure], weights=angle[sure], minlength=k) / n_sure
        mean_flexion = np.bincount(codes[flexed], weights=flexion[flexed], minlength=k) / n_flexed
    max_angle = np.full(k, -np.inf)
    np.maximum.at(max_angle, codes[sure], angle[sure])
    max_angle[n_sure == 0] = np.nan
    first = np.unique(codes, return_index=True)[1]
    return pd.DataFrame(
        {
            "joint": np.asarray(joints, dtype=object),
            "anatomical": dev["anatomical"].to_numpy(dtype=object)[first],
            "n_frames": n_frames.astype(np.int32),
            "n_sure": n_sure.astype(np.int32),
            "mean_angle_deg": mean_angle,
            "max_angle_deg": max_angle,
            "mean_flexion_deg": mean_flexion,
        },
        columns=list(SUMMARY_COLUMNS),
    )
