"""Runs you can find: training runs are named after their recipe and tagged (recipe, seed, dataset
hash, git sha, plugin versions); rerunning ``fit`` replaces ``best.ckpt`` (what later steps read);
validation metrics of two DDP ranks equal one process's; output stays quiet."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    from conftest import simulate_short_tiny

    root = simulate_short_tiny(tmp_path_factory.mktemp("runs_you_can_find"))
    recipe = yaml.safe_load((REPO / "recipes/tiny/vae.yaml").read_text())
    recipe["__base__"] = str(REPO / "recipes/tiny/train_base.yaml")
    recipe.setdefault("trainer", {})["max_epochs"] = 3  # what is tested is naming and tags, not accuracy
    (root / "recipes" / "tiny").mkdir(parents=True)
    (root / "recipes/tiny/vae.yaml").write_text(yaml.safe_dump(recipe))
    return root


def swarmcast(work: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """The ``swarmcast`` command in ``work``, with tests/ on ``PYTHONPATH`` (for ``metrics_to_file``)."""
    script = Path(sys.executable).with_name("swarmcast")
    path = os.pathsep.join(p for p in (str(REPO / "tests"), os.environ.get("PYTHONPATH", "")) if p)
    full = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=path, **(env or {}))
    return subprocess.run([str(script), *args], cwd=work, capture_output=True, text=True, timeout=600, env=full)


def weights_hash(path: Path) -> str:
    from swarmcast.predictors.weights import load_checkpoint

    state = load_checkpoint(path)["state_dict"]
    return hashlib.sha256(b"".join(state[k].numpy().tobytes() for k in sorted(state))).hexdigest()


def test_fit_is_named_tagged_quiet_and_a_rerun_replaces_best(work: Path, monkeypatch):
    import mlflow

    first = swarmcast(work, "fit", "--config", "recipes/tiny/vae.yaml")
    assert first.returncode == 0, first.stderr
    best = work / "runs/checkpoints/tiny/vae/best.ckpt"
    before = weights_hash(best)
    # Quiet: no Lightning banner or tip, one result line on stdout.
    printed = first.stdout + first.stderr
    for noise in ("GPU available", "Tip:", "INFO mlflow", "Creating initial MLflow", "not found. Creating it"):
        assert noise not in printed, noise
    assert [line for line in first.stdout.splitlines() if line.startswith("fit tiny/vae:")]
    again = swarmcast(work, "fit", "--config", "recipes/tiny/vae.yaml", "--seed_everything", "7")
    assert again.returncode == 0, again.stderr
    assert not list(best.parent.glob("best-v*.ckpt"))  # no version counter: one name, the newest weights
    assert weights_hash(best) != before  # what an evaluation reads now are the new weights
    from swarmcast.predictors.weights import trained_predictor

    monkeypatch.chdir(work)  # the recipe's paths are relative to where it is run
    _, info = trained_predictor(work / "recipes/tiny/vae.yaml")
    assert info["checkpoint"].endswith("best.ckpt")
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{work / 'runs' / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("swarmcast-train").experiment_id],
                              order_by=["attributes.start_time ASC"])
    assert [r.info.run_name for r in runs] == ["tiny/vae", "tiny/vae"]  # named after the recipe, not random
    tags = runs[-1].data.tags
    assert tags["recipe"] == "recipes/tiny/vae.yaml" and tags["seed"] == "7"
    assert len(tags["dataset_hash"]) == 16 and tags["git_sha"]
    assert tags["plugin.VAE"].startswith("swarmcast==")


def test_two_ddp_ranks_log_the_validation_metrics_of_one(work: Path):
    ckpt = work / "runs/checkpoints/tiny/vae/best.ckpt"
    if not ckpt.is_file():
        assert swarmcast(work, "fit", "--config", "recipes/tiny/vae.yaml").returncode == 0
    results = {}
    for devices in (1, 2):
        out = work / f"val_{devices}.yaml"
        done = swarmcast(work, "validate", "--config", "recipes/tiny/vae.yaml", "--ckpt_path", str(ckpt),
                         "--trainer.devices", str(devices), "--trainer.strategy", "ddp" if devices > 1 else "auto",
                         "--trainer.limit_val_batches", "1.0", "--trainer.logger", "false",
                         # z = μ: a sampled message would draw different noise on each rank
                         "--model.predictor.init_args.deterministic_message", "true",
                         "--trainer.callbacks+=metrics_to_file.MetricsToFile",
                         f"--trainer.callbacks.init_args.path={out}")
        assert done.returncode == 0, done.stderr[-3000:]
        results[devices] = yaml.safe_load(out.read_text())
    one, two = results[1], results[2]
    assert one.keys() == two.keys() and "val/ade" in one
    for key in one:
        assert two[key] == pytest.approx(one[key], rel=1e-5, abs=1e-7), key


def _tag_files(runs: Path) -> list[dict]:
    import json

    return [json.loads(p.read_text()) for p in sorted(runs.glob("wandb/offline-run-*/files/swarmcast-tags.json"))]


def test_wandb_offline_fit_and_sweep_carry_our_tags_and_tables_read_the_records(work: Path):
    pytest.importorskip("wandb")
    env = {"WANDB_MODE": "offline"}
    fit = swarmcast(work, "fit", "--config", "recipes/tiny/vae.yaml", "--tracker", "wandb", env=env)
    assert fit.returncode == 0, fit.stderr[-3000:]
    assert not (work / "runs" / "mlruns").exists() and not list((work / "runs").glob("mlruns*"))
    trained = [t for t in _tag_files(work / "runs") if t.get("job") == "train"]
    assert trained and trained[-1]["recipe"] == "recipes/tiny/vae.yaml" and trained[-1]["plugin.VAE"]
    sweep = {"sweep": "custom_pair", "preset": "mine", "dataset": "datasets/tiny", "scenarios_per_batch": 1,
             "output_dir": "runs/eval/mine", "tracker": "wandb", "defaults": {"steps": 10},
             "cells": [{"label": "oracle", "reference": True, "predictor": {"class_path": "Oracle"}},
                       {"label": "cv over loss", "predictor": {"class_path": "ConstantVelocity"},
                        "channels": [{"class_path": "Lossy", "init_args": {"p_loss": 0.5}}]}]}
    (work / "custom.yaml").write_text(yaml.safe_dump(sweep))
    done = swarmcast(work, "sweep", "--config", "custom.yaml", env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    cells = {t["cell"]: t for t in _tag_files(work / "runs") if t.get("sweep") == "custom_pair" and "cell" in t}
    assert set(cells) == {"oracle", "cv over loss"}
    assert cells["cv over loss"]["channel.p_loss"] == "0.5" and cells["cv over loss"]["tracker"] == "wandb"
    assert "Sweep custom_pair" in done.stdout and "| cv over loss | 1 |" in done.stdout  # its own table
    table = swarmcast(work, "tables", "--sweep", "custom_pair")
    assert table.returncode == 0 and "| oracle | 1 |" in table.stdout


def test_a_missing_tracker_fails_before_any_work(work: Path, tmp_path: Path):
    bad = swarmcast(tmp_path, "simulate", "--config", str(REPO / "recipes/tiny/simulate.yaml"), "--out",
                    str(tmp_path / "ds"), "--tracking-uri", "http://127.0.0.1:9/")
    assert bad.returncode == 2 and "does not answer" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "ds").exists()  # nothing simulated
