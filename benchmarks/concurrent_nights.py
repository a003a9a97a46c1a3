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


def _prefect_servers(home: Path) -> set[int]:
    """Temporary Prefect API servers of these nights (their PREFECT_HOME), not other users'."""
    out = set()
    mark = f"PREFECT_HOME={home}".encode()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if b"prefect.server.api.server:create_app" in (d / "cmdline").read_bytes() \
                        and mark in (d / "environ").read_bytes().split(b"\0"):  # fmt: skip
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
    home = WORK / "prefect-home"
    before = _prefect_servers(home)
    burn = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burners)]
    try:
        time.sleep(1.0)
        env = _env(home, ephemeral)
        logs = [(open(out / f"night{i}.out", "w+"), open(out / f"night{i}.err", "w+")) for i in range(2)]
        t0 = time.monotonic()
        nights = [subprocess.Popen(cmd, cwd=out, env=env, stdout=o, stderr=e) for o, e in logs]
        ended: dict[int, float] = {}
        while len(ended) < 2 and time.monotonic() - t0 < 1800:
            for i, p in enumerate(nights):
                if i not in ended and p.poll() is not None:
                    ended[i] = time.monotonic() - t0
            time.sleep(0.1)
        results = []
        for i, (p, (o, e)) in enumerate(zip(nights, logs, strict=True)):
            if p.poll() is None:
                p.kill()
                p.wait()
            o.seek(0)
            e.seek(0)
            results.append({"rc": p.returncode, "stdout": o.read(), "stderr": e.read(), "s": ended.get(i, float("nan"))})
            o.close()
            e.close()
    finally:
        for b in burn:
            b.kill()
            b.wait()
    time.sleep(2.0)
    left = _prefect_servers(home) - before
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
        "other_stderr": ((other or {}).get("stderr", "").strip().splitlines() or [""])[0],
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
