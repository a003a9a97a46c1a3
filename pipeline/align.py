"""Align an exercise recording to a template in time (paper sections 5.2 to 6.3).

Public API
----------
- :class:`AlignConfig` (defined in :mod:`pipeline.config`) : every knob of the model;
  ``AlignConfig.paper()`` is exactly the paper's.
- :func:`align` : template and exercise :class:`~pipeline.motion.Motion` -> :class:`Alignment`.
- :func:`joint_weights`, :func:`config_weights`, :func:`pose_features`,
  :func:`features` : the pieces ``align`` uses.
- :class:`DifferenceBlocks` : ``D`` of stacked templates against an exercise, made a block of
  frames at a time, so :func:`decode` never holds ``n_states x n_frames`` (a whole library
  against a long session).
- :func:`hindsight_path` : the Viterbi path at the recordings' own rates, coarse-to-fine
  around the analysis-rate path (``AlignConfig.hindsight``).
- :data:`DISTANCES`, :data:`EVIDENCE`, :data:`WEIGHTINGS` : the option sets (from the config).

Model
-----
The state is the template frame the patient is trying to do. ``D[n_states, n_frames]`` holds the
weighted pose difference of every template frame to every exercise frame (eq. 7, with the Euler
eq. 3 or quaternion eq. 6 joint distance). Evidence is ``1/D`` (eq. 11, the paper) or
``exp(-D/tau)``, column-normalised; the prior is the evidence of exercise frame 0 (eq. 9); the
transition is a Gaussian band of variance ``sigma2`` around the state velocity ``alpha`` (eq. 10).
Forward filtering gives the running path, its max probability and its confidence ``1/var``
(eqs. 13-16); Viterbi gives the hindsight path; the classic DTW path is the baseline of section 6.1.

Frame rates: ``state_velocity`` is template *time* per exercise *time*; it becomes
``alpha = state_velocity * template_fps / exercise_fps`` template frames per exercise frame
(the paper's model uses ``alpha`` in frames as given, ``rate_aware=False``). With
``analysis_fps`` set, both recordings are resampled (nearest frame) to that rate first and the
paths are mapped back to the original frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.config import CENTERS, DISTANCES, EVIDENCE, WEIGHTINGS, AlignConfig
from pipeline.distance import difference_band, difference_euler, difference_quaternion
from pipeline.dtw import dtw, dtw_streamed
from pipeline.errors import ParameterError
from pipeline.hmm import MEMORY_BUDGET, forward_viterbi, transition_gaussian, viterbi_window
from pipeline.joints import pair_joints
from pipeline.motion import Motion
from pipeline.rotations import (
    mean_rotation,
    median_rotation,
    quat_angle,
    quat_relative,
    rest_rotation,
    smooth_quaternions,
)

__all__ = [
    "DISTANCES",
    "EVIDENCE",
    "WEIGHTINGS",
    "AlignConfig",
    "Alignment",
    "align",
    "align_features",
    "joint_weights",
    "config_weights",
    "features",
    "pose_features",
    "resample_index",
    "PoseFeatures",
    "Decoded",
    "decode",
    "auto_tau",
    "difference",
    "DifferenceBlocks",
    "Hindsight",
    "hindsight_path",
]

@dataclass(frozen=True)
class PoseFeatures:
    """Per-frame pose features of the compared joints.

    Attributes
    ----------
    joints : tuple of str
    euler : ndarray [shape=(n_frames, n_joints, 3)], degrees about X, Y, Z (0 where no channel)
    quat : ndarray [shape=(n_frames, n_joints, 4)], scalar-last unit quaternions
    fps : float
    """

    joints: tuple[str, ...]
    euler: np.ndarray
    quat: np.ndarray
    fps: float

    @property
    def n_frames(self) -> int:
        return self.euler.shape[0]

    def take(self, index: np.ndarray, fps: float) -> PoseFeatures:
        return PoseFeatures(self.joints, self.euler[index], self.quat[index], fps)


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align`; every per-frame array is indexed by exercise frame (original rate).

    Attributes
    ----------
    viterbi_path : ndarray [n_frames] int64, template frame (original rate) per exercise frame
    filtered_path : ndarray [n_frames] int64, forward-filter argmax (eq. 14)
    confidence : ndarray [n_frames] float64, 1 / variance of the state index (eq. 16), analysis rate units
    max_probability : ndarray [n_frames] float64 (eq. 15)
    unsure : ndarray [n_frames] bool, confidence below the threshold
    difference : ndarray [n_frames] float64, D at (viterbi state, frame), degrees (at the
        recordings' own rates when the hindsight path is)
    path_cost : float, D summed along the analysis-rate Viterbi path (analysis frames), degrees
    dtw_path : ndarray [n_frames] int64, classic DTW baseline (section 6.1)
    log_prob : float, log probability of the Viterbi path
    joints : tuple of str, compared joints
    weights : ndarray [n_joints], the weights used
    alpha : float, state velocity in analysis template frames per analysis exercise frame
    tau : float or None, exponential evidence temperature used
    config : AlignConfig
    D : ndarray [n_states, n_frames] at the analysis rate, only with ``keep_matrices``
    posterior : ndarray float32 [n_states, n_frames], only with ``keep_matrices``
    views : dict or None, pictures of D and the posterior at the analysis rate
        (``{"difference", "posterior"}`` -> :class:`pipeline.views.MatrixView`), with ``view``
    """

    viterbi_path: np.ndarray
    filtered_path: np.ndarray
    confidence: np.ndarray
    max_probability: np.ndarray
    unsure: np.ndarray
    difference: np.ndarray
    path_cost: float
    dtw_path: np.ndarray
    log_prob: float
    joints: tuple[str, ...]
    weights: np.ndarray
    alpha: float
    tau: float | None
    config: AlignConfig
    template_index: np.ndarray = field(repr=False)  # analysis state -> original template frame
    exercise_index: np.ndarray = field(repr=False)  # analysis frame -> original exercise frame
    D: np.ndarray | None = field(default=None, repr=False)
    posterior: np.ndarray | None = field(default=None, repr=False)
    hindsight: str = "analysis"  # how viterbi_path was made: see :class:`Hindsight`
    views: dict | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        return {
            "viterbi_path": self.viterbi_path.tolist(),
            "filtered_path": self.filtered_path.tolist(),
            "confidence": [round(float(c), 6) for c in self.confidence],
            "max_probability": [round(float(p), 6) for p in self.max_probability],
            "unsure": self.unsure.tolist(),
            "difference": [round(float(d), 4) for d in self.difference],
            "path_cost": float(self.path_cost),
            "dtw_path": self.dtw_path.tolist(),
            "log_prob": float(self.log_prob),
            "joints": list(self.joints),
            "weights": [round(float(w), 6) for w in self.weights],
            "alpha": float(self.alpha),
            "tau": self.tau,
            "config": self.config.to_dict(),
        }


