"""Analyse one session against the template library: recognise, align, compare, phrase feedback.

Public API
----------
- :func:`analyse_session` : Motion + Library -> :class:`SessionAnalysis` (with the result tables).
- :func:`analysis_cost` : what one analysis will hold in memory, estimated from the session's
  and the library's frames before anything is computed (:class:`AnalysisCost`).
- :func:`template_config`, :func:`compare`, :func:`summary`.
- :data:`MODELS`.

The tables conform to :data:`schemas.lake.RESULT_DATASETS`, ``session_id`` and
``analysis_version`` filled with :func:`pipeline.versions.analysis_version` (template library
content hash, config digest, code version), so the paper's model and every changed setting are
stored apart and never overwrite each other.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.align import (
    AlignConfig,
    Alignment,
    align_features,
    features,
    resample_index,
)
from pipeline.config import MODELS, AnalysisConfig, CompareConfig, FreezeConfig
from pipeline.deviations import deviation_summary, joint_deviations
from pipeline.errors import ParameterError
from pipeline.feedback import feedback_messages
from pipeline.joints import pair_joints
from pipeline.library import Library, Template
from pipeline.motion import Motion, check_frame_rate
from pipeline.recognize import Recognition, recognize
from pipeline.rom import range_of_motion
from pipeline.segments import Segment, main_segment
from pipeline.threads import numba_threads
from pipeline.versions import analysis_version, code_version
from pipeline.views import VIEW_SHAPE, view_rows
from schemas import lake as schema

__all__ = ["MODELS", "AnalysisCost", "SessionAnalysis", "analyse_session", "analysis_cost",
           "summary", "template_config", "compare"]  # fmt: skip

#: Peak bytes per (state, frame) cell of the difference matrix, evidence, posterior rows and
#: backpointers, measured with ``ru_maxrss`` on the demo library (27 to 33 bytes per cell for
#: 0.6 to 4 million cells) and rounded up.
BYTES_PER_CELL = 48
#: Bytes per (state, band slot) of the transition band's tiles and normalisers.
BYTES_PER_BAND_CELL = 24


@dataclass
class SessionAnalysis:
    """Everything the nightly job learns about one session.

    Attributes
    ----------
    session_id : str
    analysis_version : str
        The version the results are stored under (:func:`pipeline.versions.analysis_version`).
    model : str
    config : AnalysisConfig
    recognition : Recognition
    alignment : Alignment or None
        The main segment's alignment to its template (None when nothing was recognised).
    template : Template or None
    tables : dict of str -> pyarrow.Table, one per :data:`schemas.lake.RESULT_DATASETS`
    segments : list of SegmentAnalysis
        every segment's analysis (a session of one exercise: one), in the recording's order.
    """

    session_id: str
    analysis_version: str
    model: str
    recognition: Recognition
    alignment: Alignment | None
    template: Template | None
    tables: dict = field(default_factory=dict, repr=False)
    config: AnalysisConfig = field(default_factory=AnalysisConfig, repr=False)
    segments: list = field(default_factory=list, repr=False)

    @property
    def exercise(self) -> str | None:
        return self.recognition.exercise

    @property
    def main(self) -> SegmentAnalysis:
        """The main segment's analysis (:func:`pipeline.segments.main_segment`: most frames)."""
        return _main_part(self.segments, self.recognition)


@dataclass(frozen=True)
class AnalysisCost:
    """What one session's analysis holds in memory, known before it runs.

    Attributes
    ----------
    n_frames : int
        session frames at the analysis rate.
    n_states : int
        template frames decoded against them: the concatenated library (recognition) plus its
        longest template (alignment).
    band_width : int
        transition band slots per state (grows with the ratio of the frame rates).
    bytes : int
        the estimate: ``BYTES_PER_CELL * n_frames * n_states + BYTES_PER_BAND_CELL *
        band_width * n_states``.
    """

    n_frames: int
    n_states: int
    band_width: int
    bytes: int

    @property
    def mib(self) -> float:
        return self.bytes / 2**20


def _n_at(motion: Motion, target_fps: float | None) -> int:
    return len(resample_index(motion.n_frames, motion.fps, target_fps))


