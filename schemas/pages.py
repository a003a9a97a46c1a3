"""Pyarrow schemas of the lake's page files: what a worker drew for the site, beside the results.

    DIR/results/report_pages/<analysis_version>/<session_id>.parquet  one row: a session report page

Not results: the warehouse never loads them, and the analysis never imports this module, so
a change here re-analyses nothing (:func:`pipeline.versions.analysis_modules`).
"""

from __future__ import annotations

import pyarrow as pa

__all__ = ["PAGE_DATASETS", "REPORT_PAGES"]

REPORT_PAGES = pa.schema(
    [
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("analysis_version", pa.string(), nullable=False),
        pa.field("inputs", pa.string(), nullable=False),  # what the page shows beyond the results (flows.reports.page_inputs)
        pa.field("html", pa.large_string(), nullable=False),  # the whole self-contained page
    ],
    metadata={"doc": "one row: a session's report page, drawn by the worker that analysed it, the site's to copy"},
)

#: datasets written beside a session's results after them (``recognitions`` completes an
#: analysis, not these) and removed with them
PAGE_DATASETS: dict[str, pa.Schema] = {"report_pages": REPORT_PAGES}
