"""The nightly flow's planning steps (flows.night.plans): pure functions, no Prefect server, no Dask.

The lake's and the warehouse's answers are passed in as values or small lookups, so every case
of the night's bookkeeping is checked here in milliseconds; tests/flows/test_nightly.py runs
the same steps end to end.
"""

from __future__ import annotations

import datetime as dt
import hashlib
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import pytest

from flows.inbox import InboxFile
from flows.night import NightlySummary
from flows.night.plans import (
    IngestPlan,
    hash_inbox,
    ingest_chunks,
    plan_analysis,
    plan_ingest,
    plan_load,
    tally_analysis,
    tally_ingest,
    tally_plan,
    tally_recognised,
)

META = {"patient_id": "p1", "recorded_on": dt.date(2025, 3, 4), "prescribed_exercise": None, "notes": None}


def good(name: str) -> InboxFile:
    return InboxFile(Path("/inbox/p1") / name, meta=dict(META))


def bad(name: str, error: str) -> InboxFile:
    return InboxFile(Path("/inbox") / name, error=error)


def sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def never_in_lake(session_id: str) -> bool:
    return False


def nothing_known(source_path: str, sha256: str | None) -> str | None:
    return None


# ------------------------------------------------------------------------------ hashing


def test_hash_inbox_hashes_every_file_and_marks_unreadable_ones(tmp_path):
    a = tmp_path / "p1" / "2025-03-04.bvh"
    a.parent.mkdir()
    a.write_bytes(b"HIERARCHY")
    top = tmp_path / "top.bvh"
    top.write_bytes(b"misfiled")
    link = tmp_path / "link.bvh"
    link.symlink_to(a)
    found = [InboxFile(a, meta=dict(META)), InboxFile(tmp_path / "p1" / "2025-03-05.bvh", meta=dict(META)),
             InboxFile(top, error="top level"), InboxFile(link, error="symbolic link")]  # fmt: skip
    got = hash_inbox(found)
    # a misfiled file's error row names its bytes; a symbolic link is never followed
    assert got == {str(a): hashlib.sha256(b"HIERARCHY").hexdigest(), str(tmp_path / "p1" / "2025-03-05.bvh"): None,
                   str(top): hashlib.sha256(b"misfiled").hexdigest()}  # fmt: skip


# ------------------------------------------------------------------------------ plan ingest


def test_plan_ingest_new_files_are_ingested_in_order():
    found = [good("2025-03-04.bvh"), good("2025-03-05.bvh")]
    hashes = {str(f.path): sha(f.path.name) for f in found}
    plan = plan_ingest(found, hashes, in_lake=never_in_lake, known_error=nothing_known)
    assert plan == IngestPlan(to_ingest=[{"path": str(f.path), "meta": META} for f in found])


def test_plan_ingest_layout_error_is_recorded_once():
    found = [bad("top.bvh", "/inbox/top.bvh: recording at the inbox top level")]
    plan = plan_ingest(found, {}, in_lake=never_in_lake, known_error=nothing_known)
    assert plan.failed == 1 and plan.problems == [found[0].error]
    assert plan.new_errors == [("/inbox/top.bvh", found[0].error)] and plan.to_ingest == []
    # the same error already in errors/ (keyed by path, no bytes): failed, not recorded again
    asked = []

    def known(src, sha256):
        asked.append((src, sha256))
        return found[0].error

    again = plan_ingest(found, {}, in_lake=never_in_lake, known_error=known)
    assert asked == [("/inbox/top.bvh", None)]
    assert again.failed == 1 and again.new_errors == [] and again.problems == [found[0].error]
    # a different error recorded earlier for that path: the new one is recorded
    changed = plan_ingest(found, {}, in_lake=never_in_lake, known_error=lambda s, h: "older error")
    assert changed.new_errors == [("/inbox/top.bvh", found[0].error)]


def test_plan_ingest_known_bytes_and_duplicates_are_not_parsed():
    a, b, c = good("2025-03-04.bvh"), good("2025-03-05.bvh"), good("2025-03-06.bvh")
    hashes = {str(a.path): sha("x"), str(b.path): sha("x"), str(c.path): sha("in lake")}
    plan = plan_ingest([a, b, c], hashes, in_lake=lambda sid: sid == sha("in lake")[:16], known_error=nothing_known)
    assert plan.to_ingest == [{"path": str(a.path), "meta": META}]  # first path in sorted order wins
    assert plan.already_known == 2 and plan.failed == 0 and plan.new_errors == []


