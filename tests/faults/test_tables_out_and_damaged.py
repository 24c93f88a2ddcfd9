"""``swarmcast tables --sweep NAME --out DIR`` writes DIR/tables.md and DIR/tables.tex (it wrote nothing); a
damaged sweep record is reported as damaged, naming its file (it was "never run"); and ``simulate
--tracker wandb`` names the W&B run it made (it printed an "MLflow run" line). Issue 22, items 7 and 14.

One real sweep (the oracle, one 3-step scenario) is flown once for the module; each test works on a copy.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]


def swarmcast(cwd: Path, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("swarmcast")
    cli = [str(script)] if script.is_file() else [sys.executable, "-m", "swarmcast.cli.main"]
    return subprocess.run([*cli, *args], cwd=cwd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", **(env or {})})


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import scenario_dataset

    root = tmp_path_factory.mktemp("flown")
    scenario_dataset(root)
    sweep = {"sweep": "pair", "preset": "mine", "dataset": "datasets/scenarios", "scenarios_per_batch": 1,
             "output_dir": "runs/eval/mine", "defaults": {"steps": 3},
             "cells": [{"label": "oracle", "reference": True, "predictor": {"class_path": "Oracle"}}]}
    (root / "pair.yaml").write_text(yaml.safe_dump(sweep))
    done = swarmcast(root, "sweep", "--config", "pair.yaml")
    assert done.returncode == 0, done.stderr[-3000:]
    return root


@pytest.fixture
def work(flown: Path, tmp_path: Path) -> Path:
    """A copy of the flown sweep whose index points at the copy's record."""
    root = tmp_path / "work"
    shutil.copytree(flown, root)
    index = root / "runs" / "sweeps.jsonl"
    index.write_text(index.read_text().replace(str(flown.resolve()), str(root.resolve())))
    return root


def test_tables_of_one_sweep_write_both_files_to_out(work: Path):
    out = work / "report" / "pair"
    done = swarmcast(work, "tables", "--sweep", "pair", "--out", str(out))
    assert done.returncode == 0, done.stderr
    markdown, latex = (out / "tables.md").read_text(), (out / "tables.tex").read_text()
    assert "| oracle |" in markdown and "Read for pair" in markdown
    assert "oracle" in latex and "\\begin{" in latex and "| oracle |" not in latex
    assert markdown.strip() in done.stdout  # the printed table is the file's
    assert sorted(p.name for p in out.iterdir()) == ["tables.md", "tables.tex"]  # no temporary left


def test_a_damaged_record_is_named_not_never_run(work: Path):
    record = work / "runs" / "eval" / "mine" / "pair" / "record.json"
    record.write_text(record.read_text()[: len(record.read_text()) // 2])  # cut short, as a full disk would
    done = swarmcast(work, "tables", "--sweep", "pair")
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1, done.stdout + done.stderr
    assert str(record.resolve()) in lines[0] and "damaged (invalid JSON" in lines[0]
    assert "never run" not in done.stdout + done.stderr and "no finished run" not in done.stdout


def test_a_damaged_index_line_is_noted_beside_the_table(work: Path):
    index = work / "runs" / "sweeps.jsonl"
    good = index.read_text()
    index.write_text(good + good.splitlines()[0][:20] + "\n")  # a torn last line
    done = swarmcast(work, "tables", "--sweep", "pair")
    assert done.returncode == 0, done.stderr
    assert "| oracle |" in done.stdout
    assert "Not read: runs/sweeps.jsonl line 2 is damaged (invalid JSON" in done.stdout, done.stdout


def test_wandb_simulate_names_the_wandb_run(tmp_path: Path):
    pytest.importorskip("wandb", reason="the wandb tracker is an optional extra, not installed here")
    recipe = tmp_path / "sim.yaml"
    recipe.write_text(yaml.safe_dump({"simulation": {"steps": 2, "splits": {"train": 1}, "shard_size": 1},
                                      "output_dir": "ds"}))
    done = swarmcast(tmp_path, "simulate", "--config", str(recipe), "--tracker", "wandb", "--no-progress",
                     env={"WANDB_MODE": "offline"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert "MLflow run" not in done.stdout and "mlflow ui" not in done.stdout, done.stdout
    line = next(line for line in done.stdout.splitlines() if line.startswith("W&B run "))
    assert f"{(tmp_path / 'runs').resolve()}/wandb" in line and "wandb sync" in line
    assert list((tmp_path / "runs" / "wandb").glob("offline-run-*")), "no offline W&B run where the line says"
