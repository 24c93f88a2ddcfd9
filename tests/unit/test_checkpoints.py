"""Checkpoints are read weights-only on every path (a hostile pickle runs nothing and is one clear
error), and a learned predictor is never evaluated with random weights by accident."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[2]


class _Boom:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def hostile(tmp_path: Path) -> tuple[Path, Path]:
    marker = tmp_path / "pwned"
    path = tmp_path / "hostile.ckpt"
    with open(path, "wb") as f:
        pickle.dump({"state_dict": {}, "payload": _Boom(str(marker))}, f)
    return path, marker


def test_every_reader_refuses_a_hostile_pickle(tmp_path: Path):
    from swarmcast.core.registry import instantiate
    from swarmcast.predictors.weights import CheckpointError, load_checkpoint, trained_predictor
    from swarmcast.train.task import PredictionTask

    path, marker = hostile(tmp_path)
    with pytest.raises(CheckpointError, match="weights-only"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="weights-only"):
        vae = instantiate({"class_path": "VAE", "init_args": {"hidden": 8}}, "predictors")
        PredictionTask(vae, init_from=str(path))
    with pytest.raises(CheckpointError, match="weights-only"):
        trained_predictor(REPO / "recipes/tiny/vae.yaml", checkpoint=path)
    assert not marker.exists()  # nothing ran


def test_a_truncated_checkpoint_is_named(tmp_path: Path):
    from swarmcast.predictors.weights import CheckpointError, load_checkpoint

    good = tmp_path / "good.ckpt"
    torch.save({"state_dict": {"predictor.w": torch.ones(3)}}, good)
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(good.read_bytes()[:40])
    with pytest.raises(CheckpointError, match=r"bad\.ckpt"):
        load_checkpoint(bad)


def test_an_untrained_learned_predictor_is_refused(tmp_path: Path):
    from swarmcast.core.registry import instantiate
    from swarmcast.predictors.weights import CheckpointError, trained_predictor
    from swarmcast.train.task import PredictionTask

    recipe = yaml.safe_load((REPO / "recipes/tiny/eg.yaml").read_text())
    recipe["__base__"] = str(REPO / "recipes/tiny/train_base.yaml")
    recipe["trainer"]["max_epochs"] = 0
    path = tmp_path / "eg0.yaml"
    path.write_text(yaml.safe_dump(recipe))
    with pytest.raises(CheckpointError, match="random weights"):
        trained_predictor(path)
    recipe["model"]["allow_untrained"] = True
    path.write_text(yaml.safe_dump(recipe))
    trained_predictor(path)  # asked for: allowed
    task = PredictionTask(instantiate({"class_path": "VAE", "init_args": {"hidden": 8}}, "predictors"))
    with pytest.raises(CheckpointError, match="random weights"):
        task._refuse_untrained("test")
    PredictionTask(instantiate({"class_path": "ConstantVelocity"}, "predictors"))._refuse_untrained("test")