def test_plan_ingest_lake_asked_by_session_id():
    a = good("2025-03-04.bvh")
    asked = []
    plan_ingest([a], {str(a.path): sha("a")}, in_lake=lambda sid: asked.append(sid) or False, known_error=nothing_known)
    assert asked == [sha("a")[:16]]


def test_plan_ingest_known_failure_with_same_bytes_is_not_parsed_again():
    a = good("2025-03-04.bvh")
    h = sha("broken")
    errors = {(str(a.path), h): "/inbox/p1/2025-03-04.bvh:7: bad channel count"}
    plan = plan_ingest([a], {str(a.path): h}, in_lake=never_in_lake, known_error=lambda s, x: errors.get((s, x)))
    assert plan.to_ingest == [] and plan.failed == 1 and plan.new_errors == []
    assert plan.problems == ["/inbox/p1/2025-03-04.bvh:7: bad channel count (known)"]
    # other bytes at that path: parsed again
    other = plan_ingest([a], {str(a.path): sha("fixed")}, in_lake=never_in_lake, known_error=lambda s, x: errors.get((s, x)))
    assert other.to_ingest == [{"path": str(a.path), "meta": META}] and other.failed == 0


def test_plan_ingest_unreadable_file_goes_to_ingest_which_records_why():
    a = good("2025-03-04.bvh")
    plan = plan_ingest([a], {str(a.path): None}, in_lake=pytest.fail, known_error=pytest.fail)
    assert plan.to_ingest == [{"path": str(a.path), "meta": META}]


def test_tally_plan_counts_new_errors_as_failed_new():
    s = NightlySummary(files_seen=4)
    tally_plan(s, IngestPlan(new_errors=[("a", "e")], already_known=2, failed=3, problems=["p"]))
    assert (s.failed, s.failed_new, s.already_known, s.problems) == (3, 1, 2, ["p"])


# ------------------------------------------------------------------------------ ingest


@pytest.mark.parametrize("n_items, n_workers, sizes", [
    (0, 2, []),
    (1, 2, [1]),
    (8, 2, [1] * 8),
    (9, 2, [2, 2, 2, 2, 1]),
    (100, 2, [13] * 7 + [9]),
    (5, 0, [2, 2, 1]),  # no worker count yet: as if one
])  # fmt: skip
def test_ingest_chunks_about_four_per_worker(n_items, n_workers, sizes):
    items = [{"path": str(i)} for i in range(n_items)]
    chunks = ingest_chunks(items, n_workers)
    assert [len(c) for c in chunks] == sizes
    assert [x for c in chunks for x in c] == items  # every file once, in order


def test_tally_ingest():
    s, tasks = NightlySummary(), Counter()
    tally_ingest(s, [
        {"status": "ok", "new": True, "error": None, "seconds": 1.0, "cpu": 0.75},
        {"status": "ok", "new": False, "error": None, "seconds": 0.5, "cpu": 0.25},
        {"status": "failed", "new": False, "error": "x.bvh:3: bad", "seconds": 0.25},  # an older worker: no cpu
    ], tasks)  # fmt: skip
    assert (s.ingested_new, s.already_known, s.failed, s.failed_new) == (1, 1, 1, 1)
    assert s.problems == ["x.bvh:3: bad"] and tasks == {"ingest": 1.75, "ingest_cpu": 1.0}


# ------------------------------------------------------------------------------ analysis


def test_plan_analysis_skips_sessions_analysed_at_this_version():
    sessions = ["a" * 16, "b" * 16, "c" * 16]
    plan = plan_analysis(sessions, {"a" * 16})
    assert plan.new == ["b" * 16, "c" * 16] and plan.backlog == [] and plan.waiting == 0
    assert plan_analysis([], {"a" * 16}).new == []


