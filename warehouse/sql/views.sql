-- Views for therapists: progress per patient, exercise and week.
--
-- The progress views read only the current analysis of each session: the detail rows whose
-- analysis_version (template library, settings and code) matches the session's row in
-- recognitions (the loader replaces a session's rows in every table at once).
-- Units: degrees for angles and ranges, shares in [0, 1], weeks start on Monday (ISO).
-- CREATE OR REPLACE makes this file idempotent.

-- one row per session segment and key joint: range of motion averaged over the segment's
-- repetitions. The range of motion is the peak a joint reaches from the recording's own neutral
-- (rest) pose (*_peak_deg); the deficit is template minus session peak; *_range_deg is each
-- repetition's sweep, peak minus its bottom. A routine's squats and its knee raises are rows
-- of their own (segment).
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
        segment,
        exercise,
        joint,
        anatomical,
        measure,
        count(*)                  AS n_repetitions,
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
    GROUP BY session_id, analysis_version, segment, exercise, joint, anatomical, measure
)
SELECT
    s.patient_id,
    pj.exercise,
    s.recorded_on,
    CAST(date_trunc('week', s.recorded_on) AS DATE) AS week,   -- Monday of the ISO week
    pj.session_id,
    pj.segment,
    coalesce(pj.anatomical, pj.joint)              AS anatomical,
    pj.joint,
    pj.measure,
    pj.n_repetitions,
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

-- one row per session segment, ready to plot week by week: a session of one exercise is one
-- row, a routine one row per exercise it holds (and per stretch of no exercise), a session
-- not analysed yet one row with segment NULL. Every trend counts every segment: a routine's
-- squats are in the squat trend.
CREATE OR REPLACE VIEW patient_progress AS
WITH
segments AS (                                      -- the segments of each session's current analysis
    SELECT sg.*
    FROM session_segments AS sg
    JOIN recognitions AS rec
      ON rec.session_id = sg.session_id
     AND rec.analysis_version = sg.analysis_version
),
deviations AS (                                    -- pose error on frames the alignment is sure of
    SELECT
        session_id,
        analysis_version,
        segment,
        sum(mean_angle_deg * n_sure) / nullif(sum(n_sure), 0) AS mean_deviation_deg  -- degrees
    FROM joint_deviation_summary
    GROUP BY session_id, analysis_version, segment
),
rom_joint AS (                                     -- key joints of the segment's exercise
    SELECT
        rom.session_id,
        rom.segment,
        rom.joint,
        count(*)                    AS n_repetitions,
        avg(rom.session_peak_deg)   AS session_peak_deg,    -- degrees from neutral, mean over repetitions
        avg(rom.template_peak_deg)  AS template_peak_deg,
        avg(rom.session_range_deg)  AS session_range_deg,   -- degrees, sweep: peak minus bottom
        avg(rom.template_range_deg) AS template_range_deg,
        avg(rom.deficit_deg)        AS deficit_deg          -- template minus session peak
    FROM range_of_motion AS rom
    JOIN segments AS sg
      ON sg.session_id = rom.session_id
     AND sg.analysis_version = rom.analysis_version
     AND sg.segment = rom.segment
     AND sg.exercise = rom.exercise
    GROUP BY rom.session_id, rom.segment, rom.joint
),
rom AS (                                           -- each key joint weighs the same
    SELECT
        session_id,
        segment,
        count(*)                AS n_key_joints,
        avg(session_peak_deg)   AS mean_session_peak_deg,
        avg(template_peak_deg)  AS mean_template_peak_deg,
        avg(session_range_deg)  AS mean_session_range_deg,
        avg(template_range_deg) AS mean_template_range_deg,
        avg(deficit_deg)        AS mean_deficit_deg
    FROM rom_joint
    GROUP BY session_id, segment
),
failures AS (                                      -- the latest failed analysis per session
    SELECT session_id, arg_max(analysis_version, failed_at) AS analysis_version,
           arg_max(error, failed_at) AS error
    FROM analysis_errors
    GROUP BY session_id
),
messages AS (                                      -- corrective messages per segment
    SELECT session_id, analysis_version, segment, count(*) AS n_feedback
    FROM feedback
    GROUP BY session_id, analysis_version, segment
)
SELECT
    s.patient_id,
    sg.exercise,                                    -- NULL: not analysed, or no exercise there
    s.recorded_on,
    CAST(date_trunc('week', s.recorded_on) AS DATE) AS week,   -- Monday of the ISO week
    strftime(s.recorded_on, '%G-W%V')               AS iso_week,
    s.session_id,
    sg.segment,                                     -- NULL: not analysed yet
    rec.n_segments,                                 -- the session's segments (1: one exercise)
    sg.start_s                                      AS segment_start_s,
    sg.end_s                                        AS segment_end_s,
    s.n_frames,
    s.duration_s,
    s.prescribed_exercise,
    sg.best_candidate,
    sg.reason,
    sg.score,
    sg.coverage,                                    -- [0, 1]
    sg.mean_confidence,                             -- frames^-2
    sg.unsure_share,                                -- [0, 1]
    d.mean_deviation_deg,                           -- degrees
    sg.n_repetitions,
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
    rec.code_version,                               --   and its code
    CASE                                            -- what became of the segment:
        WHEN sg.session_id IS NOT NULL AND sg.exercise IS NOT NULL THEN 'recognised'
        WHEN sg.session_id IS NOT NULL THEN 'not recognised'
        WHEN ae.session_id IS NOT NULL THEN 'analysis failed'
        ELSE 'not analysed yet'
    END                                             AS analysis_status,
    ae.error                                        AS analysis_error   -- why the latest analysis failed
