"""Session report figures as SVG: matrices with the paths, confidence, deviations, recognition, poses.

Public API
----------
- :func:`session_figures` : ``{figure_id: (title, caption, svg)}`` of a session.
- :data:`SESSION_FIGURES` : the ids of the session figures, in page order.
- One builder per figure, each ``SessionReportData -> str`` (an ``<svg>`` element):
  :func:`figure_difference`, :func:`figure_posterior`, :func:`figure_confidence`,
  :func:`figure_deviation`, :func:`figure_scores`, :func:`figure_library`, :func:`figure_poses`.

Conventions
-----------
- Matrices are drawn template frame down, session frame across, as in the paper's figures
  21-29 and 36-39, from the pictures the analysis made of them (``SessionReportData.views``,
  :mod:`pipeline.views`): the report never holds nor recomputes a matrix.
- Frame axes are in frames of the *original* recording, with a second scale in seconds.
- Colour maps are perceptually uniform and print in greyscale (viridis, cividis, gray_r).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry import true_runs
from pipeline.images import palette_png, with_palette
from pipeline.report.data import SessionReportData
from pipeline.report.svgplot import Plot, palette, png_href

__all__ = [
    "SESSION_FIGURES",
    "figure_confidence",
    "figure_deviation",
    "figure_difference",
    "figure_library",
    "figure_poses",
    "figure_posterior",
    "figure_scores",
    "session_figures",
]

SESSION_FIGURES = ("difference", "posterior", "confidence", "deviation", "scores", "library", "poses")

_MAX_COLS = 720  # heatmap columns drawn at most (strided beyond that)
_MAX_JOINTS = 32  # joints shown in the deviation heatmap
_W = 900  # figure width, pixels
_ORANGE, _RED, _BLUE = "#ff7f0e", "#d62728", "#2b6c8f"


def _empty(name: str, text: str, height: int = 120) -> str:
    p = Plot(_W, height, 0, 1, 0, 1, name=name)
    p.text(_W / 2, height / 2, text, anchor="middle", size=13, pixels=True)
    return p.svg(label=text)


def _no_matrix(data: SessionReportData, what: str) -> str:
    if np.all(data.viterbi_path < 0):
        return "no exercise recognised, so the session was not aligned to a template"
    return f"{what} not stored with this analysis (run it again to draw it)"


def _view_image(p: Plot, view: dict, cmap: str) -> None:
    x0 = view["frame_start"]
    x1 = x0 + view["n_cols"] * view["col_frames"]
    y0 = view["row_start"]
    y1 = y0 + view["n_rows"] * view["row_frames"]
    p.image(png_href(with_palette(view["png"], palette(cmap))), x0, x1, y0, y1)


def _matrix_plot(data: SessionReportData, view: dict, name: str) -> Plot:
    y0 = view["row_start"]
    y1 = y0 + view["n_rows"] * view["row_frames"]
    return Plot(_W, 470, -0.5, data.n_frames - 0.5, y0, y1, right=96, top=58, y_down=True, name=name)


def _finish_matrix(p: Plot, data: SessionReportData, title: list[str]) -> None:
    p.frame()
    p.x_axis("session frame", top_scale=data.fps, top_label="time (s)")
    p.y_axis("template frame")
    p.title(title)


def _colorbar(p: Plot, view: dict, cmap: str, label: str) -> None:
    p.colorbar(palette(cmap), view["value_min"], view["value_max"], label, log=view["scale"] == "log10")


def _path(data: SessionReportData, which: np.ndarray) -> np.ndarray:
    return np.where(which >= 0, which, np.nan).astype(np.float64)


def figure_difference(data: SessionReportData) -> str:
    """Difference matrix D with the Viterbi and filtered paths (paper Fig. 36-39)."""
    view = data.views.get("difference")
    if view is None:
        return _empty("difference", _no_matrix(data, "difference matrix"))
    p = _matrix_plot(data, view, "difference")
    _view_image(p, view, "viridis")
    x = np.arange(data.n_frames)
    vp = _path(data, data.viterbi_path)
    p.line(x, vp, stroke="white", width=3.2)
    p.line(x, vp, stroke="black", width=1.4)
    p.line(x, _path(data, data.filtered_path), stroke=_ORANGE, width=1.3, dash="4 2")
    legend = [("Viterbi path (hindsight)", "black", None), ("filtered path (running, eq. 14)", _ORANGE, "4 2")]
    if data.unsure.any():
        u = data.unsure & (data.viterbi_path >= 0)
        p.marks(x[u], vp[u])
        legend.append(("unsure frames (crosses)", "#888", None))
    _colorbar(p, view, "viridis", "weighted pose difference D (degrees)")
    _finish_matrix(p, data, [f"Pose difference between session and template '{data.template_name}', with the matched paths",
                             "dark = similar poses; the path should run through the dark valley"])  # fmt: skip
    p.legend(legend)
    return p.svg(label=f"difference matrix of session {data.session_id} against {data.template_name}, with its paths")


def figure_posterior(data: SessionReportData) -> str:
    """Forward-filter path probability matrix (paper Fig. 21/24)."""
    view = data.views.get("posterior")
    if view is None:
        return _empty("posterior", _no_matrix(data, "path probability matrix"))
    p = _matrix_plot(data, view, "posterior")
    _view_image(p, view, "gray_r")
    p.line(np.arange(data.n_frames), _path(data, data.filtered_path), stroke=_ORANGE, width=1.0, dash="4 2")
    _colorbar(p, view, "gray_r", "P(template frame | session so far)")
    _finish_matrix(p, data, ["Path probability: where in the template the patient is, frame by frame",
                             "black = certain; a thin dark line is a confident alignment, a smear is doubt"])  # fmt: skip
    p.legend([("filtered path (argmax)", _ORANGE, "4 2")])
    return p.svg(label=f"path probability matrix of session {data.session_id}")


def figure_confidence(data: SessionReportData) -> str:
    """Confidence 1/var over time, threshold line, unsure frames shaded (paper Fig. 25)."""
    c = np.asarray(data.confidence, dtype=np.float64)
    ok = np.isfinite(c) & (c > 0)
    thr = float(data.confidence_threshold)
    vals = np.concatenate([c[ok], [thr]])
    lo, hi = float(vals.min()) / 1.5, float(vals.max()) * 1.5
    p = Plot(_W, 300, -0.5, data.n_frames - 0.5, lo, hi, y_log=True, top=52, name="confidence")
    p.spans([(a - 0.5, b - 0.5) for a, b in true_runs(data.unsure)], fill="#cccccc")
    p.line(np.arange(data.n_frames), np.where(ok, c, np.nan), stroke="black", width=1.2)
    p.hline(thr, stroke=_RED, dash="5 3")
    p.frame()
    p.x_axis("session frame", top_scale=data.fps, top_label="time (s)")
    p.y_axis("confidence (1 / states²)")
    p.title(["Alignment confidence over time: grey bands are frames not trusted for feedback"])
    p.legend([("confidence 1/var (eq. 16)", "black", None), (f"threshold {thr:g}", _RED, "5 3"),
              (f"unsure frames ({int(data.unsure.sum())} of {data.n_frames})", "#bbbbbb", None)])  # fmt: skip
    return p.svg(label=f"alignment confidence of session {data.session_id}; {int(data.unsure.sum())} unsure frames")


def figure_deviation(data: SessionReportData) -> str:
    """Per-joint deviation angle over time, joints x frames."""
    dev = data.deviation
    labels = list(data.deviation_joints)
    if dev is None or dev.shape[0] == 0:
        return _empty("deviation", "no joint deviations (no matched frames)")
    extra = ""
    if dev.shape[0] > _MAX_JOINTS:
        with np.errstate(invalid="ignore"):
            mean = np.nan_to_num(np.nanmean(np.where(np.isfinite(dev), dev, np.nan), axis=1), nan=-1)
        keep = np.sort(np.argsort(-mean, kind="stable")[:_MAX_JOINTS])
        extra = f" ({_MAX_JOINTS} of {dev.shape[0]} joints, those deviating most on average)"
        dev, labels = dev[keep], [labels[i] for i in keep]
    n_j = dev.shape[0]
    cs = max(1, -(-dev.shape[1] // _MAX_COLS))
    m = dev[:, ::cs]
    finite = m[np.isfinite(m)]
    vmax = max(float(np.percentile(finite, 99)) if finite.size else 1.0, 1e-9)
    # level 0 is "unmatched" (white); 1-255 the deviation from 0 to vmax
    levels = np.where(np.isfinite(m), 1 + np.round(np.clip(np.nan_to_num(m) / vmax, 0, 1) * 254), 0).astype(np.uint8)
    pal = palette("cividis").copy()
    pal[1:] = palette("cividis")[np.round(np.linspace(0, 255, 255)).astype(int)]
    pal[0] = 255
    row_h = 14
    p = Plot(_W, 110 + row_h * n_j, -0.5, data.n_frames - 0.5, -0.5, n_j - 0.5, left=130, right=96, top=58, y_down=True,
             name="deviation")  # fmt: skip
    p.image(png_href(palette_png(levels, pal)), -0.5, m.shape[1] * cs - 0.5, -0.5, n_j - 0.5)
    p.spans([(a - 0.5, b - 0.5) for a, b in true_runs(data.unsure)], fill=_RED, y_from=0.985, y_to=1.0)
    p.frame()
    p.x_axis("session frame (red marks along the top: unsure frames; white: unmatched)", top_scale=data.fps, top_label="time (s)")
    p.y_axis("", ticks=list(range(n_j)), names=labels)
    p.colorbar(palette("cividis"), 0.0, vmax, "deviation from template (degrees)")
    p.title(["How far each joint is from the matched template pose" + extra])
    return p.svg(label=f"per-joint deviation of session {data.session_id}, {n_j} joints")


def figure_scores(data: SessionReportData) -> str:
    """Recognition score per candidate exercise."""
    s = data.scores
    if s is None or len(s) == 0 or "score" not in s.columns:
        return _empty("scores", "no recognition scores (session aligned to one template only)")
    s = s.sort_values("score", ascending=False, na_position="last").reset_index(drop=True)
    n = len(s)
    vals = s["score"].to_numpy(np.float64)
    plotted = np.nan_to_num(vals, nan=0.0)
    span = float(np.nanmax(np.abs(plotted))) or 1.0
    p = Plot(_W, 70 + 26 * n, min(0.0, float(plotted.min()) * 1.1), span * 1.6, -0.5, n - 0.5, left=170, top=34,
             y_down=True, name="scores")  # fmt: skip
    extra = [c for c in ("coverage", "path_share") if c in s.columns]
    for i, (e, v) in enumerate(zip(s["exercise"], plotted, strict=True)):
        mine = e == data.recognised
        x0, x1 = float(p.x(min(0.0, v))), float(p.x(max(0.0, v)))
        y0, y1 = float(p.y(i - 0.38)), float(p.y(i + 0.38))
        fill = _BLUE if mine else "#b8b8b8"
        p.parts.append(f'<rect x="{x0:.1f}" y="{y0:.1f}" width="{max(x1 - x0, 0.5):.1f}" height="{y1 - y0:.1f}" '
                       f'fill="{fill}" stroke="black" stroke-width="0.6"/>')  # fmt: skip
        parts = ["n/a" if not np.isfinite(vals[i]) else f"{vals[i]:.3g}"]
        for c in extra:
            x = s[c].iloc[i]
            if x is not None and np.isfinite(x):
                parts.append(f"{c.replace('_', ' ')} {x:.0%}")
        p.text(x1 + 6, float(p.y(i)) + 4, ", ".join(parts), size=10, pixels=True)
    p.frame()
    p.x_axis("recognition score (higher = better match)")
    p.y_axis("", ticks=list(range(n)), names=[str(e) for e in s["exercise"]])
    who = f"recognised: {data.recognised}" if data.recognised else "no exercise recognised"
    p.title([f"Recognition score of each exercise in the library ({who}, blue bar)"])
    return p.svg(label=f"recognition scores of session {data.session_id}: {who}")


def _listed(v) -> list:
    """A list column's value (a list, an array from Parquet, or None) as a list."""
    return [] if v is None or (isinstance(v, float) and v != v) else list(v)