def test_plan_analysis_puts_new_sessions_first_and_takes_the_backlog_newest_first():
    """Issue 21: a session analysed only at an older version waits in the backlog; a budget of
    sessions a night takes the newest recordings first; new sessions are never held back."""
    import datetime as dt

    ids = [f"{k:016x}" for k in range(8)]
    older = {s: ["v0"] for s in ids[:6]}  # six analysed at the previous version
    day = {s: dt.date(2025, 1, 1) + dt.timedelta(days=k) for k, s in enumerate(ids)}
    day[ids[2]] = None  # a plain ingest, no date: last
    plan = plan_analysis(ids, {ids[0]}, older, recorded_on=day, backlog_budget=3)
    assert plan.new == ids[6:]
    assert plan.backlog == [ids[5], ids[4], ids[3]] and plan.waiting == 2
    everything = plan_analysis(ids, {ids[0]}, older, recorded_on=day)
    assert everything.backlog == [ids[5], ids[4], ids[3], ids[1], ids[2]] and everything.waiting == 0
    assert plan_analysis(ids, {ids[0]}, older, recorded_on=day, backlog_budget=0).waiting == 5
    # a backlog session that failed at tonight's version is not tried again (nor waiting)
    failed = {ids[5]: {"kind": "error"}}
    plan = plan_analysis(ids, {ids[0]}, older, failed, recorded_on=day, backlog_budget=3)
    assert plan.backlog == [ids[4], ids[3], ids[1]] and plan.waiting == 1 and plan.known_failures == 1


def test_load_targets_are_tonights_version_else_the_stored_one():
    from flows.night.plans import load_targets

    asked = []

    def newest(s, versions):
        asked.append(s)
        return max(versions)

    got = load_targets("v2", {"a", "b"}, {"b": ["v1"], "c": ["v1"], "d": ["v0", "v1"]}, newest)
    assert got == {"a": "v2", "b": "v2", "c": "v1", "d": "v1"}
    assert load_targets(None, set(), {"c": ["v1"]}, newest) == {"c": "v1"}


def test_tally_analysis_records_successes_and_failures():
    s, tasks, done = NightlySummary(), Counter(), set()
    tally_analysis(s, {"session_id": "a" * 16, "exercise": "squat", "n_frames": 9, "error": None,
                       "seconds": {"read": 1.0, "analyse": 2.0}}, done, tasks)  # fmt: skip
    tally_analysis(s, {"session_id": "b" * 16, "exercise": None, "n_frames": 9, "error": None,
                       "seconds": {"read": 0.5}}, done, tasks, backlog=True)  # fmt: skip
    tally_analysis(s, {"session_id": "c" * 16, "error": "ValueError: no", "seconds": {}}, done, tasks)
    assert s.analysed == 2 and s.analysis_failed == 1 and s.backlog_analysed == 1
    assert done == {"a" * 16, "b" * 16}
    assert s.problems == [f"session {'c' * 16}: analysis failed: ValueError: no"]
    assert tasks == {"read": 1.5, "analyse": 2.0}
    tally_recognised(s)
    assert s.recognised == {"squat": 1} and s.not_recognised == 1


# ------------------------------------------------------------------------------ load


def test_plan_load_everything_when_the_warehouse_cannot_be_asked():
    assert plan_load(["a", "b"], None, {}) == ["a", "b"]


def test_plan_load_new_and_changed_sessions_only():
    sessions = ["new", "same", "tonight", "killed", "other_model", "unanalysed", "backlog"]
    state = {
        "same": ("v1", "default"),
        "tonight": ("v0", "default"),  # analysed tonight with v1
        "killed": (None, None),  # analysed by a killed run, never loaded
        "other_model": ("vp", "paper"),
        "unanalysed": (None, None),  # no results in the lake: nothing to load
        "backlog": ("v0", "default"),  # waits for re-analysis: keeps v0
    }
    targets = {"same": "v1", "tonight": "v1", "killed": "v1", "other_model": "v1", "backlog": "v0"}
    assert plan_load(sessions, state, targets) == ["new", "tonight", "killed", "other_model"]


def test_plan_load_without_a_library_loads_only_new_sessions():
    assert plan_load(["a", "b"], {"a": (None, None)}, {}) == ["b"]


# ------------------------------------------------------------------------------ state and library


