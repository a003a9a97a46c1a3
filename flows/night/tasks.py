"""The night's tasks: what runs on a worker (ingest, analyse) and the single writer's load.

Each is a few lines around :mod:`pipeline.lake`, :mod:`pipeline.analysis` and
:mod:`warehouse.loader`, made a :func:`flows.runtime.step` (a plain function on Dask, a Prefect
task in a Prefect night). They take and return plain data (paths, dicts), so any worker runs
them; none reads the environment.

Public API
----------
- :func:`ingest_files` : a few inbox files into the lake.
- :func:`analyse_one` : one session's analysis, under its memory and time budgets, into the
  lake, and its report page drawn from it in memory; a failure is its ``analysis_errors`` row.
- :func:`load_warehouse` : the single writer: the sessions whose warehouse rows differ, each at
  the version it should hold; errors; the night's ``current_analysis``; compaction.
- :func:`prune_superseded` : the lake's files of analyses the warehouse no longer holds.
- :func:`record_failure` : write one ``analysis_errors`` row.
"""

from __future__ import annotations

import threading
import time

from flows.night.hooks import NightHooks
from flows.night.plans import plan_load
from flows.night.summary import say
from flows.runtime import step
from flows.state import warehouse_rows

__all__ = ["HARD_TIMEOUT_GRACE_S", "LOAD_BATCH", "analyse_one", "ingest_files", "load_warehouse", "prune_superseded",
           "record_failure"]  # fmt: skip

#: sessions per warehouse transaction
LOAD_BATCH = 500
#: seconds a worker stuck in compiled code past its time budget gets before it is restarted
HARD_TIMEOUT_GRACE_S = 60.0


@step(name="ingest-files", retries=0)
def ingest_files(items: list[dict], lake: str, max_bytes: int, file_mode: int, dir_mode: int,
                 fps_range: tuple[float, float] | None = None) -> list[dict]:  # fmt: skip
    """Ingest a few inbox files into the lake; one small dict per file (IngestResult JSON)."""
    from pipeline.lake import ingest_file

    out = []
    for item in items:
        t0, c0 = time.perf_counter(), time.thread_time()
        r = ingest_file(item["path"], lake, max_bytes=max_bytes, meta=item["meta"], fps_range=fps_range,
                        file_mode=file_mode, dir_mode=dir_mode)  # fmt: skip
        out.append({**r.to_json(), "seconds": time.perf_counter() - t0, "cpu": time.thread_time() - c0})
    return out


_LIBRARY_CACHE: dict[tuple, object] = {}
_LIBRARY_LOCK = threading.Lock()


def _library(templates: str, version: str, template_config=None):
    """The template library, loaded once per worker process; its version must match."""
    from pipeline.config import TemplateConfig
    from pipeline.templates import load_library

    template_config = template_config or TemplateConfig()
    key = (str(templates), version, template_config)
    with _LIBRARY_LOCK:
        lib = _LIBRARY_CACHE.get(key)
        if lib is None:
            lib = load_library(templates, config=template_config)
            if lib.version != version:
                raise RuntimeError(
                    f"template library at {templates} changed during the run: version "
                    f"{lib.version}, expected {version}; the next run analyses with it"
                )
            _LIBRARY_CACHE.clear()
            _LIBRARY_CACHE[key] = lib
    return lib


def _predraw(analysis, motion, library, lake: str, model: str, modes: dict) -> float:
    """Draw the session's report page while its analysis is in memory and store it beside its
    results (:func:`flows.reports.predraw_report`): the site copies it instead of reading the
    rows back and drawing them. Returns the seconds it took; a page that cannot be drawn is
    left to the site (and an older one at this version removed)."""
    from flows.reports import predraw_report, report_code_digest
    from pipeline.lake import read_session, remove_files, result_path, write_page

    t0 = time.perf_counter()
    try:
        row = predraw_report(analysis, motion, library, read_session(lake, analysis.session_id), model=model,
                             code=report_code_digest())  # fmt: skip
        write_page(lake, "report_pages", row, **modes)
    except Exception:  # noqa: BLE001 - the results are stored; the site draws this page from them
        try:
            remove_files(lake, [result_path(lake, "report_pages", analysis.analysis_version, analysis.session_id)])
        except OSError:
            pass
    return time.perf_counter() - t0


class _BudgetExceeded(Exception):
    """An analysis would need more memory than its budget."""


def record_failure(lake, session_id: str, version: str, model: str, kind: str, error: str,
                    memory_budget_mb, time_budget_s, modes: dict) -> tuple[bool, str]:  # fmt: skip
    """Write the ``analysis_errors`` row; (recorded?, error line)."""
    from pipeline.lake import write_analysis_error

    try:
        write_analysis_error(lake, session_id=session_id, analysis_version=version, model=model, kind=kind,
                             error=error, memory_budget_mb=memory_budget_mb, time_budget_s=time_budget_s, **modes)  # fmt: skip
        return True, error
    except OSError as exc:
        return False, f"{error} (and its analysis error could not be recorded: {exc.strerror or exc})"


