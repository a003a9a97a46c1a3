-- Views for therapists: progress per patient, exercise and week.
--
-- Both views read only the current analysis of each session: the detail rows whose
-- analysis_version (template library, settings and code) matches the session's row in
-- recognitions.
-- Units: degrees for angles and ranges, shares in [0, 1], weeks start on Monday (ISO).
-- CREATE OR REPLACE makes this file idempotent.

-- one row per session and key joint: range of motion averaged over the session's
-- aligned segments (repetitions). The range of motion is the peak a joint reaches from the
-- recording's own neutral (rest) pose (*_peak_deg); the deficit is template minus session
-- peak; *_range_deg is each repetition's sweep, peak minus its bottom.
CREATE OR REPLACE VIEW range_of_motion_progress AS
WITH
current_rom AS (                                   -- ROM rows of the current analysis only
    SELECT rom.*
    FROM range_of_motion AS rom
    JOIN recognitions AS rec
      ON rec.session_id = rom.session_id
     AND rec.analysis_version = rom.analysis_version
),
per_joint AS (                                     -- mean over repetitions, degrees
    SELECT
        session_id,
        analysis_version,
        exercise,
        joint,
        anatomical,
        measure,
        count(*)                  AS n_segments,
        avg(session_peak_deg)     AS session_peak_deg,      -- from the session's neutral pose
        avg(template_peak_deg)    AS template_peak_deg,     -- from the template's neutral pose
        avg(deficit_deg)          AS deficit_deg,           -- > 0: the patient moved too little
        max(session_peak_deg)     AS best_session_peak_deg,
        avg(session_neutral_deg)  AS session_neutral_deg,   -- flexion/elevation at rest; NULL: rotation
        avg(template_neutral_deg) AS template_neutral_deg,
        avg(session_range_deg)    AS session_range_deg,     -- sweep: peak minus the bottom
        avg(template_range_deg)   AS template_range_deg,
        max(session_range_deg)    AS best_session_range_deg
    FROM current_rom
    GROUP BY session_id, analysis_version, exercise, joint, anatomical, measure
)
SELECT
    s.patient_id,
    pj.exercise,
    s.recorded_on,
    CAST(date_trunc('week', s.recorded_on) AS DATE) AS week,   -- Monday of the ISO week
    pj.session_id,
    coalesce(pj.anatomical, pj.joint)              AS anatomical,
    pj.joint,
    pj.measure,
    pj.n_segments,
    pj.session_peak_deg,
    pj.template_peak_deg,
    pj.deficit_deg,
    pj.best_session_peak_deg,
    pj.session_neutral_deg,
    pj.template_neutral_deg,
    pj.session_range_deg,
    pj.template_range_deg,
    pj.best_session_range_deg,
    pj.analysis_version
FROM per_joint AS pj
JOIN sessions AS s USING (session_id);

-- one row per session, ready to plot week by week
CREATE OR REPLACE VIEW patient_progress AS
WITH
paths AS (                                         -- alignment quality per session
    SELECT
        session_id,
        analysis_version,
        count(*)                                          AS n_path_frames,
        avg(confidence) FILTER (WHERE isfinite(confidence)) AS mean_confidence,  -- frames^-2
        avg(CAST(unsure AS INTEGER))                      AS unsure_share        -- [0, 1]
    FROM frame_paths
    GROUP BY session_id, analysis_version
),
deviations AS (                                    -- pose error on frames the alignment is sure of
    SELECT
        session_id,
        analysis_version,
        avg(angle_deg) FILTER (WHERE NOT unsure)          AS mean_deviation_deg  -- degrees
    FROM joint_deviations
    GROUP BY session_id, analysis_version
),
rom_joint AS (                                     -- key joints of the recognised exercise
    SELECT
        rom.session_id,
        rom.joint,
        count(*)                AS n_segments,
        avg(rom.session_peak_deg)   AS session_peak_deg,    -- degrees from neutral, mean over repetitions
        avg(rom.template_peak_deg)  AS template_peak_deg,
        avg(rom.session_range_deg)  AS session_range_deg,   -- degrees, sweep: peak minus bottom
        avg(rom.template_range_deg) AS template_range_deg,
        avg(rom.deficit_deg)        AS deficit_deg          -- template minus session peak
    FROM range_of_motion AS rom
    JOIN recognitions AS rec
      ON rec.session_id = rom.session_id
     AND rec.analysis_version = rom.analysis_version
     AND rec.exercise = rom.exercise
    GROUP BY rom.session_id, rom.joint
),
rom AS (                                           -- each key joint weighs the same
    SELECT
        session_id,
        max(n_segments)         AS n_repetitions,
        count(*)                AS n_key_joints,
        avg(session_peak_deg)   AS mean_session_peak_deg,
        avg(template_peak_deg)  AS mean_template_peak_deg,
        avg(session_range_deg)  AS mean_session_range_deg,
        avg(template_range_deg) AS mean_template_range_deg,
        avg(deficit_deg)        AS mean_deficit_deg
    FROM rom_joint
    GROUP BY session_id
),
messages AS (                                      -- corrective messages per session
    SELECT session_id, analysis_version, count(*) AS n_feedback
    FROM feedback
    GROUP BY session_id, analysis_version
)
SELECT
    s.patient_id,
    rec.exercise,                                   -- NULL: not analysed or not recognised
    s.recorded_on,
    CAST(date_trunc('week', s.recorded_on) AS DATE) AS week,   -- Monday of the ISO week
    strftime(s.recorded_on, '%G-W%V')               AS iso_week,
    s.session_id,
    s.n_frames,
    s.duration_s,
    s.prescribed_exercise,
    rec.best_candidate,
    rec.reason,
    rec.score,
    rec.coverage,                                   -- [0, 1]
    p.mean_confidence,
    p.unsure_share,                                 -- [0, 1]
    d.mean_deviation_deg,                           -- degrees
    r.n_repetitions,
    r.n_key_joints,
    r.mean_session_peak_deg,                        -- degrees: range of motion from neutral
    r.mean_template_peak_deg,                       -- degrees
    r.mean_session_range_deg,                       -- degrees: sweep, peak minus bottom
    r.mean_template_range_deg,                      -- degrees
    r.mean_deficit_deg,                             -- degrees, template minus session peak (> 0: too little)
    coalesce(m.n_feedback, 0)                       AS n_feedback,
    rec.model,                                      -- 'default' or 'paper'
    rec.analysis_version,                           -- which analysis judged the session:
    rec.library_version,                            --   its templates,
    rec.config_digest,                              --   its settings (recognitions.config),
    rec.code_version                                --   and its code
FROM sessions AS s
LEFT JOIN recognitions AS rec USING (session_id)
LEFT JOIN paths AS p
       ON p.session_id = s.session_id AND p.analysis_version = rec.analysis_version
LEFT JOIN deviations AS d
       ON d.session_id = s.session_id AND d.analysis_version = rec.analysis_version
LEFT JOIN rom AS r
       ON r.session_id = s.session_id
LEFT JOIN messages AS m
       ON m.session_id = s.session_id AND m.analysis_version = rec.analysis_version;
