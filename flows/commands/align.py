"""``vtrainer align TEMPLATE.bvh EXERCISE.bvh``: time-align an exercise to its template."""

from __future__ import annotations

import argparse
import json

__all__ = ["add_parser", "config_from_args", "add_model_arguments", "align_pair"]


def add_model_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model (defaults: the measured default; --paper: the paper's model)")
    g.add_argument("--paper", action="store_true", help="exactly the paper's model: Euler distance, every rotating joint but the root, equal weights, no resampling, sigma^2=5, alpha=1, evidence 1/D, prior from frame 0, no floor")
    g.add_argument("--distance", choices=["euler", "quaternion"], help="per-joint pose distance (default quaternion; --paper: euler)")
    g.add_argument("--state-velocity", type=float, help="expected template time per exercise time (default 1; the nightly job takes it from the template's .toml)")
    g.add_argument("--sigma2", type=float, help="variance of the Gaussian transition, states^2 (default 1; --paper: 5)")
    g.add_argument("--joints", help="comma-separated joints to compare (default: every rotating joint but the root)")
    g.add_argument("--weights", help="'equal', 'motion' (derived from how much each joint moves in the template) or JOINT=W,JOINT=W (default motion; --paper: equal)")
    g.add_argument("--analysis-fps", type=float, help="resample both recordings to this rate before aligning (default 30; 0 = no resampling, as --paper)")


def config_from_args(args: argparse.Namespace):
    from dataclasses import replace

    from pipeline.config import AlignConfig

    cfg = AlignConfig.paper() if args.paper else AlignConfig()
    kw = {}
    if args.distance:
        kw["distance"] = args.distance
    if args.state_velocity is not None:
        kw["state_velocity"] = args.state_velocity
    if args.sigma2 is not None:
        kw["sigma2"] = args.sigma2
    if args.joints:
        kw["joints"] = tuple(j.strip() for j in args.joints.split(",") if j.strip())
    if args.weights:
        if args.weights in ("equal", "motion"):
            kw["weights"] = args.weights
        else:
            w = {}
            for part in args.weights.split(","):
                name, _, value = part.partition("=")
                try:
                    w[name.strip()] = float(value)
                except ValueError:
                    from flows.commands._common import CommandError

                    raise CommandError(f"--weights {part!r}, expected JOINT=NUMBER") from None
            kw["weights"] = w
    if args.analysis_fps is not None:
        if args.analysis_fps < 0:
            from flows.commands._common import CommandError

            raise CommandError(f"--analysis-fps {args.analysis_fps:g}, must be > 0 (or 0 for no resampling)")
        kw["analysis_fps"] = args.analysis_fps or None
    return replace(cfg, **kw).validate()


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "align",
        help="align an exercise recording to its template in time",
        description=(
            "Align EXERCISE to TEMPLATE: difference matrix over joint rotations, Gaussian-band "
            "HMM with a forward state velocity, forward filtering with a per-frame confidence, "
            "a hindsight Viterbi path and the classic DTW path as a baseline. Prints a summary, "
            "or every per-frame array with --json."
        ),
    )
    p.add_argument("template", help="template BVH")
    p.add_argument("exercise", help="exercise BVH")
    p.add_argument("--json", action="store_true", help="print the full result as JSON")
    add_model_arguments(p)
    p.set_defaults(func=run)


def align_pair(args: argparse.Namespace):
    """Read ``args.template`` and ``args.exercise`` and align them with the command's model
    options; returns (template, exercise, config, alignment). Errors are CommandError/
    PipelineError, which ``vtrainer`` prints as one line."""
    from flows.commands._common import read_recording
    from pipeline.align import align

    template = read_recording(args.template)
    exercise = read_recording(args.exercise)
    cfg = config_from_args(args)
    return template, exercise, cfg, align(template, exercise, cfg)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    template, exercise, cfg, a = align_pair(args)
    if args.json:
        print(json.dumps(a.to_json()))
        return 0
    n = exercise.n_frames
    sure = ~a.unsure
    print(f"template  {args.template}: {template.n_frames} frames at {template.fps:.2f} fps")
    print(f"exercise  {args.exercise}: {n} frames at {exercise.fps:.2f} fps")
    print(f"model     {'paper' if args.paper else 'default'}: {cfg.distance} distance, {len(a.joints)} joints, evidence {cfg.evidence}, sigma2={cfg.sigma2}, alpha={a.alpha:.3g} frames/frame")
    print(f"path      exercise frame 0 -> template frame {a.viterbi_path[0]}, last -> {a.viterbi_path[-1]}; template frames covered {a.viterbi_path.min()}..{a.viterbi_path.max()}")
    print(f"confident {sure.mean():.0%} of frames (confidence 1/var >= {cfg.confidence_threshold})")
    print(f"cost      {a.path_cost:.1f} degrees summed along the Viterbi path; {np.mean(a.difference):.2f} per frame")
    # paths move in steps of one analysis frame when resampled: compare within one of those
    tol = max(1, int(np.ceil(template.fps / cfg.analysis_fps))) if cfg.analysis_fps and cfg.analysis_fps < template.fps else 1
    agree = np.mean(np.abs(a.viterbi_path - a.filtered_path) <= tol)
    dtw_agree = np.mean(np.abs(a.viterbi_path - a.dtw_path) <= tol)
    print(f"filtered  path within {tol} template frame(s) of the Viterbi path on {agree:.0%} of frames; DTW on {dtw_agree:.0%}")
    return 0
