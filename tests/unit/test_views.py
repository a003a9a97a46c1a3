"""Pictures of matrices (pipeline.views), their PNGs (pipeline.images) and the report's SVG kit.

The views are checked against a slow obvious reference, and the streamed decode's pictures
against the pictures of the whole matrices it never holds.
"""

from __future__ import annotations

import io
import itertools
import math

import matplotlib.image as mpimg
import numpy as np
import pytest

from pipeline.errors import ParameterError
from pipeline.hmm import evidence_inverse, forward_filter, forward_viterbi, transition_gaussian
from pipeline.images import gray_png, palette_png, read_gray_png, with_palette
from pipeline.report.svgplot import Plot, nice_ticks
from pipeline.views import PROBABILITY_RANGE, ViewMaker, to_levels, view_of, view_steps


def view_ref(m: np.ndarray, rs: int, cs: int, pool: str) -> np.ndarray:
    """Every cs-th column; rows pooled in groups of rs, one cell at a time."""
    fn = min if pool == "min" else max
    rows = math.ceil(m.shape[0] / rs)
    cols = list(range(0, m.shape[1], cs))
    out = np.empty((rows, len(cols)), dtype=np.float32)
    for i in range(rows):
        for j, c in enumerate(cols):
            out[i, j] = fn(float(m[r, c]) for r in range(i * rs, min((i + 1) * rs, m.shape[0])))
    return out


@pytest.mark.parametrize("shape,view", [((53, 97), (10, 20)), ((7, 5), (240, 720)), ((100, 1000), (33, 7)), ((1, 1), (1, 1))])
@pytest.mark.parametrize("pool", ["min", "max"])
def test_view_is_strided_columns_and_pooled_rows(rng, shape, view, pool):
    m = rng.normal(size=shape).astype(np.float32)
    v = view_of(m, pool, view)
    rs, cs = view_steps(*shape, view)
    assert (v.row_step, v.col_step) == (rs, cs)
    assert v.values.shape[0] <= view[0] and v.values.shape[1] <= view[1]
    np.testing.assert_array_equal(v.values, view_ref(m, rs, cs, pool))


def test_view_from_blocks_in_any_order_equals_the_whole(rng):
    m = rng.uniform(size=(61, 500))
    whole = view_of(m, "max", (16, 64))
    maker = ViewMaker(61, 500, "max", (16, 64))
    cuts = [0, 64, 65, 200, 333, 500]
    for a, b in reversed(list(itertools.pairwise(cuts))):
        maker.add(m[:, a:b], a)
    np.testing.assert_array_equal(maker.result().values, whole.values)
    frames_first = ViewMaker(61, 500, "max", (16, 64))
    frames_first.add(m.T, 0, frames_first=True)
    np.testing.assert_array_equal(frames_first.result().values, whole.values)


def test_view_rejects_bad_input():
    with pytest.raises(ParameterError, match="pool"):
        ViewMaker(3, 3, "mean")
    with pytest.raises(ParameterError, match="block shape"):
        ViewMaker(3, 10, "min").add(np.zeros((4, 2)), 0)
    with pytest.raises(ParameterError, match="block shape"):
        ViewMaker(3, 10, "min").add(np.zeros((3, 4)), 8)
    with pytest.raises(ParameterError, match=">= 1"):
        view_steps(0, 5)


@pytest.mark.parametrize("block_frames,budget", [(None, 1 << 28), (64, 1 << 28), (64, 1)], ids=["whole", "b64", "ckpt64"])
def test_the_streamed_decode_pictures_the_matrices_it_never_holds(rng, block_frames, budget):
    D = rng.uniform(0.05, 40.0, size=(150, 700)).astype(np.float32)
    band = transition_gaussian(150, sigma2=1.0, floor=1e-4)
    plain = forward_viterbi(D, band, block_frames=block_frames, memory_budget=budget)
    r = forward_viterbi(lambda a, b: D[:, a:b], band, n_frames=700, block_frames=block_frames, memory_budget=budget, view=(40, 90))
    # the pictures change nothing else
    np.testing.assert_array_equal(r.viterbi_path, plain.viterbi_path)
    np.testing.assert_array_equal(r.filter.confidence, plain.filter.confidence)
    assert r.filter.posterior is None and plain.views is None
    P = forward_filter(evidence_inverse(D), band, keep_posterior=True).posterior
    np.testing.assert_array_equal(r.views["difference"].values, view_of(D, "min", (40, 90)).values)
    np.testing.assert_array_equal(r.views["posterior"].values, view_of(P, "max", (40, 90)).values)


def test_levels_linear_and_log():
    lv, lo, hi = to_levels(np.array([[0.0, 50.0, np.nan, 1e9]]), "linear")
    assert lo == 0.0 and 50.0 < hi < 1e9 and lv[0, 0] == 0 and lv[0, 2] == 0 and lv[0, 3] == 255
    lv, lo, hi = to_levels(np.array([[1.0, 1e-2, 1e-4, 0.0, 1e-9]]), "log10")
    assert (lo, hi) == PROBABILITY_RANGE
    np.testing.assert_array_equal(lv[0], [255, 128, 0, 0, 0])  # log10 -2 is half way from -4 to 0
    with pytest.raises(ParameterError, match="scale"):
        to_levels(np.zeros((1, 1)), "sqrt")


def test_png_round_trip_and_palette_colours(rng):
    px = rng.integers(0, 256, size=(37, 53), dtype=np.uint8)
    png = gray_png(px)
    np.testing.assert_array_equal(read_gray_png(png), px)
    grey = mpimg.imread(io.BytesIO(png), format="png")  # another PNG reader agrees
    np.testing.assert_array_equal(np.round(grey * 255).astype(np.uint8), px)
    pal = rng.integers(0, 256, size=(256, 3), dtype=np.uint8)
    coloured = mpimg.imread(io.BytesIO(with_palette(png, pal)), format="png")[..., :3]
    np.testing.assert_array_equal(np.round(coloured * 255).astype(np.uint8), pal[px])
    assert palette_png(px, pal) == with_palette(png, pal)
    with pytest.raises(ParameterError, match="uint8"):
        gray_png(px.astype(np.int16))
    with pytest.raises(ParameterError, match="palette"):
        with_palette(png, pal[:10])
    with pytest.raises(ParameterError, match="not a PNG"):
        read_gray_png(b"GIF89a")


def test_nice_ticks_are_round_and_inside():
    assert nice_ticks(0, 100, 5) == [0, 20, 40, 60, 80, 100]
    assert nice_ticks(-0.5, 164.5, 8) == [0, 50, 100, 150]  # the first round step at least range / n
    t = nice_ticks(0.013, 0.094, 6)
    assert t[0] >= 0.013 and t[-1] <= 0.094 and len(t) >= 3
    assert nice_ticks(3, 3) == [3]


def test_plot_maps_data_to_the_axes_box():
    p = Plot(500, 300, 0, 100, 10, 20, left=50, right=50, top=20, bottom=80)
    assert (p.x(0), p.x(100), p.y(10), p.y(20)) == (50, 450, 220, 20)  # y up
    down = Plot(500, 300, 0, 100, 10, 20, left=50, right=50, top=20, bottom=80, y_down=True)
    assert (down.y(10), down.y(20)) == (20, 220)  # matrix rows: the first on top
    log = Plot(500, 300, 0, 1, 1e-3, 1e1, left=0, right=0, top=0, bottom=100, y_log=True)
    assert math.isclose(log.y(1e-1), 100.0)  # half way in decades
