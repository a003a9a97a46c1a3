"""``vtrainer site [--warehouse W] [--out DIR]``: (re)write the clinic site from the warehouse.

A static, self-contained site a therapist opens in a browser (from a file share or any web
server): ``DIR/index.html`` lists every patient (last session, exercises, the weekly trend of
range of motion and coverage, a flag when worse) and what needs a look; a page per patient
links each session's report. Everything comes from the warehouse's views (read-only); the
session reports also read the lake and the template library (``--lake``, ``--templates``).
Only what changed is rewritten. Prints what was done, then the index's path.

The building is :func:`flows.site.build_site`; this module parses the arguments. Exit status 1
with a one-line message when the warehouse is missing or busy or ``DIR`` is not a folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from flows.commands._common import add_warehouse_argument
from pipeline.storage import lake_root

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "site",
        help="write the clinic site (index, a page per patient, session reports) from the warehouse",
        description=(
            "Write a static, self-contained clinic site from the warehouse: an index with every "
            "patient and a 'needs a look' list, a page per patient, and each session's report. "
            "Pages whose content did not change are left as they are; a session report is drawn "
            "again only when its session's rows changed. Prints the index's path last."
        ),
    )
    add_warehouse_argument(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="site folder (default: $VTRAINER_SITE, else site/ beside the warehouse)")  # fmt: skip
    p.add_argument("--lake", type=lake_root, default=None, help="lake root for the session reports (default: $VTRAINER_LAKE or ./data/lake)")
    p.add_argument("--templates", type=Path, default=None, help="template library for the session reports (default: $VTRAINER_TEMPLATES or ./data/templates)")
    p.add_argument("--workers", type=int, default=None, help="processes drawing session reports (default: $VTRAINER_WORKERS or 2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flows.commands.report import _warehouse
    from flows.settings import get_settings
    from flows.site import build_site, default_site_dir

    settings = get_settings()
    warehouse = _warehouse(args)
    out = args.out if args.out is not None else default_site_dir(warehouse)
    workers = args.workers if args.workers is not None else settings.workers
    if workers < 1:
        print(f"error: --workers={workers}, must be at least 1")
        return 2
    result = build_site(
        warehouse, out,
        lake=args.lake or settings.path("lake"), templates=args.templates or settings.path("templates"),
        workers=workers, file_mode=settings.file_mode, dir_mode=settings.dir_mode,
        say=lambda text: print(text, flush=True),
    )  # fmt: skip
    print(f"site: {result.format()}")
    for sid, reason in sorted(result.placeholders.items()):
        print(f"site: session {sid} has no report: {reason}")
    print(result.index)
    return 0
