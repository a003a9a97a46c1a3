"""The lake addressed by an fsspec URL: ``memory://`` in process, ``file://`` across Dask workers.

- ``memory://``: ingest (good and bad files), exact read-back, analysis results and their
  completion marker, ``list_sessions``, ingest errors; and the warehouse loaded from a
  memory lake equals the one loaded from a local lake with the same files.
- ``file://``: the whole nightly flow (Prefect + Dask worker processes) gives the same
  warehouse as the plain path.
"""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.analysis import analyse_session
from pipeline.bvh import read_bvh
from pipeline.bvh_write import write_bvh
from pipeline.lake import (
    ingest_file,
    list_sessions,
    read_motion,
    read_session,
    result_path,
    results_complete,
    session_exists,
    write_error,
    write_results,
    write_table_atomic,
)
from pipeline.storage import LakeFS, is_url, lake_root
from pipeline.synth import EXERCISES, make_session, make_template
from pipeline.templates import load_library
from tests.unit.test_bvh import SMALL

pytestmark = pytest.mark.filterwarnings(
    "ignore:The opentelemetry._logs module is deprecated:DeprecationWarning"
)


@pytest.fixture
def mem_lake():
    """A fresh ``memory://`` lake root, removed afterwards (the memory store is global)."""
    import fsspec

    url = f"memory://vtrainer-test-{uuid.uuid4().hex[:12]}/lake"
    yield url
    fs = fsspec.filesystem("memory")
    root = fs._strip_protocol(url).rsplit("/", 1)[0]
    if fs.exists(root):
        fs.rm(root, recursive=True)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("templates")
    for name in ("elbow_flexion", "squat"):
        write_bvh(make_template(EXERCISES[name], seed=1), root / f"{name}.bvh")
    return load_library(root)


def _bvh(tmp_path: Path, name: str, motion=None, text: str | None = None) -> Path:
    p = tmp_path / "in" / name
    p.parent.mkdir(parents=True, exist_ok=True)
    if motion is not None:
        write_bvh(motion, p)
    else:
        p.write_text(text)
    return p


# ------------------------------------------------------------------------ storage


def test_roots_resolve_local_paths_to_the_local_code_path(tmp_path):
    assert LakeFS(tmp_path).local and LakeFS(tmp_path).root == tmp_path
    f = LakeFS(f"file://{tmp_path}")
    assert f.local and f.root == tmp_path and f.fs is None
    m = LakeFS("memory://x/lake")
    assert (
        not m.local
        and m.root == "memory:///x/lake"
        and m.path("sessions", "a.parquet") == "memory:///x/lake/sessions/a.parquet"
    )
    assert is_url("s3://bucket/lake") and not is_url(tmp_path) and not is_url("data/lake")
    assert lake_root("s3://bucket/lake") == "s3://bucket/lake"  # Path would fold // into /
    assert lake_root("data/lake") == Path("data/lake")


def test_file_url_lake_writes_like_a_local_path(tmp_path):
    src = _bvh(tmp_path, "a.bvh", text=SMALL)
    r = ingest_file(src, f"file://{tmp_path / 'lake'}")
    assert r.status == "ok" and r.new
    assert list_sessions(tmp_path / "lake") == [r.session_id]
    assert not any(".tmp-" in p.name for p in (tmp_path / "lake").rglob("*"))


# ------------------------------------------------------------------------ memory://


def test_memory_lake_ingest_read_back_and_errors(tmp_path, mem_lake):
    m1, _ = make_session(EXERCISES["squat"], n_reps=2, seed=2)
    m2, _ = make_session(EXERCISES["elbow_flexion"], n_reps=2, seed=3)
    good = [
        _bvh(tmp_path, "a.bvh", m1),
        _bvh(tmp_path, "b.bvh", m2),
        _bvh(tmp_path, "small.bvh", text=SMALL),
    ]
    bad = _bvh(tmp_path, "bad.bvh", text="garbage\n")
    assert list_sessions(mem_lake) == []
    results = [ingest_file(p, mem_lake, meta={"patient_id": "P1"}) for p in good]
    assert all(r.status == "ok" and r.new for r in results)
    sids = sorted(r.session_id for r in results)
    assert list_sessions(mem_lake) == sids
    assert all(session_exists(mem_lake, s) for s in sids)
    for p, r in zip(good, results, strict=True):
        want = read_bvh(p)
        back = read_motion(mem_lake, r.session_id)
        assert back.skeleton.skeleton_id == want.skeleton.skeleton_id
        assert back.frame_time == want.frame_time and back.sha256 == want.sha256
        np.testing.assert_array_equal(back.values, want.values)
        assert read_session(mem_lake, r.session_id)["patient_id"] == "P1"
    again = ingest_file(good[0], mem_lake)
    assert again.status == "ok" and not again.new
    f = ingest_file(bad, mem_lake)
    assert f.status == "failed"
    fs = LakeFS(mem_lake)
    errs = fs.glob(fs.path("errors"))
    assert len(errs) == 1 and isinstance(errs[0], str) and errs[0].startswith("memory://")
    row = fs.read_table(errs[0]).to_pylist()[0]
    assert row["source_path"] == str(bad) and row["error"] == f.error
    p = write_error(mem_lake, "/x/y.bvh", "unreadable")
    assert isinstance(p, str) and p.startswith("memory://") and len(fs.glob(fs.path("errors"))) == 2
    # nothing but whole Parquet files under the root
    names = fs.fs.find(fs.root)
    assert names and all(n.endswith(".parquet") and ".tmp-" not in n for n in names)


