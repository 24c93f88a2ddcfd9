"""No silent untrained model: a learned predictor evaluated without trained weights is an error naming the
recipe and the fix unless asked for (``allow_untrained``); the fusion row that loads trained children
(``max_epochs: 0`` + ``init_from``) and parameter-free predictors are never "untrained"; a fit whose
ModelCheckpoint monitors a val/ metric without a validation split is refused before training."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory) -> Path:
    from conftest import scenario_dataset

    return scenario_dataset(tmp_path_factory.mktemp("untrained"))


def run_cli(capsys, cwd: Path, *args: object) -> tuple[int, str]:
    """The in-process CLI (conftest), which must never print a traceback here."""
    from conftest import run_cli as run

    rc, err = run(capsys, cwd, *args)
    assert "Traceback" not in err
    return rc, err


def recipe(tmp_path: Path, name: str, base: str, **sections: dict) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"__base__": str(REPO / "recipes/tiny" / base), **sections}))
    return path


def fake_checkpoint(path: Path, spec: dict) -> Path:
    """A checkpoint of freshly built weights in the PredictionTask layout (what fit writes)."""
    from swarmcast.core.registry import instantiate
    from swarmcast.predictors.weights import PREDICTOR_TAG

    predictor = instantiate(spec, "predictors")
    state = {f"predictor.{k}": v for k, v in predictor.state_dict().items()}
    torch.save({"state_dict": state, PREDICTOR_TAG: type(predictor).__name__}, path)
    return path


def test_swarmcast_test_without_weights_names_the_recipe_and_checkpoint(capsys, tmp_path: Path):
    path = REPO / "recipes/tiny/vae.yaml"
    rc, err = run_cli(capsys, tmp_path, "test", "--config", path)
    assert rc == 2
    assert f"{path}: VAE has trainable weights but none are loaded" in err
    assert "--ckpt_path runs/checkpoints/tiny/vae/best.ckpt" in err and "--model.allow_untrained true" in err


def test_a_sweep_cell_without_weights_is_refused_unless_allowed(capsys, tmp_path: Path, scenarios: Path,
                                                               monkeypatch):
    from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule
    from swarmcast.predictors.weights import CheckpointError

    # The recipe's relative `datasets/tiny` must not resolve to a dataset `make demo` left in the repo.
    monkeypatch.chdir(tmp_path)

    untrained = recipe(tmp_path, "vae0.yaml", "vae.yaml", trainer={"max_epochs": 0})
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({"sweep": "s", "dataset": str(scenarios), "output_dir": str(tmp_path / "eval"),
                                     "cells": [{"label": "VAE", "recipe": str(untrained)}]}))
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", sweep)
    assert rc == 2
    assert f"sweep s, cell 'VAE': {untrained}: VAE has trainable weights but the recipe loads none" in err
    assert "allow_untrained: true in the sweep cell" in err
    dm = ScenarioDataModule(str(scenarios))
    with pytest.raises(CheckpointError, match="random weights"):
        ClosedLoopEval(row="VAE", recipe=str(untrained)).prepare(dm)
    ClosedLoopEval(row="VAE", recipe=str(untrained), allow_untrained=True).prepare(dm)  # asked for


def test_the_fusion_row_of_trained_children_and_parameter_free_rows_are_not_untrained(tmp_path: Path):
    from swarmcast.predictors.weights import trained_predictor

    fusion = yaml.safe_load((REPO / "recipes/tiny/vae_eg.yaml").read_text())["model"]["predictor"]["init_args"]
    prior = fake_checkpoint(tmp_path / "eg.ckpt", fusion["prior"])
    observation = fake_checkpoint(tmp_path / "vae.ckpt", fusion["observation"])
    row = recipe(tmp_path, "vae_eg.yaml", "vae_eg.yaml",
                 model={"init_from": {"prior": str(prior), "observation": str(observation)}})
    _, info = trained_predictor(row)  # max_epochs 0 + init_from: legitimate
    assert info["checkpoint"] == f"{prior};{observation}"
    for name in ("cv.yaml",):
        trained_predictor(REPO / "recipes/tiny" / name)  # no trainable weights: never untrained


def test_fit_refuses_a_val_checkpoint_without_validation(capsys, tmp_path: Path):
    path = REPO / "recipes/tiny/vae.yaml"
    rc, err = run_cli(capsys, tmp_path, "fit", "--config", path, "--data.val_fraction", "0")
    assert rc == 2
    assert f"{path}: data.val_fraction is 0" in err and "monitors 'val/loss'" in err
    assert not (tmp_path / "runs" / "checkpoints").exists()  # refused before training


def test_a_training_monitor_needs_no_validation():
    from swarmcast.core.config import ConfigError
    from swarmcast.train.cli import _refuse_unmonitored_checkpoint

    callback = {"class_path": "lightning.pytorch.callbacks.ModelCheckpoint", "init_args": {"monitor": "train/loss"}}
    config = {"data": {"val_fraction": 0.0}, "trainer": {"callbacks": [callback]}}
    _refuse_unmonitored_checkpoint(config, "r.yaml")
    callback["init_args"]["monitor"] = "val/ade"
    config = {"data": {"val_fraction": 0.2}, "trainer": {"limit_val_batches": 0, "callbacks": [callback]}}
    with pytest.raises(ConfigError, match=r"r\.yaml: trainer\.limit_val_batches is 0"):
        _refuse_unmonitored_checkpoint(config, "r.yaml")


def test_a_truncated_checkpoint_in_init_from_or_a_sweep_cell_is_named(capsys, tmp_path: Path, scenarios: Path):
    good = fake_checkpoint(tmp_path / "good.ckpt", {"class_path": "VAE", "init_args": {"latent_dim": 24,
                                                                                      "hidden": 128}})
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({"sweep": "s", "dataset": str(scenarios), "output_dir": str(tmp_path / "eval"),
                                     "cells": [{"label": "VAE", "recipe": str(REPO / "recipes/tiny/vae.yaml"),
                                                "checkpoint": str(bad)}]}))
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", sweep)
    assert rc == 2 and f"{bad} is not a readable checkpoint" in err and "may be truncated" in err
    assert len(err.strip().splitlines()) == 1
    from swarmcast.core.registry import instantiate
    from swarmcast.predictors.weights import CheckpointError
    from swarmcast.train.task import PredictionTask

    vae = instantiate({"class_path": "VAE", "init_args": {"hidden": 128}}, "predictors")
    with pytest.raises(CheckpointError, match=rf"model\.init_from: {bad} is not a readable checkpoint"):
        PredictionTask(vae, init_from=str(bad))  # what `swarmcast fit --model.init_from bad.ckpt` builds
