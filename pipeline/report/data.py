"""Session and progress report data: plain arrays and tables, assembled from the analysis.

No drawing here (no matplotlib): :mod:`pipeline.report.session` and
:mod:`pipeline.report.progress` draw these, :mod:`pipeline.report.html` writes the pages.

Public API
----------
- :class:`SessionReportData` : everything a session report draws (plain arrays and tables).
- :class:`PoseMoment` : a patient pose and its matched template pose, as joint positions.
- :class:`ProgressReportData` : one patient's sessions and key-joint range of motion.
- :func:`session_report_data` : build :class:`SessionReportData` from the stored rows of an
  analysis (or an :class:`~pipeline.align.Alignment` in memory) and the two motions.
- :func:`pose_moments` : the moments of largest deviation, posed by forward kinematics.
- :func:`range_moments` : the patient's and the template's extremes of a range-of-motion message.
- :func:`deviation_matrix` : JOINT_DEVIATIONS rows -> ``[n_joints, n_frames]`` angles.
- :func:`scores_frame` : recognition scores as a DataFrame with an ``exercise`` column.
- :func:`views_by_kind` : SESSION_VIEWS rows as the pictures a report draws.

Conventions
-----------
Time is axis 0 of per-frame arrays; matrices are ``[n_states, n_frames]`` (template frame down,
exercise frame across). Frames are frames of the *original* recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pipeline.align import AlignConfig
from pipeline.errors import ParameterError

__all__ = [
    "PoseMoment",
    "ProgressReportData",
    "SessionReportData",
    "deviation_matrix",
    "views_by_kind",
    "pose_moments",
    "range_moments",
    "scores_frame",
    "session_report_data",
]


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
    views : dict, ``{"difference" | "posterior" | "library": row}``, each a
        :data:`schemas.lake.SESSION_VIEWS` row as a dict (its ``png``, extents and value scale):
        the pictures of the main segment's D and posterior and of the library posterior
    viterbi_path, filtered_path : ndarray [shape=(n_frames,)] int, template frame per session frame
    confidence : ndarray [shape=(n_frames,)], 1/var of the state index, 1/states^2
    unsure : ndarray [shape=(n_frames,)] bool
    confidence_threshold : float, 1/states^2
    deviation : ndarray [shape=(n_joints, n_frames)] or None, degrees (NaN: unmatched)
    deviation_joints : list of str, row labels of ``deviation``
    scores : DataFrame or None, one row per candidate exercise: ``exercise``, ``score`` and any of
        ``coverage``, ``path_share``, ``cost_per_frame``
    recognised : str or None, the recognised exercise (None: rejected)
    feedback : DataFrame or None, FEEDBACK rows (frame_start, frame_end, joint, degrees, text, kind)
    poses : list of PoseMoment
    meta : dict, shown in the header (patient, date, library version, model, ...)
    segments : DataFrame or None, SESSION_SEGMENTS rows (segment, start_frame, end_frame,
        start_s, end_s, exercise, template, n_repetitions, coverage, mean_confidence, ...): a
        routine's exercises; the figures are drawn for the main segment (most frames)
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
    template_offset: int = 0
    views: dict = field(default_factory=dict)
    deviation: np.ndarray | None = None
    deviation_joints: list = field(default_factory=list)
    scores: pd.DataFrame | None = None
    recognised: str | None = None
    feedback: pd.DataFrame | None = None
    poses: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    segments: pd.DataFrame | None = None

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
    codes, joints = pd.factorize(deviations["joint"].to_numpy(dtype=object), sort=False)  # first-seen order
    names: list = [None] * len(joints)
    if label in deviations.columns:
        first = pd.Series(deviations[label].to_numpy(dtype=object)).groupby(codes).first()  # first non-null
        for k, a in first.items():
            names[int(k)] = a
    labels = [f"{a} ({j})" if isinstance(a, str) and a else str(j) for a, j in zip(names, joints, strict=True)]
    m = np.full((len(joints), n_frames), np.nan)
    f = deviations["frame"].to_numpy(np.int64)
    ok = (f >= 0) & (f < n_frames)
    m[codes[ok], f[ok]] = deviations["angle_deg"].to_numpy(np.float64)[ok]
    return m, labels


def _skeleton_points(motion, frames: np.ndarray):
    """Joint and End Site positions (root motion removed) and bone index pairs."""
    from pipeline.kinematics import body_kinematics

    k = body_kinematics(motion)  # every frame once per Motion: a report poses several
    frames = np.asarray(frames, dtype=np.int64)
    n_j = motion.n_joints
    pts = np.concatenate([k.positions[frames], k.end_sites[frames]], axis=1)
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
    from pipeline.kinematics import body_kinematics

    # the session's kinematics are those its poses are drawn from; the template's series is
    # memoised on it (one library serves many reports)
    s_series, t_series = joint_series(session, positions=body_kinematics(session).positions), joint_series(template)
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


def _views_of(recognition, alignment, template_start: int, frame_offset: int, n_frames: int) -> dict:
    """The pictures an analysis made (``views``), or made here from matrices it kept
    (``keep_matrices``): ``{kind: SESSION_VIEWS row}``."""
    from types import SimpleNamespace

    from pipeline.views import view_of, view_rows

    rec = None
    if recognition is not None:
        v = getattr(recognition, "views", None)
        P = getattr(recognition, "posterior", None)
        if not v and P is not None:
            v = {"posterior": view_of(P, "max")}
        if v:
            rec = SimpleNamespace(views=v, names=tuple(getattr(recognition, "names", ())),
                                  block_starts=tuple(getattr(recognition, "block_starts", ())),
                                  path=np.asarray(getattr(recognition, "path", np.zeros(n_frames, dtype=np.int64))))  # fmt: skip
    aligned = []
    if alignment is not None:
        al = alignment
        if not getattr(al, "views", None) and al.D is not None and al.posterior is not None:
            al = SimpleNamespace(views={"difference": view_of(al.D, "min"), "posterior": view_of(al.posterior, "max")},
                                 exercise_index=al.exercise_index, template_index=al.template_index)  # fmt: skip
        aligned.append((0, frame_offset, template_start, al))
    return views_by_kind(view_rows(n_frames, rec, aligned), segment=0)


def views_by_kind(rows: pd.DataFrame | None, *, segment: int | None) -> dict:
    """SESSION_VIEWS rows -> ``{kind: row dict}``: the library view and ``segment``'s pictures."""
    if rows is None or not len(rows):
        return {}
    out = {}
    for r in rows.to_dict("records"):
        seg = r.get("segment")
        if r["view"] == "library" or (segment is not None and seg is not None and not pd.isna(seg) and int(seg) == segment):
            out[r["view"]] = r
    return out


