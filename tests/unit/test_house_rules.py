"""The house rule as a check: pure numerics in pipeline/ never import prefect, dask,
distributed or duckdb (flows/ is the only place that knows prefect and dask; warehouse/ the
only place that knows duckdb)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = ("prefect", "dask", "distributed", "duckdb")

# run in a fresh interpreter: this test process has imported half the project already
_PROBE = f"""
import importlib, json, pkgutil, sys

import pipeline

names = sorted(m.name for m in pkgutil.walk_packages(pipeline.__path__, "pipeline."))
for name in names:
    importlib.import_module(name)
bad = sorted(m for m in sys.modules if m.split(".")[0] in {FORBIDDEN!r})
print(json.dumps({{"modules": names, "forbidden": bad}}))
"""


def test_pipeline_imports_no_orchestration_or_warehouse_package():
    p = subprocess.run([sys.executable, "-c", _PROBE], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert "pipeline.bvh" in got["modules"] and "pipeline.lake" in got["modules"]  # the walk found them
    assert got["forbidden"] == [], f"importing pipeline pulls in {got['forbidden']}"
