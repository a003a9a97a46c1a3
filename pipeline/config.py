"""Every number that changes an analysis result, in one frozen, self-validating config.

Public API
----------
- :class:`AnalysisConfig` : the whole analysis (templates, recognition, alignment, comparison);
  ``AnalysisConfig()`` is our measured default, ``AnalysisConfig.paper()`` the paper's model.
- :class:`TemplateConfig`, :class:`AlignConfig`, :class:`RecognitionConfig` (with
  :class:`MotionConfig`), :class:`RepetitionConfig`, :class:`CompareConfig` : its parts.
- :func:`load_config` : an ``AnalysisConfig`` from a TOML file of overrides.
- The version every stored result carries (library, this config's digest, the code):
  :mod:`pipeline.versions`.
- :data:`DISTANCES`, :data:`EVIDENCE`, :data:`WEIGHTINGS`, :data:`CENTERS`, :data:`RULES`,
  :data:`EDGES`, :data:`MODELS`, :data:`ROM_REFERENCES`.

Why one object
--------------
A stored result is only worth keeping while the code and the settings that made it are the ones
in use. Every threshold, window and fraction that the analysis reads lives here, so
``AnalysisConfig.digest()`` changes whenever any of them does, and the nightly job re-analyses
exactly the sessions whose stored ``analysis_version`` differs from tonight's. Every config
validates itself when it is made (``AlignConfig(distance="Euler")`` raises), including through
:func:`dataclasses.replace`.

Units: angles in degrees, durations in seconds, shares in [0, 1] unless a field says otherwise.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from pipeline.config_base import _choice, _Config, _finite, _integer, _share
from pipeline.config_motion import MotionConfig, SegmentConfig
from pipeline.errors import ParameterError
from schemas import lake as lake_schema

__all__ = [
    "DISTANCES",
    "EVIDENCE",
    "WEIGHTINGS",
    "CENTERS",
    "EDGES",
    "RULES",
    "MODELS",
    "ROM_REFERENCES",
    "HINDSIGHTS",
    "TemplateConfig",
    "FreezeConfig",
    "AlignConfig",
    "RecognitionConfig",
    "MotionConfig",
    "SegmentConfig",
    "RepetitionConfig",
    "CompareConfig",
    "AnalysisConfig",
    "load_config",
]

DISTANCES = frozenset({"euler", "quaternion"})
EVIDENCE = frozenset({"inverse", "exponential"})
WEIGHTINGS = frozenset({"equal", "motion"})
CENTERS = frozenset({"rest", "mean"})
EDGES = frozenset({"renormalize", "leak"})
RULES = frozenset({"motion", "paper"})
MODELS = lake_schema.MODELS  # the models a stored row may name (schemas.lake.ACCEPTED_VALUES)
ROM_REFERENCES = frozenset({"covered", "active"})
HINDSIGHTS = frozenset({"analysis", "refined", "full"})

#: Largest Gaussian variance accepted, states^2: the band spans ~11 sigma, so 1000 is a band of
#: ~700 states per column; more buys nothing and costs memory linearly.
MAX_SIGMA2 = 1000.0
#: Analysis rates and state velocities outside these are not physical for human movement.
FPS_RANGE = (1.0, 1000.0)
MAX_STATE_VELOCITY = 100.0


# ------------------------------------------------------------------------------------- the parts


@dataclass(frozen=True)
class TemplateConfig(_Config):
    """How a template's idle lead-in and tail are found (:func:`pipeline.library.active_span`).

    Attributes
    ----------
    trim_threshold_deg : float
        A frame is active when some rotating joint is further than this from the rest pose.
    trim_margin_s : float
        The active span is widened by this on each side.
    trim_rest_s : float
        The rest pose is taken in the middle of the first (last) this many seconds.
    """

    trim_threshold_deg: float = 4.0
    trim_margin_s: float = 0.25
    trim_rest_s: float = 0.5

    def _check(self) -> None:
        _finite("trim_threshold_deg", self.trim_threshold_deg, lo=0.0, hi=180.0, lo_open=True)
        _finite("trim_margin_s", self.trim_margin_s, lo=0.0, hi=60.0)
        _finite("trim_rest_s", self.trim_rest_s, lo=0.0, hi=60.0, lo_open=True)


@dataclass(frozen=True)
class AlignConfig(_Config):
    """Options of the alignment model (:func:`pipeline.align.align`).

    Attributes
    ----------
    distance : {"euler", "quaternion"}
        Per-joint pose distance: 2-norm of Euler angle differences (eq. 3) or quaternion
        geodesic angle (eq. 6). Quaternions are immune to Euler flips and +-180 wraps.
    joints : tuple of str or None
        Compared joints; ``None`` = every rotating joint but the body roots
        (:func:`pipeline.joints.compared_joints`).
    weights : {"equal", "motion"} or dict
        Per-joint weights W (eq. 7): all ones, derived from how much each joint moves in the
        template (:func:`pipeline.align.joint_weights`), or an explicit ``{joint: weight}``
        mapping (joints not named get weight 0).
    weight_noise_deg, weight_floor : float
        ``"motion"`` weights are ``max(activity - weight_noise_deg, 0) + weight_floor``: motion
        below capture noise does not count, and still joints keep a little weight.
    sigma2 : float, states^2
        Variance of the Gaussian transition (paper: 5), in (0, 1000].
    state_velocity : float
        Expected template time per exercise time (paper: 1).
    rate_aware : bool
        Convert ``state_velocity`` to frames with the two frame rates (False: the paper).
    evidence : {"inverse", "exponential"}
        ``1/D`` (paper eq. 11) or ``exp(-D / tau)``.
    tau : float or None, degrees
        Temperature of the exponential evidence; ``None`` picks it from the data:
        ``max(tau_fraction * median D, tau_min_deg)``.
    tau_fraction, tau_min_deg : float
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
        constant posture offset between two people (FINDINGS.md item 5) does not count as a
        pose difference. ``"rest"``: the mean pose over the first ``rest_s`` seconds (frame 0
        skipped: CMU takes start with a T-pose); ``"mean"``: the recording's mean pose.
        ``None`` (the default for alignment, and the paper): raw rotations.
    rest_s : float
        Length of the rest pose window for ``center="rest"``.
    smooth_s : float, seconds
        Low-pass the quaternions with a centred moving average this long (0: off).
    hindsight : {"analysis", "refined", "full"}
        Frame rate of the hindsight (Viterbi) path when ``analysis_fps`` resamples:
        ``"analysis"`` decodes at the analysis rate and maps the path back (nearest analysis
        frame); ``"full"`` decodes again at the recordings' own rates (the analysis-rate
        ``tau``); ``"refined"`` decodes at the recordings' own rates only inside a band of
        ``refine_radius_s`` around the analysis-rate path (coarse-to-fine,
        :func:`pipeline.align.hindsight_path`; the default: 99.99% of frames right on 16
        re-timed real takes, worst 99.86%, against 99.84% / 98.52% at 30 fps, for 1.02x a
        session's analysis CPU, ``benchmarks/hindsight_default.py``). No effect without
        resampling (the paper).
    refine_radius_s : float, template seconds
        Half-width of the refinement band around the upsampled analysis-rate path.
    refine_widen : int
        A refined path touching its band's edge doubles the band, at most this many times;
        then the full-rate decode is used.
    """

    distance: str = "quaternion"
    joints: tuple[str, ...] | None = None
    weights: str | dict = "motion"
    weight_noise_deg: float = 2.0
    weight_floor: float = 0.5
    sigma2: float = 1.0
    state_velocity: float = 1.0
    rate_aware: bool = True
    evidence: str = "exponential"
    tau: float | None = None
    tau_fraction: float = 0.1
    tau_min_deg: float = 0.5
    eps: float = 1e-6
    floor: float = 1e-4
    edge: str = "leak"
    cyclic: bool = False
    analysis_fps: float | None = 30.0
    confidence_threshold: float = 0.01
    center: str | None = None
    rest_s: float = 0.5
    smooth_s: float = 0.0
    hindsight: str = "refined"
    refine_radius_s: float = 0.25
    refine_widen: int = 2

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

    def _check(self) -> None:
        _choice("distance", self.distance, DISTANCES)
        _choice("evidence", self.evidence, EVIDENCE)
        _choice("edge", self.edge, EDGES)
        if isinstance(self.weights, str):
            _choice("weights", self.weights, WEIGHTINGS)
        elif isinstance(self.weights, dict):
            for k, v in self.weights.items():
                if not isinstance(k, str):
                    raise ParameterError(f"weights key {k!r}, must be a joint name")
                _finite(f"weights[{k!r}]", v, lo=0.0)
            if not sum(self.weights.values()) > 0:
                raise ParameterError(f"weights={self.weights!r}, must not all be zero")
        else:
            raise ParameterError(f"weights={self.weights!r}, must be one of {sorted(WEIGHTINGS)} or a mapping")
        if self.joints is not None:
            if isinstance(self.joints, str) or not all(isinstance(j, str) for j in self.joints):
                raise ParameterError(f"joints={self.joints!r}, must be a tuple of joint names or None")
            if not self.joints:
                raise ParameterError("joints=(), must name at least one joint")
        _finite("sigma2", self.sigma2, lo=0.0, hi=MAX_SIGMA2, lo_open=True)
        _finite("state_velocity", self.state_velocity, lo=0.0, hi=MAX_STATE_VELOCITY)
        if self.tau is not None:
            _finite("tau", self.tau, lo=0.0, hi=1e6, lo_open=True)
        _finite("tau_fraction", self.tau_fraction, lo=0.0, hi=10.0, lo_open=True)
        _finite("tau_min_deg", self.tau_min_deg, lo=0.0, hi=180.0, lo_open=True)
        _finite("eps", self.eps, lo=0.0, hi=180.0, lo_open=True)
        _finite("floor", self.floor, lo=0.0, hi=1.0, hi_open=True)
        if self.analysis_fps is not None:
            _finite("analysis_fps", self.analysis_fps, lo=FPS_RANGE[0], hi=FPS_RANGE[1])
        _finite("confidence_threshold", self.confidence_threshold, lo=0.0, lo_open=True)
        if self.center is not None:
            _choice("center", self.center, CENTERS)
        _finite("rest_s", self.rest_s, lo=0.0, hi=60.0, lo_open=True)
        _finite("smooth_s", self.smooth_s, lo=0.0, hi=10.0)
        _choice("hindsight", self.hindsight, HINDSIGHTS)
        _finite("refine_radius_s", self.refine_radius_s, lo=0.0, hi=60.0, lo_open=True)
        _integer("refine_widen", self.refine_widen, 0, 10)
        _finite("weight_noise_deg", self.weight_noise_deg, lo=0.0, hi=180.0)
        _finite("weight_floor", self.weight_floor, lo=0.0, hi=1e3)
        for name in ("rate_aware", "cyclic"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"{name}={getattr(self, name)!r}, must be true or false")


@dataclass(frozen=True)
class FreezeConfig(_Config):
    """What a freeze is: a stretch in which every rotating joint is still (a patient pausing
    between repetitions or sets). Recognition cuts a session into bouts between freezes; a freeze
    at neutral ends a repetition (:func:`pipeline.signature.freezes`, made once per recording).

    Attributes
    ----------
    still_deg_s : float
        Still: every rotating joint slower than this many degrees per second.
    still_s : float
        For at least this long, seconds.
    smooth_s : float
        Rotations are averaged over this window first (capture jitter), seconds; each freeze is
        grown by the window on both sides to take back what the averaging blurs.
    """

    still_deg_s: float = 5.0
    still_s: float = 0.3
    smooth_s: float = 0.2

    def _check(self) -> None:
        _finite("still_deg_s", self.still_deg_s, lo=0.0, hi=360.0)
        _finite("still_s", self.still_s, lo=0.0, hi=60.0, lo_open=True)
        _finite("smooth_s", self.smooth_s, lo=0.0, hi=10.0)


@dataclass(frozen=True)
class RecognitionConfig(_Config):
    """Decision rule and thresholds of :func:`pipeline.recognize.recognize`.

    Attributes
    ----------
    align : AlignConfig
        The HMM over the concatenated library (its path, confidences and per-exercise shares
        are stored and drawn). Recognition compares poses relative to each recording's mean pose
        (``center="mean"``: two people's rest postures differ, FINDINGS.md item 5) and low-passes
        them over 0.2 s.
    rule : {"motion", "paper"}
        ``"motion"``: the exercise whose takes move the same limbs, travel and turn the same way
        as the session (:func:`pipeline.signature.structure`) and whose motion signature is the
        nearest, in units of the library's own spread; ``"paper"``: the template holding most
        of the Viterbi path.
    motion : MotionConfig
    coverage_bins : int
        The template is cut into this many equal bins to measure the share the path visits.
    shared_weight_mix : float
        Weight of the library's shared joint weights mixed into each template's own (decode).
    session_activity_deg, session_activity_s : float
        A frame is active when some joint is further than this from the rest pose, averaged over
        this many seconds; signatures and the recognised span cover the active frames only.
    paper_min_share : float
        The paper's rule rejects a session when no template holds this share of the path.
    segments : SegmentConfig
        How a routine is cut into its exercises (off in the paper's model).
    """

    align: AlignConfig = field(default_factory=lambda: AlignConfig(center="mean", smooth_s=0.2))
    rule: str = "motion"
    motion: MotionConfig = field(default_factory=MotionConfig)
    coverage_bins: int = 20
    shared_weight_mix: float = 1.0
    session_activity_deg: float = 6.0
    session_activity_s: float = 0.2
    paper_min_share: float = 0.5
    segments: SegmentConfig = field(default_factory=SegmentConfig)

    @classmethod
    def paper(cls) -> RecognitionConfig:
        return cls(align=AlignConfig.paper(), rule="paper", segments=SegmentConfig(enabled=False))

    def _check(self) -> None:
        if not isinstance(self.align, AlignConfig):
            raise ParameterError(f"align={self.align!r}, must be an AlignConfig")
        if not isinstance(self.motion, MotionConfig):
            raise ParameterError(f"motion={self.motion!r}, must be a MotionConfig")
        if not isinstance(self.segments, SegmentConfig):
            raise ParameterError(f"segments={self.segments!r}, must be a SegmentConfig")
        _choice("rule", self.rule, RULES)
        _share("paper_min_share", self.paper_min_share)
        _integer("coverage_bins", self.coverage_bins, 1, 1000)
        _finite("shared_weight_mix", self.shared_weight_mix, lo=0.0, hi=100.0)
        _finite("session_activity_deg", self.session_activity_deg, lo=0.0, hi=180.0, lo_open=True)
        _finite("session_activity_s", self.session_activity_s, lo=0.0, hi=10.0)


@dataclass(frozen=True)
class RepetitionConfig(_Config):
    """How an alignment path is cut into repetitions (:func:`pipeline.repetitions.repetitions`).

    Attributes
    ----------
    smooth_s : float
        The path is median-filtered over this long before it is cut.
    gap_s : float
        Shortest unmatched run that ends a repetition; shortest parked lead-in/tail trimmed.
    min_segment_s : float
        Shortest repetition kept.
    back_jump : float
        Share of the template's active span the path must fall back to start a new repetition.
    park : float
        Share of the span within which the path counts as parked (idle lead-in and tail).
    bridge : float
        Unsure frames whose path departs from the trusted path around them by more than this
        share of the span are bridged (a capture glitch throws the path about).
    min_cover : float
        Smallest share of the span a kept repetition's path must cover.
    rests : bool
        Whether a rest ends a repetition: a freeze (:class:`FreezeConfig`, the freezes
        recognition cuts bouts at) in which the main key joint is at neutral (within its level
        of leaving neutral, ``CompareConfig.rep_leave_share``). A hold at the top of a raise is
        no rest.
    """

    smooth_s: float = 0.3
    gap_s: float = 0.25
    min_segment_s: float = 0.3
    back_jump: float = 0.4
    park: float = 0.05
    bridge: float = 0.2
    min_cover: float = 0.3
    rests: bool = True

    def _check(self) -> None:
        for name in ("smooth_s", "gap_s", "min_segment_s"):
            _finite(name, getattr(self, name), lo=0.0, hi=60.0)
        if not isinstance(self.rests, bool):
            raise ParameterError(f"rests={self.rests!r}, must be true or false")
        for name in ("back_jump", "park", "bridge", "min_cover"):
            _share(name, getattr(self, name))


@dataclass(frozen=True)
class CompareConfig(_Config):
    """Deviations, range of motion and feedback of an aligned session.

    Attributes
    ----------
    threshold_deg : float
        Smallest fault put into words, degrees: a range deficit (template peak minus session
        peak, median over the repetitions), a repetition's bottom left too high, or a pose
        difference held for ``min_fault_s``.
    min_fault_s : float
        Shortest run of faulty frames a pose message needs, seconds (at every frame rate the
        same time; at least ``min_fault_frames`` frames).
    min_fault_frames : int
        A floor on that run, frames (1: the time alone decides).
    max_gap_s : float
        Frames without the fault that may interrupt one run of a pose fault, seconds.
    pose_smooth_s : float
        Frame deviations compare rotations and measures median-filtered over this long (each
        recording at its own rate: capture jitter is no fault), seconds (0: as written).
    rom_reference : {"covered", "active"}
        The template peak a repetition is compared with: over the frames its path covered, or
        over the template's whole active span (pose-similarity alignment never reaches a peak
        the patient does not reach: FINDINGS 7).
    min_template_range_deg : float
        Default key joints: those whose excursion from neutral peaks above this in the template.
    key_tol_deg : float
        A joint has left its neutral pose when its smoothed measure is more than this from it
        (where the standing lead-in ends, and the template's active span).
    rom_smooth_s : float
        Range-of-motion measures are median-filtered over this long (jitter and glitches of a
        few frames never make a peak), seconds.
    peak_band : float
        A repetition's peak is the mean of its unsmoothed excursion over the frames whose
        smoothed excursion is within this many capture-noise standard deviations of the
        smoothed maximum (the level of the held peak; the maximum itself at no noise).
    neutral_s, neutral_gap_s : float
        A recording's neutral pose of a joint is its median over ``neutral_s`` seconds ending
        ``neutral_gap_s`` before the joint starts to move (the standing lead-in).
    max_speed_deg_s, glitch_step_deg : float
        A local joint rotation faster than ``max_speed_deg_s`` and by at least
        ``glitch_step_deg`` from one unsure frame to the next is a capture glitch (per frame,
        capture jitter does not shrink as the frame rate grows, so the step has a floor).
    edge_s, edge_fraction : float
        A repetition's edges grow while a key joint's excursion changes by more than
        ``edge_fraction`` of the template's peak (at least 1 degree) over ``edge_s`` seconds.
    rep_enter_share, rep_leave_share : float
        Excursions of the main key joint: a run of frames above ``rep_leave_share`` of the
        recording's largest excursion (and above ``key_tol_deg``) that rises above
        ``rep_enter_share`` of it. When the template makes one such excursion and the session
        more than the alignment path's repetitions, each excursion is a repetition (a patient
        who reaches a third of the template's range takes the path through too little of the
        template for it to count the passes).
    cycle_reversals, cycle_deg : int, float
        A template is cyclic (a walk, a wave, a take of several raises) when some key joint's
        excursion turns back at least ``cycle_reversals`` times by ``cycle_deg`` degrees or more
        (a raise turns back once; the excursion is smoothed, so capture noise does not count). A repetition of a cyclic template is a stretch between rests,
        however many cycles the patient makes in it (``RepetitionConfig.rests``).
    repetitions : RepetitionConfig
    """

    threshold_deg: float = 10.0
    min_fault_s: float = 0.3
    min_fault_frames: int = 1
    max_gap_s: float = 0.07
    pose_smooth_s: float = 0.2
    rom_reference: str = "active"
    min_template_range_deg: float = 15.0
    key_tol_deg: float = 5.0
    rom_smooth_s: float = 0.2
    peak_band: float = 2.0
    neutral_s: float = 1.0
    neutral_gap_s: float = 0.3
    max_speed_deg_s: float = 720.0
    glitch_step_deg: float = 20.0
    edge_s: float = 0.3
    edge_fraction: float = 0.03
    rep_enter_share: float = 0.5
    rep_leave_share: float = 0.25
    cycle_reversals: int = 3
    cycle_deg: float = 10.0
    repetitions: RepetitionConfig = field(default_factory=RepetitionConfig)

    def _check(self) -> None:
        _finite("threshold_deg", self.threshold_deg, lo=0.0, hi=180.0, lo_open=True)
        _finite("min_fault_s", self.min_fault_s, lo=0.0, hi=60.0)
        _integer("min_fault_frames", self.min_fault_frames, 1)
        _finite("max_gap_s", self.max_gap_s, lo=0.0, hi=10.0)
        _finite("pose_smooth_s", self.pose_smooth_s, lo=0.0, hi=10.0)
        _choice("rom_reference", self.rom_reference, ROM_REFERENCES)
        _finite("min_template_range_deg", self.min_template_range_deg, lo=0.0, hi=360.0)
        _finite("key_tol_deg", self.key_tol_deg, lo=0.0, hi=180.0)
        _finite("rom_smooth_s", self.rom_smooth_s, lo=0.0, hi=10.0)
        _finite("peak_band", self.peak_band, lo=0.0, hi=100.0)
        _finite("neutral_s", self.neutral_s, lo=0.0, hi=60.0, lo_open=True)
        _finite("neutral_gap_s", self.neutral_gap_s, lo=0.0, hi=60.0)
        _finite("max_speed_deg_s", self.max_speed_deg_s, lo=0.0, lo_open=True)
        _finite("glitch_step_deg", self.glitch_step_deg, lo=0.0, hi=180.0)
        _finite("edge_s", self.edge_s, lo=0.0, hi=10.0, lo_open=True)
        _share("edge_fraction", self.edge_fraction)
        _share("rep_enter_share", self.rep_enter_share)
        _share("rep_leave_share", self.rep_leave_share)
        _integer("cycle_reversals", self.cycle_reversals, 1)
        _finite("cycle_deg", self.cycle_deg, lo=0.0, hi=360.0, lo_open=True)
        if self.rep_leave_share > self.rep_enter_share:
            raise ParameterError(
                f"rep_leave_share={self.rep_leave_share!r}, must be <= rep_enter_share={self.rep_enter_share!r}"
            )
        if not isinstance(self.repetitions, RepetitionConfig):
            raise ParameterError(f"repetitions={self.repetitions!r}, must be a RepetitionConfig")

    def min_fault_frames_at(self, fps: float) -> int:
        """The shortest pose fault in frames at ``fps``: ``ceil(min_fault_s * fps)``, at least
        ``min_fault_frames``."""
        return max(self.min_fault_frames, math.ceil(self.min_fault_s * fps - 1e-9))

    def frames_at(self, seconds: float, fps: float) -> int:
        """``seconds`` as a whole number of frames at ``fps`` (nearest, at least 0)."""
        return max(0, int(round(seconds * fps)))


@dataclass(frozen=True)
class AnalysisConfig(_Config):
    """The whole analysis of a session: what judged it, exactly.

    Attributes
    ----------
    model : {"default", "paper"}
        Which model this config starts from (stored in ``recognitions.model``).
    templates : TemplateConfig
    freeze : FreezeConfig
        What a freeze is, for recognition's bouts and the repetitions' rests alike.
    recognition : RecognitionConfig
    alignment : AlignConfig
    compare : CompareConfig
    """

    model: str = "default"
    templates: TemplateConfig = field(default_factory=TemplateConfig)
    freeze: FreezeConfig = field(default_factory=FreezeConfig)
    recognition: RecognitionConfig = field(default_factory=RecognitionConfig)
    alignment: AlignConfig = field(default_factory=AlignConfig)
    compare: CompareConfig = field(default_factory=CompareConfig)

    @classmethod
    def paper(cls) -> AnalysisConfig:
        """The paper's model and recognition rule (``--paper``); comparison as the default."""
        return cls(model="paper", recognition=RecognitionConfig.paper(), alignment=AlignConfig.paper())

    @classmethod
    def for_model(cls, model: str) -> AnalysisConfig:
        _choice("model", model, MODELS)
        return cls.paper() if model == "paper" else cls()

    def _check(self) -> None:
        _choice("model", self.model, MODELS)
        for name, kind in (("templates", TemplateConfig), ("freeze", FreezeConfig), ("recognition", RecognitionConfig),
                           ("alignment", AlignConfig), ("compare", CompareConfig)):  # fmt: skip
            if not isinstance(getattr(self, name), kind):
                raise ParameterError(f"{name}={getattr(self, name)!r}, must be a {kind.__name__}")

    def canonical_json(self) -> str:
        """The config as sorted, compact JSON: what :meth:`digest` hashes."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)

    def digest(self) -> str:
        """First 8 hex digits of the sha256 of :meth:`canonical_json`."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()[:8]

    def to_toml(self) -> str:
        """The config as a TOML file :func:`load_config` reads back (``"none"`` for None)."""
        lines = [f'model = "{self.model}"']

        def emit(prefix: str, cfg: _Config) -> None:
            scalars, tables = [], []
            for f in fields(cfg):
                v = getattr(cfg, f.name)
                if isinstance(v, _Config):
                    tables.append((f"{prefix}.{f.name}", v))
                elif v is None:
                    scalars.append(f'{f.name} = "none"')
                else:
                    scalars.append(f"{f.name} = {_toml_value(v)}")
            lines.append("")
            lines.append(f"[{prefix}]")
            lines.extend(scalars)
            for p, sub in tables:
                emit(p, sub)

        for name in ("templates", "recognition", "alignment", "compare"):
            emit(name, getattr(self, name))
        return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in sorted(v.items())) + " }"
    raise ParameterError(f"cannot write {v!r} as TOML")


def load_config(path: str | Path | None = None, *, model: str = "default") -> AnalysisConfig:
    """The config of ``model`` with the overrides of a TOML file (``None``: no file).

    The file holds tables ``[templates]``, ``[recognition]`` (with ``[recognition.align]``),
    ``[alignment]`` and ``[compare]`` (with ``[compare.repetitions]``), each with any of that
    part's fields, and optionally ``model = "paper"``. Unknown keys and bad values are errors
    that name the file and the setting.
    """
    if path is None:
        return AnalysisConfig.for_model(model)
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"{p}: config file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{p}: cannot parse config: {exc}") from None
    model = data.pop("model", model)
    try:
        return AnalysisConfig.for_model(model).updated(data, where=str(p))
    except ParameterError as exc:
        raise ParameterError(str(exc) if str(exc).startswith(str(p)) else f"{p}: {exc}") from None
