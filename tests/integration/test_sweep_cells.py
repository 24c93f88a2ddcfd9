"""What a sweep cell flies and what its runs say: a cell may name a controller (default: the dataset's),
an unknown cell key is one line naming the file, the cell, the key and the valid keys (exit 2), a
channel takes the dataset's regime for what it leaves out (and its tags show the values as built),
every child run carries ``plugin.<Name>`` versions, and the cell hash covers the scenarios flown
(``max_scenarios``). Real sweeps on a manifest-only dataset (10-step episodes), a real MLflow store."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
STEPS = 10
SEEDS = (100000, 100001, 100002)
COMM_RANGE = 3.0  # the dataset's channel: not the MessageChannel default (5 m)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A complete manifest (no shards: closed loop simulates from the seeds) whose channel is
    ``Ideal(comm_range=3.0)``; three test scenarios of 6 drones."""
    from conftest import scenario_dataset
    from swarmcast.core.registry import ComponentSpec

    return scenario_dataset(tmp_path_factory.mktemp("sweep_cells"), SEEDS, max_agents=6, min_agents=6,
                            channel=ComponentSpec("Ideal", {"comm_range": COMM_RANGE}), name="regime")


def _sweep(root: Path, cells: list[dict], name: str = "cells", **extra) -> Path:
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump({
        "sweep": name, "preset": "test", "dataset": str(root / "datasets" / "regime"), "scenarios_per_batch": 3,
        "output_dir": str(root / "eval"), "runs_dir": str(root / "runs"), "defaults": {"steps": STEPS},
        "cells": cells, **extra}))
    return path


def _children(runs: Path, sweep: str) -> dict[str, dict[str, str]]:
    """The latest child run's tags of every cell of ``sweep`` in ``runs/mlflow.db``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{runs / 'mlflow.db'}")
    exp = client.get_experiment_by_name("swarmcast-eval")
    found = client.search_runs([exp.experiment_id], f"tags.sweep = '{sweep}' and tags.job = 'closed_loop_eval'",
                               order_by=["attributes.start_time ASC"])
    return {run.data.tags["cell"]: dict(run.data.tags) for run in found}


def test_a_cell_names_a_controller_and_every_run_records_its_plugins(dataset):
    from swarmcast.core.registry import plugin_versions
    from swarmcast.experiments.sweeps import load_sweep, run_sweep

    root = dataset.parents[1]
    oracle = {"class_path": "Oracle"}
    cells = [{"label": "dataset's controller", "reference": True, "predictor": oracle},
             {"label": "cold DMPC", "predictor": oracle, "controller": {"class_path": "DMPC",
                                                                        "init_args": {"warm_start": False}},
              "channels": [{"class_path": "Lossy", "init_args": {"p_loss": 0.2}}]}]
    results = run_sweep(load_sweep(_sweep(root, cells, "controllers")), show_progress=False)
    assert [r["skipped"] for r in results] == [False, False]
    tags = _children(root / "runs", "controllers")
    assert set(tags) == {"dataset's controller", "cold DMPC"}
    first, cold = tags["dataset's controller"], tags["cold DMPC"]
    assert first["controller"] == cold["controller"] == "DMPC"
    assert first["cell_hash"] != cold["cell_hash"]  # the controller spec is in the hash
    versions = plugin_versions()
    for name in ("Oracle", "DMPC", "MeasurementNoise", "Ideal"):
        assert first[f"plugin.{name}"] == versions[name] and versions[name].startswith("swarmcast=="), name
    assert cold["plugin.Lossy"] == versions["Lossy"] and "plugin.Ideal" not in cold
    assert not any(k.startswith("plugin.ClosedLoop") for k in first)  # framework classes are no plugins
    # The channel left comm_range out: it flew the dataset's 3 m, and its tags say so.
    assert cold["channel.comm_range"] == str(COMM_RANGE) and cold["channel.p_loss"] == "0.2"
    assert cold["channel.neighbour_rule"] == "nearest" and cold["channel.delivery"] == "graph"
    assert first["channel.comm_range"] == str(COMM_RANGE)
    summary = json.loads((root / "eval" / "cells" / cold["cell_hash"][:16] / "summary.json").read_text())
    assert summary["tags"]["controller"] == "DMPC"


def test_a_channel_takes_the_datasets_regime_for_what_it_leaves_out(dataset):
    from swarmcast.core.config import ConfigError
    from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule

    dm = ScenarioDataModule(str(dataset))
    module = ClosedLoopEval(row="lossy", predictor={"class_path": "Oracle"},
                            channels=[{"class_path": "Lossy", "init_args": {"p_loss": 0.1}}])
    module.prepare(dm)
    assert module._channels[0].comm_range == COMM_RANGE  # built with the dataset's value
    assert module.channel_tags()["channel.comm_range"] == str(COMM_RANGE)
    other = ClosedLoopEval(row="lossy", predictor={"class_path": "Oracle"},
                           channels=[{"class_path": "Lossy", "init_args": {"comm_range": 4.0}}])
    with pytest.raises(ConfigError, match=r"comm_range = 4.0 but dataset .* comm_range = 3.0"):
        other.prepare(dm)


def test_max_scenarios_is_in_the_cell_hash_and_a_rerun_does_not_reuse_the_other_summary(dataset):
    from swarmcast.experiments.sweeps import load_sweep, run_sweep

    root = dataset.parents[1]
    cells = [{"label": "CV", "predictor": {"class_path": "ConstantVelocity"}}]
    three = run_sweep(load_sweep(_sweep(root, cells, "scenarios", max_scenarios=3)), show_progress=False)
    one = run_sweep(load_sweep(_sweep(root, cells, "scenarios", max_scenarios=1)), show_progress=False)
    assert three[0]["metrics"]["episode/count"] == 3
    assert not one[0]["skipped"] and one[0]["metrics"]["episode/count"] == 1
    assert one[0]["tags"]["cell_hash"] != three[0]["tags"]["cell_hash"]
    again = run_sweep(load_sweep(_sweep(root, cells, "scenarios", max_scenarios=3)), show_progress=False)
    assert again[0]["skipped"] and again[0]["metrics"]["episode/count"] == 3


def test_an_unknown_cell_key_is_one_line_naming_file_cell_key_and_valid_keys(tmp_path):
    path = _sweep(tmp_path, [{"label": "ok", "predictor": {"class_path": "Oracle"}},
                             {"label": "typo", "predictor": {"class_path": "Oracle"},
                              "controler": {"class_path": "DMPC"}}], "bad")
    script = Path(sys.executable).with_name("swarmcast")
    cmd = [str(script)] if script.is_file() else [sys.executable, "-m", "swarmcast.cli.main"]
    done = subprocess.run([*cmd, "sweep", "--config", str(path)], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    line = lines[0]
    assert str(path) in line and "cell 'typo'" in line and "'controler'" in line, line
    assert "did you mean 'controller'?" in line and "valid keys: label, reference, row, recipe, predictor" in line


def test_a_table_of_mixed_controllers_says_which_flew_where():
    from swarmcast.experiments.tables import Cell, _with_notes

    mixed = {"A": Cell("A", {"controller": "DMPC"}, [], None), "B": Cell("B", {"controller": "WideDMPC"}, [], None),
             "C": Cell("C", {"controller": "DMPC"}, [], None)}
    assert _with_notes("T", [], "markdown", mixed).splitlines()[-1] == "Controllers: DMPC in A, C; WideDMPC in B"
    same = {k: Cell(k, {"controller": "DMPC"}, [], None) for k in "AB"}
    assert _with_notes("T", [], "markdown", same) == "T"
