"""Shared fixtures: the real BVH set in ../shared (skipped with a reason when absent) and a seeded RNG."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest

# Tests run in parallel (pytest-xdist, `make test`): each worker process gets its own Prefect home,
# so the ephemeral API's SQLite database is never shared between workers (it locks). Set before
# any test module imports Prefect, which reads its settings then.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["PREFECT_HOME"] = tempfile.mkdtemp(prefix=f"vtrainer-prefect-{os.environ['PYTEST_XDIST_WORKER']}-")
    for _k in [k for k in os.environ if k.startswith("PREFECT_API_")]:
        del os.environ[_k]
    # one test process per core, as one night worker per core: each runs numba on one thread
    # (the kernels' serial twins, those a night's worker compiles, not a second, threaded set;
    # a test that threads asks for it with numba_threads)
    import numba

    numba.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
SHARED_BVH = REPO.parent / "shared" / "data" / "bvh"
NO_SHARED = f"real BVH set not found at {SHARED_BVH} (../shared is not part of a fresh clone)"
SHARED_BANDAI = REPO.parent / "shared" / "data" / "bandai-bench"


def manifest_rows() -> list[dict]:
    """Rows of ../shared/data/bvh/MANIFEST.md: path, frames, frame_time, joints."""
    manifest = SHARED_BVH / "MANIFEST.md"
    if not manifest.is_file():
        return []
    rows = []
    for line in manifest.read_text().splitlines():
        m = re.match(r"^\| `([^`]+\.bvh)` \|", line)
        if not m:
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows.append(
            {"path": m.group(1), "frames": int(cells[4]), "frame_time": float(cells[5]), "joints": int(cells[6])}
        )
    return rows


def real_file(rel: str) -> Path:
    """Path of a real take, skipping the test with a clear reason when ../shared is absent."""
    p = SHARED_BVH / rel
    if not p.is_file():
        pytest.skip(NO_SHARED if not SHARED_BVH.is_dir() else f"{rel} missing from {SHARED_BVH}")
    return p


def bandai_file(rel: str) -> Path:
    """Path of a take of the Bandai recognition benchmark, skipping the test when it is absent."""
    p = SHARED_BANDAI / rel
    if not p.is_file():
        pytest.skip(f"Bandai benchmark take {rel} not found under {SHARED_BANDAI} (../shared is not part of a fresh clone)")
    return p


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture
def shared_bvh() -> Path:
    if not SHARED_BVH.is_dir():
        pytest.skip(NO_SHARED)
    return SHARED_BVH


@pytest.fixture(scope="session")
def prefect_template_db(tmp_path_factory):
    """The migrated empty Prefect database of this test run (see tests/prefect_api.py), in the
    folder every xdist worker's temporary folder is made under."""
    from tests.prefect_api import migrated_database

    base = tmp_path_factory.getbasetemp()
    return migrated_database(base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base)


@pytest.fixture(scope="session")
def prefect_test_server(tmp_path_factory, prefect_template_db):
    """One Prefect API server for this test process (see tests/prefect_api.py); enter
    ``tests.prefect_api.prefect_api(server)`` to run nights against it."""
    from tests.prefect_api import start_server

    server = start_server(tmp_path_factory.mktemp("prefect-api") / "prefect.db", prefect_template_db)
    try:
        yield server
    finally:
        server.stop()
