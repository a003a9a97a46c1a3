"""Matplotlib figures on the Agg canvas and their PNG bytes, shared by the report modules.

Public API
----------
- :func:`figure_png` : a figure as PNG bytes (re-exported by :mod:`pipeline.report`).
- :func:`plain_text` : a decorator: the figure a builder makes treats every label as plain
  text, never as mathtext (a template named ``knee $x$`` must not stop a report).

No display and no pyplot: every figure is a :class:`matplotlib.figure.Figure` with its own
Agg canvas, drawn at :data:`_DPI` dots per inch.
"""

from __future__ import annotations

import functools
import io

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["figure_png", "plain_text"]

_DPI = 110


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Figure) -> bytes:
    """The figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return buf.getvalue()


def plain_text(build):
    """Run a figure builder with ``text.parse_math`` off: matplotlib reads it when each text is
    made, so names from files (templates, exercises, joints) with ``$`` in them are drawn as
    written instead of being parsed (and failing) as mathtext."""

    @functools.wraps(build)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context({"text.parse_math": False}):
            return build(*args, **kwargs)

    return wrapper
