"""Recognise which exercise of a template library a session contains, or none (section 6.4).

Public API
----------
- :func:`recognize` : session :class:`~pipeline.bvh.Motion` + :class:`~pipeline.library.Library`
  -> :class:`Recognition`.
- :class:`RecognitionConfig` : the decision rule (``"scored"``, ours, or ``"paper"``) and its
  thresholds; ``RecognitionConfig.paper()`` is the paper's model and rule.
- :data:`RULES`.

Method
------
The library's templates (each trimmed to its active span) are concatenated into one state
space; the Gaussian band never crosses a boundary between exercises and only the uniform floor
lets the path jump between them. The session is decoded once over the whole space (forward
filter and Viterbi). For each exercise we then score the part of the Viterbi path inside it:

- ``path_share``: share of session frames whose state is in this exercise;
- ``coverage``: share of the exercise's template (in 20 equal bins) that the path visits;
  standing or idle frames match the rest pose of every template but cover almost none of it
  (FINDINGS.md item 4);
- ``cost_per_frame``: mean D along the path there (degrees), and ``cost_ratio``: that cost over
  the template's own typical frame-to-frame difference (at least 3 degrees, the order of capture
  noise), so a bad match is recognised whatever the scale of the exercise;
- ``confident_share``: share of those frames whose filter confidence passes the threshold;
- ``movement_ratio``: how much the session moves there against how much the template moves:
  a session standing still can drift through a small exercise's states cheaply.

``score = path_share * coverage * max(0, 1 - cost_ratio)``. The scored rule accepts the best
exercise when its score, coverage, cost ratio and path share pass the thresholds; otherwise the
session matches none. Coverage is deliberately not required to be high: a patient with a
range-of-motion deficit never reaches the template's peak frames. The paper's rule takes the exercise holding most of the Viterbi path, rejecting only
when no exercise holds half of it (the path jumps between templates, Fig. 29).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.align import (
    PoseFeatures,
    config_weights,
    decode,
    difference,
    features,
    resample_index,
)
from pipeline.bvh import Motion
from pipeline.config import RULES, AlignConfig, RecognitionConfig
from pipeline.errors import ParameterError
from pipeline.joints import compared_joints
from pipeline.library import Library, active_span

__all__ = ["RULES", "RecognitionConfig", "Recognition", "recognize", "library_joints"]


@dataclass(frozen=True)
class Recognition:
    """Result of :func:`recognize`.

    Attributes
    ----------
    exercise : str or None
        The recognised exercise, None when the session matches none.
    best_candidate : str
        The best-scoring exercise even when rejected.
    scores : dict
        ``{exercise: {"score", "path_share", "coverage", "cost_per_frame", "cost_ratio",
        "confident_share"}}``.
    margin : float
        Best score minus the runner-up's (paper rule: path shares).
    reason : str
        ``"accepted"`` or why the session was rejected.
    start_frame, end_frame : int or None
        First and last session frame (original rate) whose path is in the exercise.
    segments : tuple of int
        First state of each exercise in the concatenated library (analysis rate).
    state_frames : ndarray [n_states] int64
        For each concatenated state: its template's original frame.
    path : ndarray [n_frames] int64
        Viterbi state per session frame (original rate), concatenated-library states.
    exercise_index : ndarray [n_frames] int64
        Index into ``library.names`` of the exercise each frame's state is in.
    confidence : ndarray [n_frames] float64
    D, posterior : ndarrays or None (``keep_matrices``), analysis rate
    """

    exercise: str | None
    best_candidate: str
    scores: dict
    margin: float
    reason: str
    start_frame: int | None
    end_frame: int | None
    names: tuple[str, ...]
    segments: tuple[int, ...]
    state_frames: np.ndarray = field(repr=False)
    path: np.ndarray = field(repr=False)
    exercise_index: np.ndarray = field(repr=False)
    confidence: np.ndarray = field(repr=False)
    rule: str = "scored"
    D: np.ndarray | None = field(default=None, repr=False)
    posterior: np.ndarray | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        return {
            "exercise": self.exercise,
            "best_candidate": self.best_candidate,
            "margin": round(float(self.margin), 6),
            "reason": self.reason,
            "rule": self.rule,
            "start_frame": self.start_frame,
            "end_frame": self.end_frame,
            "scores": {k: {m: (round(float(v), 6) if np.isfinite(v) else None) for m, v in s.items()} for k, s in self.scores.items()},
        }


def library_joints(library: Library, session: Motion, config: AlignConfig) -> tuple[str, ...]:
    """Compared joints for recognition (:func:`pipeline.joints.compared_joints`): ``config.joints``,
    else the rotating joints that every template and the session share, in the first template's
    order."""
    try:
        return compared_joints(*(t.motion for t in library.templates), session, joints=config.joints)
    except ParameterError as exc:
        if config.joints is not None:
            raise
        raise ParameterError(
            f"{session.source} shares too few rotating joints with the templates in {library.path} ({exc}): "
            "keep one skeleton family per library"
        ) from None


def _self_scale(t: PoseFeatures, w: np.ndarray, distance: str, q: float = 50) -> float:
    """Difference between two frames of one recording: the ``q``-th percentile over frame pairs
    (median by default), degrees."""
    step = max(1, t.n_frames // 300)
    sub = t.take(np.arange(0, t.n_frames, step), t.fps)
    d = difference(sub, sub, w, distance)
    off = d[~np.eye(d.shape[0], dtype=bool)]
    return float(np.percentile(off, q)) if off.size else 1.0


def recognize(session: Motion, library: Library, config: RecognitionConfig | None = None, *, keep_matrices: bool = False) -> Recognition:
    """Decide which exercise of ``library`` the ``session`` contains, or none.

    Parameters
    ----------
    session : Motion
    library : Library
        Templates of the session's skeleton family.
    config : RecognitionConfig, optional
    keep_matrices : bool
        Keep the concatenated D and posterior (for reports).

    Returns
    -------
    Recognition
    """
    config = config or RecognitionConfig()
    ac = config.align
    joints = library_joints(library, session, ac)
    ex = features(session, joints, ac)
    e_idx = resample_index(ex.n_frames, ex.fps, ac.analysis_fps)
    e_fps = ex.fps if len(e_idx) == ex.n_frames else ac.analysis_fps
    exa = ex.take(e_idx, e_fps)
    # One state velocity for the whole space, so every template must share one frame rate: the
    # slowest of the analysis rate and the templates' rates (the paper's model, not rate-aware,
    # keeps every template as recorded and alpha in frames).
    t_rate = ac.analysis_fps
    if ac.rate_aware:
        t_rate = min([ac.analysis_fps or np.inf] + [t.motion.fps for t in library.templates])
    feats_list, starts, state_frames, cyclic, ws = [], [], [], [], []
    n = 0
    for t in library.templates:
        feats = features(t.active, joints, ac)
        t_idx = resample_index(feats.n_frames, feats.fps, t_rate)
        ta = feats.take(t_idx, feats.fps if len(t_idx) == feats.n_frames else t_rate)
        weights = t.settings.weights if t.settings.weights is not None and ac.weights != "equal" else ac.weights
        if isinstance(weights, dict):
            # a sidecar may weigh joints this session lacks: keep the compared ones, and fall back
            # to weights from the template's motion when none is left
            weights = {k: v for k, v in weights.items() if k in joints}
            if sum(weights.values()) <= 0:
                weights = "motion"
        w = config_weights(ta, ac, weights)
        ws.append(w / w.sum() if ac.weights != "equal" else w)
        feats_list.append(ta)
        starts.append(n)
        state_frames.append(t.start + t_idx)
        cyclic.append(bool(t.settings.cyclic or ac.cyclic))
        n += len(t_idx)
    # Each template weighs the joints it moves, mixed half and half with the library's shared
    # weights (a joint matters if it matters to any template), so a template that keeps the left
    # arm still is not blind to a moving left arm, and a template that moves three spine joints
    # by 10 degrees is not drowned by jitter on the joints others move. Measured on the demo
    # exercises and the real takes (README, "Measured choices"): 22 of 27 right, against 19 with
    # fully shared weights and 20 with per-template weights.
    if ac.weights != "equal":
        shared = np.max(ws, axis=0)
        shared = shared / shared.sum()
        mix = config.shared_weight_mix
        ws = [(w + mix * shared) / (1 + mix) for w in ws]
    blocks = [difference(ta, exa, w, ac.distance) for ta, w in zip(feats_list, ws, strict=True)]
    scales = [_self_scale(ta, w, ac.distance) for ta, w in zip(feats_list, ws, strict=True)]
    spreads = [_self_scale(ta, w, ac.distance, q=90) for ta, w in zip(feats_list, ws, strict=True)]
    D = np.vstack(blocks)
    del blocks
    alpha = ac.state_velocity * (t_rate / e_fps if ac.rate_aware else 1.0)
    dec = decode(D, ac, alpha=alpha, segments=starts, cyclic=cyclic, keep_posterior=keep_matrices)
    vpath = dec.viterbi_path
    conf = dec.filter.confidence
    seg_arr = np.asarray(starts)
    which = np.searchsorted(seg_arr, vpath, side="right") - 1
    cols = np.arange(D.shape[1])
    along = D[vpath, cols].astype(np.float64)
    scores = {}
    for k, t in enumerate(library.templates):
        lo = starts[k]
        hi = starts[k + 1] if k + 1 < len(starts) else D.shape[0]
        inside = which == k
        share = float(inside.mean())
        if inside.any():
            n_bins = config.coverage_bins
            bins = np.unique(((vpath[inside] - lo) * n_bins) // max(hi - lo, 1))
            coverage = len(bins) / n_bins
            cost = float(along[inside].mean())
            confident = float((conf[inside] >= ac.confidence_threshold).mean())
        else:
            coverage, cost, confident = 0.0, float("nan"), 0.0
        ratio = cost / max(scales[k], config.cost_floor_deg) if inside.any() else float("inf")
        # how much the session moves where it is matched to this exercise, against how much the
        # template moves (same weights): standing still through a template is no exercise
        moving = _self_scale(exa.take(np.flatnonzero(inside), exa.fps), ws[k], ac.distance, q=90) / max(spreads[k], 1e-9) if inside.sum() > 2 else 0.0
        score = share * coverage * max(0.0, 1.0 - ratio) if inside.any() else 0.0
        scores[t.name] = {
            "score": score,
            "path_share": share,
            "coverage": coverage,
            "cost_per_frame": cost,
            "cost_ratio": ratio,
            "confident_share": confident,
            "movement_ratio": moving,
        }
    names = library.names
    if config.rule == "paper":
        order = sorted(names, key=lambda k: -scores[k]["path_share"])
        best = order[0]
        margin = scores[best]["path_share"] - (scores[order[1]]["path_share"] if len(order) > 1 else 0.0)
        accepted = scores[best]["path_share"] >= config.paper_min_share
        reason = "accepted" if accepted else f"the path jumps between templates (best holds {scores[best]['path_share']:.0%} of it)"
    else:
        order = sorted(names, key=lambda k: (-scores[k]["score"], -scores[k]["path_share"]))
        best = order[0]
        margin = scores[best]["score"] - (scores[order[1]]["score"] if len(order) > 1 else 0.0)
        s = scores[best]
        problems = []
        if s["score"] < config.min_score:
            problems.append(f"score {s['score']:.2f} < {config.min_score}")
        if s["path_share"] < config.min_path_share:
            problems.append(f"path share {s['path_share']:.2f} < {config.min_path_share}")
        if s["coverage"] < config.min_coverage:
            problems.append(f"coverage {s['coverage']:.2f} < {config.min_coverage}")
        if s["movement_ratio"] < config.min_movement:
            problems.append(f"moves too little: {s['movement_ratio']:.2f} of the template's movement < {config.min_movement}")
        if not s["cost_ratio"] <= config.max_cost_ratio:
            problems.append(f"cost ratio {s['cost_ratio']:.2f} > {config.max_cost_ratio}")
        accepted = not problems
        reason = "accepted" if accepted else "; ".join(problems)
    # back to original session frames
    back = np.minimum(np.round(np.arange(session.n_frames) * e_fps / session.fps).astype(np.int64), D.shape[1] - 1) if len(e_idx) != session.n_frames else np.arange(session.n_frames)
    path_o, which_o, conf_o = vpath[back], which[back], conf[back]
    best_k = names.index(best)
    # the exercise's span: confident frames in the exercise, within the session's active span
    # (idle standing before and after matches the template's rest frames confidently)
    a0, a1 = active_span(session, threshold_deg=config.session_activity_deg, smooth_s=config.session_activity_s)
    span = np.zeros(session.n_frames, dtype=bool)
    span[a0:a1] = True
    frames_in = np.flatnonzero((which_o == best_k) & (conf_o >= ac.confidence_threshold) & span)
    if len(frames_in) == 0:
        frames_in = np.flatnonzero(which_o == best_k)
    start = int(frames_in[0]) if len(frames_in) else None
    end = int(frames_in[-1]) if len(frames_in) else None
    return Recognition(
        exercise=best if accepted else None,
        best_candidate=best,
        scores=scores,
        margin=float(margin),
        reason=reason,
        start_frame=start,
        end_frame=end,
        names=names,
        segments=tuple(starts),
        state_frames=np.concatenate(state_frames),
        path=path_o,
        exercise_index=which_o,
        confidence=conf_o,
        rule=config.rule,
        D=D if keep_matrices else None,
        posterior=dec.filter.posterior if keep_matrices else None,
    )

