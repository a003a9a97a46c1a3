"""flows.settings: VTRAINER_* values as people write them, refused in one line when wrong (issue 12, case 7)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from flows.settings import SettingsError, get_settings, parse_mode

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("text", ["660", "0660", "0o660", "0O660", " 660 "])
def test_file_mode_is_read_as_octal(monkeypatch, text):
    """``VTRAINER_FILE_MODE=660`` gave files mode 1224 (read as decimal); ``0o660``, the
    README's own spelling, was a traceback."""
    monkeypatch.setenv("VTRAINER_FILE_MODE", text)
    assert get_settings().file_mode == 0o660


@pytest.mark.parametrize("text, mode", [("770", 0o770), ("0o750", 0o750), ("700", 0o700)])
def test_dir_mode_is_read_as_octal(monkeypatch, text, mode):
    monkeypatch.setenv("VTRAINER_DIR_MODE", text)
    assert get_settings().dir_mode == mode


@pytest.mark.parametrize("name, text, match", [
    ("VTRAINER_FILE_MODE", "666", "every user of the machine"),
    ("VTRAINER_FILE_MODE", "0o644", "every user of the machine"),
    ("VTRAINER_DIR_MODE", "775", "every user of the machine"),
    ("VTRAINER_FILE_MODE", "1224", "0o000 to 0o777"),
    ("VTRAINER_FILE_MODE", "rw-rw----", "not an octal permission mode"),
    ("VTRAINER_FILE_MODE", "860", "not an octal permission mode"),
    ("VTRAINER_FILE_MODE", "0o060", "owner bits"),
    ("VTRAINER_DIR_MODE", "0o660", "owner bits"),
])  # fmt: skip
def test_bad_or_world_readable_modes_are_refused(monkeypatch, name, text, match):
    monkeypatch.setenv(name, text)
    with pytest.raises(SettingsError, match=match) as info:
        get_settings()
    assert name in str(info.value) and "\n" not in str(info.value)


def test_modes_from_code_are_ints():
    assert parse_mode(0o640, name="file_mode", owner=0o600) == 0o640
    with pytest.raises(ValueError, match="every user"):
        parse_mode(0o664, name="file_mode", owner=0o600)
    with pytest.raises(ValueError, match="not a permission mode"):
        parse_mode(True, name="file_mode", owner=0o600)


@pytest.mark.parametrize("name, text", [
    ("VTRAINER_WORKERS", "many"),
    ("VTRAINER_WORKERS", "0"),
    ("VTRAINER_MAX_BYTES", "-1"),
    ("VTRAINER_ANALYSIS_TIMEOUT_S", "0"),
    ("VTRAINER_MIN_FPS", "2000"),
])  # fmt: skip
def test_a_bad_value_is_one_line_naming_the_variable(monkeypatch, name, text):
    monkeypatch.setenv(name, text)
    with pytest.raises(SettingsError) as info:
        get_settings()
    msg = str(info.value)
    assert msg.startswith("bad setting: ") and "\n" not in msg
    assert name in msg or "min_fps" in msg


def test_vtrainer_sql_with_a_bad_setting_is_one_line_not_a_traceback(tmp_path):
    """A bad VTRAINER_* value broke even `vtrainer sql` with a pydantic traceback."""
    env = {**os.environ, "VTRAINER_FILE_MODE": "0o666", "PYTHONPATH": str(REPO)}
    p = subprocess.run([sys.executable, "-m", "flows.cli", "sql", "SELECT 1"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 1
    assert p.stderr.startswith("error: bad setting: VTRAINER_FILE_MODE='0o666'") and p.stderr.count("\n") == 1
    assert "Traceback" not in p.stderr


def test_reports_and_prefect_home_default_beside_the_warehouse(monkeypatch, tmp_path):
    """Reports ignored --warehouse's folder; Prefect wrote ~/.prefect/prefect.db."""
    for k in ("VTRAINER_REPORTS", "VTRAINER_WAREHOUSE", "VTRAINER_PREFECT_HOME"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("VTRAINER_DATA_DIR", str(tmp_path / "d"))
    s = get_settings()
    assert s.path("reports") == tmp_path / "d" / "reports"
    assert s.prefect_home_path() == tmp_path / "d" / "prefect"
    assert s.reports_beside("/srv/clinic/clinic.duckdb") == Path("/srv/clinic/reports")
    assert s.prefect_home_path("/srv/clinic/clinic.duckdb") == Path("/srv/clinic/prefect")
    monkeypatch.setenv("VTRAINER_REPORTS", str(tmp_path / "r"))
    assert get_settings().reports_beside("/srv/clinic/clinic.duckdb") == tmp_path / "r"
