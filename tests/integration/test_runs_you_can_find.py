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
    from swarmcast.data.simulate import load_simulate_config
    from swarmcast.data.simulate_job import run_simulate

    root = tmp_path_factory.mktemp("runs_you_can_find")
    cfg = load_simulate_config(REPO / "recipes/tiny/simulate.yaml", out=str(root / "datasets/tiny"), steps=25)
    cfg.tracking.enabled = False
    run_simulate(cfg, show_progress=False)
    recipe = yaml.safe_load((REPO / "recipes/tiny/vae.yaml").read_text())
    recipe["__base__"] = str(REPO / "recipes/tiny/train_base.yaml")
    (root / "recipes" / "tiny").mkdir(parents=True)
    (root / "recipes/tiny/vae.yaml").write_text(yaml.safe_dump(recipe))
    return root


def swarmcast(work: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("swarmcast")
    full = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
    return subprocess.run([str(script), *args], cwd=work, capture_output=True, text=True, timeout=600, env=full)


def weights_hash(path: Path) -> str:
    from swarmcast.train.weights import load_checkpoint

    state = load_checkpoint(path)["state_dict"]
    return hashlib.sha256(b"".join(state[k].numpy().tobytes() for k in sorted(state))).hexdigest()


def test_fit_is_named_tagged_quiet_and_a_rerun_replaces_best(work: Path):
    import mlflow

    first = swarmcast(work, "fit", "--config", "recipes/tiny/vae.yaml")
    assert first.returncode == 0, first.stderr
    best = work / "runs/checkpoints/tiny/vae/best.ckpt"
    before = weights_hash(best)
    # Quiet: no Lightning banner or tip, one result line on stdout.
    assert "GPU available" not in first.stdout + first.stderr and "Tip:" not in first.stdout + first.stderr
    assert [line for line in first.stdout.splitlines() if line.startswith("fit tiny/vae:")]
    again = swarmcast(work, "fit", "--config", "recipes/tiny/vae.yaml", "--seed_everything", "7")
    assert again.returncode == 0, again.stderr
    assert not list(best.parent.glob("best-v*.ckpt"))  # no version counter: one name, the newest weights
    assert weights_hash(best) != before  # what an evaluation reads now are the new weights
    from swarmcast.train.weights import trained_predictor

    predictor, info = trained_predictor(work / "recipes/tiny/vae.yaml")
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
                         "--trainer.callbacks+=swarmcast.testing.MetricsToFile",
                         f"--trainer.callbacks.init_args.path={out}")
        assert done.returncode == 0, done.stderr[-3000:]
        results[devices] = yaml.safe_load(out.read_text())
    one, two = results[1], results[2]
    assert one.keys() == two.keys() and "val/ade" in one
    for key in one:
        assert two[key] == pytest.approx(one[key], rel=1e-5, abs=1e-7), key
