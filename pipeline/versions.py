"""What a stored result is tied to: the analysis code's version and the analysis version.

Public API
----------
- :func:`analysis_version` : ``<library content hash>-<config digest>-<code version>``, the
  version every stored result carries.
- :func:`code_version` : 8 hex digits of the analysis code now installed (:func:`code_digest`).
- :func:`code_digest` : the same for a source tree: the syntax trees of exactly the modules the
  analysis runs (:func:`analysis_modules`).
- :func:`analysis_modules` : :data:`ANALYSIS_ENTRY` and every module of :data:`PACKAGES` it
  imports, transitively, as relative file paths.
- :func:`source_digest` : sha256 over the syntax trees of some modules, docstrings and comments
  left out (cached between processes).
- :func:`bytes_digest` : sha256 over files' raw bytes (what the clinic site's pages are drawn by).

The rule
--------
The analysis is :func:`pipeline.analysis.analyse_session`: tables in, tables out, no file read.
Its code is the module that holds it and every module of ``pipeline`` or ``schemas`` that it
names in an ``import`` statement (at any depth, functions included), found in their syntax
trees, and so on: nothing is listed by hand. A change to one of them (a kernel, a rule, a
threshold's default, a result table's schema) moves the version and re-analyses the history;
a change anywhere else (the clinic site, the reports, the demo generators, the BVH parser and
writer, file and lake helpers, the night's orchestration) does not: none of them can change a
stored result. This module itself computes the version and is left out. Docstrings and comments
never count, so documentation edits re-analyse nothing. There is no release number in it: a
release that leaves the analysis alone leaves every stored result current.

A change made only for speed, shown to give every result bit for bit as before, keeps the
version it had: :data:`SAME_RESULTS` maps its digest to the earlier one (each entry says what
changed and how it was shown). Any later change to the analysis code makes a digest the table
does not hold, and re-analyses as always.
"""

from __future__ import annotations

import ast
import hashlib
import json
import time
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

__all__ = [
    "ANALYSIS_ENTRY",
    "PACKAGES",
    "SAME_RESULTS",
    "analysis_modules",
    "analysis_version",
    "bytes_digest",
    "code_digest",
    "code_version",
    "source_digest",
]

#: the module of the analysis: the root of the import closure :func:`analysis_modules` follows
ANALYSIS_ENTRY = "pipeline.analysis"
#: the project's packages whose modules can be part of the analysis (imports of anything else,
#: numpy or scipy, are the environment's)
PACKAGES = ("pipeline", "schemas")

#: code digest -> the earlier digest whose results it gives bit for bit (speed-only changes)
SAME_RESULTS: dict[str, str] = {
    # signature's joint reversals: rotation vectors by pipeline.rotations.quat_rotvec instead of
    # scipy's Rotation.as_rotvec (bit-identical to it: tests/unit/test_rotations.py; every
    # table of 34 sessions, 14 composed routines and 20 demo sessions, identical); 15% less
    # analysis CPU on the demo clinic
    "fa1f3afb": "974b1819",
    # quat_relative and quat_angle compiled (numba, quat_multiply's expressions in its order:
    # bit-identical to the NumPy formula, tests/unit/test_rotations.py), body_frame smoothing only
    # the joints it uses, paired percentiles from one partition: every table of the same 34
    # sessions identical; 15-20% less analysis CPU on demo sessions
    "aa364295": "974b1819",
    # serial twins of the top-level parallel kernels (evidence, quaternion distance, its band),
    # called where a thread runs numba on one thread (a night's worker): prange as range, the
    # same arithmetic (bit for bit against the parallel kernels: tests/unit/test_threads.py;
    # every table of the same 34 sessions identical with NUMBA_NUM_THREADS=1); a fresh worker
    # compiles the analysis in 25 s instead of 31-35
    "00fffa34": "974b1819",
    # serial twins of the per-step filter and Viterbi kernels (their calls to parallel kernels
    # replaced by serial twins), called where a decode does not thread its steps: bit for bit
    # against the threaded decode (tests/unit/test_threads.py), every table of the same 34
    # sessions identical with NUMBA_NUM_THREADS=1; a fresh one-thread process compiles the
    # analysis in 22 s instead of 26-28
    "3e28dc35": "974b1819",
    # the review: threaded() finds each kernel's serial twin (pipeline.threads) instead of each
    # call naming the pair; the same kernels called (tests/unit/test_threads.py), every table
    # of the same 34 sessions identical with NUMBA_NUM_THREADS=1
    "19f479bd": "974b1819",
}

#: per-module (tree digest, imports) kept between processes, beside Python's bytecode cache
_DIGEST_CACHE = Path("pipeline") / "__pycache__" / "vtrainer-source-digests.json"
#: a module modified less than this long ago is parsed every time (as git's racy entries)
_RACY_NS = 2_000_000_000


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
                    and isinstance(body[0].value.value, str):  # fmt: skip
                node.body = body[1:] or [ast.Pass()]
    return tree


