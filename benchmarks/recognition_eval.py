"""Recognition on real takes: our motion rule against the paper's rule.

    python benchmarks/recognition_eval.py [--out benchmarks/results/recognition.md]

Builds template libraries from ../shared/data/bvh (one skeleton family each, linked into a
temporary folder, nothing copied into the project), recognises other takes of the same actions
and takes of actions that are not in the library, with our default model and with the paper's.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.bvh import read_bvh  # noqa: E402
from pipeline.config import RecognitionConfig  # noqa: E402
from pipeline.recognize import recognize  # noqa: E402
from pipeline.templates import load_library  # noqa: E402

BVH = ROOT.parent / "shared" / "data" / "bvh"

# (family, {exercise: template file}, [(session file, expected exercise or None)])
CASES = [
    (
        "animated-drawings-27j",
        {"wave_hello": "wave_hello_1.bvh", "jumping": "jumping.bvh", "skipping": "skipping.bvh", "walk": "walk_swing_arms.bvh"},
        [("wave_hello_2.bvh", "wave_hello"), ("fair1_wave_hello.bvh", "wave_hello"), ("fair1_jumping.bvh", "jumping"), ("cmu_1006_ROM.bvh", None)],
    ),
    (
        "xia-cmu-skeleton",
        {"walk": "neutral_01_000.bvh", "run": "angry_13_000.bvh", "jump": "neutral_16_000.bvh"},
        [("sexy_01_000.bvh", "walk"), ("depressed_13_000.bvh", "run"), ("depressed_18_000.bvh", None)],
    ),
    (
        "bandai-namco",
        {"raise_both_hands": "dataset-2_raise-up-both-hands_normal_001.bvh", "walk": "dataset-2_walk_normal_001.bvh", "raise_right_hand": "dataset-2_raise-up-right-hand_normal_001.bvh"},
        [("dataset-2_raise-up-both-hands_normal_002.bvh", "raise_both_hands"), ("dataset-2_raise-up-both-hands_elderly_001.bvh", "raise_both_hands"), ("dataset-1_kick_normal_001.bvh", None)],
    ),
    (
        "animated-drawings-cmu-asf",
        {"frontkick": "frontkick001.bvh"},
        [("mawashigeri.bvh", None), ("cartwheel_clean.bvh", None)],
    ),
]


def run(out: Path | None) -> str:
    rows = []
    totals = {"default": [0, 0], "paper": [0, 0]}
    for family, lib, sessions in CASES:
        with tempfile.TemporaryDirectory() as tmp:
            for name, f in lib.items():
                os.symlink(BVH / family / f, Path(tmp) / f"{name}.bvh")
            library = load_library(tmp)
            for f, expect in sessions:
                s = read_bvh(BVH / family / f)
                cells = [family, f, expect or "(none)"]
                for label, cfg in (("default", RecognitionConfig()), ("paper", RecognitionConfig.paper())):
                    t0 = time.perf_counter()
                    r = recognize(s, library, cfg)
                    dt = time.perf_counter() - t0
                    ok = r.exercise == expect
                    totals[label][0] += ok
                    totals[label][1] += 1
                    sc = r.scores[r.best_candidate]
                    why = (f"share {sc['path_share']:.2f}" if label == "paper"
                           else ("" if ok and r.exercise else (r.reason if len(r.reason) < 90 else r.reason[:87] + "...")))  # fmt: skip
                    cells.append(f"{r.exercise or '(none)'} {'ok' if ok else 'WRONG'}" + (f" ({why})" if why else "") + f" {dt:.1f}s")
                rows.append(cells)
    lines = [
        "| family | session | truth | ours (default) | paper's model and rule |",
        "|---|---|---|---|---|",
    ] + ["| " + " | ".join(c) + " |" for c in rows]
    lines.append(f"| **correct** | | | **{totals['default'][0]} / {totals['default'][1]}** | **{totals['paper'][0]} / {totals['paper'][1]}** |")
    text = "\n".join(lines)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    return text


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "recognition.md")
    args = ap.parse_args()
    if not BVH.is_dir():
        sys.exit(f"needs the real BVH set at {BVH}")
    print(run(args.out))