def figure_library(data: SessionReportData) -> str:
    """Posterior over the concatenated library with the exercise boundaries (paper Fig. 26-29)."""
    view = data.views.get("library")
    if view is None:
        return _empty("library", "concatenated-library posterior not stored with this analysis")
    n_rows = view["n_rows"] * view["row_frames"]
    p = Plot(_W, 470, -0.5, data.n_frames - 0.5, 0, n_rows, right=170, top=58, y_down=True, name="library")
    _view_image(p, view, "gray_r")
    path = _listed(view.get("path"))
    if path:
        xs = view["frame_start"] + (np.arange(len(path)) + 0.5) * view["col_frames"]
        p.line(xs, np.asarray(path, dtype=np.float64), stroke=_ORANGE, width=1.1, dash="4 2")
    labels = _listed(view.get("labels"))
    starts = [int(r) for r in _listed(view.get("label_rows"))]
    ends = starts[1:] + [n_rows]
    for name, a, b in zip(labels, starts, ends, strict=False):
        if a > 0:
            p.hline(a, stroke=_RED)
        word = f"{name} (recognised)" if name == data.recognised else str(name)
        p.text(p.px1 + 72, float(p.y((a + b) / 2)) + 3, word, size=9, pixels=True)
    p.frame()
    p.colorbar(palette("gray_r"), view["value_min"], view["value_max"], "P(row | session so far)", log=True)
    p.x_axis("session frame", top_scale=data.fps, top_label="time (s)")
    p.y_axis("row of the concatenated library (states)")
    p.title(["Recognition: path probability over all exercises stacked (red lines separate exercises)",
             "the probability should gather inside one exercise's band"])  # fmt: skip
    p.legend([("Viterbi path through the library", _ORANGE, "4 2")])
    return p.svg(label=f"recognition among the concatenated templates for session {data.session_id}")


