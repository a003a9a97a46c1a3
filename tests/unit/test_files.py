"""pipeline.files: the one atomic writer of patient data, and the writers that go through it."""

from __future__ import annotations

import os
import stat

import pandas as pd
import pytest

from pipeline.files import make_dirs, set_mode, write_atomic, write_bytes_atomic


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask_022():
    """The common default umask, which would leave files 0o644 and folders 0o755."""
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def test_write_bytes_atomic_modes_whatever_the_umask(tmp_path, umask_022):
    p = write_bytes_atomic(tmp_path / "a" / "b" / "f.bin", b"data")
    assert p == tmp_path / "a" / "b" / "f.bin" and p.read_bytes() == b"data"
    assert mode(p) == 0o660
    assert mode(tmp_path / "a") == mode(tmp_path / "a" / "b") == 0o770
    assert mode(write_bytes_atomic(tmp_path / "g.bin", b"", file_mode=0o600)) == 0o600
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a", "g.bin"]  # no temporary left


def test_write_atomic_replaces_whole_or_not_at_all(tmp_path):
    target = write_bytes_atomic(tmp_path / "f.bin", b"old")

    def half_then_fail(f):
        f.write(b"ne")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        write_atomic(target, half_then_fail)
    assert target.read_bytes() == b"old" and [x.name for x in tmp_path.iterdir()] == ["f.bin"]
    write_atomic(target, lambda f: f.write(b"new"))
    assert target.read_bytes() == b"new"


def test_make_dirs_keeps_existing_folders(tmp_path, umask_022):
    (tmp_path / "old").mkdir(mode=0o755)
    assert make_dirs(tmp_path / "old" / "new" / "x", 0o750) == tmp_path / "old" / "new" / "x"
    assert mode(tmp_path / "old") == 0o755
    assert mode(tmp_path / "old" / "new") == mode(tmp_path / "old" / "new" / "x") == 0o750
    make_dirs(tmp_path / "old", 0o700)  # already there: left alone
    assert mode(tmp_path / "old") == 0o755


def test_set_mode_only_when_present(tmp_path):
    assert set_mode(tmp_path / "absent.wal") is False
    (tmp_path / "w.wal").write_bytes(b"")
    assert set_mode(tmp_path / "w.wal", 0o640) is True and mode(tmp_path / "w.wal") == 0o640


def test_written_bvh_is_private(tmp_path, umask_022):
    from pipeline.bvh import read_bvh
    from pipeline.bvh_write import write_bvh
    from pipeline.synth import make_session

    motion, _ = make_session("squat", n_reps=1, seed=1)
    p = write_bvh(motion, tmp_path / "p1" / "2025-01-06.bvh")
    assert mode(p) == 0o660 and mode(tmp_path / "p1") == 0o770
    assert read_bvh(p).n_frames == motion.n_frames


def test_demo_inbox_is_private(tmp_path, umask_022):
    from flows.demo_clinic import make_demo_clinic

    manifest = make_demo_clinic(tmp_path / "clinic", n_patients=1, n_weeks=1, seed=3)
    files = [tmp_path / "clinic" / e["path"] for e in manifest["sessions"]]
    assert files and all(mode(f) == 0o660 for f in files)
    assert all(mode(f.parent) == 0o770 for f in files)


def test_written_report_is_private(tmp_path, umask_022):
    from pipeline import report

    sessions = pd.DataFrame({c: pd.Series([], dtype=object) for c in ("patient_id", "exercise", "recorded_on", "session_id")})
    p = report.write_progress_report(report.ProgressReportData("p1", sessions), tmp_path / "r" / "p1.html")
    assert mode(p) == 0o660 and mode(tmp_path / "r") == 0o770
    assert p.read_text(encoding="utf-8").startswith("<!")


# ------------------------------------------------------------------ reading inputs (issue 12, case 2)


def test_read_regular_refuses_a_fifo_without_blocking(tmp_path):
    """A FIFO in the inbox hung the night for ever (stuck opening the pipe): it is refused at once."""
    from pipeline.errors import InputFileError
    from pipeline.files import read_regular, sha256_regular

    fifo = tmp_path / "2025-03-04.bvh"
    os.mkfifo(fifo)
    with pytest.raises(InputFileError, match="FIFO"):
        read_regular(fifo, max_bytes=1 << 20)
    with pytest.raises(InputFileError, match="FIFO"):
        sha256_regular(fifo, max_bytes=1 << 20)


def test_read_regular_refuses_devices(tmp_path):
    """/dev/zero gave a MemoryError after 2.4 GB: a device is refused before any byte is read."""
    from pipeline.errors import InputFileError
    from pipeline.files import read_regular, sha256_regular

    with pytest.raises(InputFileError, match="character device"):
        read_regular("/dev/zero", max_bytes=1 << 30)
    with pytest.raises(InputFileError, match="character device"):
        sha256_regular("/dev/zero", max_bytes=1 << 30)
    with pytest.raises(InputFileError, match="folder"):
        read_regular(tmp_path, max_bytes=10)


def test_read_regular_counts_the_limit_while_reading():
    """``stat`` is not trusted: /proc files say 0 bytes and hold more."""
    from pipeline.errors import InputFileError
    from pipeline.files import read_regular, sha256_regular

    assert os.stat("/proc/self/maps").st_size == 0
    with pytest.raises(InputFileError, match="exceeds the size limit of 16 bytes"):
        read_regular("/proc/self/maps", max_bytes=16)
    with pytest.raises(InputFileError, match="exceeds the size limit of 16 bytes"):
        sha256_regular("/proc/self/maps", max_bytes=16)
    assert len(read_regular("/proc/self/maps", max_bytes=1 << 24)) > 16


def test_read_regular_reads_whole_files_up_to_the_limit(tmp_path):
    import hashlib

    from pipeline.errors import InputFileError
    from pipeline.files import read_regular, sha256_regular

    p = tmp_path / "f.bin"
    data = os.urandom(3 * (1 << 20) + 17)  # more than one read chunk
    p.write_bytes(data)
    assert read_regular(p, max_bytes=len(data)) == data
    assert sha256_regular(p, max_bytes=len(data)) == hashlib.sha256(data).hexdigest()
    with pytest.raises(InputFileError, match=f"exceeds the size limit of {len(data) - 1} bytes"):
        read_regular(p, max_bytes=len(data) - 1)
    with pytest.raises(InputFileError, match="cannot read file"):
        read_regular(tmp_path / "missing.bin", max_bytes=10)
    (tmp_path / "empty.bin").write_bytes(b"")
    assert read_regular(tmp_path / "empty.bin", max_bytes=10) == b""
