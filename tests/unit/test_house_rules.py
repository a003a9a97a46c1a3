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


# ------------------------------------------------------------------------------ the house's size

#: the longest a module of the project's packages may be, lines (issue 22: split by concern)
MAX_LINES = 800


def test_no_module_is_over_the_size_a_reader_holds():
    long = {}
    for pkg in ("pipeline", "flows", "warehouse", "schemas"):
        for f in sorted((REPO / pkg).rglob("*.py")):
            n = len(f.read_text(encoding="utf-8").splitlines())
            if n > MAX_LINES:
                long[str(f.relative_to(REPO))] = n
    assert long == {}, f"modules over {MAX_LINES} lines: {long}"


# ------------------------------------------------------------------------------ the night's lock


def _calls_in(node) -> list[str]:
    import ast

    out = []
    for sub in ast.walk(node):
        if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Attribute) and isinstance(sub.func.value, ast.Name):
            out.append(f"{sub.func.value.id}.{sub.func.attr}")
    return out


def test_every_step_of_the_night_runs_under_its_lock():
    """Every ``steps.<step>(...)`` of :func:`flows.night.night` sits inside its ``with
    night_lock(...)`` block (the reports and the site came after it: issue 21)."""
    import ast

    tree = ast.parse((REPO / "flows" / "night" / "__init__.py").read_text(encoding="utf-8"))
    night = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "night")
    locked = [w for w in ast.walk(night) if isinstance(w, ast.With)
              and any(isinstance(i.context_expr, ast.Call) and getattr(i.context_expr.func, "id", "") == "night_lock"
                      for i in w.items)]  # fmt: skip
    assert len(locked) == 1
    inside = [c for c in _calls_in(locked[0]) if c.startswith("steps.")]
    everywhere = [c for c in _calls_in(night) if c.startswith("steps.")]
    from flows.night import steps

    step_names = {f"steps.{name}" for name in ("plan", "ingest", "analyse", "analyse_backlog", "load", "reports", "site")}
    assert step_names <= set(everywhere) and all(hasattr(steps, c.split(".")[1]) for c in step_names)
    assert sorted(inside) == sorted(everywhere), f"steps outside the lock: {sorted(set(everywhere) - set(inside))}"


# ------------------------------------------------------------------------------ the errors


def test_the_errors_module_names_every_error_of_the_project():
    import importlib
    import pkgutil
    import re

    import pipeline.errors

    for pkg in ("pipeline", "flows", "warehouse"):
        root = importlib.import_module(pkg)
        for m in pkgutil.walk_packages(root.__path__, f"{pkg}."):
            if m.name != "flows.__main__":
                importlib.import_module(m.name)

    def subclasses(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from subclasses(sub)

    ours = {f"{c.__module__}.{c.__qualname__}" for c in subclasses(pipeline.errors.PipelineError)
            if c.__module__.split(".")[0] in ("pipeline", "flows", "warehouse")}  # fmt: skip
    ours.add("pipeline.errors.PipelineError")
    listed = set(re.findall(r"^``([\w.]+)``", pipeline.errors.__doc__, flags=re.MULTILINE))
    # a package re-exports its error: the class's own module is the one named
    assert {n.replace("flows.night.summary.", "flows.night.") for n in ours} == listed
