"""The motion rule's numbers: how a session's movement is summarised and compared
(:class:`MotionConfig`, :mod:`pipeline.signature`) and how a session is cut into the exercises
it holds (:class:`SegmentConfig`, :mod:`pipeline.segments`). Parts of
:class:`pipeline.config.RecognitionConfig`, and exported from :mod:`pipeline.config` with the
rest; here so that each module stays the size a reader holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.config_base import _Config, _finite, _integer, _share
from pipeline.errors import ParameterError

__all__ = ["MotionConfig", "SegmentConfig"]


@dataclass(frozen=True)
class MotionConfig(_Config):
    """How a session's movement is summarised and compared (:mod:`pipeline.signature`).

    Attributes
    ----------
    smooth_s : float
        Key-point positions are averaged over this window (capture jitter).
    reversal_deg : float
        A limb joint changes direction once it undoes this much rotation (hysteresis).
    repetition_share : float
        A repetition's turning point undoes this share of the main joint's range; signatures
        count durations and changes of direction per repetition.
    repetition_range_pct : float, percent
        That range is between this percentile of the joint's main axis and 100 minus it: 1, so
        that a set of two or three passes keeps its turning points (5 cut a two-pass raise's
        peaks off as outliers and counted one, measured on the Bandai dev split).
    min_bout_s : float
        Stretches between freezes (:class:`FreezeConfig`) shorter than this are not bouts; the
        session is compared bout by bout.
    active_share : float
        A limb is active when its elbow/wrist (knee/ankle) moves at least this share of the most
        active key point's excursion.
    min_excursion : float, body sizes
        Shares are of the largest excursion but never of less than this: when nothing moves
        further than 5 % of the body size, no limb is active (standing still, turning the head).
    travel_speed : float, body sizes per second
        The body travels when its pelvis moves faster (a walk is 0.4 and up, standing 0.05).
    turn_deg : float
        The body turns when its heading changes by more than this.
    scale_floors : dict of str -> float
        Each signature feature is divided by its spread over the library's templates, but never
        by less than this floor of its group (units: body sizes for ``excursion`` and ``height``,
        a share for ``pattern``, log counts for ``reversals`` and ``reversal_rate``, body sizes
        per second for ``speed``, body sizes for ``bounce``, radians for ``turn``, log seconds for
        ``duration``): where every
        template agrees (all stand in place) capture noise must not weigh like an exercise.
    max_distance_ratio : float
        A structurally matching exercise is still refused when the session's signature distance
        to it exceeds this many times the exercise's spread: its distance to the nearest
        exercise of the same structure in the library, but never less than ``min_spread`` (and
        ``min_spread`` when it has no such neighbour).
    min_spread : float
        The least spread: how far two people doing one exercise already lie apart (90 % of the
        right matches of the Bandai dev split lie within 5.1-5.3). Two exercises of a library
        may differ in one joint and lie much closer; a patient is not refused for that.
    """

    smooth_s: float = 0.2
    reversal_deg: float = 5.0
    repetition_share: float = 0.8
    repetition_range_pct: float = 1.0
    min_bout_s: float = 0.6
    active_share: float = 0.3
    min_excursion: float = 0.05
    travel_speed: float = 0.25
    turn_deg: float = 45.0
    scale_floors: dict = field(default_factory=lambda: {
        "excursion": 0.02, "height": 0.02, "pattern": 0.05, "reversals": 0.1, "reversal_rate": 0.1,
        "speed": 0.05, "bounce": 0.02, "turn": 0.1, "duration": 0.1,
    })  # fmt: skip
    max_distance_ratio: float = 2.0
    min_spread: float = 5.0

    def _check(self) -> None:
        _finite("smooth_s", self.smooth_s, lo=0.0, hi=10.0)
        _finite("reversal_deg", self.reversal_deg, lo=0.0, hi=180.0, lo_open=True)
        _share("repetition_share", self.repetition_share)
        _finite("repetition_range_pct", self.repetition_range_pct, lo=0.0, hi=50.0, hi_open=True)
        _finite("min_bout_s", self.min_bout_s, lo=0.0, hi=600.0)
        _share("active_share", self.active_share)
        _finite("min_excursion", self.min_excursion, lo=0.0, hi=10.0, lo_open=True)
        _finite("travel_speed", self.travel_speed, lo=0.0, hi=100.0)
        _finite("turn_deg", self.turn_deg, lo=0.0, hi=360.0)
        _finite("max_distance_ratio", self.max_distance_ratio, lo=0.0, lo_open=True)
        _finite("min_spread", self.min_spread, lo=0.0, lo_open=True)
        groups = ("excursion", "height", "pattern", "reversals", "reversal_rate", "speed", "bounce", "turn", "duration")
        if not isinstance(self.scale_floors, dict) or sorted(self.scale_floors) != sorted(groups):
            raise ParameterError(f"scale_floors={self.scale_floors!r}, must give a floor for each of {list(groups)}")
        for k, v in self.scale_floors.items():
            _finite(f"scale_floors[{k!r}]", v, lo=0.0, lo_open=True)


@dataclass(frozen=True)
class SegmentConfig(_Config):
    """How a session is cut into the exercises it holds (:func:`pipeline.segments.segments`).

    A segment is a run of the session's bouts (between freezes), or of pieces of one bout cut
    where the concatenated-library path changes exercise, judged as one by the motion rule. The
    cut is the one that costs least: each segment costs its frames times its signature distance
    in units of its exercise's spread (refused beyond ``MotionConfig.max_distance_ratio``, and a
    refused stretch costs that ratio per frame), plus ``switch_s`` seconds at that ratio for
    being a segment at all (a semi-Markov switching cost: a stretch must explain itself clearly
    better as another exercise to become one).

    Attributes
    ----------
    enabled : bool
        Cut routines into segments (off: the whole session is one, as the paper judges it).
    switch_s : float
        The cost of one more segment, in seconds of movement at the refusal ratio.
    cut_s : float
        What a segment boundary inside a bout (no freeze there) costs on top, same units: a
        pause is evidence of a boundary, a change of movement without one must be clearer.
    min_s : float
        A cut inside a bout leaves at least this long on each side, and cuts are this far apart.
    structure_s : float
        Every piece of a segment at least this long must have the segment's structure (limbs,
        travel, turn); shorter ones may differ (a fragment at a freeze).
    cut_window_s : float
        A cut inside a bout is a frame where the path's exercise changes and the most frequent
        exercise over this long before differs from the one after
        (:func:`pipeline.segments.cut_points`) ...
    rest_depth : float
        ... or where the limbs come back near the session's resting pose: a local minimum of
        their distance from it of at most this share of the bout's 95th percentile
        (:func:`pipeline.segments.rest_points`; two exercises back to back pass through
        standing, and walking into an exercise does not stop the path's template at once).
    max_cuts : int
        At most this many of the path's cuts inside one bout (the clearest kept).
    max_rests : int
        A bout with more rest poses than this keeps only those with evidence (``evidence_s``);
        one with fewer keeps them all (the partition prices O(max_rests^2) pieces a bout).
    evidence_s : float
        In such a bout a rest pose is a candidate cut only where the movement this long before
        it and this long after it (within the bout) differ: in structure, or in the exercise
        nearest to it that does the same (a set passes its rest pose at every repetition).
    wave_reversals : float
        A stretch waves when a joint of an active arm turns back this often a repetition; a
        segment's bouts and its pieces from a bout's end to a rest pose (``structure_s`` or
        more) wave as it does. Raises <= 6, waves >= 9 on every dev take: the middle of that gap
        in log(1 + n). Not judged while travelling; off: 0.
    splice_deg : float, degrees
        A bout may also be cut where the heading jumps more than this from one frame to the
        next (:func:`pipeline.segments.splice_points`); off: 0.
    clear_ratio : float
        A stretch of a segment from one of its ends to a cut inside its bout, ``structure_s`` or
        longer, is not the segment's where it is accepted as another exercise (of its own
        structure) at less than 1 / this of its distance ratio to the segment's exercise: two
        exercises that move the same limbs, back to back, look like one as a whole. Between 4
        (a dev routine's set then loses a stretch) and 8 (14_14's jumping jacks are then taken
        into its jogging): 6. Off: 0.
    limb_margin : float
        Inside a segment, a piece's limb differs from the segment's (``structure_s``, the whole
        bouts, the take-long pieces) only where it is active in one (``MotionConfig.active_share``)
        and under ``1 - limb_margin`` of that share in the other: a limb near the threshold is
        not another exercise (the legs of jumping jacks move about a third as far as the arms).
        Between 0.07 (the first 1.6 s of 14_14's jumping jacks at 30 fps, a leg at 0.279, are
        then refused) and 0.4 (a dev routine gains an extra segment): 0.2. Off: 0.
    """

    enabled: bool = True
    switch_s: float = 0.6
    cut_s: float = 1.0
    min_s: float = 0.8
    structure_s: float = 1.5
    cut_window_s: float = 0.5
    rest_depth: float = 0.4
    max_cuts: int = 8
    max_rests: int = 20
    evidence_s: float = 3.0
    wave_reversals: float = 7.3
    splice_deg: float = 45.0
    clear_ratio: float = 6.0
    limb_margin: float = 0.2

    def _check(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"enabled={self.enabled!r}, must be true or false")
        _finite("switch_s", self.switch_s, lo=0.0, hi=600.0)
        _finite("cut_s", self.cut_s, lo=0.0, hi=600.0)
        _finite("min_s", self.min_s, lo=0.0, hi=60.0, lo_open=True)
        _finite("structure_s", self.structure_s, lo=0.0, hi=600.0)
        _finite("cut_window_s", self.cut_window_s, lo=0.0, hi=60.0, lo_open=True)
        _share("rest_depth", self.rest_depth)
        _finite("evidence_s", self.evidence_s, lo=0.0, hi=60.0, lo_open=True)
        _finite("wave_reversals", self.wave_reversals, lo=0.0, hi=1000.0)
        _finite("splice_deg", self.splice_deg, lo=0.0, hi=180.0)
        _finite("clear_ratio", self.clear_ratio, lo=0.0, hi=1000.0)
        _share("limb_margin", self.limb_margin)
        _integer("max_rests", self.max_rests, 0, 1000)
        _integer("max_cuts", self.max_cuts, 0, 1000)
