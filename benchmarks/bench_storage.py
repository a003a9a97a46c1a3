"""Storage per session: the lake and the warehouse a night leaves, against the BVH they came from.

One night of ``--sessions`` synthetic sessions (the inbox of ``bench_nightly.py``: CMU 31 joints,
30 fps, five exercises, ~``--frames`` frames each) through ``vtrainer nightly --no-site`` of this
checkout and, with ``--baseline DIR``, of another checkout (a worktree of the previous release)
on the same inbox in the same run. Reports, per session: BVH bytes, lake bytes by dataset,
warehouse bytes by table (DuckDB's blocks), lake + warehouse over BVH, and the night's load
stage (seconds per session, CPU-bound and noisy: the ratio between the two rows is the figure).

    python benchmarks/bench_storage.py --sessions 25
    git worktree add /tmp/prev <rev> && python benchmarks/bench_storage.py --baseline /tmp/prev
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_nightly import _night, _size, make_night, write_table  # noqa: E402  (the same inbox, night and sizes)


def measure(out: Path, n: int) -> dict:
    import duckdb

    lake = out / "lake"
    by_dataset = {}
    for d in sorted(p for p in lake.iterdir() if p.is_dir()):
        if d.name == "results":
            for r in sorted(p for p in d.iterdir() if p.is_dir()):
                by_dataset[f"results/{r.name}"] = _size(r) / n
        else:
            by_dataset[d.name] = _size(d) / n
    con = duckdb.connect(str(out / "clinic.duckdb"), read_only=True)
    tables = {}
    for (name,) in con.execute("SELECT table_name FROM duckdb_tables() ORDER BY 1").fetchall():
        blocks = con.execute(f"SELECT count(DISTINCT block_id) FROM pragma_storage_info('{name}') WHERE block_id >= 0").fetchone()[0]
        tables[name] = blocks * 262144 / n
    con.close()
    seen: set = set()
    lake_bytes = _size(lake, seen=seen)  # the warehouse's hard links into the lake count there
    wh_bytes = _size(out / "clinic.duckdb", out / "clinic.duckdb.files", seen=seen)
    return {"lake": lake_bytes / n, "lake_by": by_dataset, "warehouse": wh_bytes / n, "tables": tables}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=25)
    ap.add_argument("--frames", type=int, default=3000, help="approximate frames per session")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", type=Path, help="another checkout (the previous release) measured on the same inbox")
    ap.add_argument("--work", type=Path, default=REPO / "benchmarks" / "_work" / "storage")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "storage.md")
    args = ap.parse_args(argv)

    shutil.rmtree(args.work, ignore_errors=True)
    data = args.work / "clinic"
    make_night(data, args.sessions, args.frames)
    n = args.sessions
    bvh = _size(data / "inbox") / n
    rows = []
    for label, repo in [("baseline", args.baseline), ("this checkout", REPO)]:
        if repo is None:
            continue
        out = args.work / label.replace(" ", "-")
        out.mkdir(parents=True)
        summary = _night(data, out, args.workers, repo.resolve())[0]
        m = measure(out, n)
        rows.append((label, repo, summary, m))
        print(f"{label}: lake {m['lake'] / 1e6:.2f} MB, warehouse {m['warehouse'] / 1e6:.2f} MB per session "
              f"({(m['lake'] + m['warehouse']) / bvh:.2f}x the BVH)", flush=True)  # fmt: skip

    mb = 1e6
    lines = ["# Storage per session", "", f"`python benchmarks/bench_storage.py --sessions {n} --frames {args.frames}"
             + (" --baseline <previous release>`" if args.baseline else "`"), "",
             f"{n} synthetic sessions, {bvh / mb:.2f} MB of BVH each on average (CMU 31 joints, 30 fps); "
             "one night each, the same inbox, `--no-site`. MB per session:", "",
             "| | lake | warehouse | lake + warehouse / BVH | load s per session |", "|---|---:|---:|---:|---:|"]  # fmt: skip
    for label, _repo, s, m in rows:
        load = s.get("stage_seconds", {}).get("load", float("nan")) / max(1, s.get("analysed", n) or n)
        lines.append(f"| {label} | {m['lake'] / mb:.2f} | {m['warehouse'] / mb:.2f} | {(m['lake'] + m['warehouse']) / bvh:.2f}x | {load:.3f} |")
    keys = sorted({k for *_, m in rows for k in m["lake_by"]})
    lines += ["", "Lake by dataset, MB per session:", "", "| dataset | " + " | ".join(r[0] for r in rows) + " |",
              "|---|" + "---:|" * len(rows)]  # fmt: skip
    lines += [f"| {k} | " + " | ".join(f"{m['lake_by'].get(k, 0) / mb:.3f}" for *_, m in rows) + " |" for k in keys]
    keys = sorted({k for *_, m in rows for k in m["tables"]})
    lines += ["", "Warehouse by table (DuckDB blocks of 256 KiB), MB per session:", "",
              "| table | " + " | ".join(r[0] for r in rows) + " |", "|---|" + "---:|" * len(rows)]  # fmt: skip
    lines += [f"| {k} | " + " | ".join(f"{m['tables'].get(k, 0) / mb:.3f}" for *_, m in rows) + " |" for k in keys]
    write_table(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
