"""Progress report figures: one patient's sessions per exercise, by date.

Public API
----------
- :func:`progress_figures` : ``{"progress-<exercise>": (title, caption, Figure)}``, one per
  recognised exercise: coverage, mean confidence, mean deviation and key-joint range of motion.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.report._canvas import _figure, plain_text
from pipeline.report.data import ProgressReportData

__all__ = ["progress_figures"]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", str(text)).strip("-") or "x"


def _dates(values) -> np.ndarray:
    return pd.to_datetime(pd.Series(values)).to_numpy()


@plain_text
def _progress_figure(patient: str, exercise: str, rows: pd.DataFrame, rom: pd.DataFrame | None) -> Figure:
    import matplotlib.dates as mdates

    rows = rows.sort_values(["recorded_on", "session_id"])
    have_dates = rows["recorded_on"].notna().all() and len(rows)
    x = _dates(rows["recorded_on"]) if have_dates else np.arange(len(rows))
    fig = _figure(10, 6.6)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    panels = [
        ("coverage", "template coverage (%)", 100.0, "Share of the template the patient went through"),
        ("mean_confidence", "mean confidence (1 / states²)", 1.0, "Mean alignment confidence"),
        ("mean_deviation_deg", "mean deviation (degrees)", 1.0, "Mean joint deviation on sure frames (lower is better)"),
    ]
    for ax, (col, ylabel, scale, title) in zip(axes[:3], panels, strict=True):
        y = pd.to_numeric(rows.get(col, pd.Series([np.nan] * len(rows))), errors="coerce").to_numpy(np.float64) * scale
        ax.plot(x, y, "o-", color="black", lw=1.4, ms=5)
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if col == "coverage":
            ax.set_ylim(0, 105)
        elif np.isfinite(y).any():
            ax.set_ylim(bottom=0)
    ax = axes[3]
    drawn = False
    if rom is not None and len(rom):
        r = rom[rom["exercise"] == exercise] if "exercise" in rom.columns else rom
        styles = ["-", "--", "-.", ":"]
        markers = ["o", "s", "^", "D", "v", "P"]
        for i, (joint, g) in enumerate(r.groupby("joint", sort=True)):
            g = g.sort_values("recorded_on")
            label = str(g["anatomical"].dropna().iloc[0]) if "anatomical" in g and g["anatomical"].notna().any() else str(joint)
            xr = _dates(g["recorded_on"]) if have_dates else np.arange(len(g))
            line = ax.plot(xr, g["session_peak_deg"].to_numpy(np.float64), ls=styles[i % 4], marker=markers[i % 6],
                           lw=1.3, ms=4, label=label, color=f"{0.1 + 0.6 * (i % 4) / 3:.2f}")[0]
            if "template_peak_deg" in g:
                tr = float(np.nanmean(g["template_peak_deg"].to_numpy(np.float64)))
                if np.isfinite(tr):
                    ax.axhline(tr, color=line.get_color(), lw=0.8, ls=(0, (1, 2)))
            drawn = True
        if drawn:
            ax.legend(fontsize=7, loc="best", title="key joint (dotted: template)", title_fontsize=7)
    if not drawn and "mean_session_peak_deg" in rows:
        y = pd.to_numeric(rows["mean_session_peak_deg"], errors="coerce").to_numpy(np.float64)
        ax.plot(x, y, "o-", color="black", label="patient (mean of key joints)")
        if "mean_template_peak_deg" in rows:
            ax.plot(x, pd.to_numeric(rows["mean_template_peak_deg"], errors="coerce").to_numpy(np.float64),
                    ":", color="0.4", label="template")
        ax.legend(fontsize=7)
    ax.set_ylabel("range of motion: peak from rest (degrees)")
    ax.set_title("Range of motion of the key joints", fontsize=9)
    ax.grid(alpha=0.3)
    for a in axes[2:]:
        a.set_xlabel("session date" if have_dates else "session (in order)")
        if have_dates:
            days = np.unique(x)
            if len(days) <= 8:  # one tick per session date
                a.set_xticks(days)
                a.xaxis.set_major_formatter(mdates.DateFormatter("%d %b\n%Y"))
            else:
                loc = mdates.AutoDateLocator(minticks=2, maxticks=6)
                a.xaxis.set_major_locator(loc)
                a.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))
    if have_dates and len(rows) == 1:
        d0 = x[0]
        for a in axes:
            a.set_xlim(d0 - np.timedelta64(3, "D"), d0 + np.timedelta64(3, "D"))
    fig.suptitle(f"Patient {patient}: {exercise}, {len(rows)} session{'s' if len(rows) != 1 else ''} over time",
                 fontsize=11)
    return fig


def progress_figures(data: ProgressReportData) -> dict[str, tuple[str, str, Figure]]:
    """``{"progress-<exercise>": (title, caption, Figure)}``, one per recognised exercise."""
    s = data.sessions
    out = {}
    if s is None or len(s) == 0:
        return out
    for exercise, rows in s[s["exercise"].notna()].groupby("exercise", sort=True):
        out[f"progress-{_slug(exercise)}"] = (
            f"Progress on {exercise}",
            f"{exercise}: coverage, mean confidence, mean deviation and range of motion of the key "
            "joints per session, by date.",
            _progress_figure(data.patient_id, str(exercise), rows, data.rom),
        )
    return out
