"""The night's steps, in the order :func:`flows.night.night` runs them, each a function of the night.

Public API
----------
- :class:`Night` : one night's inputs (paths, settings, analysis config, hooks), what its steps
  found so far and its :class:`~flows.night.summary.NightlySummary`.
- :func:`plan` : discover the inbox, hash what is new, plan the ingest, record layout errors,
  move the sessions whose file moved or got a sidecar.
- :func:`ingest` : parse the new files on the cluster, drop errors that went stale.
- :func:`analyse` : the library's version, the analysis plan (new sessions, then a share of
  the backlog), the tasks submitted in that order; waits for the new sessions.
- :func:`analyse_backlog` : waits for the backlog's tasks.
- :func:`load` : the single writer loads what differs, each session at the version it should
  hold; the lake drops the analyses the warehouse no longer holds.
- :func:`reports`, :func:`site` : the night's HTML reports and the clinic site (a failure is a
  problem line of the summary, never a crash).

Each step fills the summary and the night's state; the ones that need the cluster take it as
``runner`` (:class:`flows.runtime.DaskRunner` or the Prefect task runner). A step raises
:class:`~flows.night.summary.NightError` to stop the night.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from flows.inbox import InboxFile, discover
from flows.night.hooks import NightHooks
from flows.night.plans import (
    AnalysisPlan,
    IngestPlan,
    hash_inbox,
    ingest_chunks,
    load_targets,
    plan_analysis,
    plan_ingest,
    plan_stale_errors,
    tally_analysis,
    tally_ingest,
    tally_plan,
)
from flows.night.summary import NightError, NightlySummary, say
from flows.night.tasks import (
    analyse_one,
    ingest_files,
    load_warehouse,
    prune_superseded,
    record_failure,
)
from flows.state import (
    analyses_in_lake,
    errors_in_lake,
    failures_in_lake,
    known_error,
    newest_analysis,
    results_in_lake,
    sessions_in_lake,
)
from pipeline.errors import PipelineError

__all__ = ["Night", "analyse", "analyse_backlog", "ingest", "load", "open_library", "plan", "record_errors",
           "reports", "site", "write_night_reports", "write_night_site"]  # fmt: skip


@dataclass
class Night:
    """One night: its inputs, what its steps found, and its summary.

    ``lake`` is the lake as the tasks get it (a local absolute path or an fsspec URL) and
    ``lake_fs`` the same as a :class:`~pipeline.storage.LakeFS`; every path is absolute."""

    inbox: Path
    templates: str
    lake: str
    lake_fs: object
    warehouse: Path
    config: object  # AnalysisConfig
    settings: object  # flows.settings.Settings
    summary: NightlySummary
    workers: int = 2
    dask_address: str | None = None
    prefect: bool = False
    backlog: int | None = None
    hooks: NightHooks = field(default_factory=NightHooks)
    predraw: bool = False  # the workers draw each session's report page beside its results (a night with a site)
    # what the steps found
    tasks: Counter = field(default_factory=Counter)
    found: list[InboxFile] = field(default_factory=list)
    lake_rows: dict = field(default_factory=dict)
    ingest_plan: IngestPlan = field(default_factory=IngestPlan)
    sessions: list[str] = field(default_factory=list)
    version: str | None = None
    library_id: str | None = None
    done: set[str] = field(default_factory=set)
    older: dict[str, list[str]] = field(default_factory=dict)
    analysis_plan: AnalysisPlan = field(default_factory=AnalysisPlan)
    params: dict = field(default_factory=dict)
    pending: dict = field(default_factory=dict)  # the backlog's futures -> session ids
    progress: object = None

    @property
    def modes(self) -> dict:
        return {"file_mode": self.settings.file_mode, "dir_mode": self.settings.dir_mode}

    def runner(self):
        """The night's Dask cluster: the Prefect task runner in a Prefect night, else
        :class:`flows.runtime.DaskRunner` (a local cluster starts with its first task)."""
        from flows.runtime import DaskRunner, task_runner

        kind = task_runner if self.prefect else DaskRunner
        return kind(self.workers, self.dask_address, connect_timeout_s=self.settings.dask_connect_timeout_s)


# ------------------------------------------------------------------------------ plan


def _read_inbox_index(lake_fs, summary: NightlySummary):
    """``(index, its file)`` of a local lake (:mod:`pipeline.inbox_index`); ``({}, file)`` when
    it cannot be read (a problem line; every file is hashed and the index rewritten); ``(None,
    None)`` for a lake that is not local (every file hashed, as before)."""
    from pipeline.inbox_index import index_path, read_index

    if not lake_fs.local:
        return None, None
    path = index_path(lake_fs.root)
    try:
        return read_index(path), path
    except PipelineError as exc:
        summary.problems.append(str(exc))
        return {}, path


def record_errors(lake, errors: list[tuple[str, str]], *, file_mode: int, dir_mode: int, hashes=None) -> None:
    """Write one ``errors/`` row per ``(source_path, error)`` (:func:`pipeline.lake.write_error`),
    keyed by the path (a layout error is about the place), with the file's hash when known."""
    from pipeline.lake import write_error

    for src, error in errors:
        write_error(lake, src, error, sha256=(hashes or {}).get(src), by_path=True, file_mode=file_mode, dir_mode=dir_mode)


