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
