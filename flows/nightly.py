"""The nightly job: inbox -> lake -> analysis -> warehouse, as one Prefect flow on Dask.

Public API
----------
- :func:`nightly_flow` : the Prefect flow (``vtrainer nightly`` and ``vtrainer serve`` run it).
- :func:`run_nightly` : run the flow from plain Python: makes sure a Prefect API exists
  (a temporary local one when ``PREFECT_API_URL`` is unset) that the Dask workers share.
- :func:`prefect_api` : that context manager on its own.
- :class:`NightlySummary` : what one night did (printed at the end, returned by the flow).
- Tasks :func:`ingest_files`, :func:`analyse_one`, :func:`load_warehouse`: each a few
  lines around :mod:`pipeline.lake`, :mod:`pipeline.analysis` and :mod:`warehouse.loader`.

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

import contextlib
import math
import os
import sys
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

# Quiet defaults, set before prefect and distributed are imported (env wins when set).
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
os.environ.setdefault("DASK_DISTRIBUTED__WORKER__DAEMON", "false")

from prefect import flow, task  # noqa: E402
from prefect.cache_policies import NO_CACHE  # noqa: E402
from prefect.futures import as_completed  # noqa: E402

from flows.inbox import InboxFile, discover, file_sha256  # noqa: E402

__all__ = [
    "MODELS",
    "NightlySummary",
    "analyse_one",
    "ingest_files",
    "load_warehouse",
    "nightly_flow",
    "prefect_api",
    "run_nightly",
]

#: analysis models ``--paper`` picks between
MODELS = frozenset({"default", "paper"})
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


_LIBRARY_CACHE: dict[tuple[str, str], object] = {}
_LIBRARY_LOCK = threading.Lock()


def _library(templates: str, version: str):
    """The template library, loaded once per worker process; its version must match."""
    from pipeline.library import load_library

    key = (str(templates), version)
    with _LIBRARY_LOCK:
        lib = _LIBRARY_CACHE.get(key)
        if lib is None:
            lib = load_library(templates)
            if lib.version != version:
                raise RuntimeError(
                    f"template library at {templates} changed during the run: version "
                    f"{lib.version}, expected {version}; the next run analyses with it"
                )
            _LIBRARY_CACHE.clear()
            _LIBRARY_CACHE[key] = lib
    return lib


@task(name="analyse-session", cache_policy=NO_CACHE, retries=0)
def analyse_one(session_id: str, lake: str, templates: str, library_version: str, model: str,
                file_mode: int = 0o660, dir_mode: int = 0o770) -> dict:  # fmt: skip
    """Analyse one lake session and write its results; returns a small summary dict.

    ``library_version`` is the template library's content hash (checked against the library
    this worker loads), not the stored version (``-paper`` suffix), which the analysis adds.
    """
    from pipeline.analysis import analyse_session, write_results
    from pipeline.lake import read_motion

    t = {}
    try:
        t0 = time.perf_counter()
        library = _library(templates, library_version)
        t1 = time.perf_counter()
        motion = read_motion(lake, session_id)
        t2 = time.perf_counter()
        analysis = analyse_session(motion, library, session_id=session_id, model=model)
        t3 = time.perf_counter()
        write_results(analysis, lake, file_mode=file_mode, dir_mode=dir_mode)
        t4 = time.perf_counter()
        t = {"library": t1 - t0, "read": t2 - t1, "analyse": t3 - t2, "write": t4 - t3}
        for k, v in (getattr(analysis, "timings", None) or {}).items():
            t[f"analyse.{k}"] = float(v)
    except Exception as exc:  # one bad session never stops the night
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
def load_warehouse(warehouse: str, lake: str, session_ids: list[str], library_version: str | None,
                   file_mode: int, dir_mode: int) -> dict:  # fmt: skip
    """The single writer: load sessions in batches (one transaction each), then errors."""
    from warehouse.loader import init_warehouse, load_batch, load_errors

    init_warehouse(warehouse, mode=file_mode, dir_mode=dir_mode)
    analysed = 0
    version = library_version or "none"
    for i in range(0, len(session_ids), LOAD_BATCH):
        r = load_batch(warehouse, lake, session_ids[i : i + LOAD_BATCH],
                       library_version=version, mode=file_mode)  # fmt: skip
        analysed += len(r.analysed)
    from pipeline.storage import LakeFS

    n_errors = load_errors(warehouse, lake, mode=file_mode) if LakeFS(lake).is_dir() else 0
    return {"sessions": len(session_ids), "analysed": analysed, "n_errors": n_errors}


# -------------------------------------------------------------------- lake and warehouse state


def _known_error(lake, source_path: str, sha256: str | None) -> str | None:
    """The recorded error text when ``errors/`` already holds this failure (same path, same
    bytes), else None. ``lake``: a path, URL or :class:`pipeline.storage.LakeFS`."""
    import hashlib

    from pipeline.storage import LakeFS

    lake = LakeFS.of(lake)
    key = (sha256 or hashlib.sha256(source_path.encode()).hexdigest())[:16]
    p = lake.path("errors", f"{key}.parquet")
    if not lake.is_file(p):
        return None
    try:
        rows = lake.read_table(p, columns=["source_path", "sha256", "error"]).to_pylist()
    except Exception:
        return None
    for r in rows:
        if r["source_path"] == source_path and r["sha256"] == sha256:
            return r["error"]
    return None


def _results_in_lake(lake, library_version: str) -> dict[str, str]:
    """``{session_id: model}`` of the complete analyses the lake holds for ``library_version``
    (the stored version: ``recognitions`` is written last, so its file marks a whole analysis).
    ``lake``: a path, URL or :class:`pipeline.storage.LakeFS`."""
    import duckdb

    from pipeline.storage import LakeFS

    lake = LakeFS.of(lake)
    folder = lake.path("results", "recognitions", library_version)
    if lake.local:
        if not folder.is_dir() or not any(folder.glob("*.parquet")):
            return {}
        files: object = str(folder / "*.parquet")
    else:
        files = [str(p) for p in lake.glob(folder, "*.parquet")]
        if not files:
            return {}
    con = duckdb.connect()
    try:
        lake.register(con)
        rows = con.execute(
            "SELECT session_id, model FROM read_parquet($glob, union_by_name = true)",
            {"glob": files},
        ).fetchall()
    finally:
        con.close()
    return {sid: model for sid, model in rows}


def _warehouse_state(warehouse: Path) -> dict[str, tuple[str | None, str | None]] | None:
    """``{session_id: (library_version, model)}`` in the warehouse; None when it is absent."""
    if not warehouse.is_file():
        return None
    from warehouse.query import connect_readonly

    try:
        con = connect_readonly(warehouse)
    except Exception:
        return None  # busy or unreadable: load everything (the loader is idempotent)
    try:
        rows = con.execute(
            "SELECT s.session_id, r.library_version, r.model "
            "FROM sessions AS s LEFT JOIN recognitions AS r USING (session_id)"
        ).fetchall()
    except Exception:
        return None
    finally:
        con.close()
    return {sid: (v, m) for sid, v, m in rows}


# ------------------------------------------------------------------------------- the flow


def _task_runner(workers: int, dask_address: str | None):
    from prefect_dask import DaskTaskRunner

    if dask_address:
        return DaskTaskRunner(address=dask_address)
    return DaskTaskRunner(
        cluster_kwargs={
            "n_workers": int(workers),
            "threads_per_worker": 1,
            "processes": True,
            "dashboard_address": ":0",  # a free port: never collides with another cluster
        }
    )


def _progress_every(n: int) -> int:
    return max(1, min(50, math.ceil(n / 10)))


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
        the analysis model.
    """
    from flows.settings import get_settings

    if model not in MODELS:
        raise ValueError(f"model={model!r}, must be one of {sorted(MODELS)}")
    settings = get_settings()
    fmode, dmode = settings.file_mode, settings.dir_mode
    from pipeline.storage import LakeFS

    inbox_p, wh_p = Path(inbox), Path(warehouse)
    lake_p = LakeFS(lake)  # a path or an fsspec URL, resolved once; tasks get the string
    lake = str(lake_p.root) if lake_p.local else lake
    summary = NightlySummary()
    t_start = time.perf_counter()
    stage = summary.stage_seconds
    tasks = Counter()

    # 1-2. discover and hash
    t0 = time.perf_counter()
    found: list[InboxFile] = discover(inbox_p)
    summary.files_seen = len(found)
    from pipeline.lake import session_exists, write_error

    to_ingest: list[dict] = []
    seen_sha: dict[str, str] = {}
    for f in found:
        src = str(f.path)
        if not f.ok:
            summary.failed += 1
            summary.problems.append(f.error)
            if _known_error(lake_p, src, None) != f.error:
                write_error(lake_p, src, f.error, file_mode=fmode, dir_mode=dmode)
                summary.failed_new += 1
            continue
        try:
            sha = file_sha256(f.path)
        except OSError as exc:
            to_ingest.append({"path": src, "meta": f.meta})  # ingest_file records the error
            del exc
            continue
        if sha in seen_sha or session_exists(lake_p, sha[:16]):
            summary.already_known += 1
            seen_sha.setdefault(sha, src)
            continue
        seen_sha[sha] = src
        known = _known_error(lake_p, src, sha)
        if known is not None:
            summary.failed += 1
            summary.problems.append(f"{known} (known)")
            continue
        to_ingest.append({"path": src, "meta": f.meta})
    stage["discover"] = time.perf_counter() - t0
    _say(f"nightly: {len(found)} files in {inbox_p}, {len(to_ingest)} to ingest")

    with _task_runner(workers, dask_address) as runner:
        summary.n_workers = len(runner.client.nthreads()) if dask_address else int(workers)

        # 3. ingest in parallel, a few files per task
        t0 = time.perf_counter()
        if to_ingest:
            n_chunks = min(len(to_ingest), max(1, summary.n_workers) * 4)
            size = math.ceil(len(to_ingest) / n_chunks)
            futures = [
                runner.submit(ingest_files, {"items": to_ingest[i : i + size], "lake": lake,
                              "max_bytes": settings.max_bytes, "file_mode": fmode, "dir_mode": dmode})
                for i in range(0, len(to_ingest), size)
            ]  # fmt: skip
            for fut in as_completed(futures):
                for r in fut.result():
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
        stage["ingest"] = time.perf_counter() - t0

        # 4. the library, once
        t0 = time.perf_counter()
        from pipeline.lake import list_sessions
        from pipeline.library import load_library

        library = None
        try:
            library = load_library(templates)
            summary.library_version = library.version
        except Exception as exc:
            summary.library_error = f"{type(exc).__name__}: {exc}"
            summary.problems.append(f"template library not loaded, nothing analysed: {exc}")
        stage["library"] = time.perf_counter() - t0

        # 5. analyse what this library version (and model) has not seen
        t0 = time.perf_counter()
        sessions = list_sessions(lake_p)
        done: dict[str, str] = {}
        version = None
        if library is not None:
            from pipeline.analysis import stored_version

            version = stored_version(library, model)
            summary.library_version = version
            done = _results_in_lake(lake_p, version)
            todo = [s for s in sessions if done.get(s) != model]
            if todo:
                _say(f"nightly: analysing {len(todo)} session(s) with library {library.version} "
                     f"on {summary.n_workers} worker(s)")  # fmt: skip
            futures = [
                runner.submit(analyse_one, {"session_id": s, "lake": lake, "templates": str(templates),
                              "library_version": library.version, "model": model,
                              "file_mode": fmode, "dir_mode": dmode})
                for s in todo
            ]  # fmt: skip
            every = _progress_every(len(futures))
            for k, fut in enumerate(as_completed(futures), start=1):
                r = fut.result()
                for name, sec in r["seconds"].items():
                    tasks[name] += sec
                if r["error"]:
                    summary.analysis_failed += 1
                    summary.problems.append(f"session {r['session_id']}: analysis failed: {r['error']}")
                else:
                    summary.analysed += 1
                    done[r["session_id"]] = model
                    summary.analysed_sessions.append(
                        {"session_id": r["session_id"], "exercise": r["exercise"]}
                    )
                if k % every == 0 or k == len(futures):
                    el = time.perf_counter() - t0
                    rate = k / el * 60 if el > 0 else float("nan")
                    eta = (len(futures) - k) / (k / el) if k and el > 0 else 0.0
                    _say(f"nightly: analysed {k}/{len(futures)} ({rate:.1f} sessions/min, "
                         f"about {eta:.0f} s left)")  # fmt: skip
        stage["analyse"] = time.perf_counter() - t0

    # 6. one writer: load what differs from the lake
    t0 = time.perf_counter()
    state = _warehouse_state(wh_p)
    if state is None:
        to_load = list(sessions)
    else:
        to_load = [
            s for s in sessions
            if s not in state or (s in done and state[s] != (version, done[s]))
        ]  # fmt: skip
    result = load_warehouse(str(wh_p), lake, to_load, version, fmode, dmode)
    summary.loaded_sessions = result["sessions"]
    summary.ingest_errors_in_warehouse = result["n_errors"]
    stage["load"] = time.perf_counter() - t0

    # recognitions of tonight's analyses
    rec = Counter(a["exercise"] for a in summary.analysed_sessions if a["exercise"])
    summary.recognised = dict(sorted(rec.items()))
    summary.not_recognised = sum(1 for a in summary.analysed_sessions if not a["exercise"])

    if reports:
        t0 = time.perf_counter()
        try:
            folder = Path(reports_dir or settings.path("reports"))
            n = _write_reports(wh_p, folder)
            m = _write_session_reports(wh_p, lake_p, Path(templates), folder, [a["session_id"] for a in summary.analysed_sessions])
            _say(f"nightly: wrote {n} progress report(s) and {m} session report(s) to {folder}")
        except Exception as exc:
            summary.problems.append(f"reports not written: {type(exc).__name__}: {exc}")
        stage["reports"] = time.perf_counter() - t0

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


