"""pipeline.bvh_write: write -> read reproduces the skeleton exactly and the values to the precision."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline.bvh import read_bvh
from pipeline.bvh_write import format_bvh, write_bvh
from pipeline.errors import ParameterError
from pipeline.motion import Joint, Motion, Skeleton
from pipeline.synth import cmu_skeleton, make_session

SHARED_BVH = Path(__file__).parents[2].parent / "shared" / "data" / "bvh"
REAL_FILES = sorted(SHARED_BVH.rglob("*.bvh")) if SHARED_BVH.is_dir() else []
NO_SHARED = f"real BVH set not found at {SHARED_BVH} (../shared is not part of a fresh clone)"


def _fields(skel: Skeleton) -> list[tuple]:
    return [(j.name, j.parent, j.offset, j.channels, j.end_sites) for j in skel.joints]


def _roundtrip(motion: Motion, **kw) -> Motion:
    return read_bvh(format_bvh(motion, **kw).encode("latin-1"))


def _assert_same(a: Motion, b: Motion, tol: float) -> None:
    assert _fields(a.skeleton) == _fields(b.skeleton)
    assert a.skeleton.skeleton_id == b.skeleton.skeleton_id
    assert a.frame_time == b.frame_time
    assert a.values.shape == b.values.shape
    np.testing.assert_allclose(b.values, a.values, rtol=0, atol=tol)


def _odd_skeleton() -> Skeleton:
    """Two roots, a channel-less joint, position channels off the root, several End Sites."""
    joints = (
        Joint("Root", -1, (0.5, -0.0, 1e-7), ("Yrotation", "Xposition", "Zrotation"), 0),
        Joint("Mid Joint", 0, (1.25, 2.0, -3.0), (), 3),
        Joint("Tip", 1, (0.0, 1.0, 0.0), ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"), 3,
              ((0.0, 0.5, 0.0), (0.1, 0.2, 0.3))),
        Joint("Other", -1, (10.0, 0.0, 0.0), ("Xrotation",), 9, ((1.0, 1.0, 1.0),)),
    )  # fmt: skip
    return Skeleton(joints)


def test_roundtrip_synthetic_session():
    motion, _ = make_session("squat", n_reps=2, seed=3)
    back = _roundtrip(motion)
    _assert_same(motion, back, 5e-7 + 1e-12)
    assert back.skeleton.skeleton_id == cmu_skeleton().skeleton_id


@pytest.mark.parametrize("precision", [0, 2, 4, 9])
def test_roundtrip_within_precision(precision, rng):
    motion, _ = make_session("elbow_flexion", n_reps=1, seed=1)
    vals = motion.values + rng.normal(0, 50, motion.values.shape)
    m = Motion(motion.skeleton, motion.frame_time, vals)
    back = _roundtrip(m, precision=precision)
    _assert_same(m, back, 0.5 * 10.0**-precision * (1 + 1e-9) + 1e-9)


def test_odd_layout_roundtrip(rng):
    skel = _odd_skeleton()
    vals = rng.uniform(-500, 500, (7, skel.n_channels))
    vals[0, 0] = -1e-12  # written as 0, not -0
    text = format_bvh(skel, values=vals, frame_time=1 / 120)
    assert "-0.000000 " not in text.split("MOTION")[1]
    back = read_bvh(text.encode())
    assert _fields(back.skeleton) == _fields(skel)
    assert back.skeleton.skeleton_id == skel.skeleton_id
    assert back.frame_time == 1 / 120
    np.testing.assert_allclose(back.values, vals, atol=5e-7)
    # The channel-less joint is written with CHANNELS 0, indented with tabs.
    assert "\t\tCHANNELS 0\n" in text
    assert text.count("End Site") == 3


def test_columns_follow_channel_start(rng):
    """A hand-built skeleton whose channel_start does not follow joint order is laid out by channel_start."""
    joints = (
        Joint("A", -1, (0.0, 0.0, 0.0), ("Xrotation", "Yrotation"), 1),
        Joint("B", 0, (1.0, 0.0, 0.0), ("Zrotation",), 0),
    )
    vals = rng.normal(size=(3, 3))
    back = read_bvh(format_bvh(Skeleton(joints), values=vals, frame_time=0.1).encode())
    np.testing.assert_allclose(back.values, vals[:, [1, 2, 0]], atol=5e-7)


def test_layout_is_tabbed_and_standard():
    motion, _ = make_session("elbow_flexion", n_reps=1, seed=0)
    text = format_bvh(motion)
    lines = text.split("\n")
    assert lines[:4] == ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0 0 0"]
    assert lines[4] == "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
    assert "\tJOINT LHipJoint" in lines
    assert f"Frames: {motion.n_frames}" in lines
    assert text.endswith("\n") and not text.endswith("\n\n")
    assert not any(line != line.rstrip() for line in lines)
    assert "    " not in text.split("MOTION")[0]


def test_write_path_atomic_and_returns_path(tmp_path):
    motion, _ = make_session("hip_abduction", n_reps=1, seed=0)
    out = write_bvh(motion, tmp_path / "s.bvh")
    assert out == tmp_path / "s.bvh"
    assert [p.name for p in tmp_path.iterdir()] == ["s.bvh"]
    _assert_same(motion, read_bvh(out), 5e-7 + 1e-12)
    assert read_bvh(write_bvh(motion, str(tmp_path / "t.bvh"))).n_frames == motion.n_frames


def test_write_failure_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    motion, _ = make_session("hip_abduction", n_reps=1, seed=0)
    target = tmp_path / "s.bvh"
    target.write_bytes(b"old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_bvh(motion, target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["s.bvh"]


def test_write_to_open_files():
    motion, _ = make_session("elbow_flexion", n_reps=1, seed=0)
    text = io.StringIO()
    binary = io.BytesIO()
    assert write_bvh(motion, text) is None
    assert write_bvh(motion, binary) is None
    assert text.getvalue().encode() == binary.getvalue() == format_bvh(motion).encode()


def test_deterministic_bytes():
    motion, _ = make_session("squat", n_reps=1, seed=5)
    assert format_bvh(motion) == format_bvh(motion)


def test_bad_inputs():
    motion, _ = make_session("elbow_flexion", n_reps=1, seed=0)
    skel = motion.skeleton
    with pytest.raises(ParameterError, match=r"values.shape=\(4, 5\), must be \(n_frames, 96\)"):
        format_bvh(skel, values=np.zeros((4, 5)), frame_time=0.1)
    with pytest.raises(ParameterError, match="0 frames"):
        format_bvh(skel, values=np.zeros((0, 96)), frame_time=0.1)
    bad = np.zeros((2, 96))
    bad[1, 7] = np.nan
    with pytest.raises(ParameterError, match=r"values\[1, 7\]=nan, must be finite"):
        format_bvh(skel, values=bad, frame_time=0.1)
    with pytest.raises(ParameterError, match="frame_time=0.0, must be > 0"):
        format_bvh(skel, values=np.zeros((2, 96)), frame_time=0.0)
    with pytest.raises(ParameterError, match="values and frame_time are required"):
        format_bvh(skel)
    with pytest.raises(ParameterError, match="pass a Skeleton instead"):
        format_bvh(motion, values=motion.values)
    with pytest.raises(ParameterError, match=r"precision=16, must be an integer in \[0, 15\]"):
        format_bvh(motion, precision=16)
    with pytest.raises(ParameterError, match="precision=True"):
        format_bvh(motion, precision=True)
    with pytest.raises(ParameterError, match="must be a Motion or a Skeleton"):
        format_bvh("not a motion")


@pytest.mark.parametrize(
    "joints, match",
    [
        ((Joint("A", -1, (0, 0, 0), ("Xrotation",), 0), Joint("A", 0, (0, 0, 0), ("Xrotation",), 1)), "repeats"),
        ((Joint("A  B", -1, (0, 0, 0), ("Xrotation",), 0),), "single spaces"),
        ((Joint("A{", -1, (0, 0, 0), ("Xrotation",), 0),), "without braces"),
        ((Joint("", -1, (0, 0, 0), ("Xrotation",), 0),), "non-empty"),
        ((Joint("A", -1, (0, 0, 0), ("Wrotation",), 0),), "must be among"),
        ((Joint("A", -1, (0, 0, 0), ("Xrotation", "Xrotation"), 0),), "repeat a channel"),
        ((Joint("A", -1, (0, float("inf"), 0), ("Xrotation",), 0),), "3 finite numbers"),
        ((Joint("A", 1, (0, 0, 0), ("Xrotation",), 0),), "parent=1"),
        ((Joint("A", -1, (0, 0, 0), (), 0),), "no channels"),
        (
            (
                Joint("A", -1, (0, 0, 0), ("Xrotation",), 0),
                Joint("B", 0, (0, 0, 0), ("Xrotation",), 1),
                Joint("C", 0, (0, 0, 0), ("Xrotation",), 2),
                Joint("D", 1, (0, 0, 0), ("Xrotation",), 3),
            ),
            "depth-first file order",
        ),
    ],
)
def test_bad_skeletons(joints, match):
    skel = Skeleton(joints)
    with pytest.raises(ParameterError, match=match):
        format_bvh(skel, values=np.zeros((1, skel.n_channels)), frame_time=0.1)


@pytest.mark.shared
@pytest.mark.parametrize(
    "path", REAL_FILES or [None], ids=[str(p.relative_to(SHARED_BVH)) for p in REAL_FILES] or ["absent"]
)
def test_roundtrip_real_files(path):
    if path is None:
        pytest.skip(NO_SHARED)
    original = read_bvh(path)
    back = _roundtrip(original)
    _assert_same(original, back, 1e-6)
    # Writing what was read back gives the same bytes again (the format is a fixed point).
    assert format_bvh(back) == format_bvh(original)
