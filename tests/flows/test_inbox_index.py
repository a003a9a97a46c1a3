"""Issue 13: the inbox index, so a night re-hashes only new or changed files."""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import pytest

import flows.night.plans as nightly
from flows.inbox import discover
from pipeline.errors import PipelineError
from pipeline.inbox_index import INDEX_NAME, index_path, read_index, write_index


def _old(path: Path, seconds_ago: float = 3600.0) -> None:
    t = time.time_ns() - int(seconds_ago * 1e9)
    os.utime(path, ns=(t, t))


@pytest.fixture
def counted(monkeypatch):
    calls: list[str] = []
    real = nightly.file_sha256

    def counting(path, **kw):
        calls.append(str(path))
        return real(path, **kw)

    monkeypatch.setattr(nightly, "file_sha256", counting)
    return calls


def _inbox(tmp_path: Path) -> Path:
    inbox = tmp_path / "inbox"
    (inbox / "p001").mkdir(parents=True)
    for name, text in (("2025-03-03.bvh", "HIERARCHY a\n"), ("2025-03-04.bvh", "HIERARCHY b\n")):
        (inbox / "p001" / name).write_text(text)
        _old(inbox / "p001" / name)
    return inbox


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_an_unchanged_file_is_not_read_again_and_a_changed_one_is(tmp_path, counted):
    inbox = _inbox(tmp_path)
    a, b = inbox / "p001" / "2025-03-03.bvh", inbox / "p001" / "2025-03-04.bvh"
    index: dict = {}
    first = nightly.hash_inbox(discover(inbox), index=index)
    assert sorted(counted) == [str(a), str(b)] and first == {str(a): sha(a), str(b): sha(b)}
    lake_file = index_path(tmp_path / "lake")
    assert lake_file.name == INDEX_NAME
    write_index(lake_file, index, file_mode=0o640, dir_mode=0o750)
    assert oct(lake_file.stat().st_mode & 0o777) == "0o640" and not list(lake_file.parent.glob(".*tmp*"))

    # the next night: nothing read, the same hashes
    counted.clear()
    stats = nightly.Counter()
    index = read_index(lake_file)
    assert nightly.hash_inbox(discover(inbox), index=index, stats=stats) == first
    assert counted == [] and stats == {"from_index": 2}

    # a changed file (new bytes, new mtime) is read again; a touched one too; the other is not
    a.write_text("HIERARCHY changed\n")
    _old(a, 1800)
    counted.clear()
    got = nightly.hash_inbox(discover(inbox), index=index)
    assert counted == [str(a)] and got[str(a)] == sha(a) != first[str(a)] and got[str(b)] == first[str(b)]
    _old(b, 1700)  # same bytes, another mtime
    counted.clear()
    nightly.hash_inbox(discover(inbox), index=index)
    assert counted == [str(b)]
    # the same size, another content, another mtime: read again
    b.write_text("HIERARCHY c\n")
    _old(b, 1600)
    counted.clear()
    assert nightly.hash_inbox(discover(inbox), index=index)[str(b)] == sha(b) and counted == [str(b)]

    # a file gone leaves the index; a file written this very moment is hashed but not kept
    a.unlink()
    fresh = inbox / "p001" / "2025-03-05.bvh"
    fresh.write_text("HIERARCHY new\n")
    counted.clear()
    nightly.hash_inbox(discover(inbox), index=index)
    assert counted == [str(fresh)] and set(index) == {str(b)}
    counted.clear()
    nightly.hash_inbox(discover(inbox), index=index)
    assert counted == [str(fresh)]


def test_without_an_index_every_file_is_hashed_as_before(tmp_path, counted):
    inbox = _inbox(tmp_path)
    for _ in range(2):
        nightly.hash_inbox(discover(inbox))
    assert len(counted) == 4


def test_a_missing_or_broken_index(tmp_path):
    assert read_index(tmp_path / "none.json") == {}
    bad = tmp_path / INDEX_NAME
    bad.write_text("{not json")
    with pytest.raises(PipelineError) as exc:
        read_index(bad)
    assert str(bad) in str(exc.value) and "\n" not in str(exc.value) and "every inbox file is hashed" in str(exc.value)
    bad.write_text('{"format": 99, "files": []}')
    with pytest.raises(PipelineError, match="not an inbox index"):
        read_index(bad)
