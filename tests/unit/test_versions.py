"""What a stored result is tied to (pipeline.versions): the analysis code's digest over exactly
the modules the analysis imports, and the analysis version."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from pipeline.config import AnalysisConfig, CompareConfig
from pipeline.versions import (
    analysis_modules,
    analysis_version,
    bytes_digest,
    code_digest,
    code_version,
    source_digest,
)

REPO = Path(__file__).resolve().parents[2]
CACHE = Path("pipeline") / "__pycache__" / "vtrainer-source-digests.json"


@pytest.fixture
def tree(tmp_path) -> Path:
    """A copy of the project's pipeline and schemas packages, free to edit."""
    root = tmp_path / "src"
    for pkg in ("pipeline", "schemas"):
        shutil.copytree(REPO / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (path, old)
    path.write_text(text.replace(old, new, 1))


def test_the_analysis_is_its_imports(tree):
    mods = analysis_modules(tree)
    # the analysis, its kernels, its rules, its settings and the schemas of what it stores
    for m in ("pipeline/analysis.py", "pipeline/hmm.py", "pipeline/_hmm_kernels.py", "pipeline/align.py",
              "pipeline/recognize.py", "pipeline/repetitions.py", "pipeline/deviations.py", "pipeline/feedback.py",
              "pipeline/config.py", "pipeline/library.py", "pipeline/motion.py", "pipeline/__init__.py",
              "schemas/lake.py", "schemas/__init__.py"):  # fmt: skip
        assert m in mods, m
    # and nothing that cannot change a result: pages, reports, demo data, files, lake, parser
    for m in ("pipeline/site/pages.py", "pipeline/report/session.py", "pipeline/synth.py", "pipeline/files.py",
              "pipeline/lake.py", "pipeline/storage.py", "pipeline/bvh.py", "pipeline/templates.py",
              "pipeline/versions.py", "pipeline/inbox_index.py", "schemas/warehouse.py"):  # fmt: skip
        assert m not in mods, m


@pytest.mark.parametrize(
    ("path", "old", "new"),
    [
        ("pipeline/site/pages.py", "def ", "def _added_helper():\n    return 1\n\n\ndef "),
        ("pipeline/report/session.py", "def ", "def _added_helper():\n    return 2\n\n\ndef "),
        ("pipeline/synth.py", "def ", "def _added_helper():\n    return 3\n\n\ndef "),
        ("pipeline/files.py", "def ", "def _added_helper():\n    return 4\n\n\ndef "),
        ("pipeline/bvh.py", "def ", "def _added_helper():\n    return 5\n\n\ndef "),
        ("pipeline/hmm.py", '"""', '"""Another docstring.\n\n'),  # documentation only
    ],
)
def test_code_outside_the_analysis_leaves_the_version(tree, path, old, new):
    before = code_digest(tree)
    _edit(tree / path, old, new)
    assert code_digest(tree) == before


@pytest.mark.parametrize(
    ("path", "old", "new"),
    [
        ("pipeline/_hmm_kernels.py", "def ", "def _added_kernel():\n    return 1\n\n\ndef "),  # a kernel
        ("pipeline/repetitions.py", "def ", "def _added_rule():\n    return 2\n\n\ndef "),  # a rule
        ("pipeline/config.py", "threshold_deg: float = 10.0", "threshold_deg: float = 11.0"),  # a default
        ("schemas/lake.py", "def _schema(", "def _unused():\n    return 3\n\n\ndef _schema("),  # a table
    ],
)
def test_code_of_the_analysis_moves_the_version(tree, path, old, new):
    before = code_digest(tree)
    _edit(tree / path, old, new)
    assert code_digest(tree) != before


def test_a_module_the_analysis_starts_to_import_joins_it(tree):
    before = code_digest(tree)
    assert "pipeline/warps.py" not in analysis_modules(tree)
    _edit(tree / "pipeline/repetitions.py", "from __future__ import annotations\n",
          "from __future__ import annotations\n\nimport pipeline.warps  # noqa: F401\n")  # fmt: skip
    assert "pipeline/warps.py" in analysis_modules(tree) and code_digest(tree) != before


def test_a_speed_only_change_listed_in_same_results_keeps_the_version_and_no_other_does(tree, monkeypatch):
    """SAME_RESULTS maps a speed-only change's digest to the one whose results it gives; the
    next change to the analysis is not in the table and moves the version again."""
    import pipeline.versions as versions

    monkeypatch.setattr(versions, "SAME_RESULTS", {})
    before = code_digest(tree)
    _edit(tree / "pipeline/repetitions.py", "def ", "def _faster():\n    return 1\n\n\ndef ")
    faster = code_digest(tree)
    assert faster != before
    monkeypatch.setattr(versions, "SAME_RESULTS", {faster: before})
    assert code_digest(tree) == before
    _edit(tree / "pipeline/repetitions.py", "def _faster():", "def _faster_still():")
    assert code_digest(tree) not in (before, faster)


def test_same_results_maps_to_digests_not_themselves_mapped():
    """Each entry names a digest some released code had, never another entry (no chains: a
    later speed-only change maps straight to the results it keeps)."""
    from pipeline.versions import SAME_RESULTS

    assert all(len(k) == len(v) == 8 and v not in SAME_RESULTS and k != v for k, v in SAME_RESULTS.items())


def test_code_version_is_the_installed_tree():
    assert code_version() == code_digest(REPO) and len(code_version()) == 8


def test_source_digest_ignores_docs_but_not_code(tmp_path):
    root = tmp_path / "src"
    (root / "pipeline").mkdir(parents=True)
    mod = root / "pipeline" / "m.py"
    mod.write_text('"""Module doc."""\n\ndef f(x):\n    """Doc."""\n    return x + 1  # a comment\n')
    d0 = source_digest(root, ["pipeline/m.py"])
    mod.write_text('"""Other words."""\n\n\ndef f(x):\n    """More doc."""\n    # a new comment\n    return x + 1\n')
    assert source_digest(root, ["pipeline/m.py"]) == d0
    mod.write_text('"""Module doc."""\n\ndef f(x):\n    return x + 2\n')
    assert source_digest(root, ["pipeline/m.py"]) != d0


def test_source_digest_cache_gives_the_full_digest_and_follows_edits(tmp_path, monkeypatch):
    import pipeline.versions as versions

    root = tmp_path / "src"
    (root / "pipeline" / "sub").mkdir(parents=True)
    mod = root / "pipeline" / "m.py"
    mod.write_text("def f(x):\n    return x + 1\n")
    (root / "pipeline" / "sub" / "n.py").write_text("Y = [1, 2]\n")
    files = ["pipeline/m.py", "pipeline/sub/n.py"]
    old = 1_000_000_000_000_000_000  # 2001: long past, so the entries are cached
    for f in files:
        os.utime(root / f, ns=(old, old))
    full = source_digest(root, files)
    assert sorted(json.loads((root / CACHE).read_text())) == files
    parsed = []
    real = versions._parse
    monkeypatch.setattr(versions, "_parse", lambda f, rel: parsed.append(rel) or real(f, rel))
    assert source_digest(root, files) == full and parsed == []  # every module from the cache
    mod.write_text("def f(x):\n    return x + 2\n")  # same size, new code
    os.utime(mod, ns=(old + 1, old + 1))
    changed = source_digest(root, files)
    assert changed != full and parsed == ["pipeline/m.py"]
    (root / CACHE).write_text("not json")
    monkeypatch.setattr(versions, "_parse", real)
    assert source_digest(root, files) == changed  # a broken cache is rebuilt
    # a module modified just now is parsed each time, never cached (a second edit in the same
    # clock tick would keep the same size and time)
    mod.write_text("def f(x):\n    return x + 3\n")
    d = source_digest(root, files)
    assert "pipeline/m.py" not in json.loads((root / CACHE).read_text())
    mod.write_text("def f(x):\n    return x + 4\n")
    assert source_digest(root, files) != d


def test_analysis_version_is_library_config_and_code():
    cfg = AnalysisConfig(compare=CompareConfig(threshold_deg=11.0))
    v = analysis_version("0123456789ab", cfg)
    assert v == f"0123456789ab-{cfg.digest()}-{code_version()}"
    assert v != analysis_version("0123456789ab", AnalysisConfig())


def test_bytes_digest_counts_every_byte_and_name(tmp_path):
    a, b = tmp_path / "a.css", tmp_path / "b.js"
    a.write_text("x { }")
    b.write_text("// comment")
    d = bytes_digest([a, b], root=tmp_path)
    b.write_text("// other comment")
    assert bytes_digest([a, b], root=tmp_path) != d
    assert bytes_digest([b, a], root=tmp_path) != bytes_digest([a, b], root=tmp_path)