def session_report_data(
    session,
    template,
    alignment=None,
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
    segments: pd.DataFrame | None = None,
    frame_offset: int = 0,
    frame_paths: pd.DataFrame | None = None,
    views: pd.DataFrame | None = None,
    segment: int | None = None,
    confidence_threshold: float | None = None,
) -> SessionReportData:
    """Collect a session report's data: from an analysis in memory, or from its stored rows.

    Either ``alignment`` (an analysis just run) or ``frame_paths`` (the stored rows) gives the
    per-frame paths; ``views`` (stored SESSION_VIEWS rows) or the alignment's and recognition's
    own pictures (or matrices kept with ``keep_matrices``) give the matrices' pictures.

    Parameters
    ----------
    session : Motion
    template : Motion or None, the whole template recording (None when nothing was recognised)
    alignment : Alignment or None, from aligning ``session`` (its frames from ``frame_offset``)
        to ``template``'s frames ``[template_start, ...)``
    template_start : int, template frame of the alignment's template frame 0 (the active span)
    deviations : DataFrame, optional, JOINT_DEVIATIONS rows (template frames of the whole
        template); default: computed from the Viterbi path
    scores : DataFrame or ``Recognition.scores`` dict, optional
    recognition : Recognition, optional; its library picture (``views``, or its kept posterior)
        is drawn, and its scores when ``scores`` is None
    recognised, feedback, meta, segments : see :class:`SessionReportData`
    frame_offset : int, the session frame of the alignment's first frame (a routine's main
        segment is aligned over its own span); frames outside it are unmatched and unsure
    frame_paths : DataFrame, optional, FRAME_PATHS rows of the session (instead of ``alignment``)
    views : DataFrame, optional, SESSION_VIEWS rows of the session
    segment : int, optional, the main segment (the rows of ``frame_paths`` and ``views`` drawn)
    confidence_threshold : float, optional, with ``frame_paths`` (default ``AlignConfig()``'s)
    """
    n = session.n_frames
    if scores is None and recognition is not None:
        scores = getattr(recognition, "scores", None)
    if views is not None:
        pictures = views_by_kind(views, segment=segment)
    else:
        pictures = _views_of(recognition, alignment, template_start, frame_offset, n)
    common = dict(
        session_id=session_id,
        fps=float(session.fps),
        scores=scores_frame(scores) if scores is not None else None,
        recognised=recognised,
        feedback=feedback,
        meta=dict(meta or {}),
        segments=segments,
        views=pictures,
    )
    threshold = float(confidence_threshold if confidence_threshold is not None else AlignConfig().confidence_threshold)
    mine = None
    if frame_paths is not None and template is not None and len(frame_paths):
        fp = frame_paths
        if segment is not None and "segment" in fp:
            fp = fp[fp["segment"] == segment]
        mine = fp[fp["template_frame"].notna()]
    if (alignment is None and (mine is None or not len(mine))) or template is None:
        conf = np.asarray(getattr(recognition, "confidence", np.full(n, np.nan)), dtype=np.float64)
        if frame_paths is not None and len(frame_paths) == n:
            conf = frame_paths.sort_values("frame")["confidence"].to_numpy(np.float64, na_value=np.nan)
        return SessionReportData(
            template_name=template_name or "none",
            template_fps=float(session.fps),
            n_template_frames=1,
            viterbi_path=np.full(n, -1, dtype=np.int64),
            filtered_path=np.full(n, -1, dtype=np.int64),
            confidence=conf,
            unsure=np.ones(n, dtype=bool),
            confidence_threshold=threshold,
            **{**common, "views": {k: v for k, v in pictures.items() if k == "library"}},
        )
    start = int(template_start)

    def placed(frames, values, fill, dtype):  # per-frame values in place in the recording
        out = np.full(n, fill, dtype=dtype)
        f = np.asarray(frames, dtype=np.int64)
        ok = (f >= 0) & (f < n)
        out[f[ok]] = np.asarray(values)[ok]
        return out

    if alignment is not None:
        off, m = int(frame_offset), len(alignment.viterbi_path)
        if off < 0 or off + m > n:
            raise ParameterError(f"alignment has {m} frames from frame {off}, session {session_id!r} has {n}")
        frames = np.arange(off, off + m)
        path = placed(frames, np.asarray(alignment.viterbi_path, dtype=np.int64) + start, -1, np.int64)
        filtered = placed(frames, np.asarray(alignment.filtered_path, dtype=np.int64) + start, -1, np.int64)
        confidence = placed(frames, np.asarray(alignment.confidence, dtype=np.float64), np.nan, np.float64)
        unsure = placed(frames, np.asarray(alignment.unsure, dtype=bool), True, bool)
        threshold = float(alignment.config.confidence_threshold)
    else:
        frames = mine["frame"].to_numpy(np.int64)
        path = placed(frames, mine["template_frame"].to_numpy(np.int64), -1, np.int64)
        filtered = placed(frames, mine["filtered_template_frame"].to_numpy(np.int64, na_value=-1), -1, np.int64)
        confidence = placed(frames, mine["confidence"].to_numpy(np.float64, na_value=np.nan), np.nan, np.float64)
        unsure = placed(frames, mine["unsure"].to_numpy(bool), True, bool)
    if deviations is None:
        from pipeline.deviations import joint_deviations

        deviations = joint_deviations(session, template, path, unsure=unsure)
    dev, labels = deviation_matrix(deviations, n)
    skel_names = [str(j) for j in pd.unique(deviations["joint"].to_numpy(dtype=object))] if len(deviations) else []
    peaks = range_moments(session, template, feedback, n=1)
    poses = pose_moments(
        session, template, path, dev, labels, unsure=unsure, n=max(1, n_moments - len(peaks)), skeleton_joints=skel_names
    ) if len(labels) else []
    matched = path[path >= 0]
    n_span = int(matched.max() - start + 1) if len(matched) else template.n_frames - start
    return SessionReportData(
        template_name=template_name or "template",
        template_fps=float(template.fps),
        n_template_frames=max(n_span, 1),
        viterbi_path=path,
        filtered_path=filtered,
        confidence=confidence,
        unsure=unsure,
        confidence_threshold=threshold,
        template_offset=start,
        deviation=dev,
        deviation_joints=labels,
        poses=peaks + poses,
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


@dataclass
class ProgressReportData:
    """One patient's progress.

    Attributes
    ----------
    patient_id : str
    sessions : DataFrame, ``patient_progress`` rows (recorded_on, exercise, session_id, coverage,
        mean_confidence, mean_deviation_deg, mean_session_peak_deg, mean_template_peak_deg, ...)
    rom : DataFrame or None, one row per session and key joint: session_id, recorded_on, exercise,
        joint, anatomical (optional), session_peak_deg, template_peak_deg (the range of motion:
        peak from each recording's neutral pose, degrees, means over repetitions)
    """

    patient_id: str
    sessions: pd.DataFrame
    rom: pd.DataFrame | None = None
