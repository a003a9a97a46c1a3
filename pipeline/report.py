"""Session and progress reports: analysis data in, figures and one self-contained HTML page out.

Public API
----------
- :class:`SessionReportData` : everything a session report draws (plain arrays and tables).
- :class:`PoseMoment` : a patient pose and its matched template pose, as joint positions.
- :func:`session_report_data` : build :class:`SessionReportData` from an
  :class:`~pipeline.align.Alignment` (kept matrices) and the two motions.
- :func:`pose_moments` : the moments of largest deviation, posed by forward kinematics.
- :func:`deviation_matrix` : JOINT_DEVIATIONS rows -> ``[n_joints, n_frames]`` angles.
- :func:`session_figures` : ``{figure_id: (title, caption, Figure)}`` of a session.
- :func:`render_session_report` / :func:`write_session_report` : the HTML page.
- :class:`ProgressReportData`, :func:`progress_figures`, :func:`render_progress_report`,
  :func:`write_progress_report` : one patient's progress per exercise over sessions.
- :data:`SESSION_FIGURES` : the ids of the session figures, in page order.

Conventions
-----------
- Time is axis 0 of per-frame arrays; matrices are ``[n_states, n_frames]`` (template frame down,
  exercise frame across), as in the paper's figures 21-29 and 36-39.
- Frame axes are labelled in frames of the *original* recording, with a secondary axis in
  seconds. Matrices held at the analysis rate are drawn over the original frame range.
- Colour maps are perceptually uniform and print in greyscale (viridis, cividis, gray_r).
- Every figure is embedded as a base64 PNG in an ``<img>`` inside ``<figure data-figure=ID>``,
  so the page needs no other file. Uses matplotlib's Agg canvas only (no display, no pyplot).
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from pipeline.align import AlignConfig
from pipeline.errors import ParameterError

__all__ = [
    "SESSION_FIGURES",
    "PoseMoment",
    "ProgressReportData",
    "SessionReportData",
    "deviation_matrix",
    "figure_png",
    "library_view",
    "scores_frame",
    "pose_moments",
    "progress_figures",
    "render_progress_report",
    "render_session_report",
    "session_figures",
    "session_report_data",
    "write_progress_report",
    "write_session_report",
]

SESSION_FIGURES = ("difference", "posterior", "confidence", "deviation", "scores", "library", "poses")

_DPI = 110
_MAX_CELLS = 1600  # matrix columns/rows drawn at most (strided beyond that)
_MAX_JOINTS = 32  # joints shown in the deviation heatmap


# ------------------------------------------------------------------------------------ data


@dataclass(frozen=True)
class PoseMoment:
    """A patient pose beside its matched template pose.

    Attributes
    ----------
    frame : int, session frame (original rate)
    template_frame : int, matched template frame (original rate)
    deviation_deg : float, mean joint deviation at this frame, degrees
    session_xyz, template_xyz : ndarray [shape=(n_points, 3)], body frame (root motion removed)
    session_bones, template_bones : ndarray [shape=(n_bones, 2)] int, point index pairs
    highlight : tuple of str, joints deviating most at this frame (drawn marked)
    session_marked, template_marked : ndarray [shape=(n_marked, 3)], positions of those joints
    """

    frame: int
    template_frame: int
    deviation_deg: float
    session_xyz: np.ndarray
    template_xyz: np.ndarray
    session_bones: np.ndarray
    template_bones: np.ndarray
    highlight: tuple[str, ...] = ()
    session_marked: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    template_marked: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    label: str = ""  # what the row shows; default "mean deviation N degrees"


@dataclass
class SessionReportData:
    """What a session report draws. Per-frame arrays have one entry per session frame.

    Attributes
    ----------
    session_id : str
    template_name : str, the exercise the session was aligned to
    fps, template_fps : float, frames per second of the session and the template
    n_template_frames : int, template frames the matrices' rows span
    template_offset : int, template frame of the matrices' first row (the aligned span's start)
    D : ndarray [shape=(n_states, n_cols)] or None, difference matrix at the analysis rate, degrees
    posterior : ndarray [shape=(n_states, n_cols)] or None, forward-filter path probability
    template_index : ndarray [shape=(n_states,)], analysis state -> template frame
    exercise_index : ndarray [shape=(n_cols,)], analysis column -> session frame
    viterbi_path, filtered_path : ndarray [shape=(n_frames,)] int, template frame per session frame
    confidence : ndarray [shape=(n_frames,)], 1/var of the state index, 1/states^2
    unsure : ndarray [shape=(n_frames,)] bool
    confidence_threshold : float, 1/states^2
    deviation : ndarray [shape=(n_joints, n_frames)] or None, degrees (NaN: unmatched)
    deviation_joints : list of str, row labels of ``deviation``
    scores : DataFrame or None, one row per candidate exercise: ``exercise``, ``score`` and any of
        ``coverage``, ``path_share``, ``cost_per_frame``
    recognised : str or None, the recognised exercise (None: rejected)
    library_posterior : ndarray [shape=(n_lib_states, n_lib_cols)] or None, posterior over the
        concatenated library
    library_segments : list of (name, first_row, end_row) rows of ``library_posterior``
        (end exclusive)
    library_path : ndarray [shape=(n_frames,)] or None, row of ``library_posterior`` per session
        frame (columns of ``library_posterior`` span the session evenly)
    feedback : DataFrame or None, FEEDBACK rows (frame_start, frame_end, joint, degrees, text, kind)
    poses : list of PoseMoment
    meta : dict, shown in the header (patient, date, library version, model, ...)
    """

    session_id: str
    template_name: str
    fps: float
    template_fps: float
    n_template_frames: int
    viterbi_path: np.ndarray
    filtered_path: np.ndarray
    confidence: np.ndarray
    unsure: np.ndarray
    confidence_threshold: float
    D: np.ndarray | None = None
    posterior: np.ndarray | None = None
    template_offset: int = 0
    template_index: np.ndarray | None = None
    exercise_index: np.ndarray | None = None
    deviation: np.ndarray | None = None
    deviation_joints: list = field(default_factory=list)
    scores: pd.DataFrame | None = None
    recognised: str | None = None
    library_posterior: np.ndarray | None = None
    library_segments: list = field(default_factory=list)
    library_path: np.ndarray | None = None
    feedback: pd.DataFrame | None = None
    poses: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(len(self.confidence))


def deviation_matrix(deviations: pd.DataFrame, n_frames: int, *, label: str = "anatomical") -> tuple[np.ndarray, list[str]]:
    """JOINT_DEVIATIONS rows -> ``angle_deg`` as ``[n_joints, n_frames]`` (NaN where unmatched).

    Rows keep the joints' first-seen order; the label is the anatomical name where known,
    else the skeleton joint name.
    """
    if deviations is None or len(deviations) == 0:
        return np.full((0, n_frames), np.nan), []
    joints = list(dict.fromkeys(deviations["joint"]))
    labels = []
    for j in joints:
        a = None
        if label in deviations.columns:
            vals = deviations.loc[deviations["joint"] == j, label].dropna()
            a = vals.iloc[0] if len(vals) else None
        labels.append(f"{a} ({j})" if a else str(j))
    row = {j: i for i, j in enumerate(joints)}
    m = np.full((len(joints), n_frames), np.nan)
    f = deviations["frame"].to_numpy(np.int64)
    ok = (f >= 0) & (f < n_frames)
    r = deviations["joint"].map(row).to_numpy(np.int64)
    m[r[ok], f[ok]] = deviations["angle_deg"].to_numpy(np.float64)[ok]
    return m, labels


def _view_axes(pos: np.ndarray) -> tuple[int, int, int]:
    """(lateral, up, depth) axes of a body-frame pose cloud ``[n, n_points, 3]``.

    Up is the axis of largest extent of the first pose (a standing body is tallest); lateral is the
    wider of the two others (shoulders and hips spread more than the chest is deep)."""
    p0 = pos[0]
    ext = np.nanmax(p0, axis=0) - np.nanmin(p0, axis=0)
    up = int(np.argmax(ext))
    rest = [a for a in range(3) if a != up]
    lateral = rest[0] if ext[rest[0]] >= ext[rest[1]] else rest[1]
    depth = rest[1] if lateral == rest[0] else rest[0]
    return lateral, up, depth


def _skeleton_points(motion, frames: np.ndarray):
    """Joint and End Site positions (root motion removed) and bone index pairs."""
    from pipeline.kinematics import kinematics

    k = kinematics(motion, frames=np.asarray(frames, dtype=np.int64))
    n_j = motion.n_joints
    pts = np.concatenate([k.positions, k.end_sites], axis=1)
    bones = [(j.parent, i) for i, j in enumerate(motion.skeleton.joints) if j.parent >= 0]
    bones += [(int(o), n_j + e) for e, o in enumerate(k.end_site_joints)]
    return pts, np.asarray(bones, dtype=np.int64).reshape(-1, 2)


def _pick_moments(per_frame: np.ndarray, n: int, min_gap: int) -> list[int]:
    order = np.argsort(-np.nan_to_num(per_frame, nan=-np.inf), kind="stable")
    picked: list[int] = []
    for f in order:
        if not np.isfinite(per_frame[f]):
            break
        if all(abs(int(f) - p) >= min_gap for p in picked):
            picked.append(int(f))
        if len(picked) == n:
            break
    return sorted(picked)


def range_moments(session, template, feedback: pd.DataFrame | None, *, n: int = 1) -> list[PoseMoment]:
    """For the largest range-of-motion messages: the patient at their extreme of the joint's
    measure within the message's frames, beside the template at its own extreme.

    Frame-matched poses hide a range deficit (the alignment pairs similar poses), so these rows
    show the two peaks the feedback compares.
    """
    if feedback is None or not len(feedback) or "kind" not in feedback:
        return []
    from pipeline.deviations import joint_series

    rng = feedback[feedback["kind"] == "range"].sort_values("degrees", ascending=False)
    if rng.empty:
        return []
    s_series, t_series = joint_series(session), joint_series(template)
    out, seen = [], set()
    for row in rng.itertuples():
        joint = getattr(row, "skeleton_joint", None)
        if joint in seen or joint not in s_series or joint not in t_series:
            continue
        seen.add(joint)
        anat, measure, sv = s_series[joint]
        tv = t_series[joint][2]
        f0, f1 = int(row.frame_start), int(row.frame_end) + 1
        seg = sv[f0:f1]
        top_gap, bottom_gap = float(np.max(tv) - np.max(seg)), float(np.min(seg) - np.min(tv))
        if top_gap >= bottom_gap:
            sf, tf, gap, where = f0 + int(np.argmax(seg)), int(np.argmax(tv)), top_gap, "peak"
        else:
            sf, tf, gap, where = f0 + int(np.argmin(seg)), int(np.argmin(tv)), bottom_gap, "low point"
        s_pts, s_bones = _skeleton_points(session, np.asarray([sf]))
        t_pts, t_bones = _skeleton_points(template, np.asarray([tf]))
        i_s, i_t = session.skeleton.index(joint), template.skeleton.index(joint)
        out.append(
            PoseMoment(
                frame=sf,
                template_frame=tf,
                deviation_deg=gap,
                session_xyz=s_pts[0],
                template_xyz=t_pts[0],
                session_bones=s_bones,
                template_bones=t_bones,
                highlight=(anat or joint,),
                session_marked=s_pts[0][[i_s]],
                template_marked=t_pts[0][[i_t]],
                label=f"{measure} {where}: patient {sv[sf]:.0f}°,\ntemplate {tv[tf]:.0f}° ({anat or joint})",
            )
        )
        if len(out) == n:
            break
    return out


def pose_moments(
    session,
    template,
    path: np.ndarray,
    deviation: np.ndarray,
    joints: list[str],
    *,
    unsure: np.ndarray | None = None,
    n: int = 3,
    skeleton_joints: list[str] | None = None,
) -> list[PoseMoment]:
    """The ``n`` moments of largest mean joint deviation, posed by forward kinematics.

    Parameters
    ----------
    session, template : Motion
    path : ndarray [shape=(n_frames,)] int, matched template frame per session frame (-1: none)
    deviation : ndarray [shape=(n_joints, n_frames)], degrees (NaN: unmatched)
    joints : list of str, labels of ``deviation`` rows (shown as the deviating joints)
    unsure : ndarray [shape=(n_frames,)] bool, optional; unsure frames are not picked unless
        every frame is unsure
    n : int, moments wanted (fewer when the session is short)
    skeleton_joints : list of str, optional, skeleton joint names of ``deviation`` rows (to mark
        them on the figures); default ``joints``

    Returns
    -------
    list of PoseMoment, in time order, at least ``max(1, n_frames // 10)`` frames apart.
    """
    path = np.asarray(path, dtype=np.int64)
    n_frames = len(path)
    if deviation.shape[1] != n_frames:
        raise ParameterError(f"deviation has {deviation.shape[1]} frames, path has {n_frames}")
    with np.errstate(invalid="ignore"):
        counts = np.sum(np.isfinite(deviation), axis=0)
        per = np.where(counts > 0, np.nansum(deviation, axis=0) / np.maximum(counts, 1), np.nan)
    per[(path < 0) | (path >= template.n_frames)] = np.nan
    if unsure is not None:
        sure = np.where(np.asarray(unsure, dtype=bool), np.nan, per)
        if np.isfinite(sure).any():
            per = sure
    frames = _pick_moments(per, n, max(1, n_frames // 10))
    if not frames:
        return []
    tframes = path[frames]
    s_pts, s_bones = _skeleton_points(session, np.asarray(frames))
    t_pts, t_bones = _skeleton_points(template, tframes)
    names = skeleton_joints or joints
    out = []
    for i, f in enumerate(frames):
        col = np.nan_to_num(deviation[:, f], nan=-np.inf)
        top = [k for k in np.argsort(-col)[:3] if np.isfinite(col[k])]
        hi = tuple(joints[k] for k in top)
        s_mark = [session.skeleton.index(names[k]) for k in top if names[k] in session.skeleton]
        t_mark = [template.skeleton.index(names[k]) for k in top if names[k] in template.skeleton]
        out.append(
            PoseMoment(
                frame=int(f),
                template_frame=int(tframes[i]),
                deviation_deg=float(per[f]),
                session_xyz=s_pts[i],
                template_xyz=t_pts[i],
                session_bones=s_bones,
                template_bones=t_bones,
                highlight=hi,
                session_marked=s_pts[i][s_mark] if s_mark else np.zeros((0, 3)),
                template_marked=t_pts[i][t_mark] if t_mark else np.zeros((0, 3)),
            )
        )
    return out


def session_report_data(
    session,
    template,
    alignment,
    *,
    session_id: str,
    template_name: str | None,
    template_start: int = 0,
    deviations: pd.DataFrame | None = None,
    scores=None,
    recognised: str | None = None,
    recognition=None,
    feedback: pd.DataFrame | None = None,
    n_moments: int = 3,
    meta: dict | None = None,
) -> SessionReportData:
    """Collect a session report's data from an alignment with kept matrices.

    Parameters
    ----------
    session : Motion
    template : Motion or None, the whole template recording (None when nothing was recognised)
    alignment : Alignment or None, from aligning ``session`` to ``template``'s frames
        ``[template_start, ...)`` with ``keep_matrices=True`` (D and posterior may be None: those
        figures then say so); None when nothing was recognised
    template_start : int, template frame of the alignment's template frame 0 (the active span)
    deviations : DataFrame, optional, JOINT_DEVIATIONS rows (template frames of the whole
        template); default: computed from the Viterbi path
    scores : DataFrame or ``Recognition.scores`` dict, optional
    recognition : Recognition, optional; its concatenated-library posterior, bands and path
        are drawn (see :func:`library_view`), and its scores when ``scores`` is None
    recognised, feedback, meta : see :class:`SessionReportData`
    """
    n = session.n_frames
    if scores is None and recognition is not None:
        scores = getattr(recognition, "scores", None)
    lib_P, lib_segs, lib_path = library_view(recognition) if recognition is not None else (None, [], None)
    common = dict(
        session_id=session_id,
        fps=float(session.fps),
        scores=scores_frame(scores) if scores is not None else None,
        recognised=recognised,
        library_posterior=lib_P,
        library_segments=lib_segs,
        library_path=lib_path,
        feedback=feedback,
        meta=dict(meta or {}),
    )
    if alignment is None or template is None:
        conf = np.asarray(getattr(recognition, "confidence", np.full(n, np.nan)), dtype=np.float64)
        return SessionReportData(
            template_name=template_name or "none",
            template_fps=float(session.fps),
            n_template_frames=1,
            viterbi_path=np.full(n, -1, dtype=np.int64),
            filtered_path=np.full(n, -1, dtype=np.int64),
            confidence=conf,
            unsure=np.ones(n, dtype=bool),
            confidence_threshold=float(AlignConfig().confidence_threshold),
            **common,
        )
    start = int(template_start)
    path = np.asarray(alignment.viterbi_path, dtype=np.int64) + start
    if len(path) != n:
        raise ParameterError(f"alignment has {len(path)} frames, session {session_id!r} has {n}")
    if deviations is None:
        from pipeline.deviations import joint_deviations

        deviations = joint_deviations(session, template, path, unsure=alignment.unsure)
    dev, labels = deviation_matrix(deviations, n)
    skel_names = list(dict.fromkeys(deviations["joint"])) if len(deviations) else []
    peaks = range_moments(session, template, feedback, n=1)
    poses = pose_moments(
        session, template, path, dev, labels, unsure=alignment.unsure, n=max(1, n_moments - len(peaks)), skeleton_joints=skel_names
    ) if len(labels) else []
    poses = peaks + poses
    ti = np.asarray(alignment.template_index)
    n_span = int(ti[-1]) + 1 if len(ti) else template.n_frames - start
    if len(ti) > 1:  # the span's frame count: resampled rows cover it evenly
        step = (ti[-1] - ti[0]) / (len(ti) - 1)
        n_span = int(min(template.n_frames - start, round(len(ti) * step)))
    return SessionReportData(
        template_name=template_name or "template",
        template_fps=float(template.fps),
        n_template_frames=max(n_span, 1),
        viterbi_path=path,
        filtered_path=np.asarray(alignment.filtered_path, dtype=np.int64) + start,
        confidence=np.asarray(alignment.confidence, dtype=np.float64),
        unsure=np.asarray(alignment.unsure, dtype=bool),
        confidence_threshold=float(alignment.config.confidence_threshold),
        D=alignment.D,
        posterior=alignment.posterior,
        template_offset=start,
        template_index=ti,
        exercise_index=np.asarray(alignment.exercise_index),
        deviation=dev,
        deviation_joints=labels,
        poses=poses,
        **common,
    )


def scores_frame(scores) -> pd.DataFrame:
    """``Recognition.scores`` (``{exercise: {"score", "coverage", ...}}``) or RECOGNITION_SCORES
    rows as a DataFrame with an ``exercise`` column."""
    if scores is None:
        return pd.DataFrame(columns=["exercise", "score"])
    if isinstance(scores, pd.DataFrame):
        return scores.reset_index(drop=True)
    return pd.DataFrame([{"exercise": k, **dict(v)} for k, v in dict(scores).items()])


def library_view(recognition) -> tuple[np.ndarray | None, list[tuple[str, int, int]], np.ndarray | None]:
    """The concatenated-library posterior, its exercise bands and the path, from a
    :class:`~pipeline.recognize.Recognition` (duck-typed: ``posterior``, ``names``, ``segments``
    (first row of each exercise), ``path`` (row per session frame)).

    Returns
    -------
    posterior : ndarray [shape=(n_rows, n_cols)] or None
    segments : list of (name, first_row, end_row), end exclusive
    path : ndarray [shape=(n_frames,)] or None
    """
    P = getattr(recognition, "posterior", None)
    names = list(getattr(recognition, "names", ()) or ())
    starts = [int(x) for x in (getattr(recognition, "segments", ()) or ())]
    n_rows = P.shape[0] if P is not None else (int(starts[-1]) + 1 if starts else 0)
    segs = [(names[k], starts[k], starts[k + 1] if k + 1 < len(starts) else n_rows)
            for k in range(min(len(names), len(starts)))]
    path = getattr(recognition, "path", None)
    return P, segs, (np.asarray(path) if path is not None else None)


# ------------------------------------------------------------------------------------ drawing helpers


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Figure) -> bytes:
    """The figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return buf.getvalue()


def _seconds_axis(ax, fps: float, which: str = "x") -> None:
    """A secondary axis in seconds for an axis in frames at ``fps``."""
    fps = float(fps)
    fwd = (lambda f: np.asarray(f) / fps, lambda s: np.asarray(s) * fps)
    if which == "x":
        sec = ax.secondary_xaxis("top", functions=fwd)
        sec.set_xlabel("time (s)")
    else:
        sec = ax.secondary_yaxis("right", functions=fwd)
        sec.set_ylabel("template time (s)")
    return sec


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / _MAX_CELLS)))


