"""One joint-selection rule for recognition, alignment and comparison."""

from __future__ import annotations

import pytest

from pipeline.bvh import read_bvh
from pipeline.errors import ParameterError
from pipeline.joints import body_roots, compared_joints, pair_joints, rotating_joints
from pipeline.synth import EXERCISES, make_template
from tests.conftest import real_file


def test_a_static_root_above_the_hips_hands_them_the_heading():
    take = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    assert take.skeleton.joints[0].name == "joint_Root"
    # joint_Root never moves; Hips carries where the actor is and which way they face
    assert body_roots(take) == {"joint_Root", "Hips"}
    assert "Hips" not in rotating_joints(take) and "Spine" in rotating_joints(take)


def test_a_moving_root_is_the_only_body_root():
    walk = read_bvh(real_file("cmu-cgspeed-mb/05_20.bvh"))
    assert body_roots(walk) == {walk.skeleton.joints[0].name}
    synthetic = make_template(EXERCISES["elbow_flexion"], seed=1)
    assert body_roots(synthetic) == {"Hips"}


def test_one_rule_for_every_stage():
    from pipeline.config import AlignConfig
    from pipeline.deviations import joint_deviations
    from pipeline.library import Library, Template, TemplateSettings
    from pipeline.recognize import library_joints

    a = read_bvh(real_file("bandai-namco/dataset-2_raise-up-both-hands_normal_001.bvh"))
    b = read_bvh(real_file("bandai-namco/dataset-2_raise-up-both-hands_normal_002.bvh"))
    expected = compared_joints(a, b)
    assert "Hips" not in expected and "joint_Root" not in expected
    assert pair_joints(a, b) == expected  # the alignment, the deviations, the range of motion
    lib = Library((Template("raise", a, TemplateSettings(), 0, a.n_frames),), "x" * 12)
    assert library_joints(lib, b, AlignConfig()) == expected
    import numpy as np

    dev = joint_deviations(b, a, np.zeros(b.n_frames, dtype=int))  # session b, template a
    assert tuple(dict.fromkeys(dev.joint)) == pair_joints(a, b) == expected


def test_mismatched_skeletons_and_unknown_joints_are_refused():
    bandai = read_bvh(real_file("bandai-namco/dataset-2_walk_normal_001.bvh"))
    cmu = make_template(EXERCISES["elbow_flexion"], seed=1)
    with pytest.raises(ParameterError, match="mismatched skeletons.*shares 3 of the 30 rotating joints"):
        compared_joints(cmu, bandai)
    with pytest.raises(ParameterError, match=r"joint 'Nose' is not in the template's skeleton"):
        compared_joints(cmu, cmu, joints=["Nose"], roles=("template", "session"))
    with pytest.raises(ParameterError, match=r"joints=\(\)"):
        compared_joints(cmu, joints=[])
    assert compared_joints(cmu, joints="LeftForeArm") == ("LeftForeArm",)
