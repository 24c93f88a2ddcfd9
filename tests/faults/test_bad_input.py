"""Bad input to the commands is one line on stderr naming the file, the field and the fix (exit 2, no
traceback): YAML syntax errors, empty recipes, predictor typos and rejected values, bad ``__base__``
entries, manifests of the wrong shape, an unusable ``--out``.

The commands run in process (``swarmcast.cli.main.main``): an exception escaping it fails the test, and
the box's imports are paid once; one subprocess run checks what a user's terminal shows."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import run_cli

REPO = Path(__file__).resolve().parents[2]
COMMANDS = ("simulate", "fit", "sweep")




def one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("command", COMMANDS)
def test_a_yaml_syntax_error_names_the_file_line_and_column(capsys, tmp_path: Path, command: str):
    bad = write(tmp_path / "bad.yaml", "simulation:\n  steps: [10\n  seed: 1\n")
    rc, err = run_cli(capsys, tmp_path, command, "--config", bad)
    line = one_line(err)
    assert rc == 2
    assert f"swarmcast {command}: {bad}, line 3, column 7: not valid YAML" in line
    assert "<unicode string>" not in line


def test_the_terminal_shows_one_line_and_no_traceback(tmp_path: Path):
    bad = write(tmp_path / "bad.yaml", "cells:\n  - {label: a\n")
    done = subprocess.run([sys.executable, "-m", "swarmcast.cli", "sweep", "--config", str(bad)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert f"{bad}, line 3, column 1: not valid YAML" in one_line(done.stderr)


def test_traceback_flag_shows_the_traceback(capsys, tmp_path: Path):
    from swarmcast.core.config import ConfigError

    bad = write(tmp_path / "bad.yaml", "a: [1\n")
    with pytest.raises(ConfigError, match="line 2"):
        run_cli(capsys, tmp_path, "sweep", "--config", bad, "--traceback")


@pytest.mark.parametrize("command", COMMANDS)
def test_an_empty_recipe_is_refused(capsys, tmp_path: Path, command: str):
    empty = write(tmp_path / "empty.yaml", "# nothing yet\n")
    rc, err = run_cli(capsys, tmp_path, command, "--config", empty, *(["--out", tmp_path / "ds"] if
                                                                      command == "simulate" else []))
    assert rc == 2
    assert f"recipe {empty} is empty" in one_line(err)
    assert not (tmp_path / "ds").exists()  # simulate used to run the default config


def test_an_empty_base_is_named_with_the_recipe_naming_it(capsys, tmp_path: Path):
    write(tmp_path / "base.yaml", "")
    leaf = write(tmp_path / "leaf.yaml", "__base__: base.yaml\nsweep: s\n")
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", leaf)
    assert rc == 2 and f"is empty (named as __base__ by {leaf})" in one_line(err)


def test_a_sweep_without_required_keys_names_them(capsys, tmp_path: Path):
    recipe = write(tmp_path / "s.yaml", "cells: [{label: a, predictor: {class_path: Oracle}}]\n")
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", recipe)
    assert rc == 2
    assert f"{recipe}: missing required key 'sweep', 'dataset'" in one_line(err)


def vae_recipe(tmp_path: Path, **init_args: object) -> Path:
    spec = {"class_path": init_args.pop("class_path", "VAE"), "init_args": {"latent_dim": 24, "hidden": 16,
                                                                           **init_args}}
    return write(tmp_path / "r.yaml", yaml.safe_dump({"__base__": str(REPO / "recipes/tiny/vae.yaml"),
                                                      "model": {"predictor": spec}}))


def test_a_predictor_typo_in_fit_suggests_the_close_name(capsys, tmp_path: Path):
    recipe = vae_recipe(tmp_path, class_path="VAEE")
    rc, err = run_cli(capsys, tmp_path, "fit", "--config", recipe)
    line = one_line(err)
    assert rc == 2
    assert f"{recipe}: model.predictor.class_path: no predictors plugin named 'VAEE'" in line
    assert "did you mean 'VAE'?" in line


def test_a_rejected_predictor_value_names_the_recipe_and_field(capsys, tmp_path: Path):
    recipe = vae_recipe(tmp_path, latent_dim=0)
    rc, err = run_cli(capsys, tmp_path, "fit", "--config", recipe)
    line = one_line(err)
    assert rc == 2
    assert f"{recipe}: model.predictor: VAE(" in line and "latent_dim must be >= 1" in line


def test_a_bad_base_list_entry_is_named(capsys, tmp_path: Path):
    from swarmcast.core.config import ConfigError
    from swarmcast.core.recipes import load_recipe

    write(tmp_path / "ok.yaml", "sweep: s\n")
    recipe = write(tmp_path / "r.yaml", "__base__: [ok.yaml, 3]\n")
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", recipe)
    assert rc == 2 and f"{recipe}: __base__[1] must be a path" in one_line(err)
    write(recipe, "__base__: []\nsweep: s\n")
    with pytest.raises(ConfigError, match=r"__base__ is an empty list"):
        load_recipe(recipe)
    write(recipe, "__base__: [ok.yaml, missing.yaml]\n")
    with pytest.raises(ConfigError, match=rf"missing\.yaml does not exist \(named as __base__ by {recipe}\)"):
        load_recipe(recipe)


def damaged_manifest(tmp_path: Path, name: str, content: object) -> Path:
    folder = tmp_path / name
    folder.mkdir()
    (folder / "manifest.json").write_text(json.dumps(content))
    return folder


@pytest.mark.parametrize(("content", "expected"), [
    ([1, 2], "holds a JSON list, not a swarmcast dataset manifest"),
    ({"format": "swarmcast-dataset", "status": "complete", "shards": "oops"}, "field 'shards' must be a mapping"),
    ({"format": "swarmcast-dataset", "status": "complete", "shards": {"train": "x"}}, "field shards.train must be "
                                                                                     "an integer"),
])
def test_a_manifest_of_the_wrong_shape_is_named(tmp_path: Path, content: object, expected: str):
    from swarmcast.data.datamodule import PredictionDataModule
    from swarmcast.data.manifest import DatasetError
    from swarmcast.eval.task import ScenarioDataModule

    folder = damaged_manifest(tmp_path, "ds", content)
    for module in (PredictionDataModule(str(folder)), ScenarioDataModule(str(folder))):
        with pytest.raises(DatasetError, match=expected) as caught:
            module.setup("fit")
        assert str(folder / "manifest.json") in str(caught.value)


def test_a_sweep_on_a_damaged_manifest_is_one_line(capsys, tmp_path: Path):
    folder = damaged_manifest(tmp_path, "ds", {"format": "swarmcast-dataset", "status": "complete", "seeds": "x"})
    recipe = write(tmp_path / "s.yaml", yaml.safe_dump({"sweep": "s", "dataset": str(folder), "cells": [
        {"label": "DMPC", "predictor": {"class_path": "Oracle"}}]}))
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", recipe)  # DatasetError was not caught: traceback
    assert rc == 2 and "field 'seeds' must be a mapping" in one_line(err)


def simulate_recipe(tmp_path: Path) -> Path:
    return write(tmp_path / "sim.yaml", yaml.safe_dump({"simulation": {"steps": 2, "splits": {"train": 1}},
                                                        "tracking": {"enabled": False}}))


def test_simulate_refuses_an_out_that_is_a_file(capsys, tmp_path: Path):
    recipe = simulate_recipe(tmp_path)
    target = write(tmp_path / "notes.txt", "mine")
    for out in (target, target / "sub"):
        rc, err = run_cli(capsys, tmp_path, "simulate", "--config", recipe, "--out", out, "--no-progress")
        line = one_line(err)
        assert rc == 2 and f"--out: {out}" in line
        assert "is an existing file, not a folder" in line or f"{target} is a file, not a folder" in line
    assert target.read_text() == "mine"


def test_simulate_refuses_an_out_it_cannot_write(capsys, tmp_path: Path):
    recipe = simulate_recipe(tmp_path)
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        if os.access(folder, os.W_OK):  # root writes anyway: a file system nobody may write (Linux's sysfs)
            folder = Path("/sys/swarmcast-test-out")
        rc, err = run_cli(capsys, tmp_path, "simulate", "--config", recipe, "--out", folder / "ds", "--no-progress")
    finally:
        (tmp_path / "ro").chmod(0o755)
    assert rc == 2 and "--out: cannot write in" in one_line(err)
