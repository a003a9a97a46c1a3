-- Warehouse tables: DuckDB twins of the lake datasets (schemas/lake.py).
--
-- Column names, types and nullability follow schemas/lake.py column for column;
-- schemas/warehouse.py derives them and the loader refuses a warehouse that disagrees.
-- Units: angles in degrees, times in seconds, frames are 0-based MOTION rows,
-- timestamps are UTC instants (TIMESTAMPTZ).
--
-- Every statement is idempotent (CREATE ... IF NOT EXISTS): applying this file to an
-- existing warehouse changes nothing. The CHECK constraints are schemas/lake.py's
-- ACCEPTED_VALUES (a test holds the two together).

-- one row per ingested BVH recording
CREATE TABLE IF NOT EXISTS sessions (
    session_id          VARCHAR PRIMARY KEY,   -- first 16 hex digits of the file's sha256
    source_path         VARCHAR NOT NULL,      -- where the BVH file was found
    sha256              VARCHAR NOT NULL,
    n_frames            INTEGER NOT NULL,
    frame_time          DOUBLE  NOT NULL,      -- seconds per frame
    fps                 DOUBLE  NOT NULL,      -- frames per second
    duration_s          DOUBLE  NOT NULL,      -- seconds
    n_joints            INTEGER NOT NULL,      -- ROOT + JOINT entries, not End Sites
    n_channels          INTEGER NOT NULL,
    skeleton_id         VARCHAR NOT NULL,      -- sha256 of the canonical hierarchy
    n_bytes             BIGINT  NOT NULL,
    patient_id          VARCHAR,               -- from the inbox path; NULL for plain ingests
    recorded_on         DATE,
    prescribed_exercise VARCHAR,
    prescribed_exercises VARCHAR[],            -- a routine the sidecar prescribes
    notes               VARCHAR,
    ingested_at         TIMESTAMPTZ NOT NULL
);

-- one row per session: its newest analysis
-- ("newest" = latest decided_at, then the greater analysis_version string)
CREATE TABLE IF NOT EXISTS recognitions (
    session_id      VARCHAR PRIMARY KEY,
    analysis_version VARCHAR NOT NULL,         -- library_version-config_digest-code_version
    library_version VARCHAR NOT NULL,          -- content hash of the template files and sidecars
    config_digest   VARCHAR NOT NULL,          -- digest of every setting that changes a result
    code_version    VARCHAR NOT NULL,          -- digest of the analysis code
    config          VARCHAR NOT NULL,          -- those settings, as JSON (json_extract works on it)
    exercise        VARCHAR,                   -- NULL when no template matches
    best_candidate  VARCHAR,                   -- best-scoring template even when rejected
    template        VARCHAR,                   -- the take of best_candidate the session was aligned to
    structure       VARCHAR,                   -- what the session does: 'moves left arm, stays in place'
    score           DOUBLE,
    margin          DOUBLE,                    -- best score minus runner-up
    coverage        DOUBLE,                    -- share [0, 1] of the template covered in order
    confident_share DOUBLE,                    -- share [0, 1] of confident frames
    cost_per_frame  DOUBLE,                    -- degrees
    start_frame     INTEGER,
    end_frame       INTEGER,
    n_segments      INTEGER NOT NULL,          -- exercises and stretches of none found (session_segments)
    path_mean_confidence DOUBLE,               -- mean finite confidence of its frame_paths, frames^-2
    path_unsure_share    DOUBLE,               -- share [0, 1] of its frames marked unsure (1: not recognised)
    reason          VARCHAR,                   -- why rejected, or 'accepted'
    model           VARCHAR NOT NULL           -- 'default' or 'paper'
                    CHECK (model IN ('default', 'paper')),
    decided_at      TIMESTAMPTZ NOT NULL
);

-- one row per session and candidate exercise (analysis version as in recognitions)
CREATE TABLE IF NOT EXISTS recognition_scores (
    session_id      VARCHAR NOT NULL,
    analysis_version VARCHAR NOT NULL,
    exercise        VARCHAR NOT NULL,
    score           DOUBLE,                    -- 1 / (1 + distance); 0 when not compatible
    distance        DOUBLE,                    -- motion-signature distance (library spread units)
    compatible      BOOLEAN,                   -- same limbs, travel and turn as the session
    coverage        DOUBLE,                    -- share [0, 1]
    confident_share DOUBLE,                    -- share [0, 1]
    path_share      DOUBLE,                    -- share of session frames whose path is in this template
    cost_per_frame  DOUBLE                     -- degrees
);

