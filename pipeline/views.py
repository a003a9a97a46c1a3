"""Matrices shrunk for a picture: what a report draws of D and the posterior, never the whole.

A session report shows the difference matrix and the path probabilities as images a screen can
show (a few hundred pixels each way). The decode makes them a block of frames at a time and
never holds them whole (:func:`pipeline.hmm.forward_viterbi`), so the picture is made there,
block by block, in memory of the picture's size: every ``col_step``-th frame, and the states
pooled in groups of ``row_step`` (the minimum of D, so the dark valley a path runs through
stays visible; the maximum of a probability, so a thin certain path does).

Public API
----------
- :class:`MatrixView` : the shrunk matrix and its steps.
- :class:`ViewMaker` : builds a :class:`MatrixView` from column blocks of a matrix.
- :func:`view_of` : the view of a whole matrix (tests, and matrices already in memory).
- :func:`view_steps` : the steps that fit ``n_rows x n_cols`` into ``max_rows x max_cols``.
- :func:`view_rows` : a session's pictures as rows of ``schemas.lake.SESSION_VIEWS``.
- :func:`to_levels` : a view's values as grey levels 0-255 on a stated scale.
- :data:`VIEW_SHAPE` : the default largest view, rows x columns.

No I/O and no drawing here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.errors import ParameterError

__all__ = ["PROBABILITY_RANGE", "SCALES", "VIEW_SHAPE", "MatrixView", "ViewMaker", "to_levels", "view_of", "view_rows", "view_steps"]

#: largest view (rows, columns): about the pixels a report's figure has on a screen
VIEW_SHAPE = (240, 720)

_POOLS = {"min": (np.minimum, np.inf), "max": (np.maximum, -np.inf)}


@dataclass(frozen=True, eq=False)
class MatrixView:
    """A matrix ``[n_rows, n_cols]`` shrunk to ``values [ceil(n_rows / row_step), ceil(n_cols / col_step)]``.

    ``values[i, j]`` pools rows ``i*row_step ... (i+1)*row_step - 1`` of column ``j*col_step``.

    Attributes
    ----------
    values : ndarray float32
    row_step, col_step : int >= 1
    n_rows, n_cols : int, the whole matrix's shape
    pool : {"min", "max"}
    """

    values: np.ndarray
    row_step: int
    col_step: int
    n_rows: int
    n_cols: int
    pool: str


def view_steps(n_rows: int, n_cols: int, shape: tuple[int, int] = VIEW_SHAPE) -> tuple[int, int]:
    """``(row_step, col_step)``: the smallest steps that make the view at most ``shape``."""
    max_rows, max_cols = (int(v) for v in shape)
    if min(n_rows, n_cols, max_rows, max_cols) < 1:
        raise ParameterError(f"matrix {n_rows} x {n_cols}, view {shape!r}: every size must be >= 1")
    return max(1, math.ceil(n_rows / max_rows)), max(1, math.ceil(n_cols / max_cols))


class ViewMaker:
    """Collects a :class:`MatrixView` from blocks of columns given in any order.

    Parameters
    ----------
    n_rows, n_cols : int, the whole matrix's shape
    pool : {"min", "max"}
    shape : (int, int), the largest view
    """

    def __init__(self, n_rows: int, n_cols: int, pool: str, shape: tuple[int, int] = VIEW_SHAPE):
        if pool not in _POOLS:
            raise ParameterError(f"pool={pool!r}, must be one of {sorted(_POOLS)}")
        self.n_rows, self.n_cols, self.pool = int(n_rows), int(n_cols), pool
        self.row_step, self.col_step = view_steps(self.n_rows, self.n_cols, shape)
        fill = _POOLS[pool][1]
        self._values = np.full((-(-self.n_rows // self.row_step), -(-self.n_cols // self.col_step)), fill, dtype=np.float32)

    def add(self, block: np.ndarray, t0: int, *, frames_first: bool = False) -> None:
        """Columns ``t0 ... t0 + k - 1`` of the matrix: ``block [n_rows, k]`` (``[k, n_rows]``
        with ``frames_first``)."""
        b = np.asarray(block)
        if frames_first:
            b = b.T
        if b.ndim != 2 or b.shape[0] != self.n_rows or t0 < 0 or t0 + b.shape[1] > self.n_cols:
            raise ParameterError(f"block shape={b.shape!r} at column {t0}, the matrix is {self.n_rows} x {self.n_cols}")
        cs = self.col_step
        first = -(-t0 // cs) * cs  # the first kept column in the block
        cols = np.arange(first, t0 + b.shape[1], cs)
        if not len(cols):
            return
        picked = b[:, cols - t0].astype(np.float32, copy=False)
        self._values[:, cols // cs] = _pool_rows(picked, self.row_step, self.pool)

    def result(self) -> MatrixView:
        return MatrixView(self._values, self.row_step, self.col_step, self.n_rows, self.n_cols, self.pool)


def _pool_rows(x: np.ndarray, step: int, pool: str) -> np.ndarray:
    """Rows of ``x [n, k]`` pooled in groups of ``step`` (the last group may be shorter)."""
    if step == 1:
        return x
    fn, fill = _POOLS[pool]
    n, k = x.shape
    pad = -n % step
    if pad:
        x = np.concatenate([x, np.full((pad, k), fill, dtype=x.dtype)])
    return fn.reduce(x.reshape(-1, step, k), axis=1)


def view_of(matrix: np.ndarray, pool: str, shape: tuple[int, int] = VIEW_SHAPE) -> MatrixView:
    """The :class:`MatrixView` of a whole matrix ``[n_rows, n_cols]``."""
    m = np.asarray(matrix)
    if m.ndim != 2:
        raise ParameterError(f"matrix shape={m.shape!r}, must be 2-d")
    maker = ViewMaker(m.shape[0], m.shape[1], pool, shape)
    maker.add(m, 0)
    return maker.result()


#: how a view's values become grey levels 0-255: "linear" from ``value_min`` to ``value_max``;
#: "log10" of the value from ``10**value_min`` to ``10**value_max``
SCALES = frozenset({"linear", "log10"})

#: the probabilities a "log10" picture shows: 1e-4 (white) to 1 (black)
PROBABILITY_RANGE = (-4.0, 0.0)


def to_levels(values: np.ndarray, scale: str) -> tuple[np.ndarray, float, float]:
    """``(uint8 levels, value_min, value_max)`` of a view's values.

    ``"linear"`` (differences, degrees): 0 to the 99th percentile of the finite values, larger
    values at 255. ``"log10"`` (probabilities): :data:`PROBABILITY_RANGE` of ``log10``. NaN is 0.
    """
    v = np.asarray(values, dtype=np.float64)
    if scale == "linear":
        finite = v[np.isfinite(v)]
        lo, hi = 0.0, float(np.percentile(finite, 99)) if finite.size else 1.0
        hi = max(hi, 1e-9)
        x = v
    elif scale == "log10":
        lo, hi = PROBABILITY_RANGE
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.log10(np.clip(v, 10.0**lo, 1.0))
    else:
        raise ParameterError(f"scale={scale!r}, must be one of {sorted(SCALES)}")
    t = np.clip((np.nan_to_num(x, nan=lo) - lo) / (hi - lo), 0.0, 1.0)
    return np.round(t * 255).astype(np.uint8), lo, hi


def _frames_per_step(index) -> float:
    """Original frames per analysis-rate step of a resampling ``index`` (analysis -> original)."""
    ix = np.asarray(index)
    return float((ix[-1] - ix[0]) / (len(ix) - 1)) if len(ix) > 1 else 1.0


_VIEW_COLUMNS = ["segment", "view", "n_rows", "n_cols", "frame_start", "col_frames", "row_start", "row_frames",
                 "scale", "value_min", "value_max", "labels", "label_rows", "path", "png"]  # fmt: skip


def _row(view: MatrixView, kind: str, scale: str, *, segment, frame_start: float, col_frames: float,
         row_start: float, row_frames: float, labels=None, label_rows=None, path=None) -> dict:  # fmt: skip
    from pipeline.images import gray_png

    levels, lo, hi = to_levels(view.values, scale)
    return {
        "segment": segment, "view": kind, "n_rows": levels.shape[0], "n_cols": levels.shape[1],
        "frame_start": float(frame_start), "col_frames": float(col_frames) * view.col_step,
        "row_start": float(row_start), "row_frames": float(row_frames) * view.row_step,
        "scale": scale, "value_min": lo, "value_max": hi, "labels": labels, "label_rows": label_rows,
        "path": path, "png": gray_png(levels),
    }  # fmt: skip


def view_rows(n_frames: int, recognition, aligned) -> pd.DataFrame:
    """A session's pictures, one row each (the columns of ``schemas.lake.SESSION_VIEWS`` but the
    session id and version): the library decode's posterior over the whole session (``"library"``,
    from ``recognition.views``) and, for each aligned segment, its D (``"difference"``) and
    posterior (``"posterior"``) from ``alignment.views``.

    Parameters
    ----------
    n_frames : int, the session's frames
    recognition : :class:`pipeline.recognize.Recognition` (``views``, ``names``, ``block_starts``, ``path``)
    aligned : iterable of (segment, span_start, template_start, alignment): the segment's index,
        its first frame, the template frame its alignment's template frame 0 is (the template's
        active start) and its :class:`~pipeline.align.Alignment` (None, or without ``views``: no
        pictures)
    """
    rows = []
    lib = (getattr(recognition, "views", None) or {}).get("posterior")
    if lib is not None:
        per_col = n_frames / lib.n_cols  # session frames per analysis frame
        cols = np.minimum(np.round(np.arange(lib.values.shape[1]) * lib.col_step * per_col), n_frames - 1).astype(np.int64)
        rows.append(_row(lib, "library", "log10", segment=None, frame_start=0.0, col_frames=per_col, row_start=0.0,
                         row_frames=1.0, labels=list(recognition.names), label_rows=[int(b) for b in recognition.block_starts],
                         path=np.asarray(recognition.path)[cols].astype(np.int32).tolist()))  # fmt: skip
    for segment, span_start, template_start, al in aligned:
        if al is None or not al.views:
            continue
        where = dict(segment=segment, frame_start=float(span_start), col_frames=_frames_per_step(al.exercise_index),
                     row_start=float(template_start + al.template_index[0]), row_frames=_frames_per_step(al.template_index))  # fmt: skip
        rows.append(_row(al.views["difference"], "difference", "linear", **where))
        rows.append(_row(al.views["posterior"], "posterior", "log10", **where))
    df = pd.DataFrame(rows, columns=_VIEW_COLUMNS)
    df["segment"] = df["segment"].astype("Int32")
    return df