# ------------------------------------------------------------------------- features


def pose_features(
    motion: Motion, joints: tuple[str, ...], *, center: str | None = None, smooth_s: float = 0.0, rest_s: float = AlignConfig.rest_s
) -> PoseFeatures:
    """Euler angles and quaternions of ``joints``; with ``center`` the quaternions are taken
    relative to the recording's mean pose per joint (see ``AlignConfig.center``), with
    ``smooth_s`` low-passed over that many seconds. Memoised on the Motion (its values never
    change): a template's features are made once per worker, not once per session."""
    key = ("pose_features", tuple(joints), center, float(smooth_s), float(rest_s))
    if key in motion._cache:
        return motion._cache[key]
    idx = [motion.skeleton.index(j) for j in joints]
    euler = np.nan_to_num(motion.euler_xyz()[:, idx, :], nan=0.0)
    quat = motion.quaternions()[:, idx, :]
    if smooth_s > 0:
        quat = smooth_quaternions(quat, int(round(smooth_s * motion.fps)))
    if center == "mean":
        quat = quat_relative(mean_rotation(quat)[None], quat)
    elif center == "rest":
        quat = quat_relative(rest_rotation(quat, motion.fps, seconds=rest_s)[None], quat)
    elif center is not None:
        raise ParameterError(f"center={center!r}, must be one of {sorted(CENTERS)} or None")
    quat = np.ascontiguousarray(quat)
    euler.setflags(write=False)
    quat.setflags(write=False)
    out = PoseFeatures(tuple(joints), euler, quat, motion.fps)
    motion._cache[key] = out
    return out