@step(name="analyse-session", retries=0)
def analyse_one(session_id: str, lake: str, templates: str, library_version: str, config: dict,
                file_mode: int = 0o660, dir_mode: int = 0o770, memory_budget_mb: int | None = None,
                time_budget_s: float | None = None, hard_timeout: bool = False, hooks: dict | None = None,
                predraw: bool = False) -> dict:  # fmt: skip
    """Analyse one lake session and write its results; returns a small summary dict.

    ``library_version`` is the template library's content hash (checked against the library
    this worker loads); ``config`` is the :class:`~pipeline.config.AnalysisConfig` as
    ``to_dict()`` (plain data travels to any worker); the results are stored under
    :func:`pipeline.versions.analysis_version` of the two.

    Budgets: the analysis is refused when :func:`pipeline.analysis.analysis_cost` estimates
    more than ``memory_budget_mb`` MiB, and interrupted past ``time_budget_s`` seconds
    (:func:`flows.runtime.time_limit`; with ``hard_timeout`` the worker process exits a minute
    later if compiled code does not return). A failure is recorded in ``analysis_errors``
    (``"recorded": True``) unless reading the lake failed (an ``OSError``: tried again next
    night). ``hooks``: a test's :class:`~flows.night.hooks.NightHooks` as a dict. ``predraw``:
    draw the session's report page from the analysis in memory, for the site to copy
    (``seconds["report"]``; a page that cannot be drawn is the site's to draw).
    """
    from flows.runtime import TimeLimitExceeded, time_limit
    from pipeline.analysis import analyse_session, analysis_cost
    from pipeline.config import AnalysisConfig
    from pipeline.lake import analysis_error_path, read_motion, remove_files, write_results
    from pipeline.versions import analysis_version

    hook = NightHooks.from_dict(hooks)

    modes = {"file_mode": file_mode, "dir_mode": dir_mode}
    t: dict[str, float] = {}
    version = cfg = None
    c0 = time.thread_time()  # this thread's CPU: the task's own work, not the worker's other threads
    try:
        t0 = time.perf_counter()
        cfg = AnalysisConfig.from_dict(config)
        library = _library(templates, library_version, cfg.templates)
        version = analysis_version(library.version, cfg)
        t1 = time.perf_counter()
        motion = read_motion(lake, session_id)
        t2 = time.perf_counter()
        hook.before_analysis(session_id)
        cost = analysis_cost(motion, library, cfg)
        if memory_budget_mb and cost.mib > memory_budget_mb:
            raise _BudgetExceeded(
                f"needs about {cost.mib:.0f} MiB ({cost.n_frames} frames x {cost.n_states} template states), over the "
                f"budget of {memory_budget_mb} MiB per analysis (VTRAINER_ANALYSIS_MEMORY_MB)")  # fmt: skip
        with time_limit(time_budget_s, hard_exit_after_s=HARD_TIMEOUT_GRACE_S if hard_timeout else None):
            analysis = analyse_session(motion, library, session_id=session_id, config=cfg)
        t3 = time.perf_counter()
        write_results(analysis, lake, **modes)
        remove_files(lake, [analysis_error_path(lake, version, session_id)])  # a retry that worked
        t4 = time.perf_counter()
        t = {"library": t1 - t0, "read": t2 - t1, "analyse": t3 - t2, "write": t4 - t3, "analysis_cpu": time.thread_time() - c0}
        if predraw:
            t["report"] = _predraw(analysis, motion, library, lake, cfg.model, modes)
    except OSError as exc:
        # the lake or the templates could not be read or written: not the session's fault, so
        # nothing is recorded and the next night tries again
        return {"session_id": session_id, "error": f"{type(exc).__name__}: {exc}", "kind": None,
                "recorded": False, "seconds": t}  # fmt: skip
    except Exception as exc:
        # Deliberately broad: one bad session must never stop the night. Whatever goes wrong
        # in one session's analysis (bad data, a numerical corner, a bug, a budget) becomes
        # its analysis_errors row; the other sessions are analysed and loaded. A new analysis
        # version (library, settings or code) tries it again.
        if isinstance(exc, _BudgetExceeded):
            kind, error = "memory", f"analysis refused: {exc}"
        elif isinstance(exc, TimeLimitExceeded):
            kind, error = "time", f"analysis stopped after its time budget of {time_budget_s:g} s (VTRAINER_ANALYSIS_TIMEOUT_S)"
        elif isinstance(exc, MemoryError):
            kind, error = "memory", "MemoryError: the analysis ran out of memory"
        else:
            kind, error = "error", f"{type(exc).__name__}: {exc}"
        recorded = False
        if version is not None:
            recorded, error = record_failure(lake, session_id, version, cfg.model, kind, error,
                                              memory_budget_mb, time_budget_s, modes)  # fmt: skip
        return {"session_id": session_id, "error": error, "kind": kind, "recorded": recorded, "seconds": t}
    hook.after_results(session_id)
    return {
        "session_id": session_id,
        "exercise": analysis.recognition.exercise,
        "n_frames": motion.n_frames,
        "error": None,
        "seconds": t,
    }


