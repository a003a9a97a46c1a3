"""Two nights started together on a loaded machine, N times: both must end correctly.

    python benchmarks/concurrent_nights.py [--tries 10] [--burners N] [--ephemeral]

Each try starts one CPU burner per core (``while True: pass``), then two ``vtrainer nightly``
processes at the same instant on the same inbox, lake and warehouse (fresh lake and warehouse
per try, so the night that runs does all the work). "Correct" means: one night exits 0 having
ingested, analysed and loaded every good session of the demo clinic, and the other either
exits 75 at once with the one-line lock message or (had it started after the first finished)
exits 0 with nothing to do; and no temporary Prefect API process is left running afterwards.
With ``--ephemeral`` the nights start a temporary Prefect API (``VTRAINER_EPHEMERAL_API=true``)
instead of running on Dask alone. Writes a Markdown table to
``benchmarks/results/concurrent_nights[-ephemeral].md``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "benchmarks" / "_work" / "concurrent"


def _env(home: Path, ephemeral: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_API", "VTRAINER_"))}
    env.update(PYTHONPATH=str(REPO), PREFECT_HOME=str(home))
    if ephemeral:
        env["VTRAINER_EPHEMERAL_API"] = "true"
    return env


def _count(warehouse: Path, sql: str) -> int:
    import duckdb

    con = duckdb.connect(str(warehouse), read_only=True)
    try:
        return con.execute(sql).fetchall()[0][0]
    finally:
        con.close()


def _prefect_servers() -> set[int]:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if b"prefect.server.api.server:create_app" in (d / "cmdline").read_bytes():
                    out.add(int(d.name))
            except OSError:
                pass
    return out


def one_try(k: int, clinic: Path, n_good: int, *, burners: int, ephemeral: bool) -> dict:
    out = WORK / f"try{k}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cmd = [sys.executable, "-m", "flows.cli", "nightly", "--inbox", str(clinic / "inbox"), "--templates",
           str(clinic / "templates"), "--lake", str(out / "lake"), "--warehouse", str(out / "clinic.duckdb"), "--json"]  # fmt: skip
    before = _prefect_servers()
    burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burners)]
    try:
        time.sleep(1.0)
        t0 = time.monotonic()
        env = _env(WORK / "prefect-home", ephemeral)
        nights = [subprocess.Popen(cmd, cwd=out, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                  for _ in range(2)]  # fmt: skip
        results = []
        for p in nights:
            so, se = p.communicate(timeout=1800)
            results.append({"rc": p.returncode, "stdout": so, "stderr": se, "s": time.monotonic() - t0})
    finally:
        for b in burn:
            b.kill()
            b.wait()
    time.sleep(2.0)
    left = _prefect_servers() - before
    rcs = sorted(r["rc"] for r in results)
    ran = next((r for r in results if r["rc"] == 0 and f'"ingested_new": {n_good}' in r["stdout"]), None)
    other = next((r for r in results if r is not ran), None)
    loaded = _count(out / "clinic.duckdb", "SELECT count(*) FROM recognitions") if (out / "clinic.duckdb").exists() else 0
    other_ok = other is not None and (
        (other["rc"] == 75 and other["stderr"].count("\n") == 1 and "another night (pid" in other["stderr"])
        or (other["rc"] == 0 and '"ingested_new": 0' in other["stdout"])
    )
    ok = ran is not None and other_ok and loaded == n_good and not left
    return {
        "try": k, "ok": ok, "rcs": rcs, "loaded": loaded, "left_servers": sorted(left),
        "night_s": round(ran["s"], 1) if ran else None,
        "refused_s": round(other["s"], 1) if other and other["rc"] == 75 else None,
        "other_stderr": (other or {}).get("stderr", "").strip()[:200],
        "ran_stderr": (ran or results[0])["stderr"].strip()[-300:],
    }  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=10)
    ap.add_argument("--burners", type=int, default=os.cpu_count() or 2, help="CPU burners (default: one per core)")
    ap.add_argument("--ephemeral", action="store_true", help="the nights start a temporary Prefect API")
    args = ap.parse_args()

    sys.path.insert(0, str(REPO))
    from flows.demo_clinic import make_demo_clinic

    clinic = WORK / "clinic"
    if not (clinic / "demo_manifest.json").is_file():
        make_demo_clinic(clinic, n_patients=2, n_weeks=1, seed=3)
    manifest = json.loads((clinic / "demo_manifest.json").read_text())
    n_good = sum(1 for e in manifest["sessions"] if not e["bad"])
    rows = []
    for k in range(1, args.tries + 1):
        r = one_try(k, clinic, n_good, burners=args.burners, ephemeral=args.ephemeral)
        rows.append(r)
        print(json.dumps(r), flush=True)
    n_ok = sum(r["ok"] for r in rows)
    mode = "temporary Prefect API (VTRAINER_EPHEMERAL_API=true)" if args.ephemeral else "Dask alone (the default)"
    lines = [
        f"# Two nights started together, {args.burners} CPU burner(s), {mode}",
        "",
        f"`python benchmarks/concurrent_nights.py --tries {args.tries}" + (" --ephemeral" if args.ephemeral else "") + "`"
        f" on {os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}: **{n_ok} of {len(rows)} tries ended correctly** "
        f"(one night loads all {n_good} good sessions and exits 0, the other exits 75 at once; no Prefect server left).",
        "",
        "| try | ok | exit statuses | sessions loaded | night (s) | second night refused after (s) | servers left |",
        "|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['try']} | {'yes' if r['ok'] else 'NO'} | {r['rcs']} | {r['loaded']} | {r['night_s']} | "
                     f"{r['refused_s']} | {len(r['left_servers'])} |")  # fmt: skip
    if rows and rows[0]["other_stderr"]:
        lines += ["", f"The refused night's message: `{rows[0]['other_stderr']}`"]
    out = REPO / "benchmarks" / "results" / f"concurrent_nights{'-ephemeral' if args.ephemeral else ''}.md"
    out.write_text("\n".join(lines) + "\n")
    print(f"{n_ok}/{len(rows)} correct; wrote {out}")
    return 0 if n_ok == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
