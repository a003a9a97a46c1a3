"""BVH reader: grammar corners, exact values, and one clear error per kind of bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.bvh import read_bvh
from pipeline.errors import BvhError

SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Chest
\t{
\t\tOFFSET 0   5.5 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tJOINT Arm
\t\t{
\t\t\tOFFSET 3 0 0
\t\t\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 2 0 0
\t\t\t}
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 1 -4 0
\t\tCHANNELS 1 Xrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -4 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: .0333333
1 2 3 10 20 30 1 2 3 0.5 0.25 0 4 5 6 7
-1.5e1 2 3 0 0 0 0 0 0 0 0 0 0 0 0 -90
"""


def parse(text: str, **kw):
    return read_bvh(text.encode(), label="test.bvh", **kw)


def test_small_file_structure_and_values():
    m = parse(SMALL)
    sk = m.skeleton
    assert sk.names == ["Hips", "Chest", "Arm", "Leg"]
    assert list(sk.parents) == [-1, 0, 1, 0]
    assert sk.joints[2].end_sites == ((2.0, 0.0, 0.0),)
    assert sk.joints[1].offset == (0.0, 5.5, 0.0)
    assert [j.rotation_order for j in sk.joints] == ["ZYX", "XYZ", "YXZ", "X"]
    assert sk.n_channels == 16 and m.n_frames == 2
    assert m.frame_time == pytest.approx(0.0333333)
    assert m.values[1, 0] == -15.0
    e = m.euler_xyz()
    assert e.shape == (2, 4, 3)
    np.testing.assert_array_equal(e[0, 0], [30, 20, 10])  # X, Y, Z of a ZYX joint
    np.testing.assert_array_equal(e[0, 1], [1, 2, 3])  # Chest: XYZ as written
    np.testing.assert_array_equal(e[0, 2], [5, 4, 6])  # Arm: Yrot=4 Xrot=5 Zrot=6 after 3 positions
    assert np.isnan(e[0, 3, 1]) and np.isnan(e[0, 3, 2]) and e[1, 3, 0] == -90
    np.testing.assert_array_equal(m.positions(2)[0], [0.5, 0.25, 0])
    assert e[0, 3, 0] == 7