def _matrix_extent(data: SessionReportData, n_rows: int, n_cols: int, rs: int, cs: int, *, states: bool = True):
    """imshow extent of a strided analysis-rate matrix over original frames."""
    n_frames = data.n_frames
    ei = data.exercise_index
    cols = len(ei) if ei is not None and len(ei) else n_cols
    fx = n_frames / cols  # original frames per analysis column
    x0, x1 = -0.5 * fx, (np.ceil(n_cols / cs) * cs - 0.5) * fx
    if states:
        ti = data.template_index
        rows = len(ti) if ti is not None and len(ti) else n_rows
        fy = data.n_template_frames / rows
        off = data.template_offset
    else:
        fy, off = 1.0, 0
    y0, y1 = off - 0.5 * fy, off + (np.ceil(n_rows / rs) * rs - 0.5) * fy
    return (x0, x1, y1, y0)


def _shown(m: np.ndarray):
    rs, cs = _stride(m.shape[0]), _stride(m.shape[1])
    return np.asarray(m[::rs, ::cs], dtype=np.float64), rs, cs


def _draw_paths(ax, data: SessionReportData) -> None:
    x = np.arange(data.n_frames)
    ax.plot(x, data.viterbi_path, color="white", lw=3.2, solid_capstyle="butt")
    ax.plot(x, data.viterbi_path, color="black", lw=1.4, label="Viterbi path (hindsight)")
    ax.plot(x, data.filtered_path, color="#ff7f0e", lw=1.3, ls=(0, (4, 2)), label="filtered path (running, eq. 14)")
    if data.unsure.any():
        xs = np.where(data.unsure, x, np.nan)
        ax.plot(xs, np.where(data.unsure, data.viterbi_path, np.nan), "x", color="white", ms=3, mew=0.8,
                label="unsure frames")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)


