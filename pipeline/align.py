"""Align an exercise recording to a template in time (paper sections 5.2 to 6.3).

Public API
----------
- :class:`AlignConfig` : every knob of the model; ``AlignConfig.paper()`` is exactly the paper's.
- :func:`align` : template and exercise :class:`~pipeline.bvh.Motion` -> :class:`Alignment`.
- :func:`compared_joints`, :func:`joint_weights`, :func:`pose_features` : the pieces ``align`` uses.
- :data:`DISTANCES`, :data:`EVIDENCE`, :data:`WEIGHTINGS` : the option sets.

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

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from pipeline.bvh import Motion
from pipeline.distance import difference_euler, difference_quaternion
from pipeline.dtw import dtw
from pipeline.errors import ParameterError
from pipeline.hmm import (
    evidence_exponential,
    evidence_inverse,
    forward_filter,
    log_evidence_exponential,
    log_evidence_inverse,
    transition_gaussian,
    viterbi,
)

__all__ = [
    "DISTANCES",
    "EVIDENCE",
    "WEIGHTINGS",
    "AlignConfig",
    "Alignment",
    "align",
    "align_features",
    "compared_joints",
    "joint_weights",
    "pose_features",
    "resample_index",
    "PoseFeatures",
    "Decoded",
    "decode",
    "auto_tau",
    "difference",
]

DISTANCES = frozenset({"euler", "quaternion"})
EVIDENCE = frozenset({"inverse", "exponential"})
WEIGHTINGS = frozenset({"equal", "motion"})


@dataclass(frozen=True)
class AlignConfig:
    """Options of the alignment model.

    Attributes
    ----------
    distance : {"euler", "quaternion"}
        Per-joint pose distance: 2-norm of Euler angle differences (eq. 3) or quaternion
        geodesic angle (eq. 6). Quaternions are immune to Euler flips and +-180 wraps.
    joints : tuple of str or None
        Compared joints; ``None`` = every joint with rotation channels except the roots.
    weights : {"equal", "motion"} or dict
        Per-joint weights W (eq. 7): all ones, derived from how much each joint moves in the
        template (see :func:`joint_weights`), or an explicit ``{joint: weight}`` mapping
        (joints not named get weight 0).
    sigma2 : float, states^2
        Variance of the Gaussian transition (paper: 5).
    state_velocity : float
        Expected template time per exercise time (paper: 1).
    rate_aware : bool
        Convert ``state_velocity`` to frames with the two frame rates (False: the paper).
    evidence : {"inverse", "exponential"}
        ``1/D`` (paper eq. 11) or ``exp(-D / tau)``.
    tau : float or None, degrees
        Temperature of the exponential evidence; ``None`` picks it from the data.
    eps : float, degrees
        Floor on D for the inverse evidence, so identical frames do not divide by zero.
    floor : float
        Uniform transition floor (any state can reach any other, section 6.2.4).
    edge : {"renormalize", "leak"}
        Transition columns cut at the template end: rescaled to 1 (the paper) or left
        sub-stochastic (no trap at the last frame, FINDINGS.md item 1).
    cyclic : bool
        The template loops (last frame leads to the first).
    analysis_fps : float or None
        Resample both recordings to this rate before aligning (``None``: no resampling).
    confidence_threshold : float, 1/states^2
        Frames with confidence ``1/var`` below this are marked unsure (Fig. 25).
    center : {"rest", "mean"} or None
        Compare quaternions relative to each recording's own reference pose per joint, so a
        constant posture offset between two people (arms held 20 degrees apart at rest,
        FINDINGS.md item 5) does not count as a pose difference; the movement does. ``"rest"``:
        the pose of the first half second (frame 0 skipped: CMU takes start with a T-pose);
        ``"mean"``: the mean pose (recognition uses it; it makes standing still look like the
        middle of every exercise, which recognition's movement check catches). ``None`` (the
        default for alignment, and the paper): raw rotations; a truncated or corrupted session
        moves its mean pose, which cost path accuracy when centred.
    smooth_s : float, seconds
        Low-pass the quaternions with a centred moving average this long before comparing
        (0: off, the default for alignment and the paper; recognition uses 0.2 s). Exercises are
        slow; capture jitter summed over 30 joints is not (FINDINGS.md item 3).
    """

    distance: str = "quaternion"
    joints: tuple[str, ...] | None = None
    weights: str | dict = "motion"
    sigma2: float = 1.0
    state_velocity: float = 1.0
    rate_aware: bool = True
    evidence: str = "exponential"
    tau: float | None = None
    eps: float = 1e-6
    floor: float = 1e-4
    edge: str = "leak"
    cyclic: bool = False
    analysis_fps: float | None = 30.0
    confidence_threshold: float = 0.01
    center: str | None = None
    smooth_s: float = 0.0

    @classmethod
    def paper(cls, **overrides) -> AlignConfig:
        """Exactly the paper's model: Euler distance, every rotating joint but the root, equal
        weights, no resampling, sigma^2 = 5, alpha = 1 frame per frame, evidence 1/D, prior from
        frame 0, no floor, columns renormalised at the edges."""
        base = cls(
            distance="euler",
            joints=None,
            weights="equal",
            sigma2=5.0,
            state_velocity=1.0,
            rate_aware=False,
            evidence="inverse",
            tau=None,
            eps=1e-6,
            floor=0.0,
            edge="renormalize",
            cyclic=False,
            analysis_fps=None,
            center=None,
            smooth_s=0.0,
        )
        return replace(base, **overrides)

    def validate(self) -> AlignConfig:
        if self.distance not in DISTANCES:
            raise ParameterError(f"distance={self.distance!r}, must be one of {sorted(DISTANCES)}")
        if self.evidence not in EVIDENCE:
            raise ParameterError(f"evidence={self.evidence!r}, must be one of {sorted(EVIDENCE)}")
        if isinstance(self.weights, str) and self.weights not in WEIGHTINGS:
            raise ParameterError(f"weights={self.weights!r}, must be one of {sorted(WEIGHTINGS)} or a mapping")
        if not self.sigma2 > 0:
            raise ParameterError(f"sigma2={self.sigma2!r}, must be > 0")
        if not self.state_velocity >= 0:
            raise ParameterError(f"state_velocity={self.state_velocity!r}, must be >= 0")
        if self.tau is not None and not self.tau > 0:
            raise ParameterError(f"tau={self.tau!r}, must be > 0")
        if not 0 <= self.floor < 1:
            raise ParameterError(f"floor={self.floor!r}, must be in [0, 1)")
        if self.analysis_fps is not None and not self.analysis_fps > 0:
            raise ParameterError(f"analysis_fps={self.analysis_fps!r}, must be > 0")
        if self.center is not None and self.center not in CENTERS:
            raise ParameterError(f"center={self.center!r}, must be one of {sorted(CENTERS)} or None")
        if not self.smooth_s >= 0:
            raise ParameterError(f"smooth_s={self.smooth_s!r}, must be >= 0")
        if not self.confidence_threshold > 0:
            raise ParameterError(f"confidence_threshold={self.confidence_threshold!r}, must be > 0")
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["joints"] = list(self.joints) if self.joints is not None else None
        return d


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
    difference : ndarray [n_frames] float64, D at (viterbi state, frame), degrees
    path_cost : float, D summed along the Viterbi path (analysis frames), degrees
    dtw_path : ndarray [n_frames] int64, classic DTW baseline (section 6.1)
    log_prob : float, log probability of the Viterbi path
    joints : tuple of str, compared joints
    weights : ndarray [n_joints], the weights used
    alpha : float, state velocity in analysis template frames per analysis exercise frame
    tau : float or None, exponential evidence temperature used
    config : AlignConfig
    D : ndarray [n_states, n_frames] at the analysis rate, only with ``keep_matrices``
    posterior : ndarray float32 [n_states, n_frames], only with ``keep_matrices``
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


def compared_joints(template: Motion, exercise: Motion | None = None, joints=None) -> tuple[str, ...]:
    """Joints to compare: ``joints`` if given (all must exist in both), else every joint with
    rotation channels except the roots, present in both recordings, in template order."""
    sk = template.skeleton
    if joints is not None:
        joints = tuple(joints)
        for name in joints:
            for m in (template, exercise):
                if m is not None and name not in m.skeleton:
                    raise ParameterError(f"joint {name!r} is not in {m.source}; joints are {m.skeleton.names}")
        if not joints:
            raise ParameterError("joints=(), must name at least one joint")
        return joints
    out = tuple(
        j.name
        for j in sk.joints
        if j.parent >= 0 and j.has_rotation and (exercise is None or (j.name in exercise.skeleton and exercise.skeleton.joints[exercise.skeleton.index(j.name)].has_rotation))
    )
    wanted = sum(1 for j in sk.joints if j.parent >= 0 and j.has_rotation)
    if not out or (exercise is not None and len(out) < max(1, wanted // 2)):
        raise ParameterError(
            f"mismatched skeletons: {exercise.source if exercise else ''} shares {len(out)} of the {wanted} rotating joints of "
            f"{template.source}; compare recordings of one skeleton family (or name --joints)"
        )
    return out


def mean_rotation(quat: np.ndarray) -> np.ndarray:
    """Per-joint mean rotation of ``quat [n_frames, n_joints, 4]`` (sign-aligned, normalised)."""
    ref = quat[quat.shape[0] // 2]
    sign = np.sign(np.sum(quat * ref, axis=-1, keepdims=True))
    sign[sign == 0] = 1
    m = (quat * sign).mean(axis=0)
    return m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)


def quat_relative(ref: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``conj(ref) * quat`` (scalar-last), broadcast over frames: rotation relative to ``ref``."""
    x1, y1, z1, w1 = (-ref[..., 0], -ref[..., 1], -ref[..., 2], ref[..., 3])
    x2, y2, z2, w2 = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def smooth_quaternions(quat: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of ``n`` frames over axis 0, sign-continuous, renormalised."""
    if n <= 1 or quat.shape[0] < 2:
        return quat
    from scipy.ndimage import uniform_filter1d

    q = quat.copy()
    flip = np.sum(q[1:] * q[:-1], axis=-1) < 0
    sign = np.where(np.cumsum(flip, axis=0) % 2 == 1, -1.0, 1.0)
    q[1:] *= sign[..., None]
    q = uniform_filter1d(q, size=n, axis=0, mode="nearest")
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def rest_rotation(quat: np.ndarray, fps: float, *, seconds: float = 0.5) -> np.ndarray:
    """Per-joint reference pose: the mean rotation over the first ``seconds`` (frame 0 skipped)."""
    n = quat.shape[0]
    lo = 1 if n > 2 else 0
    hi = min(n, lo + max(1, int(round(seconds * fps))))
    return mean_rotation(quat[lo:hi])


CENTERS = frozenset({"rest", "mean"})


def pose_features(motion: Motion, joints: tuple[str, ...], *, center: str | None = None, smooth_s: float = 0.0) -> PoseFeatures:
    """Euler angles and quaternions of ``joints``; with ``center`` the quaternions are taken
    relative to the recording's mean pose per joint (see ``AlignConfig.center``), with
    ``smooth_s`` low-passed over that many seconds. Memoised on the Motion (its values never
    change): a template's features are made once per worker, not once per session."""
    key = ("pose_features", tuple(joints), center, float(smooth_s))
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
        quat = quat_relative(rest_rotation(quat, motion.fps)[None], quat)
    elif center is not None:
        raise ParameterError(f"center={center!r}, must be one of {sorted(CENTERS)} or None")
    quat = np.ascontiguousarray(quat)
    euler.setflags(write=False)
    quat.setflags(write=False)
    out = PoseFeatures(tuple(joints), euler, quat, motion.fps)
    motion._cache[key] = out
    return out


def joint_weights(template: PoseFeatures, how="motion") -> np.ndarray:
    """Per-joint weights W (eq. 7), normalised to sum 1.

    ``"equal"``: all ones (the paper; not normalised). ``"motion"``: joints that move in the
    template matter, joints that stay still matter less. A joint's activity is the 95th
    percentile of its rotation's geodesic distance from its median pose, in degrees; its weight
    is ``max(activity - 2, 0) + 0.5`` (2 degrees is capture noise, 0.5 keeps still joints in
    play so a patient who moves a joint the template keeps still is still seen), normalised.
    A mapping ``{joint: weight}`` is used as given (absent joints 0).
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
    # reference pose per joint: the component-wise median of the sign-aligned quaternions
    ref = q[q.shape[0] // 2]
    sign = np.sign(np.sum(q * ref, axis=-1, keepdims=True))
    sign[sign == 0] = 1
    mean = np.median(q * sign, axis=0)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    d = np.abs(np.sum(q * mean, axis=-1)).clip(0, 1)
    ang = np.degrees(2 * np.arccos(d))
    activity = np.percentile(ang, 95, axis=0)
    w = np.maximum(activity - 2.0, 0.0) + 0.5
    return w / w.sum()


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


def auto_tau(D: np.ndarray) -> float:
    """Temperature of the exponential evidence picked from D: a tenth of the median over frames
    of each column's median, so a frame a typical mismatch away is e^-10 less likely (degrees).
    Floored at 0.5 degrees."""
    med = float(np.median(np.median(D, axis=0)))
    return max(0.1 * med, 0.5)


@dataclass(frozen=True)
class Decoded:
    """What :func:`decode` returns: the Viterbi path and log-probability, the forward-filter
    result, and the exponential-evidence temperature used (None for 1/D)."""

    viterbi_path: np.ndarray
    log_prob: float
    filter: object
    tau: float | None


def decode(D: np.ndarray, config: AlignConfig, *, alpha: float, segments=None, cyclic=None, keep_posterior: bool = False) -> Decoded:
    """Evidence from D, the Gaussian band, forward filter and Viterbi (analysis rate)."""
    band = transition_gaussian(
        D.shape[0],
        sigma2=config.sigma2,
        alpha=alpha,
        floor=config.floor,
        cyclic=config.cyclic if cyclic is None else cyclic,
        edge=config.edge,
        segments=segments,
    )
    tau = None
    if config.evidence == "inverse":
        ev = evidence_inverse(D, eps=config.eps)
    else:
        tau = config.tau if config.tau is not None else auto_tau(D)
        ev = evidence_exponential(D, tau=tau)
    filt = forward_filter(ev, band, keep_posterior=keep_posterior)
    del ev
    log_ev = log_evidence_inverse(D, eps=config.eps) if tau is None else log_evidence_exponential(D, tau=tau)
    vpath, log_prob = viterbi(log_ev, band)
    return Decoded(vpath, float(log_prob), filt, tau)


def align_features(
    template: PoseFeatures,
    exercise: PoseFeatures,
    config: AlignConfig,
    *,
    weights: np.ndarray | None = None,
    keep_matrices: bool = False,
    segments=None,
    cyclic=None,
) -> Alignment:
    """Align pose features (see :func:`align`); ``segments`` makes a concatenated library."""
    config.validate()
    t_idx = resample_index(template.n_frames, template.fps, config.analysis_fps)
    e_idx = resample_index(exercise.n_frames, exercise.fps, config.analysis_fps)
    t_fps = template.fps if len(t_idx) == template.n_frames else config.analysis_fps
    e_fps = exercise.fps if len(e_idx) == exercise.n_frames else config.analysis_fps
    ta, ea = template.take(t_idx, t_fps), exercise.take(e_idx, e_fps)
    w = joint_weights(template, config.weights) if weights is None else np.asarray(weights, dtype=np.float64)
    D = difference(ta, ea, w, config.distance)
    n_states, n_frames = D.shape
    alpha = config.state_velocity * (t_fps / e_fps if config.rate_aware else 1.0)
    seg = segments
    if seg is not None and len(t_idx) != template.n_frames:
        # map segment starts (original frames) to analysis states
        seg = [int(np.searchsorted(t_idx, s)) for s in seg]
    dec = decode(D, config, alpha=alpha, segments=seg, cyclic=cyclic, keep_posterior=keep_matrices)
    vpath, filt, tau, log_prob = dec.viterbi_path, dec.filter, dec.tau, dec.log_prob
    dpath = dtw(D)
    along = D[vpath, np.arange(n_frames)].astype(np.float64)
    # map back to original exercise frames (nearest analysis frame)
    if len(e_idx) == exercise.n_frames:
        back = np.arange(exercise.n_frames)
    else:
        back = np.minimum(np.round(np.arange(exercise.n_frames) * e_fps / exercise.fps).astype(np.int64), n_frames - 1)
    conf = filt.confidence[back]
    return Alignment(
        viterbi_path=t_idx[vpath][back],
        filtered_path=t_idx[filt.filtered_path][back],
        confidence=conf,
        max_probability=filt.max_probability[back],
        unsure=conf < config.confidence_threshold,
        difference=along[back],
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
    config = (config or AlignConfig()).validate()
    joints = compared_joints(template, exercise, config.joints)
    return align_features(
        pose_features(template, joints, center=config.center, smooth_s=config.smooth_s),
        pose_features(exercise, joints, center=config.center, smooth_s=config.smooth_s),
        config,
        keep_matrices=keep_matrices,
    )