def joint_weights(
    template: PoseFeatures, how="motion", *, noise_deg: float = AlignConfig.weight_noise_deg, floor: float = AlignConfig.weight_floor
) -> np.ndarray:
    """Per-joint weights W (eq. 7), normalised to sum 1.

    ``"equal"``: all ones (the paper; not normalised). ``"motion"``: joints that move in the
    template matter, joints that stay still matter less. A joint's activity is the 95th
    percentile of its rotation's geodesic distance from its median pose, in degrees; its weight
    is ``max(activity - noise_deg, 0) + floor`` (``noise_deg`` is capture noise, ``floor`` keeps
    still joints in play so a patient who moves a joint the template keeps still is still
    seen; :class:`~pipeline.config.AlignConfig` ``weight_noise_deg``, ``weight_floor``),
    normalised. A mapping ``{joint: weight}`` is used as given (absent joints 0).
    """
    n = len(template.joints)
    if isinstance(how, dict):
        unknown = set(how) - set(template.joints)
        if unknown:
            raise ParameterError(f"weights name joints not compared: {sorted(unknown)}")
        w = np.array([float(how.get(j, 0.0)) for j in template.joints])
        if not np.all(np.isfinite(w)) or w.min() < 0 or w.sum() <= 0:
            raise ParameterError(f"weights={how!r}, must be finite, >= 0, not all zero")
        return w
    if how == "equal":
        return np.ones(n)
    if how != "motion":
        raise ParameterError(f"weights={how!r}, must be one of {sorted(WEIGHTINGS)} or a mapping")
    q = template.quat
    ang = quat_angle(q, median_rotation(q)[None])
    activity = np.percentile(ang, 95, axis=0)
    w = np.maximum(activity - noise_deg, 0.0) + floor
    return w / w.sum()


def config_weights(template: PoseFeatures, config: AlignConfig, weights=None) -> np.ndarray:
    """:func:`joint_weights` of ``template`` with ``config``'s weighting (``weights`` overrides
    ``config.weights``, e.g. a template sidecar's mapping) and noise settings."""
    return joint_weights(template, config.weights if weights is None else weights, noise_deg=config.weight_noise_deg, floor=config.weight_floor)


def features(motion: Motion, joints: tuple[str, ...], config: AlignConfig) -> PoseFeatures:
    """:func:`pose_features` with ``config``'s centring, smoothing and rest window."""
    return pose_features(motion, joints, center=config.center, smooth_s=config.smooth_s, rest_s=config.rest_s)


def resample_index(n_frames: int, fps: float, target_fps: float | None) -> np.ndarray:
    """Original frame indices sampled at ``target_fps`` (nearest frame); identity when None or
    not faster."""
    if target_fps is None or target_fps >= fps:
        return np.arange(n_frames)
    n_out = max(1, int(np.ceil(n_frames * target_fps / fps - 1e-9)))
    idx = np.round(np.arange(n_out) * fps / target_fps).astype(np.int64)
    return np.minimum(idx, n_frames - 1)


def difference(t: PoseFeatures, e: PoseFeatures, w: np.ndarray, distance: str) -> np.ndarray:
    """D [n_states, n_frames] of two feature sets: Euler in float64 (the paper's), quaternion in
    float32, degrees."""
    if distance == "euler":
        return difference_euler(t.euler, e.euler, weights=w, dtype=np.float64)
    return difference_quaternion(t.quat, e.quat, weights=w, dtype=np.float32)


def auto_tau(D, *, fraction: float = AlignConfig.tau_fraction, min_deg: float = AlignConfig.tau_min_deg, memory_budget: int = MEMORY_BUDGET) -> float:
    """Temperature of the exponential evidence picked from D: ``fraction`` of the median over
    frames of each column's median (a tenth by default, so a frame a typical mismatch away is
    e^-10 less likely), floored at ``min_deg`` degrees. ``D`` may be a :class:`DifferenceBlocks`
    (its columns are made a block at a time; the same value)."""
    if isinstance(D, DifferenceBlocks):
        step = D.block_frames(memory_budget)
        cols = np.concatenate([np.median(D(t0, min(D.n_frames, t0 + step)), axis=0) for t0 in range(0, D.n_frames, step)])
    else:
        cols = np.median(D, axis=0)
    med = float(np.median(cols))
    return max(fraction * med, min_deg)


