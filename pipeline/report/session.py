"""Session report figures: matrices with the paths, confidence, deviations, recognition, poses.

Public API
----------
- :func:`session_figures` : ``{figure_id: (title, caption, Figure)}`` of a session.
- :data:`SESSION_FIGURES` : the ids of the session figures, in page order.
- One builder per figure, each ``SessionReportData -> Figure``: :func:`figure_difference`,
  :func:`figure_posterior`, :func:`figure_confidence`, :func:`figure_deviation`,
  :func:`figure_scores`, :func:`figure_library`, :func:`figure_poses`.

Conventions
-----------
- Matrices are ``[n_states, n_frames]`` (template frame down, exercise frame across), as in the
  paper's figures 21-29 and 36-39.
- Frame axes are labelled in frames of the *original* recording, with a secondary axis in
  seconds. Matrices held at the analysis rate are drawn over the original frame range.
- Colour maps are perceptually uniform and print in greyscale (viridis, cividis, gray_r).
"""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from pipeline.geometry import true_runs
from pipeline.report._canvas import _figure, plain_text
from pipeline.report.data import SessionReportData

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

_MAX_CELLS = 1600  # matrix columns/rows drawn at most (strided beyond that)
_MAX_JOINTS = 32  # joints shown in the deviation heatmap


# ------------------------------------------------------------------------------------ drawing helpers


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


def _seconds_axis(ax, fps: float, which: str = "x") -> None:
    """A secondary axis in seconds for an axis in frames at ``fps``."""
    fps = float(fps)
    fwd = (lambda f: np.asarray(f) / fps, lambda s: np.asarray(s) * fps)
    if which == "x":
        sec = ax.secondary_xaxis("top", functions=fwd)
        sec.set_xlabel("time (s)")
    else:
        sec = ax.secondary_yaxis("right", functions=fwd)
        sec.set_ylabel("template time (s)")
    return sec


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / _MAX_CELLS)))


def _matrix_extent(data: SessionReportData, n_rows: int, n_cols: int, rs: int, cs: int, *, states: bool = True):
    """imshow extent of a strided analysis-rate matrix over original frames."""
    n_frames = data.n_frames
    ei = data.exercise_index
    cols = len(ei) if ei is not None and len(ei) else n_cols
    fx = n_frames / cols  # original frames per analysis column
    x0, x1 = -0.5 * fx, (np.ceil(n_cols / cs) * cs - 0.5) * fx
    if states:
        ti = data.template_index
        rows = len(ti) if ti is not None and len(ti) else n_rows
        fy = data.n_template_frames / rows
        off = data.template_offset
    else:
        fy, off = 1.0, 0
    y0, y1 = off - 0.5 * fy, off + (np.ceil(n_rows / rs) * rs - 0.5) * fy
    return (x0, x1, y1, y0)


def _shown(m: np.ndarray):
    rs, cs = _stride(m.shape[0]), _stride(m.shape[1])
    return np.asarray(m[::rs, ::cs], dtype=np.float64), rs, cs


def _draw_paths(ax, data: SessionReportData) -> None:
    x = np.arange(data.n_frames)
    ax.plot(x, data.viterbi_path, color="white", lw=3.2, solid_capstyle="butt")
    ax.plot(x, data.viterbi_path, color="black", lw=1.4, label="Viterbi path (hindsight)")
    ax.plot(x, data.filtered_path, color="#ff7f0e", lw=1.3, ls=(0, (4, 2)), label="filtered path (running, eq. 14)")
    if data.unsure.any():
        xs = np.where(data.unsure, x, np.nan)
        ax.plot(xs, np.where(data.unsure, data.viterbi_path, np.nan), "x", color="white", ms=3, mew=0.8,
                label="unsure frames")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)


