"""One path rule for every path in a recipe (docs/recipes.md, Paths): relative to the file that wrote
it (through ``__base__`` too), ``${cwd}/`` for the current folder, absolute kept; command-line values
relative to the current folder (the real CLI: tests/integration/test_recipe_paths_cli.py); and the
shipped recipes name the same folders as before from the repository root."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from swarmcast.core.config import ConfigError
from swarmcast.core.recipes import PATH_FIELDS, checkpoint_dir, load_recipe

REPO = Path(__file__).resolve().parents[2]


def write(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture()
def package(tmp_path: Path, monkeypatch) -> Path:
    """``tmp/pkg/recipes/`` (a package's recipes) while the current folder is ``tmp/elsewhere``."""
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    return tmp_path / "pkg"


def test_relative_paths_resolve_next_to_the_recipe_from_any_folder(package: Path):
    recipes = package / "recipes"
    write(recipes / "row.yaml", {"trainer": {"callbacks": [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                                                            "init_args": {"dirpath": "ckpt/row"}}]},
                                 "data": {"dataset": "../data/d"},
                                 "model": {"init_from": {"prior": "ckpt/eg/best.ckpt"}}})
    sweep = write(recipes / "sweeps" / "s.yaml", {"sweep": "s", "dataset": "../../data/d", "output_dir": "../out",
                                                  "defaults": {"recipe": "../row.yaml"},
                                                  "cells": [{"label": "a", "recipe": "../row.yaml",
                                                             "checkpoint": "w.ckpt"}]})
    merged = load_recipe(sweep)
    assert merged["dataset"] == str(package / "data" / "d")  # outside the current folder: absolute
    assert merged["output_dir"] == str(recipes / "out")
    assert merged["defaults"]["recipe"] == merged["cells"][0]["recipe"] == str(recipes / "row.yaml")
    assert merged["cells"][0]["checkpoint"] == str(recipes / "sweeps" / "w.ckpt")
    row = load_recipe(merged["cells"][0]["recipe"])
    assert row["data"]["dataset"] == str(package / "data" / "d")
    assert checkpoint_dir(row) == recipes / "ckpt" / "row"
    assert row["model"]["init_from"] == {"prior": str(recipes / "ckpt" / "eg" / "best.ckpt")}
    os.chdir(package.parent)  # inside the current folder: shown relative to it
    assert load_recipe(sweep)["dataset"] == "pkg/data/d"


def test_a_field_inherited_through_base_resolves_next_to_the_base(package: Path):
    common = package.parent / "common"
    write(common / "base.yaml", {"data": {"dataset": "data/d", "batch_size": 8}, "output_dir": "out",
                                 "runs_dir": "runs"})
    leaf = write(package / "leaf.yaml", {"__base__": "../common/base.yaml", "output_dir": "mine",
                                         "data": {"batch_size": 4}})
    merged = load_recipe(leaf)
    assert merged["data"] == {"dataset": str(common / "data" / "d"), "batch_size": 4}  # set by the base
    assert merged["runs_dir"] == str(common / "runs")
    assert merged["output_dir"] == str(package / "mine")  # overridden by the leaf: next to the leaf


def test_cwd_means_the_current_folder_and_absolute_paths_stay(package: Path, tmp_path: Path):
    recipe = write(package / "r.yaml", {"output_dir": "${cwd}/runs/eval/x", "runs_dir": "${cwd}",
                                        "dataset": "/srv/data/d", "ckpt_path": "last",
                                        "trainer": {"default_root_dir": "s3://bucket/runs"},
                                        "tags": {"dataset": "datasets/a-label"}})
    merged = load_recipe(recipe)
    assert merged["output_dir"] == "runs/eval/x" and merged["runs_dir"] == "."
    assert Path(merged["output_dir"]).resolve() == tmp_path / "elsewhere" / "runs" / "eval" / "x"
    assert merged["dataset"] == "/srv/data/d" and merged["ckpt_path"] == "last"
    assert merged["trainer"]["default_root_dir"] == "s3://bucket/runs"
    assert merged["tags"] == {"dataset": "datasets/a-label"}  # tags are labels, never paths
    assert {"dataset", "output_dir", "recipe", "runs_dir", "dirpath", "checkpoint", "ckpt_path"} <= PATH_FIELDS


def test_an_unknown_placeholder_is_one_error_naming_the_file_and_field(package: Path):
    recipe = write(package / "r.yaml", {"model": {"output_dir": "${home}/runs"}})
    with pytest.raises(ConfigError, match=r"r\.yaml: model\.output_dir: .*only placeholder .*\$\{cwd\}"):
        load_recipe(recipe)


def test_simulate_out_on_the_command_line_stays_relative_to_the_current_folder(package: Path):
    from swarmcast.data.simulate_config import load_simulate_config

    recipe = write(package / "sim.yaml", {"output_dir": "data/sim"})
    assert load_simulate_config(recipe).output_dir == str(package / "data" / "sim")
    assert load_simulate_config(recipe, out="here/sim").output_dir == "here/sim"


def _path_fields(node, where: str = "") -> dict[str, object]:
    """``{dotted field: value}`` of every path field of a merged recipe."""
    found: dict[str, object] = {}
    if isinstance(node, list):
        for n, value in enumerate(node):
            found.update(_path_fields(value, f"{where}[{n}]"))
    elif isinstance(node, dict):
        for key, value in node.items():
            name = f"{where}.{key}" if where else key
            if key in PATH_FIELDS and (isinstance(value, str) or (key == "init_from" and isinstance(value, dict))):
                found[name] = value
            else:
                found.update(_path_fields(value, name))
    return found


def _shipped() -> list[str]:
    return sorted(str(p.relative_to(REPO)) for p in (REPO / "recipes").rglob("*.yaml"))


def test_shipped_recipes_name_the_same_folders_as_before_from_the_repo_root(monkeypatch):
    """Every path field of every shipped recipe, resolved from the repository root, equals what it was
    when recipe paths were read from the current folder (``shipped_recipe_paths.json``, recorded
    before the rule changed)."""
    monkeypatch.chdir(REPO)
    before = json.loads((Path(__file__).parent / "shipped_recipe_paths.json").read_text())
    now = {name: _path_fields(load_recipe(name)) for name in _shipped() if name in before}
    assert now == {name: paths for name, paths in before.items() if name in now}
    assert len(now) >= 80 and sum(map(len, now.values())) >= 240


@pytest.mark.parametrize("name", _shipped())
def test_every_shipped_recipe_path_lies_in_the_repo_folders(name: str, monkeypatch):
    """Recipes added later too: from the repository root, data and outputs land in ``datasets/`` and
    ``runs/``, and every named recipe exists."""
    monkeypatch.chdir(REPO)
    for field, value in _path_fields(load_recipe(name)).items():
        values = value.values() if isinstance(value, dict) else [value]
        for path in map(str, values):
            if field.endswith("recipe"):
                assert (REPO / path).is_file() and path.startswith("recipes/"), (name, field, path)
            else:
                assert path.split("/")[0] in ("datasets", "runs"), (name, field, path)
