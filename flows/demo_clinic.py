"""The demo clinic on disk: synthetic templates with sidecars and an inbox of patient sessions.

What ``vtrainer demo`` (``make run``), the nightly tests and the nightly benchmark start from.
The recordings come from the pure generators of :mod:`pipeline.synth`; this module decides the
clinic (patients, schedule, the deliberately broken file) and writes the files.

Public API
----------
- :func:`make_demo_clinic` : write the clinic under a folder and return its manifest.

Every file is written to a temporary name and renamed into place; output is deterministic from
``seed``.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

import numpy as np

from pipeline.bvh_write import format_bvh, write_bvh
from pipeline.errors import ParameterError
from pipeline.files import make_dirs, write_bytes_atomic
from pipeline.motion import Motion
from pipeline.synth import EXERCISES, ExerciseSpec, make_session, make_template, rep_frames

__all__ = ["make_demo_clinic"]

_DEMO_START = _dt.date(2025, 3, 3)  # a Monday
_DEMO_PLANS = (
    # (first exercise, second exercise or None, starting rom_scale)
    ("elbow_flexion", None, 0.55),
    ("squat", "hip_abduction", 0.58),
    ("shoulder_abduction", None, 0.52),
    ("trunk_side_bend", "squat", 0.6),
    ("hip_abduction", None, 0.56),
)
_TEMPLATE_PRECISION = 6
_SESSION_PRECISION = 4


def _toml_sidecar(spec: ExerciseSpec) -> str:
    # The header keeps naming pipeline.synth, where this writer lived: the library version
    # hashes the sidecar's bytes, so a new header would give the demo library a new version.
    lines = [
        "# Template sidecar written by pipeline.synth.make_demo_clinic",
        f"description = {json.dumps(spec.description)}",
        "key_joints = [" + ", ".join(json.dumps(j) for j in spec.key_joints) + "]",
        "cyclic = false",
        "state_velocity = 1.0",
    ]
    if spec.weights:
        lines.append("")
        lines.append("[weights]")
        lines += [f"{name} = {float(w)!r}" for name, w in spec.weights]
    return "\n".join(lines) + "\n"


def make_demo_clinic(root: str | Path, *, n_patients: int = 4, n_weeks: int = 6, seed: int = 0) -> dict:
    """Write a small demo clinic: templates with sidecars and an inbox of patient sessions.

    Layout (under ``root``)::

        templates/<exercise>.bvh       one per exercise in EXERCISES (30 fps, 1 s idle, 1 rep)
        templates/<exercise>.toml      description, key_joints, cyclic, state_velocity, [weights]
        inbox/<patient_id>/<YYYY-MM-DD>.bvh   2 to 3 sessions a week per patient
        inbox/p001/<first date>.json   one optional session sidecar {prescribed_exercise, notes}
        demo_manifest.json             the returned manifest

    Sessions: each patient has a prescribed exercise and sometimes a second (alternating
    sessions); 4 to 6 repetitions, 2 to 5 s idle start, speed 0.8 to 1.15, range of motion
    improving from about 0.55 to 0.95 over the weeks; about one session in eight has a glitch,
    a few have a mid-session pause or Euler flips; exactly one session is at 60 fps, one is an
    action with no template (``"neck_rotation"``: arm circles sweep through every shoulder-abduction pose, so they are not a clean "no match"), the last
    session of a two-exercise patient is a routine (both exercises in one recording, a sidecar
    prescribing both: ``routine`` in its entry), and exactly one file is truncated (its
    ``Frames:`` count exceeds its rows, so ``read_bvh`` raises ``BvhError``).

    Parameters
    ----------
    root : path
        Folder to write into (created; existing demo files are overwritten).
    n_patients, n_weeks : int
        At least 1 each.
    seed : int

    Returns
    -------
    manifest : dict
        ``{"root", "seed", "n_patients", "n_weeks", "templates": {exercise: {...}},
        "patients": {pid: {"exercises": [...]}}, "sessions": [{...}], "bad_files": [path]}``; paths
        are relative to ``root`` (POSIX). Each session entry holds ``path``, ``patient_id``,
        ``date``, ``exercise``, ``in_library``, ``rom_scale``, ``fps``, ``n_frames``, ``n_reps``,
        ``rep_bounds``, ``speed``, ``glitch_frames``, ``euler_flip``, ``pause_frames``,
        ``idle_start_frames``, ``bad``, ``error`` (the expected problem or null), ``sidecar``,
        ``routine`` (null, or per exercise ``exercise``, ``start_frame``, ``end_frame``, ``n_reps``).
    """
    for name, v in (("n_patients", n_patients), ("n_weeks", n_weeks)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not (1 <= v <= 999):
            raise ParameterError(f"{name}={v!r}, must be an integer in [1, 999]")
    root = Path(root)
    make_dirs(root / "templates")
    make_dirs(root / "inbox")
    rng = np.random.default_rng(seed)

    manifest: dict = {
        "root": str(root.resolve()),
        "seed": int(seed),
        "n_patients": int(n_patients),
        "n_weeks": int(n_weeks),
        "templates": {},
        "patients": {},
        "sessions": [],
        "bad_files": [],
    }
    for k, (name, spec) in enumerate(EXERCISES.items()):
        motion = make_template(spec, fps=30.0, n_reps=1, idle_s=1.0, seed=int(seed) * 1000 + k)
        rel = f"templates/{name}.bvh"
        write_bvh(motion, root / rel, precision=_TEMPLATE_PRECISION)
        write_bytes_atomic(root / f"templates/{name}.toml", _toml_sidecar(spec).encode())
        manifest["templates"][name] = {
            "bvh": rel,
            "toml": f"templates/{name}.toml",
            "fps": 30.0,
            "n_frames": motion.n_frames,
            "idle_frames": 30,
            "rep_frames": rep_frames(spec, 30.0),
            "key_joints": list(spec.key_joints),
        }

    # The schedule: (patient, date, exercise, week).
    plan = []
    for p in range(n_patients):
        pid = f"p{p + 1:03d}"
        first, second, rom0 = _DEMO_PLANS[p % len(_DEMO_PLANS)]
        exercises = [first] if second is None else [first, second]
        manifest["patients"][pid] = {"exercises": exercises}
        pdir = root / "inbox" / pid
        make_dirs(pdir)
        k = 0
        for w in range(n_weeks):
            n_sess = int(rng.integers(2, 4))
            days = sorted(rng.choice(6, size=n_sess, replace=False).tolist())
            for d in days:
                date = _DEMO_START + _dt.timedelta(days=7 * w + d)
                progress = w / max(1, n_weeks - 1)
                rom = float(np.clip(rom0 + (0.95 - rom0) * progress + rng.normal(0, 0.02), 0.3, 1.0))
                plan.append(dict(pid=pid, date=date.isoformat(), exercise=exercises[k % len(exercises)], week=w, rom=rom))
                k += 1

    n = len(plan)
    special: dict[int, str] = {}
    for want, kind in ((1, "fps60"), (n // 2, "unknown"), (n - 2, "bad")):
        i = min(max(want, 0), n - 1)
        while i in special and len(special) < n:
            i = (i + 1) % n
        if i not in special:
            special[i] = kind
    # one routine: the last session of the first patient with two exercises holds both
    pairs = [i for i, item in enumerate(plan) if len(manifest["patients"][item["pid"]]["exercises"]) == 2]
    mine = [i for i in pairs if plan[i]["pid"] == plan[pairs[0]]["pid"] and i not in special] if pairs else []
    if mine:
        special[mine[-1]] = "routine"
    sidecar_at = 0

    for i, item in enumerate(plan):
        kind = special.get(i)
        sseed = int(rng.integers(0, 2**31 - 1))
        exercise = "neck_rotation" if kind == "unknown" else item["exercise"]
        fps = 60.0 if kind == "fps60" else 30.0
        n_reps = int(rng.integers(4, 7))
        idle0 = float(rng.uniform(2.0, 5.0))
        glitch = None
        if kind is None and (rng.random() < 0.12 or i == 3):
            glitch = (float(idle0 + rng.uniform(1.0, 6.0)), float(rng.uniform(0.2, 0.6)))
        euler_flip = kind is None and (rng.random() < 0.06 or i == 5)
        pause = float(rng.uniform(2.0, 5.0)) if rng.random() < 0.25 and kind != "routine" else 0.0
        speed = float(rng.uniform(0.8, 1.15))
        motion, truth = make_session(
            exercise, fps=fps, n_reps=n_reps, speed=speed, rom_scale=item["rom"],
            idle_start_s=idle0, idle_end_s=float(rng.uniform(2.0, 4.0)), pause_s=pause,
            glitch=glitch, euler_flip=euler_flip, seed=sseed,
        )  # fmt: skip
        routine = None
        if kind == "routine":  # the patient's other exercise after a short rest, fewer repetitions
            other = next(e for e in manifest["patients"][item["pid"]]["exercises"] if e != exercise)
            second, _ = make_session(other, fps=fps, n_reps=max(2, n_reps - 2), speed=speed, rom_scale=item["rom"],
                                     idle_start_s=1.0, idle_end_s=2.0, seed=sseed + 1)  # fmt: skip
            routine = [{"exercise": exercise, "start_frame": 0, "end_frame": motion.n_frames - 1, "n_reps": n_reps},
                       {"exercise": other, "start_frame": motion.n_frames, "end_frame": motion.n_frames + second.n_frames - 1,
                        "n_reps": max(2, n_reps - 2)}]  # fmt: skip
            motion = Motion(motion.skeleton, motion.frame_time, np.concatenate([motion.values, second.values]), motion.source)
        rel = f"inbox/{item['pid']}/{item['date']}.bvh"
        entry = {
            "path": rel,
            "patient_id": item["pid"],
            "date": item["date"],
            "week": item["week"],
            "prescribed": manifest["patients"][item["pid"]]["exercises"],
            "in_library": exercise in EXERCISES,
            "speed": round(speed, 4),
            "seed": sseed,
            **truth.summary(),
            "bad": False,
            "error": None,
            "sidecar": None,
            "routine": routine,
        }
        if routine is not None:
            entry["n_frames"] = motion.n_frames
        if kind == "bad":
            text = format_bvh(motion, precision=_SESSION_PRECISION)
            rows = text.split("\n")
            keep = len(rows) - 1 - max(1, motion.n_frames // 3)
            data = "\n".join(rows[:keep]) + "\n"
            write_bytes_atomic(root / rel, data.encode("latin-1"))
            n_rows = motion.n_frames - (len(rows) - 1 - keep)
            entry.update(bad=True, error=f"truncated: Frames: {motion.n_frames} declared, {n_rows} rows written")
            manifest["bad_files"].append(rel)
        else:
            write_bvh(motion, root / rel, precision=_SESSION_PRECISION)
        if routine is not None:  # the therapist prescribed the routine
            side = f"inbox/{item['pid']}/{item['date']}.json"
            body = {"prescribed_exercises": [r["exercise"] for r in routine], "notes": "Home routine: both exercises, one recording."}
            write_bytes_atomic(root / side, (json.dumps(body, indent=2) + "\n").encode())
            entry["sidecar"] = side
        if i == sidecar_at and kind is None:
            side = f"inbox/{item['pid']}/{item['date']}.json"
            body = {
                "prescribed_exercise": exercise,
                "notes": "First session after discharge; patient reports stiffness in the morning.",
            }
            write_bytes_atomic(root / side, (json.dumps(body, indent=2) + "\n").encode())
            entry["sidecar"] = side
        manifest["sessions"].append(entry)

    write_bytes_atomic(root / "demo_manifest.json", (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest
