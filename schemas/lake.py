"""Pyarrow schemas of the Parquet lake: the single source of column names, types and nullability.

Layout under the lake root ``DIR`` (one file per session, written atomically)::

    DIR/sessions/<session_id>.parquet        one row per recording
    DIR/skeletons/<skeleton_id>.parquet      one row per joint of a hierarchy
    DIR/frames/<session_id>.parquet          one row per frame and joint
    DIR/errors/<sha16>.parquet               one row per file that failed to ingest
    DIR/history/<session_id>.parquet         one row per place and metadata a recording has had
    DIR/results/<dataset>/<analysis_version>/<session_id>.parquet  analysis output
    DIR/analysis_errors/<analysis_version>/<session_id>.parquet  one row per failed analysis

DuckDB reads each with ``read_parquet('DIR/<dataset>/**/*.parquet')``.
Angles are degrees, times seconds, frames 0-based MOTION rows.
"""

from __future__ import annotations

import pyarrow as pa

__all__ = [
    "SESSIONS",
    "SKELETONS",
    "FRAMES",
    "ERRORS",
    "HISTORY",
    "ANALYSIS_ERRORS",
    "ACCEPTED_VALUES",
    "ANALYSIS_ERROR_KINDS",
    "FEEDBACK_KINDS",
    "HISTORY_CHANGES",
    "MODELS",
    "ROM_MEASURES",
    "RECOGNITIONS",
    "RECOGNITION_SCORES",
    "FRAME_PATHS",
    "JOINT_DEVIATIONS",
    "JOINT_DEVIATION_SUMMARY",
    "RANGE_OF_MOTION",
    "FEEDBACK",
    "SESSION_SEGMENTS",
    "RESULT_DATASETS",
]

_ts = pa.timestamp("us", tz="UTC")


def _schema(*fields: pa.Field, doc: str) -> pa.Schema:
    return pa.schema(list(fields), metadata={"doc": doc})


SESSIONS = _schema(
    pa.field("session_id", pa.string(), nullable=False),  # first 16 hex digits of sha256
    pa.field("source_path", pa.string(), nullable=False),
    pa.field("sha256", pa.string(), nullable=False),
    pa.field("n_frames", pa.int32(), nullable=False),
    pa.field("frame_time", pa.float64(), nullable=False),  # seconds per frame
    pa.field("fps", pa.float64(), nullable=False),
    pa.field("duration_s", pa.float64(), nullable=False),
    pa.field("n_joints", pa.int32(), nullable=False),  # ROOT + JOINT entries, not End Sites
    pa.field("n_channels", pa.int32(), nullable=False),
    pa.field("skeleton_id", pa.string(), nullable=False),
    pa.field("n_bytes", pa.int64(), nullable=False),
    pa.field("patient_id", pa.string()),  # from the inbox path; NULL for plain ingests
    pa.field("recorded_on", pa.date32()),
    pa.field("prescribed_exercise", pa.string()),
    pa.field("prescribed_exercises", pa.list_(pa.string())),  # a routine the sidecar prescribes
    pa.field("notes", pa.string()),
    pa.field("ingested_at", _ts, nullable=False),
    doc="one row per ingested BVH file",
)

SKELETONS = _schema(
    pa.field("skeleton_id", pa.string(), nullable=False),
    pa.field("joint_index", pa.int32(), nullable=False),  # order in HIERARCHY, 0 = first root
    pa.field("joint", pa.string(), nullable=False),
    pa.field("parent_index", pa.int32(), nullable=False),  # -1 for a root
    pa.field("offset_x", pa.float64(), nullable=False),
    pa.field("offset_y", pa.float64(), nullable=False),
    pa.field("offset_z", pa.float64(), nullable=False),
    pa.field("channels", pa.string(), nullable=False),  # space-separated, as written
    pa.field("channel_start", pa.int32(), nullable=False),
    pa.field("rotation_order", pa.string(), nullable=False),  # e.g. "ZYX"; "" when none
    pa.field("end_site_x", pa.float64()),
    pa.field("end_site_y", pa.float64()),
    pa.field("end_site_z", pa.float64()),
    doc="one row per joint of a skeleton hierarchy",
)

FRAMES = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("frame", pa.int32(), nullable=False),
    pa.field("joint_index", pa.int32(), nullable=False),
    pa.field("joint", pa.string(), nullable=False),
    pa.field("rot_x", pa.float64()),  # degrees about X as written; NULL where no such channel
    pa.field("rot_y", pa.float64()),
    pa.field("rot_z", pa.float64()),
    # no quaternions: they are derived (Motion.quaternions, ~20 ms a session) and were 57 % of the file
    pa.field("pos_x", pa.float64()),  # NULL where the joint has no position channels
    pa.field("pos_y", pa.float64()),
    pa.field("pos_z", pa.float64()),
    doc="one row per frame and joint",
)