FROM sessions AS s
LEFT JOIN recognitions AS rec USING (session_id)
LEFT JOIN segments AS sg
       ON sg.session_id = s.session_id AND sg.analysis_version = rec.analysis_version
LEFT JOIN failures AS ae                            -- (an older analysis, if any, is still shown)
       ON ae.session_id = s.session_id AND ae.analysis_version IS DISTINCT FROM rec.analysis_version
LEFT JOIN deviations AS d
       ON d.session_id = s.session_id AND d.analysis_version = rec.analysis_version AND d.segment = sg.segment
LEFT JOIN rom AS r
       ON r.session_id = s.session_id AND r.segment = sg.segment
LEFT JOIN messages AS m
       ON m.session_id = s.session_id AND m.analysis_version = rec.analysis_version AND m.segment = sg.segment;

-- one row per patient, recognised exercise and ISO week: the weekly means the clinic site
-- draws and patient_trends compares (degrees; shares in [0, 1])
CREATE OR REPLACE VIEW weekly_progress AS
SELECT
    patient_id,
    exercise,
    week,                                           -- Monday of the ISO week
    iso_week,
    count(DISTINCT session_id)       AS n_sessions,
    count(*)                         AS n_segments,         -- a routine's repeated exercise counts twice
    max(recorded_on)                 AS last_recorded_on,
    avg(coverage)                    AS coverage,           -- [0, 1]
    avg(mean_session_range_deg)      AS rom_deg,            -- degrees, key joints
    avg(mean_template_range_deg)     AS template_rom_deg,   -- degrees
    avg(mean_deficit_deg)            AS deficit_deg,        -- degrees, > 0: too little range
    avg(mean_deviation_deg)          AS deviation_deg       -- degrees
FROM patient_progress
WHERE exercise IS NOT NULL
GROUP BY patient_id, exercise, week, iso_week;

-- one row per patient and recognised exercise: first, previous and latest week, and whether
-- the latest week is worse than the one before
CREATE OR REPLACE VIEW patient_trends AS
WITH
limits AS (                                        -- what counts as worse, week on week
    SELECT
        5.0 AS worse_rom_deg,                      -- degrees less range of motion
        0.1 AS worse_coverage                      -- share of the template less covered
),
weeks AS (                                         -- 1 = the latest week with a session
    SELECT
        *,
        row_number() OVER (PARTITION BY patient_id, exercise ORDER BY week DESC) AS weeks_back
    FROM weekly_progress
),
ends AS (
    SELECT
        patient_id,
        exercise,
        count(*)                                              AS n_weeks,
        CAST(sum(n_sessions) AS BIGINT)                       AS n_sessions,
        min(week)                                             AS first_week,
        max(week)                                             AS last_week,
        max(last_recorded_on)                                 AS last_recorded_on,
        arg_min(rom_deg, week)                                AS first_rom_deg,
        max(rom_deg)          FILTER (WHERE weeks_back = 2)   AS previous_rom_deg,
        max(rom_deg)          FILTER (WHERE weeks_back = 1)   AS last_rom_deg,
        max(template_rom_deg) FILTER (WHERE weeks_back = 1)   AS template_rom_deg,
        max(deficit_deg)      FILTER (WHERE weeks_back = 1)   AS last_deficit_deg,
        arg_min(coverage, week)                               AS first_coverage,
        max(coverage)         FILTER (WHERE weeks_back = 2)   AS previous_coverage,
        max(coverage)         FILTER (WHERE weeks_back = 1)   AS last_coverage
    FROM weeks
    GROUP BY patient_id, exercise
),
latest AS (                                        -- the latest session of each exercise
    SELECT
        patient_id,
        exercise,
        first(session_id ORDER BY recorded_on DESC, session_id DESC) AS last_session_id
    FROM patient_progress
    WHERE exercise IS NOT NULL
    GROUP BY patient_id, exercise
),
changes AS (
    SELECT
        e.*,
        l.last_session_id,
        e.last_rom_deg - e.previous_rom_deg   AS rom_change_deg,    -- degrees, < 0: less range
        e.last_coverage - e.previous_coverage AS coverage_change    -- < 0: less of the template
    FROM ends AS e
    JOIN latest AS l
      ON l.patient_id IS NOT DISTINCT FROM e.patient_id AND l.exercise = e.exercise
)
SELECT
    c.patient_id,
    c.exercise,
    c.n_sessions,
    c.n_weeks,
    c.first_week,
    c.last_week,
    c.last_recorded_on,
    c.last_session_id,
    c.first_rom_deg,
    c.previous_rom_deg,                             -- NULL: only one week so far
    c.last_rom_deg,
    c.rom_change_deg,
    c.template_rom_deg,
    c.last_deficit_deg,
    c.first_coverage,
    c.previous_coverage,
    c.last_coverage,
    c.coverage_change,
    coalesce(c.rom_change_deg < -lim.worse_rom_deg, false)
        OR coalesce(c.coverage_change < -lim.worse_coverage, false) AS worse
