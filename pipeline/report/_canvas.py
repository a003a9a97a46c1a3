"""Matplotlib figures on the Agg canvas and their PNG bytes, shared by the report modules.

Public API
----------
- :func:`figure_png` : a figure as PNG bytes (re-exported by :mod:`pipeline.report`).

No display and no pyplot: every figure is a :class:`matplotlib.figure.Figure` with its own
Agg canvas, drawn at :data:`_DPI` dots per inch.
"""

from __future__ import annotations

import io

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["figure_png"]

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
