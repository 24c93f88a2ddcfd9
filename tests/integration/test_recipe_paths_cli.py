"""The path rule through the real CLI (docs/recipes.md, Paths): a package's training recipe run from
another folder reads its own paths next to the file, and a command-line override stays relative to
the current folder, as jsonargparse reads it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]


def test_a_package_recipe_from_another_folder_resolves_next_to_the_file_and_overrides_stay_here(tmp_path: Path):
    package, elsewhere = tmp_path / "pkg", tmp_path / "elsewhere"
    (package / "recipes").mkdir(parents=True)
    elsewhere.mkdir()
    recipe = package / "recipes" / "cv.yaml"
    recipe.write_text(yaml.safe_dump({
        "__base__": str(REPO / "recipes" / "tiny" / "cv.yaml"),
        "trainer": {"callbacks": [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                                   "init_args": {"dirpath": "ckpt", "filename": "best"}}]},
        "data": {"dataset": "../data/d"},
        "model": {"init_from": "${cwd}/runs/w.ckpt"}}))
    done = subprocess.run([sys.executable, "-m", "swarmcast.cli.main", "fit", "--config", str(recipe),
                           "--data.val_fraction", "0.5", "--data.dataset", "mine/d", "--print_config"],
                          cwd=elsewhere, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    config = yaml.safe_load(done.stdout)
    assert config["trainer"]["callbacks"][0]["init_args"]["dirpath"] == str(package / "recipes" / "ckpt")
    assert config["model"]["init_from"] == "runs/w.ckpt"  # ${cwd}: the folder the command runs in
    assert config["data"]["dataset"] == "mine/d"  # typed on the command line: as typed, from here
    assert config["data"]["val_fraction"] == 0.5