def _view_axes(pos: np.ndarray) -> tuple[int, int, int]:
    """(lateral, up, depth) axes of a body-frame pose cloud ``[n, n_points, 3]``.

    Up is the axis of largest extent of the first pose (a standing body is tallest); lateral is the
    wider of the two others (shoulders and hips spread more than the chest is deep)."""
    p0 = pos[0]
    ext = np.nanmax(p0, axis=0) - np.nanmin(p0, axis=0)
    up = int(np.argmax(ext))
    rest = [a for a in range(3) if a != up]
    lateral = rest[0] if ext[rest[0]] >= ext[rest[1]] else rest[1]
    depth = rest[1] if lateral == rest[0] else rest[0]
    return lateral, up, depth


def _stick(pts, bones, marked, h: int, v: int, colour: str, box, mid, half) -> str:
    """One stick figure in the pixel ``box`` (x, y, size), data centred on ``mid`` +- ``half``."""
    bx, by, size = box

    def px(q):
        return bx + (q[..., h] - mid[h] + half) / (2 * half) * size, by + size - (q[..., v] - mid[v] + half) / (2 * half) * size

    x, y = px(pts)
    d = "".join(f"M{x[a]:.1f} {y[a]:.1f}L{x[b]:.1f} {y[b]:.1f}" for a, b in bones
                if np.isfinite([x[a], y[a], x[b], y[b]]).all())  # fmt: skip
    out = [f'<path d="{d}" stroke="{colour}" stroke-width="2" stroke-linecap="round" fill="none"/>']
    out += [f'<circle cx="{u:.1f}" cy="{w:.1f}" r="1.6" fill="{colour}"/>' for u, w in zip(x, y, strict=True) if np.isfinite(u + w)]
    if len(marked):
        mx, my = px(np.asarray(marked))
        out += [f'<circle cx="{u:.1f}" cy="{w:.1f}" r="6" fill="none" stroke="{_RED}" stroke-width="1.8"/>'
                for u, w in zip(mx, my, strict=True)]  # fmt: skip
    return "".join(out)


