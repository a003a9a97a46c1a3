"""A session cut into the exercises it holds: the motion rule, and the segments of a routine.

Public API
----------
- :class:`SignatureModel` : what the motion rule compares a stretch of movement with: the
  library's take signatures, their structures, the metric and each take's spread; ``decide``
  judges a list of bouts as one (the rule :mod:`pipeline.recognize` documents).
- :class:`Decision` : what ``decide`` found.
- :func:`bout_signatures` : the signatures of spans of a recording, each as a recording of its own.
- :func:`cut_points` : where, inside a bout, the concatenated-library path changes exercise.
- :func:`rest_points`, :func:`splice_points` : where, inside a bout, the body comes back to its
  resting pose, or the recording jumps (takes spliced without a pause): more candidate cuts.
- :func:`segments` : the cheapest cut of a session into segments (:class:`Segment`).

The segmental model
-------------------
A routine is several exercises in one recording: ten squats, a pause, knee raises, a walk to
the next station. The session's bouts (stretches between freezes) are its natural pieces; a bout
holding two exercises back to back (no pause between) is cut where the concatenated-library
path (:mod:`pipeline.recognize`'s decode) changes exercise for good (:func:`cut_points`), where
the body passes through its resting pose (:func:`rest_points`), or where the recording jumps
(:func:`splice_points`: a boundary as clear as a freeze). Then every way of grouping
consecutive pieces into segments is priced:

- a segment judged as exercise ``e`` costs its frames times its signature distance over the
  spread of ``e`` (the motion rule's ratio, refused beyond ``max_distance_ratio``); a refused
  segment (no exercise, or an exercise the library lacks) costs its frames times that limit;
- every segment also costs ``switch_s`` seconds of frames at the limit: a semi-Markov switching
  cost, so a stretch becomes a segment of its own only when it is clearly better explained as
  another exercise (one take of a set judged a little closer to a like exercise stays with its
  set);
- a segment's pieces of ``structure_s`` seconds or more must all move the same limbs, travel and
  turn the same way (a walk and a walk with a turn are two exercises, whatever their distance);
  a limb differs only where it is active in one and clearly not in the other (``limb_margin``
  below the activity threshold: the legs of jumping jacks move a third as far as the arms);
  its whole bouts, and its pieces that start or end a bout at a resting pose (a take next to
  the bout's pause), must also wave as it does (``wave_reversals``: a raise is a wave without the
  waving, near it in signature, and was taken into a wave set beside it);
- a stretch from a segment's end to a cut inside its bout, ``structure_s`` or longer, that is
  accepted as another exercise at under 1/``clear_ratio`` of its distance to the segment's
  exercise is not the segment's: two exercises that move the same limbs, back to back, may lie
  nearer one of them as a whole than one of them does on its own (14_14's jumping jacks and
  jogging: the whole 0.58 spreads from the jog, the jumping jacks 0.1 from theirs, 1.2 from it);
- a boundary with no freeze at it costs ``cut_s`` more and needs evidence: the exercises
  nearest to its two sides (among those that do what they do) differ, and where both sides
  travel the body stops at it. A stretch of low range inside a set is not cut off as a refused
  segment, nor the straight stretch of a walk that turns taken for a walk. The price of two
  segments side by side then depends on both: the dynamic programming runs over the last
  segment (O(pieces^3) boundary checks, O(pieces^2) segments priced).

Neighbours judged the same are then one segment, and a refused stretch between two segments of
one exercise is the set's when it is shorter than ``min_s`` or only rests and the whole is
still judged that exercise.

A session the model leaves in one segment is judged exactly as it was before routines existed
(the same bouts, the same rule). Each segment's analysis covers its own frames and the pause
around it up to the middle of the gap to its neighbours (``span_start``, ``span_stop``); its
movement (``start``, ``stop``) is what the segment reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.config import MotionConfig, RecognitionConfig
from pipeline.kinematics import world_positions
from pipeline.library import Library, active_span
from pipeline.motion import Motion
from pipeline.signature import (
    KEY_POINTS,
    LIMB_JOINTS,
    MotionSignature,
    Structure,
    body_frame,
    limb_shares,
    signature,
    structure,
)

__all__ = ["Decision", "Segment", "SignatureModel", "bout_signatures", "cut_points", "cheapest_partition", "main_segment", "rest_points", "segments",
           "splice_points"]


def bout_signatures(motion: Motion, config: RecognitionConfig, spans: list[tuple[int, int]] | None = None) -> list[MotionSignature]:
    """Signatures of each span's active part (the whole recording as one bout by default)."""
    mc = config.motion
    out = []
    motion.quaternions(), world_positions(motion)  # once for the whole; every part slices them
    for b0, b1 in spans or [(0, motion.n_frames)]:
        part = motion.part(b0, b1)
        # the bout as a recording of its own: smoothing never reaches across a freeze into the
        # next take (a composed session's takes need not face the same way)
        a0, a1 = active_span(part, threshold_deg=config.session_activity_deg, smooth_s=config.session_activity_s)
        out.append(signature(part, a0, a1, smooth_s=mc.smooth_s, reversal_deg=mc.reversal_deg, repetition_share=mc.repetition_share,
                             repetition_range_pct=mc.repetition_range_pct,
                             min_excursion=mc.min_excursion))
    return out


