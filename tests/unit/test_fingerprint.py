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
    monkeypatch.setattr(reproduce, "code_fingerprint", lambda: "a" * 16)
    first = reproduce._stamp(recipe)
    assert reproduce._stamp(recipe) == first
    monkeypatch.setattr(reproduce, "code_fingerprint", lambda: "b" * 16)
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
