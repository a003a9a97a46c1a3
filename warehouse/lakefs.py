"""DuckDB's view of the lake: let a connection read the lake's files wherever they live.

Public API
----------
- :func:`register_lake` : register a non-local lake's fsspec filesystem on a DuckDB connection
  (``con.register_filesystem``), so ``read_parquet`` takes the lake's protocol-prefixed paths
  and reads them with the same filesystem (and credentials) as the writers. A local lake needs
  nothing: DuckDB reads plain paths.

This is the warehouse side of :class:`pipeline.storage.LakeFS`, which knows nothing of DuckDB.
"""

from __future__ import annotations

import os

from pipeline.storage import LakeFS

__all__ = ["register_lake"]


def register_lake(con, lake: str | os.PathLike | LakeFS) -> LakeFS:
    """Let DuckDB connection ``con`` read ``lake``'s URLs (a no-op for a local lake).

    Parameters
    ----------
    con : duckdb.DuckDBPyConnection
    lake : path, URL or LakeFS

    Returns
    -------
    LakeFS
        ``lake``, resolved.
    """
    lake = LakeFS.of(lake)
    if not lake.local:
        con.register_filesystem(lake.fs)
    return lake
