"""The nightly job: inbox -> lake -> analysis -> warehouse, as one Prefect flow on Dask.

Public API
----------
- :func:`nightly_flow` : the Prefect flow (``vtrainer nightly`` and ``vtrainer serve`` run it).
- :func:`run_nightly` : run the flow from plain Python: makes sure a Prefect API exists
  (a temporary local one when ``PREFECT_API_URL`` is unset) that the Dask workers share.
- :func:`prefect_api` : that context manager on its own (from :mod:`flows.runtime`).
- :class:`NightlySummary` : what one night did (printed at the end, returned by the flow).
- Tasks :func:`ingest_files`, :func:`analyse_one`, :func:`load_warehouse`: each a few
  lines around :mod:`pipeline.lake`, :mod:`pipeline.analysis` and :mod:`warehouse.loader`.
- Steps of the flow, plain functions testable without Prefect: :func:`hash_inbox`,
  :func:`plan_ingest` (-> :class:`IngestPlan`), :func:`ingest_chunks`, :func:`tally_ingest`,
  :func:`plan_analysis`, :func:`tally_analysis`, :func:`plan_load`. What the lake and the
  warehouse hold comes from :mod:`flows.state`; the Prefect API and the Dask task runner
  from :mod:`flows.runtime`.

Steps
-----
1. Discover ``<inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh`` (:mod:`flows.inbox`); a
   path that does not fit becomes an ingest error row, never a crash.
2. Hash every file (the session id is its content hash): files already in the lake, or
   already recorded as failed with the same bytes at the same path, are not parsed again;
   duplicates within the night are ingested once (first path in sorted order wins).
3. Ingest the rest in parallel, a few files per task (:func:`pipeline.lake.ingest_file`).
4. Load the template library once in the flow process; its content hash is the
   ``library_version``.
5. Analyse, one task per session, every session of the lake whose results for this library
   version (and model) are not in the lake yet: read the motion from the lake, analyse,
   write the results atomically. Tasks return small summaries, never arrays.
6. Load the warehouse from this process only (one writer), one transaction per batch, for
   the sessions whose warehouse rows differ from the lake: new sessions, sessions analysed
   tonight, and sessions a killed run analysed but never loaded. Ingest errors too.

Idempotent: a second run over the same inbox parses nothing, analyses nothing and leaves the
warehouse's contents unchanged. A run killed at any point (even ``kill -9``) leaves only
whole files behind (every writer renames into place) and an unchanged warehouse (the open
transaction is rolled back), so the next run finishes the work and ends equal to a clean run.

The Dask cluster is a :class:`distributed.LocalCluster` of ``workers`` single-threaded worker
processes, or the scheduler at ``dask_address``. Workers need the lake and template paths
(shared storage when they run on other machines) and the Prefect API URL (a real server for
workers on other machines; see docs/operations.md).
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

from flows.runtime import prefect_api, quiet_defaults, task_runner

quiet_defaults()  # before prefect and distributed are imported (the environment wins when set)

from prefect import flow, task  # noqa: E402
from prefect.cache_policies import NO_CACHE  # noqa: E402
from prefect.futures import as_completed  # noqa: E402

from flows.inbox import InboxFile, discover, file_sha256  # noqa: E402
from flows.state import known_error, results_in_lake, warehouse_state  # noqa: E402
from pipeline.config import MODELS  # noqa: E402  (the analysis models --paper picks between)

__all__ = [
    "MODELS",
    "IngestPlan",
    "NightlySummary",
    "analyse_one",
    "hash_inbox",
    "ingest_chunks",
    "ingest_files",
    "load_warehouse",
    "nightly_flow",
    "open_library",
    "plan_analysis",
    "plan_ingest",
    "plan_load",
    "prefect_api",
    "record_errors",
    "run_nightly",
    "tally_analysis",
    "tally_ingest",
    "tally_plan",
    "tally_recognised",
    "write_night_reports",
    "write_night_site",
]

#: sessions per warehouse transaction
LOAD_BATCH = 500
#: test hook: when set to a folder, every analysis task writes ``<sid>.done`` there after its
#: results are in the lake and then sleeps, so a test can kill the run mid-analysis
_HANG_HOOK_ENV = "VTRAINER_TEST_HANG_AFTER_RESULTS"


# ---------------------------------------------------------------------------- summary


@dataclass
class NightlySummary:
    """What one night did. Times are wall-clock seconds in the flow process, except
    ``task_seconds`` (summed over the workers' tasks: where the CPU time goes)."""

    files_seen: int = 0
    ingested_new: int = 0
    already_known: int = 0
    failed: int = 0
    failed_new: int = 0
    library_version: str | None = None
    analysis_version: str | None = None
    config_digest: str | None = None
    library_error: str | None = None
    analysed: int = 0
    analysis_failed: int = 0
    recognised: dict[str, int] = field(default_factory=dict)
    not_recognised: int = 0
    loaded_sessions: int = 0
    ingest_errors_in_warehouse: int | None = None
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)
    task_seconds: dict[str, float] = field(default_factory=dict)
    n_workers: int = 0
    problems: list[str] = field(default_factory=list)
    analysed_sessions: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.library_error is None and self.analysis_failed == 0

    def to_json(self) -> dict:
        return asdict(self)

    def format(self) -> str:
        rec = ", ".join(f"{k} {v}" for k, v in sorted(self.recognised.items())) or "none"
        lines = [
            "nightly summary",
            f"  files seen        {self.files_seen}",
            f"  ingested new      {self.ingested_new}",
            f"  already known     {self.already_known}",
            f"  failed            {self.failed} ({self.failed_new} new tonight)",
            f"  library version   {self.library_version or 'NONE: ' + str(self.library_error)}",
            f"  analysis version  {self.analysis_version or '-'}",
            f"  analysed          {self.analysed}"
            + (f" ({self.analysis_failed} failed)" if self.analysis_failed else ""),
            f"  recognised        {sum(self.recognised.values())}: {rec}",
            f"  not recognised    {self.not_recognised}",
            f"  warehouse loaded  {self.loaded_sessions} sessions",
            f"  time taken        {self.seconds:.1f} s on {self.n_workers} worker(s) ("
            + ", ".join(f"{k} {v:.1f} s" for k, v in self.stage_seconds.items())
            + ")",
        ]
        for p in self.problems[:20]:
            lines.append(f"  ! {p}")
        if len(self.problems) > 20:
            lines.append(f"  ! ... and {len(self.problems) - 20} more (see ingest_errors)")
        return "\n".join(lines)


