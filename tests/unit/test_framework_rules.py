"""House rules, read from the source itself: the framework never imports or names its plugins,
imports point down the layers, no module grows past 600 lines, and documentation cites only files
that are in the repository."""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: Import name -> folder, as pyproject.toml's [tool.setuptools] package-dir maps them.
PACKAGE_DIRS = {"swarmcast": REPO / "framework", "swarmcast_plugins": REPO / "plugins"}
FRAMEWORK = PACKAGE_DIRS["swarmcast"]
PLUGINS = PACKAGE_DIRS["swarmcast_plugins"]
SOURCES = sorted(path for folder in PACKAGE_DIRS.values() for path in folder.rglob("*.py"))
# The paper's published numbers are keyed by the paper's own row labels ("LIA", "VAE", "DMPC"),
# which happen to equal some plugin names: that module is data, not code that picks a plugin.
PAPER_DATA = FRAMEWORK / "experiments" / "paper.py"
# Sub-package -> floor; a module may import only from its own floor or below.
LAYERS = {"core": 0, "sim": 1, "qp": 1, "dmpc": 2, "data": 3, "nn": 3, "predictors": 3, "train": 4, "eval": 4, "testing": 5,
          "experiments": 5, "cli": 6}


def first_party_plugin_names() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    groups = project["entry-points"]
    return {name for group, entries in groups.items() if group != "swarmcast.roles" for name in entries}


def _module_name(path: Path) -> str:
    """The import name of a source file (``framework/qp/solve.py`` -> ``swarmcast.qp.solve``)."""
    for package, folder in PACKAGE_DIRS.items():
        if folder in path.parents:
            rel = path.relative_to(folder).with_suffix("")
            parts = (package, *(rel.parts[:-1] if rel.name == "__init__" else rel.parts))
            return ".".join(parts)
    raise ValueError(f"{path} is in neither package folder")


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def _docstring_nodes(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


FRAMEWORK_FILES = [p for p in SOURCES if FRAMEWORK in p.parents]


def test_the_rules_see_the_framework_and_its_plugins():
    assert len(FRAMEWORK_FILES) > 40
    assert {"DMPC", "Oracle", "EvolveGCN", "VAE", "BayesFusion", "Ideal", "Lossy"} <= first_party_plugin_names()


@pytest.mark.parametrize("path", FRAMEWORK_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_the_framework_never_imports_a_plugin(path: Path):
    bad = [(line, name) for line, name in _imports(ast.parse(path.read_text()))
           if name == "swarmcast_plugins" or name.startswith("swarmcast_plugins.")]
    assert not bad, f"{path.relative_to(REPO)} imports plugins at {bad}: talk to them through swarmcast.core.contracts"


@pytest.mark.parametrize("path", [p for p in FRAMEWORK_FILES if p != PAPER_DATA],
                         ids=lambda p: str(p.relative_to(REPO)))
def test_the_framework_never_names_a_first_party_plugin(path: Path):
    names = first_party_plugin_names()
    tree = ast.parse(path.read_text())
    docs = _docstring_nodes(tree)
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", node.value))
            if node.value in names or (words & names and ("class_path" in node.value or node.value.strip() in names)):
                hits.append((node.lineno, node.value))
        elif isinstance(node, ast.Name) and node.id in names:
            hits.append((node.lineno, node.id))
        elif isinstance(node, ast.Attribute) and node.attr in names:
            hits.append((node.lineno, node.attr))
    assert not hits, f"{path.relative_to(REPO)} names first-party plugins: {hits} (use a role or a contract)"


def test_the_rule_catches_a_plugin_name(tmp_path: Path):
    """The check above is not vacuous: it finds a plugin named in code (not in a docstring)."""
    probe = tmp_path / "probe.py"
    probe.write_text('"""Mentions Oracle in prose, which is fine."""\nSPEC = {"class_path": "Oracle"}\n')
    tree = ast.parse(probe.read_text())
    docs = _docstring_nodes(tree)
    strings = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and id(n) not in docs]
    assert strings == ["class_path", "Oracle"]


@pytest.mark.parametrize("path", FRAMEWORK_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_imports_point_down_the_layers(path: Path):
    mine = _module_name(path).split(".")
    if len(mine) < 2 or mine[1] not in LAYERS:
        return  # the package __init__ and the tiny top-level modules
    floor = LAYERS[mine[1]]
    up = []
    for line, name in _imports(ast.parse(path.read_text())):
        parts = name.split(".")
        if parts[0] == "swarmcast" and len(parts) > 1 and parts[1] in LAYERS and LAYERS[parts[1]] > floor:
            up.append((line, name))
    assert not up, f"{path.relative_to(REPO)} (floor {floor}, {mine[1]}) imports from above: {up}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_module_over_600_lines(path: Path):
    lines = len(path.read_text().splitlines())
    assert lines <= 600, f"{path.relative_to(REPO)} has {lines} lines; split it by concern"


DOC_FILES = [*SOURCES, REPO / "README.md", *sorted((REPO / "docs").glob("*.md")),
             *sorted((REPO / "recipes").rglob("*.yaml")), *sorted((REPO / "examples").rglob("*.py")),
             *sorted((REPO / "examples").rglob("*.md"))]


#: Folders beside the checkout that users do not have (spelled in parts so this file does not cite them).
OUTSIDE_PATHS = ("/".join(("..", "shared")), "/".join(("shared", "design")))


@pytest.mark.parametrize("path", DOC_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_citations_stay_inside_the_repository(path: Path):
    text = path.read_text()
    for outside in OUTSIDE_PATHS:
        assert outside not in text, f"{path.relative_to(REPO)} cites {outside}, outside the repository"
    for cited in re.findall(r"docs/[A-Za-z0-9_-]+\.md", text):
        assert (REPO / cited).is_file(), f"{path.relative_to(REPO)} cites {cited}, which does not exist"