@dataclass(frozen=True, eq=False)
class DifferenceBlocks:
    """The difference matrix of stacked templates against one exercise, made on demand.

    ``D = vstack([difference(t, exercise, w, distance) for t, w in zip(templates, weights)])``
    of shape ``[n_states, n_frames]`` (states: the templates' frames in order), never stored:
    ``blocks(t0, t1)`` returns its columns ``t0:t1``, bit for bit those of the whole matrix (every
    cell is computed on its own), and :meth:`along` its entries along a path. Hand it to
    :func:`decode` or :func:`pipeline.hmm.forward_viterbi` in place of ``D``.

    Attributes
    ----------
    templates : tuple of PoseFeatures, each at the analysis rate
    weights : tuple of ndarray [shape=(n_joints,)], one per template
    exercise : PoseFeatures
    distance : {"euler", "quaternion"}
    """

    templates: tuple
    weights: tuple
    exercise: PoseFeatures
    distance: str

    def __post_init__(self):
        if len(self.templates) == 0 or len(self.templates) != len(self.weights):
            raise ParameterError(f"{len(self.templates)} templates and {len(self.weights)} weights, must be as many and >= 1")
        if self.distance not in DISTANCES:
            raise ParameterError(f"distance={self.distance!r}, must be one of {sorted(DISTANCES)}")

    @property
    def n_states(self) -> int:
        return int(sum(t.n_frames for t in self.templates))

    @property
    def n_frames(self) -> int:
        return self.exercise.n_frames

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_states, self.n_frames)

    @property
    def starts(self) -> np.ndarray:
        """First state of each template, int64."""
        return np.concatenate([[0], np.cumsum([t.n_frames for t in self.templates])[:-1]]).astype(np.int64)

    def block_frames(self, memory_budget: int = MEMORY_BUDGET) -> int:
        """Frames per block that keep one float64 block within a quarter of the budget (>= 64)."""
        return max(64, (memory_budget // 4 // max(8 * self.n_states, 1)) // 64 * 64)

    def __call__(self, t0: int, t1: int) -> np.ndarray:
        ex = self.exercise.take(np.arange(t0, t1), self.exercise.fps)
        return np.vstack([difference(t, ex, w, self.distance) for t, w in zip(self.templates, self.weights, strict=True)])

    def materialise(self) -> np.ndarray:
        """The whole ``D`` (``n_states x n_frames``: only where that fits)."""
        return self(0, self.n_frames)

    def along(self, path) -> np.ndarray:
        """``D[path[t], t]`` for every frame, float64, without the matrix."""
        path = np.asarray(path, dtype=np.int64)
        if path.shape != (self.n_frames,) or path.min() < 0 or path.max() >= self.n_states:
            raise ParameterError(f"path shape={path.shape!r}, must be ({self.n_frames},) states in [0, {self.n_states})")
        starts = self.starts
        which = np.searchsorted(starts, path, side="right") - 1
        out = np.empty(self.n_frames)
        for k, (t, w) in enumerate(zip(self.templates, self.weights, strict=True)):
            frames = np.flatnonzero(which == k)
            if frames.size == 0:
                continue
            ex = self.exercise.take(frames, self.exercise.fps)
            lo = path[frames] - starts[k]
            if self.distance == "euler":
                d = difference_band(t.euler, ex.euler, lo, 1, distance="euler", weights=w, dtype=np.float64)
            else:
                d = difference_band(t.quat, ex.quat, lo, 1, distance="quaternion", weights=w, dtype=np.float32)
            out[frames] = d[:, 0]
        return out


@dataclass(frozen=True)
class Decoded:
    """What :func:`decode` returns: the Viterbi path and log-probability, the forward-filter
    result, and the exponential-evidence temperature used (None for 1/D)."""

    viterbi_path: np.ndarray
    log_prob: float
    filter: object
    tau: float | None
    views: dict | None = None  # pictures of D and P (:mod:`pipeline.views`), with ``view``


def decode(
    D, config: AlignConfig, *, alpha: float, segments=None, cyclic=None, keep_posterior: bool = False,
    memory_budget: int = MEMORY_BUDGET, n_threads: int | None = None, view: tuple[int, int] | None = None,
) -> Decoded:
    """Evidence from D, the Gaussian band, forward filter and Viterbi (analysis rate).

    ``D`` is the ``[n_states, n_frames]`` difference matrix (degrees) or a
    :class:`DifferenceBlocks` that makes it a block of frames at a time (made whole first when
    that takes under a quarter of ``memory_budget`` at 8 bytes a cell). Either way evidence and
    backpointers are streamed within ``memory_budget`` bytes
    (:func:`pipeline.hmm.forward_viterbi`): the same results as the whole-matrix decoders.
    ``view`` (rows, columns) also makes pictures of D and P of at most that size
    (``Decoded.views``, see :mod:`pipeline.views`).
    """
    if isinstance(D, DifferenceBlocks) and 8 * D.n_states * D.n_frames <= memory_budget // 4:
        # small enough to make once: the tau pass and the decode then read one matrix instead of
        # making it twice (its cells are the same either way: DifferenceBlocks is D bit for bit)
        D = D.materialise()
    n_states = D.n_states if isinstance(D, DifferenceBlocks) else np.shape(D)[0]
    band = transition_gaussian(
        n_states,
        sigma2=config.sigma2,
        alpha=alpha,
        floor=config.floor,
        cyclic=config.cyclic if cyclic is None else cyclic,
        edge=config.edge,
        segments=segments,
    )
    tau = None
    if config.evidence == "exponential":
        tau = config.tau if config.tau is not None else auto_tau(D, fraction=config.tau_fraction, min_deg=config.tau_min_deg, memory_budget=memory_budget)
    budget = memory_budget
    if not isinstance(D, DifferenceBlocks):
        # D is already whole (4-8 B per cell): keep the backpointers whole too (1-2 B per cell)
        # rather than checkpoint them, which would run the Viterbi recursion twice (measured 2x
        # at 48k x 3.5k) to save a fifth of the memory
        budget += 2 * D.shape[0] * D.shape[1] * (1 if band.width <= 127 else 2)
    res = forward_viterbi(
        D, band, n_frames=D.n_frames if isinstance(D, DifferenceBlocks) else None, evidence=config.evidence,
        eps=config.eps, tau=tau, keep_posterior=keep_posterior, memory_budget=budget, n_threads=n_threads, view=view,
    )
    return Decoded(res.viterbi_path, res.log_prob, res.filter, tau, res.views)


@dataclass(frozen=True)
class Hindsight:
    """What :func:`hindsight_path` returns.

    Attributes
    ----------
    path : ndarray [n_frames] int64, template frame (own rate) per exercise frame (own rate)
    difference : ndarray [n_frames] float64, D at (path, frame), degrees
    how : str, ``"refined"`` (inside the first band), ``"refined-widened"`` (the band had to
        grow), ``"full"`` (full-rate decode: asked for, or the band kept touching its edge)
    radius : int, template frames of the last band (0 for ``"full"``)
    """

    path: np.ndarray
    difference: np.ndarray
    how: str
    radius: int


def _cell_log_evidence(d, config: AlignConfig, tau):
    """Log evidence of D cells without the per-frame normaliser (it does not move the path)."""
    d = np.asarray(d, dtype=np.float64)
    if config.evidence == "inverse":
        return -np.log(np.maximum(d, config.eps))
    return -d / tau


def hindsight_path(
    template: PoseFeatures,
    exercise: PoseFeatures,
    w: np.ndarray,
    config: AlignConfig,
    *,
    coarse_path: np.ndarray,
    coarse_fps: float,
    tau: float | None,
    cyclic: bool | None = None,
    memory_budget: int = MEMORY_BUDGET,
) -> Hindsight:
    """The Viterbi path at the recordings' own rates (``config.hindsight``).

    The model is the config's at the own rates: ``alpha = state_velocity * template.fps /
    exercise.fps`` (rate-aware), the same ``sigma2``, floor and edge, and the analysis-rate
    ``tau``. ``"full"`` decodes it over every template frame (streamed,
    :func:`pipeline.hmm.forward_viterbi`). ``"refined"`` decodes it only inside a band of
    ``refine_radius_s`` template seconds around ``coarse_path`` upsampled (linear between
    analysis frames, nearest across jumps; :func:`pipeline.hmm.viterbi_window`): the same
    path wherever the full-rate path stays in the band. When the refined path touches the
    band's edge the band doubles (``refine_widen`` times at most), then the full decode is used.

    Parameters
    ----------
    template, exercise : PoseFeatures at their own rates
    w : ndarray [n_joints], the joint weights of the analysis
    config : AlignConfig
    coarse_path : ndarray [n_analysis_frames] int64, template frames (own rate) per analysis
        exercise frame
    coarse_fps : float, the analysis exercise rate
    tau : float or None, the analysis-rate temperature (exponential evidence)
    cyclic : bool, optional (default ``config.cyclic``)
    """
    n_states, n_frames = template.n_frames, exercise.n_frames
    alpha = config.state_velocity * (template.fps / exercise.fps if config.rate_aware else 1.0)
    band = transition_gaussian(n_states, sigma2=config.sigma2, alpha=alpha, floor=config.floor,
                               cyclic=config.cyclic if cyclic is None else cyclic, edge=config.edge)
    blocks = DifferenceBlocks((template,), (w,), exercise, config.distance)

    def full():
        res = forward_viterbi(blocks, band, n_frames=n_frames, evidence=config.evidence, eps=config.eps,
                              tau=tau, memory_budget=memory_budget)
        return Hindsight(res.viterbi_path, blocks.along(res.viterbi_path), "full", 0)

    if config.hindsight == "full":
        return full()
    # centre of the band at each own-rate exercise frame: the coarse path, linear in between
    c = np.asarray(coarse_path, dtype=np.float64)
    u = np.arange(n_frames) * (coarse_fps / exercise.fps)
    i0 = np.minimum(np.floor(u).astype(np.int64), len(c) - 1)
    i1 = np.minimum(i0 + 1, len(c) - 1)
    frac = u - i0
    step = c[i1] - c[i0]
    nearest = c[np.minimum(np.round(u).astype(np.int64), len(c) - 1)]
    radius = max(1, int(round(config.refine_radius_s * template.fps)))
    smooth = np.abs(step) <= radius
    centre = np.where(smooth, c[i0] + frac * step, nearest)
    how = "refined"
    for attempt in range(config.refine_widen + 1):
        width = min(2 * radius + 1, n_states)
        lo = np.clip(np.round(centre).astype(np.int64) - radius, 0, n_states - width)
        d = difference_band(template.euler if config.distance == "euler" else template.quat,
                            exercise.euler if config.distance == "euler" else exercise.quat,
                            lo, width, distance=config.distance, weights=w,
                            dtype=np.float64 if config.distance == "euler" else np.float32)
        path, _ = viterbi_window(_cell_log_evidence(d, config, tau), lo, band)
        k = path - lo
        touched = ((k == 0) & (lo > 0)) | ((k == width - 1) & (lo + width < n_states))
        if not touched.any() or width == n_states:
            return Hindsight(path, d[np.arange(n_frames), k].astype(np.float64), how, radius)
        if attempt < config.refine_widen:
            radius *= 2
            how = "refined-widened"
    return full()


def align_features(
    template: PoseFeatures,
    exercise: PoseFeatures,
    config: AlignConfig,
    *,
    weights: np.ndarray | None = None,
    keep_matrices: bool = False,
    segments=None,
    cyclic=None,
    view: tuple[int, int] | None = None,
) -> Alignment:
    """Align pose features (see :func:`align`); ``segments`` makes a concatenated library;
    ``view`` (rows, columns) keeps pictures of D and the posterior (``Alignment.views``)."""
    t_idx = resample_index(template.n_frames, template.fps, config.analysis_fps)
    e_idx = resample_index(exercise.n_frames, exercise.fps, config.analysis_fps)
    t_fps = template.fps if len(t_idx) == template.n_frames else config.analysis_fps
    e_fps = exercise.fps if len(e_idx) == exercise.n_frames else config.analysis_fps
    ta, ea = template.take(t_idx, t_fps), exercise.take(e_idx, e_fps)
    w = config_weights(template, config) if weights is None else np.asarray(weights, dtype=np.float64)
    blocks = DifferenceBlocks((ta,), (w,), ea, config.distance)
    n_states, n_frames = blocks.shape
    # D whole when it fits a quarter of the decode's budget (or a report keeps it); otherwise made
    # a block of frames at a time by every pass (the decode, the DTW baseline, the path's cells)
    itemsize = 8 if config.distance == "euler" else 4
    streamed = not keep_matrices and itemsize * n_states * n_frames > MEMORY_BUDGET // 4
    D = blocks if streamed else difference(ta, ea, w, config.distance)
    alpha = config.state_velocity * (t_fps / e_fps if config.rate_aware else 1.0)
    seg = segments
    if seg is not None and len(t_idx) != template.n_frames:
        # map segment starts (original frames) to analysis states
        seg = [int(np.searchsorted(t_idx, s)) for s in seg]
    dec = decode(D, config, alpha=alpha, segments=seg, cyclic=cyclic, keep_posterior=keep_matrices, view=view,
                 memory_budget=MEMORY_BUDGET)
    vpath, filt, tau, log_prob = dec.viterbi_path, dec.filter, dec.tau, dec.log_prob
    if streamed:
        dpath, _ = dtw_streamed(blocks, n_states, n_frames, block_frames=blocks.block_frames(MEMORY_BUDGET))
        along = blocks.along(vpath)
    else:
        dpath = dtw(D)
        along = D[vpath, np.arange(n_frames)].astype(np.float64)
    # map back to original exercise frames (nearest analysis frame)
    if len(e_idx) == exercise.n_frames:
        back = np.arange(exercise.n_frames)
    else:
        back = np.minimum(np.round(np.arange(exercise.n_frames) * e_fps / exercise.fps).astype(np.int64), n_frames - 1)
    conf = filt.confidence[back]
    resampled = len(t_idx) != template.n_frames or len(e_idx) != exercise.n_frames
    if config.hindsight != "analysis" and resampled and segments is None:
        hs = hindsight_path(template, exercise, w, config, coarse_path=t_idx[vpath], coarse_fps=e_fps, tau=tau, cyclic=cyclic)
        hind_path, hind_diff, how = hs.path, hs.difference, hs.how
    else:
        hind_path, hind_diff, how = t_idx[vpath][back], along[back], "analysis"
    return Alignment(
        viterbi_path=hind_path,
        filtered_path=t_idx[filt.filtered_path][back],
        confidence=conf,
        max_probability=filt.max_probability[back],
        unsure=conf < config.confidence_threshold,
        difference=hind_diff,
        path_cost=float(along.sum()),
        dtw_path=t_idx[dpath][back],
        log_prob=log_prob,
        joints=template.joints,
        weights=w,
        alpha=alpha,
        tau=tau,
        config=config,
        template_index=t_idx,
        exercise_index=e_idx,
        D=D if keep_matrices else None,
        posterior=filt.posterior if keep_matrices else None,
        hindsight=how,
        views=dec.views,
    )


def align(template: Motion, exercise: Motion, config: AlignConfig | None = None, *, keep_matrices: bool = False) -> Alignment:
    """Align ``exercise`` to ``template`` in time.

    Parameters
    ----------
    template, exercise : Motion
        Recordings of one skeleton family (joints matched by name).
    config : AlignConfig, optional
        Default ``AlignConfig()``; ``AlignConfig.paper()`` for the paper's model.
    keep_matrices : bool
        Keep D and the float32 posterior (for reports); off by default to bound memory.

    Returns
    -------
    Alignment
    """
    config = config or AlignConfig()
    joints = pair_joints(template, exercise, config.joints)
    return align_features(features(template, joints, config), features(exercise, joints, config), config, keep_matrices=keep_matrices)
