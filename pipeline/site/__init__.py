"""The clinic site: a static, self-contained set of pages a therapist opens in the morning.

One module per concern; everything public is re-exported here. Rendering is pure: the rows
come in as DataFrames (the warehouse's views, queried by :mod:`flows.site`), HTML comes out.
No database, no network, no matplotlib: charts are inline SVG.

- :mod:`pipeline.site.pages` : the index, the patient pages, a session page without a report.
- :mod:`pipeline.site.svg` : the sparklines and trend charts.
- :mod:`pipeline.site.write` : writing pages atomically when their bytes change; pruning.

Public API
----------
- :class:`ClinicData` : the views' rows every page is drawn from.
- :func:`site_pages` : ``{relative path: html}`` of the index and every patient page.
- :func:`render_index`, :func:`render_patient`, :func:`render_session_placeholder`
- :func:`patient_page`, :func:`session_page` : relative paths of a patient's page and a
  session's report.
- :func:`sparkline`, :func:`trend_chart` : inline SVG.
- :func:`write_pages`, :func:`prune_pages`, :func:`content_hash`, :data:`GENERATED`

Layout of a site folder::

    index.html                      every patient, the "needs a look" list
    patients/<patient_id>.html      one per patient
    sessions/session-<id>.html      the session reports (pipeline.report), or a placeholder
"""

from __future__ import annotations

from pipeline.site.pages import (
    ClinicData,
    patient_page,
    render_index,
    render_patient,
    render_session_placeholder,
    session_page,
    site_pages,
)
from pipeline.site.svg import sparkline, trend_chart
from pipeline.site.write import GENERATED, content_hash, prune_pages, write_pages

__all__ = [
    "GENERATED",
    "ClinicData",
    "content_hash",
    "patient_page",
    "prune_pages",
    "render_index",
    "render_patient",
    "render_session_placeholder",
    "session_page",
    "site_pages",
    "sparkline",
    "trend_chart",
    "write_pages",
]
