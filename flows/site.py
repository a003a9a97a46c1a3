"""The clinic site built from the warehouse: what ``vtrainer site`` and the night write.

The pages are drawn by :mod:`pipeline.site` (pure) from the warehouse's views, read here on one
read-only connection; the session reports are :func:`flows.reports.session_report`'s. No
argument parsing here (:mod:`flows.commands.site` is the command line) and no Prefect.

Public API
----------
- :func:`build_site` : (re)write the site folder; returns a :class:`SiteResult`.
- :func:`clinic_data` : the views' rows the pages show (:class:`pipeline.site.ClinicData`).
- :func:`default_site_dir` : ``site/`` beside the warehouse, unless ``VTRAINER_SITE`` says.
- :class:`SiteResult`, :class:`SiteError`
- The queries: :data:`OVERVIEW_SQL`, :data:`TRENDS_SQL`, :data:`WEEKLY_SQL`, :data:`NEEDS_SQL`,
  :data:`SESSIONS_SQL`, :data:`AS_OF_SQL`, :data:`BACKLOG_SQL`.

Rebuilt only where something changed
------------------------------------
Index and patient pages are rendered every time (milliseconds) and written only when their
bytes differ from the file's. A session report is redrawn only when its inputs change: the
session's warehouse rows (``sessions``, ``recognitions``: the analysis version and decision
time), and the report code. Those inputs' digest per session is kept in ``.manifest.json`` in
the site folder. A night's workers draw each report while its analysis is still in memory
(:func:`flows.reports.predraw_report`, stored in the lake's ``report_pages``); the site copies
such a page when the warehouse holds that analysis and the session's facts on the page are
still the warehouse's, and draws the rest from the warehouse (:func:`flows.reports.session_report`,
in batches). A session whose report cannot be drawn gets a page saying why (tried again on
the next build), so every link of the site leads to a page.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from flows.reports import report_code_digest
from pipeline.errors import PipelineError

__all__ = [
    "AS_OF_SQL",
    "BACKLOG_SQL",
    "MANIFEST",
    "NEEDS_SQL",
    "OVERVIEW_SQL",
    "SESSIONS_SQL",
    "TRENDS_SQL",
    "WEEKLY_SQL",
    "SiteError",
    "SiteResult",
    "build_site",
    "clinic_data",
    "default_site_dir",
]

#: the site folder's record of each session report's inputs
MANIFEST = ".manifest.json"

#: every patient, one row each (patient_overview)
OVERVIEW_SQL = "SELECT * FROM patient_overview ORDER BY patient_id NULLS LAST"
#: every patient's trend per recognised exercise (patient_trends)
TRENDS_SQL = "SELECT * FROM patient_trends ORDER BY patient_id NULLS LAST, exercise"
#: the weekly means the sparklines and charts draw (weekly_progress)
WEEKLY_SQL = "SELECT * FROM weekly_progress ORDER BY patient_id NULLS LAST, exercise, week"
#: the "needs a look" list, most urgent first, newest first within a kind (needs_attention)
NEEDS_SQL = """
SELECT * FROM needs_attention
ORDER BY severity, recorded_on DESC NULLS LAST, patient_id NULLS LAST, session_id, source_path
"""
#: every session (patient_progress) with what a patient page and a report's digest need
SESSIONS_SQL = """
SELECT p.*, s.notes, s.source_path, s.sha256, s.ingested_at, r.decided_at
FROM patient_progress AS p
JOIN sessions AS s USING (session_id)
LEFT JOIN recognitions AS r USING (session_id)
ORDER BY p.patient_id NULLS LAST, p.recorded_on, p.session_id
"""
#: how many sessions wait to be re-analysed with the current analysis (analysis_backlog)
BACKLOG_SQL = "SELECT count(*) FROM analysis_backlog"
#: the newest time the warehouse records: the pages' "data as of"
AS_OF_SQL = """
SELECT greatest(
    (SELECT max(ingested_at) FROM sessions),
    (SELECT max(decided_at) FROM recognitions),
    (SELECT max(seen_at) FROM ingest_errors)
) AS as_of
"""

#: the session columns a report's digest covers (with the report code's digest)
_REPORT_INPUTS = ("session_id", "sha256", "patient_id", "recorded_on", "prescribed_exercise", "notes",
                  "source_path", "ingested_at", "analysis_version", "decided_at", "exercise", "model")  # fmt: skip


class SiteError(PipelineError):
    """The site folder cannot be written (e.g. the path is a file)."""


@dataclass
class SiteResult:
    """What one :func:`build_site` did; paths are relative to ``folder``."""

    folder: Path
    index: Path
    pages_written: list[str] = field(default_factory=list)
    pages_unchanged: int = 0
    reports_written: list[str] = field(default_factory=list)
    reports_kept: int = 0
    placeholders: dict[str, str] = field(default_factory=dict)
    removed: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def format(self) -> str:
        text = (f"{len(self.pages_written)} page(s) written, {self.pages_unchanged} unchanged; "
                f"{len(self.reports_written)} session report(s) drawn, {self.reports_kept} kept")  # fmt: skip
        if self.placeholders:
            text += f"; {len(self.placeholders)} without a report"
        if self.removed:
            text += f"; {len(self.removed)} stale page(s) removed"
        return text + f" ({self.seconds:.1f} s)"


def default_site_dir(warehouse) -> Path:
    """``$VTRAINER_SITE`` when set, else the folder ``site`` beside ``warehouse``."""
    from flows.settings import get_settings

    configured = get_settings().site
    return Path(configured) if configured is not None else Path(warehouse).parent / "site"


def clinic_data(warehouse):
    """The rows every page shows, read on one read-only connection (one consistent view).

    Returns ``(ClinicData, sessions)``: ``sessions`` is :data:`SESSIONS_SQL`'s frame (the
    patient pages' rows and each report's inputs)."""
    import duckdb

    from pipeline.site import ClinicData
    from warehouse.connection import WarehouseError
    from warehouse.query import connect_readonly

    con = connect_readonly(warehouse)
    try:
        def q(sql):
            return con.execute(sql).df(date_as_object=True)

        sessions = q(SESSIONS_SQL)
        data = ClinicData(overview=q(OVERVIEW_SQL), trends=q(TRENDS_SQL), weekly=q(WEEKLY_SQL),
                          needs=q(NEEDS_SQL), sessions=sessions,
                          as_of=con.execute(AS_OF_SQL).fetchone()[0],
                          backlog=con.execute(BACKLOG_SQL).fetchone()[0])  # fmt: skip
    except duckdb.CatalogException as exc:
        raise WarehouseError(
            f"warehouse {str(warehouse)!r} lacks a view the site reads ({' '.join(str(exc).split())}); "
            "a night (`vtrainer nightly`) updates its views"
        ) from exc
    finally:
        con.close()
    return data, sessions


def _report_key(row: dict, code: str) -> str:
    import hashlib

    values = {k: (None if _missing(row.get(k)) else str(row.get(k))) for k in _REPORT_INPUTS}
    values["code"] = code
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:32]


def _missing(v) -> bool:
    import pandas as pd

    try:
        return v is None or bool(pd.isna(v))
    except (TypeError, ValueError):
        return False


def _read_manifest(folder: Path) -> dict:
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):  # absent or damaged: every report is drawn again
        return {}
    reports = data.get("reports") if isinstance(data, dict) else None
    return reports if isinstance(reports, dict) else {}


def _copy_predrawn(todo: list[str], rows: dict, *, lake, code: str, out: Path, file_mode: int,
                   dir_mode: int) -> list[str]:  # fmt: skip
    """Write the pages the night's workers drew right after each analysis
    (:func:`flows.reports.predraw_report`) where the warehouse holds that analysis and the page
    shows what the warehouse says of the session now; returns the sessions so written (the rest
    are drawn from the warehouse)."""
    from flows.reports import page_inputs, report_file, report_meta
    from pipeline.files import write_bytes_atomic
    from pipeline.lake import read_page

    done = []
    for sid in todo:
        row = rows[sid]
        version = row.get("analysis_version")
        if _missing(version):
            continue
        model = "default" if _missing(row.get("model")) else str(row["model"])
        try:
            page = read_page(lake, "report_pages", str(version), sid)
        except Exception:  # noqa: BLE001 - an unreadable page is drawn again, as a missing one
            page = None
        meta = report_meta(row, version=str(version), model=model, source="warehouse")
        if page is None or page["inputs"] != page_inputs(meta, code):
            continue
        write_bytes_atomic(out / report_file(sid), page["html"].encode("utf-8"), file_mode=file_mode, dir_mode=dir_mode)
        done.append(sid)
    return done


def _draw_batch(args: tuple) -> list[tuple[str, str | None]]:
    """A batch of session reports (in this process or a worker) over one read-only connection,
    one loaded library and one query per table: ``[(session_id, error or None), ...]``."""
    session_ids, warehouse, lake, templates, out = args
    from flows.reports import cached_library, report_rows, session_report
    from warehouse.query import connect_readonly

    results = []
    try:
        con = connect_readonly(warehouse)
    except Exception as exc:  # noqa: BLE001 - the same message on every page of the batch
        return [(sid, f"{type(exc).__name__}: {exc}") for sid in session_ids]
    try:
        try:
            library = cached_library(templates)
            rows = report_rows(con, session_ids, library)  # one query per table for the batch
        except Exception as exc:  # noqa: BLE001
            return [(sid, f"{type(exc).__name__}: {exc}") for sid in session_ids]
        for sid in session_ids:
            try:
                session_report(sid, warehouse=warehouse, lake=lake, templates=templates, out=out, library=library, con=con,
                               rows=rows.get(sid))  # fmt: skip
            except Exception as exc:
                # Deliberately broad: one session's report (its analysis re-run, a figure) must
                # not stop the site; the session's link leads to a page that says what went
                # wrong instead.
                results.append((sid, f"{type(exc).__name__}: {exc}"))
            else:
                results.append((sid, None))
    finally:
        con.close()
    return results


#: reports per batch a worker draws over one connection (progress is said per batch)
_BATCH = 10


def _draw_reports(todo: list[str], *, warehouse, lake, templates, out: Path, workers: int, say) -> dict[str, str | None]:
    """Draw the reports of ``todo`` in batches: in this process, or on ``workers`` processes for
    many (a worker costs seconds to start, a report a fraction of one)."""
    batches = [todo[k : k + _BATCH] for k in range(0, len(todo), _BATCH)]
    jobs = [(b, str(warehouse), str(lake), str(templates), str(out)) for b in batches]
    n = min(max(int(workers), 1), len(jobs))
    results: dict[str, str | None] = {}

    def record(done):
        results.update(done)
        say(f"site: {len(results)}/{len(todo)} session reports drawn")

    if n <= 1 or len(todo) < 40:
        for job in jobs:
            record(_draw_batch(job))
        return results
    # spawn: a fresh interpreter per worker, nothing inherited from a process that runs threads
    with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn")) as pool:
        for done in pool.map(_draw_batch, jobs):
            record(done)
    return results


def build_site(warehouse, out=None, *, lake, templates, workers: int = 1, file_mode: int = 0o660,
               dir_mode: int = 0o770, say=lambda text: None) -> SiteResult:  # fmt: skip
    """(Re)write the clinic site for ``warehouse`` into ``out``.

    Parameters
    ----------
    warehouse : path-like
        the DuckDB file, opened read-only.
    out : path-like, optional
        the site folder (default :func:`default_site_dir`).
    lake, templates : path-like or str
        what a session report reads (the motion, the template library).
    workers : int
        processes drawing session reports when there are several to draw.
    file_mode, dir_mode : int
        permission bits of the pages (patient data) and the folders.
    say : callable
        ``say(text)`` for progress lines (default: silent).

    Returns
    -------
    SiteResult
        what was written; ``index`` is the absolute path of ``index.html``.

    Raises
    ------
    WarehouseNotFoundError, WarehouseError
        the warehouse is missing or busy.
    SiteError
        ``out`` exists and is not a folder.
    """
    from pipeline.files import write_bytes_atomic
    from pipeline.site import (
        prune_pages,
        render_session_placeholder,
        session_page,
        site_pages,
        write_pages,
    )

    t0 = time.perf_counter()
    out = Path(out) if out is not None else default_site_dir(warehouse)
    if out.exists() and not out.is_dir():
        raise SiteError(f"site folder {str(out)!r} is not a folder")
    data, sessions = clinic_data(warehouse)
    result = SiteResult(folder=out, index=(out / "index.html").resolve())

    # session reports: redraw those whose inputs changed (or that had none last time)
    rows = {str(r["session_id"]): r for r in sessions.to_dict("records")}
    code = report_code_digest()
    known = _read_manifest(out)
    keys = {sid: _report_key(r, code) for sid, r in rows.items()}
    todo = []
    for sid, key in keys.items():
        entry = known.get(sid)
        fresh = isinstance(entry, dict) and entry.get("key") == key and not entry.get("placeholder")
        if fresh and (out / session_page(sid)).is_file():
            result.reports_kept += 1
        else:
            todo.append(sid)
    copied = _copy_predrawn(todo, rows, lake=lake, code=code, out=out / "sessions", file_mode=file_mode,
                            dir_mode=dir_mode) if todo else []  # fmt: skip
    copied_ids = set(copied)
    todo = [sid for sid in todo if sid not in copied_ids]
    if copied:
        say(f"site: {len(copied)} session report(s) as the night's workers drew them")
    if todo:
        say(f"site: drawing {len(todo)} session report(s)")
    drawn = dict.fromkeys(copied)
    drawn.update(_draw_reports(todo, warehouse=warehouse, lake=lake, templates=templates,
                               out=out / "sessions", workers=workers, say=say))  # fmt: skip
    manifest = {sid: known[sid] for sid in keys if sid in known and sid not in drawn}
    placeholders = {}
    for sid, err in drawn.items():
        if err is None and (out / session_page(sid)).is_file():
            result.reports_written.append(session_page(sid))
            manifest[sid] = {"key": keys[sid]}
            continue
        reason = err or "the report was not written"
        placeholders[session_page(sid)] = render_session_placeholder(rows[sid], reason)
        result.placeholders[sid] = reason
        manifest[sid] = {"key": keys[sid], "placeholder": True}

    # the index, the patient pages and the placeholders: written when their bytes change
    pages = site_pages(data)
    written, unchanged = write_pages({**pages, **placeholders}, out, file_mode=file_mode, dir_mode=dir_mode)
    result.pages_written, result.pages_unchanged = written, len(unchanged)
    result.removed = prune_pages(out, set(pages) | {session_page(sid) for sid in keys})
    body = json.dumps({"reports": dict(sorted(manifest.items()))}, indent=1, sort_keys=True) + "\n"
    write_bytes_atomic(out / MANIFEST, body.encode("utf-8"), file_mode=file_mode, dir_mode=dir_mode)
    result.seconds = time.perf_counter() - t0
    return result

