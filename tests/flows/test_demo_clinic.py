"""flows.demo_clinic: the demo clinic has the layout the nightly job expects and is deterministic."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from flows.demo_clinic import make_demo_clinic
from pipeline.bvh import read_bvh
from pipeline.errors import BvhError, ParameterError
from pipeline.synth import EXERCISES, cmu_skeleton


@pytest.fixture(scope="module")
def clinic(tmp_path_factory):
    root = tmp_path_factory.mktemp("clinic")
    return root, make_demo_clinic(root, seed=0)


def test_demo_clinic_layout(clinic):
    root, man = clinic
    templates = sorted(p.name for p in (root / "templates").iterdir())
    assert templates == sorted([f"{n}.bvh" for n in EXERCISES] + [f"{n}.toml" for n in EXERCISES])
    assert len(EXERCISES) == 5
    skel_id = cmu_skeleton().skeleton_id
    for name in EXERCISES:
        m = read_bvh(root / "templates" / f"{name}.bvh")
        assert m.skeleton.skeleton_id == skel_id and m.fps == pytest.approx(30)
        side = tomllib.loads((root / "templates" / f"{name}.toml").read_text())
        assert set(side) <= {"description", "key_joints", "cyclic", "weights", "state_velocity"}
        assert side["cyclic"] is False and side["state_velocity"] == 1.0 and side["description"]
        assert side["key_joints"] and all(j in m.skeleton for j in side["key_joints"])
        assert all(j in m.skeleton and w > 0 for j, w in side.get("weights", {}).items())
    patients = sorted(p.name for p in (root / "inbox").iterdir())
    assert patients == ["p001", "p002", "p003", "p004"]
    assert json.loads((root / "demo_manifest.json").read_text()) == man
    files = sorted((root / "inbox").rglob("*.bvh"))
    assert len(files) == len(man["sessions"])
    assert {s["path"] for s in man["sessions"]} == {str(f.relative_to(root)) for f in files}
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    assert size < 50e6


def test_demo_clinic_sessions(clinic):
    root, man = clinic
    sessions = man["sessions"]
    bad = [s for s in sessions if s["bad"]]
    assert len(bad) == 1 and man["bad_files"] == [bad[0]["path"]]
    with pytest.raises(BvhError, match="declared but the file holds"):
        read_bvh(root / bad[0]["path"])
    assert [s["fps"] for s in sessions].count(60.0) == 1
    unknown = [s for s in sessions if not s["in_library"]]
    assert len(unknown) == 1 and unknown[0]["exercise"] == "neck_rotation"
    assert sum(1 for s in sessions if s["glitch_frames"]) >= 2
    assert any(s["euler_flip"] for s in sessions) and any(s["pause_frames"] for s in sessions)
    sidecars = [s for s in sessions if s["sidecar"] and not s["routine"]]
    assert len(sidecars) == 1
    body = json.loads((root / sidecars[0]["sidecar"]).read_text())
    assert set(body) == {"prescribed_exercise", "notes"} and body["prescribed_exercise"] in EXERCISES
    # one routine: a two-exercise patient's both exercises in one recording, the sidecar prescribing both
    routines = [s for s in sessions if s["routine"]]
    assert len(routines) == 1
    r = routines[0]
    assert r["routine"][0]["exercise"] == r["exercise"]
    assert sorted(x["exercise"] for x in r["routine"]) == sorted(man["patients"][r["patient_id"]]["exercises"])
    assert json.loads((root / r["sidecar"]).read_text())["prescribed_exercises"] == [x["exercise"] for x in r["routine"]]
    assert r["routine"][0]["start_frame"] == 0 and r["routine"][1]["end_frame"] == r["n_frames"] - 1
    assert r["routine"][0]["end_frame"] + 1 == r["routine"][1]["start_frame"]
    for s in sessions:
        if s["bad"]:
            continue
        m = read_bvh(root / s["path"])
        assert m.n_frames == s["n_frames"] and m.fps == pytest.approx(s["fps"])
        assert 15 <= m.n_frames / m.fps <= (90 if s["routine"] else 60)
        assert s["exercise"] in s["prescribed"] or not s["in_library"]
    # Per patient: 2 to 3 sessions a week, range of motion improving from ~0.55 to ~0.95.
    for pid in man["patients"]:
        mine = [s for s in sessions if s["patient_id"] == pid]
        for w in range(man["n_weeks"]):
            assert 2 <= sum(s["week"] == w for s in mine) <= 3
        first = np.mean([s["rom_scale"] for s in mine if s["week"] == 0])
        last = np.mean([s["rom_scale"] for s in mine if s["week"] == man["n_weeks"] - 1])
        assert 0.45 < first < 0.65 and 0.88 < last <= 1.0
        assert len({s["date"] for s in mine}) == len(mine)
    assert any(len(p["exercises"]) == 2 for p in man["patients"].values())


def test_demo_clinic_deterministic(tmp_path):
    a = make_demo_clinic(tmp_path / "a", n_patients=2, n_weeks=1, seed=3)
    b = make_demo_clinic(tmp_path / "b", n_patients=2, n_weeks=1, seed=3)
    assert [s["path"] for s in a["sessions"]] == [s["path"] for s in b["sessions"]]
    for f in sorted((tmp_path / "a").rglob("*")):
        if f.is_file() and f.name != "demo_manifest.json":
            assert f.read_bytes() == (tmp_path / "b" / f.relative_to(tmp_path / "a")).read_bytes(), f
    with pytest.raises(ParameterError, match="n_patients=0"):
        make_demo_clinic(tmp_path / "c", n_patients=0)