ERRORS = _schema(
    pa.field("source_path", pa.string(), nullable=False),
    pa.field("sha256", pa.string()),  # NULL when the file could not be read at all
    pa.field("error", pa.string(), nullable=False),
    pa.field("seen_at", _ts, nullable=False),
    doc="one row per file that failed to ingest",
)

HISTORY = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("source_path", pa.string(), nullable=False),  # where the file was found
    pa.field("patient_id", pa.string()),  # the metadata it had there (path and sidecar)
    pa.field("recorded_on", pa.date32()),
    pa.field("prescribed_exercise", pa.string()),
    pa.field("prescribed_exercises", pa.list_(pa.string())),
    pa.field("notes", pa.string()),
    pa.field("change", pa.string(), nullable=False),  # "ingested", "moved" or "metadata"
    pa.field("seen_at", _ts, nullable=False),
    doc="one row per place and metadata a recording has had, oldest first",
)

# ---------------------------------------------------------------- accepted values

#: why an analysis failed: it raised ("error"), its estimated memory exceeded the budget
#: ("memory"), it ran past the time budget ("time"), or its worker process died ("worker")
ANALYSIS_ERROR_KINDS = frozenset({"error", "memory", "time", "worker"})
#: the analysis models: our measured default and the paper's (``--paper``)
MODELS = frozenset({"default", "paper"})
#: a corrective message about a range of motion or about a pose
FEEDBACK_KINDS = frozenset({"range", "pose"})
#: what a history row records: the first place, a move to another place, new metadata
HISTORY_CHANGES = frozenset({"ingested", "moved", "metadata"})
#: what a range-of-motion row measured: a hinge bending or straightening from neutral, a limb
#: raised or lowered from neutral, or any other joint's rotation away from neutral
ROM_MEASURES = frozenset({"flexion", "extension", "elevation", "lowering", "rotation"})

#: (dataset, column) -> the values it may hold (NULL aside): the one list the code, the
#: warehouse's CHECK constraints and the tests over stored rows all use
ACCEPTED_VALUES: dict[tuple[str, str], frozenset[str]] = {
    ("recognitions", "model"): MODELS,
    ("analysis_errors", "model"): MODELS,
    ("analysis_errors", "kind"): ANALYSIS_ERROR_KINDS,
    ("feedback", "kind"): FEEDBACK_KINDS,
    ("session_history", "change"): HISTORY_CHANGES,
    ("range_of_motion", "measure"): ROM_MEASURES,
    ("current_analysis", "model"): MODELS,  # a warehouse table of its own (schemas.warehouse)
}

ANALYSIS_ERRORS = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),  # as in recognitions
    pa.field("library_version", pa.string(), nullable=False),
    pa.field("config_digest", pa.string(), nullable=False),
    pa.field("code_version", pa.string(), nullable=False),
    pa.field("model", pa.string(), nullable=False),
    pa.field("kind", pa.string(), nullable=False),  # one of ANALYSIS_ERROR_KINDS
    pa.field("error", pa.string(), nullable=False),  # one line: what went wrong
    pa.field("memory_budget_mb", pa.int64()),  # the budgets the analysis ran under
    pa.field("time_budget_s", pa.float64()),
    pa.field("failed_at", _ts, nullable=False),
    doc="one row per session and analysis version whose analysis failed",
)

# ---------------------------------------------------------------- analysis results

RECOGNITIONS = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    # library content hash - config digest - code version (pipeline.config.analysis_version)
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("library_version", pa.string(), nullable=False),  # sha256 of the template files and sidecars
    pa.field("config_digest", pa.string(), nullable=False),  # AnalysisConfig.digest()
    pa.field("code_version", pa.string(), nullable=False),  # digest of the analysis code
    pa.field("config", pa.string(), nullable=False),  # the AnalysisConfig as canonical JSON
    pa.field("exercise", pa.string()),  # NULL when no template matches
    pa.field("best_candidate", pa.string()),  # best-scoring template even when rejected
    pa.field("template", pa.string()),  # the take of best_candidate the session was aligned to
    pa.field("structure", pa.string()),  # what the session does: "moves left arm, stays in place"
    pa.field("score", pa.float64()),
    pa.field("margin", pa.float64()),  # best score minus runner-up
    pa.field("coverage", pa.float64()),  # share of the template the path covers in order
    pa.field("confident_share", pa.float64()),
    pa.field("cost_per_frame", pa.float64()),  # degrees
    pa.field("start_frame", pa.int32()),
    pa.field("end_frame", pa.int32()),
    pa.field("n_segments", pa.int32(), nullable=False),  # exercises and stretches of none found (session_segments)
    # the session's frame_paths summed up (what patient_progress reads instead of every frame):
    pa.field("path_mean_confidence", pa.float64()),  # mean of its finite confidences, frames^-2
    pa.field("path_unsure_share", pa.float64()),  # share of its frames marked unsure (1: not recognised)
    pa.field("reason", pa.string()),  # why rejected, or "accepted"
    pa.field("model", pa.string(), nullable=False),  # "default" or "paper"
    pa.field("decided_at", _ts, nullable=False),
    doc="one row per session and analysis version",
)

