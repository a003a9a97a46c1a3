"""``vtrainer recognize --templates DIR SESSION...``: which exercise does each session hold?"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recognize",
        help="recognise which exercise of a template library each session contains",
        description=(
            "Load the template library in DIR once (<exercise>.bvh or <exercise>/*.bvh takes, "
            "optional .toml sidecars), decode each SESSION over the concatenated templates (the "
            "paper's HMM) and decide which exercise it contains, or none: the exercises whose "
            "takes move the same limbs, travel and turn like the session are the candidates, the "
            "nearest motion signature wins (in units of the library's own spread). With --json, "
            "one JSON object per session per line."
        ),
    )
    p.add_argument("sessions", nargs="+", metavar="SESSION", help="session BVH files")
    p.add_argument("--templates", required=True, help="template folder")
    p.add_argument("--paper", action="store_true", help="the paper's model and rule (take the template holding most of the Viterbi path)")
    p.add_argument("--config", default=None, metavar="FILE.toml", help="analysis settings (see `vtrainer config`)")
    p.add_argument("--json", action="store_true", help="print one JSON object per session (one per line)")
    p.set_defaults(func=run)


def _print(path: str, r, paper: bool) -> None:
    verdict = r.exercise or f"none (nearest {r.best_candidate}: {r.reason})"
    print(f"{path}: {verdict}")
    if r.structure:
        print(f"  the session {r.structure}")
    if r.exercise:
        what = "path share" if paper else "score"
        print(f"  frames {r.start_frame}..{r.end_frame}, take {r.template}, margin {r.margin:.3f} ({what}) over the runner-up")
    print(f"  {'exercise':<24} {'score':>6} {'dist':>6} {'same?':>5} {'share':>6} {'cover':>6} {'cost/fr':>8}")
    for name, s in sorted(r.scores.items(), key=lambda kv: -kv[1]["score"]):
        dist = "-" if s["distance"] != s["distance"] else f"{s['distance']:.2f}"
        same = "yes" if s["compatible"] else "no"
        print(f"  {name:<24} {s['score']:6.3f} {dist:>6} {same:>5} {s['path_share']:6.2f} {s['coverage']:6.2f} {s['cost_per_frame']:8.2f}")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from flows.commands._common import CommandError, read_recording
    from pipeline.config import load_config
    from pipeline.recognize import recognize
    from pipeline.templates import load_library

    if Path(args.templates).is_file():
        raise CommandError(f"--templates {args.templates} is a file; give the folder that holds the <exercise>.bvh templates")
    cfg = load_config(args.config, model="paper" if args.paper else "default")
    library = load_library(args.templates, config=cfg.templates)
    status = 0
    for path in args.sessions:
        try:
            session = read_recording(path)
            r = recognize(session, library, cfg.recognition)
        except CommandError as exc:  # one unreadable file: say so, go on with the others
            status = 1
            print(f"error: {exc}", file=sys.stderr)
            if args.json:  # the line stays in step with the sessions given
                print(json.dumps({"session": path, "error": str(exc)}), flush=True)
            continue
        if args.json:
            print(json.dumps({"session": path, **r.to_json(), "library_version": library.version}), flush=True)
        else:
            _print(path, r, args.paper)
    return status