def analysis_cost(motion: Motion, library: Library, config: AnalysisConfig | None = None) -> AnalysisCost:
    """Estimate the memory of :func:`analyse_session` from frame counts and rates alone.

    The analysis is dominated by ``[n_states, n_frames]`` arrays at the analysis rate (the
    library against the session), so its cost is bounded by what the recording really is:
    frames, frame rate and the library's frames. Nothing is computed but sizes.
    """
    config = config or AnalysisConfig()
    rcfg, acfg = config.recognition.align, config.alignment
    check_frame_rate(motion)
    n_frames = _n_at(motion, rcfg.analysis_fps)
    e_fps = motion.fps if n_frames == motion.n_frames else rcfg.analysis_fps
    t_rate = rcfg.analysis_fps
    if rcfg.rate_aware:
        t_rate = min([rcfg.analysis_fps or np.inf] + [t.motion.fps for t in library.templates])
    lib_states = sum(_n_at(t.active, t_rate) for t in library.templates)
    longest = max(_n_at(t.active, acfg.analysis_fps) for t in library.templates)
    n_states = lib_states + longest
    frames = max(n_frames, _n_at(motion, acfg.analysis_fps))
    alpha = rcfg.state_velocity * (t_rate / e_fps if rcfg.rate_aware and t_rate else 1.0)
    radius = np.ceil(np.sqrt(124.0 * max(rcfg.sigma2, acfg.sigma2)))
    width = int(np.ceil(alpha + 2 * radius + 1))
    est = BYTES_PER_CELL * frames * n_states + BYTES_PER_BAND_CELL * width * n_states
    return AnalysisCost(n_frames=int(frames), n_states=int(n_states), band_width=width, bytes=int(est))


def _config(config: AnalysisConfig | None, model: str | None) -> AnalysisConfig:
    if config is not None:
        if not isinstance(config, AnalysisConfig):
            raise ParameterError(f"config={config!r}, must be an AnalysisConfig")
        if model is not None and model != config.model:
            raise ParameterError(f"model={model!r} disagrees with config.model={config.model!r}")
        return config
    if model is not None and model not in MODELS:
        raise ParameterError(f"model={model!r}, must be one of {sorted(MODELS)}")
    return AnalysisConfig.for_model(model or "default")


def template_config(base: AlignConfig, template: Template, session: Motion | None = None) -> AlignConfig:
    """The alignment config for one template: its sidecar's joints, weights, cyclic flag and
    state velocity override the base (the paper's model ignores sidecar weights). Sidecar
    weights on joints the session lacks are dropped; when none is left, the template's motion
    decides (as in recognition)."""
    s = template.settings
    kw = {"cyclic": s.cyclic or base.cyclic, "state_velocity": s.state_velocity}
    if s.joints is not None:
        kw["joints"] = s.joints
    if s.weights is not None and base.weights != "equal":
        w = {k: v for k, v in s.weights.items() if session is None or k in session.skeleton}
        if sum(w.values()) > 0:
            kw["weights"] = w
    return replace(base, **kw)


