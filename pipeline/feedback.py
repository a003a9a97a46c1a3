"""Patient-readable corrections from deviations and range-of-motion comparisons.

Public API
----------
- :func:`feedback_messages` : one message per fault (FEEDBACK columns without ``session_id`` and
  ``analysis_version``): ``"Bend your left elbow 45 degrees further at the top of each
  repetition"``, ``"Raise your left arm 30 degrees higher at the top of each repetition"``,
  ``"Turn your lower back closer to the template (off by 15 degrees)"``, ...
- :func:`summarise` : a short list of strings for the CLI.
- :func:`round_degrees` : the rounding used in the text (nearest 5, at least 5).
- :data:`FEEDBACK_COLUMNS`, :data:`KINDS`.

Range faults
------------
From :func:`pipeline.rom.range_of_motion`, one message per key joint and session:

- the peak: ``deficit_deg`` (template peak minus session peak, each from its recording's own
  neutral pose), median over the repetitions, spoken when at least the threshold; the sign
  gives the direction ("further" / "less far") and the row's ``measure`` the verb (flexion:
  bend, extension: straighten, elevation: raise, lowering: lower, rotation: move);
- the bottom: only when the session's repetitions truly stop short of where the template's
  return to (the bottom, ``peak - range``, higher than the template's by at least the threshold,
  median over the repetitions): "Straighten your left elbow 20 degrees further at the bottom of
  each repetition".

``degrees`` is that median (exact, a positive magnitude: the direction is in the text), the text
rounds it to the nearest 5, and ``threshold_deg`` is the threshold it passed.

Pose faults
-----------
From :func:`pipeline.deviations.joint_deviations` rows that are not ``unsure`` (compared on
rotations median-filtered over ``CompareConfig.pose_smooth_s``, so capture jitter is no fault):

- elbows/knees (``flexion_deg`` = session minus template flexion): ``< -threshold`` -> bend more,
  ``> threshold`` -> straighten; shoulders/hips (``flexion_deg`` holds the elevation difference
  there): raise / lower;
- the part of the rotation difference that the measure does not explain (``sqrt(angle^2 -
  flexion^2)``: another plane, a twist), or the whole rotation difference of any other joint (a
  compensation such as a trunk lean): turn it closer to the template.

Range speaks for its joints: a joint with range-of-motion rows gets no bend/straighten/raise/
lower pose message (the alignment pairs similar poses, so those frame differences are timing,
and the range says the real number), and a joint with a range message gets no pose message at
all. Consecutive frames with the same fault (same joint and direction; gaps of up to ``max_gap``
frames bridged) merge into one message spanning ``frame_start..frame_end``; runs of fewer than
``min_frames`` faulty frames are dropped (``pipeline.analysis.compare`` converts the seconds of
:class:`~pipeline.config.CompareConfig` to frames, so a noisy run lasts as long at every frame
rate). ``degrees`` is the median size of the fault over the run.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.errors import ParameterError
from schemas.lake import FEEDBACK_KINDS

__all__ = ["FEEDBACK_COLUMNS", "KINDS", "feedback_messages", "summarise", "round_degrees"]

FEEDBACK_COLUMNS = ("frame_start", "frame_end", "joint", "skeleton_joint", "degrees", "threshold_deg", "text", "kind")
KINDS = FEEDBACK_KINDS  # schemas.lake.ACCEPTED_VALUES

_DEV_NEEDED = {"frame", "joint", "anatomical", "angle_deg", "flexion_deg", "unsure"}
_ROM_NEEDED = {"repetition", "frame_start", "frame_end", "joint", "anatomical", "measure",
               "template_peak_deg", "session_peak_deg", "template_range_deg", "session_range_deg",
               "deficit_deg"}
_MEASURE_DIRECTIONS = ("bend", "straighten", "raise", "lower")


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


def _kinds(anatomical: pd.Series) -> np.ndarray:
    """:func:`_kind_of` per row, computed once per distinct name (a session has ~80,000 rows
    and a few dozen joints)."""
    cat = pd.Categorical(anatomical)
    kinds = np.array([_kind_of(c) for c in cat.categories] + ["other"], dtype=object)
    return kinds[cat.codes]  # code -1 (a missing name) takes the last: "other"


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


def _worded(measure: str, anat: str, joint: str) -> tuple[str, str]:
    """The measure a message may name (elevation words only for a limb that elevates) and the
    joint's name in it (its anatomical name, else the skeleton's)."""
    if measure in ("elevation", "lowering") and _kind_of(anat) != "elevation":
        measure = "rotation"
    return measure, anat if isinstance(anat, str) else joint


def _peak_text(measure: str, anat: str, joint: str, deficit: float) -> str:
    """The range message for a peak fault: ``deficit > 0`` too little, ``< 0`` too far."""
    n = round_degrees(deficit)
    more = deficit > 0
    measure, name = _worded(measure, anat, joint)
    if measure == "flexion":
        return f"Bend your {name} {n} degrees {'further' if more else 'less far'} at the top of each repetition"
    if measure == "extension":
        return f"Straighten your {name} {n} degrees {'further' if more else 'less far'} in each repetition"
    if measure == "elevation":
        return f"Raise your {_limb(name)} {n} degrees {'higher' if more else 'less high'} at the top of each repetition"
    if measure == "lowering":
        return f"Lower your {_limb(name)} {n} degrees {'further' if more else 'less far'} in each repetition"
    return f"Move your {name} {n} degrees {'further' if more else 'less far'} in each repetition"


def _bottom_text(measure: str, anat: str, joint: str, gap: float) -> str:
    """The range message for a repetition that stops ``gap`` degrees short of the template's bottom."""
    n = round_degrees(gap)
    measure, name = _worded(measure, anat, joint)
    if measure == "flexion":
        return f"Straighten your {name} {n} degrees further at the bottom of each repetition"
    if measure == "elevation":
        return f"Lower your {_limb(name)} {n} degrees further at the bottom of each repetition"
    if measure == "extension":
        return f"Bend your {name} {n} degrees further between repetitions"
    if measure == "lowering":
        return f"Raise your {_limb(name)} {n} degrees higher between repetitions"
    return f"Return your {name} {n} degrees closer to rest between repetitions"


