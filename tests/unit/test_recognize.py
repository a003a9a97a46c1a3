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
from pipeline.library import LibraryError, active_span
from pipeline.recognize import RecognitionConfig, recognize
from pipeline.synth import EXERCISES, make_session, make_template
from pipeline.templates import load_library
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


def test_analysis_version_follows_content(tmp_path):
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
    with pytest.raises(PipelineError, match="rotating joints with the templates.*keep one skeleton family"):
        recognize(m, synth_library)


def test_to_json_has_scores_for_every_exercise(synth_library):
    s, _ = make_session(SPECS["squat"], n_reps=2, seed=9)
    out = recognize(s, synth_library).to_json()
    assert set(out["scores"]) == set(synth_library.names)
    assert {"exercise", "start_frame", "end_frame", "margin", "reason"} <= set(out)
    assert np.isfinite(out["scores"]["squat"]["cost_per_frame"])



def test_sidecar_weights_on_roots_are_refused(tmp_path):
    write_bvh(make_template(EXERCISES["squat"], seed=1), tmp_path / "squat.bvh")
    (tmp_path / "squat.toml").write_text("weights = { Hips = 1.0, LeftLeg = 3.0 }\n")
    with pytest.raises(PipelineError, match=r"squat.toml: weights name joints that are never compared.*Hips"):
        load_library(tmp_path)


def test_sidecar_weights_the_session_lacks_fall_back_to_motion(tmp_path):
    """A sidecar naming only joints a session lacks must not break recognition or analysis."""
    from pipeline.analysis import analyse_session
    from pipeline.motion import Joint, Motion, Skeleton

    write_bvh(make_template(EXERCISES["squat"], seed=1), tmp_path / "squat.bvh")
    (tmp_path / "squat.toml").write_text("weights = { LeftLeg = 3.0 }\n")
    lib = load_library(tmp_path)
    s, _ = make_session(EXERCISES["squat"], n_reps=2, seed=3)
    joints = tuple(Joint(("LeftKneeRenamed" if j.name == "LeftLeg" else j.name), j.parent, j.offset, j.channels, j.channel_start, j.end_sites) for j in s.skeleton.joints)
    renamed = Motion(Skeleton(joints), s.frame_time, s.values, "renamed.bvh", "0" * 64)
    assert recognize(renamed, lib).exercise == "squat"
    assert analyse_session(renamed, lib, session_id="0" * 16).exercise == "squat"


def test_mixed_frame_rates_share_one_state_velocity(tmp_path):
    """Templates at 30 and 15 fps: the state space is resampled to the slower rate, whatever the file order."""
    import pipeline.recognize as rz
    from pipeline.synth import make_template as mt

    write_bvh(mt(EXERCISES["squat"], seed=1, fps=30), tmp_path / "a_squat.bvh")
    write_bvh(mt(EXERCISES["elbow_flexion"], seed=1, fps=15), tmp_path / "b_elbow.bvh")
    s, _ = make_session(EXERCISES["elbow_flexion"], n_reps=2, seed=3, fps=30)
    seen = []
    real = rz.decode

    def spy(D, config, *, alpha, **kw):
        seen.append(alpha)
        return real(D, config, alpha=alpha, **kw)

    rz.decode = spy
    try:
        r1 = recognize(s, load_library(tmp_path))
        (tmp_path / "a_squat.bvh").rename(tmp_path / "z_squat.bvh")
        r2 = recognize(s, load_library(tmp_path))
    finally:
        rz.decode = real
    assert seen[0] == pytest.approx(0.5) and seen[1] == pytest.approx(0.5)  # 15 fps states, 30 fps frames
    assert r1.exercise == r2.exercise == "b_elbow"


def test_exercise_span_excludes_idle_tail(synth_library):
    s, truth = make_session(SPECS["squat"], n_reps=3, idle_start_s=2, idle_end_s=2, seed=8)
    r = recognize(s, synth_library)
    active = np.flatnonzero(truth.template_frame >= 0)
    assert r.exercise == "squat"
    assert abs(r.start_frame - active[0]) <= 15 and abs(r.end_frame - active[-1]) <= 15  # 0.5 s at 30 fps


# ----------------------------------------------------------------------------- the motion rule on small known cases


def _library_of(tmp_path: Path, specs: dict) -> object:
    for name, spec in specs.items():
        write_bvh(make_template(spec, seed=1), tmp_path / f"{name}.bvh")
    return load_library(tmp_path)


def test_two_templates_that_differ_in_one_joint_are_told_apart(tmp_path):
    # the same elbow flexion, once with the upper arm raised forward 60 degrees as well
    from pipeline.synth import Curve, ExerciseSpec

    plain = SPECS["elbow_flexion"]
    raised = ExerciseSpec("elbow_flexion_raised", "elbow flexion with the arm forward", (*plain.curves, Curve("LeftArm", "Y", 60.0)))
    lib = _library_of(tmp_path, {"plain": plain, "raised": raised})
    for spec, want in ((plain, "plain"), (raised, "raised")):
        # a patient unlike the template: slower, 75 % of the range
        s, _ = make_session(spec, n_reps=3, speed=0.8, rom_scale=0.75, seed=11)
        r = recognize(s, lib)
        assert r.exercise == want, (r.best_candidate, r.reason)
        other = "raised" if want == "plain" else "plain"
        assert r.scores[want]["distance"] < r.scores[other]["distance"]