def compare(
    session: Motion,
    template: Motion,
    path: np.ndarray,
    unsure: np.ndarray,
    *,
    exercise: str,
    key_joints=None,
    config: CompareConfig | None = None,
    freeze: FreezeConfig | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Deviations, range of motion and feedback of an aligned session (sections 7, 8.4).

    ``path`` is the matched template frame per session frame (original template frames).
    ``config`` (default :class:`~pipeline.config.CompareConfig`) holds the range-of-motion rules,
    the speaking threshold and the pose faults' smoothing, shortest run and longest gap (seconds,
    turned into frames at the session's frame rate).
    """
    config = config or CompareConfig()
    fps = session.fps
    dev = joint_deviations(session, template, path, unsure=unsure, smooth_s=config.pose_smooth_s)
    rom = range_of_motion(session, template, path, exercise=exercise, key_joints=key_joints, unsure=unsure,
                          config=config, freeze=freeze)  # fmt: skip
    fb = feedback_messages(
        dev,
        rom,
        threshold_deg=config.threshold_deg,
        min_frames=config.min_fault_frames_at(fps),
        max_gap=config.frames_at(config.max_gap_s, fps),
    )
    return dev, rom, fb


def _table(df: pd.DataFrame, name: str, session_id: str, version: str) -> pa.Table:
    sch = schema.RESULT_DATASETS[name]
    df = df.copy()
    df["session_id"] = session_id
    df["analysis_version"] = version
    df = df[[f.name for f in sch]]
    return pa.Table.from_pandas(df, schema=sch, preserve_index=False)


def analyse_session(
    motion: Motion,
    library: Library,
    *,
    session_id: str | None = None,
    config: AnalysisConfig | None = None,
    model: str | None = None,
    keep_matrices: bool = False,
    n_threads: int | None = None,
) -> SessionAnalysis:
    """Recognise the exercise of ``motion``, align it to that template and compare.

    Parameters
    ----------
    motion : Motion
    library : Library
    session_id : str, optional
        Defaults to ``motion.session_id``.
    config : AnalysisConfig, optional
        Every setting of the analysis (default ``AnalysisConfig()``; ``AnalysisConfig.paper()``
        is the paper's model). Its ``templates`` part must be the one ``library`` was loaded with.
    model : {"default", "paper"}, optional
        Shorthand for ``config=AnalysisConfig.for_model(model)``.
    keep_matrices : bool
        Keep D and posteriors on the recognition and alignment (for reports).
    n_threads : int or None
        numba threads for this call (:func:`pipeline.threads.numba_threads`; None: this
        thread's setting, ``NUMBA_NUM_THREADS`` unless changed). Never changes a result.
    """
    with numba_threads(n_threads):
        return _analyse_session(motion, library, session_id=session_id, config=config, model=model, keep_matrices=keep_matrices)


def _analyse_session(motion, library, *, session_id, config, model, keep_matrices) -> SessionAnalysis:
    sid = session_id or motion.session_id
    check_frame_rate(motion)  # a lake from before ingest checked it may hold Frame Time 10000
    config = _config(config, model)
    model = config.model
    if library.config != config.templates:
        raise ParameterError(
            f"the library was loaded with {library.config}, the analysis config says {config.templates}: "
            "load it with load_library(path, config=config.templates)"
        )
    version = analysis_version(library.version, config)
    now = dt.datetime.now(dt.UTC)
    # 1. which exercises the session holds, and where (a session of one exercise: one segment)
    rec = recognize(motion, library, config.recognition, freeze=config.freeze, keep_matrices=keep_matrices, view=VIEW_SHAPE)
    # 2. each segment aligned to its template and compared with it, over its own frames
    parts = [_segment(motion, library, k, seg, rec, config, keep_matrices) for k, seg in enumerate(rec.segments)]
    main = _main_part(parts, rec)
    # 3. the result tables
    tables = _tables(motion, library, rec, parts, config, sid, version, model, now)
    return SessionAnalysis(sid, version, model, rec, main.alignment, main.template, tables, config, parts)


def _main_part(parts: list, rec: Recognition) -> SegmentAnalysis:
    main = main_segment(rec.segments)
    return next(p for p in parts if p.segment is main)


@dataclass
class SegmentAnalysis:
    """One segment's analysis: its alignment to its template over its frames, its comparison.

    ``frames`` are its rows of ``frame_paths`` (recording frames); ``dev``, ``rom``, ``fb``
    its deviations, range of motion and feedback (None when no exercise), frames counted in the
    recording."""

    index: int
    segment: Segment
    template: Template | None
    alignment: Alignment | None
    frames: pd.DataFrame = field(repr=False)
    dev: pd.DataFrame | None = field(default=None, repr=False)
    rom: pd.DataFrame | None = field(default=None, repr=False)
    fb: pd.DataFrame | None = field(default=None, repr=False)


def _segment(motion: Motion, library: Library, k: int, seg: Segment, rec: Recognition, config: AnalysisConfig,
             keep_matrices: bool) -> SegmentAnalysis:  # fmt: skip
    a, b = seg.span_start, seg.span_stop
    part = motion.part(a, b)
    frame = np.arange(a, b, dtype=np.int32)
    time_s = frame * motion.frame_time
    if seg.exercise is None:  # no exercise: not aligned, so every frame is unsure
        n = b - a
        frames = pd.DataFrame({
            "segment": np.full(n, k, dtype=np.int32), "frame": frame, "time_s": time_s,
            "exercise": pd.Series([None] * n, dtype=object), "template_frame": pd.array([None] * n, dtype="Int32"),
            "filtered_template_frame": pd.array([None] * n, dtype="Int32"), "dtw_template_frame": pd.array([None] * n, dtype="Int32"),
            "confidence": rec.confidence[a:b], "max_probability": np.full(n, np.nan), "difference": np.full(n, np.nan),
            "unsure": np.ones(n, dtype=bool),
        })  # fmt: skip
        return SegmentAnalysis(k, seg, None, None, frames)
    template = library.templates[seg.decision.take]
    cfg = template_config(config.alignment, template, part)
    active = template.active
    joints = pair_joints(active, part, cfg.joints)
    alignment = align_features(features(active, joints, cfg), features(part, joints, cfg), cfg, keep_matrices=keep_matrices,
                               view=VIEW_SHAPE)
    path = alignment.viterbi_path + template.start
    frames = pd.DataFrame({
        "segment": np.full(b - a, k, dtype=np.int32), "frame": frame, "time_s": time_s, "exercise": seg.exercise,
        "template_frame": path.astype(np.int32),
        "filtered_template_frame": (alignment.filtered_path + template.start).astype(np.int32),
        "dtw_template_frame": (alignment.dtw_path + template.start).astype(np.int32),
        "confidence": alignment.confidence, "max_probability": alignment.max_probability,
        "difference": alignment.difference, "unsure": alignment.unsure,
    })  # fmt: skip
    dev, rom, fb = compare(part, template.motion, path, alignment.unsure, exercise=seg.exercise,
                           key_joints=template.settings.key_joints, config=config.compare, freeze=config.freeze)  # fmt: skip
    if a:  # frames of the part -> frames of the recording
        dev = dev.assign(frame=dev["frame"] + a)
        rom = rom.assign(frame_start=rom["frame_start"] + a, frame_end=rom["frame_end"] + a)
        fb = fb.assign(frame_start=fb["frame_start"] + a, frame_end=fb["frame_end"] + a)
    return SegmentAnalysis(k, seg, template, alignment, frames, dev, rom, fb)


def _coverage(rec: Recognition, library: Library, exercise: str, lo: int, hi: int, n_bins: int) -> float:
    """The share of ``exercise``'s template, in ``n_bins`` equal bins, the concatenated-library
    path visits over frames ``[lo, hi)``, on the take the path holds most there (the whole
    recording: the recognition's own ``coverage``)."""
    which, path = rec.exercise_index[lo:hi], rec.path[lo:hi]
    ks = [k for k, t in enumerate(library.templates) if t.exercise == exercise]
    k = max(ks, key=lambda k: int((which == k).sum()))
    inside = which == k
    if not inside.any():
        return 0.0
    first = rec.block_starts[k]
    last = rec.block_starts[k + 1] if k + 1 < len(rec.block_starts) else len(rec.state_frames)
    return len(np.unique(((path[inside] - first) * n_bins) // max(last - first, 1))) / n_bins


def _segment_row(p: SegmentAnalysis, motion: Motion, library: Library, rec: Recognition, rec_cfg) -> dict:
    seg, d = p.segment, p.segment.decision
    best = d.scores.get(d.best, {})
    conf = p.frames["confidence"].to_numpy(dtype=np.float64)
    conf = conf[np.isfinite(conf)]
    reps = None
    if seg.exercise is not None:
        reps = int(p.rom.groupby("joint")["repetition"].nunique().max()) if p.rom is not None and len(p.rom) else 0
    return {
        "segment": p.index, "start_frame": seg.start, "end_frame": seg.stop - 1,
        "span_start_frame": seg.span_start, "span_end_frame": seg.span_stop - 1,
        "start_s": seg.start * motion.frame_time, "end_s": seg.stop * motion.frame_time,
        "exercise": seg.exercise, "best_candidate": d.best,
        "template": p.template.name if p.template is not None else None, "n_repetitions": reps, "n_bouts": len(seg.bouts),
        "score": best.get("score"), "distance_ratio": best.get("distance_ratio"),
        "coverage": _coverage(rec, library, d.best, seg.span_start, seg.span_stop, rec_cfg.coverage_bins),
        "mean_confidence": float(conf.mean()) if conf.size else None,
        "unsure_share": float(p.frames["unsure"].mean()) if len(p.frames) else None,
        "structure": d.structure or None, "reason": d.reason,
    }  # fmt: skip


def _tables(motion, library, rec, parts, config, sid, version, model, now) -> dict:
    n = motion.n_frames
    frame_paths = pd.concat([p.frames for p in parts], ignore_index=True)
    best = rec.scores[rec.best_candidate]
    confidence = frame_paths["confidence"].to_numpy(dtype=np.float64)
    finite = np.isfinite(confidence)
    recog = pd.DataFrame([{
        "exercise": rec.exercise, "best_candidate": rec.best_candidate, "template": rec.template, "structure": rec.structure,
        "score": best["score"], "margin": rec.margin, "coverage": best["coverage"], "confident_share": best["confident_share"],
        "cost_per_frame": best["cost_per_frame"], "start_frame": rec.start_frame, "end_frame": rec.end_frame,
        "n_segments": len(parts),
        "path_mean_confidence": float(confidence[finite].mean()) if finite.any() else None,
        "path_unsure_share": float(frame_paths["unsure"].mean()) if n else None,
        "reason": rec.reason, "library_version": library.version, "config_digest": config.digest(),
        "code_version": code_version(), "config": config.canonical_json(), "model": model, "decided_at": now,
    }])  # fmt: skip
    recog["start_frame"] = recog["start_frame"].astype("Int32")
    recog["end_frame"] = recog["end_frame"].astype("Int32")
    recog["n_segments"] = recog["n_segments"].astype(np.int32)
    scores = pd.DataFrame(
        [{"exercise": k, **{m: v for m, v in s.items() if m in ("score", "distance", "compatible", "coverage", "confident_share", "path_share", "cost_per_frame")}} for k, s in rec.scores.items()]
    )
    segs = pd.DataFrame([_segment_row(p, motion, library, rec, config.recognition) for p in parts])
    for c in ("segment", "start_frame", "end_frame", "span_start_frame", "span_end_frame", "n_bouts"):
        segs[c] = segs[c].astype(np.int32)
    segs["n_repetitions"] = segs["n_repetitions"].astype("Int32")

    def stacked(name: str, rows: list) -> pd.DataFrame:
        """Each segment's rows of result ``name``, saying their segment (no rows: an empty table)."""
        got = [df.assign(segment=np.int32(k)) for k, df in rows if df is not None]
        if not got:
            return pd.DataFrame({f.name: pd.Series(dtype=object) for f in schema.RESULT_DATASETS[name]})
        return pd.concat(got, ignore_index=True)

    dev = stacked("joint_deviations", [(p.index, p.dev) for p in parts])
    summary = stacked("joint_deviation_summary", [(p.index, None if p.dev is None else deviation_summary(p.dev)) for p in parts])
    rom = stacked("range_of_motion", [(p.index, p.rom) for p in parts])
    fb = stacked("feedback", [(p.index, p.fb) for p in parts])
    return {
        "session_segments": _table(segs, "session_segments", sid, version),
        "recognitions": _table(recog, "recognitions", sid, version),
        "recognition_scores": _table(scores, "recognition_scores", sid, version),
        "frame_paths": _table(frame_paths, "frame_paths", sid, version),
        "joint_deviations": _table(dev, "joint_deviations", sid, version),
        "joint_deviation_summary": _table(summary, "joint_deviation_summary", sid, version),
        "range_of_motion": _table(rom, "range_of_motion", sid, version),
        "feedback": _table(fb, "feedback", sid, version),
        "session_views": _table(view_rows(motion.n_frames, rec, [(p.index, p.segment.span_start, p.template.start if p.template else 0, p.alignment) for p in parts]),
                                "session_views", sid, version),
    }


def summary(analysis: SessionAnalysis) -> dict:
    """A small JSON-able summary (what a flow task returns)."""
    rec = analysis.recognition
    fb = analysis.tables["feedback"]
    return {
        "session_id": analysis.session_id,
        "analysis_version": analysis.analysis_version,
        "exercise": rec.exercise,
        "best_candidate": rec.best_candidate,
        "reason": rec.reason,
        "n_feedback": fb.num_rows,
        "scores": json.loads(json.dumps(rec.to_json()["scores"])),
    }