@step(name="load-warehouse", retries=0)
def load_warehouse(warehouse: str, lake: str, session_ids: list[str], analysis_version: str | None,
                   file_mode: int, dir_mode: int, wait_s: float = 0.0,
                   targets: dict[str, str] | None = None, changed: list[str] = (), model: str | None = None) -> dict:  # fmt: skip
    """The single writer: one connection (waiting up to ``wait_s`` for readers to let go), the
    sessions in batches (one transaction each), then ingest and analysis errors and the night's
    ``current_analysis``; then, when a quarter of the file is free blocks (a full reload), the
    file rewritten compact (:func:`warehouse.loader.compact_warehouse`).

    ``targets`` (:func:`load_targets`: the analysis version each session's rows should hold) and
    ``changed`` (sessions moved or given new metadata tonight): only the sessions of
    ``session_ids`` whose warehouse rows differ are loaded (:func:`plan_load`, asked on the
    writer's own connection), each at its target version; without ``targets``, every one at
    ``analysis_version``. A warehouse made by an older release is set aside and rebuilt.
    ``current`` in the answer: the sessions whose warehouse analysis is ``analysis_version``."""
    from pipeline.storage import LakeFS
    from warehouse.connection import COMPACT_FREE_SHARE, compact_warehouse, free_share, writer
    from warehouse.loader import load_analysis_errors, load_batch, load_errors, set_current_analysis

    def set_aside(moved):
        say(f"nightly: the warehouse was made by an older release; kept it as {moved} and rebuild it from the lake")

    analysed = 0
    kept: list[str] = []
    version = analysis_version or "none"
    n_errors = n_failed = 0
    lake_there = LakeFS(lake).is_dir()
    with writer(warehouse, mode=file_mode, dir_mode=dir_mode, wait_s=wait_s,
                log=lambda m: say(f"nightly: {m}"), outdated=set_aside) as con:  # fmt: skip
        if targets is not None:
            session_ids = plan_load(session_ids, warehouse_rows(con), targets, changed=changed)
        groups: dict[str, list[str]] = {}
        for s in session_ids:
            groups.setdefault((targets or {}).get(s, version), []).append(s)
        for v in sorted(groups):
            ids = groups[v]
            for i in range(0, len(ids), LOAD_BATCH):
                r = load_batch(warehouse, lake, ids[i : i + LOAD_BATCH], analysis_version=v, mode=file_mode, con=con)
                analysed += len(r.analysed)
                kept.extend(r.kept_newer)
        if lake_there:
            n_errors = load_errors(warehouse, lake, mode=file_mode, con=con)
            if analysis_version:
                n_failed = load_analysis_errors(warehouse, lake, analysis_version=analysis_version, con=con)
        current: list[str] = []
        if analysis_version:
            set_current_analysis(con, analysis_version, model=model or "default")
            current = [r[0] for r in con.execute(
                "SELECT session_id FROM recognitions WHERE analysis_version = ? ORDER BY 1", [analysis_version]).fetchall()]  # fmt: skip
        # a reload of many sessions (a new library or setting) leaves the file about half free
        # blocks that DuckDB never gives back: rewrite it compact then (a fresh file, swapped in)
        compact = bool(session_ids) and free_share(con) >= COMPACT_FREE_SHARE
    compacted = compact_warehouse(warehouse, mode=file_mode, dir_mode=dir_mode, wait_s=wait_s,
                                  log=lambda m: say(f"nightly: {m}")) if compact else None  # fmt: skip
    if compacted:
        say(f"nightly: warehouse compacted from {compacted[0] / 2**20:.1f} MiB to {compacted[1] / 2**20:.1f} MiB")
    return {"sessions": len(session_ids), "analysed": analysed, "n_errors": n_errors, "n_analysis_errors": n_failed,
            "kept_newer": kept, "current": current}  # fmt: skip


def prune_superseded(lake, current: list[str], older: dict[str, list[str]]) -> int:
    """Remove the lake's files of older analyses of the sessions whose warehouse rows hold the
    current one (``current``, from :func:`load_warehouse`): the lake keeps, per session, the
    analysis the warehouse holds, so a rebuild from the lake gives the same warehouse and a
    clinic's storage does not grow with every release. Returns the files removed."""
    from pipeline.lake import remove_files, superseded_files

    paths = [p for s in current for p in superseded_files(lake, s, older.get(s, ()))]
    return remove_files(lake, paths)
