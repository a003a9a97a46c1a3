"""The night's plans and tallies: pure functions of what the inbox, the lake and the warehouse hold.

Nothing here reads or writes: the lake's and the warehouse's answers come in as values or
lookups (:mod:`flows.state`), so every rule of the night is unit-tested without Prefect, Dask
or files.

Public API
----------
- Ingest: :class:`IngestPlan`, :func:`hash_inbox` (with the inbox index), :func:`plan_ingest`,
  :func:`plan_stale_errors`, :func:`ingest_chunks`, :func:`tally_plan`, :func:`tally_ingest`.
- Analysis: :class:`AnalysisPlan`, :func:`plan_analysis` (new sessions first, then a share of
  the re-analysis backlog, newest first), :func:`tally_analysis`, :func:`tally_recognised`.
- Load: :func:`load_targets` (the version each session's warehouse rows should hold),
  :func:`plan_load` (the sessions whose rows differ).
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from flows.inbox import InboxFile, file_sha256
from flows.night.summary import NightlySummary
from pipeline.errors import PipelineError
from pipeline.ids import session_id_of

__all__ = [
    "AnalysisPlan",
    "IngestPlan",
    "hash_inbox",
    "ingest_chunks",
    "load_targets",
    "plan_analysis",
    "plan_ingest",
    "plan_load",
    "plan_stale_errors",
    "tally_analysis",
    "tally_ingest",
    "tally_plan",
    "tally_recognised",
]


# ------------------------------------------------------------------------------ ingest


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
        if sha in seen or in_lake(session_id_of(sha)):
            plan.already_known += 1
            if sha not in seen or session_id_of(sha) in places:
                plan.ok_paths.add(src)
                places.setdefault(session_id_of(sha), []).append(f)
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


def plan_stale_errors(rows: list[dict], ok_paths: set[str], lake_shas: set[str], inbox_paths: set[str]) -> list:
    """The ``errors/`` files to remove: those of a path that now ingests cleanly (its bytes are
    in the lake), and those whose bytes are in the lake while their path is no longer in the
    inbox (a misfiled recording moved to its place). ``rows``: :func:`flows.state.errors_in_lake`."""
    out = []
    for r in rows:
        sha = r.get("sha256")
        if r["source_path"] in ok_paths or (sha and session_id_of(sha) in lake_shas and r["source_path"] not in inbox_paths):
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


# ------------------------------------------------------------------------------ analysis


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


# ------------------------------------------------------------------------------ load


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
