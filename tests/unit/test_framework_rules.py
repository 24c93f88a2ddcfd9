"""House rules, read from the source itself: the framework never imports or names its plugins,
plugins never import ``swarmcast.train``, imports point down the layers, no module grows past 600
lines, and documentation cites only files that are in the repository."""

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
LAYERS = {"core": 0, "sim": 1, "qp": 1, "dmpc": 2, "data": 3, "nn": 3, "predictors": 3, "train": 4, "eval": 4,
          "testing": 5, "experiments": 5, "cli": 6}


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
    for cited in re.findall(r"(?<![\w/.-])(?:framework|plugins)/[\w/]+\.py", text):
        assert (REPO / cited).is_file(), f"{path.relative_to(REPO)} cites {cited}, which does not exist"


def _functions_over(tree: ast.AST, limit: int) -> list[tuple[str, int]]:
    return [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno + 1 > limit]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_function_over_100_lines(path: Path):
    long = _functions_over(ast.parse(path.read_text()), 100)
    assert not long, f"{path.relative_to(REPO)}: {long} (name, lines); split each into its phases"


def test_the_function_length_rule_counts_lines():
    body = "\n".join(f"    x{n} = {n}" for n in range(100))
    assert _functions_over(ast.parse(f"def long():\n{body}\n"), 100) == [("long", 101)]
    assert _functions_over(ast.parse(f"def short():\n{body}\n"), 101) == []


PLUGIN_FILES = [p for p in SOURCES if PLUGINS in p.parents]


def _imports_of_train(tree: ast.AST) -> list[tuple[int, str]]:
    return [(line, name) for line, name in _imports(tree)
            if name == "swarmcast.train" or name.startswith("swarmcast.train.")]


@pytest.mark.parametrize("path", PLUGIN_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_plugins_never_import_train(path: Path):
    bad = _imports_of_train(ast.parse(path.read_text()))
    assert not bad, f"{path.relative_to(REPO)} imports the training task at {bad}: losses live in swarmcast.nn"


def test_the_plugin_rule_catches_a_train_import():
    assert _imports_of_train(ast.parse("def f():\n    from swarmcast.train.task import PredictionTask\n")) == [
        (2, "swarmcast.train.task"), (2, "swarmcast.train.task.PredictionTask")]


def test_pyproject_lists_every_package_folder():
    """setuptools installs only the listed packages: a folder missing there works in an editable install
    and is absent from a wheel."""
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {_module_name(init) for folder in PACKAGE_DIRS.values() for init in folder.rglob("__init__.py")}
    assert listed == folders, f"pyproject.toml packages differ from the folders: {sorted(listed ^ folders)}"
    mapping = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    assert mapping == {name: folder.name for name, folder in PACKAGE_DIRS.items()}


#: Sub-packages on one floor that must not import each other at all (not even lazily, inside a function).
SIBLINGS = (("train", "eval"),)


def _sideways(path: Path, source: str) -> list[tuple[int, str]]:
    """Imports of ``path`` (any, lazy included: ``_imports`` walks the whole tree) into its sibling package."""
    mine = _module_name(path).split(".")
    if len(mine) < 2:
        return []
    others = {b for a, b in SIBLINGS if a == mine[1]} | {a for a, b in SIBLINGS if b == mine[1]}
    return [(line, name) for line, name in _imports(ast.parse(source))
            if name.split(".")[0] == "swarmcast" and len(name.split(".")) > 1 and name.split(".")[1] in others]


@pytest.mark.parametrize("path", [p for p in FRAMEWORK_FILES if p.relative_to(FRAMEWORK).parts[0] in ("train", "eval")],
                         ids=lambda p: str(p.relative_to(REPO)))
def test_train_and_eval_never_import_each_other(path: Path):
    bad = _sideways(path, path.read_text())
    assert not bad, (f"{path.relative_to(REPO)} imports its sibling at {bad}: move what both need below them "
                     "(swarmcast.predictors, swarmcast.core.lightning_cli)")


def test_the_sideways_rule_catches_an_injected_import():
    """The check above is not vacuous: a lazy import of eval inside a train module, and the reverse, are found."""
    train_module = FRAMEWORK / "train" / "cli.py"
    lazy = "def f():\n    from swarmcast.eval.task import ClosedLoopEval\n    return ClosedLoopEval\n"
    assert _sideways(train_module, lazy) == [(2, "swarmcast.eval.task"), (2, "swarmcast.eval.task.ClosedLoopEval")]
    assert _sideways(FRAMEWORK / "eval" / "task.py", "import swarmcast.train.task\n") == [(1, "swarmcast.train.task")]
    assert _sideways(train_module, "from swarmcast.predictors.weights import load_checkpoint\n") == []


#: The registry's means of turning a class path into a class; nobody else calls them.
RESOLVERS = {"resolve_class_path", "entry_points", "_import_dotted", "_resolve_dotted", "_spec_class", "locate",
             "__import__", "import_module"}
#: ``import_module`` for things that are not specs, each with its reason.
IMPORTS_NOT_SPECS = {
    FRAMEWORK / "__init__.py": "lazy sub-package attributes",
    FRAMEWORK / "qp" / "backend.py": "a QP backend module loaded on first use (a Literal name, not a class_path)",
    FRAMEWORK / "core" / "fingerprint.py": "the package folders hashed into the code fingerprint",
}
REGISTRY = FRAMEWORK / "core" / "registry.py"


def _resolver_calls(source: str) -> list[tuple[int, str]]:
    """Calls of a class-path resolver (``f(...)`` or ``module.f(...)``)."""
    hits = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
            if name in RESOLVERS:
                hits.append((node.lineno, name))
    return hits


@pytest.mark.parametrize("path", [p for p in SOURCES if p != REGISTRY], ids=lambda p: str(p.relative_to(REPO)))
def test_one_builder_no_class_path_lookup_outside_the_registry(path: Path):
    """Only :mod:`swarmcast.core.registry` turns a spec's class_path into a class (and builds it:
    ``instantiate``); the listed modules import modules for reasons that are not specs."""
    hits = _resolver_calls(path.read_text())
    if path in IMPORTS_NOT_SPECS:
        hits = [(line, name) for line, name in hits if name != "import_module"]
    assert not hits, (f"{path.relative_to(REPO)} resolves a class path itself at {hits}: build specs with "
                      "swarmcast.core.registry.instantiate (or check them with check_spec)")


def test_the_one_builder_rule_catches_a_side_path():
    """The check above is not vacuous: the ways a side path would resolve a class_path are found, and the
    registry itself uses them (so the rule watches the calls that really resolve specs)."""
    side = ("import importlib\nfrom swarmcast.core.registry import resolve_class_path\n"
            "def build(spec):\n    module, _, name = spec['class_path'].rpartition('.')\n"
            "    cls = getattr(importlib.import_module(module), name)\n"
            "    return resolve_class_path('predictors', spec['class_path'])\n")
    assert sorted(_resolver_calls(side)) == [(5, "import_module"), (6, "resolve_class_path")]
    assert {name for _, name in _resolver_calls(REGISTRY.read_text())} >= {"import_module", "entry_points",
                                                                            "resolve_class_path"}