RECOGNITION_SCORES = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("exercise", pa.string(), nullable=False),
    pa.field("score", pa.float64()),
    pa.field("distance", pa.float64()),  # motion-signature distance, in the library's own spread (NULL: paper rule)
    pa.field("compatible", pa.bool_()),  # moves the same limbs, travels and turns like the session
    pa.field("coverage", pa.float64()),
    pa.field("confident_share", pa.float64()),
    pa.field("path_share", pa.float64()),  # share of session frames whose path is in this template
    pa.field("cost_per_frame", pa.float64()),
    doc="one row per session, analysis version and candidate exercise",
)

FRAME_PATHS = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32(), nullable=False),  # the session segment whose alignment the frame is in
    pa.field("frame", pa.int32(), nullable=False),
    pa.field("time_s", pa.float64(), nullable=False),
    pa.field("exercise", pa.string()),
    pa.field("template_frame", pa.int32()),  # Viterbi (hindsight) path
    pa.field("filtered_template_frame", pa.int32()),  # forward-filter argmax
    pa.field("dtw_template_frame", pa.int32()),  # classic DTW baseline
    pa.field("confidence", pa.float64()),  # 1 / variance of the state index
    pa.field("max_probability", pa.float64()),
    pa.field("difference", pa.float64()),  # D at (template_frame, frame), degrees
    pa.field("unsure", pa.bool_(), nullable=False),
    doc="one row per session frame",
)

JOINT_DEVIATIONS = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32(), nullable=False),
    pa.field("frame", pa.int32(), nullable=False),
    pa.field("template_frame", pa.int32(), nullable=False),
    pa.field("joint", pa.string(), nullable=False),
    pa.field("anatomical", pa.string()),  # e.g. "left elbow"; NULL when unmapped
    # float32: ~7 significant digits of a measure good to a degree; half the bytes (issue 13)
    pa.field("dx", pa.float32()),  # session minus template, degrees about X (wrapped to [-180, 180))
    pa.field("dy", pa.float32()),
    pa.field("dz", pa.float32()),
    pa.field("angle_deg", pa.float32(), nullable=False),  # quaternion geodesic angle
    pa.field("flexion_deg", pa.float32()),  # hinge joints: session minus template flexion
    pa.field("unsure", pa.bool_(), nullable=False),
    doc="one row per matched frame and compared joint",
)

JOINT_DEVIATION_SUMMARY = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32(), nullable=False),
    pa.field("joint", pa.string(), nullable=False),
    pa.field("anatomical", pa.string()),
    pa.field("n_frames", pa.int32(), nullable=False),  # matched frames compared
    pa.field("n_sure", pa.int32(), nullable=False),  # of them, frames the alignment is sure of
    pa.field("mean_angle_deg", pa.float64()),  # over the sure frames; NULL when none
    pa.field("max_angle_deg", pa.float64()),
    pa.field("mean_flexion_deg", pa.float64()),  # hinge joints, signed; NULL otherwise
    doc="one row per session segment and compared joint: its joint_deviations summed up",
)

RANGE_OF_MOTION = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32(), nullable=False),  # the session segment (session_segments)
    pa.field("exercise", pa.string(), nullable=False),
    pa.field("repetition", pa.int32(), nullable=False),  # the segment's repetition, 0-based
    pa.field("frame_start", pa.int32(), nullable=False),
    pa.field("frame_end", pa.int32(), nullable=False),
    pa.field("joint", pa.string(), nullable=False),
    pa.field("anatomical", pa.string()),
    # "flexion"/"extension" (hinge), "elevation"/"lowering" (shoulder, hip) or "rotation"
    pa.field("measure", pa.string(), nullable=False),
    pa.field("template_neutral_deg", pa.float64()),  # flexion/elevation reading at rest; NULL: rotation
    pa.field("session_neutral_deg", pa.float64()),
    pa.field("template_peak_deg", pa.float64(), nullable=False),  # peak excursion from the template's neutral
    pa.field("session_peak_deg", pa.float64(), nullable=False),  # peak excursion from the session's neutral
    pa.field("template_range_deg", pa.float64(), nullable=False),  # peak minus the repetition's bottom
    pa.field("session_range_deg", pa.float64(), nullable=False),
    pa.field("deficit_deg", pa.float64(), nullable=False),  # template minus session peak (>0: too little)
    doc="one row per session segment, repetition and key joint",
)

