"""The nightly job: inbox -> lake -> analysis -> warehouse, on Dask, as a Prefect flow or without one.

Public API
----------
- :func:`night` : the night's steps, with the Prefect task runner or without one
  (:class:`flows.runtime.DaskRunner`): what a local night runs.
- :data:`nightly_flow` : :func:`night` as the Prefect flow (``vtrainer serve`` runs it, and
  ``vtrainer nightly`` when ``PREFECT_API_URL`` is set).
- :func:`run_nightly` : run a night from plain Python: under the night lock
  (:mod:`flows.lock`), as the Prefect flow when an API is configured, else on Dask alone.
- :func:`prefect_api` : the Prefect API context manager (from :mod:`flows.runtime`).
- :class:`NightlySummary` : what one night did (printed at the end, returned by the flow).
- Tasks :func:`ingest_files`, :func:`analyse_one`, :func:`load_warehouse`: each a few
  lines around :mod:`pipeline.lake`, :mod:`pipeline.analysis` and :mod:`warehouse.loader`.
- Steps of the flow, plain functions testable without Prefect: :func:`hash_inbox` (with the
  inbox index),
  :func:`plan_ingest` (-> :class:`IngestPlan`), :func:`ingest_chunks`, :func:`tally_ingest`,
  :func:`plan_stale_errors`, :func:`plan_analysis`, :func:`tally_analysis`, :func:`plan_load`.
  What the lake and the warehouse hold comes from :mod:`flows.state`; the Prefect API and the
  Dask runners from :mod:`flows.runtime`.

Steps
-----
1. Discover ``<inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh`` (:mod:`flows.inbox`); a
   path that does not fit (a FIFO or device included) becomes an ingest error row, never a
   crash or a hang.
2. Hash every new or changed file (the session id is its content hash; a file whose size and
   modification time equal its entry in the lake's inbox index, :mod:`pipeline.inbox_index`,
   keeps the hash recorded there and is not read): files already in the lake, or
   already recorded as failed with the same bytes at the same path, are not parsed again;
   duplicates within the night are ingested once (first path in sorted order wins). A lake
   session whose file now sits elsewhere or has a new sidecar gets its current place and
   metadata (:func:`pipeline.lake.update_session`, the earlier ones kept in ``history/``).
3. Ingest the rest in parallel, a few files per task (:func:`pipeline.lake.ingest_file`:
   regular files only, size counted while reading, frame rate within the settings' range).
   Error records of paths that now ingest cleanly are removed.
4. The template library's content hash (``library_version``, from its files' bytes:
   :func:`pipeline.library.library_version`); the library is read and checked once in the
   flow process when a session is left to analyse at that version. The local cluster starts
   when the first task needs it: a night with nothing new starts no worker.
5. Analyse, one task per session, every session of the lake with neither results nor a
   recorded failure for this analysis version: read the motion from the lake, check its
   estimated memory against the budget, analyse under the time budget, write the results
   atomically. A session whose analysis fails gets an ``analysis_errors/`` row and fails alone
   (a worker that dies fails only its task); tasks return small summaries, never arrays.
6. Load the warehouse from this process only (one writer, one connection, one transaction per
   batch), waiting with a logged back-off while readers hold the file, for the sessions whose
   warehouse rows differ from the lake; then ingest and analysis errors.

Idempotent: a second run over the same inbox parses nothing, analyses nothing and leaves the
warehouse's contents unchanged. A run killed at any point (even ``kill -9``) leaves only
whole files behind (every writer renames into place) and an unchanged warehouse (the open
transaction is rolled back), so the next run finishes the work and ends equal to a clean run.
A second night on the same lake or warehouse exits at once (:mod:`flows.lock`).

The Dask cluster is a :class:`distributed.LocalCluster` of ``workers`` single-threaded worker
processes, or the scheduler at ``dask_address``. Workers need the lake and template paths
(shared storage when they run on other machines) and, for a Prefect flow, the Prefect API URL
(a real server for workers on other machines; see docs/operations.md).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

from flows.runtime import DaskRunner, prefect_api, quiet_defaults, step, task_runner

quiet_defaults()  # before prefect and distributed are imported (the environment wins when set)

from flows.inbox import InboxFile, discover, file_sha256  # noqa: E402
from flows.state import (  # noqa: E402
    analyses_in_lake,
    errors_in_lake,
    failures_in_lake,
    known_error,
    newest_analysis,
    results_in_lake,
    sessions_in_lake,
    warehouse_rows,
)
from pipeline.config import MODELS  # noqa: E402  (the analysis models --paper picks between)
from pipeline.errors import PipelineError  # noqa: E402
from pipeline.versions import analysis_version as stored_analysis_version  # noqa: E402

__all__ = [
    "MODELS",
    "AnalysisPlan",
    "IngestPlan",
    "NightError",
    "NightlySummary",
    "analyse_one",
    "hash_inbox",
    "ingest_chunks",
    "ingest_files",
    "load_targets",
    "load_warehouse",
    "night",
    "nightly_flow",  # noqa: F822  (made on first use: the module's __getattr__)
    "open_library",
    "plan_analysis",
    "plan_ingest",
    "plan_load",
    "plan_stale_errors",
    "prefect_api",
    "prune_superseded",
    "record_errors",
    "run_nightly",
    "every_input_failed",
    "summary_ok",
    "tally_analysis",
    "tally_ingest",
    "tally_plan",
    "tally_recognised",
    "write_night_reports",
    "write_night_site",
]

#: sessions per warehouse transaction
LOAD_BATCH = 500
#: seconds a worker stuck in compiled code past its time budget gets before it is restarted
HARD_TIMEOUT_GRACE_S = 60.0
#: test hook: when set to a folder, every analysis task writes ``<sid>.done`` there after its
#: results are in the lake and then sleeps, so a test can kill the run mid-analysis
_HANG_HOOK_ENV = "VTRAINER_TEST_HANG_AFTER_RESULTS"
#: test hook: a session id whose analysis task kills its worker process (as the out-of-memory
#: killer would), so a test can check that a dead worker fails that session alone
_DIE_HOOK_ENV = "VTRAINER_TEST_KILL_WORKER_FOR"


class NightError(PipelineError):
    """The night cannot go on (the lake cannot be written, the warehouse stayed busy, the
    cluster cannot be reached): the summary's ``fatal`` line, ``vtrainer nightly`` exit 1."""


# ---------------------------------------------------------------------------- summary


