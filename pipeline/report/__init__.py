"""Session and progress reports: analysis data in, figures and one self-contained HTML page out.

One module per concern; everything public is re-exported here, so ``from pipeline import report``
and ``report.X`` reach every name below. Matplotlib is used in this package only.

- :mod:`pipeline.report.data` : what a report shows, as plain arrays and tables (no drawing).
- :mod:`pipeline.report.session` : the session figures.
- :mod:`pipeline.report.progress` : the progress figures.
- :mod:`pipeline.report.html` : the HTML pages and writing them.

Public API
----------
- :class:`SessionReportData` : everything a session report draws (plain arrays and tables).
- :class:`PoseMoment` : a patient pose and its matched template pose, as joint positions.
- :func:`session_report_data` : build :class:`SessionReportData` from an
  :class:`~pipeline.align.Alignment` (kept matrices) and the two motions.
- :func:`pose_moments` : the moments of largest deviation, posed by forward kinematics.
- :func:`range_moments` : the patient's and the template's extremes of a range-of-motion message.
- :func:`deviation_matrix` : JOINT_DEVIATIONS rows -> ``[n_joints, n_frames]`` angles.
- :func:`scores_frame`, :func:`library_view` : recognition scores and the concatenated-library
  posterior as the figures read them.
- :func:`session_figures` : ``{figure_id: (title, caption, Figure)}`` of a session; one builder
  per figure (:func:`figure_difference`, :func:`figure_posterior`, :func:`figure_confidence`,
  :func:`figure_deviation`, :func:`figure_scores`, :func:`figure_library`, :func:`figure_poses`).
- :func:`figure_png` : a figure as PNG bytes.
- :func:`render_session_report` / :func:`write_session_report` : the HTML page.
- :class:`ProgressReportData`, :func:`progress_figures`, :func:`render_progress_report`,
  :func:`write_progress_report` : one patient's progress per exercise over sessions.
- :data:`SESSION_FIGURES` : the ids of the session figures, in page order.

Conventions
-----------
- Time is axis 0 of per-frame arrays; matrices are ``[n_states, n_frames]`` (template frame down,
  exercise frame across), as in the paper's figures 21-29 and 36-39.
- Frame axes are labelled in frames of the *original* recording, with a secondary axis in
  seconds. Matrices held at the analysis rate are drawn over the original frame range.
- Colour maps are perceptually uniform and print in greyscale (viridis, cividis, gray_r).
- Every figure is embedded as a base64 PNG in an ``<img>`` inside ``<figure data-figure=ID>``,
  so the page needs no other file. Uses matplotlib's Agg canvas only (no display, no pyplot).
"""

from __future__ import annotations

from pipeline.report._canvas import figure_png
from pipeline.report.data import (
    PoseMoment,
    ProgressReportData,
    SessionReportData,
    deviation_matrix,
    library_view,
    pose_moments,
    range_moments,
    scores_frame,
    session_report_data,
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
    "library_view",
    "pose_moments",
    "progress_figures",
    "range_moments",
    "render_progress_report",
    "render_session_report",
    "scores_frame",
    "session_figures",
    "session_report_data",
    "write_progress_report",
    "write_session_report",
]
