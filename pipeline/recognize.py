"""Recognise which exercise of a template library a session contains, or none (section 6.4).

Public API
----------
- :func:`recognize` : session :class:`~pipeline.motion.Motion` + :class:`~pipeline.library.Library`
  -> :class:`Recognition`.
- :func:`library_joints` : the joints the concatenated-library decode compares.
- :class:`RecognitionConfig` (in :mod:`pipeline.config`) : the rule (``"motion"``, ours, or
  ``"paper"``) and its settings; ``RecognitionConfig.paper()`` is the paper's model and rule.
- :data:`RULES`.

The decode (kept from the paper)
--------------------------------
The library's templates (each trimmed to its active span) are concatenated into one state
space; the Gaussian band never crosses a boundary between templates and only the uniform floor
lets the path jump between them. The session is decoded once over the whole space (forward
filter and Viterbi). Per exercise we keep what the path does there: ``path_share`` (share of
session frames whose state is in it), ``coverage`` (share of its template, in equal bins, the
path visits), ``cost_per_frame`` (mean D there, degrees), ``confident_share``. These are stored
and drawn in the reports. The paper's rule takes the exercise holding most of the path,
rejecting only when none holds half of it (the path jumps between templates, Fig. 29).

How we decide (rule ``"motion"``)
---------------------------------
Pose distances summed over joints do not survive a patient who moves unlike the therapist:
on real takes in six styles the pose difference between two styles of one action was as large
as between two actions (FINDINGS.md 8). So the decision compares what a change of style keeps:

1. The session is cut into bouts between freezes (:func:`pipeline.signature.activity_bouts`: a
   patient pausing between repetitions); each bout's active span gets a motion signature
   (:func:`pipeline.signature.signature`) and so does each template.
2. Structure first: an exercise is a candidate only when one of its takes moves the same limbs,
   travels or stays in place and turns the same way as the session's longest bout
   (:func:`pipeline.signature.structure`). A left-hand wave is not a right-hand wave, a turn to the
   left is not a walk, whatever their size or speed. No candidate: the session matches none.
3. Among the candidates, the nearest signature wins: an L1 distance in which every feature is
   divided by its spread over the library's templates and every feature group weighs the same
   (the bouts' distances averaged by length). ``score = 1 / (1 + distance)``.
4. The winner is still refused when its distance exceeds ``max_distance_ratio`` times the
   distance between that exercise and its nearest same-structure neighbour in the library: the
   threshold comes from the library itself, not from a benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.align import DifferenceBlocks, config_weights, decode, features, resample_index
from pipeline.config import RULES, AlignConfig, FreezeConfig, RecognitionConfig
from pipeline.errors import ParameterError
from pipeline.joints import compared_joints
from pipeline.library import Library, active_span
from pipeline.motion import Motion
from pipeline.segments import (
    Decision,
    Segment,
    SignatureModel,
    bout_signatures,
    cut_points,
    main_segment,
    rest_points,
    segments,
    splice_points,
)
from pipeline.signature import activity_bouts, freezes

__all__ = ["RULES", "RecognitionConfig", "Recognition", "recognize", "library_joints"]


@dataclass(frozen=True)
class Recognition:
    """Result of :func:`recognize`.

    Attributes
    ----------
    exercise : str or None
        The recognised exercise, None when the session matches none.
    best_candidate : str
        The nearest exercise even when rejected.
    template : str
        The take of ``best_candidate`` the session is nearest to (the one to align to).
    scores : dict
        ``{exercise: {"score", "distance", "distance_ratio", "compatible", "path_share",
        "coverage", "cost_per_frame", "confident_share"}}``; ``distance`` is the signature
        distance and ``distance_ratio`` that over the library's own spread there (NaN for the
        paper's rule), ``compatible`` whether the exercise has the session's structure.
    margin : float
        Best score minus the runner-up's (paper rule: path shares).
    reason : str
        ``"accepted"`` or why the session was rejected.
    structure : str
        What the session does, in words (``"moves left arm, stays in place"``).
    start_frame, end_frame : int or None
        First and last session frame (original rate) whose path is in the exercise.
    names : tuple of str
        The concatenated library's templates, in order.
    block_starts : tuple of int
        First state of each template in the concatenated library (analysis rate).
    state_frames : ndarray [n_states] int64
        For each concatenated state: its template's original frame.
    path : ndarray [n_frames] int64
        Viterbi state per session frame (original rate), concatenated-library states.
    exercise_index : ndarray [n_frames] int64
        Index into ``names`` of the template each frame's state is in.
    confidence : ndarray [n_frames] float64
    n_bouts : int
        Bouts of movement between freezes (rule ``"motion"``; 1 otherwise).
    segments : tuple of :class:`~pipeline.segments.Segment`
        The session cut into the exercises it holds (:func:`pipeline.segments.segments`): one
        for a session of one exercise (the fields above are its decision), several for a
        routine (the fields above are its main segment's: :func:`pipeline.segments.main_segment`).
    D, posterior : ndarrays or None (``keep_matrices``), analysis rate
    views : dict or None, pictures of the concatenated D and posterior at the analysis rate
        (``{"difference", "posterior"}`` -> :class:`pipeline.views.MatrixView`), with ``view``
    """

    exercise: str | None
    best_candidate: str
    template: str
    scores: dict
    margin: float
    reason: str
    structure: str
    start_frame: int | None
    end_frame: int | None
    names: tuple[str, ...]
    block_starts: tuple[int, ...]
    state_frames: np.ndarray = field(repr=False)
    path: np.ndarray = field(repr=False)
    exercise_index: np.ndarray = field(repr=False)
    confidence: np.ndarray = field(repr=False)
    rule: str = "motion"
    n_bouts: int = 1
    segments: tuple = field(default=(), repr=False)
    D: np.ndarray | None = field(default=None, repr=False)
    posterior: np.ndarray | None = field(default=None, repr=False)
    views: dict | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        def num(v):
            if isinstance(v, (bool, np.bool_)):
                return bool(v)
            return round(float(v), 6) if np.isfinite(v) else None

        return {
            "exercise": self.exercise,
            "best_candidate": self.best_candidate,
            "template": self.template,
            "margin": round(float(self.margin), 6),
            "reason": self.reason,
            "structure": self.structure,
            "rule": self.rule,
            "n_bouts": self.n_bouts,
            "start_frame": self.start_frame,
            "end_frame": self.end_frame,
            "scores": {k: {m: num(v) for m, v in s.items()} for k, s in self.scores.items()},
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


def _decode(session: Motion, library: Library, config: RecognitionConfig, keep_matrices: bool, view=None):
    """The concatenated-library decode and what its path does in each template."""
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
    # Each template weighs the joints it moves, mixed with the library's shared weights (a joint
    # matters if it matters to any template), so a template that keeps the left arm still is not
    # blind to a moving left arm.
    if ac.weights != "equal":
        shared = np.max(ws, axis=0)
        shared = shared / shared.sum()
        mix = config.shared_weight_mix
        ws = [(w + mix * shared) / (1 + mix) for w in ws]
    # the library x session difference matrix is made a block of frames at a time (memory
    # bounded whatever the library's size); whole only when a report keeps it
    blocks = DifferenceBlocks(tuple(feats_list), tuple(ws), exa, ac.distance)
    D = blocks.materialise() if keep_matrices else blocks
    alpha = ac.state_velocity * (t_rate / e_fps if ac.rate_aware else 1.0)
    dec = decode(D, ac, alpha=alpha, segments=starts, cyclic=cyclic, keep_posterior=keep_matrices, view=view)
    vpath = dec.viterbi_path
    conf = dec.filter.confidence
    which = np.searchsorted(np.asarray(starts), vpath, side="right") - 1
    along = blocks.along(vpath)
    per_template = []
    for k in range(len(library.templates)):
        lo = starts[k]
        hi = starts[k + 1] if k + 1 < len(starts) else blocks.n_states
        inside = which == k
        if inside.any():
            n_bins = config.coverage_bins
            coverage = len(np.unique(((vpath[inside] - lo) * n_bins) // max(hi - lo, 1))) / n_bins
            cost = float(along[inside].mean())
            confident = float((conf[inside] >= ac.confidence_threshold).mean())
        else:
            coverage, cost, confident = 0.0, float("nan"), 0.0
        per_template.append({"path_share": float(inside.mean()), "coverage": coverage, "cost_per_frame": cost,
                             "confident_share": confident, "frames": int(inside.sum())})  # fmt: skip
    back = (
        np.minimum(np.round(np.arange(session.n_frames) * e_fps / session.fps).astype(np.int64), blocks.n_frames - 1)
        if len(e_idx) != session.n_frames
        else np.arange(session.n_frames)
    )
    return {
        "D": D, "dec": dec, "starts": starts, "state_frames": np.concatenate(state_frames),
        "per_template": per_template, "path": vpath[back], "which": which[back], "conf": conf[back],
    }  # fmt: skip


def _exercise_shares(library: Library, per_template: list[dict]) -> dict[str, dict]:
    """Path statistics per exercise: shares add up over its takes, the rest from its busiest take."""
    out = {}
    for ex in library.exercises:
        ks = [k for k, t in enumerate(library.templates) if t.exercise == ex]
        best = max(ks, key=lambda k: per_template[k]["frames"])
        row = dict(per_template[best])
        row["path_share"] = float(sum(per_template[k]["path_share"] for k in ks))
        row.pop("frames")
        out[ex] = row
    return out


def recognize(session: Motion, library: Library, config: RecognitionConfig | None = None, *,
              freeze: FreezeConfig | None = None, keep_matrices: bool = False,
              view: tuple[int, int] | None = None) -> Recognition:  # fmt: skip
    """Decide which exercise of ``library`` the ``session`` contains, or none.

    Parameters
    ----------
    session : Motion
    library : Library
        Templates of the session's skeleton family.
    config : RecognitionConfig, optional
    freeze : FreezeConfig, optional
        what a freeze between the session's bouts is (:attr:`AnalysisConfig.freeze`).
    keep_matrices : bool
        Keep the concatenated D and posterior (for reports).
    view : (int, int), optional
        Keep pictures of them of at most (rows, columns) instead (``Recognition.views``).

    Returns
    -------
    Recognition
    """
    config = config or RecognitionConfig()
    out = _decode(session, library, config, keep_matrices, view)
    stats = _exercise_shares(library, out["per_template"])
    n = session.n_frames
    if config.rule == "paper":
        order = sorted(library.exercises, key=lambda e: -stats[e]["path_share"])
        best = order[0]
        margin = stats[best]["path_share"] - (stats[order[1]]["path_share"] if len(order) > 1 else 0.0)
        accepted = stats[best]["path_share"] >= config.paper_min_share
        reason = "accepted" if accepted else f"the path jumps between templates (best holds {stats[best]['path_share']:.0%} of it)"
        scores = {e: {"score": stats[e]["path_share"], "distance": float("nan"), "distance_ratio": float("nan"), "compatible": True, **stats[e]}
                  for e in library.exercises}  # fmt: skip
        takes = [k for k, t in enumerate(library.templates) if t.exercise == best]
        take = max(takes, key=lambda k: out["per_template"][k]["frames"])
        decision = Decision(best, take, accepted, reason, "", scores, float(margin), 1)
        parts = [Segment(0, n, 0, n, decision, ((0, n),))]
    else:
        freeze = freeze or FreezeConfig()
        model = SignatureModel(library, config)
        bouts = activity_bouts(session, freeze, min_bout_s=config.motion.min_bout_s)
        if config.segments.enabled:
            names = np.array([t.exercise for t in library.templates])
            cuts = cut_points(names[out["which"]], bouts, session.fps, config)
            rests = rest_points(session, bouts, freezes(session, freeze), config)
            parts = segments(session, model, bouts, cuts, stats, rests=rests, splices=splice_points(session, bouts, config))
        else:
            parts = [Segment(bouts[0][0], bouts[-1][1], 0, n, model.decide(bout_signatures(session, config, bouts), stats), tuple(bouts))]
    main = main_segment(parts)
    d = main.decision
    if len(parts) == 1:
        # the exercise's span: the paper's rule, confident frames in the exercise within the
        # session's active span (idle standing before and after matches the template's rest
        # frames confidently); the motion rule judged the whole active session (every bout),
        # so the exercise spans it (the path may wander into a like template for a repetition
        # or two, which would cut repetitions off the alignment)
        a0, a1 = active_span(session, threshold_deg=config.session_activity_deg, smooth_s=config.session_activity_s)
        ks = np.array([t.exercise == d.best for t in library.templates])
        in_best = ks[out["which"]]
        span = np.zeros(n, dtype=bool)
        span[a0:a1] = True
        if config.rule == "paper":
            frames_in = np.flatnonzero(in_best & (out["conf"] >= config.align.confidence_threshold) & span)
            if len(frames_in) == 0:
                frames_in = np.flatnonzero(in_best)
        else:
            frames_in = np.array([a0, a1 - 1]) if a1 > a0 else np.flatnonzero(in_best)
    else:
        frames_in = np.array([main.start, main.stop - 1])
    return Recognition(
        exercise=d.exercise,
        best_candidate=d.best,
        template=library.templates[d.take].name,
        scores=d.scores,
        margin=float(d.margin),
        reason=d.reason,
        structure=d.structure,
        start_frame=int(frames_in[0]) if len(frames_in) else None,
        end_frame=int(frames_in[-1]) if len(frames_in) else None,
        names=library.names,
        block_starts=tuple(out["starts"]),
        state_frames=out["state_frames"],
        path=out["path"],
        exercise_index=out["which"],
        confidence=out["conf"],
        rule=config.rule,
        n_bouts=d.n_bouts,
        segments=tuple(parts),
        D=out["D"] if keep_matrices else None,
        posterior=out["dec"].filter.posterior if keep_matrices else None,
        views=out["dec"].views,
    )
