"""Session and progress reports: analysis data in, figures and one self-contained HTML page out.

One module per concern; everything public is re-exported here, so ``from pipeline import report``
and ``report.X`` reach every name below. Matplotlib is used in this package only (the progress
figures, and the colour maps' values).

- :mod:`pipeline.report.data` : what a report shows, as plain arrays and tables (no drawing).
- :mod:`pipeline.report.session` : the session figures, SVG written directly
  (:mod:`pipeline.report.svgplot`).
- :mod:`pipeline.report.progress` : the progress figures.
- :mod:`pipeline.report.html` : the HTML pages and writing them.

Public API
----------
- :class:`SessionReportData` : everything a session report draws (plain arrays and tables).
- :class:`PoseMoment` : a patient pose and its matched template pose, as joint positions.
- :func:`session_report_data` : build :class:`SessionReportData` from an analysis' stored rows
  (or an :class:`~pipeline.align.Alignment` in memory) and the two motions.
- :func:`pose_moments` : the moments of largest deviation, posed by forward kinematics.
- :func:`range_moments` : the patient's and the template's extremes of a range-of-motion message.
- :func:`deviation_matrix` : JOINT_DEVIATIONS rows -> ``[n_joints, n_frames]`` angles.
- :func:`scores_frame`, :func:`views_by_kind` : recognition scores and the stored pictures of
  the matrices (``session_views``) as the figures read them.
- :func:`session_figures` : ``{figure_id: (title, caption, svg)}`` of a session; one builder
  per figure (:func:`figure_difference`, :func:`figure_posterior`, :func:`figure_confidence`,
  :func:`figure_deviation`, :func:`figure_scores`, :func:`figure_library`, :func:`figure_poses`).
- :func:`figure_png` : a matplotlib figure (the progress report's) as PNG bytes.
- :func:`render_session_report` / :func:`write_session_report` : the HTML page.
- :class:`ProgressReportData`, :func:`progress_figures`, :func:`render_progress_report`,
  :func:`write_progress_report` : one patient's progress per exercise over sessions.
- :data:`SESSION_FIGURES` : the ids of the session figures, in page order.

Conventions
-----------
- Time is axis 0 of per-frame arrays; matrices are drawn template frame down, exercise frame
  across, as in the paper's figures 21-29 and 36-39, from the analysis' pictures of them.
- Frame axes are labelled in frames of the *original* recording, with a secondary axis in
  seconds.
- Colour maps are perceptually uniform and print in greyscale (viridis, cividis, gray_r).
- A session figure is an inline ``<svg>`` (matrices in it as ``data:`` PNG images) inside
  ``<figure data-figure=ID>``; a progress figure a base64 PNG ``<img>``: the page needs no
  other file. Matplotlib runs on its Agg canvas only (no display, no pyplot).
"""

from __future__ import annotations

from pipeline.report._canvas import figure_png
from pipeline.report.data import (
    PoseMoment,
    ProgressReportData,
    SessionReportData,
    deviation_matrix,
    pose_moments,
    range_moments,
    scores_frame,
    session_report_data,
    views_by_kind,
)
from pipeline.report.html import (
    render_progress_report,
    render_session_report,
    write_progress_report,
    write_session_report,
)
from pipeline.report.progress import progress_figures
from pipeline.report.session import (
    SESSION_FIGURES,
    figure_confidence,
    figure_deviation,
    figure_difference,
    figure_library,
    figure_poses,
    figure_posterior,
    figure_scores,
    session_figures,
)

__all__ = [
    "SESSION_FIGURES",
    "PoseMoment",
    "ProgressReportData",
    "SessionReportData",
    "deviation_matrix",
    "figure_confidence",
    "figure_deviation",
    "figure_difference",
    "figure_library",
    "figure_png",
    "figure_poses",
    "figure_posterior",
    "figure_scores",
    "pose_moments",
    "progress_figures",
    "range_moments",
    "render_progress_report",
    "render_session_report",
    "scores_frame",
    "session_figures",
    "session_report_data",
    "views_by_kind",
    "write_progress_report",
    "write_session_report",
]
