"""``vtrainer feedback TEMPLATE.bvh EXERCISE.bvh``: what should the patient correct?"""

from __future__ import annotations

import argparse
import json

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from flows.commands.align import add_model_arguments

    p = sub.add_parser(
        "feedback",
        help="corrective feedback for an exercise against its template",
        description=(
            "Align EXERCISE to TEMPLATE, compare every confident frame with its matched template "
            "frame (joint angles, and elbow/knee flexion and arm/leg elevation by forward "
            "kinematics), compare the range of motion of each aligned repetition, and phrase one "
            "message per fault: 'Bend your left elbow 45 degrees more'."
        ),
    )
    p.add_argument("template", help="template BVH")
    p.add_argument("exercise", help="exercise BVH")
    p.add_argument("--threshold", type=float, default=10.0, help="smallest deviation reported, degrees (default 10)")
    p.add_argument("--key-joints", help="comma-separated joints whose range of motion matters (default: the joints that move in the template)")
    p.add_argument("--min-confident", type=float, default=0.2, help="refuse to judge when fewer than this share of frames match the template with confidence (default 0.2)")
    p.add_argument("--json", action="store_true", help="print the messages as JSON")
    add_model_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import math

    from flows.commands._common import fail
    from flows.commands.align import align_pair
    from pipeline.analysis import compare
    from pipeline.config import CompareConfig
    from pipeline.errors import PipelineError

    if not (isinstance(args.min_confident, float) and math.isfinite(args.min_confident) and 0.0 <= args.min_confident <= 1.0):
        return fail(f"--min-confident {args.min_confident:g}, must be a share from 0 to 1")
    template, exercise, _, a = align_pair(args)
    try:
        key = tuple(j.strip() for j in args.key_joints.split(",")) if args.key_joints else None
        _, _, msgs = compare(exercise, template, a.viterbi_path, a.unsure, exercise="exercise", key_joints=key, config=CompareConfig(threshold_deg=args.threshold))
    except PipelineError as exc:
        return fail(str(exc))
    confident = float((~a.unsure).mean())
    if confident < args.min_confident:
        return fail(
            f"only {confident:.0%} of {args.exercise}'s frames match {args.template} with confidence "
            f"(need {args.min_confident:.0%}): is it the same exercise? No feedback given"
        )
    records = [
        {
            "frame": int(m.frame_start),
            "frame_end": int(m.frame_end),
            "time_s": round(m.frame_start * exercise.frame_time, 3),
            "joint": m.joint,
            "skeleton_joint": m.skeleton_joint,
            "degrees": round(float(m.degrees), 2),
            "threshold_deg": float(m.threshold_deg),
            "text": m.text,
            "kind": m.kind,
        }
        for m in msgs.itertuples()
    ]
    if args.json:
        print(json.dumps({"messages": records, "confident_share": confident, "model": "paper" if args.paper else "default"}))
        return 0
    if args.paper:
        print("note: --paper feedback is the paper's model, for comparison; the default model is the one measured to be right")
    if not records:
        print(f"No deviation above {args.threshold:g} degrees on the {confident:.0%} of frames matched with confidence: well done.")
        return 0
    for r in records:
        print(f"frames {r['frame']:>5}..{r['frame_end']:<5} (from {r['time_s']:6.1f} s)  [{r['kind']}] {r['text']}")
    return 0