def _limbs_agree(x: MotionSignature, y: MotionSignature, mc: MotionConfig, margin: float) -> bool:
    """Whether two stretches move the same limbs, up to a band below the threshold: a limb
    differs where it is active in one and under ``(1 - margin) * active_share`` in the other
    (``SegmentConfig.limb_margin``)."""
    lo = mc.active_share * (1.0 - margin)
    pairs = zip(limb_shares(x, min_excursion=mc.min_excursion), limb_shares(y, min_excursion=mc.min_excursion), strict=True)
    return not any((p >= mc.active_share and q < lo) or (q >= mc.active_share and p < lo) for p, q in pairs)


def _structure(sig: MotionSignature, mc: MotionConfig) -> Structure:
    return structure(sig, active_share=mc.active_share, min_excursion=mc.min_excursion, travel_speed=mc.travel_speed, turn_deg=mc.turn_deg)


class _SignatureMetric:
    """L1 distance between signatures: each feature over its spread among the library's
    templates, each group of :data:`pipeline.signature.SIGNATURE_GROUPS` weighing the same."""

    def __init__(self, template_signatures: list[MotionSignature], floors: dict[str, float]):
        vecs = np.array([s.vector() for s in template_signatures])
        sizes = MotionSignature.group_sizes()
        floor = np.concatenate([np.full(n, floors[g]) for g, n in sizes.items()])
        self.scale = np.maximum(vecs.std(axis=0), floor)
        self.weight = np.concatenate([np.full(n, 1.0 / n) for n in sizes.values()])

    def __call__(self, a: MotionSignature, b: MotionSignature) -> float:
        return float(np.sum(self.weight * np.abs(a.vector() - b.vector()) / self.scale))


@dataclass(frozen=True)
class Decision:
    """The motion rule's judgement of a list of bouts (:meth:`SignatureModel.decide`).

    ``best`` is the nearest compatible exercise (the nearest of all when none is compatible),
    ``take`` the index of its nearest take in the library, ``accepted`` whether it is within
    the refusal ratio, ``scores`` per exercise (``score``, ``distance``, ``distance_ratio``,
    ``compatible``), ``margin`` the best score minus the runner-up's."""

    best: str
    take: int
    accepted: bool
    reason: str
    structure: str
    scores: dict
    margin: float
    n_bouts: int

    @property
    def exercise(self) -> str | None:
        return self.best if self.accepted else None


