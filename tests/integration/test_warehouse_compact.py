"""Issue 13: full reloads leave the DuckDB file no bigger than a fresh load (within 10%).

A small demo warehouse (the fabricated lake of test_warehouse, nine sessions of about 2,000
frames) is loaded once, then fully reloaded three times (a new analysis version each time, as a
new template library or setting does) through the night's load task. Measured (2 cores, DuckDB
2.0.1): fresh load 3,420,160 bytes; without compaction the file alternates 6.57 MB / 3.42 MB and
is 6,565,888 bytes (1.92x) after three reloads; with the compaction it is 3,420,160 (1.00x).
"""

from __future__ import annotations

from pathlib import Path

import duckdb

import tests.integration.test_warehouse as tw

VERSIONS = ["2024.1", "2024.2", "2024.3", "2024.4"]


def _tables(path: Path) -> dict:
    con = duckdb.connect(str(path), read_only=True)
    try:
        names = con.execute("SELECT table_name, table_type FROM information_schema.tables ORDER BY 1").fetchall()
        counts = {t: con.execute(f'SELECT count(*) FROM "{t}"').fetchone()[0] for t, kind in names if kind == "BASE TABLE"}
        return {"names": names, "counts": counts}
    finally:
        con.close()


def test_three_full_reloads_leave_the_file_the_size_of_a_fresh_load(tmp_path):
    from flows.night.tasks import load_warehouse

    lake = tmp_path / "lake"
    specs = [dict(s, n_frames=2000 + 7 * i) for i, s in enumerate(tw._specs())]
    for s in specs:
        tw.write_session(lake, s)
        for v in VERSIONS:
            if s["analysed"]:
                tw.write_results(lake, s, v)
    ids = [s["session_id"] for s in specs]

    def load(path: Path, version: str) -> int:
        load_warehouse.fn(str(path), str(lake), ids, version, 0o640, 0o750)
        return path.stat().st_size

    fresh = tmp_path / "fresh" / "clinic.duckdb"
    fresh_size = load(fresh, VERSIONS[-1])
    wh = tmp_path / "wh" / "clinic.duckdb"
    sizes = [load(wh, v) for v in VERSIONS]
    assert sizes[-1] <= 1.10 * fresh_size, (fresh_size, sizes)
    assert _tables(wh) == _tables(fresh)
    assert oct(wh.stat().st_mode & 0o777) == "0o640"
    assert sorted(p.name for p in wh.parent.iterdir()) == ["clinic.duckdb"]  # no copy or log left
    # the compact copy's view still reads the links: one file per analysed session, the last version's
    from warehouse.query import run_sql

    got = run_sql(wh, "SELECT DISTINCT session_id, analysis_version FROM joint_deviations ORDER BY 1")
    want = sorted(s["session_id"] for s in specs if s["analysed"])
    assert list(got.session_id) == want and set(got.analysis_version) == {VERSIONS[-1]}
