"""Template library and recognition: sidecars, idle trimming, real libraries, actions not in the library."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.bvh import read_bvh
from pipeline.bvh_write import write_bvh
from pipeline.errors import PipelineError
from pipeline.library import active_span, load_library
from pipeline.recognize import RecognitionConfig, recognize
from pipeline.synth import EXERCISES, make_session, make_template
from tests.conftest import SHARED_BVH, real_file

SPECS = dict(EXERCISES)


@pytest.fixture(scope="module")
def synth_library(tmp_path_factory):
    root = tmp_path_factory.mktemp("templates")
    for name in ("elbow_flexion", "squat", "shoulder_abduction"):
        write_bvh(make_template(SPECS[name], seed=1), root / f"{name}.bvh")
    (root / "squat.toml").write_text('description = "Squat"\nkey_joints = ["LeftLeg", "RightLeg"]\n')
    return load_library(root)


def test_library_reads_sidecars_and_trims_idle(synth_library):
    lib = synth_library
    assert lib.names == ("elbow_flexion", "shoulder_abduction", "squat")
    sq = lib["squat"]
    assert sq.settings.key_joints == ("LeftLeg", "RightLeg") and sq.settings.description == "Squat"
    # one second of idle standing before and after at 30 fps is cut, with a 0.25 s margin
    for t in lib.templates:
        assert 15 <= t.start <= 30 and t.motion.n_frames - 30 <= t.stop <= t.motion.n_frames - 15
    assert len(lib.version) == 12


def test_library_version_follows_content(tmp_path):
    for name in ("elbow_flexion", "squat"):
        write_bvh(make_template(SPECS[name], seed=1), tmp_path / f"{name}.bvh")
    v1 = load_library(tmp_path).version
    assert load_library(tmp_path).version == v1
    (tmp_path / "squat.toml").write_text("cyclic = false\n")
    v2 = load_library(tmp_path).version
    write_bvh(make_template(SPECS["squat"], seed=2), tmp_path / "squat.bvh")
    assert len({v1, v2, load_library(tmp_path).version}) == 3


def test_bad_library_errors_name_the_file(tmp_path):
    with pytest.raises(PipelineError, match="no <exercise>.bvh templates"):
        load_library(tmp_path)
    write_bvh(make_template(SPECS["squat"], seed=1), tmp_path / "squat.bvh")
    (tmp_path / "squat.toml").write_text("colour = 'red'\n")
    with pytest.raises(PipelineError, match=r"squat.toml: unknown sidecar keys \['colour'\]"):
        load_library(tmp_path)
    (tmp_path / "squat.toml").write_text('key_joints = ["LeftTail"]\n')
    with pytest.raises(PipelineError, match="key_joints names joints not in the template"):
        load_library(tmp_path)
    (tmp_path / "squat.toml").unlink()
    (tmp_path / "broken.bvh").write_text("HIERARCHY\nROOT a\n{\n")
    with pytest.raises(PipelineError, match="broken.bvh"):
        load_library(tmp_path)


@pytest.mark.parametrize("name", ["elbow_flexion", "squat", "shoulder_abduction"])
@pytest.mark.parametrize("rom", [0.6, 1.0])
def test_recognises_synthetic_sessions_with_deficits_and_idle(synth_library, name, rom):
    s, _ = make_session(SPECS[name], n_reps=3, rom_scale=rom, idle_start_s=3, seed=7)
    r = recognize(s, synth_library)
    assert r.exercise == name, r.reason
    assert r.margin > 0


def test_rejects_an_action_not_in_the_library(synth_library):
    from pipeline.synth import EXTRA_ACTIONS

    s, _ = make_session(EXTRA_ACTIONS["neck_rotation"], n_reps=3, seed=3)
    assert recognize(s, synth_library).exercise is None


def test_standing_still_is_not_an_exercise(synth_library):
    s, _ = make_session(SPECS["squat"], n_reps=1, rom_scale=0.02, idle_start_s=5, idle_end_s=5, seed=4)
    assert recognize(s, synth_library).exercise is None


def _real_library(family: str, files: dict) -> object:
    real_file(f"{family}/{next(iter(files.values()))}")
    tmp = tempfile.mkdtemp()
    for name, f in files.items():
        os.symlink(SHARED_BVH / family / f, Path(tmp) / f"{name}.bvh")
    return load_library(tmp)


REAL = {
    "family": "animated-drawings-27j",
    "lib": {"wave_hello": "wave_hello_1.bvh", "jumping": "jumping.bvh", "skipping": "skipping.bvh", "walk": "walk_swing_arms.bvh"},
}


@pytest.mark.parametrize(("session", "expect"), [("wave_hello_2.bvh", "wave_hello"), ("fair1_wave_hello.bvh", "wave_hello"), ("cmu_1006_ROM.bvh", None)])
def test_real_27j_library(session, expect):
    lib = _real_library(REAL["family"], REAL["lib"])
    r = recognize(read_bvh(SHARED_BVH / REAL["family"] / session), lib)
    assert r.exercise == expect, (r.best_candidate, r.reason)


def test_real_bandai_library_beats_the_papers_rule():
    lib = _real_library(
        "bandai-namco",
        {"raise_both_hands": "dataset-2_raise-up-both-hands_normal_001.bvh", "walk": "dataset-2_walk_normal_001.bvh", "raise_right_hand": "dataset-2_raise-up-right-hand_normal_001.bvh"},
    )
    kick = read_bvh(SHARED_BVH / "bandai-namco" / "dataset-1_kick_normal_001.bvh")
    assert recognize(kick, lib).exercise is None  # not in the library: rejected
    assert recognize(kick, lib, RecognitionConfig.paper()).exercise is not None  # the paper's rule picks one
    both = read_bvh(SHARED_BVH / "bandai-namco" / "dataset-2_raise-up-both-hands_normal_002.bvh")
    assert recognize(both, lib).exercise == "raise_both_hands"


def test_active_span_of_a_real_take_with_a_static_start():
    m = read_bvh(real_file("animated-drawings-27j/fair1_jumping.bvh"))  # ~1.1 s near-static start
    start, stop = active_span(m)
    assert 0.5 * m.fps < start < 1.5 * m.fps and stop > m.n_frames * 0.8


def test_session_sharing_no_joint_is_an_error(synth_library):
    m = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    with pytest.raises(PipelineError, match="shares no rotating joint family"):
        recognize(m, synth_library)


def test_to_json_has_scores_for_every_exercise(synth_library):
    s, _ = make_session(SPECS["squat"], n_reps=2, seed=9)
    out = recognize(s, synth_library).to_json()
    assert set(out["scores"]) == set(synth_library.names)
    assert {"exercise", "start_frame", "end_frame", "margin", "reason"} <= set(out)
    assert np.isfinite(out["scores"]["squat"]["cost_per_frame"])