-- one row per session frame: where the session is in its template
CREATE TABLE IF NOT EXISTS frame_paths (
    session_id              VARCHAR NOT NULL,
    analysis_version        VARCHAR NOT NULL,
    segment                 INTEGER NOT NULL,  -- the session segment whose alignment the frame is in
    frame                   INTEGER NOT NULL,  -- 0-based session frame
    time_s                  DOUBLE  NOT NULL,  -- seconds from the first frame
    exercise                VARCHAR,
    template_frame          INTEGER,           -- Viterbi (hindsight) path
    filtered_template_frame INTEGER,           -- forward-filter argmax
    dtw_template_frame      INTEGER,           -- classic DTW baseline
    confidence              DOUBLE,            -- 1 / variance of the state index, frames^-2
    max_probability         DOUBLE,            -- [0, 1]
    difference              DOUBLE,            -- D at (template_frame, frame), degrees
    unsure                  BOOLEAN NOT NULL
);

-- one row per matched frame and compared joint: session minus template
CREATE TABLE IF NOT EXISTS joint_deviations (
    session_id       VARCHAR NOT NULL,
    analysis_version VARCHAR NOT NULL,
    segment          INTEGER NOT NULL,
    frame            INTEGER NOT NULL,         -- 0-based session frame
    template_frame   INTEGER NOT NULL,
    joint            VARCHAR NOT NULL,         -- skeleton joint name
    anatomical       VARCHAR,                  -- e.g. 'left elbow'; NULL when unmapped
    dx               FLOAT,                    -- degrees about X, wrapped to [-180, 180)
    dy               FLOAT,
    dz               FLOAT,
    angle_deg        FLOAT   NOT NULL,         -- quaternion geodesic angle, degrees
    flexion_deg      FLOAT,                    -- hinge joints: session minus template flexion
    unsure           BOOLEAN NOT NULL
);

-- one row per session and compared joint: its joint_deviations summed up (what the progress
-- views read instead of every frame)
CREATE TABLE IF NOT EXISTS joint_deviation_summary (
    session_id       VARCHAR NOT NULL,
    analysis_version VARCHAR NOT NULL,
    segment          INTEGER NOT NULL,
    joint            VARCHAR NOT NULL,         -- skeleton joint name
    anatomical       VARCHAR,                  -- e.g. 'left elbow'; NULL when unmapped
    n_frames         INTEGER NOT NULL,         -- matched frames compared
    n_sure           INTEGER NOT NULL,         -- of them, frames the alignment is sure of
    mean_angle_deg   DOUBLE,                   -- mean geodesic angle over the sure frames, degrees
    max_angle_deg    DOUBLE,                   -- degrees
    mean_flexion_deg DOUBLE                    -- hinge joints: mean signed flexion difference, degrees
);

-- one row per session, aligned segment (repetition) and key joint: the range of motion,
-- the peak each recording reaches from its own neutral (rest) pose
CREATE TABLE IF NOT EXISTS range_of_motion (
    session_id           VARCHAR NOT NULL,
    analysis_version     VARCHAR NOT NULL,
    segment              INTEGER NOT NULL,     -- the session segment (session_segments)
    exercise             VARCHAR NOT NULL,
    repetition           INTEGER NOT NULL,     -- the segment's repetition, 0-based
    frame_start          INTEGER NOT NULL,
    frame_end            INTEGER NOT NULL,
    joint                VARCHAR NOT NULL,
    anatomical           VARCHAR,
    measure              VARCHAR NOT NULL      -- 'flexion'/'extension', 'elevation'/'lowering' or 'rotation'
                         CHECK (measure IN ('flexion', 'extension', 'elevation', 'lowering', 'rotation')),
    template_neutral_deg DOUBLE,               -- degrees: flexion/elevation at rest; NULL for rotation
    session_neutral_deg  DOUBLE,               -- degrees
    template_peak_deg    DOUBLE  NOT NULL,     -- degrees from the template's neutral pose
    session_peak_deg     DOUBLE  NOT NULL,     -- degrees from the session's neutral pose
    template_range_deg   DOUBLE  NOT NULL,     -- degrees: peak minus the repetition's bottom
    session_range_deg    DOUBLE  NOT NULL,     -- degrees
    deficit_deg          DOUBLE  NOT NULL      -- template minus session peak, degrees (> 0: too little)
);