def figure_poses(data: SessionReportData) -> str:
    """Patient and template stick figures at the moments of largest deviation (paper Fig. 32-35)."""
    moments = data.poses
    if not moments:
        return _empty("poses", "no matched frames to pose")
    size, gap, left, top = 160, 22, 150, 52
    height = top + len(moments) * (size + gap + 10)
    p = Plot(_W, height, 0, 1, 0, 1, left=0, right=0, top=0, bottom=0, name="poses")
    allp = np.concatenate([np.concatenate([m.session_xyz, m.template_xyz])[None] for m in moments], axis=1)
    lat, up, depth = _view_axes(allp)
    views = (("front", lat), ("side", depth))
    what = "the range-of-motion peaks the feedback compares and " if any(m.label for m in moments) else ""
    p.text(10, 16, f"Patient beside template at {what}the moments of largest deviation", size=11, weight="bold", pixels=True)
    p.text(10, 30, "root motion removed; red circles: joints deviating most", size=10, fill="#444", pixels=True)
    for r, m in enumerate(moments):
        both = np.concatenate([m.session_xyz, m.template_xyz])
        lo, hi = np.nanmin(both, axis=0), np.nanmax(both, axis=0)
        half = 0.55 * float(np.max(hi - lo)) or 1.0
        mid = (lo + hi) / 2
        y = top + r * (size + gap + 10) + 14
        words = (m.label or f"mean deviation {m.deviation_deg:.1f}°\n" + "\n".join(m.highlight[:3])).split("\n")
        for k, w in enumerate(words[:5]):
            p.text(10, y + 40 + 13 * k, w, size=10, pixels=True)
        cells = [("patient", views[0]), ("template", views[0]), ("patient", views[1]), ("template", views[1])]
        for c, (who, (view, h)) in enumerate(cells):
            x = left + c * (size + gap)
            if who == "patient":
                ttl = f"patient, {view}, frame {m.frame} ({m.frame / data.fps:.2f} s)"
                p.parts.append(_stick(m.session_xyz, m.session_bones, m.session_marked, h, up, "black", (x, y, size), mid, half))
            else:
                ttl = f"template, {view}, frame {m.template_frame} ({m.template_frame / data.template_fps:.2f} s)"
                p.parts.append(_stick(m.template_xyz, m.template_bones, m.template_marked, h, up, _BLUE, (x, y, size), mid, half))
            p.parts.append(f'<rect x="{x}" y="{y}" width="{size}" height="{size}" fill="none" stroke="#ccc"/>')
            p.text(x, y - 4, ttl, size=9, pixels=True)
    return p.svg(label=f"poses of session {data.session_id} beside the template at {len(moments)} moments")