def _empty(fig: Figure, ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=11, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _no_matrix(data: SessionReportData, what: str) -> str:
    if np.all(data.viterbi_path < 0):
        return "no exercise recognised, so the session was not aligned to a template"
    return f"{what} not kept (analysis run without keep_matrices)"


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


# ------------------------------------------------------------------------------------ session figures


def figure_difference(data: SessionReportData) -> Figure:
    """Difference matrix D with the Viterbi and filtered paths (paper Fig. 36-39)."""
    fig = _figure(9, 5.2)
    ax = fig.add_subplot()
    if data.D is None:
        _empty(fig, ax, _no_matrix(data, "difference matrix"))
        return fig
    m, rs, cs = _shown(data.D)
    vmax = float(np.nanpercentile(m, 99)) if np.isfinite(m).any() else 1.0
    im = ax.imshow(m, aspect="auto", cmap="viridis", interpolation="nearest",
                   extent=_matrix_extent(data, *data.D.shape, rs, cs), vmin=0, vmax=max(vmax, 1e-9))
    fig.colorbar(im, ax=ax, label="weighted pose difference D (degrees)", extend="max", pad=0.01)
    _draw_paths(ax, data)
    ax.set_xlabel("session frame")
    ax.set_ylabel("template frame")
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_ylim(data.template_offset + data.n_template_frames - 0.5, data.template_offset - 0.5)
    _seconds_axis(ax, data.fps)
    ax.set_title(f"Pose difference between session and template '{data.template_name}', with the matched paths\n"
                 "(dark = similar poses; the path should run through the dark valley)", fontsize=10)
    return fig


def figure_posterior(data: SessionReportData) -> Figure:
    """Forward-filter path probability matrix (paper Fig. 21/24)."""
    fig = _figure(9, 5.2)
    ax = fig.add_subplot()
    if data.posterior is None:
        _empty(fig, ax, _no_matrix(data, "path probability matrix"))
        return fig
    m, rs, cs = _shown(data.posterior)
    m = np.clip(np.nan_to_num(m, nan=0.0), 1e-4, 1.0)
    im = ax.imshow(m, aspect="auto", cmap="gray_r", norm=LogNorm(vmin=1e-4, vmax=1.0), interpolation="nearest",
                   extent=_matrix_extent(data, *data.posterior.shape, rs, cs))
    fig.colorbar(im, ax=ax, label="P(template frame | session so far), log scale", pad=0.01)
    x = np.arange(data.n_frames)
    ax.plot(x, data.filtered_path, color="#ff7f0e", lw=1.0, ls=(0, (4, 2)), label="filtered path (argmax)")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    ax.set_xlabel("session frame")
    ax.set_ylabel("template frame")
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_ylim(data.template_offset + data.n_template_frames - 0.5, data.template_offset - 0.5)
    _seconds_axis(ax, data.fps)
    ax.set_title("Path probability: where in the template the patient is, frame by frame\n"
                 "(black = certain; a thin dark line is a confident alignment, a smear is doubt)", fontsize=10)
    return fig


def figure_confidence(data: SessionReportData) -> Figure:
    """Confidence 1/var over time, threshold line, unsure frames shaded (paper Fig. 25)."""
    fig = _figure(9, 3.4)
    ax = fig.add_subplot()
    x = np.arange(data.n_frames)
    c = np.asarray(data.confidence, dtype=np.float64)
    c_plot = np.where(np.isfinite(c) & (c > 0), c, np.nan)
    for a, b in _runs(data.unsure):
        ax.axvspan(a - 0.5, b - 0.5, color="0.8", lw=0, zorder=0)
    ax.plot(x, c_plot, color="black", lw=1.2, label="confidence 1/var (eq. 16)")
    ax.axhline(data.confidence_threshold, color="#d62728", ls="--", lw=1.2,
               label=f"threshold {data.confidence_threshold:g}")
    if np.isfinite(c_plot).any():
        ax.set_yscale("log")
    ax.fill_between([], [], color="0.8", label=f"unsure frames ({int(data.unsure.sum())} of {data.n_frames})")
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_xlabel("session frame")
    ax.set_ylabel("confidence (1 / states²)")
    _seconds_axis(ax, data.fps)
    ax.set_title("Alignment confidence over time: grey bands are frames not trusted for feedback", fontsize=10)
    return fig


def figure_deviation(data: SessionReportData) -> Figure:
    """Per-joint deviation angle over time, joints x frames."""
    dev = data.deviation
    labels = list(data.deviation_joints)
    if dev is None or dev.shape[0] == 0:
        fig = _figure(9, 3)
        _empty(fig, fig.add_subplot(), "no joint deviations (no matched frames)")
        return fig
    title_extra = ""
    if dev.shape[0] > _MAX_JOINTS:
        with np.errstate(invalid="ignore"):
            mean = np.nan_to_num(np.nanmean(np.where(np.isfinite(dev), dev, np.nan), axis=1), nan=-1)
        keep = np.sort(np.argsort(-mean, kind="stable")[:_MAX_JOINTS])
        title_extra = f" ({_MAX_JOINTS} of {dev.shape[0]} joints, those deviating most on average)"
        dev = dev[keep]
        labels = [labels[i] for i in keep]
    n_j = dev.shape[0]
    fig = _figure(9, min(2.2 + 0.24 * n_j, 9.5))
    ax = fig.add_subplot()
    cs = _stride(dev.shape[1])
    m = dev[:, ::cs]
    finite = m[np.isfinite(m)]
    vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    cmap = colormaps["cividis"].with_extremes(bad="white")
    im = ax.imshow(np.ma.masked_invalid(m), aspect="auto", cmap=cmap, vmin=0, vmax=max(vmax, 1e-9),
                   interpolation="nearest", extent=(-0.5, m.shape[1] * cs - 0.5, n_j - 0.5, -0.5))
    fig.colorbar(im, ax=ax, label="deviation from template (degrees)", extend="max", pad=0.01)
    for a, b in _runs(data.unsure):
        ax.axvspan(a - 0.5, b - 0.5, ymin=0.985, ymax=1.0, color="#d62728", lw=0)
    ax.set_yticks(np.arange(n_j))
    ax.set_yticklabels(labels, fontsize=7 if n_j > 14 else 8)
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_xlabel("session frame (red tick marks along the top: unsure frames; white: unmatched)")
    _seconds_axis(ax, data.fps)
    ax.set_title("How far each joint is from the matched template pose" + title_extra, fontsize=10)
    return fig


def figure_scores(data: SessionReportData) -> Figure:
    """Recognition score per candidate exercise."""
    s = data.scores
    if s is None or len(s) == 0 or "score" not in s.columns:
        fig = _figure(7, 2.6)
        _empty(fig, fig.add_subplot(), "no recognition scores (session aligned to one template only)")
        return fig
    s = s.sort_values("score", ascending=True, na_position="first").reset_index(drop=True)
    n = len(s)
    fig = _figure(7.5, 1.6 + 0.42 * n)
    ax = fig.add_subplot()
    vals = s["score"].to_numpy(np.float64)
    plotted = np.nan_to_num(vals, nan=0.0)
    colours = ["#2b6c8f" if e == data.recognised else "0.72" for e in s["exercise"]]
    hatches = ["" if e == data.recognised else "//" for e in s["exercise"]]
    bars = ax.barh(np.arange(n), plotted, color=colours, edgecolor="black", lw=0.6)
    for b, h in zip(bars, hatches, strict=True):
        b.set_hatch(h)
    ax.set_yticks(np.arange(n))
    ax.set_yticklabels([str(e) for e in s["exercise"]])
    extra = [c for c in ("coverage", "path_share") if c in s.columns]
    span = float(np.nanmax(np.abs(plotted))) if n else 1.0
    for i, v in enumerate(vals):
        parts = ["n/a" if not np.isfinite(v) else f"{v:.3g}"]
        for c in extra:
            x = s[c].iloc[i]
            if x is not None and np.isfinite(x):
                parts.append(f"{c.replace('_', ' ')} {x:.0%}")
        ax.text(max(plotted[i], 0) + 0.01 * (span or 1), i, "  " + ", ".join(parts), va="center", fontsize=8)
    ax.set_xlim(min(0.0, float(np.min(plotted)) * 1.1), (span or 1) * 1.6)
    ax.set_xlabel("recognition score (higher = better match)")
    who = f"recognised: {data.recognised}" if data.recognised else "no exercise recognised"
    ax.set_title(f"Recognition score of each exercise in the library ({who}, solid bar)", fontsize=10)
    return fig


def figure_library(data: SessionReportData) -> Figure:
    """Posterior over the concatenated library with the exercise boundaries (paper Fig. 26-29)."""
    fig = _figure(9, 5.2)
    ax = fig.add_subplot()
    if data.library_posterior is None:
        _empty(fig, ax, "concatenated-library posterior not available from the analysis")
        return fig
    P = data.library_posterior
    m, rs, cs = _shown(P)
    m = np.clip(np.nan_to_num(m, nan=0.0), 1e-4, 1.0)
    fx = data.n_frames / P.shape[1]  # session frames per column
    x1 = (np.ceil(P.shape[1] / cs) * cs - 0.5) * fx
    y1 = np.ceil(P.shape[0] / rs) * rs - 0.5
    im = ax.imshow(m, aspect="auto", cmap="gray_r", norm=LogNorm(vmin=1e-4, vmax=1.0), interpolation="nearest",
                   extent=(-0.5 * fx, x1, y1, -0.5))
    if data.library_path is not None:
        lp = np.asarray(data.library_path, dtype=np.float64)
        ax.plot(np.arange(len(lp)), lp, color="#ff7f0e", lw=1.1, ls=(0, (4, 2)), label="Viterbi path through the library")
        ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    names, centres = [], []
    for name, a, b in data.library_segments:
        if a > 0:
            ax.axhline(a - 0.5, color="#d62728", lw=1.2)
        names.append(f"{name} (recognised)" if name == data.recognised else str(name))
        centres.append((a + b - 1) / 2)
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_ylim(y1, -0.5)
    ax.set_xlabel("session frame")
    ax.set_ylabel("row of the concatenated library (template frames, analysis rate)")
    _seconds_axis(ax, data.fps)
    if names:
        lab = ax.twinx()
        lab.set_ylim(ax.get_ylim())
        lab.set_yticks(centres)
        lab.set_yticklabels(names, fontsize=8)
        lab.tick_params(length=0)
    fig.colorbar(im, ax=ax, label="P(library row | session so far), log scale", pad=0.02)
    ax.set_title("Recognition: path probability over all exercises stacked (red lines separate exercises)\n"
                 "the probability should gather inside one exercise's band", fontsize=10)
    return fig


def _draw_stick(ax, pts, bones, marked, h: int, v: int, colour: str) -> None:
    from matplotlib.collections import LineCollection

    segs = np.stack([pts[bones[:, 0]][:, [h, v]], pts[bones[:, 1]][:, [h, v]]], axis=1)
    ax.add_collection(LineCollection(segs, colors=colour, linewidths=2.0, capstyle="round"))
    ax.plot(pts[:, h], pts[:, v], "o", color=colour, ms=2.2)
    if len(marked):
        ax.plot(marked[:, h], marked[:, v], "o", ms=9, mfc="none", mec="#d62728", mew=1.8)


def figure_poses(data: SessionReportData) -> Figure:
    """Patient and template stick figures at the moments of largest deviation (paper Fig. 32-35)."""
    moments = data.poses
    if not moments:
        fig = _figure(9, 2.6)
        _empty(fig, fig.add_subplot(), "no matched frames to pose")
        return fig
    n = len(moments)
    fig = _figure(10, 3.0 * n + 0.5)
    axes = fig.subplots(n, 4, squeeze=False)
    allp = np.concatenate([np.concatenate([m.session_xyz, m.template_xyz])[None] for m in moments], axis=1)
    lat, up, depth = _view_axes(allp)
    views = (("front", lat), ("side", depth))
    for r, m in enumerate(moments):
        both = np.concatenate([m.session_xyz, m.template_xyz])
        lo, hi = np.nanmin(both, axis=0), np.nanmax(both, axis=0)
        half = 0.55 * float(np.max(hi - lo)) or 1.0
        mid = (lo + hi) / 2
        t_s = m.frame / data.fps
        t_t = m.template_frame / data.template_fps
        for c, (who, (view, h)) in enumerate(
            [("patient", views[0]), ("template", views[0]), ("patient", views[1]), ("template", views[1])]
        ):
            ax = axes[r, c]
            if who == "patient":
                _draw_stick(ax, m.session_xyz, m.session_bones, m.session_marked, h, up, "black")
                ttl = f"patient, {view}\nframe {m.frame} ({t_s:.2f} s)"
            else:
                _draw_stick(ax, m.template_xyz, m.template_bones, m.template_marked, h, up, "#2b6c8f")
                ttl = f"template, {view}\nframe {m.template_frame} ({t_t:.2f} s)"
            ax.set_xlim(mid[h] - half, mid[h] + half)
            ax.set_ylim(mid[up] - half, mid[up] + half)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(ttl, fontsize=8)
        axes[r, 0].set_ylabel(m.label or (f"mean deviation {m.deviation_deg:.1f}°\n" + "\n".join(m.highlight[:3])), fontsize=8)
    what = "the range-of-motion peaks the feedback compares and " if any(m.label for m in data.poses) else ""
    fig.suptitle(f"Patient beside template at {what}the moments of largest deviation\n(root motion removed; "
                 "red circles: joints deviating most)", fontsize=10)
    return fig


_SESSION_BUILDERS = {
    "difference": (figure_difference, "Difference matrix and paths",
                   "Weighted pose difference D of every template frame (rows) to every session frame "
                   "(columns), degrees. Black line: Viterbi path (best path in hindsight); orange "
                   "dashes: forward-filtered path (what a live system would follow); white crosses: "
                   "frames whose confidence is below the threshold."),
    "posterior": (figure_posterior, "Path probability matrix",
                  "Forward-filter probability of each template frame given the session so far "
                  "(eqs. 13-14), log scale."),
    "confidence": (figure_confidence, "Confidence and unsure frames",
                   "Confidence 1/var of the state index (eq. 16); frames below the red threshold "
                   "(grey) give no feedback."),
    "deviation": (figure_deviation, "Per-joint deviation over time",
                  "Geodesic angle between the patient's and the matched template's joint rotation, "
                  "per joint and session frame."),
    "scores": (figure_scores, "Recognition scores",
               "Score of each library exercise for this session; the solid bar is the recognised one."),
    "library": (figure_library, "Recognition among the concatenated templates",
                "Path probability over all templates stacked in one model; each band between red "
                "lines is one exercise."),
    "poses": (figure_poses, "Poses at the largest deviations",
              "Forward-kinematics stick figures of the patient (black) and the matched template "
              "frame (blue), front and side view, root motion removed."),
}


def session_figures(data: SessionReportData) -> dict[str, tuple[str, str, Figure]]:
    """Every session figure: ``{id: (title, caption, Figure)}`` in :data:`SESSION_FIGURES` order."""
    return {k: (t, c, fn(data)) for k, (fn, t, c) in ((k, _SESSION_BUILDERS[k]) for k in SESSION_FIGURES)}


# ------------------------------------------------------------------------------------ HTML

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.15em;margin-top:1.8em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.9em;margin:.5em 0}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f2f2f2}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#555;margin-top:.3em}.meta td:first-child{font-weight:600}
"""


def _img(fig_id: str, title: str, caption: str, fig: Figure) -> str:
    b64 = base64.b64encode(figure_png(fig)).decode("ascii")
    e = html.escape
    return (
        f'<figure data-figure="{e(fig_id)}" id="fig-{e(fig_id)}">\n'
        f'<img alt="{e(title)}" data-figure="{e(fig_id)}" src="data:image/png;base64,{b64}">\n'
        f"<figcaption>{e(caption)}</figcaption>\n</figure>"
    )


def _meta_table(rows: dict) -> str:
    e = html.escape
    body = "".join(f"<tr><td>{e(str(k))}</td><td>{e(str(v))}</td></tr>" for k, v in rows.items() if v is not None)
    return f'<table class="meta">{body}</table>'


def _feedback_html(data: SessionReportData) -> str:
    fb = data.feedback
    if fb is None or len(fb) == 0:
        return '<p data-feedback="none">No corrective messages for this session.</p>'
    e = html.escape
    rows = []
    for r in fb.sort_values(["frame_start", "frame_end"]).itertuples(index=False):
        d = r._asdict()
        a, b = int(d["frame_start"]), int(d["frame_end"])
        rows.append(
            "<tr>"
            f'<td class="num">{a}–{b}</td>'
            f'<td class="num">{a / data.fps:.2f}–{b / data.fps:.2f}</td>'
            f"<td>{e(str(d.get('joint', '')))}</td>"
            f'<td class="num">{float(d.get("degrees", float("nan"))):.1f}</td>'
            f"<td>{e(str(d.get('kind', '')))}</td>"
            f"<td>{e(str(d.get('text', '')))}</td>"
            "</tr>"
        )
    head = "<tr><th>frames</th><th>time (s)</th><th>joint</th><th>degrees</th><th>kind</th><th>message</th></tr>"
    return f'<table data-feedback="{len(rows)}">{head}{"".join(rows)}</table>'


def _page(title: str, body: str) -> str:
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def render_session_report(data: SessionReportData) -> str:
    """The session report as one self-contained HTML page (figures as base64 PNG)."""
    unsure = int(data.unsure.sum())
    meta = {
        "session": data.session_id,
        **{k: v for k, v in data.meta.items()},
        "aligned to template": data.template_name,
        "recognised exercise": data.recognised if data.recognised else "none",
        "frames": f"{data.n_frames} at {data.fps:g} fps ({data.n_frames / data.fps:.1f} s)",
        "unsure frames": f"{unsure} ({unsure / max(data.n_frames, 1):.0%}) below confidence {data.confidence_threshold:g}",
    }
    parts = [f"<h1>Session report: {html.escape(data.session_id)}</h1>", _meta_table(meta)]
    figs = session_figures(data)
    sections = [
        ("Recognition", ["scores", "library"]),
        ("Alignment to the template", ["difference", "posterior", "confidence"]),
        ("How the patient differs from the template", ["deviation", "poses"]),
    ]
    for heading, ids in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2>")
        for i in ids:
            t, c, f = figs[i]
            parts.append(_img(i, t, c, f))
    parts.append("<h2>Feedback</h2>")
    parts.append(_feedback_html(data))
    parts.append(f"<p><small>Generated {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC by vtrainer report.</small></p>")
    return _page(f"Session report {data.session_id}", "\n".join(parts))


def _write(text: str, path, *, file_mode: int = 0o660, dir_mode: int = 0o770) -> Path:
    """Write atomically; reports hold patient data, so owner and group only by default."""
    from pipeline.files import write_bytes_atomic

    return write_bytes_atomic(path, text.encode("utf-8"), file_mode=file_mode, dir_mode=dir_mode)


def write_session_report(data: SessionReportData, path) -> Path:
    """Write :func:`render_session_report` to ``path`` (temp name, then renamed). Returns the path."""
    return _write(render_session_report(data), path)


# ------------------------------------------------------------------------------------ progress


@dataclass
class ProgressReportData:
    """One patient's progress.

    Attributes
    ----------
    patient_id : str
    sessions : DataFrame, ``patient_progress`` rows (recorded_on, exercise, session_id, coverage,
        mean_confidence, mean_deviation_deg, mean_session_range_deg, mean_template_range_deg, ...)
    rom : DataFrame or None, one row per session and key joint: session_id, recorded_on, exercise,
        joint, anatomical (optional), session_range_deg, template_range_deg (means over repetitions)
    """

    patient_id: str
    sessions: pd.DataFrame
    rom: pd.DataFrame | None = None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", str(text)).strip("-") or "x"


def _dates(values) -> np.ndarray:
    return pd.to_datetime(pd.Series(values)).to_numpy()


def _progress_figure(patient: str, exercise: str, rows: pd.DataFrame, rom: pd.DataFrame | None) -> Figure:
    import matplotlib.dates as mdates

    rows = rows.sort_values(["recorded_on", "session_id"])
    have_dates = rows["recorded_on"].notna().all() and len(rows)
    x = _dates(rows["recorded_on"]) if have_dates else np.arange(len(rows))
    fig = _figure(10, 6.6)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    panels = [
        ("coverage", "template coverage (%)", 100.0, "Share of the template the patient went through"),
        ("mean_confidence", "mean confidence (1 / states²)", 1.0, "Mean alignment confidence"),
        ("mean_deviation_deg", "mean deviation (degrees)", 1.0, "Mean joint deviation on sure frames (lower is better)"),
    ]
    for ax, (col, ylabel, scale, title) in zip(axes[:3], panels, strict=True):
        y = pd.to_numeric(rows.get(col, pd.Series([np.nan] * len(rows))), errors="coerce").to_numpy(np.float64) * scale
        ax.plot(x, y, "o-", color="black", lw=1.4, ms=5)
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if col == "coverage":
            ax.set_ylim(0, 105)
        elif np.isfinite(y).any():
            ax.set_ylim(bottom=0)
    ax = axes[3]
    drawn = False
    if rom is not None and len(rom):
        r = rom[rom["exercise"] == exercise] if "exercise" in rom.columns else rom
        styles = ["-", "--", "-.", ":"]
        markers = ["o", "s", "^", "D", "v", "P"]
        for i, (joint, g) in enumerate(r.groupby("joint", sort=True)):
            g = g.sort_values("recorded_on")
            label = str(g["anatomical"].dropna().iloc[0]) if "anatomical" in g and g["anatomical"].notna().any() else str(joint)
            xr = _dates(g["recorded_on"]) if have_dates else np.arange(len(g))
            line = ax.plot(xr, g["session_range_deg"].to_numpy(np.float64), ls=styles[i % 4], marker=markers[i % 6],
                           lw=1.3, ms=4, label=label, color=f"{0.1 + 0.6 * (i % 4) / 3:.2f}")[0]
            if "template_range_deg" in g:
                tr = float(np.nanmean(g["template_range_deg"].to_numpy(np.float64)))
                if np.isfinite(tr):
                    ax.axhline(tr, color=line.get_color(), lw=0.8, ls=(0, (1, 2)))
            drawn = True
        if drawn:
            ax.legend(fontsize=7, loc="best", title="key joint (dotted: template)", title_fontsize=7)
    if not drawn and "mean_session_range_deg" in rows:
        y = pd.to_numeric(rows["mean_session_range_deg"], errors="coerce").to_numpy(np.float64)
        ax.plot(x, y, "o-", color="black", label="patient (mean of key joints)")
        if "mean_template_range_deg" in rows:
            ax.plot(x, pd.to_numeric(rows["mean_template_range_deg"], errors="coerce").to_numpy(np.float64),
                    ":", color="0.4", label="template")
        ax.legend(fontsize=7)
    ax.set_ylabel("range of motion (degrees)")
    ax.set_title("Range of motion of the key joints", fontsize=9)
    ax.grid(alpha=0.3)
    for a in axes[2:]:
        a.set_xlabel("session date" if have_dates else "session (in order)")
        if have_dates:
            days = np.unique(x)
            if len(days) <= 8:  # one tick per session date
                a.set_xticks(days)
                a.xaxis.set_major_formatter(mdates.DateFormatter("%d %b\n%Y"))
            else:
                loc = mdates.AutoDateLocator(minticks=2, maxticks=6)
                a.xaxis.set_major_locator(loc)
                a.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))
    if have_dates and len(rows) == 1:
        d0 = x[0]
        for a in axes:
            a.set_xlim(d0 - np.timedelta64(3, "D"), d0 + np.timedelta64(3, "D"))
    fig.suptitle(f"Patient {patient}: {exercise}, {len(rows)} session{'s' if len(rows) != 1 else ''} over time",
                 fontsize=11)
    return fig


def progress_figures(data: ProgressReportData) -> dict[str, tuple[str, str, Figure]]:
    """``{"progress-<exercise>": (title, caption, Figure)}``, one per recognised exercise."""
    s = data.sessions
    out = {}
    if s is None or len(s) == 0:
        return out
    for exercise, rows in s[s["exercise"].notna()].groupby("exercise", sort=True):
        out[f"progress-{_slug(exercise)}"] = (
            f"Progress on {exercise}",
            f"{exercise}: coverage, mean confidence, mean deviation and range of motion of the key "
            "joints per session, by date.",
            _progress_figure(data.patient_id, str(exercise), rows, data.rom),
        )
    return out


def render_progress_report(data: ProgressReportData) -> str:
    """One patient's progress report as a self-contained HTML page."""
    e = html.escape
    s = data.sessions if data.sessions is not None else pd.DataFrame()
    parts = [f"<h1>Progress report: patient {e(data.patient_id)}</h1>"]
    dates = s["recorded_on"].dropna() if "recorded_on" in s else pd.Series([], dtype=object)
    parts.append(_meta_table({
        "patient": data.patient_id,
        "sessions": len(s),
        "period": f"{dates.min()} to {dates.max()}" if len(dates) else "no dates",
        "exercises": ", ".join(sorted(map(str, s["exercise"].dropna().unique()))) if "exercise" in s else "",
    }))
    figs = progress_figures(data)
    for fid, (t, c, f) in figs.items():
        parts.append(f"<h2>{e(t)}</h2>")
        parts.append(_img(fid, t, c, f))
    if not figs:
        parts.append("<p>No recognised sessions to plot.</p>")
    if len(s):
        cols = [c for c in ("recorded_on", "session_id", "exercise", "coverage", "mean_confidence",
                            "unsure_share", "mean_deviation_deg", "mean_session_range_deg", "n_feedback") if c in s]
        head = "".join(f"<th>{e(c)}</th>" for c in cols)
        body = []
        for r in s[cols].itertuples(index=False):
            cells = []
            for v in r:
                if isinstance(v, float):
                    cells.append(f'<td class="num">{"–" if v != v else f"{v:.3g}"}</td>')
                else:
                    cells.append(f"<td>{e('–' if v is None or v is pd.NaT else str(v))}</td>")
            body.append("<tr>" + "".join(cells) + "</tr>")
        parts.append("<h2>Sessions</h2>")
        parts.append(f"<table>{'<tr>' + head + '</tr>'}{''.join(body)}</table>")
    return _page(f"Progress report {data.patient_id}", "\n".join(parts))


def write_progress_report(data: ProgressReportData, path) -> Path:
    """Write :func:`render_progress_report` to ``path``. Returns the path."""
    return _write(render_progress_report(data), path)
