"""Range of motion on known answers: the 576-case grid of issue 11 through the feedback path.

    python benchmarks/rom_grid.py [--jobs 2] [--out FILE.json] [--subset] [--before OLD.json]
    python benchmarks/rom_grid.py [--before OLD.json ...] --table AFTER.json [AFTER2.json ...]

Each case (:func:`pipeline.synth_rom.rom_grid`: CMU 31-joint and Bandai 22-joint skeletons;
elbow flexion, knee flexion, shoulder abduction, hip abduction; true deficits -30, -10, +10,
+25, +45, +60 degrees against a template peak of 90, the knee 70; noise 0, 1, 3 degrees of
jitter and as much slow drift; 1 or 3 repetitions; 0.7x and 1.3x speed; a 2 s standing lead-in)
is written as two BVH files, read back and judged exactly as ``vtrainer feedback TEMPLATE
SESSION`` judges them (:func:`pipeline.align.align` with the default model, then
:func:`pipeline.analysis.compare` with the default :class:`~pipeline.config.CompareConfig`).
The truth is measured on the noiseless recordings by forward kinematics
(:func:`pipeline.synth_rom.bone_excursion`).

Measured per case: the deficit the range-of-motion table reports for the changed joint (median
over its repetitions) against the truth, the direction of every message on that joint, whether
a true deficit of at least ``threshold + 2`` degrees got a message, messages on joints nobody
changed, and the number of repetitions found. ``--out`` keeps the per-case results as JSON;
``--table`` prints such files (files of one label, e.g. a grid run in parts with ``--match``,
are joined) and writes the table to ``benchmarks/results/rom_grid.md``. The before column is
``--before`` (results of the previous analysis: run this script with ``PYTHONPATH`` at an older
checkout) or, without it, the figures issue 11 quotes for the grid as filed.

The script only imports the package, so it measures whatever ``pipeline`` is on ``sys.path``
first (``PYTHONPATH=<another checkout>`` measures that checkout's analysis with this grid).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))  # after PYTHONPATH: a checkout named there is measured

THRESHOLD = 10.0

# --subset: a quicker look (192 cases); the unit test has its own fixed cases (tests/unit/test_rom_grid.py)
SUBSET = dict(deficits=(-30.0, 10.0, 45.0), noises=(0.0, 3.0), reps=(1, 3), speeds=(0.7, 1.3))


def _sign_of(text: str) -> int | None:
    """+1 when a message asks for more range, -1 for less, None when it gives no direction."""
    t = text.lower()
    if "at the bottom" in t or "between repetitions" in t:
        return 0  # a fault at the bottom of the repetition: never true on this grid
    if " less " in t or t.startswith("straighten") or t.startswith("lower"):
        return -1
    if "further" in t or "higher" in t or " more" in t:
        return 1
    return None


def run_case(case) -> dict:
    from pipeline.align import AlignConfig, align
    from pipeline.analysis import compare
    from pipeline.bvh import read_bvh
    from pipeline.bvh_write import write_bvh
    from pipeline.config import CompareConfig
    from pipeline.synth_rom import make_rom_case

    template, session, truth = make_rom_case(case)
    with tempfile.TemporaryDirectory() as tmp:
        write_bvh(template, Path(tmp) / "template.bvh")
        write_bvh(session, Path(tmp) / "session.bvh")
        t = read_bvh(Path(tmp) / "template.bvh")
        s = read_bvh(Path(tmp) / "session.bvh")
    a = align(t, s, AlignConfig())
    _, rom, fb = compare(s, t, a.viterbi_path, a.unsure, exercise="exercise", config=CompareConfig(threshold_deg=THRESHOLD))
    rows = rom[rom["joint"] == truth.joint]
    true_deficit = float(np.median(truth.deficit_deg))
    measured = float(np.median(rows["deficit_deg"])) if len(rows) else math.nan
    mine = fb[fb["skeleton_joint"] == truth.joint]
    others = fb[fb["skeleton_joint"] != truth.joint]
    return {
        "case": case.label,
        "skeleton": case.skeleton,
        "movement": case.movement,
        "noise": case.noise_deg,
        "n_reps": case.n_reps,
        "speed": case.speed,
        "true_deficit": true_deficit,
        "measured_deficit": measured,
        "segments": int(len(rows)),
        "messages": [
            {"joint": m.skeleton_joint, "kind": m.kind, "degrees": float(m.degrees), "text": m.text}
            for m in fb.itertuples()
        ],
        "n_changed_messages": int(len(mine)),
        "changed_signs": [_sign_of(x) for x in mine["text"]],
        "n_other_messages": int(len(others)),
    }


def _summary(results: list[dict]) -> dict:
    err = np.array([r["measured_deficit"] - r["true_deficit"] for r in results])
    ok = np.isfinite(err)
    out = {
        "n": len(results),
        "mean_abs": float(np.mean(np.abs(err[ok]))) if ok.any() else math.nan,
        "worst": float(np.max(np.abs(err[ok]))) if ok.any() else math.nan,
        "bias": float(np.mean(err[ok])) if ok.any() else math.nan,
        "not_measured": int((~ok).sum()),
    }
    wrong = 0
    missed = 0
    for r in results:
        sign = int(np.sign(r["true_deficit"]))
        wrong += sum(1 for s in r["changed_signs"] if s is not None and s != sign)
        if abs(r["true_deficit"]) >= THRESHOLD + 2 and not any(s == sign for s in r["changed_signs"]):
            missed += 1
    out["wrong_direction"] = wrong
    out["n_must_speak"] = sum(1 for r in results if abs(r["true_deficit"]) >= THRESHOLD + 2)
    out["missed"] = missed
    out["cases_other_messages"] = sum(1 for r in results if r["n_other_messages"])
    out["other_messages"] = sum(r["n_other_messages"] for r in results)
    out["cases_over_one_message"] = sum(1 for r in results if r["n_changed_messages"] > 1)
    out["max_changed_messages"] = max((r["n_changed_messages"] for r in results), default=0)
    out["reps_right"] = sum(1 for r in results if r["segments"] == r["n_reps"])
    return out


def _groups(results: list[dict]) -> dict[str, dict]:
    by: dict[str, list[dict]] = defaultdict(list)
    for r in results:
        by["all"].append(r)
        by[f"noise {r['noise']:g} deg"].append(r)
        by[r["movement"]].append(r)
        by[r["skeleton"]].append(r)
    return {k: _summary(v) for k, v in by.items()}


def _fmt(x, digits=1) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


#: The grid as issue 11 filed it (`vtrainer feedback --json` before the fix, the filer's copy of
#: the grid): the figures it quotes, None where it gives none. The "before" column when no
#: results file of the previous analysis is given (``--before``).
ISSUE_11 = {
    "all": {"n": 576, "mean_abs": 10.1, "worst": 32.0, "bias": -10.1},
    "noise 0 deg": {"n": 192, "mean_abs": 5.8, "worst": 10.0},
    "noise 1 deg": {"n": 192, "mean_abs": 8.5, "worst": 12.6},
    "noise 3 deg": {"n": 192, "mean_abs": 16.0, "worst": 31.9},
    "shoulder_abduction": {"n": 144, "mean_abs": 12.9},
    "hip_abduction": {"n": 144, "mean_abs": 10.7},
    "counts": {
        "bias": "about -10.1 (every error one way: deficits under-reported, overshoots exaggerated)",
        "wrong_direction": "9",
        "missed": "87 of 96 true +10 deficits silent (threshold + 2 not counted)",
        "cases_other_messages": "15 (at 3 deg noise)",
        "cases_over_one_message": "every overshoot (1-8 pose messages beside the range one)",
        "max_changed_messages": "up to 9 (1 range + 1-8 pose)",
        "reps_right": "575 of 576",
    },
}

_COUNT_ROWS = [
    ("mean signed error (deg; > 0: deficits over-reported)", "bias", True),
    ("cases where the changed joint got no range row", "not_measured", False),
    ("messages in the wrong direction (or at a bottom that equals the template's)", "wrong_direction", False),
    ("true deficits >= threshold + 2 with no message the right way (of n)", "missed", False),
    ("cases with a message on a joint nobody changed", "cases_other_messages", False),
    ("messages on joints nobody changed", "other_messages", False),
    ("cases with more than one message on the changed joint", "cases_over_one_message", False),
    ("most messages on the changed joint in one case", "max_changed_messages", False),
    ("repetitions counted right", "reps_right", False),
]


def table(named: dict[str, list[dict]], *, issue: bool = False) -> str:
    """Markdown: error by noise, movement and skeleton, then the message counts, per label.

    ``issue=True`` puts the figures issue 11 quotes (:data:`ISSUE_11`) in a first column,
    "before (issue 11)"; a blank cell where the issue gives no figure.
    """
    labels = list(named)
    groups = {k: _groups(v) for k, v in named.items()}
    keys = [k for k in groups[labels[0]] if k != "all"]
    keys = ["all"] + sorted(k for k in keys if k.startswith("noise")) + [k for k in keys if not k.startswith("noise")]
    cols = (["before (issue 11)"] if issue else []) + labels
    head = "| cases | n | " + " | ".join(f"mean abs error, {lb} | worst, {lb}" for lb in cols) + " |"
    lines = [head, "|---|---:|" + "---:|---:|" * len(cols)]
    for k in keys:
        cells = []
        if issue:
            g = ISSUE_11.get(k, {})
            cells += [_fmt(g["mean_abs"]) if "mean_abs" in g else "", _fmt(g["worst"]) if "worst" in g else ""]
        for lb in labels:
            g = groups[lb].get(k)
            cells += [_fmt(g["mean_abs"]), _fmt(g["worst"])] if g else ["", ""]
        lines.append(f"| {k} | {groups[labels[0]][k]['n']} | " + " | ".join(cells) + " |")
    lines += ["", "| count | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for title, key, is_float in _COUNT_ROWS:
        cells = [ISSUE_11["counts"].get(key, "")] if issue else []
        for lb in labels:
            g = groups[lb]["all"]
            v = g[key]
            if key == "missed":
                cells.append(f"{v} of {g['n_must_speak']}")
            elif key == "reps_right":
                cells.append(f"{v} of {g['n']}")
            else:
                cells.append(_fmt(v, 2) if is_float else str(v))
        lines.append(f"| {title} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _load(paths: list[Path]) -> dict[str, list[dict]]:
    """Saved results by label; files with one label (a grid run in parts) are joined."""
    named: dict[str, list[dict]] = {}
    for p in paths:
        data = json.loads(p.read_text())
        named.setdefault(data.get("label", p.stem), []).extend(data["results"])
    return named


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--out", type=Path, help="write the per-case results here (JSON)")
    ap.add_argument("--subset", action="store_true", help="the test's subset of the grid only")
    ap.add_argument("--label", default="after", help="column label of the table (default: after)")
    ap.add_argument("--before", type=Path, nargs="+", metavar="RESULTS.json",
                    help="results of the previous analysis for the before column (default: the figures issue 11 quotes)")
    ap.add_argument("--table", nargs="+", type=Path, metavar="RESULTS.json",
                    help="print the table of saved results (files of one label are joined) beside --before")
    ap.add_argument("--match", help="only cases whose label matches this regular expression")
    args = ap.parse_args(argv)
    before = _load(args.before) if args.before else {}
    if args.table:
        named = {**before, **_load(args.table)}
        text = table(named, issue=not before)
        print(text)
        out = ROOT / "benchmarks" / "results" / "rom_grid.md"
        cmd = "python benchmarks/rom_grid.py" + (f" --before {' '.join(p.name for p in args.before)}" if args.before else "")
        out.write_text(f"`{cmd} --table {' '.join(p.name for p in args.table)}`\n\n{text}\n")
        return 0
    import pipeline
    from pipeline.synth_rom import rom_grid

    cases = rom_grid(**SUBSET) if args.subset else rom_grid()
    if args.match:
        cases = tuple(c for c in cases if re.search(args.match, c.label))
    print(f"{len(cases)} cases, analysis from {Path(pipeline.__file__).parent}", file=sys.stderr)
    t0 = time.perf_counter()
    if args.jobs > 1:
        from multiprocessing import get_context

        with get_context("spawn").Pool(args.jobs) as pool:
            results = pool.map(run_case, cases, chunksize=4)
    else:
        results = []
        for k, c in enumerate(cases):
            results.append(run_case(c))
            if (k + 1) % 24 == 0:
                print(f"  {k + 1} of {len(cases)} cases, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t0
    print(table({**before, args.label: results}, issue=not before))
    print(f"\n{len(cases)} cases in {elapsed:.0f} s", file=sys.stderr)
    if args.out:
        args.out.write_text(json.dumps({"label": args.label, "elapsed_s": elapsed, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
