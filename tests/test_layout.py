"""The project's architecture, held to its rules by reading every import of its code.

The rules (README, "Layout of the code"):

* ``closures`` (the physics) imports nothing from ``pipeline`` or ``synthetic``;
* ``synthetic`` (the renderers) imports nothing from ``pipeline``;
* the stages (every ``pipeline`` package but ``cli`` and ``report``) never import the CLI, the
  report or ``synthetic``; only the CLI imports ``synthetic``;
* the benchmarks (``pipeline.cli.bench``) are imported by the ``bench`` command alone;
* no import circles between the project's modules, and no two modules of one name;
* no file of the project names a path outside it.

Every ``import`` statement counts, at module level or inside a function: a deferred import is still
a dependency.  Importing ``a.b.c`` is an edge to ``a.b.c`` only (not to the packages above it,
whose ``__init__`` Python runs first but which the importer does not use).
"""
from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "closures", "synthetic")
STAGE_EXCEPTIONS = ("pipeline.cli", "pipeline.report")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py") if "__pycache__" not in p.parts]
    return {module_name(p): p for p in files}


MODULES = project_modules()


def imports_of(name: str, path: Path) -> set[str]:
    """The project modules that module ``name`` imports (absolute names)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # ``from pkg import sub`` imports the submodule ``pkg.sub`` when there is one
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:
                target = target.rpartition(".")[0]
            if target and target.split(".")[0] in PACKAGES and target != name:
                found.add(target)
    return found


GRAPH = {name: imports_of(name, path) for name, path in MODULES.items()}


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def offenders(importer_ok, imported_bad) -> list[str]:
    return sorted(f"{a} -> {b}" for a, deps in GRAPH.items() if importer_ok(a)
                  for b in deps if imported_bad(b))


def test_the_layout_is_read():
    # the rules below are only as good as the graph: it must see the packages and their imports
    assert {"pipeline.frames", "pipeline.slice", "pipeline.drum", "pipeline.store", "pipeline.run",
            "pipeline.config", "pipeline.report", "pipeline.cli"} <= set(MODULES)
    assert "pipeline.slice.slice_stage" in GRAPH["pipeline.run.scene_runner"]


def test_closures_import_nothing_from_pipeline_or_synthetic():
    assert offenders(lambda a: within(a, "closures"),
                     lambda b: within(b, "pipeline") or within(b, "synthetic")) == []


def test_synthetic_imports_nothing_from_pipeline():
    assert offenders(lambda a: within(a, "synthetic"), lambda b: within(b, "pipeline")) == []


def test_stages_never_import_the_cli_the_report_or_synthetic():
    def stage(a: str) -> bool:
        return within(a, "pipeline") and not any(within(a, p) for p in STAGE_EXCEPTIONS)

    assert offenders(stage, lambda b: any(within(b, p) for p in (*STAGE_EXCEPTIONS, "synthetic"))) == []


def test_only_the_cli_imports_synthetic():
    assert offenders(lambda a: not within(a, "synthetic") and not within(a, "pipeline.cli"),
                     lambda b: within(b, "synthetic")) == []


def test_only_the_bench_command_imports_the_benchmarks():
    assert offenders(lambda a: not within(a, "pipeline.cli.bench") and a != "pipeline.cli.bench_command",
                     lambda b: within(b, "pipeline.cli.bench")) == []


def test_no_import_circles():
    # Tarjan's strongly connected components: every component of more than one module is a circle
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert circles == []


def test_no_two_modules_share_a_name():
    seen: dict[str, list[str]] = {}
    for name, path in MODULES.items():
        if path.name != "__main__.py":
            seen.setdefault(name.rpartition(".")[2], []).append(name)
    assert {leaf: names for leaf, names in seen.items() if len(names) > 1} == {}


# spelled in pieces so that this file does not match itself
OUTSIDE = [re.compile(p) for p in (r"\.\./" + "shared", r"/" + "work/", r"/" + "tmp/" + "[a-z_]",
                                   r"\b" + "issue" + r"s? #?\d+")]


def tracked_text_files() -> list[Path]:
    # the files git tracks (a clean clone's): a user's own outputs in the checkout are not the project's
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    keep = {".py", ".md", ".toml", ".txt", ".cfg", ".ini", ""}
    return [ROOT / f for f in out.stdout.split() if Path(f).suffix in keep and (ROOT / f).is_file()
            and not f.startswith(("tests/data/", ".ci/"))]


def test_no_file_names_a_path_outside_the_project():
    hits = []
    for path in tracked_text_files():
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            for pat in OUTSIDE:
                if pat.search(line):
                    hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()[:100]}")
    assert hits == []