def plan(n: Night) -> None:
    """Discover and hash the inbox, plan the ingest; record the layout errors, the inbox index,
    and the moves and new metadata of known sessions (nothing is parsed yet)."""
    from pipeline.inbox_index import write_index
    from pipeline.lake import session_exists, update_session

    s = n.summary
    n.found = discover(n.inbox)
    s.files_seen = len(n.found)
    index, index_file = _read_inbox_index(n.lake_fs, s)
    hashing = Counter()
    hashes = hash_inbox(n.found, max_bytes=n.settings.max_bytes, index=index, stats=hashing)
    s.inbox_hashing = {"hashed": hashing["hashed"], "from_index": hashing["from_index"]}
    n.lake_rows = sessions_in_lake(n.lake_fs)  # where each session was seen; its recording date
    n.ingest_plan = plan_ingest(n.found, hashes, in_lake=partial(session_exists, n.lake_fs),
                                known_error=partial(known_error, n.lake_fs), lake_rows=n.lake_rows)  # fmt: skip
    try:
        if index_file is not None:
            write_index(index_file, index, **n.modes)
        record_errors(n.lake_fs, n.ingest_plan.new_errors, hashes=hashes, **n.modes)
        for sid, src, meta in n.ingest_plan.to_update:
            change = update_session(n.lake_fs, sid, source_path=src, meta=meta, **n.modes)
            if change:
                s.sessions_moved += 1
                say(f"nightly: session {sid} {'moved to' if change == 'moved' else 'has new metadata at'} {src}")
    except OSError as exc:
        raise NightError(f"the lake {n.lake} cannot be written: {exc.strerror or exc} ({exc.filename or ''})") from None
    tally_plan(s, n.ingest_plan)
    say(f"nightly: {len(n.found)} files in {n.inbox}, {len(n.ingest_plan.to_ingest)} to ingest")


# ------------------------------------------------------------------------------ ingest


def ingest(n: Night, runner) -> None:
    """Ingest the planned files in parallel, a few per task; then drop the error records that
    went stale. A task whose worker dies fails its files tonight (named in the problems); one
    that cannot write the lake stops the night (:class:`NightError`)."""
    from pipeline.lake import list_sessions, remove_files

    s, plan_ = n.summary, n.ingest_plan
    params = {"lake": n.lake, "max_bytes": n.settings.max_bytes, "fps_range": n.settings.fps_range, **n.modes}
    futures = {runner.submit(ingest_files, {"items": chunk, **params}): chunk
               for chunk in ingest_chunks(plan_.to_ingest, s.n_workers)}  # fmt: skip
    for fut in runner.as_completed(list(futures)):
        try:
            results = fut.result()
        except OSError as exc:
            raise NightError(f"the lake {n.lake} cannot be written: {exc.strerror or exc} "
                             f"({getattr(exc, 'filename', None) or type(exc).__name__})") from None  # fmt: skip
        except Exception as exc:  # the worker died (KilledWorker) or was lost: these files, tonight
            for item in futures[fut]:
                s.failed += 1
                s.problems.append(f"{item['path']}: not ingested tonight, its task failed: {type(exc).__name__}: {exc}")
            continue
        tally_ingest(s, results, n.tasks, plan_.ok_paths)
    n.sessions = list_sessions(n.lake_fs)
    stale = plan_stale_errors(errors_in_lake(n.lake_fs), plan_.ok_paths, set(n.sessions), {str(f.path) for f in n.found})
    s.errors_cleared = remove_files(n.lake_fs, stale)