# ------------------------------------------------------------------------------ tasks


def _say(text: str) -> None:
    print(text, flush=True)


@task(name="ingest-files", cache_policy=NO_CACHE, retries=0)
def ingest_files(items: list[dict], lake: str, max_bytes: int, file_mode: int, dir_mode: int) -> list[dict]:
    """Ingest a few inbox files into the lake; one small dict per file (IngestResult JSON)."""
    from pipeline.lake import ingest_file

    out = []
    for item in items:
        t0 = time.perf_counter()
        r = ingest_file(item["path"], lake, max_bytes=max_bytes, meta=item["meta"],
                        file_mode=file_mode, dir_mode=dir_mode)  # fmt: skip
        out.append({**r.to_json(), "seconds": time.perf_counter() - t0})
    return out


_LIBRARY_CACHE: dict[tuple, object] = {}
_LIBRARY_LOCK = threading.Lock()


def _library(templates: str, version: str, template_config=None):
    """The template library, loaded once per worker process; its version must match."""
    from pipeline.config import TemplateConfig
    from pipeline.library import load_library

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


@task(name="analyse-session", cache_policy=NO_CACHE, retries=0)
def analyse_one(session_id: str, lake: str, templates: str, library_version: str, config: dict,
                file_mode: int = 0o660, dir_mode: int = 0o770) -> dict:  # fmt: skip
    """Analyse one lake session and write its results; returns a small summary dict.

    ``library_version`` is the template library's content hash (checked against the library
    this worker loads); ``config`` is the :class:`~pipeline.config.AnalysisConfig` as
    ``to_dict()`` (plain data travels to any worker); the results are stored under
    :func:`pipeline.config.analysis_version` of the two.
    """
    from pipeline.analysis import analyse_session
    from pipeline.config import AnalysisConfig
    from pipeline.lake import read_motion, write_results

    t = {}
    try:
        t0 = time.perf_counter()
        cfg = AnalysisConfig.from_dict(config)
        library = _library(templates, library_version, cfg.templates)
        t1 = time.perf_counter()
        motion = read_motion(lake, session_id)
        t2 = time.perf_counter()
        analysis = analyse_session(motion, library, session_id=session_id, config=cfg)
        t3 = time.perf_counter()
        write_results(analysis, lake, file_mode=file_mode, dir_mode=dir_mode)
        t4 = time.perf_counter()
        t = {"library": t1 - t0, "read": t2 - t1, "analyse": t3 - t2, "write": t4 - t3}
    except Exception as exc:
        # Deliberately broad: one bad session must never stop the night. Whatever goes wrong
        # in one session's analysis (bad data, a numerical corner, a bug) becomes a problem
        # line of the summary and exit status 1; the other sessions are analysed and loaded.
        return {"session_id": session_id, "error": f"{type(exc).__name__}: {exc}", "seconds": t}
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