def test_plan_ingest_reports_an_unreadable_errors_file_and_handles_the_file_as_new():
    from pipeline.errors import PipelineError

    a, b = good("2025-03-04.bvh"), bad("top.bvh", "/inbox/top.bvh: top level")

    def corrupt(src, sha256):
        raise PipelineError(f"errors file of {src} cannot be read")

    plan = plan_ingest([a, b], {str(a.path): sha("a")}, in_lake=never_in_lake, known_error=corrupt)
    assert plan.to_ingest == [{"path": str(a.path), "meta": META}]
    assert plan.new_errors == [("/inbox/top.bvh", b.error)] and plan.failed == 1
    assert plan.problems == [f"errors file of {a.path} cannot be read", b.error, "errors file of /inbox/top.bvh cannot be read"]


def test_known_error_reads_errors_and_raises_for_a_corrupt_file(tmp_path):
    from flows.state import UnreadableFileError, known_error
    from pipeline.lake import write_error

    lake = tmp_path / "lake"
    assert known_error(lake, "/inbox/x.bvh", None) is None  # no lake yet
    p = write_error(lake, "/inbox/x.bvh", "x: broken", sha256=sha("x"))
    assert known_error(lake, "/inbox/x.bvh", sha("x")) == "x: broken"
    assert known_error(lake, "/inbox/y.bvh", sha("x")) is None  # same bytes, other path
    p.write_bytes(b"not parquet")
    with pytest.raises(UnreadableFileError, match="errors file cannot be read"):
        known_error(lake, "/inbox/x.bvh", sha("x"))


def test_open_library_records_why_it_cannot_load(tmp_path):
    from flows.night.steps import open_library

    s = NightlySummary()
    assert open_library(str(tmp_path), s) is None
    assert s.library_error.startswith("LibraryError: ") and "no <exercise>.bvh templates" in s.library_error
    assert s.problems == [f"template library not loaded, nothing analysed: {tmp_path}: no <exercise>.bvh templates (or <exercise>/*.bvh takes) found"]
    assert not s.ok


# ------------------------------------------------------------------------------ issue 12


def test_plan_ingest_a_moved_recording_follows_its_file():
    """Moving a misfiled recording to the right patient folder was silently ignored (ingest is
    keyed by content, so the first metadata stuck)."""
    f = InboxFile(Path("/inbox/p2/2025-03-04.bvh"), meta={**META, "patient_id": "p2"})
    h = sha("rec")
    row = {"source_path": "/inbox/p1/2025-03-04.bvh", **META}  # where the lake saw it first
    plan = plan_ingest([f], {str(f.path): h}, in_lake=lambda sid: True, known_error=nothing_known,
                       lake_rows={h[:16]: row})  # fmt: skip
    assert plan.already_known == 1 and plan.to_ingest == []
    assert plan.to_update == [(h[:16], str(f.path), f.meta)] and plan.ok_paths == {str(f.path)}


def test_plan_ingest_a_sidecar_added_later_updates_the_metadata():
    f = InboxFile(Path("/inbox/p1/2025-03-04.bvh"), meta={**META, "notes": "left knee"})
    h = sha("rec")
    row = {"source_path": str(f.path), **META}
    plan = plan_ingest([f], {str(f.path): h}, in_lake=lambda sid: True, known_error=nothing_known,
                       lake_rows={h[:16]: row})  # fmt: skip
    assert plan.to_update == [(h[:16], str(f.path), f.meta)]
    same = plan_ingest([good("2025-03-04.bvh")], {"/inbox/p1/2025-03-04.bvh": h}, in_lake=lambda sid: True,
                       known_error=nothing_known, lake_rows={h[:16]: row})  # fmt: skip
    assert same.to_update == []  # nothing changed: nothing written