@dataclass
class NightlySummary:
    """What one night did. Times are wall-clock seconds in the flow process, except
    ``task_seconds`` (summed over the workers' tasks: where the time goes; ``ingest_cpu`` and
    ``analysis_cpu`` are the tasks' own CPU seconds, the rest wall seconds).
    ``inbox_hashing`` counts the inbox files read to hash them (``hashed``) and those whose
    hash came from the inbox index unchanged (``from_index``).

    ``analysis_failed`` counts tonight's failed analyses; ``analysis_errors_new`` those of
    them recorded in ``analysis_errors`` (retried only by a new analysis version or a larger
    budget), ``analysis_errors_known`` the sessions not tried again because their failure at
    this version is recorded. A night is ``ok`` when the library loaded, nothing stopped it
    (``fatal``) and every failure is recorded: a failure that is not (the lake could not be
    read) is tried again next night and makes the exit status 1."""

    files_seen: int = 0
    ingested_new: int = 0
    already_known: int = 0
    failed: int = 0
    failed_new: int = 0
    sessions_moved: int = 0
    errors_cleared: int = 0
    library_version: str | None = None
    analysis_version: str | None = None
    config_digest: str | None = None
    library_error: str | None = None
    analysed: int = 0
    analysis_failed: int = 0
    analysis_errors_new: int = 0
    analysis_errors_known: int = 0
    backlog_analysed: int = 0
    backlog_waiting: int = 0
    recognised: dict[str, int] = field(default_factory=dict)
    not_recognised: int = 0
    loaded_sessions: int = 0
    ingest_errors_in_warehouse: int | None = None
    analysis_errors_in_warehouse: int | None = None
    memory_budget_mb: int | None = None
    time_budget_s: float | None = None
    fatal: str | None = None
    prefect: bool = False
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)
    task_seconds: dict[str, float] = field(default_factory=dict)
    n_workers: int = 0
    inbox_hashing: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    analysed_sessions: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return summary_ok(asdict(self))

    def to_json(self) -> dict:
        return asdict(self)

    def format(self) -> str:
        rec = ", ".join(f"{k} {v}" for k, v in sorted(self.recognised.items())) or "none"
        failed = ""
        if self.analysis_failed:
            failed = f" ({self.analysis_failed} failed, {self.analysis_errors_new} recorded in analysis_errors)"
        lines = [
            "nightly summary",
            f"  files seen        {self.files_seen}",
            f"  ingested new      {self.ingested_new}",
            f"  already known     {self.already_known}" + (f" ({self.sessions_moved} moved or new metadata)" if self.sessions_moved else ""),
            f"  failed            {self.failed} ({self.failed_new} new tonight)"
            + (f", {self.errors_cleared} old error(s) cleared" if self.errors_cleared else ""),
            f"  library version   {self.library_version or 'NONE: ' + str(self.library_error)}",
            f"  analysis version  {self.analysis_version or '-'}",
            f"  analysed          {self.analysed}{failed}",
            f"  analysis errors   {self.analysis_errors_known} known, not tried again",
            f"  backlog           {self.backlog_analysed} re-analysed with this version, {self.backlog_waiting} wait for the next nights",
            f"  recognised        {sum(self.recognised.values())}: {rec}",
            f"  not recognised    {self.not_recognised}",
            f"  warehouse loaded  {self.loaded_sessions} sessions",
            f"  time taken        {self.seconds:.1f} s on {self.n_workers} worker(s) ("
            + ", ".join(f"{k} {v:.1f} s" for k, v in self.stage_seconds.items())
            + ")",
        ]
        if self.fatal:
            lines.insert(1, f"  STOPPED           {self.fatal}")
        elif (reason := every_input_failed(asdict(self))) is not None:
            lines.insert(1, f"  FAILED            {reason}")
        for p in self.problems[:20]:
            lines.append(f"  ! {p}")
        if len(self.problems) > 20:
            lines.append(f"  ! ... and {len(self.problems) - 20} more (see ingest_errors and analysis_errors)")
        return "\n".join(lines)


def summary_ok(summary: dict) -> bool:
    """Whether a night's summary (as the flow returns it) is a success: the library loaded,
    nothing stopped the night, every failed analysis is recorded, and not every input failed
    (:func:`every_input_failed`)."""
    return (
        summary.get("library_error") is None
        and summary.get("fatal") is None
        and summary.get("analysis_failed", 0) == summary.get("analysis_errors_new", 0)
        and every_input_failed(summary) is None
    )


def every_input_failed(summary: dict) -> str | None:
    """One line when the night had input and all of it failed, else None: every inbox file an
    ingest error (at least one file), or every analysis tried tonight failed (at least one).
    Recorded or not, such a night did nothing useful and exits non-zero, so the scheduler's
    alert fires (a relative inbox on another machine, a budget below every session)."""
    seen = summary.get("files_seen", 0)
    if seen and not summary.get("ingested_new", 0) and not summary.get("already_known", 0):
        return f"every input failed: all {seen} inbox file(s) are ingest errors (see ingest_errors)"
    analysed, failed = summary.get("analysed", 0), summary.get("analysis_failed", 0)
    if failed and not analysed:
        return f"every input failed: all {failed} analysis(es) tried tonight failed (see analysis_errors)"
    return None


# ------------------------------------------------------------------------------ tasks


def _say(text: str) -> None:
    print(text, flush=True)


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


class _BudgetExceeded(Exception):
    """An analysis would need more memory than its budget."""