def _runs(frames: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """Index ranges [i, j) of ``frames`` (sorted) whose steps are at most ``1 + max_gap``."""
    if frames.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(frames) > 1 + max_gap) + 1
    edges = np.concatenate([[0], breaks, [frames.size]])
    return list(zip(edges[:-1], edges[1:], strict=True))


def _pose_faults(dev: pd.DataFrame, threshold: float, measured: set, ranged: set) -> pd.DataFrame:
    d = dev.loc[~dev["unsure"].astype(bool)]
    kind = _kinds(d["anatomical"])
    flex = d["flexion_deg"].to_numpy(dtype=float)
    ang = d["angle_deg"].to_numpy(dtype=float)
    has = ~np.isnan(flex)
    f0 = np.nan_to_num(flex)
    big = has & (np.abs(f0) >= threshold)
    hinge = kind == "hinge"
    elev = kind == "elevation"
    direction = np.full(len(d), "", dtype=object)
    size = np.zeros(len(d))
    direction[big & hinge & (f0 < 0)] = "bend"
    direction[big & hinge & (f0 > 0)] = "straighten"
    direction[big & elev & (f0 < 0)] = "raise"
    direction[big & elev & (f0 > 0)] = "lower"
    size[big] = np.abs(f0[big])
    # the rotation difference the measure leaves unexplained: another plane, a twist
    off = np.sqrt(np.maximum(ang**2 - np.where(has, f0, 0.0) ** 2, 0.0))
    turn = (direction == "") & (off >= threshold)
    direction[turn] = "turn"
    size[turn] = off[turn]
    joint = d["joint"].to_numpy()
    drop = np.isin(joint, list(ranged)) | (np.isin(joint, list(measured)) & np.isin(direction, _MEASURE_DIRECTIONS))
    out = d.assign(direction=direction, size=size)
    return out.loc[(out["direction"] != "") & ~drop]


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


def _range_faults(rom: pd.DataFrame, threshold: float) -> list[dict]:
    out = []
    for joint, g in rom.groupby("joint", sort=False):
        anat = g["anatomical"].iloc[0]
        measure = str(g["measure"].iloc[0])
        name = anat if isinstance(anat, str) else joint
        span = (int(g["frame_start"].min()), int(g["frame_end"].max()))
        deficit = float(np.median(g["deficit_deg"].to_numpy(dtype=float)))
        s_bottom = g["session_peak_deg"].to_numpy(dtype=float) - g["session_range_deg"].to_numpy(dtype=float)
        t_bottom = g["template_peak_deg"].to_numpy(dtype=float) - g["template_range_deg"].to_numpy(dtype=float)
        bottom = float(np.median(s_bottom - t_bottom))
        found = []
        if abs(deficit) >= threshold:  # the peak: either way
            found.append((abs(deficit), _peak_text(measure, anat, joint, deficit)))
        if bottom >= threshold:  # the bottom: only a repetition that stops short of it
            found.append((bottom, _bottom_text(measure, anat, joint, bottom)))
        for deg, text in found:
            out.append({"frame_start": span[0], "frame_end": span[1], "joint": name, "skeleton_joint": joint,
                        "degrees": deg, "threshold_deg": threshold, "text": text, "kind": "range"})  # fmt: skip
    return out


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
        :func:`pipeline.rom.range_of_motion` output.
    threshold_deg : float
        Faults smaller than this (degrees) are not reported: the range deficit after the
        median over repetitions, the pose difference of a frame.
    min_frames : int
        Fewest faulty frames a pose message needs (``CompareConfig.min_fault_frames_at(fps)``).
    max_gap : int
        Frames without the fault that may interrupt one run.

    Returns
    -------
    DataFrame
        Columns :data:`FEEDBACK_COLUMNS`; ``joint`` is the anatomical name (the skeleton joint's
        name when unmapped), ``kind`` is ``"range"`` or ``"pose"``, ``degrees`` the size of the
        fault the threshold was held to, ``threshold_deg`` that threshold; ordered by
        ``frame_start``.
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

    threshold = float(threshold_deg)
    out = _range_faults(rom_df, threshold) if rom_df is not None and len(rom_df) else []
    measured = set(rom_df["joint"]) if rom_df is not None else set()
    ranged = {m["skeleton_joint"] for m in out}
    faults = _pose_faults(deviations_df, threshold, measured, ranged)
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
                "threshold_deg": threshold,
                "text": _pose_text(r["direction"], name, deg),
                "kind": "pose",
            }
        )
    df = pd.DataFrame(out, columns=list(FEEDBACK_COLUMNS))
    df = df.sort_values(["frame_start", "kind", "joint"], kind="stable").reset_index(drop=True)
    return df.astype({"frame_start": np.int32, "frame_end": np.int32, "degrees": np.float64, "threshold_deg": np.float64})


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
