"""Seeds and variants of ``reproduce``: derived recipes (paths, seeds) and tables that show mean ± std
over training seeds, read from a real MLflow store."""

from __future__ import annotations

import os
import statistics
from pathlib import Path

import pytest
import yaml

from swarmcast.experiments.reproduce import Plan

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture()
def in_repo(monkeypatch, tmp_path):
    """Run with the repository's recipes, writing derived ones under a temporary runs/ folder."""
    monkeypatch.chdir(tmp_path)
    os.symlink(REPO / "recipes", tmp_path / "recipes")
    return tmp_path


def test_a_seed_moves_checkpoints_and_sets_the_seeds(in_repo):
    plan = Plan("small", None, 2)
    derived = yaml.safe_load(plan.derive_training(Path("recipes/small/vae_eg_kkt.yaml")).read_text())
    assert derived["seed_everything"] == 2 and derived["data"]["seed"] == 2
    assert derived["data"]["dataset"] == "datasets/small"  # same data, same test scenarios
    assert derived["trainer"]["callbacks"][0]["init_args"]["dirpath"] == "runs/checkpoints/small/seed2/vae_eg_kkt"
    assert derived["model"]["init_from"] == {"prior": "runs/checkpoints/small/seed2/eg/best.ckpt",
                                             "observation": "runs/checkpoints/small/seed2/vae/best.ckpt"}
    assert "__base__" not in derived  # merged: it stands alone
    assert Plan("small").training_recipe(Path("recipes/small/eg.yaml")) == Path("recipes/small/eg.yaml")


def test_a_variant_moves_data_checkpoints_and_evaluations(in_repo):
    plan = Plan("small", "compact", 0)
    assert plan.simulate_recipe() == Path("recipes/small/variants/compact/simulate.yaml")
    sweep = yaml.safe_load(plan.derive_sweep(Path("recipes/small/sweeps/table1.yaml")).read_text())
    assert sweep["dataset"] == "datasets/small-compact" and sweep["output_dir"] == "runs/eval/small-compact"
    assert sweep["preset"] == "small-compact" and sweep["train_seed"] == 0
    eg = next(c for c in sweep["cells"] if c["label"] == "EG")
    derived = yaml.safe_load(Path(eg["recipe"]).read_text())  # the cell's recipe is derived as well
    assert derived["data"]["dataset"] == "datasets/small-compact"
    assert derived["trainer"]["callbacks"][0]["init_args"]["dirpath"] == "runs/checkpoints/small-compact/eg"
    from swarmcast.core.config import ConfigError

    with pytest.raises(ConfigError, match="variants of small"):
        Plan("small", "nosuch").simulate_recipe()


def _fake_sweep(client, experiment_id: str, train_seed: int, totals: dict[str, float]) -> None:
    """A real MLflow parent run with one child per cell, as ``run_sweep`` logs them."""
    from mlflow.entities import Metric

    parent = client.create_run(experiment_id, tags={"job": "sweep", "sweep": "table1", "preset": "seeds",
                                                     "train_seed": str(train_seed), "regime": "dart start"})
    for label, total in totals.items():
        tags = {"mlflow.parentRunId": parent.info.run_id, "cell": label, "train_seed": str(train_seed)}
        if label == "DMPC":
            tags["reference"] = "true"
        child = client.create_run(experiment_id, tags=tags)
        metrics = {"cost/total": total, "cost/migration": total / 2, "safety/collisions": 0.0,
                   "episode/success_rate": 1.0}
        client.log_batch(child.info.run_id, metrics=[Metric(k, v, 0, 0) for k, v in metrics.items()])
        client.set_terminated(child.info.run_id)
    client.set_terminated(parent.info.run_id)


def test_tables_show_mean_and_std_over_training_seeds(tmp_path):
    import mlflow

    from swarmcast.core.tracking import default_tracking_uri
    from swarmcast.experiments.tables import build_tables

    client = mlflow.tracking.MlflowClient(default_tracking_uri(tmp_path))
    experiment = client.create_experiment("swarmcast-eval", artifact_location=(tmp_path / "artifacts").as_uri())
    eg_totals = [2.0, 2.4, 2.9]
    for seed, eg in enumerate(eg_totals):
        _fake_sweep(client, experiment, seed, {"DMPC": 1.0, "EG": eg})
    _fake_sweep(client, experiment, 0, {"DMPC": 1.0, "EG": 9.0})  # a rerun of seed 0 supersedes its first run
    table = build_tables(tmp_path, "seeds", only=("table1",))
    values = [9.0, 2.4, 2.9]  # the latest run of each training seed
    row = next(line for line in table.splitlines() if line.startswith("| EG |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "3"  # seeds
    assert cells[7] == f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"  # total
    assert "regime: dart start" in table
    oracle = next(line for line in table.splitlines() if line.startswith("| DMPC |"))
    assert "1.000 ± 0.000" in oracle