@task(name="load-warehouse", cache_policy=NO_CACHE, retries=0)
def load_warehouse(warehouse: str, lake: str, session_ids: list[str], analysis_version: str | None,
                   file_mode: int, dir_mode: int) -> dict:  # fmt: skip
    """The single writer: load sessions in batches (one transaction each), then errors."""
    from warehouse.loader import init_warehouse, load_batch, load_errors, set_aside_outdated

    moved = set_aside_outdated(warehouse)
    if moved is not None:
        _say(f"nightly: the warehouse was made by an older release; kept it as {moved} and rebuild it from the lake")
    init_warehouse(warehouse, mode=file_mode, dir_mode=dir_mode)
    analysed = 0
    version = analysis_version or "none"
    for i in range(0, len(session_ids), LOAD_BATCH):
        r = load_batch(warehouse, lake, session_ids[i : i + LOAD_BATCH],
                       analysis_version=version, mode=file_mode)  # fmt: skip
        analysed += len(r.analysed)
    from pipeline.storage import LakeFS

    n_errors = load_errors(warehouse, lake, mode=file_mode) if LakeFS(lake).is_dir() else 0
    return {"sessions": len(session_ids), "analysed": analysed, "n_errors": n_errors}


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
    """

    to_ingest: list[dict] = field(default_factory=list)
    new_errors: list[tuple[str, str]] = field(default_factory=list)
    already_known: int = 0
    failed: int = 0
    problems: list[str] = field(default_factory=list)


def hash_inbox(found: list[InboxFile]) -> dict[str, str | None]:
    """``{path: sha256}`` of every file that fits the inbox layout (the session id is the
    hash's first 16 digits); None for a file that cannot be read (its ingest records why)."""
    hashes: dict[str, str | None] = {}
    for f in found:
        if f.ok:
            try:
                hashes[str(f.path)] = file_sha256(f.path)
            except OSError:
                hashes[str(f.path)] = None
    return hashes


def plan_ingest(found: list[InboxFile], hashes: dict[str, str | None], *, in_lake, known_error) -> IngestPlan:
    """Which inbox files to ingest tonight; nothing is read or written here.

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

    Returns
    -------
    IngestPlan
        A file that does not fit the layout is failed (its error recorded unless it is known
        already); an unreadable file is ingested (``ingest_file`` records the error); bytes the
        lake holds, or seen earlier tonight, are already known (first path in sorted order
        wins); a failure recorded with the same bytes at the same path is failed again without
        parsing; the rest is ingested.
    """
    from pipeline.errors import PipelineError

    plan = IngestPlan()
    seen: set[str] = set()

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
            seen.add(sha)
            continue
        seen.add(sha)
        known = recorded(src, sha)
        if known is not None:
            plan.failed += 1
            plan.problems.append(f"{known} (known)")
            continue
        plan.to_ingest.append({"path": src, "meta": f.meta})
    return plan


def record_errors(lake, errors: list[tuple[str, str]], *, file_mode: int, dir_mode: int) -> None:
    """Write one ``errors/`` row per ``(source_path, error)`` (:func:`pipeline.lake.write_error`)."""
    from pipeline.lake import write_error

    for src, error in errors:
        write_error(lake, src, error, file_mode=file_mode, dir_mode=dir_mode)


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


def tally_ingest(summary: NightlySummary, results: list[dict], tasks: Counter) -> None:
    """Count one :func:`ingest_files` task's results into the summary and the task seconds."""
    for r in results:
        tasks["ingest"] += r["seconds"]
        if r["status"] == "ok":
            if r["new"]:
                summary.ingested_new += 1
            else:
                summary.already_known += 1
        else:
            summary.failed += 1
            summary.failed_new += 1
            summary.problems.append(r["error"])


def _run_ingest(runner, plan: IngestPlan, params: dict, summary: NightlySummary, tasks: Counter) -> None:
    """Ingest ``plan.to_ingest`` in parallel, a few files per task."""
    futures = [
        runner.submit(ingest_files, {"items": chunk, **params})
        for chunk in ingest_chunks(plan.to_ingest, summary.n_workers)
    ]
    for fut in as_completed(futures):
        tally_ingest(summary, fut.result(), tasks)


def open_library(templates: str, summary: NightlySummary, template_config=None):
    """The template library, loaded once in the flow process; None (and the reason in the
    summary) when it cannot be loaded."""
    from pipeline.errors import PipelineError
    from pipeline.library import load_library

    try:
        library = load_library(templates, config=template_config)
    except (PipelineError, OSError) as exc:  # a bad template, sidecar or folder; bugs propagate
        summary.library_error = f"{type(exc).__name__}: {exc}"
        summary.problems.append(f"template library not loaded, nothing analysed: {exc}")
        return None
    summary.library_version = library.version
    return library


def plan_analysis(sessions: list[str], done: dict[str, str], model: str) -> list[str]:
    """The sessions to analyse: those without complete results of ``model`` for this stored
    version in the lake (``done``: :func:`flows.state.results_in_lake`)."""
    return [s for s in sessions if done.get(s) != model]


def tally_analysis(summary: NightlySummary, result: dict, done: dict[str, str], model: str, tasks: Counter) -> None:
    """Count one :func:`analyse_one` result into the summary, the task seconds and ``done``."""
    for name, sec in result["seconds"].items():
        tasks[name] += sec
    if result["error"]:
        summary.analysis_failed += 1
        summary.problems.append(f"session {result['session_id']}: analysis failed: {result['error']}")
    else:
        summary.analysed += 1
        done[result["session_id"]] = model
        summary.analysed_sessions.append({"session_id": result["session_id"], "exercise": result["exercise"]})


def _progress_every(n: int) -> int:
    return max(1, min(50, math.ceil(n / 10)))


def _run_analysis(runner, todo: list[str], params: dict, summary: NightlySummary, done: dict[str, str],
                  model: str, tasks: Counter, t0: float) -> None:  # fmt: skip
    """Analyse ``todo`` in parallel, one task per session, with a progress line now and then
    (rates counted from ``t0``, the stage's start)."""
    futures = [runner.submit(analyse_one, {"session_id": s, **params}) for s in todo]
    every = _progress_every(len(futures))
    for k, fut in enumerate(as_completed(futures), start=1):
        tally_analysis(summary, fut.result(), done, model, tasks)
        if k % every == 0 or k == len(futures):
            el = time.perf_counter() - t0
            rate = k / el * 60 if el > 0 else float("nan")
            eta = (len(futures) - k) / (k / el) if k and el > 0 else 0.0
            _say(f"nightly: analysed {k}/{len(futures)} ({rate:.1f} sessions/min, "
                 f"about {eta:.0f} s left)")  # fmt: skip


def plan_load(sessions: list[str], state: dict | None, done: dict[str, str], version: str | None) -> list[str]:
    """The sessions whose warehouse rows differ from the lake: every session when the warehouse
    cannot be asked (``state`` None), else new sessions and those whose analysis in ``done``
    (``{session_id: model}`` at ``version``, tonight's included) the warehouse does not hold."""
    if state is None:
        return list(sessions)
    return [s for s in sessions if s not in state or (s in done and state[s] != (version, done[s]))]


def tally_recognised(summary: NightlySummary) -> None:
    """The recognitions of tonight's analyses, by exercise."""
    rec = Counter(a["exercise"] for a in summary.analysed_sessions if a["exercise"])
    summary.recognised = dict(sorted(rec.items()))
    summary.not_recognised = sum(1 for a in summary.analysed_sessions if not a["exercise"])


def write_night_reports(warehouse: Path, lake, templates: Path, folder: Path, summary: NightlySummary) -> None:
    """Progress reports of every patient and session reports of tonight's analyses; a failure
    becomes a problem line of the summary."""
    try:
        n = _write_reports(warehouse, folder)
        m = _write_session_reports(warehouse, lake, templates, folder, [a["session_id"] for a in summary.analysed_sessions])
        _say(f"nightly: wrote {n} progress report(s) and {m} session report(s) to {folder}")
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


# ------------------------------------------------------------------------------- the flow


@flow(name="vtrainer-nightly", log_prints=False, validate_parameters=True)
def nightly_flow(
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
    site: bool = False,
    site_dir: str | None = None,
) -> dict:
    """Ingest the inbox, analyse what is new, load the warehouse; returns the summary dict.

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
        analysed tonight into ``reports_dir`` (a session report re-runs its analysis with the
        matrices and draws seven figures: a few seconds each).
    model : {"default", "paper"}
        the analysis model whose settings a ``config`` file overrides.
    config : str, optional
        a TOML file of :class:`~pipeline.config.AnalysisConfig` settings
        (:func:`pipeline.config.load_config`). A session is analysed again exactly when its
        stored analysis version (template library, these settings, the analysis code) differs
        from tonight's.
    site : bool
        (re)write the clinic site into ``site_dir`` (default: ``site/`` beside the warehouse)
        after the load: only pages whose content changed, and session reports of sessions whose
        rows changed (:func:`flows.site.build_site`). Off for a plain call; ``vtrainer nightly``,
        ``serve`` and ``demo`` turn it on unless ``--no-site`` or ``VTRAINER_NIGHTLY_SITE=0``.
    """
    from flows.settings import get_settings
    from pipeline.config import load_config
    from pipeline.errors import ParameterError
    from pipeline.lake import list_sessions, session_exists
    from pipeline.storage import LakeFS

    if model not in MODELS:
        raise ParameterError(f"model={model!r}, must be one of {sorted(MODELS)}")
    cfg = load_config(config, model=model)
    model = cfg.model
    settings = get_settings()
    fmode, dmode = settings.file_mode, settings.dir_mode
    modes = {"file_mode": fmode, "dir_mode": dmode}

    inbox_p, wh_p = Path(inbox), Path(warehouse)
    lake_p = LakeFS(lake)  # a path or an fsspec URL, resolved once; tasks get the string
    lake = str(lake_p.root) if lake_p.local else lake
    summary = NightlySummary()
    t_start = time.perf_counter()
    stage = summary.stage_seconds
    tasks = Counter()

    # 1-2. discover and hash, then plan the ingest
    t0 = time.perf_counter()
    found = discover(inbox_p)
    summary.files_seen = len(found)
    plan = plan_ingest(found, hash_inbox(found), in_lake=partial(session_exists, lake_p),
                       known_error=partial(known_error, lake_p))  # fmt: skip
    record_errors(lake_p, plan.new_errors, **modes)
    tally_plan(summary, plan)
    stage["discover"] = time.perf_counter() - t0
    _say(f"nightly: {len(found)} files in {inbox_p}, {len(plan.to_ingest)} to ingest")

    with task_runner(workers, dask_address) as runner:
        summary.n_workers = len(runner.client.nthreads()) if dask_address else int(workers)

        # 3. ingest in parallel, a few files per task
        t0 = time.perf_counter()
        _run_ingest(runner, plan, {"lake": lake, "max_bytes": settings.max_bytes, **modes}, summary, tasks)
        stage["ingest"] = time.perf_counter() - t0

        # 4. the library, once
        t0 = time.perf_counter()
        library = open_library(templates, summary, cfg.templates)
        stage["library"] = time.perf_counter() - t0

        # 5. analyse what this library version (and model) has not seen
        t0 = time.perf_counter()
        sessions = list_sessions(lake_p)
        done: dict[str, str] = {}
        version = None
        if library is not None:
            from pipeline.analysis import stored_version

            version = stored_version(library, cfg)
            summary.analysis_version = version
            summary.config_digest = cfg.digest()
            done = results_in_lake(lake_p, version)
            todo = plan_analysis(sessions, done, model)
            if todo:
                _say(f"nightly: analysing {len(todo)} session(s) with analysis version {version} "
                     f"on {summary.n_workers} worker(s)")  # fmt: skip
            params = {"lake": lake, "templates": str(templates), "library_version": library.version,
                      "config": cfg.to_dict(), **modes}  # fmt: skip
            _run_analysis(runner, todo, params, summary, done, model, tasks, t0)
        stage["analyse"] = time.perf_counter() - t0

    # 6. one writer: load what differs from the lake
    t0 = time.perf_counter()
    to_load = plan_load(sessions, warehouse_state(wh_p), done, version)
    result = load_warehouse(str(wh_p), lake, to_load, version, fmode, dmode)
    summary.loaded_sessions = result["sessions"]
    summary.ingest_errors_in_warehouse = result["n_errors"]
    stage["load"] = time.perf_counter() - t0

    tally_recognised(summary)
    if reports:
        t0 = time.perf_counter()
        write_night_reports(wh_p, lake_p, Path(templates), Path(reports_dir or settings.path("reports")), summary)
        stage["reports"] = time.perf_counter() - t0
    if site:
        t0 = time.perf_counter()
        write_night_site(wh_p, lake, Path(templates), site_dir, summary, workers=int(workers))
        stage["site"] = time.perf_counter() - t0

    summary.task_seconds = dict(sorted(tasks.items()))
    summary.seconds = time.perf_counter() - t_start
    _say(summary.format())
    return summary.to_json()


def _write_session_reports(warehouse: Path, lake, templates: Path, folder: Path, session_ids: list[str]) -> int:
    """One HTML session report per session id (flows.commands.report.session_report)."""
    from flows.reports import session_report

    for sid in session_ids:
        session_report(sid, warehouse=warehouse, lake=lake, templates=templates, out=folder)
    return len(session_ids)


def _write_reports(warehouse: Path, folder: Path) -> int:
    """One HTML progress page per patient from ``patient_progress`` (pipeline.report)."""
    from pipeline import report
    from warehouse.query import run_sql

    df = run_sql(warehouse, "SELECT * FROM patient_progress ORDER BY patient_id, recorded_on")
    rom = run_sql(warehouse, "SELECT * FROM range_of_motion_progress")
    n = 0
    for pid, rows in df[df["patient_id"].notna()].groupby("patient_id", sort=True):
        data = report.ProgressReportData(patient_id=pid, sessions=rows, rom=rom[rom["patient_id"] == pid])
        report.write_progress_report(data, folder / f"progress_{pid}.html")
        n += 1
    return n


def run_nightly(inbox, templates, lake, warehouse, **options) -> dict:
    """Run :func:`nightly_flow` with a Prefect API the workers share (see :func:`prefect_api`)."""
    with prefect_api():
        return nightly_flow(str(inbox), str(templates), str(lake), str(warehouse), **options)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it with: vtrainer nightly --help")
