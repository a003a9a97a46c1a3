"""The exact MOTION-block kernel: bit-identical to float()/np.loadtxt, or it steps aside."""

from __future__ import annotations

import io
import random
import re
from pathlib import Path

import numpy as np
import pytest

from pipeline._numparse import BAD_ROW, FALLBACK, OK, Sha256, _parse_block, parse_rows
from pipeline.bvh import read_bvh
from pipeline.errors import BvhError

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bvh"
FILES = sorted(DATA.rglob("*.bvh")) if DATA.is_dir() else []


def bits(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def kernel(text: str | bytes, n_cols: int):
    raw = text.encode() if isinstance(text, str) else text
    return parse_rows(raw, n_cols)


def random_decimal(rng: random.Random) -> str:
    sign = rng.choice(["", "", "-", "+"])
    n_digits = rng.randint(1, 17)
    digits = "".join(rng.choice("0123456789") for _ in range(n_digits))
    form = rng.randrange(6)
    if form == 0:  # integer
        body = digits
    elif form == 1:  # leading dot
        body = "." + digits
    elif form == 2:  # trailing dot
        body = digits + "."
    else:
        cut = rng.randint(0, n_digits)
        body = digits[:cut] + "." + digits[cut:]
        if body == ".":
            body = "0.0"
    if rng.random() < 0.35:
        body += rng.choice("eE") + rng.choice(["", "+", "-"]) + str(rng.randint(0, 40))
    return sign + body


def test_random_decimals_bit_identical_to_float():
    rng = random.Random(20240601)
    n_cols = 7
    toks = [random_decimal(rng) for _ in range(n_cols * 6000)]
    rows = [" ".join(toks[i : i + n_cols]) for i in range(0, len(toks), n_cols)]
    values, status, _ = kernel("\n".join(rows) + "\n", n_cols)
    assert status == OK
    expect = np.array([float(t) for t in toks]).reshape(-1, n_cols)
    assert values.shape == expect.shape
    np.testing.assert_array_equal(bits(values), bits(expect))


def test_many_deferred_tokens():
    toks = ["1e-30", "2", "3.5e-25", "123456789012345678901", "4", "5e30", "6e-23", "7", "0.1e-40", "8"] * 50
    values, status, _ = parse_rows((" ".join(toks) + "\n").encode(), len(toks))
    assert status == OK
    np.testing.assert_array_equal(bits(values[0]), bits([float(t) for t in toks]))


def test_raw_kernel_fast_path_alone_matches_float():
    # Only fast-path numbers (<= 15 digits, small exponents): nothing may be deferred.
    rng = random.Random(7)
    toks = []
    for _ in range(20000):
        d = "".join(rng.choice("0123456789") for _ in range(rng.randint(1, 15)))
        cut = rng.randint(0, len(d))
        toks.append(rng.choice(["", "-"]) + d[:cut] + "." + d[cut:] + (f"e{rng.randint(-5, 5)}" if rng.random() < 0.2 else ""))
    toks = [t if re.search(r"\d", t) else "0" for t in toks]
    buf = np.frombuffer((" ".join(toks) + "\n").encode(), dtype=np.uint8)
    values, status, bad, n_def = _parse_block(buf, len(toks))
    assert (status, bad, n_def) == (OK, -1, 0)
    np.testing.assert_array_equal(bits(values[0]), bits([float(t) for t in toks]))


@pytest.mark.parametrize(
    "tok",
    ["0", "-0", "-0.0", "+0", ".5", "5.", "-.5", "+.5e1", "1e22", "1e-22", "9007199254740991", "9007199254740993",
     "123456789012345678", "1234567890123456789", "0.1234567890123456789012345", "3.88251e-19", "1e-300", "1e300",
     "4.9e-324", "2.2250738585072014e-308", "1.7976931348623157e308", "0.000000000000000000000000000", "00000000000000000000001.5",
     "1E5", "1e+05", "1e-05", "179.999999999999999999"],
)
def test_edge_numbers_equal_float(tok):
    values, status, _ = kernel(f"{tok} 1\n", 2)
    assert status == OK
    assert bits(values[0, 0]) == bits(float(tok)), tok
    assert values[0, 1] == 1.0


def test_rows_blank_lines_tabs_and_missing_final_newline():
    values, status, _ = kernel("\n  \n1\t2  3\n\n\t \n4 5 6", 3)
    assert status == OK
    np.testing.assert_array_equal(values, [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize("eol", ["\r\n", "\r", "\r\r\n"])
def test_crlf_and_cr_end_lines_like_lf(eol):
    values, status, _ = kernel(f"1 2 3{eol}{eol}4 5 6{eol}", 3)
    assert status == OK
    np.testing.assert_array_equal(values, [[1, 2, 3], [4, 5, 6]])
    assert kernel(f"1 2 3{eol}4 5{eol}", 3)[1:] == (BAD_ROW, 1 if eol != "\r\r\n" else 2)


@pytest.mark.parametrize("text,line", [("1 2 3\n4 5\n", 1), ("1 2 3\n4 5 6 7\n", 1), ("1 2\n", 0), ("\n\n1 2 3 4", 2)])
def test_wrong_value_count_is_bad_row(text, line):
    values, status, bad = kernel(text, 3)
    assert (values, status, bad) == (None, BAD_ROW, line)


@pytest.mark.parametrize("tok", ["nan", "inf", "-inf", "NaN", "abc", "1,5", "1.2.3", "--1", "+-1", "1e", "1e+", ".", "-", "e5", "1_0", "0x10", "1e400", "1\x0b2"])
def test_other_tokens_fall_back(tok):
    values, status, _ = kernel(f"1 {tok} 2\n", 3)
    assert values is None and status == FALLBACK


def test_kernel_refuses_a_buffer_without_trailing_sentinel():
    assert _parse_block(np.frombuffer(b"1 2", dtype=np.uint8), 2)[1] == FALLBACK
    assert _parse_block(np.frombuffer(b"", dtype=np.uint8), 2)[1] == FALLBACK
    assert parse_rows(b"1 2", 2)[1] == OK  # parse_rows appends it


def test_output_is_sized_by_lines_not_declared_frames():
    buf = np.frombuffer(b"1 2\n" * 5 + b"\n" * 3, dtype=np.uint8)
    values, status, _, _ = _parse_block(buf, 2)
    assert status == OK and values.shape == (5, 2)


@pytest.mark.parametrize("eol", ["\n", "\r\n"])
def test_large_block_split_in_two_halves(eol):
    rng = np.random.default_rng(3)
    vals = rng.uniform(-180, 180, size=(30000, 8)).round(4)
    vals[::7, 3] = 1e-30  # deferred tokens in both halves
    text = eol.join(" ".join(repr(float(v)) for v in row) for row in vals) + eol
    assert len(text) > (1 << 20)
    values, status, _ = kernel(text, 8)
    assert status == OK
    np.testing.assert_array_equal(bits(values), bits(vals))
    lines = text.split(eol)
    bad = list(lines)
    bad[25000] = "1 2 3"
    assert kernel(eol.join(bad), 8)[1:] == (BAD_ROW, 25000)
    bad = list(lines)
    bad[26000] = bad[26000].replace(" ", " nan ", 1)
    assert kernel(eol.join(bad), 8)[1] == FALLBACK
    bad[2] = "1"
    assert kernel(eol.join(bad), 8)[1:] == (BAD_ROW, 2)


def test_sha256_thread_matches_hashlib():
    import hashlib

    big = bytes(range(256)) * 8192  # 2 MiB: hashed on the helper thread
    assert Sha256(big).hexdigest() == hashlib.sha256(big).hexdigest()
    assert Sha256(b"abc").hexdigest() == hashlib.sha256(b"abc").hexdigest()


# ----------------------------------------------------------------------------- real files


def _block(path: Path) -> tuple[bytes, int]:
    data = path.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    m = re.search(rb"(?im)^[ \t]*frame time[^\n]*\n", data)
    return data[m.end() :], read_bvh(path).skeleton.n_channels


@pytest.mark.skipif(not FILES, reason=f"real BVH set not present at {DATA}")
@pytest.mark.parametrize("path", FILES or [None], ids=lambda p: p.name if p else "absent")
def test_real_files_bit_identical_to_loadtxt(path):
    block, n_ch = _block(path)
    expect = np.loadtxt(io.BytesIO(block), dtype=np.float64, ndmin=2, comments=None)
    values, status, _ = parse_rows(block, n_ch)
    assert status == OK
    assert values.shape == expect.shape
    np.testing.assert_array_equal(bits(values), bits(expect))
    np.testing.assert_array_equal(bits(read_bvh(path).values), bits(expect))


# ------------------------------------------------------------- read_bvh: same result or error

HEAD = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 3 Xposition Yposition Zposition
}
MOTION
Frames: 2
Frame Time: 0.01
"""


def _legacy(text: str):
    """What the reader did before the kernel: np.loadtxt plus the slow locate path."""
    from pipeline.bvh import _locate_row_problem

    block = text.split("Frame Time: 0.01\n", 1)[1].encode()
    try:
        values = np.loadtxt(io.BytesIO(block), dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return _locate_row_problem(block, 10, 3, "t.bvh")
    if values.shape[1] != 3 or not np.isfinite(values).all():
        return _locate_row_problem(block, 10, 3, "t.bvh")
    return values


@pytest.mark.parametrize(
    "rows",
    [
        "1 2 3\n4 5 6\n",
        "1 2 nan\n4 5 6\n",
        "1 2 3\ninf 5 6\n",
        "1 2 3\n4 -inf 6\n",
        "1.2345678901234567890123456 2 3\n4 5 6\n",
        "1e300 2 3\n4 5 1e-300\n",
        "1e400 2 3\n4 5 6\n",
        "1 2 3\n4 5 garbage\n",
        "1 2 3\n4 5 6,0\n",
        "1 2 3\n4 5\n",
        "1 2 3 4\n4 5 6\n",
        "1 2 nan\n4 5\n",
        "1 2\n4 5 nan\n",
        "\n1 2 3\n\n\n4 5 6\n\n",
        "1 2 3\n4 5 6\n7 8 9\n",
        "1\x0c2 3\n4 5 6\n",
    ],
)
@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r"], ids=["lf", "crlf", "cr"])
def test_read_bvh_same_values_or_same_error_as_loadtxt_path(rows, eol):
    text = HEAD + rows
    legacy = _legacy(text)  # the old reader normalised line ends first
    raw = text.replace("\n", eol).encode()
    if isinstance(legacy, BvhError):
        with pytest.raises(BvhError) as info:
            read_bvh(raw, label="t.bvh")
        assert str(info.value) == str(legacy)
        assert info.value.line == legacy.line
        return
    if legacy.shape[0] != 2:
        with pytest.raises(BvhError, match=f"Frames: 2 declared but the file holds {legacy.shape[0]} MOTION rows"):
            read_bvh(raw, label="t.bvh")
        return
    m = read_bvh(raw, label="t.bvh")
    np.testing.assert_array_equal(bits(m.values), bits(legacy))
    assert not m.values.flags.writeable