# -------------------------------------------------------------------------- Prefect API


@contextlib.contextmanager
def prefect_api():
    """A Prefect API for the flow and its Dask workers; yields its URL.

    With ``PREFECT_API_URL`` set (a real server, e.g. ``scripts/prefect-server.sh``) that one
    is used. Otherwise one temporary local server is started for the whole run (Prefect's
    ephemeral mode, database under ``PREFECT_HOME``) and its URL is exported, so the worker
    processes report to it instead of each starting a server of their own.
    """
    from prefect.settings import PREFECT_API_URL, temporary_settings

    url = PREFECT_API_URL.value()
    prior = os.environ.get("PREFECT_API_URL")
    server = None
    if not url:
        from prefect.server.api.server import SubprocessASGIServer

        server = _start_local_server(SubprocessASGIServer)
        url = server.api_url
    os.environ["PREFECT_API_URL"] = url
    try:
        with temporary_settings(updates={PREFECT_API_URL: url}):
            yield url
            if server is not None:
                _drain_prefect_logs()
    finally:
        if prior is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = prior
        if server is not None:
            server.stop()


#: seconds the temporary Prefect API server may take to answer (Prefect's own default is 20 s,
#: which a fresh database's migrations on a loaded 2-core machine exceed); the environment's
#: PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS wins when set
_SERVER_START_S = 180


def _start_local_server(factory, attempts: int = 2):
    """Start a temporary Prefect API server, retrying once on a start-up timeout."""
    timeout = int(os.environ.get("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS") or _SERVER_START_S)
    for attempt in range(1, attempts + 1):
        server = factory()
        try:
            server.start(timeout=timeout)
            return server
        except RuntimeError as exc:
            server.stop()
            if attempt == attempts:
                raise RuntimeError(f"the temporary Prefect API server did not start in {timeout} s "
                                   f"({attempts} tries): {str(exc)[:300]}") from None
    raise AssertionError("unreachable")


def _drain_prefect_logs() -> None:
    """Send queued run logs and events before a temporary server stops."""
    try:
        from prefect.events.worker import EventsWorker
        from prefect.logging.handlers import APILogWorker

        APILogWorker.drain_all(timeout=5)
        EventsWorker.drain_all(timeout=5)
    except Exception:
        pass


def run_nightly(inbox, templates, lake, warehouse, **options) -> dict:
    """Run :func:`nightly_flow` with a Prefect API the workers share (see :func:`prefect_api`)."""
    with prefect_api():
        return nightly_flow(str(inbox), str(templates), str(lake), str(warehouse), **options)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it with: vtrainer nightly --help")