class SignatureModel:
    """The library as the motion rule sees it, made once per library and config.

    Attributes
    ----------
    signatures : list of MotionSignature
        each take's (cached on its recording).
    structures : list of Structure
    spread : ndarray [n_takes]
        each take's own spread: its distance to the nearest take of another exercise with the
        same structure, never less than ``min_spread`` (also the spread of a take with no such
        neighbour: a mirror image differs in structure, and the distance to an unlike exercise
        says nothing about how far a like one may lie).
    """

    def __init__(self, library: Library, config: RecognitionConfig):
        self.library, self.config = library, config
        mc = config.motion
        self.signatures = [_template_signature(t.motion, config) for t in library.templates]
        self.structures = [_structure(s, mc) for s in self.signatures]
        self.metric = _SignatureMetric(self.signatures, mc.scale_floors)
        tmpl = library.templates

        def spread(k: int) -> float:
            same = [self.metric(self.signatures[k], self.signatures[j]) for j in range(len(tmpl))
                    if tmpl[j].exercise != tmpl[k].exercise and self.structures[j] == self.structures[k]]  # fmt: skip
            return max(min(same, default=0.0), mc.min_spread)

        self.spread = np.array([spread(k) for k in range(len(tmpl))])
        self._exercise_takes = {ex: [k for k, t in enumerate(tmpl) if t.exercise == ex] for ex in library.exercises}

    def distances(self, sig: MotionSignature) -> np.ndarray:
        """The distance of one signature to every take, ``[n_takes]``."""
        return np.array([self.metric(sig, ts) for ts in self.signatures])

    def decide(self, bouts: list[MotionSignature], stats: dict[str, dict] | None = None) -> Decision:
        """Judge ``bouts`` as one stretch: the structure of the longest, the frame-weighted mean
        distance to each take, the nearest compatible exercise, refused beyond the ratio.
        ``stats``: per exercise, what the decode's path does there (copied into the scores)."""
        mc = self.config.motion
        s_struct = _structure(max(bouts, key=lambda s: s.frames), mc)
        w = np.array([s.frames for s in bouts], dtype=np.float64)
        dist = (w[:, None] * np.array([self.distances(s) for s in bouts])).sum(axis=0) / w.sum()
        scores, best_take = {}, {}
        for ex, ks in self._exercise_takes.items():
            ok = [k for k in ks if self.structures[k] == s_struct]
            k = min(ok or ks, key=lambda k: dist[k])
            best_take[ex] = k
            d = float(dist[k])
            ratio = d / self.spread[k] if ok else float("nan")
            scores[ex] = {"score": 1.0 / (1.0 + d) if ok else 0.0, "distance": d, "distance_ratio": float(ratio),
                          "compatible": bool(ok), **(stats or {}).get(ex, {})}  # fmt: skip
        order = sorted(self.library.exercises, key=lambda e: (not scores[e]["compatible"], scores[e]["distance"]))
        best, k = order[0], best_take[order[0]]
        margin = scores[best]["score"] - (scores[order[1]]["score"] if len(order) > 1 else 0.0)
        described = s_struct.describe()
        if not scores[best]["compatible"]:
            reason = (f"no exercise of the library does what this session does ({described}); nearest is {best} "
                      f"({self.structures[k].describe()})")  # fmt: skip
            accepted = False
        elif scores[best]["distance_ratio"] > mc.max_distance_ratio:
            reason = (f"moves like {best} ({described}) but its signature is {scores[best]['distance_ratio']:.1f} times the "
                      f"library's spread there away (more than {mc.max_distance_ratio:g})")  # fmt: skip
            accepted = False
        else:
            reason, accepted = "accepted", True
        return Decision(best, k, accepted, reason, described, scores, float(margin), len(bouts))


def _template_signature(motion: Motion, config: RecognitionConfig) -> MotionSignature:
    mc = config.motion
    key = ("template_signature", mc.smooth_s, mc.reversal_deg, mc.repetition_share, mc.repetition_range_pct, mc.min_excursion,
           config.session_activity_deg, config.session_activity_s)  # fmt: skip
    if key not in motion._cache:
        motion._cache[key] = bout_signatures(motion, config)[0]
    return motion._cache[key]


# ------------------------------------------------------------------------------ segments


@dataclass(frozen=True)
class Segment:
    """One exercise of a session, or a stretch of movement that is none.

    Attributes
    ----------
    start, stop : int
        its movement, frames ``[start, stop)`` of the recording (its first bout's start to its
        last bout's end).
    span_start, span_stop : int
        the frames its analysis covers: its movement and the pause around it up to the middle of
        the gap to the next segment (the recording's ends for the first and the last).
    decision : Decision
        the motion rule's judgement of its bouts (``decision.exercise`` None: no exercise).
    bouts : tuple of (int, int)
        its pieces, frames ``[a, b)``.
    """

    start: int
    stop: int
    span_start: int
    span_stop: int
    decision: Decision
    bouts: tuple[tuple[int, int], ...] = field(default=())

    @property
    def exercise(self) -> str | None:
        return self.decision.exercise

    @property
    def frames(self) -> int:
        return self.stop - self.start