def _empty(fig: Figure, ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=11, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _no_matrix(data: SessionReportData, what: str) -> str:
    if np.all(data.viterbi_path < 0):
        return "no exercise recognised, so the session was not aligned to a template"
    return f"{what} not kept (analysis run without keep_matrices)"


# ------------------------------------------------------------------------------------ session figures


@plain_text
def figure_difference(data: SessionReportData) -> Figure:
    """Difference matrix D with the Viterbi and filtered paths (paper Fig. 36-39)."""
    fig = _figure(9, 5.2)
    ax = fig.add_subplot()
    if data.D is None:
        _empty(fig, ax, _no_matrix(data, "difference matrix"))
        return fig
    m, rs, cs = _shown(data.D)
    vmax = float(np.nanpercentile(m, 99)) if np.isfinite(m).any() else 1.0
    im = ax.imshow(m, aspect="auto", cmap="viridis", interpolation="nearest",
                   extent=_matrix_extent(data, *data.D.shape, rs, cs), vmin=0, vmax=max(vmax, 1e-9))
    fig.colorbar(im, ax=ax, label="weighted pose difference D (degrees)", extend="max", pad=0.01)
    _draw_paths(ax, data)
    ax.set_xlabel("session frame")
    ax.set_ylabel("template frame")
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_ylim(data.template_offset + data.n_template_frames - 0.5, data.template_offset - 0.5)
    _seconds_axis(ax, data.fps)
    ax.set_title(f"Pose difference between session and template '{data.template_name}', with the matched paths\n"
                 "(dark = similar poses; the path should run through the dark valley)", fontsize=10)
    return fig


@plain_text
def figure_posterior(data: SessionReportData) -> Figure:
    """Forward-filter path probability matrix (paper Fig. 21/24)."""
    fig = _figure(9, 5.2)
    ax = fig.add_subplot()
    if data.posterior is None:
        _empty(fig, ax, _no_matrix(data, "path probability matrix"))
        return fig
    m, rs, cs = _shown(data.posterior)
    m = np.clip(np.nan_to_num(m, nan=0.0), 1e-4, 1.0)
    im = ax.imshow(m, aspect="auto", cmap="gray_r", norm=LogNorm(vmin=1e-4, vmax=1.0), interpolation="nearest",
                   extent=_matrix_extent(data, *data.posterior.shape, rs, cs))
    fig.colorbar(im, ax=ax, label="P(template frame | session so far), log scale", pad=0.01)
    x = np.arange(data.n_frames)
    ax.plot(x, data.filtered_path, color="#ff7f0e", lw=1.0, ls=(0, (4, 2)), label="filtered path (argmax)")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    ax.set_xlabel("session frame")
    ax.set_ylabel("template frame")
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_ylim(data.template_offset + data.n_template_frames - 0.5, data.template_offset - 0.5)
    _seconds_axis(ax, data.fps)
    ax.set_title("Path probability: where in the template the patient is, frame by frame\n"
                 "(black = certain; a thin dark line is a confident alignment, a smear is doubt)", fontsize=10)
    return fig


@plain_text
def figure_confidence(data: SessionReportData) -> Figure:
    """Confidence 1/var over time, threshold line, unsure frames shaded (paper Fig. 25)."""
    fig = _figure(9, 3.4)
    ax = fig.add_subplot()
    x = np.arange(data.n_frames)
    c = np.asarray(data.confidence, dtype=np.float64)
    c_plot = np.where(np.isfinite(c) & (c > 0), c, np.nan)
    for a, b in true_runs(data.unsure):
        ax.axvspan(a - 0.5, b - 0.5, color="0.8", lw=0, zorder=0)
    ax.plot(x, c_plot, color="black", lw=1.2, label="confidence 1/var (eq. 16)")
    ax.axhline(data.confidence_threshold, color="#d62728", ls="--", lw=1.2,
               label=f"threshold {data.confidence_threshold:g}")
    if np.isfinite(c_plot).any():
        ax.set_yscale("log")
    ax.fill_between([], [], color="0.8", label=f"unsure frames ({int(data.unsure.sum())} of {data.n_frames})")
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_xlabel("session frame")
    ax.set_ylabel("confidence (1 / states²)")
    _seconds_axis(ax, data.fps)
    ax.set_title("Alignment confidence over time: grey bands are frames not trusted for feedback", fontsize=10)
    return fig


@plain_text
def figure_deviation(data: SessionReportData) -> Figure:
    """Per-joint deviation angle over time, joints x frames."""
    dev = data.deviation
    labels = list(data.deviation_joints)
    if dev is None or dev.shape[0] == 0:
        fig = _figure(9, 3)
        _empty(fig, fig.add_subplot(), "no joint deviations (no matched frames)")
        return fig
    title_extra = ""
    if dev.shape[0] > _MAX_JOINTS:
        with np.errstate(invalid="ignore"):
            mean = np.nan_to_num(np.nanmean(np.where(np.isfinite(dev), dev, np.nan), axis=1), nan=-1)
        keep = np.sort(np.argsort(-mean, kind="stable")[:_MAX_JOINTS])
        title_extra = f" ({_MAX_JOINTS} of {dev.shape[0]} joints, those deviating most on average)"
        dev = dev[keep]
        labels = [labels[i] for i in keep]
    n_j = dev.shape[0]
    fig = _figure(9, min(2.2 + 0.24 * n_j, 9.5))
    ax = fig.add_subplot()
    cs = _stride(dev.shape[1])
    m = dev[:, ::cs]
    finite = m[np.isfinite(m)]
    vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    cmap = colormaps["cividis"].with_extremes(bad="white")
    im = ax.imshow(np.ma.masked_invalid(m), aspect="auto", cmap=cmap, vmin=0, vmax=max(vmax, 1e-9),
                   interpolation="nearest", extent=(-0.5, m.shape[1] * cs - 0.5, n_j - 0.5, -0.5))
    fig.colorbar(im, ax=ax, label="deviation from template (degrees)", extend="max", pad=0.01)
    for a, b in true_runs(data.unsure):
        ax.axvspan(a - 0.5, b - 0.5, ymin=0.985, ymax=1.0, color="#d62728", lw=0)
    ax.set_yticks(np.arange(n_j))
    ax.set_yticklabels(labels, fontsize=7 if n_j > 14 else 8)
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_xlabel("session frame (red tick marks along the top: unsure frames; white: unmatched)")
    _seconds_axis(ax, data.fps)
    ax.set_title("How far each joint is from the matched template pose" + title_extra, fontsize=10)
    return fig


@plain_text
def figure_scores(data: SessionReportData) -> Figure:
    """Recognition score per candidate exercise."""
    s = data.scores
    if s is None or len(s) == 0 or "score" not in s.columns:
        fig = _figure(7, 2.6)
        _empty(fig, fig.add_subplot(), "no recognition scores (session aligned to one template only)")
        return fig
    s = s.sort_values("score", ascending=True, na_position="first").reset_index(drop=True)
    n = len(s)
    fig = _figure(7.5, 1.6 + 0.42 * n)
    ax = fig.add_subplot()
    vals = s["score"].to_numpy(np.float64)
    plotted = np.nan_to_num(vals, nan=0.0)
    colours = ["#2b6c8f" if e == data.recognised else "0.72" for e in s["exercise"]]
    hatches = ["" if e == data.recognised else "//" for e in s["exercise"]]
    bars = ax.barh(np.arange(n), plotted, color=colours, edgecolor="black", lw=0.6)
    for b, h in zip(bars, hatches, strict=True):
        b.set_hatch(h)
    ax.set_yticks(np.arange(n))
    ax.set_yticklabels([str(e) for e in s["exercise"]])
    extra = [c for c in ("coverage", "path_share") if c in s.columns]
    span = float(np.nanmax(np.abs(plotted))) if n else 1.0
    for i, v in enumerate(vals):
        parts = ["n/a" if not np.isfinite(v) else f"{v:.3g}"]
        for c in extra:
            x = s[c].iloc[i]
            if x is not None and np.isfinite(x):
                parts.append(f"{c.replace('_', ' ')} {x:.0%}")
        ax.text(max(plotted[i], 0) + 0.01 * (span or 1), i, "  " + ", ".join(parts), va="center", fontsize=8)
    ax.set_xlim(min(0.0, float(np.min(plotted)) * 1.1), (span or 1) * 1.6)
    ax.set_xlabel("recognition score (higher = better match)")
    who = f"recognised: {data.recognised}" if data.recognised else "no exercise recognised"
    ax.set_title(f"Recognition score of each exercise in the library ({who}, solid bar)", fontsize=10)
    return fig


@plain_text
def figure_library(data: SessionReportData) -> Figure:
    """Posterior over the concatenated library with the exercise boundaries (paper Fig. 26-29)."""
    fig = _figure(9, 5.2)
    ax = fig.add_subplot()
    if data.library_posterior is None:
        _empty(fig, ax, "concatenated-library posterior not available from the analysis")
        return fig
    P = data.library_posterior
    m, rs, cs = _shown(P)
    m = np.clip(np.nan_to_num(m, nan=0.0), 1e-4, 1.0)
    fx = data.n_frames / P.shape[1]  # session frames per column
    x1 = (np.ceil(P.shape[1] / cs) * cs - 0.5) * fx
    y1 = np.ceil(P.shape[0] / rs) * rs - 0.5
    im = ax.imshow(m, aspect="auto", cmap="gray_r", norm=LogNorm(vmin=1e-4, vmax=1.0), interpolation="nearest",
                   extent=(-0.5 * fx, x1, y1, -0.5))
    if data.library_path is not None:
        lp = np.asarray(data.library_path, dtype=np.float64)
        ax.plot(np.arange(len(lp)), lp, color="#ff7f0e", lw=1.1, ls=(0, (4, 2)), label="Viterbi path through the library")
        ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    names, centres = [], []
    for name, a, b in data.library_segments:
        if a > 0:
            ax.axhline(a - 0.5, color="#d62728", lw=1.2)
        names.append(f"{name} (recognised)" if name == data.recognised else str(name))
        centres.append((a + b - 1) / 2)
    ax.set_xlim(-0.5, data.n_frames - 0.5)
    ax.set_ylim(y1, -0.5)
    ax.set_xlabel("session frame")
    ax.set_ylabel("row of the concatenated library (template frames, analysis rate)")
    _seconds_axis(ax, data.fps)
    if names:
        lab = ax.twinx()
        lab.set_ylim(ax.get_ylim())
        lab.set_yticks(centres)
        lab.set_yticklabels(names, fontsize=8)
        lab.tick_params(length=0)
    fig.colorbar(im, ax=ax, label="P(library row | session so far), log scale", pad=0.02)
    ax.set_title("Recognition: path probability over all exercises stacked (red lines separate exercises)\n"
                 "the probability should gather inside one exercise's band", fontsize=10)
    return fig


def _draw_stick(ax, pts, bones, marked, h: int, v: int, colour: str) -> None:
    from matplotlib.collections import LineCollection

    segs = np.stack([pts[bones[:, 0]][:, [h, v]], pts[bones[:, 1]][:, [h, v]]], axis=1)
    ax.add_collection(LineCollection(segs, colors=colour, linewidths=2.0, capstyle="round"))
    ax.plot(pts[:, h], pts[:, v], "o", color=colour, ms=2.2)
    if len(marked):
        ax.plot(marked[:, h], marked[:, v], "o", ms=9, mfc="none", mec="#d62728", mew=1.8)


@plain_text
def figure_poses(data: SessionReportData) -> Figure:
    """Patient and template stick figures at the moments of largest deviation (paper Fig. 32-35)."""
    moments = data.poses
    if not moments:
        fig = _figure(9, 2.6)
        _empty(fig, fig.add_subplot(), "no matched frames to pose")
        return fig
    n = len(moments)
    fig = _figure(10, 3.0 * n + 0.5)
    axes = fig.subplots(n, 4, squeeze=False)
    allp = np.concatenate([np.concatenate([m.session_xyz, m.template_xyz])[None] for m in moments], axis=1)
    lat, up, depth = _view_axes(allp)
    views = (("front", lat), ("side", depth))
    for r, m in enumerate(moments):
        both = np.concatenate([m.session_xyz, m.template_xyz])
        lo, hi = np.nanmin(both, axis=0), np.nanmax(both, axis=0)
        half = 0.55 * float(np.max(hi - lo)) or 1.0
        mid = (lo + hi) / 2
        t_s = m.frame / data.fps
        t_t = m.template_frame / data.template_fps
        for c, (who, (view, h)) in enumerate(
            [("patient", views[0]), ("template", views[0]), ("patient", views[1]), ("template", views[1])]
        ):
            ax = axes[r, c]
            if who == "patient":
                _draw_stick(ax, m.session_xyz, m.session_bones, m.session_marked, h, up, "black")
                ttl = f"patient, {view}\nframe {m.frame} ({t_s:.2f} s)"
            else:
                _draw_stick(ax, m.template_xyz, m.template_bones, m.template_marked, h, up, "#2b6c8f")
                ttl = f"template, {view}\nframe {m.template_frame} ({t_t:.2f} s)"
            ax.set_xlim(mid[h] - half, mid[h] + half)
            ax.set_ylim(mid[up] - half, mid[up] + half)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(ttl, fontsize=8)
        axes[r, 0].set_ylabel(m.label or (f"mean deviation {m.deviation_deg:.1f}°\n" + "\n".join(m.highlight[:3])), fontsize=8)
    what = "the range-of-motion peaks the feedback compares and " if any(m.label for m in data.poses) else ""
    fig.suptitle(f"Patient beside template at {what}the moments of largest deviation\n(root motion removed; "
                 "red circles: joints deviating most)", fontsize=10)
    return fig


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
               "Score of each library exercise for this session; the solid bar is the recognised one."),
    "library": (figure_library, "Recognition among the concatenated templates",
                "Path probability over all templates stacked in one model; each band between red "
                "lines is one exercise."),
    "poses": (figure_poses, "Poses at the largest deviations",
              "Forward-kinematics stick figures of the patient (black) and the matched template "
              "frame (blue), front and side view, root motion removed."),
}


def session_figures(data: SessionReportData) -> dict[str, tuple[str, str, Figure]]:
    """Every session figure: ``{id: (title, caption, Figure)}`` in :data:`SESSION_FIGURES` order."""
    return {k: (t, c, fn(data)) for k, (fn, t, c) in ((k, _SESSION_BUILDERS[k]) for k in SESSION_FIGURES)}