FROM changes AS c
CROSS JOIN limits AS lim;

-- one row per thing a therapist should look at: a file that failed to ingest, a session with
-- no analysis, one no template matches, one recognised as another exercise than prescribed,
-- a prescribed exercise a routine lacks, a long stretch of no exercise, an exercise recognised
-- with low confidence. severity: 1 = most urgent.
CREATE OR REPLACE VIEW needs_attention AS
WITH
limits AS (                                        -- what counts as low confidence, and as long
    SELECT
        0.5  AS max_unsure_share,                  -- share of frames the alignment is unsure of
        0.05 AS min_margin,                        -- best score minus the runner-up's
        20.0 AS long_none_s                        -- seconds of movement that is no exercise
),
current_segments AS (                              -- the segments of each session's current analysis
    SELECT sg.*
    FROM session_segments AS sg
    JOIN recognitions AS rec
      ON rec.session_id = sg.session_id AND rec.analysis_version = sg.analysis_version
),
prescribed AS (                                    -- one row per exercise a sidecar prescribes
    SELECT s.session_id, p.exercise
    FROM sessions AS s,
         unnest(s.prescribed_exercises) AS p(exercise)
),
problems AS (
    -- One row per problem, one UNION ALL branch per source: (severity, kind, session_id,
    -- source_path, detail, noted_at). A new source is one more branch; 'not analysed' is
    -- dropped for a session another branch explains (an analysis error, a rejection).
    SELECT 1 AS severity, 'ingest error' AS kind, CAST(NULL AS VARCHAR) AS session_id,
           source_path, error AS detail, seen_at AS noted_at
    FROM ingest_errors
    UNION ALL
    SELECT 2, 'analysis failed', e.session_id, NULL, format('{}: {}', e.kind, e.error), e.failed_at
    FROM analysis_errors AS e
    QUALIFY row_number() OVER (PARTITION BY e.session_id ORDER BY e.failed_at DESC) = 1
    UNION ALL
    SELECT 2, 'not analysed', s.session_id, s.source_path,
           'no analysis in the warehouse: it failed, or the night has not run it yet',
           s.ingested_at
    FROM sessions AS s
    ANTI JOIN recognitions AS r USING (session_id)
    UNION ALL
    SELECT 3, 'not recognised', r.session_id, NULL,
           coalesce(r.reason, 'no template matches'), r.decided_at
    FROM recognitions AS r
    WHERE r.exercise IS NULL
    UNION ALL
    SELECT 4, 'not the prescribed exercise', s.session_id, NULL,
           format('prescribed {}, recognised {}', s.prescribed_exercise, r.exercise), r.decided_at
    FROM sessions AS s
    JOIN recognitions AS r USING (session_id)
    WHERE r.exercise IS NOT NULL
      AND s.prescribed_exercise IS NOT NULL
      AND s.prescribed_exercise NOT IN (           -- a routine's other segments count too
          SELECT sg.exercise FROM current_segments AS sg
          WHERE sg.session_id = s.session_id AND sg.exercise IS NOT NULL)
    UNION ALL
    SELECT 4, 'prescribed exercise missing', pe.session_id, NULL,
           format('the routine prescribes {}; none of it was recognised', pe.exercise), r.decided_at
    FROM prescribed AS pe
    JOIN recognitions AS r USING (session_id)
    WHERE pe.exercise NOT IN (
          SELECT sg.exercise FROM current_segments AS sg
          WHERE sg.session_id = pe.session_id AND sg.exercise IS NOT NULL)
    UNION ALL
    SELECT 5, 'long stretch of no exercise', sg.session_id, NULL,
           format('{} s of movement from {} s to {} s matches no exercise (nearest {})',
                  CAST(round(sg.end_s - sg.start_s) AS INTEGER), round(sg.start_s, 1), round(sg.end_s, 1),
                  sg.best_candidate), r.decided_at
    FROM current_segments AS sg
    JOIN recognitions AS r USING (session_id)
    CROSS JOIN limits AS lim
    WHERE sg.exercise IS NULL
      AND r.n_segments > 1                          -- a whole session of none is 'not recognised'
      AND sg.end_s - sg.start_s >= lim.long_none_s
    UNION ALL
    SELECT 5, 'low confidence', p.session_id, NULL,
           format('alignment unsure on {}% of frames; margin over the runner-up {}',
                  CAST(round(100 * p.unsure_share) AS INTEGER), round(r.margin, 2)),
           r.decided_at
    FROM patient_progress AS p
    JOIN recognitions AS r USING (session_id)
    CROSS JOIN limits AS lim
    WHERE p.exercise IS NOT NULL
      AND (p.unsure_share > lim.max_unsure_share OR (p.n_segments = 1 AND r.margin < lim.min_margin))
)
SELECT
    pr.severity,
    pr.kind,
    s.patient_id,                                   -- NULL for a file that failed to ingest
    pr.session_id,                                  -- NULL for a file that failed to ingest
    s.recorded_on,
    coalesce(pr.source_path, s.source_path)         AS source_path,
    s.prescribed_exercise,
    r.exercise,
    r.best_candidate,
    r.score,
    r.margin,
    r.coverage,                                     -- [0, 1]
    pr.detail,
    pr.noted_at                                     -- when the problem was seen (UTC)