def main_segment(parts) -> Segment:
    """A session's main segment: the one with most frames (of two as long, an accepted one):
    what ``recognitions`` keeps of a routine, so a session's one exercise is its exercise."""
    return max(parts, key=lambda p: (p.frames, p.exercise is not None))


def cut_points(path_exercise: np.ndarray, bouts: list[tuple[int, int]], fps: float, config: RecognitionConfig) -> list[int]:
    """Frames inside bouts where the path's exercise changes: the most frequent exercise over
    ``cut_window_s`` before differs from the one after, ``min_s`` from the bout's ends and from
    the previous cut; at most ``max_cuts`` a bout, the changes with the clearest majorities kept.

    ``path_exercise [n_frames]``: the exercise (any label) of each frame's state on the
    concatenated-library Viterbi path."""
    sc = config.segments
    h = max(1, int(round(sc.cut_window_s * fps)))
    gap = max(1, int(round(sc.min_s * fps)))
    labels = np.asarray(path_exercise)
    out: list[int] = []
    for a, b in bouts:
        found: list[tuple[float, int]] = []
        for f in np.flatnonzero(labels[a + 1 : b] != labels[a : b - 1]) + a + 1:
            f = int(f)
            if f - a < gap or b - f < gap:
                continue
            before, after = labels[max(a, f - h) : f], labels[f : min(b, f + h)]
            vb, cb = np.unique(before, return_counts=True)
            va, ca = np.unique(after, return_counts=True)
            if vb[np.argmax(cb)] != va[np.argmax(ca)]:
                found.append((cb.max() / len(before) + ca.max() / len(after), f))
        kept: list[int] = []
        for _, f in sorted(found, key=lambda x: (-x[0], x[1])):
            if len(kept) < sc.max_cuts and all(abs(f - g) >= gap for g in kept):
                kept.append(f)
        out += sorted(kept)
    return out


def splice_points(motion: Motion, bouts: list[tuple[int, int]], config: RecognitionConfig) -> list[int]:
    """Frames inside bouts where the body's heading jumps by more than ``splice_deg`` from the
    frame before (hips and shoulders, unsmoothed): no body turns that fast (at most 22 degrees a
    frame on every real take here, a spinning kick at 30 fps), a recording spliced from takes
    without a pause does. A piece reaching across the jump would measure its turn from the other
    take's heading (a walk that turns judged a walk): the segmentation may cut there."""
    limit = config.segments.splice_deg
    if limit <= 0:
        return []
    jump = np.abs(np.diff(body_frame(motion, smooth_s=0.0).heading)) > np.radians(limit)
    at = np.flatnonzero(jump) + 1
    return [int(f) for f in at if any(a < f < b for a, b in bouts)]


def _waving(sig: MotionSignature, st: Structure, sc) -> tuple[bool, ...]:
    """``(True,)`` when an active arm waves: one of its joints (shoulder, elbow, wrist) changes
    direction at least ``sc.wave_reversals`` times a repetition; ``(False,)`` when none does;
    ``()`` for a stretch that travels (a walk swings its arms) or with the rule off."""
    if sc.wave_reversals <= 0 or st.travels:
        return ()
    limit = np.log1p(sc.wave_reversals)
    on = dict(st.limbs)
    joints = [LIMB_JOINTS.index(f"{side} {j}") for side in ("left", "right") if on[f"{side} arm"]
              for j in ("shoulder", "elbow", "wrist")]  # fmt: skip
    return (bool(joints) and bool(sig.reversals[joints].max() >= limit),)


def _rests(st: Structure) -> bool:
    """A stretch that moves no limb and stays in place."""
    return not st.travels and not any(on for _, on in st.limbs)


