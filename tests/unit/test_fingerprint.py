"""The code fingerprint: it changes with a source file, and the caches that skip work depend on it
(a trained row's stamp), so results computed by other code are recomputed, not reused."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from swarmcast.core import fingerprint
from swarmcast.experiments import reproduce

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture()
def fresh_cache():
    fingerprint.code_fingerprint.cache_clear()
    yield
    fingerprint.code_fingerprint.cache_clear()


def test_editing_code_changes_the_fingerprint_and_prose_does_not(tmp_path, monkeypatch, fresh_cache):
    package = tmp_path / "fp_probe_pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "mod.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(fingerprint, "SOURCE_PACKAGES", ("fp_probe_pkg",))
    before = fingerprint.code_fingerprint()
    fingerprint.code_fingerprint.cache_clear()
    assert fingerprint.code_fingerprint() == before  # deterministic
    (package / "sub" / "mod.py").write_text("X = 2\n")
    fingerprint.code_fingerprint.cache_clear()
    changed = fingerprint.code_fingerprint()
    (package / "notes.txt").write_text("not code")
    (package / "sub" / "mod.py").write_text('"""A docstring."""\n# a comment\nX = 2  # same code\n')
    fingerprint.code_fingerprint.cache_clear()
    assert changed != before and fingerprint.code_fingerprint() == changed
    sys.modules.pop("fp_probe_pkg", None)


def test_a_training_stamp_changes_with_the_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    os.symlink(REPO / "recipes", tmp_path / "recipes")
    recipe = Path("recipes/tiny/eg.yaml")
    monkeypatch.setattr(reproduce, "code_fingerprint", lambda *plugins: "a" * 16)
    first = reproduce._stamp(recipe)
    assert reproduce._stamp(recipe) == first
    monkeypatch.setattr(reproduce, "code_fingerprint", lambda *plugins: "b" * 16)
    assert reproduce._stamp(recipe) != first


def test_code_that_cannot_change_a_result_is_outside_the_fingerprint(tmp_path, monkeypatch, fresh_cache):
    package = tmp_path / "fp_probe_out"
    (package / "cli").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "cli" / "main.py").write_text("X = 1\n")
    (package / "physics.py").write_text("G = 9.81\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(fingerprint, "SOURCE_PACKAGES", ("fp_probe_out",))
    monkeypatch.setattr(fingerprint, "NOT_RESULT_CODE", ("fp_probe_out/cli/",))
    before = fingerprint.code_fingerprint()
    (package / "cli" / "main.py").write_text("X = 2\n")
    fingerprint.code_fingerprint.cache_clear()
    assert fingerprint.code_fingerprint() == before
    (package / "physics.py").write_text("G = 9.8\n")
    fingerprint.code_fingerprint.cache_clear()
    assert fingerprint.code_fingerprint() != before


CELL_PLUGINS = ("Oracle", "Ideal", None)  # a cell flying first-party plugins (None: a role's default)


def _install(site: Path, dist: str, version: str, module: str, source: str) -> None:
    """A plugin distribution on ``site`` (dist-info with a swarmcast.predictors entry point and its module)."""
    info = site / f"{dist}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[swarmcast.predictors]\nUnrelated = {module}:Unrelated\n")
    (info / "top_level.txt").write_text(f"{module}\n")
    (site / f"{module}.py").write_text(source)


def test_installing_an_unrelated_plugin_distribution_leaves_a_cells_fingerprint(tmp_path, monkeypatch, fresh_cache):
    from swarmcast.core.registry import clear_cache

    before = fingerprint.code_fingerprint(CELL_PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    _install(tmp_path, "unrelated-plugins", "1.0", "fp_unrelated", "class Unrelated:\n    pass\n")
    clear_cache()
    fingerprint.code_fingerprint.cache_clear()
    try:
        from swarmcast.core.registry import plugin_versions

        assert "Unrelated" in plugin_versions()  # installed and discovered
        assert fingerprint.code_fingerprint(CELL_PLUGINS) == before
        assert fingerprint.code_fingerprint() == fingerprint.code_fingerprint([None])
        # A cell that flies it is another cell, and so is one flying its next version.
        flying = fingerprint.code_fingerprint([*CELL_PLUGINS, "Unrelated"])
        assert flying != before
        (tmp_path / "fp_unrelated.py").write_text("class Unrelated:\n    SCALE = 2\n")
        fingerprint.code_fingerprint.cache_clear()
        assert fingerprint.code_fingerprint([*CELL_PLUGINS, "Unrelated"]) != flying
    finally:
        monkeypatch.undo()
        clear_cache()
        sys.modules.pop("fp_unrelated", None)


def test_editing_a_plugin_reached_through_a_dotted_class_path_changes_the_fingerprint(
        tmp_path, monkeypatch, fresh_cache):
    package = tmp_path / "fp_dotted_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "helpers.py").write_text("GAIN = 1.0\n")
    (package / "predictor.py").write_text("from fp_dotted_pkg.helpers import GAIN\n\nclass Mine:\n    gain = GAIN\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    cls = importlib.import_module("fp_dotted_pkg.predictor").Mine
    before = fingerprint.code_fingerprint(["fp_dotted_pkg.predictor.Mine"])
    assert fingerprint.code_fingerprint([cls]) == before  # the class or its dotted path: one digest
    assert before != fingerprint.code_fingerprint()
    (package / "helpers.py").write_text('"""Prose only."""\nGAIN = 1.0  # same code\n')
    fingerprint.code_fingerprint.cache_clear()
    assert fingerprint.code_fingerprint(["fp_dotted_pkg.predictor:Mine"]) == before
    (package / "helpers.py").write_text("GAIN = 2.0\n")  # code the plugin imports, not its own module
    fingerprint.code_fingerprint.cache_clear()
    assert fingerprint.code_fingerprint(["fp_dotted_pkg.predictor.Mine"]) != before
    for name in [n for n in sys.modules if n.startswith("fp_dotted_pkg")]:
        sys.modules.pop(name)


def test_a_training_stamp_covers_a_plugin_nested_inside_a_fusion(tmp_path, monkeypatch, fresh_cache):
    """The stamp read only the top-level predictor and channels: a third-party prior inside a
    BayesFusion could be edited and the cached training was reused."""
    import yaml

    package = tmp_path / "fp_nested_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "prior.py").write_text("class Prior:\n    gain = 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    recipe = tmp_path / "row.yaml"
    recipe.write_text(yaml.safe_dump({"model": {"predictor": {"class_path": "BayesFusion", "init_args": {
        "prior": {"class_path": "fp_nested_pkg.prior.Prior"}}}}}))
    before = reproduce._stamp(recipe)
    (package / "prior.py").write_text("class Prior:\n    gain = 2.0\n")
    fingerprint.code_fingerprint.cache_clear()
    assert reproduce._stamp(recipe) != before
    sys.modules.pop("fp_nested_pkg", None)