def test_a_mirrored_exercise_is_rejected_for_its_side(tmp_path):
    from pipeline.synth import Curve, ExerciseSpec

    left = SPECS["elbow_flexion"]
    right = ExerciseSpec("right_elbow", "right elbow flexion", (Curve("RightForeArm", "Y", 115.0), Curve("RightArm", "Z", -4.0)))
    s, _ = make_session(right, n_reps=3, seed=12)
    (tmp_path / "a").mkdir()
    r = recognize(s, _library_of(tmp_path / "a", {"elbow_flexion": left, "squat": SPECS["squat"]}))
    assert r.exercise is None and r.best_candidate == "elbow_flexion"
    assert "no exercise of the library does what this session does" in r.reason and "right arm" in r.reason
    assert not r.scores["elbow_flexion"]["compatible"]
    (tmp_path / "b").mkdir()
    both = _library_of(tmp_path / "b", {"elbow_flexion": left, "right_elbow": right, "squat": SPECS["squat"]})
    assert recognize(s, both).exercise == "right_elbow"
    assert recognize(make_session(left, n_reps=3, seed=13)[0], both).exercise == "elbow_flexion"


@pytest.mark.parametrize(
    "action",
    [
        pytest.param(
            "arm_circles",
            marks=pytest.mark.xfail(
                strict=True,
                reason="known limit: arm circles hold both arms abducted as shoulder abduction does; their many "
                "reversals are one of nine signature groups and land at 1.6 times the spread, under the 2.0 cut",
            ),
        ),
        "neck_rotation",
    ],
)
def test_a_session_that_matches_no_exercise_is_rejected_with_a_reason(synth_library, action):
    from pipeline.synth import EXTRA_ACTIONS

    s, _ = make_session(EXTRA_ACTIONS[action], n_reps=3, seed=14)
    r = recognize(s, synth_library)
    assert r.exercise is None and r.reason != "accepted"
    assert r.best_candidate in synth_library.exercises


def test_an_exercise_recorded_in_several_takes(tmp_path):
    (tmp_path / "elbow_flexion").mkdir()
    write_bvh(make_template(SPECS["elbow_flexion"], seed=1), tmp_path / "elbow_flexion" / "therapist.bvh")
    write_bvh(make_template(SPECS["squat"], seed=1), tmp_path / "squat.bvh")
    one = load_library(tmp_path)
    write_bvh(make_template(SPECS["elbow_flexion"], n_reps=2, seed=2), tmp_path / "elbow_flexion" / "twice.bvh")
    lib = load_library(tmp_path)
    assert lib.exercises == ("elbow_flexion", "squat") and len(lib.templates) == 3
    assert lib.version != one.version  # the library version covers every take
    s, _ = make_session(SPECS["elbow_flexion"], n_reps=2, speed=0.7, seed=15)
    r = recognize(s, lib)
    assert r.exercise == "elbow_flexion" and r.template in {t.name for t in lib.takes("elbow_flexion")}
    assert set(r.scores) == {"elbow_flexion", "squat"}


def test_library_version_from_bytes_is_the_loaded_version(tmp_path):
    # single files, a folder of takes with the exercise's sidecar and one with its own, JSON
    from pipeline.templates import library_version

    (tmp_path / "elbow_flexion").mkdir()
    write_bvh(make_template(SPECS["elbow_flexion"], seed=1), tmp_path / "elbow_flexion" / "a.bvh")
    write_bvh(make_template(SPECS["elbow_flexion"], n_reps=2, seed=2), tmp_path / "elbow_flexion" / "b.bvh")
    (tmp_path / "elbow_flexion.toml").write_text('description = "Elbow"\n')
    (tmp_path / "elbow_flexion" / "b.json").write_text('{"description": "Elbow, twice"}')
    write_bvh(make_template(SPECS["squat"], seed=1), tmp_path / "squat.bvh")
    versions = []
    for change in [lambda: None,
                   lambda: (tmp_path / "elbow_flexion.toml").write_text('description = "Elbow bend"\n'),
                   lambda: (tmp_path / "squat.json").write_text('{"key_joints": ["LeftLeg"]}'),
                   lambda: write_bvh(make_template(SPECS["squat"], seed=3), tmp_path / "squat.bvh")]:  # fmt: skip
        change()
        assert library_version(tmp_path) == load_library(tmp_path).version
        versions.append(library_version(tmp_path))
    assert len(set(versions)) == 4
    with pytest.raises(LibraryError, match="not found"):
        library_version(tmp_path / "none")


def test_real_bandai_mirror_and_style():
    # the therapist's normal takes; patients in other styles, and the other hand
    from tests.conftest import bandai_file

    with tempfile.TemporaryDirectory() as tmp:
        for name in ("raise_up_right_hand", "walk", "raise_up_both_hands"):
            os.symlink(bandai_file(f"templates/{name}.bvh"), Path(tmp) / f"{name}.bvh")
        lib = load_library(tmp)
        left = recognize(read_bvh(bandai_file("sessions/raise-up-left-hand/elderly_002.bvh")), lib)
        assert left.exercise is None and left.best_candidate.startswith("raise_up"), left.reason
        for style in ("elderly", "exhausted", "youthful"):
            r = recognize(read_bvh(bandai_file(f"sessions/raise-up-right-hand/{style}_002.bvh")), lib)
            assert r.exercise == "raise_up_right_hand", (style, r.best_candidate, r.reason)