def cheapest_partition(n: int, cost, join, earliest=None) -> list[tuple[int, int]]:
    """The partition of items ``0..n-1`` into runs ``(i, j)`` (inclusive) that minimises
    ``sum(cost(run) + join(previous run, run))`` over its runs (the first run's previous is
    ``None``): dynamic programming over the last run, O(n^2) calls of ``cost`` and O(n^3) of
    ``join``. Either may be ``inf`` (a run, or two runs side by side, that may not be); the
    first cheapest wins ties. ``earliest(j)``, optional: no run ending at ``j`` starts before
    it (runs known to cost ``inf`` are then never priced)."""
    if n == 0:
        return []
    # best[j][i]: the cheapest partition of items 0..j whose last run is (i, j), and the start
    # of the run before it
    best: list[dict[int, tuple[float, int]]] = [{} for _ in range(n)]
    for j in range(n):
        for i in range(0 if earliest is None else earliest(j), j + 1):
            c = cost(i, j)
            if not np.isfinite(c):
                continue
            if i == 0:
                total, back = c + join(None, (0, j)), -1
            else:
                total, back = np.inf, -1
                for h, (before, _) in best[i - 1].items():
                    t = before + join((h, i - 1), (i, j)) + c
                    if t < total:
                        total, back = t, h
            if np.isfinite(total):
                best[j][i] = (float(total), back)
    if not best[n - 1]:
        raise ValueError(f"no partition of {n} items has a finite cost")
    i = min(best[n - 1], key=lambda i: (best[n - 1][i][0], i))
    runs, j = [], n - 1
    while True:
        runs.append((i, j))
        h = best[j][i][1]
        if h < 0:
            break
        i, j = h, i - 1
    return runs[::-1]


def rest_points(motion: Motion, bouts: list[tuple[int, int]], still: list[tuple[int, int]], config: RecognitionConfig) -> list[int]:
    """Frames inside bouts where the body comes back near its resting pose: candidate cuts.

    Two exercises done back to back without a freeze between them still pass through standing:
    the distance of the limbs' key points from the session's resting pose (their median over
    the ``still`` runs, the freezes; over the stillest 5 % of frames when it has none), in body
    sizes, has a local minimum there. One counts when it is at most ``rest_depth`` of the
    bout's 95th percentile of that distance, ``min_s`` from the bout's ends and from the
    others (the deepest kept first). A squat passes through standing at every repetition: the
    segmentation prices a cut, it does not take every candidate."""
    sc, mc = config.segments, config.motion
    bf = body_frame(motion, smooth_s=mc.smooth_s)
    limbs = [k for k, name in enumerate(KEY_POINTS) if name != "head"]
    pts = bf.points[:, limbs]
    n = motion.n_frames
    mask = np.zeros(n, dtype=bool)
    for a, b in still:
        mask[a:b] = True
    if mask.sum() < 3:
        speed = np.zeros(n)
        speed[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=2).sum(axis=1)
        mask = speed <= np.percentile(speed, 5)
    rest = np.median(pts[mask], axis=0)
    dist = np.linalg.norm(pts - rest, axis=2).mean(axis=1)
    gap = max(1, int(round(sc.min_s * motion.fps)))
    out: list[int] = []
    for a, b in bouts:
        d = dist[a:b]
        if len(d) < 2 * gap + 1:
            continue
        top = np.percentile(d, 95)
        inner = d[1:-1]
        minima = np.flatnonzero((inner <= d[:-2]) & (inner < d[2:])) + 1
        found = sorted((float(d[p]), int(p)) for p in minima if d[p] <= sc.rest_depth * top and gap <= p <= len(d) - gap)
        kept: list[int] = []
        for _, p in found:
            if all(abs(p - q) >= gap for q in kept):
                kept.append(p)
        out += sorted(a + p for p in kept)
    return out


