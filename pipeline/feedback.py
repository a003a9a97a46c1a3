"""Patient-readable corrections from deviations and range-of-motion comparisons.

Public API
----------
- :func:`feedback_messages` : one message per fault (FEEDBACK columns without ``session_id`` and
  ``analysis_version``): ``"Bend your left elbow 45 degrees more"``, ``"Straighten your right knee
  by 25 degrees"``, ``"Raise your left arm 30 degrees higher"``, ``"Bend your left elbow 40
  degrees further at the top of each repetition"``, ...
- :func:`summarise` : a short list of strings for the CLI.
- :func:`round_degrees` : the rounding used in the text (nearest 5, at least 5).
- :data:`FEEDBACK_COLUMNS`, :data:`KINDS`.

Faults
------
Pose faults come from :func:`pipeline.deviations.joint_deviations` rows that are not ``unsure``:

- elbows/knees (``flexion_deg`` = session minus template flexion): ``< -threshold`` -> bend more,
  ``> threshold`` -> straighten;
- shoulders/hips (``flexion_deg`` holds the elevation difference there): ``< -threshold`` ->
  raise the arm/leg, ``> threshold`` -> lower it;
- any joint whose measure is within the threshold (or that has none) but whose rotation differs
  by more than the threshold (``angle_deg``): turn it closer to the template.

Consecutive frames with the same fault (same skeleton joint, same direction; gaps of up to
``max_gap`` frames bridged) merge into one message spanning ``frame_start..frame_end``; runs with
fewer than ``min_frames`` faulty frames are dropped. ``degrees`` is the median size of the fault
over the run (exact); the text rounds it to the nearest 5.

Range faults come from :func:`pipeline.deviations.range_of_motion` rows with
``|deficit_deg| >= threshold``; consecutive segments with the same fault merge. ``degrees`` is
always a positive magnitude: the direction is in the text.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.errors import ParameterError

__all__ = ["FEEDBACK_COLUMNS", "KINDS", "feedback_messages", "summarise", "round_degrees"]

FEEDBACK_COLUMNS = ("frame_start", "frame_end", "joint", "skeleton_joint", "degrees", "text", "kind")
KINDS = frozenset({"range", "pose"})

_DEV_NEEDED = {"frame", "joint", "anatomical", "angle_deg", "flexion_deg", "unsure"}
_ROM_NEEDED = {"segment", "frame_start", "frame_end", "joint", "anatomical", "measure",
               "template_peak_deg", "session_peak_deg", "template_range_deg", "session_range_deg",
               "deficit_deg"}


def round_degrees(deg: float) -> int:
    """Degrees for the text: nearest multiple of 5, never below 5."""
    return int(max(5, 5 * round(float(abs(deg)) / 5.0)))


def _kind_of(anatomical) -> str:
    if not isinstance(anatomical, str):
        return "other"
    part = anatomical.split(" ")[-1]
    if part in ("elbow", "knee"):
        return "hinge"
    if part in ("shoulder", "hip"):
        return "elevation"
    return "other"


def _limb(anatomical: str) -> str:
    side, part = anatomical.rsplit(" ", 1)
    return f"{side} {'arm' if part == 'shoulder' else 'leg'}"


def _pose_text(direction: str, anat: str, deg: float) -> str:
    n = round_degrees(deg)
    if direction == "bend":
        return f"Bend your {anat} {n} degrees more"
    if direction == "straighten":
        return f"Straighten your {anat} by {n} degrees"
    if direction == "raise":
        return f"Raise your {_limb(anat)} {n} degrees higher"
    if direction == "lower":
        return f"Lower your {_limb(anat)} by {n} degrees"
    return f"Turn your {anat} closer to the template (off by {n} degrees)"


def _range_text(direction: str, anat: str, deg: float) -> str:
    n = round_degrees(deg)
    texts = {
        "bend+": f"Bend your {anat} {n} degrees further at the top of each repetition",
        "bend-": f"Bend your {anat} {n} degrees less far at the top of each repetition",
        "straighten+": f"Straighten your {anat} {n} degrees further at the bottom of each repetition",
        "straighten-": f"Straighten your {anat} {n} degrees less far at the bottom of each repetition",
        "move+": f"Move your {anat} {n} degrees further in each repetition",
        "move-": f"Move your {anat} {n} degrees less far in each repetition",
    }
    if direction in texts:
        return texts[direction]
    limb = _limb(anat)
    return {
        "raise+": f"Raise your {limb} {n} degrees higher at the top of each repetition",
        "raise-": f"Raise your {limb} {n} degrees less high at the top of each repetition",
        "lower+": f"Lower your {limb} {n} degrees further at the bottom of each repetition",
        "lower-": f"Lower your {limb} {n} degrees less far at the bottom of each repetition",
    }[direction]


def _runs(frames: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """Index ranges [i, j) of ``frames`` (sorted) whose steps are at most ``1 + max_gap``."""
    if frames.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(frames) > 1 + max_gap) + 1
    edges = np.concatenate([[0], breaks, [frames.size]])
    return list(zip(edges[:-1], edges[1:], strict=True))


def _pose_faults(dev: pd.DataFrame, threshold: float) -> pd.DataFrame:
    d = dev.loc[~dev["unsure"].astype(bool)]
    kind = d["anatomical"].map(_kind_of)
    flex = d["flexion_deg"].to_numpy(dtype=float)
    ang = d["angle_deg"].to_numpy(dtype=float)
    has = ~np.isnan(flex)
    big = has & (np.abs(np.nan_to_num(flex)) >= threshold)
    hinge = (kind == "hinge").to_numpy()
    elev = (kind == "elevation").to_numpy()
    direction = np.full(len(d), "", dtype=object)
    size = np.zeros(len(d))
    direction[big & hinge & (flex < 0)] = "bend"
    direction[big & hinge & (flex > 0)] = "straighten"
    direction[big & elev & (flex < 0)] = "raise"
    direction[big & elev & (flex > 0)] = "lower"
    size[big] = np.abs(flex[big])
    turn = ~big & (ang >= threshold)
    direction[turn] = "turn"
    size[turn] = ang[turn]
    out = d.assign(direction=direction, size=size)
    return out.loc[out["direction"] != ""]


def _merge(df: pd.DataFrame, order_col: str, max_gap: int, min_count: int) -> list[dict]:
    rows = []
    for (joint, direction), g in df.groupby(["joint", "direction"], sort=False):
        g = g.sort_values(order_col)
        keys = g[order_col].to_numpy()
        for i, j in _runs(keys, max_gap):
            part = g.iloc[i:j]
            if j - i < min_count:
                continue
            rows.append({"joint_name": joint, "direction": direction, "part": part})
    return rows


def feedback_messages(
    deviations_df: pd.DataFrame,
    rom_df: pd.DataFrame | None = None,
    *,
    threshold_deg: float = 10.0,
    min_frames: int = 5,
    max_gap: int = 2,
) -> pd.DataFrame:
    """Corrective messages, one per fault.

    Parameters
    ----------
    deviations_df : DataFrame
        :func:`pipeline.deviations.joint_deviations` output (extra columns are ignored).
    rom_df : DataFrame, optional
        :func:`pipeline.deviations.range_of_motion` output.
    threshold_deg : float
        Faults smaller than this (degrees) are not reported.
    min_frames : int
        Fewest faulty frames a pose message needs (e.g. ``round(0.1 * fps)``).
    max_gap : int
        Frames without the fault that may interrupt one run.

    Returns
    -------
    DataFrame
        Columns :data:`FEEDBACK_COLUMNS`; ``joint`` is the anatomical name (the skeleton joint's
        name when unmapped), ``kind`` is ``"range"`` or ``"pose"``; ordered by ``frame_start``.
    """
    if not np.isfinite(threshold_deg) or threshold_deg <= 0:
        raise ParameterError(f"threshold_deg={threshold_deg!r}, must be > 0")
    if int(min_frames) < 1:
        raise ParameterError(f"min_frames={min_frames!r}, must be >= 1")
    if int(max_gap) < 0:
        raise ParameterError(f"max_gap={max_gap!r}, must be >= 0")
    missing = _DEV_NEEDED - set(deviations_df.columns)
    if missing:
        raise ParameterError(f"deviations_df lacks columns {sorted(missing)}; expected joint_deviations output")
    if rom_df is not None:
        missing = _ROM_NEEDED - set(rom_df.columns)
        if missing:
            raise ParameterError(f"rom_df lacks columns {sorted(missing)}; expected range_of_motion output")

    out = []
    faults = _pose_faults(deviations_df, threshold_deg)
    for r in _merge(faults, "frame", int(max_gap), int(min_frames)):
        part = r["part"]
        anat = part["anatomical"].iloc[0]
        name = anat if isinstance(anat, str) else r["joint_name"]
        deg = float(np.median(part["size"]))
        out.append(
            {
                "frame_start": int(part["frame"].iloc[0]),
                "frame_end": int(part["frame"].iloc[-1]),
                "joint": name,
                "skeleton_joint": r["joint_name"],
                "degrees": deg,
                "text": _pose_text(r["direction"], name, deg),
                "kind": "pose",
            }
        )

    if rom_df is not None and len(rom_df):
        rom = rom_df.loc[np.abs(rom_df["deficit_deg"].to_numpy(dtype=float)) >= threshold_deg].copy()
        directions = []
        for row in rom.itertuples(index=False):
            sign = "+" if row.deficit_deg > 0 else "-"
            top_gap = row.template_peak_deg - row.session_peak_deg
            at_top = (top_gap >= row.deficit_deg / 2.0) if row.deficit_deg > 0 else (top_gap <= row.deficit_deg / 2.0)
            if row.measure == "flexion":
                directions.append(("bend" if at_top else "straighten") + sign)
            elif row.measure == "elevation" and _kind_of(row.anatomical) == "elevation":
                directions.append(("raise" if at_top else "lower") + sign)
            else:
                directions.append("move" + sign)
        rom["direction"] = directions
        for r in _merge(rom, "segment", 0, 1):
            part = r["part"]
            anat = part["anatomical"].iloc[0]
            name = anat if isinstance(anat, str) else r["joint_name"]
            deg = float(np.median(np.abs(part["deficit_deg"].to_numpy(dtype=float))))
            out.append(
                {
                    "frame_start": int(part["frame_start"].iloc[0]),
                    "frame_end": int(part["frame_end"].iloc[-1]),
                    "joint": name,
                    "skeleton_joint": r["joint_name"],
                    "degrees": deg,
                    "text": _range_text(r["direction"], name, deg),
                    "kind": "range",
                }
            )
    df = pd.DataFrame(out, columns=list(FEEDBACK_COLUMNS))
    df = df.sort_values(["frame_start", "kind", "joint"], kind="stable").reset_index(drop=True)
    return df.astype({"frame_start": np.int32, "frame_end": np.int32, "degrees": np.float64})


def summarise(messages: pd.DataFrame, *, max_items: int = 6) -> list[str]:
    """Short lines for the CLI: range faults first, then pose faults by size; repeats counted.

    Returns
    -------
    list of str
        e.g. ``["Bend your left elbow 40 degrees further at the top of each repetition (frames
        0-599)", "Straighten your right knee by 25 degrees (x3, first at frame 120)"]``;
        ``["No corrections: the exercise matches the template."]`` when there are none.
    """
    if max_items < 1:
        raise ParameterError(f"max_items={max_items!r}, must be >= 1")
    if messages is None or len(messages) == 0:
        return ["No corrections: the exercise matches the template."]
    lines = []
    m = messages.assign(_r=(messages["kind"] != "range").astype(int))
    grouped = m.groupby("text", sort=False).agg(
        r=("_r", "first"), deg=("degrees", "max"), n=("text", "size"),
        start=("frame_start", "min"), end=("frame_end", "max"),
    )
    grouped = grouped.sort_values(["r", "deg"], ascending=[True, False])
    for g in grouped.itertuples():
        if g.n == 1:
            lines.append(f"{g.Index} (frames {int(g.start)}-{int(g.end)})")
        else:
            lines.append(f"{g.Index} (x{int(g.n)}, first at frame {int(g.start)})")
    if len(lines) > max_items:
        rest = len(lines) - max_items
        lines = lines[:max_items] + [f"... and {rest} more"]
    return lines
