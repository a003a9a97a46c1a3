"""The paper's state-velocity table (section 8.3.1) on real pairs of takes.

    python benchmarks/state_velocity.py

For state velocities 0, 1, 2, 5 and 10, the pose difference summed along the path (the paper's
"sum of path difference"), with the paper's model (forward-filter path, as its table; and the
Viterbi path) and with our default model, on pairs of different takes of one action. Writes
benchmarks/results/state_velocity.md.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.align import AlignConfig, align  # noqa: E402
from pipeline.bvh import read_bvh  # noqa: E402

BVH = ROOT.parent / "shared" / "data" / "bvh"
PAIRS = [
    ("bandai-namco/dataset-2_raise-up-both-hands_normal_001.bvh", "bandai-namco/dataset-2_raise-up-both-hands_normal_002.bvh"),
    ("animated-drawings-27j/wave_hello_1.bvh", "animated-drawings-27j/wave_hello_2.bvh"),
    ("xia-cmu-skeleton/angry_13_000.bvh", "xia-cmu-skeleton/depressed_13_000.bvh"),
]
VELOCITIES = (0, 1, 2, 5, 10)


def main() -> None:
    lines = [
        "Pose difference summed along the path for each state velocity (lower is better; the paper's",
        "table has 14.65, 12.06, 19.25, 63.23, 64.44 x 1/1000 for 0, 1, 2, 5, 10: lowest at 1).",
        "",
        "| template | exercise | model | path | " + " | ".join(f"v={v}" for v in VELOCITIES) + " | lowest at |",
        "|---|---|---|---|" + "---|" * len(VELOCITIES) + "---|",
    ]
    for t_rel, e_rel in PAIRS:
        t, e = read_bvh(BVH / t_rel), read_bvh(BVH / e_rel)
        for label, base in (("paper", AlignConfig.paper()), ("default", AlignConfig())):
            costs_f, costs_v = [], []
            for v in VELOCITIES:
                a = align(t, e, replace(base, state_velocity=float(v)), keep_matrices=True)
                D = a.D
                cols = np.arange(D.shape[1])
                # filtered path at the analysis rate: argmax of the posterior
                costs_f.append(float(D[np.argmax(a.posterior, axis=0), cols].sum()))
                costs_v.append(a.path_cost)
            for name, costs in (("filtered", costs_f), ("Viterbi", costs_v)):
                best = VELOCITIES[int(np.argmin(costs))]
                cells = " | ".join(f"{c:,.0f}" for c in costs)
                lines.append(f"| {Path(t_rel).name} | {Path(e_rel).name} | {label} | {name} | {cells} | {best} |")
    text = "\n".join(lines)
    print(text)
    out = ROOT / "benchmarks" / "results" / "state_velocity.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    if not BVH.is_dir():
        sys.exit(f"needs the real BVH set at {BVH}")
    main()