def segments(motion: Motion, model: SignatureModel, bouts: list[tuple[int, int]], cuts: list[int] = (),
             stats: dict[str, dict] | None = None, rests: list[int] = (), splices: list[int] = ()) -> list[Segment]:  # fmt: skip
    """The cheapest cut of ``motion`` into segments (see the module docstring).

    Parameters
    ----------
    motion : Motion
    model : SignatureModel
    bouts : list of (int, int)
        the session's bouts, frames ``[a, b)`` in order (:func:`pipeline.signature.activity_bouts`).
    cuts : list of int
        frames where a bout may be cut (:func:`cut_points`).
    stats : dict, optional
        per exercise, what the decode's path does there (copied into each decision's scores).
    rests : list of int
        frames where a bout comes back to its resting pose (:func:`rest_points`): candidate
        cuts, thinned where a bout has many.
    splices : list of int
        frames where the recording jumps (:func:`splice_points`): candidate cuts as clear as a
        freeze (no evidence needed, no extra cost).

    Returns
    -------
    list of Segment
        in order, together covering the whole recording with their spans; neighbours judged
        the same are one segment.
    """
    config = model.config
    mc, sc = config.motion, config.segments
    limit = mc.max_distance_ratio
    pieces: dict[tuple[int, int], tuple[MotionSignature, np.ndarray, Structure]] = {}
    waving: dict[tuple[int, int], tuple] = {}

    def piece(a: int, b: int):
        if (a, b) not in pieces:
            whole = [(a, b)] if (a, b) != (0, motion.n_frames) else None
            sig = bout_signatures(motion, config, whole)[0]
            st = _structure(sig, mc)
            pieces[(a, b)] = (sig, model.distances(sig), st)
            waving[(a, b)] = _waving(sig, st, sc)
        return pieces[(a, b)]

    def waves(a: int, b: int) -> tuple:
        """Whether an arm of a piece waves (:func:`_waving`)."""
        piece(a, b)
        return waving[(a, b)]

    long = sc.structure_s * motion.fps

    def cut_up(at) -> list[tuple[int, int, int]]:  # (a, b, bout index)
        out = []
        for i, (a, b) in enumerate(bouts):
            edges = [a, *sorted(c for c in at if a < c < b), b]
            out += [(x, y, i) for x, y in zip(edges[:-1], edges[1:], strict=True)]
        return out

    def label(a: int, b: int):
        """What a stretch looks like on its own: its structure and the nearest exercise that does the same."""
        _, d, st = piece(a, b)
        ok = [k for k, other in enumerate(model.structures) if other == st]
        return st, (model.library.templates[min(ok, key=lambda k: d[k] / model.spread[k])].exercise if ok else "")

    # a bout with more than max_rests resting poses (a long set passes through its resting pose
    # at every repetition) keeps as candidate cuts only those where the movement around them
    # changes: the stretches of evidence_s before and after (within the bout) look different,
    # at most max_rests of them (the clearest changes). A shorter bout keeps them all: the
    # partition then prices O(max_rests^2) pieces a bout at most, where a long set priced every
    # grouping of its repetitions
    window = max(1, int(round(sc.evidence_s * motion.fps)))
    extra = sorted(set(rests) - set(cuts))
    kept = []
    for a, b in bouts:
        mine = [r for r in extra if a < r < b]
        if len(mine) > sc.max_rests:
            sides = {r: ((max(a, r - window), r), (r, min(b, r + window))) for r in mine}
            mine = [r for r in mine if label(*sides[r][0]) != label(*sides[r][1])]
            if len(mine) > sc.max_rests:  # still more: the clearest changes, in distance to the library's takes
                change = {r: float(np.abs((piece(*sides[r][0])[1] - piece(*sides[r][1])[1]) / model.spread).sum()) for r in mine}
                mine = sorted(sorted(mine, key=lambda r: -change[r])[: sc.max_rests])
        kept += mine
    cuts = sorted({*cuts, *kept, *splices})
    jumps = set(splices)
    atoms = cut_up(cuts)
    # a take that starts or ends a bout: from one of the bout's ends to a resting pose (a take
    # starts and ends at rest; one in the middle of a bout may be a dip inside a set)
    ends = {f for bout in bouts for f in bout}
    still = {*rests, *ends}
    n = len(atoms)

    def runs(i: int, j: int) -> list[tuple[int, int]]:
        """The pieces of atoms i..j: maximal runs of atoms of one bout."""
        out, k = [], i
        while k <= j:
            m = k
            while m + 1 <= j and atoms[m + 1][2] == atoms[k][2]:
                m += 1
            out.append((atoms[k][0], atoms[m][1]))
            k = m + 1
        return out

    whole = set(bouts)

    priced: dict[tuple[int, int], tuple[float, str, bool]] = {}

    def cost(i: int, j: int) -> float:
        if (i, j) not in priced:
            priced[(i, j)] = _price(i, j)
        return priced[(i, j)][0]

    own: dict[tuple[int, int], tuple[int | None, np.ndarray]] = {}

    def _clearly_other(i: int, j: int, k: int) -> bool:
        """Whether a stretch of atoms i..j from one of its ends to a cut inside its bout,
        structure_s or longer, is accepted as another exercise than take k's at less than
        1 / clear_ratio of its distance ratio to take k (see SegmentConfig.clear_ratio)."""
        ex = model.library.templates[k].exercise
        subs = {(atoms[i][0], atoms[m][1]) for m in range(i, j) if atoms[m][2] == atoms[i][2]}
        subs |= {(atoms[m][0], atoms[j][1]) for m in range(i + 1, j + 1) if atoms[m][2] == atoms[j][2]}
        for a, b in subs:
            if b - a < long:
                continue
            if (a, b) not in own:  # the piece's nearest take among those of its structure, its ratio
                _, d, st = piece(a, b)
                mine = [q for q, other in enumerate(model.structures) if other == st]
                r = d / model.spread
                own[(a, b)] = (None, r) if _rests(st) or not mine else (min(mine, key=lambda q: r[q]), r)
            q, r = own[(a, b)]
            if q is not None and model.library.templates[q].exercise != ex and r[q] <= limit and r[k] > sc.clear_ratio * r[q]:
                return True
        return False

    def _price(i: int, j: int) -> tuple[float, str, bool]:
        """The cost of atoms i..j as one segment, the exercise nearest to it that does what it
        does (the one it is judged, when it is accepted; "" for none) and whether it travels."""
        spans = runs(i, j)
        got = [piece(a, b) for a, b in spans]
        w = np.array([g[0].frames for g in got], dtype=np.float64)
        moving = [k for k, g in enumerate(got) if not _rests(g[2])] or list(range(len(got)))
        s_struct = got[max(moving, key=lambda k: w[k])][2]
        # pieces that do different things are not one exercise: every whole bout of min_s or
        # more moves the same limbs and travels or not as the segment; every piece of one bout
        # of structure_s or more (its parts between cuts too) moves the same limbs, and also
        # travels and turns the same way when it is all the segment holds of that bout; every
        # whole bout, and every such piece from a bout's end to a resting pose, waves as the
        # segment does. A piece that moves no limb and stays in place (standing between
        # repetitions, where capture noise hides the freeze) belongs to any segment.
        main = spans[max(moving, key=lambda k: w[k])]
        for a, b in {*spans, *((a, b) for a, b, _ in atoms[i : j + 1])}:
            st = piece(a, b)[2]
            if _rests(st):
                continue
            limbs_differ = st.limbs != s_struct.limbs and not _limbs_agree(piece(a, b)[0], piece(*main)[0], mc, sc.limb_margin)
            if b - a >= long and limbs_differ:
                return np.inf, "", False
            if b - a >= long and a in still and b in still and (a in ends or b in ends) and (limbs_differ or waves(a, b) != waves(*main)):
                return np.inf, "", False
            if (a, b) in whole and b - a >= sc.min_s * motion.fps and (limbs_differ or waves(a, b) != waves(*main) or st.travels != s_struct.travels):
                return np.inf, "", False
            if (a, b) in spans and b - a >= long and (limbs_differ or (st.travels, st.turns) != (s_struct.travels, s_struct.turns)):
                return np.inf, "", False
        none = w.sum() * limit  # the stretch as no exercise
        d = np.array([g[1] for g in got])
        total = (w[:, None] * d).sum(axis=0)
        ok = np.array([st == s_struct for st in model.structures])
        if not ok.any():  # unlike every exercise of the library
            return none, "", s_struct.travels
        k = int(np.flatnonzero(ok)[np.argmin(total[ok])])
        nearest = model.library.templates[k].exercise
        if sc.clear_ratio > 0 and _clearly_other(i, j, k):
            return np.inf, "", False
        # as exercise e: every piece at its own distance to e's take (an unlike piece inside a
        # set costs what it is, not the refusal ratio), never more than the stretch as none
        return min(float(w @ (d[:, k] / model.spread[k])), none), nearest, s_struct.travels

    # the body stops where the pelvis slows below the travel speed near a frame
    ground = np.linalg.norm(body_frame(motion, smooth_s=mc.smooth_s).velocity[:, [0, 2]], axis=1)
    near = max(1, int(round(sc.cut_window_s * motion.fps)))

    def stops(f: int) -> bool:
        return bool(ground[max(0, f - near) : f + near + 1].min() < mc.travel_speed)

    switch = sc.switch_s * motion.fps * limit
    inner = sc.cut_s * motion.fps * limit  # a boundary with no freeze at it
    # a run holding two long atoms that move different limbs always costs inf (the rule above):
    # the earliest atom a run ending at j may start at, so that a long routine prices no more
    # pieces than it must
    reach = []
    for j in range(n):
        seen: set = set()
        i = j
        while i >= 0:
            a, b, _ = atoms[i]
            st = piece(a, b)[2]
            if b - a >= long and not _rests(st):
                seen.add(st.limbs)
                if len(seen) > 1:
                    break
            i -= 1
        reach.append(i + 1)

    def join(before: tuple[int, int] | None, run: tuple[int, int]) -> float:
        """The switching cost; a boundary inside a bout (no freeze at it) costs more, and needs
        evidence (unless the two may not be one segment): the exercises nearest to its two
        sides differ, and where both travel the body stops at it. A stretch of low range inside
        a set (nearest to the exercise around it, but too far to be accepted) is then never
        cut off as a refused segment of its own, nor the straight stretch of a walk that turns
        as a walk of its own. A jump in the recording is as clear a boundary as a freeze."""
        if before is None or atoms[run[0] - 1][2] != atoms[run[0]][2] or atoms[run[0]][0] in jumps:
            return switch
        if before[0] < reach[run[1]] or not np.isfinite(cost(before[0], run[1])):
            return switch + inner
        (_, near_b, travels_b), (_, near_r, travels_r) = priced[before], priced[run]
        if near_b == near_r:
            return np.inf
        if travels_b and travels_r and not stops(atoms[run[0]][0]):
            return np.inf
        return switch + inner

    groups = cheapest_partition(n, cost, join, lambda j: reach[j])
    # each group judged by the rule itself (the cost above is its sum), neighbours judged the
    # same made one (its pieces then the runs of all its atoms: a session left in one segment
    # is judged on its whole bouts, as before routines were cut)
    judged: list[tuple[int, int, Decision]] = []  # first atom, last atom, decision
    for i, j in groups:
        d = model.decide([piece(a, b)[0] for a, b in runs(i, j)], stats)
        if judged and judged[-1][2].exercise == d.exercise and judged[-1][2].best == d.best:
            i = judged.pop()[0]
            d = model.decide([piece(a, b)[0] for a, b in runs(i, j)], stats)
        judged.append((i, j, d))
    # a refused stretch between two segments of one exercise is part of the set, when the whole
    # is still judged that exercise, where it is shorter than min_s (a capture glitch inside a
    # set: its frames jump, and were cut off at the jumps) or only rests (a pause inside a set,
    # where capture noise hides the freeze: its longest piece, whose structure it is judged by)
    k = 1
    while k < len(judged) - 1:
        (i0, _, d0), (i1, j1, d1), (_, j2, d2) = judged[k - 1 : k + 2]
        short = atoms[j1][1] - atoms[i1][0] < sc.min_s * motion.fps
        if d1.exercise is None and d0.exercise is not None and d0.exercise == d2.exercise and (
            short or _rests(max((piece(a, b) for a, b in runs(i1, j1)), key=lambda g: g[0].frames)[2])
        ):
            d = model.decide([piece(a, b)[0] for a, b in runs(i0, j2)], stats)
            if d.exercise == d0.exercise:
                judged[k - 1 : k + 2] = [(i0, j2, d)]
                continue
        k += 1
    judged = [(atoms[i][0], atoms[j][1], d, runs(i, j)) for i, j, d in judged]
    out = []
    for k, (a, b, d, spans) in enumerate(judged):
        lo = 0 if k == 0 else (judged[k - 1][1] + a) // 2
        hi = motion.n_frames if k == len(judged) - 1 else (b + judged[k + 1][0]) // 2
        out.append(Segment(a, b, lo, hi, d, tuple(spans)))
    return out
