"""Every table and view of a warehouse as sorted DataFrames: the one snapshot every idempotence
test compares (a second night changes nothing, a killed night rerun equals a clean one).

The tables and views come from the warehouse itself (``information_schema``), checked to hold
every table of :data:`schemas.warehouse.WAREHOUSE_TABLES`, so a table added to the schema is in
every snapshot without touching a test. The warehouse is opened as any DuckDB client opens it
(``duckdb.connect(path, read_only=True)``, nothing set first).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from schemas.warehouse import WAREHOUSE_TABLES

__all__ = ["TIMESTAMPS", "assert_same", "relations", "snapshot"]

#: the columns that hold when something happened: left out by ``snapshot(timestamps=False)``
TIMESTAMPS = frozenset({"ingested_at", "decided_at", "seen_at", "failed_at", "noted_at"})


def relations(con) -> dict[str, str]:
    """``{name: "BASE TABLE" or "VIEW"}`` of every table and view of the warehouse."""
    rows = con.execute(
        "SELECT table_name, table_type FROM information_schema.tables WHERE table_schema = 'main' ORDER BY 1"
    ).fetchall()
    found = dict(rows)
    missing = sorted(set(WAREHOUSE_TABLES) - set(found))
    assert not missing, f"the warehouse lacks the tables {missing} of schemas.warehouse"
    return found


def snapshot(warehouse: Path, *, timestamps: bool = True, replace: dict[str, str] | None = None) -> dict:
    """Every table and view as a DataFrame sorted on all its columns (without the
    :data:`TIMESTAMPS` columns when ``timestamps`` is false; with each ``old -> new`` of
    ``replace`` applied to every text value)."""
    import duckdb

    con = duckdb.connect(str(warehouse), read_only=True)
    try:
        out = {}
        for name in relations(con):
            cols = [r[0] for r in con.execute(f'DESCRIBE "{name}"').fetchall()]
            keep = [c for c in cols if timestamps or c not in TIMESTAMPS]
            select = ", ".join(f'"{c}"' for c in keep)
            df = con.execute(f'SELECT {select} FROM "{name}"').df()
            for c in df.columns:  # list columns (a routine's prescribed exercises) as tuples: sortable, comparable
                if df[c].dtype == object and df[c].map(lambda v: isinstance(v, (list, np.ndarray))).any():
                    df[c] = df[c].map(lambda v: tuple(v) if isinstance(v, (list, np.ndarray)) else v)
            for old, new in (replace or {}).items():
                for c in df.columns:
                    if df[c].dtype == object:
                        df[c] = df[c].map(lambda v, o=old, n=new: v.replace(o, n) if isinstance(v, str) else v)
            key = [c for c in df.columns if c not in TIMESTAMPS] or list(df.columns)
            out[name] = df.sort_values(key, kind="mergesort").reset_index(drop=True) if len(df) else df
        return out
    finally:
        con.close()


def assert_same(a: dict, b: dict) -> None:
    """Two snapshots hold the same relations with equal rows (dtypes included)."""
    assert a.keys() == b.keys(), (sorted(set(a) ^ set(b)))
    for name in a:
        pd.testing.assert_frame_equal(a[name], b[name], check_dtype=True, obj=name)