def test_plan_ingest_copies_keep_the_place_the_lake_knows():
    """The same bytes at two places: the lake's own place stays while it is one of them (no
    flapping); when it is gone, the first in sorted order is the current place."""
    a = InboxFile(Path("/inbox/p1/2025-03-04.bvh"), meta=dict(META))
    b = InboxFile(Path("/inbox/p2/2025-03-04.bvh"), meta={**META, "patient_id": "p2"})
    h = sha("rec")
    hashes = {str(a.path): h, str(b.path): h}
    kept = plan_ingest([a, b], hashes, in_lake=lambda sid: True, known_error=nothing_known,
                       lake_rows={h[:16]: {"source_path": str(b.path), **b.meta}})  # fmt: skip
    assert kept.to_update == [] and kept.already_known == 2
    gone = plan_ingest([a, b], hashes, in_lake=lambda sid: True, known_error=nothing_known,
                       lake_rows={h[:16]: {"source_path": "/inbox/old/2025-03-04.bvh", **META}})  # fmt: skip
    assert gone.to_update == [(h[:16], str(a.path), a.meta)]


def test_plan_stale_errors():
    """A stale ingest_errors row for a path that now ingests cleanly is cleared, and so is one
    of bytes now in the lake whose path is gone; the others stay."""
    from flows.night.plans import plan_stale_errors

    rows = [
        {"file": "e1", "source_path": "/inbox/p1/a.bvh", "sha256": sha("old bytes")},  # fixed in place
        {"file": "e2", "source_path": "/inbox/top.bvh", "sha256": sha("rec")},  # moved to its folder
        {"file": "e3", "source_path": "/inbox/top2.bvh", "sha256": sha("rec")},  # still there
        {"file": "e4", "source_path": "/inbox/p1/b.bvh", "sha256": None},  # still unreadable
        {"file": "e5", "source_path": "/inbox/gone.bvh", "sha256": sha("never ingested")},
    ]
    got = plan_stale_errors(rows, ok_paths={"/inbox/p1/a.bvh"}, lake_shas={sha("rec")[:16]},
                            inbox_paths={"/inbox/p1/a.bvh", "/inbox/top2.bvh", "/inbox/p1/b.bvh"})  # fmt: skip
    assert got == ["e1", "e2"]


def test_plan_analysis_skips_recorded_failures_unless_a_budget_grew():
    """An analysis that can never succeed was retried every night."""
    s = ["a" * 16, "b" * 16, "c" * 16, "d" * 16]
    failed = {
        "a" * 16: {"kind": "error", "memory_budget_mb": 100, "time_budget_s": 10.0},
        "b" * 16: {"kind": "memory", "memory_budget_mb": 100, "time_budget_s": 10.0},
        "c" * 16: {"kind": "time", "memory_budget_mb": 100, "time_budget_s": 10.0},
    }

    def new(**budgets):
        return plan_analysis(s, set(), {}, failed, **budgets).new

    assert new(memory_budget_mb=100, time_budget_s=10.0) == ["d" * 16]
    assert plan_analysis(s, set(), {}, failed, memory_budget_mb=100, time_budget_s=10.0).known_failures == 3
    assert new(memory_budget_mb=200, time_budget_s=10.0) == ["b" * 16, "d" * 16]
    assert new(memory_budget_mb=100, time_budget_s=60.0) == ["c" * 16, "d" * 16]
    assert new(memory_budget_mb=None, time_budget_s=10.0) == ["b" * 16, "d" * 16]


def test_tally_analysis_recorded_failures_keep_the_night_ok():
    from flows.night import summary_ok

    s, tasks, done = NightlySummary(), Counter(), set()
    tally_analysis(s, {"session_id": "b" * 16, "error": None, "exercise": "squat", "seconds": {}}, done, tasks)
    tally_analysis(s, {"session_id": "c" * 16, "error": "LibraryError: no joint in common", "kind": "error",
                       "recorded": True, "seconds": {}}, done, tasks)  # fmt: skip
    assert s.analysis_failed == s.analysis_errors_new == 1 and s.ok
    assert "recorded in analysis_errors" in s.problems[0]
    tally_analysis(s, {"session_id": "d" * 16, "error": "OSError: lake gone", "kind": None, "recorded": False,
                       "seconds": {}}, done, tasks)  # fmt: skip
    assert s.analysis_failed == 2 and not s.ok  # not recorded: tried again next night, exit 1
    assert not summary_ok({"library_error": None, "fatal": "the lake cannot be written", "analysis_failed": 0})
    assert summary_ok({"library_error": None, "fatal": None, "analysis_failed": 0})