_SESSION_BUILDERS = {
    "difference": (figure_difference, "Difference matrix and paths",
                   "Weighted pose difference D of every template frame (rows) to every session frame "
                   "(columns), degrees. Black line: Viterbi path (best path in hindsight); orange "
                   "dashes: forward-filtered path (what a live system would follow); white crosses: "
                   "frames whose confidence is below the threshold."),
    "posterior": (figure_posterior, "Path probability matrix",
                  "Forward-filter probability of each template frame given the session so far "
                  "(eqs. 13-14), log scale."),
    "confidence": (figure_confidence, "Confidence and unsure frames",
                   "Confidence 1/var of the state index (eq. 16); frames below the red threshold "
                   "(grey) give no feedback."),
    "deviation": (figure_deviation, "Per-joint deviation over time",
                  "Geodesic angle between the patient's and the matched template's joint rotation, "
                  "per joint and session frame."),
    "scores": (figure_scores, "Recognition scores",
               "Score of each library exercise for this session; the blue bar is the recognised one."),
    "library": (figure_library, "Recognition among the concatenated templates",
                "Path probability over all templates stacked in one model; each band between red "
                "lines is one exercise."),
    "poses": (figure_poses, "Poses at the largest deviations",
              "Forward-kinematics stick figures of the patient (black) and the matched template "
              "frame (blue), front and side view, root motion removed."),
}


def session_figures(data: SessionReportData) -> dict[str, tuple[str, str, str]]:
    """Every session figure: ``{id: (title, caption, svg)}`` in :data:`SESSION_FIGURES` order."""
    return {k: (t, c, fn(data)) for k, (fn, t, c) in ((k, _SESSION_BUILDERS[k]) for k in SESSION_FIGURES)}
