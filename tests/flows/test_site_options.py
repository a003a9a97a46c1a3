"""The clinic site's options on the night and its one step: on by default from the command line,
off with --no-site or VTRAINER_NIGHTLY_SITE=0, and a failure is a problem line, never a crash."""

from __future__ import annotations

import pytest

from flows.cli import COMMANDS, build_parser
from flows.commands.nightly import flow_parameters


def params(argv, monkeypatch, tmp_path, **env):
    monkeypatch.setenv("VTRAINER_DATA_DIR", str(tmp_path))
    for k in ("VTRAINER_SITE", "VTRAINER_NIGHTLY_SITE", "VTRAINER_WAREHOUSE"):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    return flow_parameters(build_parser().parse_args(["nightly", *argv]))


def test_the_night_writes_the_site_by_default(monkeypatch, tmp_path):
    got = params([], monkeypatch, tmp_path)
    assert got["site"] is True and got["site_dir"] is None
    assert params(["--no-site"], monkeypatch, tmp_path)["site"] is False
    assert params([], monkeypatch, tmp_path, VTRAINER_NIGHTLY_SITE="0")["site"] is False
    assert params(["--site"], monkeypatch, tmp_path, VTRAINER_NIGHTLY_SITE="false")["site"] is True
    assert params([], monkeypatch, tmp_path, VTRAINER_SITE=str(tmp_path / "www"))["site_dir"] == str(tmp_path / "www")


def test_the_site_sits_beside_the_warehouse(monkeypatch, tmp_path):
    from flows.settings import get_settings
    from flows.site import default_site_dir

    monkeypatch.delenv("VTRAINER_SITE", raising=False)
    monkeypatch.setenv("VTRAINER_WAREHOUSE", str(tmp_path / "srv" / "clinic.duckdb"))
    assert get_settings().path("site") == tmp_path / "srv" / "site"
    assert default_site_dir(tmp_path / "w" / "x.duckdb") == tmp_path / "w" / "site"
    monkeypatch.setenv("VTRAINER_SITE", str(tmp_path / "share"))
    assert default_site_dir(tmp_path / "w" / "x.duckdb") == tmp_path / "share"


def test_a_failed_site_is_a_problem_line_not_a_crash(tmp_path):
    from flows.night import NightlySummary
    from flows.night.steps import write_night_site

    summary = NightlySummary()
    write_night_site(tmp_path / "missing.duckdb", str(tmp_path / "lake"), tmp_path / "t", tmp_path / "site", summary)
    assert len(summary.problems) == 1 and summary.problems[0].startswith("site not written: ")
    assert "does not exist" in summary.problems[0]


def test_site_is_a_command(capsys):
    assert "site" in COMMANDS
    with pytest.raises(SystemExit):
        build_parser().parse_args(["site", "--help"])
    out = capsys.readouterr().out
    assert "--warehouse" in out and "--out" in out
