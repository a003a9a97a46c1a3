"""Re-time a real recording with a known warp, for alignment tests and benchmarks.

Public API
----------
- :class:`Warp` : a recipe of time-warp pieces applied in order.
- :func:`warp_motion` : template :class:`~pipeline.motion.Motion` + Warp -> (exercise Motion, truth).
- :func:`flip_euler` : re-express Euler triples as the equivalent ``(a+180, 180-b, c+180)``.

The truth is, per exercise frame, the template frame it was made from, or -1 where the frame is
unrelated motion (a lead-in taken from another recording) or corrupted capture.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import ParameterError
from pipeline.motion import Motion

__all__ = ["Warp", "warp_motion", "flip_euler"]


@dataclass(frozen=True)
class Warp:
    """Pieces of a warp, applied in this order to the template timeline.

    Attributes
    ----------
    speed : float or sequence of (template_fraction, speed)
        Exercise plays the template at this speed (2 = twice as fast); a sequence changes the
        speed piecewise at the given fractions of the template.
    pause : (template_frame, n_frames) or None
        Hold the pose of ``template_frame`` for ``n_frames`` exercise frames.
    step_back : (template_frame, n_back) or None
        On reaching ``template_frame``, jump back ``n_back`` template frames and go on.
    early_stop : float or None
        Stop at this fraction of the template.
    lead_in : (Motion, n_frames) or None
        Prepend ``n_frames`` of unrelated motion (from another recording of the same skeleton).
    corrupt : (exercise_frame, n_frames) or None
        Replace a block of exercise frames by random rotations (truth -1 there).
    flips : float
        Share of (frame, joint) Euler triples re-expressed as the equivalent flipped triple.
    noise_deg : float
        Gaussian noise added to every rotation channel.
    exercise_fps : float or None
        Sample the exercise at another frame rate (template time is kept).
    seed : int
    """

    speed: float | tuple = 1.0
    pause: tuple[int, int] | None = None
    step_back: tuple[int, int] | None = None
    early_stop: float | None = None
    lead_in: tuple[Motion, int] | None = None
    corrupt: tuple[int, int] | None = None
    flips: float = 0.0
    noise_deg: float = 0.5
    exercise_fps: float | None = None
    seed: int = 0
    name: str = field(default="warp", compare=False)


def _timeline(n: int, warp: Warp, t_fps: float, e_fps: float) -> np.ndarray:
    """Template frame (float) of each exercise frame, before lead-in and corruption."""
    end = n - 1 if warp.early_stop is None else warp.early_stop * (n - 1)
    pieces = [(0.0, float(warp.speed))] if np.isscalar(warp.speed) else [(float(a), float(s)) for a, s in warp.speed]
    step = t_fps / e_fps
    pos, out = 0.0, []
    back_done = False
    while pos <= end:
        out.append(pos)
        if warp.pause is not None and len(out) > 1 and out[-2] < warp.pause[0] <= pos:
            out.extend([pos] * warp.pause[1])
        if warp.step_back is not None and not back_done and pos >= warp.step_back[0]:
            pos -= warp.step_back[1]
            back_done = True
        frac = pos / max(n - 1, 1)
        speed = [s for a, s in pieces if a <= frac][-1] if any(a <= frac for a, _ in pieces) else pieces[0][1]
        pos += speed * step
    return np.asarray(out)


def flip_euler(values: np.ndarray) -> np.ndarray:
    """``(a, b, c) -> (a+180, 180-b, c+180)`` wrapped to (-180, 180]: the same rotation for every
    Tait-Bryan order (each written order, intrinsic)."""
    a, b, c = values[..., 0], values[..., 1], values[..., 2]
    out = np.stack([a + 180.0, 180.0 - b, c + 180.0], axis=-1)
    return (out + 180.0) % 360.0 - 180.0


def warp_motion(template: Motion, warp: Warp) -> tuple[Motion, np.ndarray]:
    """Make an exercise recording from ``template`` with a known warp.

    Returns
    -------
    exercise : Motion
    truth : ndarray [shape=(n_frames,)], int64, template frame per exercise frame, -1 where none
    """
    rng = np.random.default_rng(warp.seed)
    n = template.n_frames
    e_fps = warp.exercise_fps or template.fps
    tl = _timeline(n, warp, template.fps, e_fps)
    src = np.clip(np.round(tl).astype(np.int64), 0, n - 1)
    values = template.values[src].copy()
    truth = src.copy()
    sk = template.skeleton
    rot_cols = np.array([j.channel_start + k for j in sk.joints for k, c in enumerate(j.channels) if c.endswith("rotation")])
    if warp.corrupt is not None:
        s, k = warp.corrupt
        if not 0 <= s < len(values):
            raise ParameterError(f"corrupt start {s} outside the exercise (0..{len(values) - 1})")
        values[s : s + k][:, rot_cols] = rng.uniform(-180, 180, size=(min(k, len(values) - s), len(rot_cols)))
        truth[s : s + k] = -1
    if warp.flips > 0:
        for j in sk.joints:
            cols = [j.channel_start + k for k, c in enumerate(j.channels) if c.endswith("rotation")]
            if len(cols) != 3:
                continue
            pick = rng.random(len(values)) < warp.flips
            values[np.ix_(pick, cols)] = flip_euler(values[np.ix_(pick, cols)])
    if warp.noise_deg > 0:
        values[:, rot_cols] += rng.normal(0, warp.noise_deg, size=(len(values), len(rot_cols)))
    if warp.lead_in is not None:
        other, k = warp.lead_in
        if other.skeleton.names != sk.names or other.skeleton.n_channels != sk.n_channels:
            raise ParameterError("lead_in motion must have the template's skeleton")
        start = rng.integers(0, max(other.n_frames - k, 1))
        lead = other.values[start : start + k]
        values = np.concatenate([lead, values])
        truth = np.concatenate([np.full(len(lead), -1), truth])
    values.setflags(write=False)
    ex = Motion(skeleton=sk, frame_time=1.0 / e_fps, values=values, source=f"{template.source}#{warp.name}", sha256="")
    return ex, truth
