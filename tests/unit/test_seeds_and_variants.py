"""Seeds and variants of ``reproduce``: derived recipes (paths, seeds) and tables that show mean ± std
over training seeds, read from a real MLflow store."""

from __future__ import annotations

import os
import statistics
from pathlib import Path

import pytest

from swarmcast.core.recipes import load_recipe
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
    derived = load_recipe(plan.derive_training(Path("recipes/small/vae_eg_kkt.yaml")))  # as every command reads it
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
    sweep = load_recipe(plan.derive_sweep(Path("recipes/small/sweeps/table1.yaml")))
    assert sweep["dataset"] == "datasets/small-compact" and sweep["output_dir"] == "runs/eval/small-compact"
    assert sweep["preset"] == "small-compact" and sweep["train_seed"] == 0
    eg = next(c for c in sweep["cells"] if c["label"] == "EG")
    derived = load_recipe(eg["recipe"])  # the cell's recipe is derived as well
    assert derived["data"]["dataset"] == "datasets/small-compact"
    assert derived["trainer"]["callbacks"][0]["init_args"]["dirpath"] == "runs/checkpoints/small-compact/eg"
    from swarmcast.core.config import ConfigError

    with pytest.raises(ConfigError, match="variants of small"):
        Plan("small", "nosuch").simulate_recipe()


def _record(tmp_path: Path, train_seed: int, totals: dict[str, float], sweep: str = "table1") -> None:
    """A finished sweep's record, as ``run_sweep`` writes it (and indexes it in runs/sweeps.jsonl)."""
    from swarmcast.experiments.sweeps import SweepConfig, write_record

    cfg = SweepConfig(sweep=sweep, dataset="unused", preset="seeds", output_dir=str(tmp_path / "eval"),
                      runs_dir=str(tmp_path / "runs"), train_seed=train_seed, cells=[{"label": "x"}])
    results = [{"label": label, "tags": {"reference": "true"} if label == "DMPC" else {},
                "metrics": {"cost/total": total, "cost/migration": total / 2, "safety/collisions": 0.0,
                            "episode/success_rate": 1.0}} for label, total in totals.items()]
    write_record(cfg, results, {"regime": "dart start"})


def test_tables_show_mean_and_std_over_training_seeds(tmp_path):
    from swarmcast.experiments.tables import build_tables, sweep_table

    for seed, eg in enumerate([2.0, 2.4, 2.9]):
        _record(tmp_path, seed, {"DMPC": 1.0, "EG": eg})
    _record(tmp_path, 0, {"DMPC": 1.0, "EG": 9.0})  # a rerun of seed 0 supersedes its first run
    table = build_tables(tmp_path / "runs", "seeds", only=("table1",))
    values = [9.0, 2.4, 2.9]  # the latest run of each training seed
    row = next(line for line in table.splitlines() if line.startswith("| EG |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "3"  # seeds
    assert cells[7] == f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"  # total
    assert "regime: dart start" in table
    oracle = next(line for line in table.splitlines() if line.startswith("| DMPC |"))
    assert "1.000 ± 0.000" in oracle
    # Any sweep by name, from its own records (no paper numbers for a custom one).
    _record(tmp_path, 0, {"DMPC": 1.0, "mine": 1.5}, sweep="custom")
    custom = sweep_table(tmp_path / "runs", "custom")
    assert "Sweep custom" in custom and "| mine | 1 |" in custom and "1.50" in custom
    assert "EG" not in custom
    assert "no finished run" in sweep_table(tmp_path / "runs", "never")