def test_plan_load_includes_sessions_whose_metadata_changed():
    state = {"a": ("v1", "default"), "b": ("v1", "default")}
    targets = {"a": "v1", "b": "v1"}
    assert plan_load(["a", "b"], state, targets) == []
    assert plan_load(["a", "b"], state, targets, changed=["b"]) == ["b"]


def test_a_night_that_finds_another_running_ends_with_fatal(tmp_path):
    """A scheduled run (vtrainer serve) that starts while the previous one still runs ends at
    once, its summary saying why, instead of doing the work twice."""
    import subprocess
    import sys
    import time

    from flows.night import night

    repo = Path(__file__).resolve().parents[2]
    ready = tmp_path / "held"
    code = ("import sys, time; sys.path.insert(0, sys.argv[1]); from flows.lock import night_lock\n"
            "with night_lock(sys.argv[2], sys.argv[3]):\n    open(sys.argv[4], 'w').write('x'); time.sleep(60)")  # fmt: skip
    holder = subprocess.Popen([sys.executable, "-c", code, str(repo), str(tmp_path / "w.duckdb"), str(tmp_path / "lake"), str(ready)])
    try:
        deadline = time.monotonic() + 60
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        s = night(str(tmp_path / "inbox"), str(tmp_path / "templates"), str(tmp_path / "lake"), str(tmp_path / "w.duckdb"),
                  prefect=False)  # fmt: skip
    finally:
        holder.kill()
        holder.wait(timeout=30)
    assert s["fatal"].startswith(f"another night (pid {holder.pid}") and s["files_seen"] == 0


def test_a_night_whose_every_input_failed_is_not_ok():
    """Issue 13: every inbox file an ingest error, or every analysis tried tonight failed
    (recorded or not), with at least one: not ok, with a one-line reason; some good input: ok."""
    from flows.night import every_input_failed, summary_ok

    base = {"library_error": None, "fatal": None}
    all_bad = {**base, "files_seen": 3, "failed": 3, "ingested_new": 0, "already_known": 0}
    assert every_input_failed(all_bad) == "every input failed: all 3 inbox file(s) are ingest errors (see ingest_errors)"
    assert not summary_ok(all_bad)
    assert summary_ok({**all_bad, "ingested_new": 1}) and summary_ok({**all_bad, "already_known": 1})
    s = NightlySummary(files_seen=1, already_known=1)
    tally_analysis(s, {"session_id": "c" * 16, "error": "analysis refused: needs about 9 MiB", "kind": "memory",
                       "recorded": True, "seconds": {}}, set(), Counter())  # fmt: skip
    assert not s.ok and "every input failed: all 1 analysis(es) tried tonight failed" in s.format()
    assert "\n" not in every_input_failed(asdict(s))
    tally_analysis(s, {"session_id": "b" * 16, "error": None, "exercise": "squat", "seconds": {}}, set(), Counter())
    assert s.ok and every_input_failed(asdict(s)) is None
    # nothing to do is not a failure: an empty inbox, or only sessions analysed before
    assert summary_ok({**base, "files_seen": 0}) and summary_ok({**base, "files_seen": 2, "already_known": 2})


def test_results_in_lake_lists_the_version_and_reads_one_file(tmp_path):
    """The night's ``done``: every complete analysis of the version by its file name (the
    version fixes the model, read from one file), nothing for another version or a half-written
    file; a year of sessions is not read every night."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from flows.state import results_in_lake

    folder = tmp_path / "results" / "recognitions" / "v1"
    folder.mkdir(parents=True)
    ids = [hashlib.sha256(str(i).encode()).hexdigest()[:16] for i in range(3)]
    for sid in ids:
        pq.write_table(pa.table({"session_id": [sid], "model": ["paper"]}), folder / f"{sid}.parquet")
    (folder / f".{ids[0]}.parquet.tmp-x1y2").write_bytes(b"half")  # a write in progress
    (folder / "notes.parquet").write_bytes(b"not a session")
    assert results_in_lake(tmp_path, "v1") == dict.fromkeys(ids, "paper")
    assert results_in_lake(tmp_path, "v2") == {}
    (tmp_path / "results" / "recognitions" / "v3").mkdir()
    assert results_in_lake(tmp_path, "v3") == {}