def test_memory_lake_analysis_results(tmp_path, mem_lake, library):
    m, _ = make_session(EXERCISES["squat"], n_reps=2, seed=2)
    r = ingest_file(_bvh(tmp_path, "a.bvh", m), mem_lake)
    motion = read_motion(mem_lake, r.session_id)
    a = analyse_session(motion, library, session_id=r.session_id)
    assert not results_complete(mem_lake, a.analysis_version, r.session_id)
    paths = write_results(a, mem_lake)
    assert all(isinstance(p, str) and p.startswith("memory://") for p in paths)
    assert "/results/recognitions/" in paths[-1]  # written last: the completion marker
    assert results_complete(mem_lake, a.analysis_version, r.session_id)
    fs = LakeFS(mem_lake)
    for name, table in a.tables.items():
        p = result_path(mem_lake, name, a.analysis_version, r.session_id)
        assert fs.read_table(p).equals(table), name


def test_write_table_atomic_accepts_urls(mem_lake):
    import pyarrow as pa

    t = pa.table({"a": [1, 2]})
    out = write_table_atomic(t, f"{mem_lake}/x/t.parquet")
    assert out == LakeFS(mem_lake).path("x", "t.parquet")
    assert LakeFS(mem_lake).read_table(out).equals(t)


def test_warehouse_from_memory_lake_equals_local_lake(tmp_path, mem_lake):
    import fsspec

    from tests.integration.test_warehouse import LIB1, _specs, build_lake
    from tests.snapshots import assert_same, snapshot
    from warehouse.loader import load_batch, load_errors

    local = build_lake(tmp_path / "lake")
    fs = fsspec.filesystem("memory")
    root = LakeFS(mem_lake)
    for p in sorted(local.rglob("*.parquet")):
        with fs.open(root.path(*p.relative_to(local).parts), "wb") as f:
            f.write(p.read_bytes())
    ids = [s["session_id"] for s in _specs()]
    a = load_batch(tmp_path / "local.duckdb", local, ids, analysis_version=LIB1)
    b = load_batch(tmp_path / "memory.duckdb", mem_lake, ids, analysis_version=LIB1)
    assert a == b and a.analysed
    n_errors = load_errors(tmp_path / "local.duckdb", local)
    assert n_errors > 0 and load_errors(tmp_path / "memory.duckdb", mem_lake) == n_errors
    assert_same(snapshot(tmp_path / "local.duckdb"), snapshot(tmp_path / "memory.duckdb"))
    with pytest.raises(ValueError, match="not a folder"):
        load_batch(tmp_path / "x.duckdb", mem_lake + "-absent", [], analysis_version=LIB1)


# ------------------------------------------------------------------------ file:// nightly


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_nightly_with_file_url_lake_equals_plain_path(tmp_path, prefect_test_server):
    """A night on a ``file://`` lake as the Prefect flow (the URL a flow parameter) gives the
    warehouse and lake files of a night on the plain path on Dask alone; a second night on the URL
    finds nothing to do."""
    from flows.demo_clinic import make_demo_clinic
    from flows.night import run_nightly
    from tests.prefect_api import prefect_api
    from tests.snapshots import assert_same as same_warehouse
    from tests.snapshots import snapshot as wh_snapshot

    clinic = tmp_path / "clinic"
    make_demo_clinic(clinic, n_patients=1, n_weeks=1, seed=3)
    url = f"file://{tmp_path / 'url' / 'lake'}"
    out = {}
    for name, lake in (("plain", tmp_path / "plain" / "lake"), ("url", url)):
        with prefect_api(prefect_test_server) if name == "url" else contextlib.nullcontext():
            s = run_nightly(clinic / "inbox", clinic / "templates", lake, tmp_path / name / "clinic.duckdb",
                            workers=1)  # fmt: skip
        assert s["prefect"] is (name == "url")
        assert s["analysis_failed"] == 0 and s["analysed"] >= 2 and s["failed"] == 1, s["problems"]
        out[name] = s
    again = run_nightly(clinic / "inbox", clinic / "templates", url, tmp_path / "url" / "clinic.duckdb", workers=1)
    assert again["ingested_new"] == 0 and again["analysed"] == 0 and again["failed_new"] == 0
    assert out["plain"]["analysed"] == out["url"]["analysed"]
    same_warehouse(wh_snapshot(tmp_path / "plain" / "clinic.duckdb", timestamps=False),
                   wh_snapshot(tmp_path / "url" / "clinic.duckdb", timestamps=False))  # fmt: skip
    plain = sorted(
        p.relative_to(tmp_path / "plain" / "lake")
        for p in (tmp_path / "plain" / "lake").rglob("*.parquet")
    )
    url = sorted(
        p.relative_to(tmp_path / "url" / "lake")
        for p in (tmp_path / "url" / "lake").rglob("*.parquet")
    )
    assert plain == url and plain
    assert pq.read_table(tmp_path / "url" / "lake" / plain[0]).num_rows >= 1


def test_cli_and_settings_keep_lake_urls(tmp_path, mem_lake, monkeypatch, capsys):
    from flows.cli import main
    from flows.settings import get_settings

    src = _bvh(tmp_path, "a.bvh", text=SMALL)
    assert main(["ingest", str(src), "--lake", mem_lake]) == 0
    assert len(list_sessions(mem_lake)) == 1
    monkeypatch.setenv("VTRAINER_LAKE", mem_lake)
    assert get_settings().path("lake") == mem_lake
    monkeypatch.setenv("VTRAINER_LAKE", str(tmp_path / "lake"))
    assert get_settings().path("lake") == tmp_path / "lake"
    assert "memory://" in capsys.readouterr().out