def _module_name(rel: str) -> str:
    """``pipeline/report/__init__.py`` -> ``pipeline.report``; ``pipeline/hmm.py`` -> ``pipeline.hmm``."""
    parts = rel.removesuffix(".py").split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.AST, module: str, is_package: bool) -> list[str]:
    """Every name an import statement of ``module`` could load as a module: ``import a.b``,
    ``from a import b`` (``a`` and, if it is a module, ``a.b``), relative imports resolved."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join([*base, *([node.module] if node.module else [])])
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names if a.name != "*")
    return sorted(out)


def _parse(f: Path, rel: str) -> tuple[str, list[str]]:
    """(sha256 of the syntax tree without docstrings, the modules its imports name)."""
    tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
    imports = _imports(tree, _module_name(rel), f.name == "__init__.py")
    digest = hashlib.sha256(ast.dump(_strip_docstrings(tree), annotate_fields=False).encode()).hexdigest()
    return digest, imports


class _Trees:
    """Each module's (digest, imports), parsed once and kept in :data:`_DIGEST_CACHE` under its
    size and modification time; a cache that cannot be read or written is ignored."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.file = self.root / _DIGEST_CACHE
        try:
            cache = json.loads(self.file.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            cache = {}
        self.cache = cache if isinstance(cache, dict) else {}
        self.fresh: dict[str, list | None] = {}
        self.now_ns = time.time_ns()

    def get(self, rel: str) -> tuple[str, list[str]]:
        st = (self.root / rel).stat()
        stamp = [st.st_size, st.st_mtime_ns]
        hit = self.cache.get(rel)
        if isinstance(hit, list) and len(hit) == 4 and hit[:2] == stamp:
            digest, imports = hit[2], hit[3]
        else:
            digest, imports = _parse(self.root / rel, rel)
        # a file changed this very moment is not kept (a second edit in the same clock tick
        # would keep its size and time): None drops its entry
        self.fresh[rel] = [*stamp, digest, imports] if self.now_ns - st.st_mtime_ns > _RACY_NS else None
        return digest, imports

    def save(self) -> None:
        merged = {**self.cache, **self.fresh}
        merged = {k: v for k, v in merged.items() if v is not None and (k in self.fresh or (self.root / k).is_file())}
        if merged != self.cache:
            try:
                from pipeline.files import write_bytes_atomic

                write_bytes_atomic(self.file, json.dumps(merged, sort_keys=True).encode())
            except OSError:
                pass  # a read-only install: parsed in full each time


def _module_file(root: Path, name: str) -> str | None:
    """The file of module ``name`` under ``root`` (relative, ``/``-separated), or None when
    ``name`` is no module there (``from pipeline.x import f`` names a function too)."""
    base = root.joinpath(*name.split("."))
    if (base / "__init__.py").is_file():
        return (base / "__init__.py").relative_to(root).as_posix()
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py").relative_to(root).as_posix()
    return None


def _closure(trees: _Trees, entry: str) -> list[str]:
    seen: dict[str, str] = {}
    todo = [entry]
    while todo:
        name = todo.pop()
        if name in seen or name.split(".")[0] not in PACKAGES or name == __name__:
            continue
        rel = _module_file(trees.root, name)
        if rel is None:
            continue
        seen[name] = rel
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # its packages run first
        todo.extend(trees.get(rel)[1])
    return sorted(seen.values())


def analysis_modules(root: str | Path, *, entry: str = ANALYSIS_ENTRY) -> list[str]:
    """The files (relative to ``root``, ``/``-separated, sorted) of ``entry`` and every module
    of :data:`PACKAGES` it imports, transitively: the code :func:`code_digest` covers."""
    trees = _Trees(Path(root))
    try:
        return _closure(trees, entry)
    finally:
        trees.save()


def source_digest(root: str | Path, files: Iterable[str]) -> str:
    """sha256 (hex) over the syntax trees of ``files`` (relative to ``root``), in path order,
    with docstrings and comments left out.

    Parsing a module takes a few milliseconds, paid by the night and each of its workers: each
    module's digest is kept in ``root/pipeline/__pycache__/vtrainer-source-digests.json`` under
    its size and modification time (nanoseconds) and parsed again only when either changes.
    """
    trees = _Trees(Path(root))
    try:
        return _digest(trees, files)
    finally:
        trees.save()


def _digest(trees: _Trees, files: Iterable[str]) -> str:
    h = hashlib.sha256()
    for rel in sorted(files):
        h.update(rel.encode() + b"\0" + trees.get(rel)[0].encode() + b"\0")
    return h.hexdigest()


def code_digest(root: str | Path, *, entry: str = ANALYSIS_ENTRY) -> str:
    """8 hex digits over :func:`source_digest` of :func:`analysis_modules` of the source tree
    at ``root`` (the folder holding ``pipeline/`` and ``schemas/``); a digest of
    :data:`SAME_RESULTS` is given as the one whose results it reproduces."""
    trees = _Trees(Path(root))
    try:
        digest = _digest(trees, _closure(trees, entry))[:8]
    finally:
        trees.save()
    return SAME_RESULTS.get(digest, digest)


@lru_cache(maxsize=1)
def code_version() -> str:
    """8 hex digits that change exactly when the analysis code does: :func:`code_digest` of the
    installed ``pipeline`` and ``schemas`` (see the rule in this module's docstring)."""
    import pipeline

    return code_digest(Path(pipeline.__file__).resolve().parent.parent)


def analysis_version(library_version: str, config) -> str:
    """``<library content hash>-<config digest>-<code version>``: what every result row carries.

    Two analyses with the same version were made from the same template files and sidecars,
    with the same settings (``config``: a :class:`~pipeline.config.AnalysisConfig`), by the
    same analysis code.
    """
    return f"{library_version}-{config.digest()}-{code_version()}"


def bytes_digest(files: Iterable[str | Path], *, root: str | Path | None = None) -> str:
    """sha256 (hex) over the raw bytes of ``files`` (each named relative to ``root`` when
    given), in the order given: what a page drawn by that code depends on, comments included."""
    h = hashlib.sha256()
    for f in files:
        p = Path(f)
        name = p.relative_to(root).as_posix() if root is not None else p.name
        data = p.read_bytes()
        h.update(f"{name}\0{len(data)}\0".encode() + data)
    return h.hexdigest()