def _record_failure(lake, session_id: str, version: str, model: str, kind: str, error: str,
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
                time_budget_s: float | None = None, hard_timeout: bool = False) -> dict:  # fmt: skip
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
    night).
    """
    from flows.runtime import TimeLimitExceeded, time_limit
    from pipeline.analysis import analyse_session, analysis_cost, stored_version
    from pipeline.config import AnalysisConfig
    from pipeline.lake import analysis_error_path, read_motion, remove_files, write_results

    modes = {"file_mode": file_mode, "dir_mode": dir_mode}
    t: dict[str, float] = {}
    version = cfg = None
    c0 = time.thread_time()  # this thread's CPU: the task's own work, not the worker's other threads
    try:
        t0 = time.perf_counter()
        cfg = AnalysisConfig.from_dict(config)
        library = _library(templates, library_version, cfg.templates)
        version = stored_version(library, cfg)
        t1 = time.perf_counter()
        motion = read_motion(lake, session_id)
        t2 = time.perf_counter()
        if os.environ.get(_DIE_HOOK_ENV) == session_id:
            os._exit(137)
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
            recorded, error = _record_failure(lake, session_id, version, cfg.model, kind, error,
                                              memory_budget_mb, time_budget_s, modes)  # fmt: skip
        return {"session_id": session_id, "error": error, "kind": kind, "recorded": recorded, "seconds": t}
    hook = os.environ.get(_HANG_HOOK_ENV)
    if hook:
        Path(hook, f"{session_id}.done").write_text(str(os.getpid()))
        time.sleep(600)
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
    from warehouse.loader import (
        COMPACT_FREE_SHARE,
        compact_warehouse,
        free_share,
        load_analysis_errors,
        load_batch,
        load_errors,
        set_current_analysis,
        writer,
    )

    def set_aside(moved):
        _say(f"nightly: the warehouse was made by an older release; kept it as {moved} and rebuild it from the lake")

    analysed = 0
    kept: list[str] = []
    version = analysis_version or "none"
    n_errors = n_failed = 0
    lake_there = LakeFS(lake).is_dir()
    with writer(warehouse, mode=file_mode, dir_mode=dir_mode, wait_s=wait_s,
                log=lambda m: _say(f"nightly: {m}"), outdated=set_aside) as con:  # fmt: skip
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
                                  log=lambda m: _say(f"nightly: {m}")) if compact else None  # fmt: skip
    if compacted:
        _say(f"nightly: warehouse compacted from {compacted[0] / 2**20:.1f} MiB to {compacted[1] / 2**20:.1f} MiB")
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


# ------------------------------------------------------------------------------ steps
#
# The flow is these steps in order. The plan_* and tally_* steps are pure functions of their
# arguments (the lake's and warehouse's answers come in as values or lookups), so they are
# unit-tested without Prefect; the _run_* steps are the few lines that submit tasks to Dask.


@dataclass
class IngestPlan:
    """What the night does with the inbox before anything is parsed (see :func:`plan_ingest`).

    Attributes
    ----------
    to_ingest : list of dict
        ``{"path": str, "meta": dict}`` per file to parse tonight (:func:`ingest_files` items).
    new_errors : list of (str, str)
        ``(source_path, error)`` of files that do not fit the inbox layout and whose error
        ``errors/`` does not hold yet: recorded by :func:`record_errors`.
    already_known : int
        files whose bytes the lake holds already, or that repeat a file seen earlier tonight.
    failed : int
        files refused tonight: layout problems, and failures recorded before with the same
        bytes at the same path.
    problems : list of str
        one line per refused file (and per errors file that cannot be read), in inbox order.
    to_update : list of (str, str, dict)
        ``(session_id, source_path, meta)`` of lake sessions whose file now sits at another
        place or has other metadata (a sidecar added or changed):
        :func:`pipeline.lake.update_session`.
    ok_paths : set of str
        files that fit the layout and whose bytes the lake holds (their stale errors go).
    """

    to_ingest: list[dict] = field(default_factory=list)
    new_errors: list[tuple[str, str]] = field(default_factory=list)
    already_known: int = 0
    failed: int = 0
    problems: list[str] = field(default_factory=list)
    to_update: list[tuple[str, str, dict]] = field(default_factory=list)
    ok_paths: set[str] = field(default_factory=set)


def hash_inbox(found: list[InboxFile], *, max_bytes: int | None = None, index: dict | None = None,
               stats: Counter | None = None) -> dict[str, str | None]:  # fmt: skip
    """``{path: sha256}`` of every inbox file (the session id is the hash's first 16 digits);
    None for one that cannot be read as a regular file (its ingest records why). Files outside
    the layout are hashed too, so their error rows name their bytes, but never through a
    symbolic link; at most ``max_bytes`` are read of any file.

    With ``index`` (``{path: IndexEntry}``, :mod:`pipeline.inbox_index`), a regular file whose
    size and modification time equal its entry keeps the entry's hash without being read; the
    others are hashed and ``index`` is updated in place (entries of files no longer found are
    dropped). ``stats`` counts ``hashed`` and ``from_index`` files."""
    from pipeline.inbox_index import RACY_NS, IndexEntry

    stats = stats if stats is not None else Counter()
    hashes: dict[str, str | None] = {}
    for f in found:
        if not f.ok and f.path.is_symlink():
            continue
        src = str(f.path)
        before = _regular_stat(f.path) if index is not None else None
        if before is not None:
            entry = index.get(src)
            if entry is not None and (entry.size, entry.mtime_ns) == before:
                hashes[src] = entry.sha256
                stats["from_index"] += 1
                continue
        stats["hashed"] += 1
        try:
            hashes[src] = file_sha256(f.path, max_bytes=max_bytes)
        except (OSError, PipelineError):
            hashes[src] = None
        if index is not None:
            # kept only when the file did not change while it was read, and not in the last tick
            if hashes[src] is not None and before is not None and _regular_stat(f.path) == before \
                    and before[1] < time.time_ns() - RACY_NS:  # fmt: skip
                index[src] = IndexEntry(before[0], before[1], hashes[src])
            else:
                index.pop(src, None)
    if index is not None:
        for gone in set(index) - set(hashes):
            del index[gone]
    return hashes


def _regular_stat(path: Path) -> tuple[int, int] | None:
    """``(size, mtime_ns)`` of a regular file (never through a symbolic link), else None."""
    import stat as _stat

    try:
        st = os.lstat(path)
    except OSError:
        return None
    return (st.st_size, st.st_mtime_ns) if _stat.S_ISREG(st.st_mode) else None


def _meta_differs(row: dict, src: str, meta: dict) -> bool:
    from pipeline.lake import META_COLUMNS

    return row.get("source_path") != src or any(row.get(k) != meta.get(k) for k in META_COLUMNS)


def plan_ingest(found: list[InboxFile], hashes: dict[str, str | None], *, in_lake, known_error,
                lake_rows: dict[str, dict] | None = None) -> IngestPlan:  # fmt: skip
    """Which inbox files to ingest tonight, and which lake sessions moved; nothing is read or
    written here.

    Parameters
    ----------
    found : list of InboxFile
        :func:`flows.inbox.discover`'s answer, sorted by path.
    hashes : dict
        :func:`hash_inbox`'s answer.
    in_lake : callable
        ``in_lake(session_id) -> bool``: whether the lake holds that session.
    known_error : callable
        ``known_error(source_path, sha256 or None) -> str or None``: the error ``errors/``
        records for that path and those bytes (:func:`flows.state.known_error`). One that
        raises a :class:`~pipeline.errors.PipelineError` (an unreadable errors file) adds its
        message to the problems and counts as "not recorded": the file is handled as new.
    lake_rows : dict, optional
        ``{session_id: {"source_path", "patient_id", ...}}`` of the lake
        (:func:`flows.state.sessions_in_lake`): a known session whose file's current place or
        metadata differs is planned for an update. The current place of bytes found at
        several paths is the lake's own ``source_path`` when it is one of them, else the first
        in sorted order.

    Returns
    -------
    IngestPlan
        A file that does not fit the layout is failed (its error recorded unless it is known
        already); an unreadable file is ingested (``ingest_file`` records the error); bytes the
        lake holds, or seen earlier tonight, are already known (first path in sorted order
        wins); a failure recorded with the same bytes at the same path is failed again without
        parsing; the rest is ingested.
    """
    plan = IngestPlan()
    seen: set[str] = set()
    places: dict[str, list[InboxFile]] = {}  # lake session id -> its files tonight, sorted

    def recorded(src: str, sha: str | None) -> str | None:
        try:
            return known_error(src, sha)
        except PipelineError as exc:  # e.g. an unreadable errors file: say so, treat as unknown
            plan.problems.append(str(exc))
            return None

    for f in found:
        src = str(f.path)
        if not f.ok:
            plan.failed += 1
            plan.problems.append(f.error)
            if recorded(src, None) != f.error:
                plan.new_errors.append((src, f.error))
            continue
        sha = hashes.get(src)
        if sha is None:
            plan.to_ingest.append({"path": src, "meta": f.meta})
            continue
        if sha in seen or in_lake(sha[:16]):
            plan.already_known += 1
            if sha not in seen or sha[:16] in places:
                plan.ok_paths.add(src)
                places.setdefault(sha[:16], []).append(f)
            seen.add(sha)
            continue
        seen.add(sha)
        known = recorded(src, sha)
        if known is not None:
            plan.failed += 1
            plan.problems.append(f"{known} (known)")
            continue
        plan.to_ingest.append({"path": src, "meta": f.meta})
    for sid, files in places.items():
        row = (lake_rows or {}).get(sid)
        if row is None:
            continue
        here = next((f for f in files if str(f.path) == row.get("source_path")), files[0])
        if _meta_differs(row, str(here.path), here.meta):
            plan.to_update.append((sid, str(here.path), here.meta))
    return plan


def record_errors(lake, errors: list[tuple[str, str]], *, file_mode: int, dir_mode: int, hashes=None) -> None:
    """Write one ``errors/`` row per ``(source_path, error)`` (:func:`pipeline.lake.write_error`),
    keyed by the path (a layout error is about the place), with the file's hash when known."""
    from pipeline.lake import write_error

    for src, error in errors:
        write_error(lake, src, error, sha256=(hashes or {}).get(src), by_path=True, file_mode=file_mode, dir_mode=dir_mode)


def plan_stale_errors(rows: list[dict], ok_paths: set[str], lake_shas: set[str], inbox_paths: set[str]) -> list:
    """The ``errors/`` files to remove: those of a path that now ingests cleanly (its bytes are
    in the lake), and those whose bytes are in the lake while their path is no longer in the
    inbox (a misfiled recording moved to its place). ``rows``: :func:`flows.state.errors_in_lake`."""
    out = []
    for r in rows:
        sha = r.get("sha256")
        if r["source_path"] in ok_paths or (sha and sha[:16] in lake_shas and r["source_path"] not in inbox_paths):
            out.append(r["file"])
    return out


def tally_plan(summary: NightlySummary, plan: IngestPlan) -> None:
    """Count an :class:`IngestPlan` into the summary (its new errors are recorded tonight)."""
    summary.failed += plan.failed
    summary.failed_new += len(plan.new_errors)
    summary.already_known += plan.already_known
    summary.problems.extend(plan.problems)


def ingest_chunks(items: list[dict], n_workers: int) -> list[list[dict]]:
    """``items`` split into consecutive chunks, about four per worker: one ingest task each."""
    if not items:
        return []
    n_chunks = min(len(items), max(1, n_workers) * 4)
    size = math.ceil(len(items) / n_chunks)
    return [items[i : i + size] for i in range(0, len(items), size)]


def tally_ingest(summary: NightlySummary, results: list[dict], tasks: Counter, ok_paths: set | None = None) -> None:
    """Count one :func:`ingest_files` task's results into the summary and the task seconds
    (and the paths that ingested cleanly into ``ok_paths``)."""
    for r in results:
        tasks["ingest"] += r["seconds"]
        tasks["ingest_cpu"] += r.get("cpu", 0.0)
        if r["status"] == "ok":
            if ok_paths is not None:
                ok_paths.add(r["path"])
            if r["new"]:
                summary.ingested_new += 1
            else:
                summary.already_known += 1
        else:
            summary.failed += 1
            summary.failed_new += 1
            summary.problems.append(r["error"])


def _run_ingest(runner, plan: IngestPlan, params: dict, summary: NightlySummary, tasks: Counter) -> None:
    """Ingest ``plan.to_ingest`` in parallel, a few files per task. A task whose worker dies
    fails its files tonight (named in the problems); one that cannot write the lake stops the
    night (:class:`NightError`)."""
    futures = {
        runner.submit(ingest_files, {"items": chunk, **params}): chunk
        for chunk in ingest_chunks(plan.to_ingest, summary.n_workers)
    }
    for fut in runner.as_completed(list(futures)):
        try:
            results = fut.result()
        except OSError as exc:
            raise NightError(f"the lake {params['lake']} cannot be written: {exc.strerror or exc} "
                             f"({getattr(exc, 'filename', None) or type(exc).__name__})") from None  # fmt: skip
        except Exception as exc:  # the worker died (KilledWorker) or was lost: these files, tonight
            for item in futures[fut]:
                summary.failed += 1
                summary.problems.append(f"{item['path']}: not ingested tonight, its task failed: {type(exc).__name__}: {exc}")
            continue
        tally_ingest(summary, results, tasks, plan.ok_paths)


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


def _retry(failure: dict, memory_budget_mb, time_budget_s) -> bool:
    """Whether a recorded failure is worth trying again with tonight's budgets: one that ran
    out of memory or time (or died) under a smaller budget than tonight's."""
    kind = failure.get("kind")

    def grew(old, new) -> bool:
        return new is None and old is not None or (old is not None and new is not None and new > old)

    if kind in ("memory", "worker"):
        return grew(failure.get("memory_budget_mb"), memory_budget_mb)
    if kind == "time":
        return grew(failure.get("time_budget_s"), time_budget_s)
    return False


@dataclass
class AnalysisPlan:
    """What the night analyses (see :func:`plan_analysis`).

    Attributes
    ----------
    new : list of str
        sessions with no complete analysis at any version: all analysed tonight, first.
    backlog : list of str
        tonight's share of the sessions analysed only at another version (a new template,
        setting or analysis code since), newest recording first; each keeps its stored results
        until the new ones replace them.
    waiting : int
        backlog sessions left for the next nights.
    known_failures : int
        sessions not tried again: their failure at tonight's version is recorded.
    """

    new: list[str] = field(default_factory=list)
    backlog: list[str] = field(default_factory=list)
    waiting: int = 0
    known_failures: int = 0


def plan_analysis(sessions: list[str], done, older: dict[str, list[str]] | None = None,
                  failed: dict[str, dict] | None = None, *, recorded_on: dict | None = None,
                  backlog_budget: int | None = None, memory_budget_mb=None, time_budget_s=None) -> AnalysisPlan:  # fmt: skip
    """Which sessions to analyse tonight, and in which order.

    Parameters
    ----------
    sessions : list of str
        every session of the lake.
    done : collection of str
        sessions with a complete analysis at tonight's version (:func:`flows.state.results_in_lake`).
    older : dict, optional
        ``{session_id: [analysis_version, ...]}`` of complete analyses at other versions
        (:func:`flows.state.analyses_in_lake`): such a session is in the backlog.
    failed : dict, optional
        ``{session_id: row}`` of failures recorded at tonight's version
        (:func:`flows.state.failures_in_lake`): not tried again unless tonight's (larger)
        budgets lift the one it failed under.
    recorded_on : dict, optional
        ``{session_id: date or None}``: the backlog is taken newest recording first (then by
        session id, descending).
    backlog_budget : int, optional
        at most this many backlog sessions tonight (None: all of them).
    """
    done, older, failed, recorded_on = set(done), older or {}, failed or {}, recorded_on or {}
    plan = AnalysisPlan()
    backlog = []
    for s in sessions:
        if s in done:
            continue
        if s in failed and not _retry(failed[s], memory_budget_mb, time_budget_s):
            plan.known_failures += 1
        elif s in older:
            backlog.append(s)
        else:
            plan.new.append(s)
    backlog.sort(key=lambda s: (recorded_on.get(s) is not None, recorded_on.get(s) or 0, s), reverse=True)
    n = len(backlog) if backlog_budget is None else max(0, int(backlog_budget))
    plan.backlog, plan.waiting = backlog[:n], max(0, len(backlog) - n)
    return plan


def tally_analysis(summary: NightlySummary, result: dict, done: set[str], tasks: Counter, *, backlog: bool = False) -> None:
    """Count one :func:`analyse_one` result into the summary, the task seconds and ``done`` (a
    ``backlog`` session: one analysed before at another version)."""
    for name, sec in result["seconds"].items():
        tasks[name] += sec
    if result["error"]:
        summary.analysis_failed += 1
        if result.get("recorded"):
            summary.analysis_errors_new += 1
            summary.problems.append(f"session {result['session_id']}: analysis failed ({result['kind']}, "
                                    f"recorded in analysis_errors): {result['error']}")  # fmt: skip
        else:
            summary.problems.append(f"session {result['session_id']}: analysis failed: {result['error']}")
    else:
        summary.analysed += 1
        summary.backlog_analysed += int(backlog)
        done.add(result["session_id"])
        summary.analysed_sessions.append({"session_id": result["session_id"], "exercise": result["exercise"]})


def _progress_every(n: int) -> int:
    return max(1, min(50, math.ceil(n / 10)))


def _submit_analysis(runner, sessions: list[str], params: dict) -> dict:
    """One :func:`analyse_one` task per session, submitted in order (Dask runs earlier
    submissions first): ``{future: session_id}``."""
    return {runner.submit(analyse_one, {"session_id": s, **params}): s for s in sessions}


class _Progress:
    """A progress line now and then over the night's analyses (rates from the stage's start)."""

    def __init__(self, total: int, t0: float):
        self.total, self.t0, self.k, self.every = total, t0, 0, _progress_every(total)

    def step(self) -> None:
        self.k += 1
        if self.k % self.every == 0 or self.k == self.total:
            el = time.perf_counter() - self.t0
            rate = self.k / el * 60 if el > 0 else float("nan")
            eta = (self.total - self.k) / (self.k / el) if el > 0 else 0.0
            _say(f"nightly: analysed {self.k}/{self.total} ({rate:.1f} sessions/min, about {eta:.0f} s left)")


def _collect_analysis(runner, futures: dict, params: dict, summary: NightlySummary, done: set[str], tasks: Counter,
                      progress: _Progress, version: str, model: str, *, backlog: bool = False) -> None:  # fmt: skip
    """Wait for ``futures`` (:func:`_submit_analysis`) and count each result. A task whose
    worker died (out of memory, a hard time limit: Dask's ``KilledWorker``) fails its session
    alone, recorded as ``worker``."""
    for fut in runner.as_completed(list(futures)):
        try:
            result = fut.result()
        except Exception as exc:  # the task never returned: its worker died or was lost
            sid = futures[fut]
            error = f"its worker process died ({type(exc).__name__}: {' '.join(str(exc).split())[:300]})"
            recorded, error = _record_failure(params["lake"], sid, version, model, "worker", error,
                                              params.get("memory_budget_mb"), params.get("time_budget_s"),
                                              {"file_mode": params["file_mode"], "dir_mode": params["dir_mode"]})  # fmt: skip
            result = {"session_id": sid, "error": error, "kind": "worker", "recorded": recorded, "seconds": {}}
        tally_analysis(summary, result, done, tasks, backlog=backlog)
        progress.step()


def plan_load(sessions: list[str], state: dict | None, targets: dict[str, str], changed=()) -> list[str]:
    """The sessions whose warehouse rows differ from the lake: every session when the warehouse
    cannot be asked (``state`` None), else new sessions, those whose warehouse analysis is not
    their ``targets`` version (``{session_id: analysis_version}``: tonight's for those analysed
    at it, else the version of the analysis the lake holds), and those whose place or metadata
    ``changed`` tonight."""
    if state is None:
        return list(sessions)
    changed = set(changed)
    return [s for s in sessions if s not in state or s in changed or (s in targets and state[s][0] != targets[s])]


def load_targets(version: str | None, done, older: dict[str, list[str]], newest) -> dict[str, str]:
    """``{session_id: analysis_version}`` the warehouse should hold: ``version`` for the sessions
    analysed at it (``done``), else the newest of their other analyses (``newest(session_id,
    versions)``: :func:`flows.state.newest_analysis`; a session has one once the night has run
    under this release, the lake keeping only the warehouse's)."""
    targets = {s: newest(s, vs) for s, vs in older.items() if s not in done and vs}
    targets.update({s: version for s in done} if version else {})
    return targets


def tally_recognised(summary: NightlySummary) -> None:
    """The recognitions of tonight's analyses, by exercise."""
    rec = Counter(a["exercise"] for a in summary.analysed_sessions if a["exercise"])
    summary.recognised = dict(sorted(rec.items()))
    summary.not_recognised = sum(1 for a in summary.analysed_sessions if not a["exercise"])


def write_night_reports(warehouse: Path, lake, templates: Path, folder: Path, summary: NightlySummary) -> None:
    """Progress reports of every patient (``patient-<id>.html``, as ``vtrainer report
    --patient`` names them) and session reports of tonight's analyses; a failure becomes a
    problem line of the summary."""
    try:
        n = _write_reports(warehouse, folder)
        m = _write_session_reports(warehouse, lake, templates, folder, [a["session_id"] for a in summary.analysed_sessions])
        _say(f"nightly: wrote {n} progress report(s) and {m} session report(s) to {folder}")
    except Exception as exc:
        # Deliberately broad: the reports come after the warehouse is loaded and committed; a
        # report that cannot be drawn (a figure, a query, a full disk) must not turn a
        # finished night into a crash. It is reported as a problem of the night instead.
        summary.problems.append(f"reports not written: {type(exc).__name__}: {exc}")


async def _flush_prefect_services() -> bool:
    """On a worker: send its queued Prefect events and run logs, then stop those services (the
    next task starts new ones); False when the worker never ran a Prefect task."""
    if "prefect.events.worker" not in sys.modules:
        return False
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    await APILogWorker.drain_all(timeout=10, at_exit=False)
    await EventsWorker.drain_all(timeout=10, at_exit=False)
    return True


def _flush_worker_prefect(runner) -> None:
    """After a Prefect night's tasks: every worker sends what it holds to tonight's API and
    drops its events and log services. Prefect keeps one of each per process, bound to the API
    of the night that first used it; long-lived workers (``--dask-address``) sent every later
    night's task runs to the first night's (temporary) API, and they were lost."""
    try:
        runner.client.run(_flush_prefect_services)
    except Exception as exc:  # best effort (Prefect internals, a worker gone): results are written
        _say(f"nightly: the workers' Prefect events were not flushed ({type(exc).__name__}: {exc})")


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


def write_night_site(warehouse: Path, lake: str, templates: Path, folder, summary: NightlySummary,
                     workers: int = 1) -> None:  # fmt: skip
    """(Re)write the clinic site (:func:`flows.site.build_site`) into ``folder`` (None: ``site/``
    beside the warehouse) after the load; a failure becomes a problem line of the summary."""
    from flows.settings import get_settings
    from flows.site import build_site

    settings = get_settings()
    try:
        r = build_site(warehouse, folder, lake=lake, templates=templates, workers=workers,
                       file_mode=settings.file_mode, dir_mode=settings.dir_mode, say=_say)  # fmt: skip
        _say(f"nightly: clinic site {r.index}: {r.format()}")
        if r.placeholders:
            summary.problems.append(f"site: {len(r.placeholders)} session(s) without a report, e.g. "
                                    f"{min(r.placeholders)}: {r.placeholders[min(r.placeholders)]}")  # fmt: skip
    except Exception as exc:
        # Deliberately broad, as for the reports: the site comes after the warehouse is loaded
        # and committed; a page that cannot be written must not turn a finished night into a
        # crash. It is reported as a problem of the night instead.
        summary.problems.append(f"site not written: {type(exc).__name__}: {exc}")


# ------------------------------------------------------------------------------- the night


def night(
    inbox: str,
    templates: str,
    lake: str,
    warehouse: str,
    *,
    workers: int = 2,
    dask_address: str | None = None,
    reports: bool = False,
    model: str = "default",
    reports_dir: str | None = None,
    config: str | None = None,
    prefect: bool = True,
    site: bool = False,
    site_dir: str | None = None,
    backlog: int | None = None,
) -> dict:
    """One night: ingest the inbox, analyse what is new, load the warehouse; the summary dict.

    As :data:`nightly_flow` (``prefect=True``: tasks run as Prefect task runs on the
    :func:`flows.runtime.task_runner`) or as a local night without an API (``prefect=False``:
    the tasks' plain functions on :class:`flows.runtime.DaskRunner`). Holds the night lock
    (:mod:`flows.lock`) throughout. A problem that stops the night (another night holds the
    lock, the lake cannot be written, the warehouse stayed busy, the cluster cannot be reached)
    ends it with ``fatal`` set in the summary, never with a traceback.

    Parameters
    ----------
    inbox, templates, lake, warehouse : str
        paths (see :mod:`flows.settings`); ``lake`` may also be an fsspec URL
        (``s3://bucket/lake``, ``file:///srv/lake``; see :mod:`pipeline.storage`).
    workers : int
        worker processes of the local Dask cluster (ignored with ``dask_address``).
    dask_address : str, optional
        ``tcp://host:port`` of a running Dask scheduler to use instead.
    reports : bool
        also write one HTML progress report per patient and one session report per session
        analysed tonight into ``reports_dir`` (default: ``reports`` beside the warehouse; a
        session report re-runs its analysis with the matrices and draws seven figures: a few
        seconds each).
    model : {"default", "paper"}
        the analysis model whose settings a ``config`` file overrides.
    config : str, optional
        a TOML file of :class:`~pipeline.config.AnalysisConfig` settings
        (:func:`pipeline.config.load_config`). A session is analysed again exactly when its
        stored analysis version (template library, these settings, the analysis code) differs
        from tonight's.
    prefect : bool
        run the tasks as Prefect task runs (a Prefect API must exist) or on Dask alone.
    site : bool
        (re)write the clinic site into ``site_dir`` (default: ``site/`` beside the warehouse)
        after the load: only pages whose content changed, and session reports of sessions whose
        rows changed (:func:`flows.site.build_site`). Off for a plain call; ``vtrainer nightly``,
        ``serve`` and ``demo`` turn it on unless ``--no-site`` or ``VTRAINER_NIGHTLY_SITE=0``.
    backlog : int, optional
        at most this many sessions analysed before at another version (a changed template,
        setting or analysis code) are re-analysed tonight, newest first, after the new ones;
        the rest keep their results and wait (default: ``VTRAINER_BACKLOG_PER_NIGHT``).
    """
    from flows.lock import night_lock
    from flows.settings import get_settings
    from pipeline.config import load_config
    from pipeline.errors import ParameterError
    from pipeline.storage import LakeFS

    if model not in MODELS:
        raise ParameterError(f"model={model!r}, must be one of {sorted(MODELS)}")
    cfg = load_config(config, model=model)
    settings = get_settings()
    summary = NightlySummary(prefect=prefect)
    t_start = time.perf_counter()
    # every path absolute against the caller's working directory before it reaches a worker
    # (a `dask worker` elsewhere has its own); the lake's fsspec URL stays as it is
    inbox, templates, warehouse = (os.path.abspath(os.fspath(p)) for p in (inbox, templates, warehouse))
    lake_p = LakeFS(lake)  # a path or an fsspec URL, resolved once; tasks get the string
    if lake_p.local:
        lake_p = LakeFS(os.path.abspath(lake_p.root))
    lake = str(lake_p.root) if lake_p.local else lake
    try:
        # every write of the night under its lock, the reports and the site included: a second
        # night (a scheduled one, `vtrainer serve`) never writes the same files at the same time
        with night_lock(warehouse, lake_p, wait_s=settings.lock_wait_s, file_mode=settings.file_mode,
                        dir_mode=settings.dir_mode, log=_say):  # fmt: skip
            try:
                _night(Path(inbox), templates, lake_p, lake, Path(warehouse), cfg, settings, summary,
                       workers=workers, dask_address=dask_address, prefect=prefect,
                       backlog=settings.backlog_per_night if backlog is None else int(backlog))  # fmt: skip
            finally:
                tally_recognised(summary)
            if reports:
                t0 = time.perf_counter()
                folder = Path(reports_dir) if reports_dir else settings.reports_beside(warehouse)
                write_night_reports(Path(warehouse), lake_p, Path(templates), folder, summary)
                summary.stage_seconds["reports"] = time.perf_counter() - t0
            if site:
                t0 = time.perf_counter()
                write_night_site(Path(warehouse), lake, Path(templates), site_dir, summary, workers=int(workers))
                summary.stage_seconds["site"] = time.perf_counter() - t0
    except PipelineError as exc:  # another night holds the lock (a scheduled run), or one stopped this one
        summary.fatal = str(exc)
    summary.seconds = time.perf_counter() - t_start
    _say(summary.format())
    return summary.to_json()


def _read_inbox_index(lake_p, summary: NightlySummary):
    """``(index, its file)`` of a local lake (:mod:`pipeline.inbox_index`); ``({}, file)`` when
    it cannot be read (a problem line; every file is hashed and the index rewritten); ``(None,
    None)`` for a lake that is not local (every file hashed, as before)."""
    from pipeline.inbox_index import index_path, read_index

    if not lake_p.local:
        return None, None
    path = index_path(lake_p.root)
    try:
        return read_index(path), path
    except PipelineError as exc:
        summary.problems.append(str(exc))
        return {}, path


def _night(inbox_p: Path, templates: str, lake_p, lake: str, wh_p: Path, cfg, settings, summary: NightlySummary,
           *, workers: int, dask_address: str | None, prefect: bool, backlog: int) -> None:  # fmt: skip
    """The steps of :func:`night`, filling ``summary``; raises :class:`PipelineError` to stop."""
    from pipeline.inbox_index import write_index
    from pipeline.lake import list_sessions, remove_files, session_exists, update_session

    fmode, dmode = settings.file_mode, settings.dir_mode
    modes = {"file_mode": fmode, "dir_mode": dmode}
    model = cfg.model
    stage = summary.stage_seconds
    tasks = Counter()

    # 1-2. discover and hash, then plan the ingest and the metadata updates
    t0 = time.perf_counter()
    found = discover(inbox_p)
    summary.files_seen = len(found)
    index, index_file = _read_inbox_index(lake_p, summary)
    hashing = Counter()
    hashes = hash_inbox(found, max_bytes=settings.max_bytes, index=index, stats=hashing)
    summary.inbox_hashing = {"hashed": hashing["hashed"], "from_index": hashing["from_index"]}
    lake_rows = sessions_in_lake(lake_p)  # where each session was seen; its recording date
    ingest_plan = plan_ingest(found, hashes, in_lake=partial(session_exists, lake_p),
                              known_error=partial(known_error, lake_p), lake_rows=lake_rows)  # fmt: skip
    try:
        if index_file is not None:
            write_index(index_file, index, **modes)
        record_errors(lake_p, ingest_plan.new_errors, hashes=hashes, **modes)
        for sid, src, meta in ingest_plan.to_update:
            change = update_session(lake_p, sid, source_path=src, meta=meta, **modes)
            if change:
                summary.sessions_moved += 1
                _say(f"nightly: session {sid} {'moved to' if change == 'moved' else 'has new metadata at'} {src}")
    except OSError as exc:
        raise NightError(f"the lake {lake} cannot be written: {exc.strerror or exc} ({exc.filename or ''})") from None
    tally_plan(summary, ingest_plan)
    stage["discover"] = time.perf_counter() - t0
    _say(f"nightly: {len(found)} files in {inbox_p}, {len(ingest_plan.to_ingest)} to ingest")

    if prefect:
        runner_cm = task_runner(workers, dask_address, connect_timeout_s=settings.dask_connect_timeout_s)
    else:
        runner_cm = DaskRunner(workers, dask_address, connect_timeout_s=settings.dask_connect_timeout_s)
    with runner_cm as runner:
        summary.n_workers = len(runner.client.nthreads()) if dask_address else int(workers)
        summary.time_budget_s = settings.analysis_timeout_s

        # 3. ingest in parallel, a few files per task; then drop the errors that went stale
        t0 = time.perf_counter()
        _run_ingest(runner, ingest_plan, {"lake": lake, "max_bytes": settings.max_bytes,
                                   "fps_range": settings.fps_range, **modes}, summary, tasks)  # fmt: skip
        sessions = list_sessions(lake_p)
        stale = plan_stale_errors(errors_in_lake(lake_p), ingest_plan.ok_paths, set(sessions), {str(f.path) for f in found})
        summary.errors_cleared = remove_files(lake_p, stale)
        stage["ingest"] = time.perf_counter() - t0

        # 4. the library, once: its version from the files' bytes; read and checked in full
        #    only when a session is left to analyse at that version (or the bytes cannot tell)
        t0 = time.perf_counter()
        try:
            from pipeline.templates import library_version

            library_id = library_version(templates)
        except (PipelineError, OSError):
            library_id = None  # the full read below says what is wrong
        version = stored_analysis_version(library_id, cfg) if library_id else None
        done = set(results_in_lake(lake_p, version)) if version else set()
        if version is None or any(s not in done for s in sessions):
            library = open_library(templates, summary, cfg.templates)
            if (library.version if library is not None else None) != library_id:  # changed meanwhile
                library_id = library.version if library is not None else None
                version = stored_analysis_version(library_id, cfg) if library_id else None
                done = set(results_in_lake(lake_p, version)) if version else set()
        else:
            summary.library_version = library_id
        older = analyses_in_lake(lake_p, exclude=version)  # every analysis at another version
        stage["library"] = time.perf_counter() - t0

        # 5. analyse: tonight's new sessions first, then a share of the backlog (sessions whose
        #    stored analysis is another version), newest first; each submitted in that order
        t0 = time.perf_counter()
        plan = AnalysisPlan()
        params: dict = {}
        if version is not None:
            summary.analysis_version = version
            summary.config_digest = cfg.digest()
            failed = failures_in_lake(lake_p, version)
            if any(s not in done for s in sessions):  # asks the cluster: started if local
                summary.memory_budget_mb = _memory_budget(runner, settings.analysis_memory_mb)
            budgets = {"memory_budget_mb": summary.memory_budget_mb, "time_budget_s": summary.time_budget_s}
            recorded_on = {s: row.get("recorded_on") for s, row in lake_rows.items()}  # backlog sessions are not new
            plan = plan_analysis(sessions, done, older, failed, recorded_on=recorded_on,
                                 backlog_budget=backlog, **budgets)  # fmt: skip
            summary.analysis_errors_known = plan.known_failures
            summary.backlog_waiting = plan.waiting
            if plan.new or plan.backlog:
                _say(f"nightly: analysing {len(plan.new)} new session(s) and {len(plan.backlog)} of the re-analysis "
                     f"backlog ({plan.waiting} wait for the next nights) with analysis version {version} "
                     f"on {summary.n_workers} worker(s)")  # fmt: skip
            params = {"lake": lake, "templates": str(templates), "library_version": library_id,
                      "config": cfg.to_dict(), **modes, **budgets, "hard_timeout": not dask_address}  # fmt: skip
        new = _submit_analysis(runner, plan.new, params)
        later = _submit_analysis(runner, plan.backlog, params)
        progress = _Progress(len(new) + len(later), t0)
        _collect_analysis(runner, new, params, summary, done, tasks, progress, version, model)
        stage["analyse"] = time.perf_counter() - t0

        # 6. one writer: load what differs from the lake (tonight's new sessions while the
        #    backlog is analysed), then the backlog's; the lake keeps the analyses it holds
        def load() -> None:
            t0 = time.perf_counter()
            step = load_warehouse.task if prefect else load_warehouse.fn
            targets = load_targets(version, done, older, partial(newest_analysis, lake_p))
            result = step(str(wh_p), lake, sessions, version, fmode, dmode, settings.warehouse_wait_s,
                          targets, [u[0] for u in ingest_plan.to_update], model)  # fmt: skip
            summary.loaded_sessions += result["sessions"]
            summary.ingest_errors_in_warehouse = result["n_errors"]
            summary.analysis_errors_in_warehouse = result["n_analysis_errors"]
            try:
                prune_superseded(lake_p, result["current"], older)
            except OSError as exc:  # kept: the next night removes them
                summary.problems.append(f"older analyses not removed from the lake: {exc}")
            stage["load"] = stage.get("load", 0.0) + time.perf_counter() - t0

        load()
        if later:
            t0 = time.perf_counter()
            _collect_analysis(runner, later, params, summary, done, tasks, progress, version, model, backlog=True)
            stage["analyse"] += time.perf_counter() - t0
            load()
        if prefect:
            _flush_worker_prefect(runner)
    summary.task_seconds = dict(sorted(tasks.items()))


#: The Prefect flow (``vtrainer serve`` runs it, and ``vtrainer nightly`` with an API): :func:`night`
#: itself, so the flow's parameters are the night's, with ``prefect=True``.
_FLOW = []


def __getattr__(name: str):
    """``nightly_flow``, made (and prefect imported) when first asked for: a night without an
    API, and its workers, never import prefect."""
    if name == "nightly_flow":
        if not _FLOW:
            from prefect import flow

            _FLOW.append(flow(name="vtrainer-nightly", log_prints=False, validate_parameters=True)(night))
        return _FLOW[0]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _write_session_reports(warehouse: Path, lake, templates: Path, folder: Path, session_ids: list[str]) -> int:
    """One HTML session report per session id (flows.commands.report.session_report)."""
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


def run_nightly(inbox, templates, lake, warehouse, **options) -> dict:
    """Run one night from plain Python.

    With ``PREFECT_API_URL`` set (checked to answer), or ``VTRAINER_EPHEMERAL_API=true`` (a
    temporary local API started for the run, tried twice), the night runs as
    :func:`nightly_flow`; otherwise its steps run on Dask alone (:func:`night` with
    ``prefect=False``): no server to start, nothing left behind. The night lock is taken first,
    so a second night exits before it starts anything. Raises
    :class:`flows.lock.NightLockedError` or :class:`flows.runtime.RuntimeSetupError` (one line).
    """
    from flows.lock import night_lock, note_server
    from flows.settings import get_settings
    from pipeline.storage import LakeFS

    settings = get_settings()
    args = (str(inbox), str(templates), str(lake), str(warehouse))
    with night_lock(warehouse, LakeFS(str(lake)), wait_s=settings.lock_wait_s, file_mode=settings.file_mode,
                    dir_mode=settings.dir_mode, log=_say):  # fmt: skip
        if os.environ.get("PREFECT_API_URL") or settings.ephemeral_api or _profile_api_url():
            with prefect_api(start_timeout_s=settings.prefect_start_s, on_server=note_server):
                return __getattr__("nightly_flow")(*args, **options)
        return night(*args, **options, prefect=False)


def _profile_api_url() -> str | None:
    """``PREFECT_API_URL`` of the active Prefect profile (``prefect config set``) or settings
    file, if any. Prefect is imported to ask only when one of the places it reads settings
    from could hold one (:func:`_settings_may_name_an_api`): importing it costs 3-4 s. A
    program that imported prefect already (and may have set an API in its settings context,
    as ``prefect_test_harness`` does) is asked directly."""
    if "prefect.settings" not in sys.modules and not _settings_may_name_an_api():
        return None
    from prefect.settings import PREFECT_API_URL

    return PREFECT_API_URL.value() or None


def _settings_may_name_an_api(cwd: Path | None = None) -> bool:
    """False only when none of Prefect 3's settings files can name an API: the profiles file
    (``$PREFECT_PROFILES_PATH``, else ``$PREFECT_HOME/profiles.toml``, else
    ``~/.prefect/profiles.toml``) and ``.env`` do not mention ``PREFECT_API_URL``, and the
    working folder has no ``prefect.toml`` and no ``[tool.prefect]`` in ``pyproject.toml``."""
    cwd = Path.cwd() if cwd is None else cwd
    home = Path(os.environ.get("PREFECT_HOME") or Path.home() / ".prefect").expanduser()
    profiles = Path(os.environ.get("PREFECT_PROFILES_PATH") or home / "profiles.toml").expanduser()

    def mentions(path: Path, text: str) -> bool:
        try:
            return text in path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return False

    return (mentions(profiles, "PREFECT_API_URL") or mentions(cwd / ".env", "PREFECT_API_URL")
            or (cwd / "prefect.toml").exists() or mentions(cwd / "pyproject.toml", "tool.prefect"))  # fmt: skip


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it with: vtrainer nightly --help")
