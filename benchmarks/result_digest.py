"""Digest of every result table the analysis makes on a fixed set of sessions: a refactor's check.

A change that only moves code must leave every stored number as it was. This script analyses a
fixed set of sessions (the demo clinic, generated; and, when ``../shared`` is beside the project,
the Bandai benchmark's dev takes against its normal-style library) and writes, per session and
result table, the sha256 of the table's rows sorted, without the columns that name the analysis
(``analysis_version``, ``config_digest``, ``code_version``, ``config``, ``decided_at``).
Run it on two checkouts and compare:

    PYTHONPATH=/tmp/before python benchmarks/result_digest.py --out /tmp/before.json
    python benchmarks/result_digest.py --out /tmp/after.json --compare /tmp/before.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "data" / "bandai-bench"
#: columns that say which analysis made a row, not what it found
NAMING = {"analysis_version", "config_digest", "code_version", "config", "decided_at"}


def _digest(table, name: str = "", before_routines: bool = False) -> str:
    df = table.to_pandas()
    if before_routines:  # the tables as they were before routines: no segment, the repetition was "segment"
        df = df.drop(columns=[c for c in ("segment", "n_segments") if c in df.columns])
        if name == "range_of_motion":
            df = df.rename(columns={"repetition": "segment"})
    df = df[[c for c in df.columns if c not in NAMING]]
    if len(df):
        df = df.sort_values(list(df.columns), kind="mergesort").reset_index(drop=True)
    return hashlib.sha256(df.to_csv(index=False, float_format="%.17g").encode()).hexdigest()


def _sessions(root: Path, bandai_per_style: int) -> list[tuple[str, Path, Path]]:
    """``(label, session file, template folder)`` of every session analysed."""
    from flows.demo_clinic import make_demo_clinic

    demo = root / "demo"
    make_demo_clinic(demo, n_patients=3, n_weeks=2, seed=11)
    out = [(f"demo/{p.relative_to(demo / 'inbox')}", p, demo / "templates") for p in sorted((demo / "inbox").rglob("*.bvh"))]
    if SHARED.is_dir() and bandai_per_style:
        lib = root / "bandai-templates"
        lib.mkdir()
        for t in sorted((SHARED / "templates").glob("*.bvh")):
            (lib / t.name).symlink_to(t)
        for content in sorted(p for p in (SHARED / "sessions").iterdir() if p.is_dir()):
            by_style: dict[str, list[Path]] = {}
            for f in sorted(content.glob("*.bvh")):
                by_style.setdefault(f.stem.rsplit("_", 1)[0], []).append(f)
            for files in by_style.values():
                out += [(f"bandai/{content.name}/{f.name}", f, lib) for f in files[:bandai_per_style]]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="where to write the digests (JSON)")
    ap.add_argument("--compare", type=Path, help="digests of another checkout: print what differs, exit 1 if anything")
    ap.add_argument("--bandai-per-style", type=int, default=1, help="Bandai takes per content and style (0: none)")
    ap.add_argument("--before-routines", action="store_true",
                    help="digest the tables as a checkout from before routines had them (no segment columns, no "
                         "session_segments): to compare one-exercise sessions across that change")
    args = ap.parse_args(argv)

    from pipeline.analysis import analyse_session
    from pipeline.bvh import read_bvh

    try:
        from pipeline.templates import load_library
    except ImportError:  # a checkout from before pipeline/templates.py
        from pipeline.library import load_library

    digests: dict[str, dict[str, str]] = {}
    libraries = {}
    with tempfile.TemporaryDirectory() as tmp:
        sessions = _sessions(Path(tmp), args.bandai_per_style)
        for k, (label, path, templates) in enumerate(sessions, 1):
            lib = libraries.get(templates) or libraries.setdefault(templates, load_library(templates))
            try:
                motion = read_bvh(path)
            except Exception as exc:  # the demo's truncated file: its error is its result
                digests[label] = {"error": type(exc).__name__}
                continue
            analysis = analyse_session(motion, lib)
            digests[label] = {name: _digest(t, name, args.before_routines) for name, t in sorted(analysis.tables.items())
                              if not (args.before_routines and name == "session_segments")}  # fmt: skip
            if k % 20 == 0:
                print(f"result_digest: {k}/{len(sessions)}", file=sys.stderr, flush=True)
    args.out.write_text(json.dumps(digests, indent=1, sort_keys=True))
    print(f"result_digest: {len(digests)} sessions, {sum(len(v) for v in digests.values())} tables -> {args.out}")
    if args.compare is None:
        return 0
    other = json.loads(args.compare.read_text())
    diff = [(s, t) for s in sorted(set(digests) | set(other))
            for t in sorted(set(digests.get(s, {})) | set(other.get(s, {})))
            if digests.get(s, {}).get(t) != other.get(s, {}).get(t)]  # fmt: skip
    for s, t in diff[:50]:
        print(f"differs: {s} {t}")
    print(f"result_digest: {len(diff)} of {sum(len(v) for v in digests.values())} tables differ from {args.compare}")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
