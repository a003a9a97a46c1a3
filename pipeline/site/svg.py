"""Inline SVG charts for the clinic site: no image files, no scripts, text a screen reader reads.

Public API
----------
- :func:`sparkline` : a small line of a few values (the index's weekly trends).
- :func:`trend_chart` : a labelled chart of weekly means, per-session points and an optional
  reference line (a patient page's range of motion and coverage).
- :func:`timeline` : a recording as a bar, its segments coloured by exercise and labelled with
  their repetitions (a routine at a glance: the session report and the patient page).

All return one ``<svg>`` element as a string, sized by its ``viewBox`` (it scales with the
page), with ``role="img"`` and an ``aria-label`` that lists the values. Missing values (None,
NaN) leave a gap. Every text is HTML-escaped.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence

__all__ = ["sparkline", "timeline", "trend_chart"]

#: stroke of a normal line and of a line flagged as getting worse
_INK, _WORSE, _REF, _DOT = "#2b6cb0", "#c53030", "#718096", "#4a5568"


def _finite(v) -> bool:
    try:
        return v is not None and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _label(values: Sequence, fmt: str) -> str:
    return ", ".join(format(float(v), fmt) if _finite(v) else "none" for v in values)


def _scale(lo: float, hi: float, a: float, b: float):
    """Map [lo, hi] onto [a, b] (the middle of it when lo == hi)."""
    if hi - lo < 1e-12:
        return lambda v: (a + b) / 2
    return lambda v: a + (float(v) - lo) * (b - a) / (hi - lo)


def _polylines(points: list[tuple[float, float] | None]) -> list[str]:
    """Runs of consecutive points (a None breaks the line) as SVG ``points`` strings."""
    runs, run = [], []
    for p in points:
        if p is None:
            if run:
                runs.append(run)
            run = []
        else:
            run.append(p)
    if run:
        runs.append(run)
    return [" ".join(f"{x:.1f},{y:.1f}" for x, y in r) for r in runs]


def sparkline(values: Sequence, *, label: str, fmt: str = ".1f", worse: bool = False,
              width: int = 120, height: int = 28) -> str:  # fmt: skip
    """A sparkline of ``values`` in order (oldest first), the last value marked with a dot.

    Parameters
    ----------
    values : sequence of float or None
        one value per step (e.g. per week); None or NaN leaves a gap.
    label : str
        what the values are (``"range of motion by week, degrees"``); the ``aria-label`` is the
        label and the values.
    fmt : str
        format of each value in the ``aria-label``.
    worse : bool
        draw in the "getting worse" colour.
    width, height : int
        the ``viewBox`` size, in CSS pixels at scale 1.
    """
    e = html.escape
    vals = [float(v) if _finite(v) else None for v in values]
    good = [v for v in vals if v is not None]
    aria = f"{label}: {_label(values, fmt)}"
    head = (f'<svg class="spark" role="img" aria-label="{e(aria)}" viewBox="0 0 {width} {height}" '
            f'width="{width}" height="{height}" xmlns="http://www.w3.org/2000/svg">'
            f"<title>{e(aria)}</title>")  # fmt: skip
    if not good:
        return head + "</svg>"
    pad = 3.0
    n = len(vals)
    sx = _scale(0, max(n - 1, 1), pad, width - pad) if n > 1 else (lambda i: width / 2)
    sy = _scale(min(good), max(good), height - pad, pad)
    pts = [None if v is None else (sx(i), sy(v)) for i, v in enumerate(vals)]
    colour = _WORSE if worse else _INK
    body = [f'<polyline fill="none" stroke="{colour}" stroke-width="1.8" stroke-linejoin="round" '
            f'points="{p}"/>' for p in _polylines(pts)]  # fmt: skip
    last = next(p for p in reversed(pts) if p is not None)
    body.append(f'<circle cx="{last[0]:.1f}" cy="{last[1]:.1f}" r="2.6" fill="{colour}"/>')
    return head + "".join(body) + "</svg>"


def trend_chart(x_labels: Sequence[str], values: Sequence, *, label: str, unit: str,
                fmt: str = ".1f", points: Sequence[tuple[int, float]] = (),
                reference: float | None = None, reference_label: str = "",
                y_min: float | None = None, y_max: float | None = None, worse: bool = False,
                width: int = 560, height: int = 170) -> str:  # fmt: skip
    """A line of ``values`` over ``x_labels`` with per-session points and a reference line.

    Parameters
    ----------
    x_labels : sequence of str
        one label per step (e.g. the ISO week); the first and last are drawn.
    values : sequence of float or None
        the line (e.g. the weekly mean), one per label.
    label, unit : str
        what the chart shows and its unit (``"range of motion"``, ``"°"``).
    fmt : str
        format of values on the axis and in the ``aria-label``.
    points : sequence of (int, float)
        extra dots: (index into ``x_labels``, value), e.g. each session of the week.
    reference : float, optional
        a dashed horizontal line (e.g. the template's range), labelled ``reference_label``.
    y_min, y_max : float, optional
        the value axis' ends (default: the data's, with the reference).
    worse : bool
        draw the line in the "getting worse" colour.
    width, height : int
        the ``viewBox`` size.
    """
    e = html.escape
    vals = [float(v) if _finite(v) else None for v in values]
    dots = [(int(i), float(v)) for i, v in points if _finite(v)]
    every = [v for v in vals if v is not None] + [v for _, v in dots]
    if reference is not None and _finite(reference):
        every.append(float(reference))
    else:
        reference = None
    aria = f"{label} ({unit}) by {', '.join(map(str, x_labels[:1]))} to {', '.join(map(str, x_labels[-1:]))}: {_label(values, fmt)}"
    if reference is not None:
        aria += f"; {reference_label or 'reference'} {format(float(reference), fmt)}"
    head = (f'<svg class="chart" role="img" aria-label="{e(aria)}" viewBox="0 0 {width} {height}" '
            f'xmlns="http://www.w3.org/2000/svg"><title>{e(aria)}</title>')  # fmt: skip
    if not every:
        return head + f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" class="axis">no values</text></svg>'
    lo = min(every) if y_min is None else float(y_min)
    hi = max(every) if y_max is None else float(y_max)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    left, right, top, bottom = 46.0, 12.0, 10.0, 24.0
    n = len(vals)
    sx = _scale(0, max(n - 1, 1), left, width - right) if n > 1 else (lambda i: (left + width - right) / 2)
    sy = _scale(lo, hi, height - bottom, top)
    colour = _WORSE if worse else _INK
    body = [
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{height - bottom}" stroke="#cbd5e0"/>',
        f'<line x1="{left}" y1="{height - bottom}" x2="{width - right}" y2="{height - bottom}" stroke="#cbd5e0"/>',
        f'<text class="axis" x="{left - 4}" y="{top + 4}" text-anchor="end">{e(format(hi, fmt))}{e(unit)}</text>',
        f'<text class="axis" x="{left - 4}" y="{height - bottom}" text-anchor="end">{e(format(lo, fmt))}{e(unit)}</text>',
    ]
    if x_labels:
        body.append(f'<text class="axis" x="{sx(0):.1f}" y="{height - 6}" text-anchor="start">{e(str(x_labels[0]))}</text>')
        if n > 1:
            body.append(f'<text class="axis" x="{sx(n - 1):.1f}" y="{height - 6}" text-anchor="end">{e(str(x_labels[-1]))}</text>')
    if reference is not None:
        y = sy(reference)
        body.append(f'<line x1="{left}" y1="{y:.1f}" x2="{width - right}" y2="{y:.1f}" stroke="{_REF}" '
                    f'stroke-dasharray="5 4"/>')  # fmt: skip
        body.append(f'<text class="axis" x="{left + 4}" y="{y - 4:.1f}" text-anchor="start">'
                    f"{e(reference_label)} {e(format(float(reference), fmt))}{e(unit)}</text>")  # fmt: skip
    for i, v in dots:
        body.append(f'<circle cx="{sx(i):.1f}" cy="{sy(v):.1f}" r="2.4" fill="{_DOT}" fill-opacity="0.55"/>')
    pts = [None if v is None else (sx(i), sy(v)) for i, v in enumerate(vals)]
    body += [f'<polyline fill="none" stroke="{colour}" stroke-width="2.2" stroke-linejoin="round" '
             f'points="{p}"/>' for p in _polylines(pts)]  # fmt: skip
    body += [f'<circle cx="{p[0]:.1f}" cy="{p[1]:.1f}" r="3.2" fill="{colour}"/>' for p in pts if p is not None]
    return head + "".join(body) + "</svg>"


#: segment fills, one per exercise in order of first appearance (colour-blind safe, Okabe-Ito);
#: no exercise is hatched grey
_SEGMENT_FILLS = ("#0072b2", "#e69f00", "#009e73", "#cc79a7", "#56b4e9", "#d55e00", "#f0e442")


def timeline(duration_s: float, segments: Sequence[dict], *, label: str, width: int = 640, height: int = 46) -> str:
    """A recording of ``duration_s`` seconds as a bar; each segment (``start_s``, ``end_s``,
    ``exercise`` (None: no exercise), ``n_repetitions``) a box on it, coloured by exercise,
    labelled ``exercise ×reps`` where it fits, with a tick every ten seconds (every minute
    past three minutes). The ``aria-label`` lists every segment."""
    total = float(duration_s) if _finite(duration_s) and float(duration_s) > 0 else 1.0
    x = _scale(0.0, total, 4.0, width - 4.0)
    colours: dict = {}
    boxes, words = [], []
    for seg in segments:
        a, b = float(seg.get("start_s") or 0.0), float(seg.get("end_s") or 0.0)
        ex = seg.get("exercise")
        reps = seg.get("n_repetitions")
        none = ex is None or ex != ex  # None or NaN: no exercise
        name = "no exercise" if none else str(ex).replace("_", " ")
        text = name + (f" ×{int(reps)}" if _finite(reps) and not none else "")
        words.append(f"{a:.1f}–{b:.1f} s {text}")
        x0, x1 = x(max(0.0, a)), x(min(total, max(a, b)))
        fill = "#a0aec0" if none else colours.setdefault(ex, _SEGMENT_FILLS[len(colours) % len(_SEGMENT_FILLS)])
        faint = ' fill-opacity="0.5"' if none else ""
        boxes.append(
            f'<rect class="segment" data-exercise="{"" if none else html.escape(str(ex))}" x="{x0:.1f}" y="4" '
            f'width="{max(x1 - x0, 1.0):.1f}" height="22" rx="3" fill="{fill}"{faint}><title>{html.escape(words[-1])}</title></rect>'
        )
        if x1 - x0 >= 7.0 * len(text):
            ink = "#1a202c" if none else "#fff"
            boxes.append(f'<text x="{(x0 + x1) / 2:.1f}" y="19" text-anchor="middle" font-size="12" fill="{ink}">{html.escape(text)}</text>')
    step = 10.0 if total <= 180 else 60.0
    ticks = []
    t = 0.0
    while t <= total + 1e-9:
        ticks.append(f'<line x1="{x(t):.1f}" x2="{x(t):.1f}" y1="27" y2="31" stroke="{_REF}"/>'
                     f'<text class="axis" x="{x(t):.1f}" y="{height - 2}" text-anchor="middle" font-size="11">{t:g} s</text>')  # fmt: skip
        t += step
    aria = html.escape(f"{label}: " + "; ".join(words))
    return (
        f'<svg class="timeline" viewBox="0 0 {width} {height}" role="img" aria-label="{aria}">'
        f'<rect x="4" y="4" width="{width - 8}" height="22" fill="#edf2f7"/>{"".join(boxes)}{"".join(ticks)}</svg>'
    )
