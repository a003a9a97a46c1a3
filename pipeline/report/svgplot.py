"""A small SVG plotting kit for the session report: axes, ticks, lines, images, legends, colour bars.

The report's figures are written as SVG text directly (no figure library in the loop): a page
of seven figures costs milliseconds, scales with the screen, and keeps its words as text.

Public API
----------
- :class:`Plot` : one axes box with data coordinates, drawn into an ``<svg>``.
- :func:`nice_ticks` : round tick values covering a range.
- :func:`palette` : a matplotlib colour map as ``uint8 [256, 3]`` (cached).
- :func:`png_href` : PNG bytes as a ``data:`` URL for an ``<image>``.

Coordinates: ``Plot.x(v)`` and ``Plot.y(v)`` map data to pixels; ``y_down=True`` puts the
smallest ``y`` at the top (matrix rows). Every text is HTML-escaped.
"""

from __future__ import annotations

import base64
import functools
import html
import math

import numpy as np

__all__ = ["Plot", "nice_ticks", "palette", "png_href"]

_FONT = 'font-family="sans-serif"'
_MAX_POINTS = 1500  # vertices of a line at most (columns are pooled beyond that)


def png_href(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


@functools.cache
def palette(name: str) -> np.ndarray:
    """The matplotlib colour map ``name`` as 256 RGB rows (``"gray_r"``: white to black)."""
    from matplotlib import colormaps

    rgba = colormaps[name](np.linspace(0.0, 1.0, 256))
    return np.round(rgba[:, :3] * 255).astype(np.uint8)


def nice_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    """Ticks at 1, 2 or 5 times a power of ten, about ``n`` of them, inside ``[lo, hi]``."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    return [round(first + k * step, 10) for k in range(int((hi - first) / step + 1e-9) + 1)]


def _fmt(v: float) -> str:
    return f"{v:g}" if abs(v) < 1e5 else f"{v:.3g}"


def _hex(rgb) -> str:
    return "#{:02x}{:02x}{:02x}".format(*(int(c) for c in rgb))


class Plot:
    """One axes box ``[x0, x1] x [y0, y1]`` of data inside an SVG ``width x height`` pixels.

    Parameters
    ----------
    width, height : int, the SVG's ``viewBox``
    x0, x1, y0, y1 : float, the data range shown
    left, right, top, bottom : float, margins in pixels around the axes box
    y_log : bool, a logarithmic value axis (``y0``, ``y1`` > 0)
    y_down : bool, ``y0`` at the top (matrix rows)
    name : str, unique among the plots of one page (the id of its clip path)
    """

    def __init__(self, width: int, height: int, x0: float, x1: float, y0: float, y1: float, *,
                 left: float = 64, right: float = 16, top: float = 46, bottom: float = 40,
                 y_log: bool = False, y_down: bool = False, name: str = "plot"):  # fmt: skip
        self.width, self.height = width, height
        self.x0, self.x1 = float(x0), float(x1) if x1 > x0 else float(x0) + 1.0
        self.y_log = y_log
        y0, y1 = float(y0), float(y1)
        if y1 <= y0:
            y1 = y0 * 10 if y_log and y0 > 0 else y0 + 1.0
        self.y0, self.y1 = y0, y1
        self.y_down = y_down
        self.px0, self.px1 = left, width - right
        self.py0, self.py1 = top, height - bottom  # top and bottom of the box, pixels
        self.parts: list[str] = []
        self._clip = f"clip-{name}"  # unique in a page: one name per plot

    # ---------------------------------------------------------------- coordinates
    def x(self, v):
        return self.px0 + (np.asarray(v, dtype=np.float64) - self.x0) * (self.px1 - self.px0) / (self.x1 - self.x0)

    def _yt(self, v):
        v = np.asarray(v, dtype=np.float64)
        if self.y_log:
            with np.errstate(divide="ignore", invalid="ignore"):
                return (np.log10(v) - math.log10(self.y0)) / (math.log10(self.y1) - math.log10(self.y0))
        return (v - self.y0) / (self.y1 - self.y0)

    def y(self, v):
        t = self._yt(v)
        return self.py0 + t * (self.py1 - self.py0) if self.y_down else self.py1 - t * (self.py1 - self.py0)

    # ---------------------------------------------------------------- marks
    def image(self, href: str, x0: float, x1: float, y0: float, y1: float) -> None:
        """A picture covering data ``[x0, x1] x [y0, y1]`` (``y0`` is its first row), pixels kept sharp."""
        ax0, ax1 = float(self.x(x0)), float(self.x(x1))
        ay0, ay1 = float(self.y(y0)), float(self.y(y1))
        self.parts.append(
            f'<image clip-path="url(#{self._clip})" x="{min(ax0, ax1):.1f}" y="{min(ay0, ay1):.1f}" '
            f'width="{abs(ax1 - ax0):.1f}" height="{abs(ay1 - ay0):.1f}" preserveAspectRatio="none" '
            f'style="image-rendering:pixelated" href="{href}"/>'
        )

    def line(self, xs, ys, *, stroke: str = "black", width: float = 1.2, dash: str | None = None,
             opacity: float = 1.0) -> None:  # fmt: skip
        """A line through the finite points (NaN breaks it), thinned to at most ~1,500 vertices."""
        xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
        if len(xs) > _MAX_POINTS:
            k = math.ceil(len(xs) / _MAX_POINTS)
            xs, ys = xs[::k], ys[::k]
        px, py = self.x(xs), self.y(ys)
        ok = np.isfinite(px) & np.isfinite(py)
        d = f' stroke-dasharray="{dash}"' if dash else ""
        o = f' stroke-opacity="{opacity:g}"' if opacity < 1 else ""
        for a, b in _runs(ok):
            pts = " ".join(f"{u:.1f},{v:.1f}" for u, v in zip(px[a:b], py[a:b], strict=True))
            self.parts.append(f'<polyline clip-path="url(#{self._clip})" fill="none" stroke="{stroke}" '
                              f'stroke-width="{width:g}"{d}{o} stroke-linejoin="round" points="{pts}"/>')  # fmt: skip

    def marks(self, xs, ys, *, stroke: str = "white", size: float = 2.5, most: int = 400) -> None:
        """Small crosses at the points (at most ``most``, evenly chosen)."""
        xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
        if len(xs) > most:
            pick = np.linspace(0, len(xs) - 1, most).round().astype(int)
            xs, ys = xs[pick], ys[pick]
        s = size
        d = "".join(f"M{u - s:.1f} {v - s:.1f}L{u + s:.1f} {v + s:.1f}M{u - s:.1f} {v + s:.1f}L{u + s:.1f} {v - s:.1f}"
                    for u, v in zip(self.x(xs), self.y(ys), strict=True) if math.isfinite(u) and math.isfinite(v))  # fmt: skip
        if d:
            self.parts.append(f'<path clip-path="url(#{self._clip})" d="{d}" stroke="{stroke}" stroke-width="0.9" fill="none"/>')

    def hline(self, y: float, *, stroke: str, width: float = 1.2, dash: str | None = None) -> None:
        py = float(self.y(y))
        d = f' stroke-dasharray="{dash}"' if dash else ""
        self.parts.append(f'<line x1="{self.px0:.1f}" x2="{self.px1:.1f}" y1="{py:.1f}" y2="{py:.1f}" stroke="{stroke}" '
                          f'stroke-width="{width:g}"{d}/>')  # fmt: skip

    def spans(self, runs, *, fill: str, y_from: float = 0.0, y_to: float = 1.0, opacity: float = 1.0) -> None:
        """Bands over the x ranges ``runs`` [(a, b), ...] (``y_from``/``y_to``: share of the box height, from the bottom)."""
        top = self.py1 - y_to * (self.py1 - self.py0)
        h = (y_to - y_from) * (self.py1 - self.py0)
        d = "".join(f"M{float(self.x(a)):.1f} {top:.1f}H{float(self.x(b)):.1f}v{h:.1f}H{float(self.x(a)):.1f}z" for a, b in runs)
        if d:
            self.parts.append(f'<path clip-path="url(#{self._clip})" d="{d}" fill="{fill}" fill-opacity="{opacity:g}"/>')

    def text(self, x: float, y: float, s: str, *, anchor: str = "start", size: float = 11, fill: str = "#111",
             weight: str = "normal", pixels: bool = False) -> None:  # fmt: skip
        """Text at data ``(x, y)`` (pixels with ``pixels=True``)."""
        px, py = (x, y) if pixels else (float(self.x(x)), float(self.y(y)))
        w = ' font-weight="bold"' if weight != "normal" else ""
        self.parts.append(f'<text x="{px:.1f}" y="{py:.1f}" text-anchor="{anchor}" font-size="{size:g}" fill="{fill}"{w} '
                          f"{_FONT}>{html.escape(s)}</text>")  # fmt: skip

    # ---------------------------------------------------------------- axes
    def frame(self) -> None:
        self.parts.append(f'<rect x="{self.px0:.1f}" y="{self.py0:.1f}" width="{self.px1 - self.px0:.1f}" '
                          f'height="{self.py1 - self.py0:.1f}" fill="none" stroke="#333" stroke-width="0.8"/>')  # fmt: skip

    def x_axis(self, label: str, *, top_scale: float | None = None, top_label: str = "") -> None:
        """Ticks and ``label`` below; with ``top_scale`` (data units per top unit, e.g. fps) a second
        scale along the top (seconds)."""
        for v in nice_ticks(self.x0, self.x1, 8):
            px = float(self.x(v))
            self.parts.append(f'<line x1="{px:.1f}" x2="{px:.1f}" y1="{self.py1:.1f}" y2="{self.py1 + 4:.1f}" stroke="#333"/>')
            self.text(px, self.py1 + 16, _fmt(v), anchor="middle", size=10, pixels=True)
        self.text((self.px0 + self.px1) / 2, self.height - 6, label, anchor="middle", size=11, pixels=True)
        if top_scale:
            for v in nice_ticks(self.x0 / top_scale, self.x1 / top_scale, 8):
                px = float(self.x(v * top_scale))
                self.parts.append(f'<line x1="{px:.1f}" x2="{px:.1f}" y1="{self.py0 - 4:.1f}" y2="{self.py0:.1f}" stroke="#333"/>')
                self.text(px, self.py0 - 7, _fmt(v), anchor="middle", size=10, pixels=True)
            self.text(self.px1, self.py0 - 20, top_label, anchor="end", size=10, fill="#444", pixels=True)

    def y_axis(self, label: str, *, ticks=None, names=None) -> None:
        """Ticks (default: round values; log axes at powers of ten) with ``names`` instead of values."""
        if ticks is None:
            if self.y_log:
                lo, hi = math.floor(math.log10(self.y0)), math.ceil(math.log10(self.y1))
                ticks = [10.0**k for k in range(lo, hi + 1) if self.y0 <= 10.0**k <= self.y1]
            else:
                ticks = nice_ticks(min(self.y0, self.y1), max(self.y0, self.y1), 6)
        for i, v in enumerate(ticks):
            py = float(self.y(v))
            self.parts.append(f'<line x1="{self.px0 - 4:.1f}" x2="{self.px0:.1f}" y1="{py:.1f}" y2="{py:.1f}" stroke="#333"/>')
            word = names[i] if names is not None else (f"1e{int(round(math.log10(v)))}" if self.y_log else _fmt(v))
            self.text(self.px0 - 6, py + 3.5, str(word), anchor="end", size=10 if names is None else 9, pixels=True)
        x, y = 12, (self.py0 + self.py1) / 2
        self.parts.append(f'<text transform="translate({x},{y:.1f}) rotate(-90)" text-anchor="middle" font-size="11" '
                          f"{_FONT}>{html.escape(label)}</text>")  # fmt: skip

    def title(self, lines: list[str]) -> None:
        for k, s in enumerate(lines):
            self.text(self.px0, 14 + 13 * k, s, size=11 if k == 0 else 10, fill="#111" if k == 0 else "#444",
                      weight="bold" if k == 0 else "normal", pixels=True)  # fmt: skip

    def legend(self, items: list[tuple[str, str, str | None]], *, x: float | None = None, y: float | None = None) -> None:
        """``(label, colour, dash)`` rows in a white box at the box's top left (or pixels ``x, y``)."""
        if not items:
            return
        x = self.px0 + 8 if x is None else x
        y = self.py0 + 8 if y is None else y
        w = 28 + 6.2 * max(len(s) for s, _, _ in items)
        self.parts.append(f'<rect x="{x:.1f}" y="{y:.1f}" width="{w:.1f}" height="{8 + 14 * len(items)}" fill="white" '
                          f'fill-opacity="0.85" stroke="#999" stroke-width="0.5"/>')  # fmt: skip
        for k, (s, colour, dash) in enumerate(items):
            yy = y + 12 + 14 * k
            d = f' stroke-dasharray="{dash}"' if dash else ""
            self.parts.append(f'<line x1="{x + 5:.1f}" x2="{x + 22:.1f}" y1="{yy - 3:.1f}" y2="{yy - 3:.1f}" stroke="{colour}" '
                              f'stroke-width="2"{d}/>')  # fmt: skip
            self.text(x + 26, yy, s, size=10, pixels=True)

    def colorbar(self, colours: np.ndarray, lo: float, hi: float, label: str, *, log: bool = False) -> None:
        """A vertical colour bar right of the box for levels ``lo`` (bottom) to ``hi`` (top)."""
        x = self.px1 + 14
        h = self.py1 - self.py0
        n = 32
        for k in range(n):
            c = colours[int(round(k * 255 / (n - 1)))]
            y = self.py1 - (k + 1) * h / n
            self.parts.append(f'<rect x="{x:.1f}" y="{y:.1f}" width="12" height="{h / n + 0.6:.1f}" fill="{_hex(c)}"/>')
        for v in nice_ticks(lo, hi, 4):
            y = self.py1 - (v - lo) / (hi - lo) * h
            word = f"1e{int(round(v))}" if log else _fmt(v)
            self.text(x + 15, y + 3.5, word, size=9, pixels=True)
        xx, yy = x + 52, (self.py0 + self.py1) / 2
        self.parts.append(f'<text transform="translate({xx:.1f},{yy:.1f}) rotate(-90)" text-anchor="middle" font-size="10" '
                          f"{_FONT}>{html.escape(label)}</text>")  # fmt: skip

    # ---------------------------------------------------------------- output
    def svg(self, *, label: str, extra: str = "") -> str:
        """The ``<svg>`` element (``role="img"``, ``aria-label`` = ``label``)."""
        clip = (f'<defs><clipPath id="{self._clip}"><rect x="{self.px0:.1f}" y="{self.py0:.1f}" '
                f'width="{self.px1 - self.px0:.1f}" height="{self.py1 - self.py0:.1f}"/></clipPath></defs>')  # fmt: skip
        return (f'<svg class="figure" role="img" aria-label="{html.escape(label)}" viewBox="0 0 {self.width} {self.height}" '
                f'xmlns="http://www.w3.org/2000/svg"><title>{html.escape(label)}</title>{clip}'
                f'<rect width="{self.width}" height="{self.height}" fill="white"/>{"".join(self.parts)}{extra}</svg>')  # fmt: skip


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """Runs ``[a, b)`` of True in ``ok`` (at least two points long)."""
    if not len(ok):
        return []
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if b - a >= 2]