-- one row per session segment: an exercise of a routine (a session of one exercise is one
-- segment), or a stretch of movement that is no exercise of the library (exercise NULL)
CREATE TABLE IF NOT EXISTS session_segments (
    session_id       VARCHAR NOT NULL,
    analysis_version VARCHAR NOT NULL,
    segment          INTEGER NOT NULL,         -- 0-based, in the recording's order
    start_frame      INTEGER NOT NULL,         -- its movement: first frame of the recording, 0-based
    end_frame        INTEGER NOT NULL,         -- last frame, inclusive
    span_start_frame INTEGER NOT NULL,         -- the frames its analysis covers, with the pauses around it
    span_end_frame   INTEGER NOT NULL,         -- inclusive (a session of one exercise: the whole recording)
    start_s          DOUBLE  NOT NULL,         -- seconds from the first frame
    end_s            DOUBLE  NOT NULL,         -- end of its last frame, seconds
    exercise         VARCHAR,                  -- NULL: movement that is no exercise of the library
    best_candidate   VARCHAR NOT NULL,         -- the nearest exercise, even when refused
    template         VARCHAR,                  -- the take it was aligned to
    n_repetitions    INTEGER,                  -- NULL when no exercise
    n_bouts          INTEGER NOT NULL,         -- stretches of movement between pauses in it
    score            DOUBLE,                   -- 1 / (1 + signature distance)
    distance_ratio   DOUBLE,                   -- signature distance over the exercise's spread (refused > 2)
    coverage         DOUBLE,                   -- share [0, 1] of its exercise's template the path visits in its span
    mean_confidence  DOUBLE,                   -- mean finite confidence of its span's frames, frames^-2
    unsure_share     DOUBLE,                   -- share [0, 1] of its span's frames marked unsure
    structure        VARCHAR,                  -- what it does: 'moves left arm, stays in place'
    reason           VARCHAR NOT NULL          -- why refused, or 'accepted'
);

-- one row per corrective message
CREATE TABLE IF NOT EXISTS feedback (
    session_id      VARCHAR NOT NULL,
    analysis_version VARCHAR NOT NULL,
    segment         INTEGER NOT NULL,
    frame_start     INTEGER NOT NULL,
    frame_end       INTEGER NOT NULL,
    joint           VARCHAR NOT NULL,          -- anatomical name
    skeleton_joint  VARCHAR,
    degrees         DOUBLE  NOT NULL,          -- the fault's size, degrees (what the threshold judged)
    threshold_deg   DOUBLE  NOT NULL,          -- the speaking threshold it passed, degrees
    text            VARCHAR NOT NULL,
    kind            VARCHAR NOT NULL           -- 'range' or 'pose'
                    CHECK (kind IN ('range', 'pose'))
);

-- one row per (source_path, sha256) that failed to ingest: the latest error seen
CREATE TABLE IF NOT EXISTS ingest_errors (
    source_path VARCHAR NOT NULL,
    sha256      VARCHAR,                       -- NULL when the file could not be read at all
    error       VARCHAR NOT NULL,
    seen_at     TIMESTAMPTZ NOT NULL
);

-- one row per place and metadata a recording has had, oldest first: a recording moved to
-- another patient folder, or given a sidecar later, keeps its sessions row (same bytes, same
-- session_id) with the current place and metadata, and its earlier ones here
CREATE TABLE IF NOT EXISTS session_history (
    session_id          VARCHAR NOT NULL,
    source_path         VARCHAR NOT NULL,      -- where the file was found
    patient_id          VARCHAR,               -- the metadata it had there (folder and sidecar)
    recorded_on         DATE,
    prescribed_exercise VARCHAR,
    prescribed_exercises VARCHAR[],
    notes               VARCHAR,
    change              VARCHAR NOT NULL       -- 'ingested', 'moved' or 'metadata'
                        CHECK (change IN ('ingested', 'moved', 'metadata')),
    seen_at             TIMESTAMPTZ NOT NULL
);

-- one row per session whose analysis at the warehouse's analysis version failed: why, and
-- under which budgets (a new template library, setting or release tries it again)
CREATE TABLE IF NOT EXISTS analysis_errors (
    session_id       VARCHAR NOT NULL,
    analysis_version VARCHAR NOT NULL,         -- library_version-config_digest-code_version
    library_version  VARCHAR NOT NULL,
    config_digest    VARCHAR NOT NULL,
    code_version     VARCHAR NOT NULL,
    model            VARCHAR NOT NULL          -- 'default' or 'paper'
                     CHECK (model IN ('default', 'paper')),
    kind             VARCHAR NOT NULL          -- 'error', 'memory', 'time' or 'worker'
                     CHECK (kind IN ('error', 'memory', 'time', 'worker')),
    error            VARCHAR NOT NULL,         -- what went wrong, one line
    memory_budget_mb BIGINT,                   -- MiB per analysis when it failed
    time_budget_s    DOUBLE,                   -- seconds per analysis when it failed
    failed_at        TIMESTAMPTZ NOT NULL
);

-- one row: the analysis the last night ran (its version and parts). A session whose row in
-- recognitions has another version waits in the re-analysis backlog (view analysis_backlog).
CREATE TABLE IF NOT EXISTS current_analysis (
    analysis_version VARCHAR NOT NULL,         -- library_version-config_digest-code_version
    library_version  VARCHAR NOT NULL,
    config_digest    VARCHAR NOT NULL,
    code_version     VARCHAR NOT NULL,
    model            VARCHAR NOT NULL          -- 'default' or 'paper'
                     CHECK (model IN ('default', 'paper'))
);