FROM problems AS pr
LEFT JOIN sessions AS s USING (session_id)
LEFT JOIN recognitions AS r USING (session_id)
QUALIFY pr.kind <> 'not analysed'
     OR count(*) OVER (PARTITION BY pr.session_id) = 1;

-- one row per patient: what the clinic site's index shows
CREATE OR REPLACE VIEW patient_overview AS
WITH
per_patient AS (
    SELECT
        s.patient_id,
        count(*)                                                     AS n_sessions,
        count(r.exercise)                                            AS n_recognised,
        min(s.recorded_on)                                           AS first_recorded_on,
        max(s.recorded_on)                                           AS last_recorded_on,
        first(s.session_id ORDER BY s.recorded_on DESC NULLS LAST, s.session_id DESC)
                                                                     AS last_session_id
    FROM sessions AS s
    LEFT JOIN recognitions AS r USING (session_id)
    GROUP BY s.patient_id
),
done AS (                                          -- every exercise recognised in any segment
    SELECT patient_id, string_agg(DISTINCT exercise, ', ' ORDER BY exercise) AS exercises
    FROM patient_progress
    WHERE exercise IS NOT NULL
    GROUP BY patient_id
),
flagged AS (                                       -- sessions in needs_attention
    SELECT patient_id, count(DISTINCT session_id) AS n_needs_attention
    FROM needs_attention
    WHERE session_id IS NOT NULL
    GROUP BY patient_id
),
trends AS (                                        -- exercises getting worse (patient_trends)
    SELECT patient_id, count(*) FILTER (WHERE worse) AS n_worse
    FROM patient_trends
    GROUP BY patient_id
)
SELECT
    p.patient_id,                                   -- NULL: sessions ingested without a patient
    p.n_sessions,
    p.n_recognised,
    p.first_recorded_on,
    p.last_recorded_on,
    p.last_session_id,
    e.exercises,                                    -- recognised exercises (any segment), comma-separated
    coalesce(f.n_needs_attention, 0)                AS n_needs_attention,
    coalesce(t.n_worse, 0)                          AS n_worse
FROM per_patient AS p
LEFT JOIN done AS e ON e.patient_id IS NOT DISTINCT FROM p.patient_id
LEFT JOIN flagged AS f ON f.patient_id IS NOT DISTINCT FROM p.patient_id
LEFT JOIN trends AS t ON t.patient_id IS NOT DISTINCT FROM p.patient_id;

-- one row per session whose stored analysis is not the current one (current_analysis: the
-- analysis the last night ran): a new template, setting or analysis code re-analyses the
-- history a budget of sessions a night, newest first; until then each keeps its earlier results
CREATE OR REPLACE VIEW analysis_backlog AS
SELECT
    s.patient_id,
    s.session_id,
    s.recorded_on,
    r.analysis_version,                             -- the version its results carry now
    c.analysis_version AS current_version,          -- the version it waits for
    r.decided_at
FROM sessions AS s
JOIN recognitions AS r USING (session_id)
CROSS JOIN current_analysis AS c
WHERE r.analysis_version <> c.analysis_version
  AND NOT EXISTS (                                  -- failed at the current version: not waiting
      SELECT 1 FROM analysis_errors AS e
      WHERE e.session_id = s.session_id AND e.analysis_version = c.analysis_version);