# ------------------------------------------------------------------------------ analyse


def open_library(templates: str, summary: NightlySummary, template_config=None):
    """The template library, loaded once in the flow process; None (and the reason in the
    summary) when it cannot be loaded."""
    from pipeline.templates import load_library

    try:
        library = load_library(templates, config=template_config)
    except (PipelineError, OSError) as exc:  # a bad template, sidecar or folder; bugs propagate
        summary.library_error = f"{type(exc).__name__}: {exc}"
        summary.problems.append(f"template library not loaded, nothing analysed: {exc}")
        return None
    summary.library_version = library.version
    return library


def _memory_budget(runner, configured: int | None) -> int | None:
    """The analysis memory budget, MiB: ``configured``, else half the smallest worker memory
    limit the cluster reports (half the machine's memory per worker on a local cluster)."""
    if configured:
        return int(configured)
    try:
        limits = [w.get("memory_limit") or 0 for w in runner.client.scheduler_info()["workers"].values()]
    except Exception:  # an old or unusual scheduler: no budget beyond the workers' own limit
        return None
    limits = [x for x in limits if x]
    return int(min(limits) / 2 / 2**20) if limits else None


def _version(n: Night) -> None:
    """The analysis version from the library's bytes (the library read and checked in full only
    when a session is left to analyse at it, or the bytes cannot tell), and what the lake holds
    at it and at every other version."""
    from pipeline.templates import library_version
    from pipeline.versions import analysis_version

    s, cfg = n.summary, n.config
    try:
        library_id = library_version(n.templates)
    except (PipelineError, OSError):
        library_id = None  # the full read below says what is wrong
    version = analysis_version(library_id, cfg) if library_id else None
    done = set(results_in_lake(n.lake_fs, version)) if version else set()
    if version is None or any(x not in done for x in n.sessions):
        library = open_library(n.templates, s, cfg.templates)
        if (library.version if library is not None else None) != library_id:  # changed meanwhile
            library_id = library.version if library is not None else None
            version = analysis_version(library_id, cfg) if library_id else None
            done = set(results_in_lake(n.lake_fs, version)) if version else set()
    else:
        s.library_version = library_id
    n.library_id, n.version, n.done = library_id, version, done
    n.older = analyses_in_lake(n.lake_fs, exclude=version)


class _Progress:
    """A progress line now and then over the night's analyses (rates from the stage's start)."""

    def __init__(self, total: int):
        self.total, self.t0, self.k = total, time.perf_counter(), 0
        self.every = max(1, min(50, math.ceil(total / 10)))

    def step(self) -> None:
        self.k += 1
        if self.k % self.every == 0 or self.k == self.total:
            el = time.perf_counter() - self.t0
            rate = self.k / el * 60 if el > 0 else float("nan")
            eta = (self.total - self.k) / (self.k / el) if el > 0 else 0.0
            say(f"nightly: analysed {self.k}/{self.total} ({rate:.1f} sessions/min, about {eta:.0f} s left)")


def _submit(runner, sessions: list[str], params: dict) -> dict:
    """One :func:`analyse_one` task per session, submitted in order (Dask runs earlier
    submissions first): ``{future: session_id}``."""
    return {runner.submit(analyse_one, {"session_id": x, **params}): x for x in sessions}