FEEDBACK = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32(), nullable=False),
    pa.field("frame_start", pa.int32(), nullable=False),
    pa.field("frame_end", pa.int32(), nullable=False),
    pa.field("joint", pa.string(), nullable=False),  # anatomical name
    pa.field("skeleton_joint", pa.string()),
    pa.field("degrees", pa.float64(), nullable=False),  # the fault's size the threshold was held to
    pa.field("threshold_deg", pa.float64(), nullable=False),  # the speaking threshold it passed
    pa.field("text", pa.string(), nullable=False),
    pa.field("kind", pa.string(), nullable=False),  # "range" or "pose"
    doc="one row per corrective message",
)

SESSION_SEGMENTS = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32(), nullable=False),  # 0-based, in the recording's order
    pa.field("start_frame", pa.int32(), nullable=False),  # its movement: first frame, 0-based
    pa.field("end_frame", pa.int32(), nullable=False),  # last frame, inclusive
    pa.field("span_start_frame", pa.int32(), nullable=False),  # the frames its analysis covers (with the pauses around it)
    pa.field("span_end_frame", pa.int32(), nullable=False),
    pa.field("start_s", pa.float64(), nullable=False),  # seconds from the first frame
    pa.field("end_s", pa.float64(), nullable=False),  # end of the last frame, seconds
    pa.field("exercise", pa.string()),  # NULL: movement that is no exercise of the library
    pa.field("best_candidate", pa.string(), nullable=False),  # nearest exercise, even when refused
    pa.field("template", pa.string()),  # the take it was aligned to (NULL when none)
    pa.field("n_repetitions", pa.int32()),  # NULL when no exercise
    pa.field("n_bouts", pa.int32(), nullable=False),  # stretches of movement between pauses in it
    pa.field("score", pa.float64()),  # 1 / (1 + signature distance)
    pa.field("distance_ratio", pa.float64()),  # signature distance over the exercise's spread
    pa.field("coverage", pa.float64()),  # share [0, 1] of its exercise's template the path visits in its span
    pa.field("mean_confidence", pa.float64()),  # mean finite confidence of its span's frames, frames^-2
    pa.field("unsure_share", pa.float64()),  # share [0, 1] of its span's frames marked unsure
    pa.field("structure", pa.string()),  # what it does: "moves left arm, stays in place"
    pa.field("reason", pa.string(), nullable=False),  # why refused, or "accepted"
    doc="one row per session segment: an exercise of a routine, or a stretch of none",
)

#: what a session_views row pictures
VIEW_KINDS = frozenset({"difference", "posterior", "library"})

SESSION_VIEWS = _schema(
    pa.field("session_id", pa.string(), nullable=False),
    pa.field("analysis_version", pa.string(), nullable=False),
    pa.field("segment", pa.int32()),  # the segment whose alignment it shows; NULL: the library view (whole session)
    pa.field("view", pa.string(), nullable=False),  # one of VIEW_KINDS
    pa.field("n_rows", pa.int32(), nullable=False),  # pixels down and across
    pa.field("n_cols", pa.int32(), nullable=False),
    pa.field("frame_start", pa.float64(), nullable=False),  # session frame at the left edge
    pa.field("col_frames", pa.float64(), nullable=False),  # session frames per pixel column
    pa.field("row_start", pa.float64(), nullable=False),  # template frame (library: state) at the top edge
    pa.field("row_frames", pa.float64(), nullable=False),  # template frames (states) per pixel row
    pa.field("scale", pa.string(), nullable=False),  # "linear" or "log10" (pipeline.views.SCALES)
    pa.field("value_min", pa.float64(), nullable=False),  # the value of grey 0 (log10: its log)
    pa.field("value_max", pa.float64(), nullable=False),  # the value of grey 255
    pa.field("labels", pa.list_(pa.string())),  # library view: the templates, top to bottom
    pa.field("label_rows", pa.list_(pa.int32())),  # their first states
    pa.field("path", pa.list_(pa.int32())),  # library view: the Viterbi state at each pixel column
    pa.field("png", pa.binary(), nullable=False),  # 8-bit grey PNG, row 0 on top
    doc="one row per picture a session report draws of a matrix the analysis never stores whole",
)

RESULT_DATASETS: dict[str, pa.Schema] = {
    "session_segments": SESSION_SEGMENTS,
    "recognitions": RECOGNITIONS,
    "recognition_scores": RECOGNITION_SCORES,
    "frame_paths": FRAME_PATHS,
    "joint_deviations": JOINT_DEVIATIONS,
    "joint_deviation_summary": JOINT_DEVIATION_SUMMARY,
    "range_of_motion": RANGE_OF_MOTION,
    "feedback": FEEDBACK,
    "session_views": SESSION_VIEWS,  # the lake's only: report pictures, not warehouse rows
}