def test_quaternions_follow_intrinsic_written_order():
    m = parse(SMALL)
    q = m.quaternions()
    # Hips: Zrotation Yrotation Xrotation = Rz(10) @ Ry(20) @ Rx(30)
    expect = Rotation.from_euler("ZYX", [10, 20, 30], degrees=True)
    assert Rotation.from_quat(q[0, 0]).approx_equal(expect, atol=1e-12)
    rz = Rotation.from_euler("z", 10, degrees=True)
    ry = Rotation.from_euler("y", 20, degrees=True)
    rx = Rotation.from_euler("x", 30, degrees=True)
    np.testing.assert_allclose(Rotation.from_quat(q[0, 0]).as_matrix(), (rz * ry * rx).as_matrix(), atol=1e-12)
    # Leg has a single X channel
    assert Rotation.from_quat(q[1, 3]).approx_equal(Rotation.from_euler("x", -90, degrees=True), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_line_endings(newline):
    m = parse(SMALL.replace("\n", newline))
    assert m.n_frames == 2 and m.skeleton.n_joints == 4


def test_spaces_tabs_and_frame_time_forms():
    text = SMALL.replace("\t", "   ").replace("Frame Time: .0333333", "Frame Time:\t0.0333333").replace("Frames: 2", "Frames:\t2")
    m = parse(text)
    assert m.frame_time == pytest.approx(0.0333333)


def test_deep_hierarchy_no_recursion_error():
    depth = 5000
    lines = ["HIERARCHY", "ROOT J0", "{", "OFFSET 0 0 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    for i in range(1, depth):
        lines += [f"JOINT J{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["}"] * depth
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.01", " ".join(["0"] * (3 * depth))]
    m = parse("\n".join(lines))
    assert m.skeleton.n_joints == depth and m.skeleton.joints[-1].parent == depth - 2


BAD = {
    "empty": ("", "empty file"),
    "whitespace": ("   \n\n", "empty file"),
    "not bvh": ("hello world\n", "not a BVH file"),
    "unbalanced open": (SMALL.replace("\t\t\t}\n\t\t}\n\t}", "\t\t\t}\n\t\t}", 1), "unbalanced braces"),
    "unbalanced close": (SMALL.replace("MOTION", "}\nMOTION"), "unbalanced braces"),
    "channel count": (SMALL.replace("CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 4 Xrotation Yrotation Zrotation"), "declares 4 channels but names 3"),
    "channel count low": (SMALL.replace("CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 2 Xrotation Yrotation Zrotation"), "unknown channel name|declares 2"),
    "unknown channel": (SMALL.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Wrotation"), "unknown channel name 'Wrotation'"),
    "no motion": (SMALL.split("MOTION")[0], "no MOTION section"),
    "frames more": (SMALL.replace("Frames: 2", "Frames: 3"), "Frames: 3 declared but the file holds 2"),
    "frames fewer": (SMALL.replace("Frames: 2", "Frames: 1"), "Frames: 1 declared but the file holds 2"),
    "frames zero": (SMALL.replace("Frames: 2", "Frames: 0"), r"Frames: 0, must be > 0"),
    "frames negative": (SMALL.replace("Frames: 2", "Frames: -5"), r"Frames: -5, must be > 0"),
    "frames absurd": (SMALL.replace("Frames: 2", "Frames: 999999999999999"), "999999999999999 declared but the file holds 2"),
    "frames not int": (SMALL.replace("Frames: 2", "Frames: two"), "not an integer"),
    "frame time zero": (SMALL.replace("Frame Time: .0333333", "Frame Time: 0"), "Frame Time: 0, must be > 0"),
    "frame time negative": (SMALL.replace("Frame Time: .0333333", "Frame Time: -0.01"), "must be > 0"),
    "row short": (SMALL.replace("4 5 6 7\n", "4 5 6\n"), "row has 15 values, expected 16"),
    "row long": (SMALL.replace("4 5 6 7\n", "4 5 6 7 8\n"), "row has 17 values, expected 16"),
    "non numeric": (SMALL.replace("4 5 6 7\n", "4 5 abc 7\n"), "'abc' is not a number"),
    "nan": (SMALL.replace("4 5 6 7\n", "4 5 nan 7\n"), "must be finite"),
    "inf": (SMALL.replace("-90\n", "inf\n"), "must be finite"),
    "duplicate joint": (SMALL.replace("JOINT Leg", "JOINT Chest"), "duplicate joint name 'Chest'"),
    "offset not number": (SMALL.replace("OFFSET 3 0 0", "OFFSET 3 x 0"), "OFFSET: 'x' is not a number"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_file_line_and_problem(case):
    text, pattern = BAD[case]
    with pytest.raises(BvhError, match=pattern) as info:
        parse(text)
    assert str(info.value).startswith("test.bvh")


def test_error_line_numbers():
    with pytest.raises(BvhError) as info:
        parse(SMALL.replace("4 5 6 7\n", "4 5 abc 7\n"))
    assert info.value.line == SMALL.splitlines().index("1 2 3 10 20 30 1 2 3 0.5 0.25 0 4 5 6 7") + 1
    with pytest.raises(BvhError) as info:
        parse(SMALL.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Wrotation"))
    assert info.value.line == SMALL.splitlines().index("\t\tCHANNELS 1 Xrotation") + 1
    with pytest.raises(BvhError) as info:
        parse(SMALL.replace("Frames: 2", "Frames: 3"))
    assert info.value.line == SMALL.splitlines().index("Frames: 2") + 1


def test_binary_file_refused():
    with pytest.raises(BvhError, match="binary file"):
        read_bvh(b"HIERARCHY\x00\x01\x02" * 10, label="x.bvh")


def test_size_limit_refused(tmp_path):
    p = tmp_path / "big.bvh"
    p.write_text(SMALL)
    with pytest.raises(BvhError, match="exceeds the size limit of 100 bytes"):
        read_bvh(p, max_bytes=100)


def test_missing_file(tmp_path):
    with pytest.raises(BvhError, match="cannot read file"):
        read_bvh(tmp_path / "nope.bvh")


# ------------------------------------------------------------------ issue 12: inputs that took the night down


def test_read_bvh_refuses_a_fifo_and_a_device_without_blocking(tmp_path):
    import os

    fifo = tmp_path / "pipe.bvh"
    os.mkfifo(fifo)
    with pytest.raises(BvhError, match="FIFO"):
        read_bvh(fifo)
    with pytest.raises(BvhError, match="character device"):
        read_bvh("/dev/zero")


@pytest.mark.parametrize("frame_time", ["10000", "1e300", "1000", "0.00001"])
def test_frame_rate_outside_the_physical_range_is_refused(frame_time):
    """``Frame Time: 10000`` parses; its analysis used 11.7 GB and killed the night."""
    from pipeline.motion import check_frame_rate

    m = parse(SMALL.replace("Frame Time: .0333333", f"Frame Time: {frame_time}"))
    with pytest.raises(BvhError, match="outside the physical range 1 to 1000 fps"):
        check_frame_rate(m)
    assert check_frame_rate(parse(SMALL)) is not None
    assert check_frame_rate(m, fps_range=(1e-301, 1e6)) is m  # the range is a parameter