def _collect(n: Night, runner, futures: dict, *, backlog: bool = False) -> None:
    """Wait for ``futures`` and count each result. A task whose worker died (out of memory, a
    hard time limit: Dask's ``KilledWorker``) fails its session alone, recorded as ``worker``."""
    p = n.params
    for fut in runner.as_completed(list(futures)):
        try:
            result = fut.result()
        except Exception as exc:  # the task never returned: its worker died or was lost
            sid = futures[fut]
            error = f"its worker process died ({type(exc).__name__}: {' '.join(str(exc).split())[:300]})"
            recorded, error = record_failure(p["lake"], sid, n.version, n.config.model, "worker", error,
                                             p.get("memory_budget_mb"), p.get("time_budget_s"), n.modes)  # fmt: skip
            result = {"session_id": sid, "error": error, "kind": "worker", "recorded": recorded, "seconds": {}}
        tally_analysis(n.summary, result, n.done, n.tasks, backlog=backlog)
        n.progress.step()


def analyse(n: Night, runner) -> None:
    """Plan the analysis (:func:`~flows.night.plans.plan_analysis`): tonight's new sessions,
    then a share of the backlog (sessions whose stored analysis is another version), newest
    first; submit both in that order and wait for the new ones (the backlog's wait in
    :func:`analyse_backlog`, after the first load)."""
    s = n.summary
    _version(n)
    new: list[str] = []
    if n.version is not None:
        s.analysis_version, s.config_digest = n.version, n.config.digest()
        failed = failures_in_lake(n.lake_fs, n.version)
        if any(x not in n.done for x in n.sessions):  # asks the cluster: started if local
            s.memory_budget_mb = _memory_budget(runner, n.settings.analysis_memory_mb)
        budgets = {"memory_budget_mb": s.memory_budget_mb, "time_budget_s": s.time_budget_s}
        recorded_on = {x: row.get("recorded_on") for x, row in n.lake_rows.items()}  # backlog sessions are not new
        n.analysis_plan = plan_analysis(n.sessions, n.done, n.older, failed, recorded_on=recorded_on,
                                        backlog_budget=n.backlog, **budgets)  # fmt: skip
        s.analysis_errors_known, s.backlog_waiting = n.analysis_plan.known_failures, n.analysis_plan.waiting
        new = n.analysis_plan.new
        if new or n.analysis_plan.backlog:
            say(f"nightly: analysing {len(new)} new session(s) and {len(n.analysis_plan.backlog)} of the re-analysis "
                f"backlog ({n.analysis_plan.waiting} wait for the next nights) with analysis version {n.version} "
                f"on {s.n_workers} worker(s)")  # fmt: skip
        n.params = {"lake": n.lake, "templates": str(n.templates), "library_version": n.library_id,
                    "config": n.config.to_dict(), **n.modes, **budgets, "hard_timeout": not n.dask_address,
                    "hooks": n.hooks.to_dict(), "predraw": n.predraw}  # fmt: skip
    futures = _submit(runner, new, n.params)
    n.pending = _submit(runner, n.analysis_plan.backlog, n.params)
    n.progress = _Progress(len(futures) + len(n.pending))
    _collect(n, runner, futures)


def analyse_backlog(n: Night, runner) -> bool:
    """Wait for the backlog's analyses (submitted by :func:`analyse`); whether there were any."""
    futures, n.pending = n.pending, {}
    _collect(n, runner, futures, backlog=True)
    return bool(futures)


# ------------------------------------------------------------------------------ load


def load(n: Night) -> None:
    """The single writer (:func:`~flows.night.tasks.load_warehouse`): the sessions whose rows
    differ, each at the version it should hold (tonight's, else its stored analysis'); then
    the lake drops the analyses the warehouse no longer holds."""
    s = n.summary
    step = load_warehouse.task if n.prefect else load_warehouse.fn
    targets = load_targets(n.version, n.done, n.older, partial(newest_analysis, n.lake_fs))
    result = step(str(n.warehouse), n.lake, n.sessions, n.version, n.settings.file_mode, n.settings.dir_mode,
                  n.settings.warehouse_wait_s, targets, [u[0] for u in n.ingest_plan.to_update], n.config.model)  # fmt: skip
    s.loaded_sessions += result["sessions"]
    s.ingest_errors_in_warehouse = result["n_errors"]
    s.analysis_errors_in_warehouse = result["n_analysis_errors"]
    try:
        prune_superseded(n.lake_fs, result["current"], n.older)
    except OSError as exc:  # kept: the next night removes them
        s.problems.append(f"older analyses not removed from the lake: {exc}")


