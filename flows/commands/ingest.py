"""``vtrainer ingest PATH... [--lake DIR] [--json]``: BVH files into the Parquet lake."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.storage import lake_root

__all__ = ["add_parser", "expand_inputs"]


def expand_inputs(paths: list[str]) -> list[Path]:
    """Files as given, folders recursed for ``*.bvh`` (any case), in sorted order, no repeats."""
    out: list[Path] = []
    seen: set[Path] = set()
    for p in map(Path, paths):
        found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() == ".bvh") if p.is_dir() else [p]
        for q in found:
            if q not in seen:
                seen.add(q)
                out.append(q)
    return out


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ingest",
        help="parse BVH files into the Parquet lake",
        description=(
            "Parse BVH files (or folders, searched recursively for *.bvh) and store each as one "
            "session in the Parquet lake: sessions/, skeletons/, frames/ and, for files that fail, "
            "errors/. The session id is the content hash, so ingesting the same bytes again is a "
            "no-op. A bad file never stops the others; the exit status is 1 when any file failed."
        ),
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="BVH files or folders")
    p.add_argument("--lake", type=lake_root, default=None, help="lake root, a path or an fsspec URL (default: $VTRAINER_LAKE or ./data/lake)")
    p.add_argument("--json", action="store_true", help="print one JSON object per input per line")
    p.add_argument("--max-bytes", type=int, default=None, help="refuse files larger than this, counted while reading (default: $VTRAINER_MAX_BYTES or 512 MiB)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from flows.settings import get_settings
    from pipeline.lake import ingest_file

    settings = get_settings()
    lake = args.lake or settings.path("lake")
    if args.max_bytes is not None and args.max_bytes <= 0:
        print(f"error: --max-bytes {args.max_bytes}, must be > 0", file=sys.stderr)
        return 2
    max_bytes = args.max_bytes or settings.max_bytes
    files = expand_inputs(args.paths)
    if not files:
        print("no BVH files found in " + " ".join(args.paths), file=sys.stderr)
        return 1
    show_bar = not args.json and len(files) >= 20
    results = []
    for f in tqdm(files, desc="ingest", unit="file", disable=not show_bar, file=sys.stderr):
        r = ingest_file(f, lake, max_bytes=max_bytes, fps_range=settings.fps_range,
                        file_mode=settings.file_mode, dir_mode=settings.dir_mode)  # fmt: skip
        results.append(r)
        if args.json:
            d = r.to_json()
            d.pop("new")
            print(json.dumps(d), flush=True)
    failed = [r for r in results if r.status != "ok"]
    if not args.json:
        new = sum(r.new for r in results if r.status == "ok")
        ok = len(results) - len(failed)
        print(f"ingested {ok} of {len(results)} files into {lake} ({new} new, {ok - new} already there, {len(failed)} failed)")
        for r in failed:
            print(f"  FAILED {r.error}")
    return 1 if failed else 0
