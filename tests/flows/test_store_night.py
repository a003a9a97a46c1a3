"""Issue 13 (store): a night's paths, its exit status, the inbox index and reload size.

- relative ``--inbox``/``--lake``/``--warehouse``/``--templates`` resolve against the caller's
  working directory, never a Dask worker's (workers here are made to start in another folder,
  as ``dask worker`` processes on an external cluster do);
- a night whose every input failed exits non-zero with a one-line reason; one with some good
  inputs exits 0.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from flows.cli import main

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


@pytest.fixture(autouse=True)
def _env(monkeypatch, tmp_path):
    for k in list(os.environ):
        if k.startswith(("PREFECT_API", "VTRAINER_")):
            monkeypatch.delenv(k)
    monkeypatch.setenv("PREFECT_HOME", str(tmp_path / "prefect-home"))


def _clinic(root: Path) -> dict:
    from flows.demo_clinic import make_demo_clinic

    return make_demo_clinic(root, n_patients=1, n_weeks=1, seed=3)


def test_relative_paths_resolve_against_the_callers_folder_not_the_workers(tmp_path, monkeypatch, capsys):
    manifest = _clinic(tmp_path / "clinic")
    good = [e for e in manifest["sessions"] if not e["bad"]]
    assert good
    # every worker process starts in another folder (as `dask worker` on another machine does)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    preload = tmp_path / "chdir_preload.py"
    preload.write_text(f"import os\nos.chdir({str(elsewhere)!r})\n")
    monkeypatch.setenv("DASK_DISTRIBUTED__WORKER__PRELOAD", json.dumps([str(preload)]))
    monkeypatch.chdir(tmp_path)
    rc = main(["nightly", "--inbox", "clinic/inbox", "--templates", "clinic/templates", "--lake", "clinic/lake",
               "--warehouse", "clinic/clinic.duckdb", "--workers", "1", "--no-site", "--json"])  # fmt: skip
    out = capsys.readouterr().out
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["ingested_new"] == len(good), out
    assert summary["analysed"] == len(good), out
    assert rc == 0, out
    assert not list(elsewhere.iterdir())  # nothing written beside the workers


def test_flow_parameters_are_absolute_against_the_callers_folder(tmp_path, monkeypatch):
    from flows.cli import build_parser
    from flows.commands.nightly import flow_parameters

    monkeypatch.chdir(tmp_path)
    args = build_parser().parse_args(["nightly", "--inbox", "in", "--templates", "t", "--lake", "a/../lake",
                                      "--warehouse", "w.duckdb"])  # fmt: skip
    got = flow_parameters(args)
    assert got["inbox"] == str(tmp_path / "in") and got["templates"] == str(tmp_path / "t")
    assert got["lake"] == str(tmp_path / "lake") and got["warehouse"] == str(tmp_path / "w.duckdb")
    args = build_parser().parse_args(["nightly", "--lake", "s3://bucket/lake", "--warehouse", "w.duckdb"])
    assert flow_parameters(args)["lake"] == "s3://bucket/lake"


def test_a_night_whose_every_file_failed_exits_non_zero_with_one_line(tmp_path, capsys):
    """Every inbox file an ingest error: exit 1 and one line saying so (a night with some good
    files beside a bad one exits 0: the relative-paths night above)."""
    from flows.demo_clinic import make_demo_clinic

    make_demo_clinic(tmp_path, n_patients=1, n_weeks=1, seed=3)
    inbox = tmp_path / "inbox"
    for p in inbox.rglob("*"):
        if p.is_file():
            p.unlink()
    (inbox / "p001" / "2025-03-03.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")  # truncated
    (inbox / "top-level.bvh").write_text("HIERARCHY\n")  # outside the layout
    rc = main(["nightly", "--inbox", str(inbox), "--templates", str(tmp_path / "templates"), "--lake", str(tmp_path / "lake"),
               "--warehouse", str(tmp_path / "clinic.duckdb"), "--workers", "1", "--no-site"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [ln for ln in err.splitlines() if ln.startswith("nightly:")]
    assert lines == ["nightly: every input failed: all 2 inbox file(s) are ingest errors (see ingest_errors)"], err


def test_a_second_night_reads_only_new_or_changed_inbox_files(tmp_path, capsys):
    """The inbox index in the lake: a night over an unchanged inbox hashes nothing; a changed
    file is hashed (and ingested) again. (No template library: the nights only ingest.)"""
    import time

    from flows.demo_clinic import make_demo_clinic
    from pipeline.inbox_index import index_path, read_index

    manifest = make_demo_clinic(tmp_path, n_patients=1, n_weeks=1, seed=3)
    files = sorted((tmp_path / "inbox").rglob("*.bvh"))
    old = time.time_ns() - 3600 * 10**9
    for p in files:
        os.utime(p, ns=(old, old))
    (tmp_path / "empty-templates").mkdir()

    def night() -> dict:
        main(["nightly", "--inbox", str(tmp_path / "inbox"), "--templates", str(tmp_path / "empty-templates"),
              "--lake", str(tmp_path / "lake"), "--warehouse", str(tmp_path / "clinic.duckdb"), "--workers", "1",
              "--no-site", "--json"])  # fmt: skip
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

    good = [e for e in manifest["sessions"] if not e["bad"]]
    s1 = night()
    assert s1["inbox_hashing"] == {"hashed": len(files), "from_index": 0} and s1["ingested_new"] == len(good)
    assert set(read_index(index_path(tmp_path / "lake"))) == {str(p) for p in files}
    s2 = night()
    assert s2["inbox_hashing"] == {"hashed": 0, "from_index": len(files)}, s2
    assert s2["ingested_new"] == 0 and s2["already_known"] == len(good) and s2["failed"] == len(files) - len(good)
    changed = tmp_path / good[0]["path"]
    changed.write_bytes(changed.read_bytes().rstrip(b"\n") + b"\n\n")  # the same motion, other bytes
    os.utime(changed, ns=(old + 10**9, old + 10**9))
    s3 = night()
    assert s3["inbox_hashing"] == {"hashed": 1, "from_index": len(files) - 1}, s3
    assert s3["ingested_new"] == 1, s3
