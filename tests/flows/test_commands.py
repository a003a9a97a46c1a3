"""The analysis commands end to end: align, recognize, feedback, and --help for every command."""

from __future__ import annotations

import json

import pytest

from flows.cli import COMMANDS, build_parser, main
from pipeline.bvh_write import write_bvh
from pipeline.synth import EXERCISES, EXTRA_ACTIONS, make_session, make_template


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmd")
    (root / "templates").mkdir()
    for name in ("elbow_flexion", "squat"):
        write_bvh(make_template(EXERCISES[name], seed=1), root / "templates" / f"{name}.bvh")
    s, _ = make_session(EXERCISES["elbow_flexion"], n_reps=3, rom_scale=0.55, seed=2)
    write_bvh(s, root / "elbow.bvh")
    s, _ = make_session(EXTRA_ACTIONS["neck_rotation"], n_reps=2, seed=2)
    write_bvh(s, root / "neck.bvh")
    (root / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    return root


def test_every_command_has_help(capsys):
    parser = build_parser()
    names = set(parser._subparsers._group_actions[0].choices)
    assert names == set(COMMANDS)
    for name in COMMANDS:
        with pytest.raises(SystemExit) as info:
            main([name, "--help"])
        assert info.value.code == 0
        assert "usage: vtrainer " + name in capsys.readouterr().out


def test_align_json(files, capsys):
    assert main(["align", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    n = len(out["viterbi_path"])
    assert {"viterbi_path", "filtered_path", "confidence", "max_probability", "path_cost", "dtw_path"} <= set(out)
    assert len(out["filtered_path"]) == len(out["confidence"]) == len(out["dtw_path"]) == n
    assert all(0 <= f < 180 for f in out["viterbi_path"])
    assert out["config"]["distance"] == "quaternion"


def test_align_paper_switch(files, capsys):
    assert main(["align", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), "--json", "--paper"]) == 0
    cfg = json.loads(capsys.readouterr().out)["config"]
    assert (cfg["distance"], cfg["weights"], cfg["sigma2"], cfg["state_velocity"], cfg["evidence"], cfg["floor"], cfg["analysis_fps"]) == (
        "euler", "equal", 5.0, 1.0, "inverse", 0.0, None
    )
    assert main(["align", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), "--paper", "--sigma2", "2"]) == 0
    assert "sigma2=2.0" in capsys.readouterr().out


def test_align_options_and_errors(files, capsys):
    t, e = str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh")
    assert main(["align", t, e, "--json", "--joints", "LeftArm,LeftForeArm", "--weights", "LeftForeArm=2,LeftArm=1"]) == 0
    assert json.loads(capsys.readouterr().out)["joints"] == ["LeftArm", "LeftForeArm"]
    assert main(["align", t, str(files / "bad.bvh")]) == 1
    err = capsys.readouterr().err
    assert "bad.bvh:4" in err and "OFFSET" in err
    assert main(["align", t, e, "--joints", "LeftTail"]) == 1
    assert "LeftTail" in capsys.readouterr().err


def test_recognize(files, capsys):
    assert main(["recognize", "--templates", str(files / "templates"), str(files / "elbow.bvh"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["exercise"] == "elbow_flexion" and set(out["scores"]) == {"elbow_flexion", "squat"}
    assert out["start_frame"] is not None and out["end_frame"] > out["start_frame"]
    assert main(["recognize", "--templates", str(files / "templates"), str(files / "neck.bvh"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exercise"] is None
    assert main(["recognize", "--templates", str(files / "templates"), str(files / "neck.bvh")]) == 0
    assert "neck.bvh: none (nearest elbow_flexion: no exercise of the library does" in capsys.readouterr().out
    # many sessions, one library load: one JSON object per line, in order
    assert main(["recognize", "--templates", str(files / "templates"), str(files / "elbow.bvh"), str(files / "neck.bvh"), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [json.loads(x)["exercise"] for x in lines] == ["elbow_flexion", None]
    assert main(["recognize", "--templates", str(files / "nowhere"), str(files / "elbow.bvh")]) == 1


def test_feedback_json_merges_messages(files, capsys):
    assert main(["feedback", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), "--json"]) == 0
    msgs = json.loads(capsys.readouterr().out)["messages"]
    assert msgs, "a 45% range deficit must produce messages"
    assert {"frame", "frame_end", "joint", "degrees", "text", "kind"} <= set(msgs[0])
    rng = [m for m in msgs if m["kind"] == "range" and m["joint"] == "left elbow"]
    assert rng and rng[0]["text"].startswith("Bend your left elbow") and rng[0]["degrees"] > 30
    assert all(m["frame_end"] >= m["frame"] for m in msgs)
    assert len(msgs) < 20  # one message per fault, not one per frame


def test_feedback_refuses_to_judge_another_exercise(files, capsys):
    """A squat judged against the elbow template matches nowhere: no 'well done'."""
    s, _ = make_session(EXERCISES["squat"], n_reps=2, seed=2)
    write_bvh(s, files / "squat_session.bvh")
    rc = main(["feedback", str(files / "templates" / "elbow_flexion.bvh"), str(files / "squat_session.bvh")])
    out = capsys.readouterr()
    assert rc == 1 and "well done" not in out.out and "is it the same exercise" in out.err


def test_align_refuses_mismatched_skeletons(files, capsys):
    from tests.conftest import real_file

    other = real_file("bandai-namco/dataset-2_walk_normal_001.bvh")
    assert main(["align", str(files / "templates" / "elbow_flexion.bvh"), str(other)]) == 1
    assert "mismatched skeletons" in capsys.readouterr().err


def test_json_is_strict(files, capsys):
    def no_constants(name):
        raise ValueError(f"non-standard JSON constant {name}")

    assert main(["recognize", "--templates", str(files / "templates"), str(files / "neck.bvh"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out, parse_constant=no_constants)
    # squat is not compatible with a neck rotation: its ratio is NaN in Python, null in JSON
    assert out["scores"]["squat"]["distance_ratio"] is None and isinstance(out["scores"]["squat"]["distance"], float)


def test_nightly_refuses_a_missing_inbox(tmp_path, capsys):
    rc = main(["nightly", "--inbox", str(tmp_path / "nope"), "--templates", str(tmp_path), "--lake", str(tmp_path / "lake"), "--warehouse", str(tmp_path / "w.duckdb")])
    assert rc == 2 and "inbox" in capsys.readouterr().err
    (tmp_path / "inbox").mkdir()
    (tmp_path / "bad.duckdb").write_text("not a database, just text here\n")
    rc = main(["nightly", "--inbox", str(tmp_path / "inbox"), "--templates", str(tmp_path), "--lake", str(tmp_path / "lake"), "--warehouse", str(tmp_path / "bad.duckdb")])
    assert rc == 2 and "not a DuckDB file" in capsys.readouterr().err


def test_bad_arguments_are_one_line_errors(files, tmp_path, capsys):
    assert main(["ingest", str(files / "elbow.bvh"), "--lake", str(tmp_path / "l"), "--max-bytes", "-5"]) == 2
    assert "--max-bytes -5, must be > 0" in capsys.readouterr().err
    assert main(["align", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), "--analysis-fps", "-3"]) == 1
    assert "--analysis-fps -3" in capsys.readouterr().err
    assert main(["recognize", "--templates", str(files / "templates" / "squat.bvh"), str(files / "elbow.bvh")]) == 1
    assert "is a file" in capsys.readouterr().err
    (tmp_path / "lakefile").write_text("x")
    assert main(["ingest", str(files / "elbow.bvh"), "--lake", str(tmp_path / "lakefile")]) == 1


# ------------------------------------------------------------------ issue 12: one line, not a traceback

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]


def _cli(args, tmp_path, timeout=300, **env):
    import os
    import subprocess
    import sys

    full = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    full.update(PYTHONPATH=str(REPO), PREFECT_HOME=str(tmp_path / "prefect-home"), **env)
    return subprocess.run([sys.executable, "-m", "flows.cli", *args], cwd=tmp_path, env=full,
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args, message", [
    (["--sigma2", "1e300"], "sigma2=1e+300, must be a finite number > 0 and <= 1000"),
    (["--sigma2", "1e10"], "must be a finite number > 0 and <= 1000"),
    (["--analysis-fps", "0.001"], "analysis_fps=0.001, must be a finite number >= 1 and <= 1000"),
])  # fmt: skip
def test_absurd_model_numbers_are_refused_with_the_range(files, capsys, args, message):
    assert main(["align", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), *args]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.parametrize("value", ["-1", "1.5", "nan"])
def test_min_confident_outside_0_to_1_is_refused(files, capsys, value):
    """--min-confident -1 was accepted (and judged every session)."""
    rc = main(["feedback", str(files / "templates" / "elbow_flexion.bvh"), str(files / "elbow.bvh"), "--min-confident", value])
    err = capsys.readouterr().err
    assert rc == 1 and "--min-confident" in err and "must be a share from 0 to 1" in err and err.count("\n") == 1


@pytest.mark.parametrize("frame_time", ["1e300", "10000"])
def test_a_frame_time_outside_the_range_is_one_line(files, capsys, frame_time):
    """Frame Time 1e300 was a traceback ('Maximum allowed size exceeded') from align."""
    text = (files / "elbow.bvh").read_text()
    import re as _re

    bad = files / f"ft_{frame_time}.bvh"
    bad.write_text(_re.sub(r"Frame Time:.*", f"Frame Time: {frame_time}", text))
    for cmd in (["align", str(files / "templates" / "elbow_flexion.bvh"), str(bad)],
                ["recognize", "--templates", str(files / "templates"), str(bad)]):  # fmt: skip
        assert main(cmd) == 1
        err = capsys.readouterr().err
        assert "outside the physical range 1 to 1000 fps" in err and err.count("\n") == 1


def test_sql_escapes_control_characters(tmp_path, capsys):
    """Control characters in notes reached the terminal raw through vtrainer sql."""
    from warehouse.connection import init_warehouse

    wh = init_warehouse(tmp_path / "w.duckdb")
    q = "SELECT 'ok' AS a, 'clear' || chr(27) || '[2J' || chr(7) || chr(10) || 'x' || chr(9) || 'y' AS notes"
    assert main(["sql", "--warehouse", str(wh), q]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out and "clear\\x1b[2J\\x07\\nx\\ty" in out
    assert main(["sql", "--warehouse", str(wh), "--format", "csv", q]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "clear\\x1b[2J\\x07\nx\ty" in out  # line ends stay CSV data
    assert main(["sql", "--warehouse", str(wh), "--format", "json", q]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and json.loads(out)[0]["notes"] == "clear\x1b[2J\x07\nx\ty"


def test_nightly_refuses_an_unwritable_warehouse_folder_before_starting(tmp_path, capsys):
    """An unwritable warehouse folder was a 150-line traceback, after all the analysis."""
    (tmp_path / "inbox").mkdir()
    (tmp_path / "templates").mkdir()
    (tmp_path / "afile").write_text("x")
    base = ["nightly", "--inbox", str(tmp_path / "inbox"), "--templates", str(tmp_path / "templates")]
    rc = main([*base, "--lake", str(tmp_path / "lake"), "--warehouse", str(tmp_path / "afile" / "clinic.duckdb")])
    err = capsys.readouterr().err
    assert rc == 2 and "the warehouse's folder" in err and "is a file" in err and err.count("\n") == 1
    rc = main([*base, "--lake", str(tmp_path / "afile" / "lake"), "--warehouse", str(tmp_path / "w.duckdb")])
    err = capsys.readouterr().err
    assert rc == 2 and "the lake" in err and err.count("\n") == 1
    rc = main([*base, "--lake", str(tmp_path / "lake"), "--warehouse", "/proc/vtrainer-test/clinic.duckdb"])
    err = capsys.readouterr().err
    assert rc == 2 and "is not writable" in err and err.count("\n") == 1


def test_nightly_with_an_unreachable_dask_address_is_one_line(tmp_path):
    (tmp_path / "inbox").mkdir()
    (tmp_path / "templates").mkdir()
    address = f"tcp://127.0.0.1:{_free_port()}"
    p = _cli(["nightly", "--inbox", "inbox", "--templates", "templates", "--lake", "lake", "--warehouse", "w.duckdb",
              "--dask-address", address], tmp_path, VTRAINER_DASK_CONNECT_TIMEOUT_S="3")  # fmt: skip
    assert p.returncode == 1, p.stderr
    assert p.stderr.startswith(f"error: no Dask scheduler answers at --dask-address {address}")
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr + p.stdout


def test_serve_with_a_dead_prefect_api_is_one_line(tmp_path):
    url = f"http://127.0.0.1:{_free_port()}/api"
    p = _cli(["serve"], tmp_path, PREFECT_API_URL=url)
    assert p.returncode == 2
    assert p.stderr.startswith(f"error: no Prefect API answers at PREFECT_API_URL={url}") and p.stderr.count("\n") == 1
    assert "Traceback" not in p.stderr


def test_demo_try_lines_work_in_a_new_shell(monkeypatch, tmp_path):
    """The 'try:' lines `make run` printed said `vtrainer ...`, which a new shell does not find."""
    import sys
    from pathlib import Path

    from flows.commands.demo import vtrainer_command

    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    cmd, activate = vtrainer_command()
    exe = Path(sys.executable).parent / "vtrainer"
    if exe.exists():
        assert Path(cmd).resolve() == exe.resolve() and activate and activate.endswith("activate")
    else:
        assert cmd.endswith("-m flows.cli")
    monkeypatch.setenv("PATH", f"{exe.parent}:/usr/bin:/bin")
    if exe.exists():
        assert vtrainer_command() == ("vtrainer", None)
