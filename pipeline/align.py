"""Align an exercise recording to a template in time (paper sections 5.2 to 6.3).

Public API
----------
- :class:`AlignConfig` (defined in :mod:`pipeline.config`) : every knob of the model;
  ``AlignConfig.paper()`` is exactly the paper's.
- :func:`align` : template and exercise :class:`~pipeline.bvh.Motion` -> :class:`Alignment`.
- :func:`compared_joints`, :func:`joint_weights`, :func:`config_weights`, :func:`pose_features`,
  :func:`features` : the pieces ``align`` uses.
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

from pipeline.bvh import Motion
from pipeline.config import CENTERS, DISTANCES, EVIDENCE, WEIGHTINGS, AlignConfig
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
from pipeline.joints import compared_joints as _compared_joints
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
    "compared_joints",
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
    """Joints to compare (:func:`pipeline.joints.compared_joints`), in template order."""
    return _compared_joints(template, exercise, joints=joints, roles=("template", "exercise"))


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


def auto_tau(D: np.ndarray, *, fraction: float = AlignConfig.tau_fraction, min_deg: float = AlignConfig.tau_min_deg) -> float:
    """Temperature of the exponential evidence picked from D: ``fraction`` of the median over
    frames of each column's median (a tenth by default, so a frame a typical mismatch away is
    e^-10 less likely), floored at ``min_deg`` degrees."""
    med = float(np.median(np.median(D, axis=0)))
    return max(fraction * med, min_deg)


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
        tau = config.tau if config.tau is not None else auto_tau(D, fraction=config.tau_fraction, min_deg=config.tau_min_deg)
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
    t_idx = resample_index(template.n_frames, template.fps, config.analysis_fps)
    e_idx = resample_index(exercise.n_frames, exercise.fps, config.analysis_fps)
    t_fps = template.fps if len(t_idx) == template.n_frames else config.analysis_fps
    e_fps = exercise.fps if len(e_idx) == exercise.n_frames else config.analysis_fps
    ta, ea = template.take(t_idx, t_fps), exercise.take(e_idx, e_fps)
    w = config_weights(template, config) if weights is None else np.asarray(weights, dtype=np.float64)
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
    config = config or AlignConfig()
    joints = compared_joints(template, exercise, config.joints)
    return align_features(features(template, joints, config), features(exercise, joints, config), config, keep_matrices=keep_matrices)