# ------------------------------------------------------------------------------ reports and site


def _write_session_reports(warehouse: Path, lake, templates: Path, folder: Path, session_ids: list[str]) -> int:
    """One HTML session report per session id (:func:`flows.reports.session_report`)."""
    from flows.reports import session_report

    for sid in session_ids:
        session_report(sid, warehouse=warehouse, lake=lake, templates=templates, out=folder)
    return len(session_ids)


def _write_reports(warehouse: Path, folder: Path) -> int:
    """One HTML progress page per patient (:func:`flows.reports.progress_report`, the page
    ``vtrainer report --patient`` writes)."""
    from flows.reports import progress_report
    from warehouse.query import run_sql

    patients = run_sql(warehouse, "SELECT DISTINCT patient_id FROM sessions WHERE patient_id IS NOT NULL ORDER BY 1")
    for pid in patients["patient_id"]:
        progress_report(pid, warehouse=warehouse, out=folder)
    return len(patients)


def write_night_reports(warehouse: Path, lake, templates: Path, folder: Path, summary: NightlySummary) -> None:
    """Progress reports of every patient (``patient-<id>.html``, as ``vtrainer report
    --patient`` names them) and session reports of tonight's analyses; a failure becomes a
    problem line of the summary."""
    try:
        k = _write_reports(warehouse, folder)
        m = _write_session_reports(warehouse, lake, templates, folder, [a["session_id"] for a in summary.analysed_sessions])
        say(f"nightly: wrote {k} progress report(s) and {m} session report(s) to {folder}")
    except Exception as exc:
        # Deliberately broad: the reports come after the warehouse is loaded and committed; a
        # report that cannot be drawn (a figure, a query, a full disk) must not turn a
        # finished night into a crash. It is reported as a problem of the night instead.
        summary.problems.append(f"reports not written: {type(exc).__name__}: {exc}")


def write_night_site(warehouse: Path, lake: str, templates: Path, folder, summary: NightlySummary,
                     workers: int = 1) -> None:  # fmt: skip
    """(Re)write the clinic site (:func:`flows.site.build_site`) into ``folder`` (None: ``site/``
    beside the warehouse) after the load; a failure becomes a problem line of the summary."""
    from flows.settings import get_settings
    from flows.site import build_site

    settings = get_settings()
    try:
        r = build_site(warehouse, folder, lake=lake, templates=templates, workers=workers,
                       file_mode=settings.file_mode, dir_mode=settings.dir_mode, say=say)  # fmt: skip
        say(f"nightly: clinic site {r.index}: {r.format()}")
        if r.placeholders:
            summary.problems.append(f"site: {len(r.placeholders)} session(s) without a report, e.g. "
                                    f"{min(r.placeholders)}: {r.placeholders[min(r.placeholders)]}")  # fmt: skip
    except Exception as exc:
        # Deliberately broad, as for the reports: the site comes after the warehouse is loaded
        # and committed; a page that cannot be written must not turn a finished night into a
        # crash. It is reported as a problem of the night instead.
        summary.problems.append(f"site not written: {type(exc).__name__}: {exc}")


def reports(n: Night, folder) -> None:
    """The night's HTML reports into ``folder`` (default: ``reports`` beside the warehouse)."""
    folder = Path(folder) if folder else n.settings.reports_beside(n.warehouse)
    write_night_reports(n.warehouse, n.lake_fs, Path(n.templates), folder, n.summary)


def site(n: Night, folder) -> None:
    """The clinic site into ``folder`` (None: ``site/`` beside the warehouse)."""
    write_night_site(n.warehouse, n.lake, Path(n.templates), folder, n.summary, workers=int(n.workers))
