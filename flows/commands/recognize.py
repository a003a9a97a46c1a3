"""``vtrainer recognize --templates DIR SESSION.bvh``: which exercise does a session hold?"""

from __future__ import annotations

import argparse
import json

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recognize",
        help="recognise which exercise of a template library a session contains",
        description=(
            "Concatenate the templates in DIR (one <exercise>.bvh each, optional .toml sidecars) "
            "into one HMM state space, decode SESSION over it and decide which exercise it "
            "contains, or none. Scores per exercise: path share, coverage of the template, cost "
            "per frame and its ratio to the template's own spread, confident share."
        ),
    )
    p.add_argument("session", help="session BVH")
    p.add_argument("--templates", required=True, help="template folder")
    p.add_argument("--paper", action="store_true", help="the paper's model and rule (take the template holding most of the Viterbi path)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flows.commands._common import fail, read_or_exit
    from pipeline.config import RecognitionConfig
    from pipeline.errors import PipelineError
    from pipeline.library import load_library
    from pipeline.recognize import recognize

    session = read_or_exit(args.session)
    from pathlib import Path

    if Path(args.templates).is_file():
        return fail(f"--templates {args.templates} is a file; give the folder that holds the <exercise>.bvh templates")
    try:
        library = load_library(args.templates)
        r = recognize(session, library, RecognitionConfig.paper() if args.paper else RecognitionConfig())
    except PipelineError as exc:
        return fail(str(exc))
    out = r.to_json()
    out["library_version"] = library.version
    if args.json:
        print(json.dumps(out))
        return 0
    verdict = r.exercise or f"none (best candidate {r.best_candidate}: {r.reason})"
    print(f"{args.session}: {verdict}")
    if r.exercise:
        what = "path share" if args.paper else "score"
        print(f"  frames {r.start_frame}..{r.end_frame}, margin {r.margin:.3f} ({what}) over the runner-up")
    if args.paper:
        print("  rule: the paper's (the exercise holding most of the Viterbi path; 'score' is ours, shown for comparison)")
    print(f"  {'exercise':<24} {'score':>6} {'share':>6} {'cover':>6} {'cost/fr':>8} {'ratio':>6} {'sure':>6}")
    for name, s in sorted(r.scores.items(), key=lambda kv: -kv[1]["score"]):
        print(f"  {name:<24} {s['score']:6.3f} {s['path_share']:6.2f} {s['coverage']:6.2f} {s['cost_per_frame']:8.2f} {s['cost_ratio']:6.2f} {s['confident_share']:6.2f}")
    return 0
