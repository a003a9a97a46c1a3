"""Cut an alignment path into repetitions of the template.

Public API
----------
- :func:`repetitions` : the aligned repetitions ``[(frame_start, frame_end), ...]`` of a path.

A repetition is one pass of the path through the template's active span. The path is the
matched template frame per session frame (``-1`` where unmatched), time is axis 0. The tunables
are the fields of :class:`pipeline.config.RepetitionConfig`; the frame-based arguments of
:func:`repetitions` are those fields at a session's frame rate
(:func:`pipeline.rom.range_of_motion` converts them).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import median_filter

from pipeline.config import RepetitionConfig
from pipeline.geometry import true_runs

__all__ = ["repetitions"]


def _odd(n: int) -> int:
    n = max(1, int(n))
    return n if n % 2 else n + 1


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


def repetitions(
    path,
    *,
    unsure=None,
    active: tuple[int, int] | None = None,
    n_template_frames: int | None = None,
    back_jump: int | None = None,
    gap_frames: int = 10,
    min_frames: int = 10,
    smooth_frames: int | None = None,
    min_cover: float = RepetitionConfig.min_cover,
    park: float = RepetitionConfig.park,
    bridge: float = RepetitionConfig.bridge,
    back_jump_share: float = RepetitionConfig.back_jump,
    rests=(),
    one_per_stretch: bool = False,
) -> list[tuple[int, int]]:
    """Split an alignment path into aligned repetitions.

    A repetition is one pass of the path through the template's active span ``active``: from
    the start region to the end region, or from one restart to the next. The steps:

    1. short unmatched runs, and unsure frames whose path departs from the trusted path around
       them by more than ``bridge`` of the span (a capture glitch throws the path about), are bridged
       (linearly interpolated); the path is clipped to the active span (the template's idle
       lead-in and tail look alike, so a path walking on through them is parked) and
       median-filtered over ``smooth_frames`` frames, so glitches, brief backward steps and
       unsure frames at a hold do not matter;
    2. a new repetition starts where the smoothed path falls more than ``back_jump`` template
       frames below the highest point it reached since the last restart (a new repetition, or the
       wrap of a cyclic template); a run of at least ``gap_frames`` unmatched frames (``path < 0``)
       also ends one, and those frames belong to no segment;
    3. each piece loses its idle lead-in and tail: runs of at least ``gap_frames`` frames parked
       (within ``park`` of the active span) before the path starts to advance or after it stops. The
       frame where the path leaves (reaches) the parked pose stays in the segment. A pause inside
       a repetition is not at an edge and stays in it;
    4. pieces whose smoothed path covers less than ``min_cover`` of the active span, or shorter
       than ``min_frames`` frames, are dropped (idle stretches, fragments).

    ``rests`` (the patient at rest between repetitions) end a repetition as a long unmatched
    run does, and their frames belong to no segment. With ``one_per_stretch`` the path's
    restarts do not cut, and its cover and idle edges are not asked for: each stretch between
    rests and long unmatched runs at least ``min_frames`` long is one repetition. A cyclic template, such as a walk or a wave, is passed more or fewer
    times, or through any part of it, as the patient makes more or fewer cycles than the
    therapist did; only a rest says that one repetition ended.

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
        Template frames the path must fall back to start a new repetition (default
        ``back_jump_share`` of the active span).
    gap_frames : int
        Shortest unmatched run that ends a segment; shortest parked lead-in/tail that is trimmed.
    min_frames : int
        Shortest kept segment, frames.
    smooth_frames : int, optional
        Median filter width, frames (made odd; default ``gap_frames``).
    min_cover : float
        Smallest fraction of the active span a kept segment's path must cover.
    rests : sequence of (int, int)
        Session frame ranges ``[start, stop)`` at rest.
    one_per_stretch : bool
        Each stretch between rests and long unmatched runs is one repetition at most.
    park, bridge, back_jump_share : float
        Shares of the active span (:class:`~pipeline.config.RepetitionConfig`).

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
        back_jump = max(2, int(back_jump_share * span))
    w = _odd(smooth_frames if smooth_frames is not None else gap_frames)
    tol = max(1.0, park * span)
    gap = max(1, int(gap_frames))

    gone = np.zeros(n, dtype=bool)  # frames of no segment: long unmatched runs, rests
    for r0, r1 in true_runs(p < 0):
        if r1 - r0 >= gap:
            gone[r0:r1] = True
    for r0, r1 in rests:
        gone[max(0, int(r0)) : max(0, min(n, int(r1)))] = True
    blocks = true_runs(~gone)

    out: list[tuple[int, int]] = []
    for b0, b1 in blocks:
        if one_per_stretch:
            # a cyclic movement may pass any part of the template any number of times, or stay
            # on one of its cycles: the stretch is the repetition
            if b1 - b0 >= min_frames:
                out.append((b0, b1 - 1))
            continue
        pb, ub = p[b0:b1], u[b0:b1]
        # Unmatched frames, and unsure frames whose path departs from the trusted path around
        # them by a large fraction of the span (a glitch throws the path about), are bridged.
        missing = (pb < 0) | ub
        if missing.all():
            missing = pb < 0
        bridged = _filled(pb, missing)
        q = np.where((pb < 0) | (ub & (np.abs(pb - bridged) > bridge * span)), bridged, pb.astype(np.float64))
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
