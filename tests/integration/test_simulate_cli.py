"""`swarmcast simulate` end to end: dataset, manifest, MLflow run, resume, ddp sharding, bad inputs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from swarmcast.core import keys
from swarmcast.data import DatasetError, load_episodes, read_manifest

REPO = Path(__file__).resolve().parents[2]
SWARMCAST = [sys.executable, "-m", "swarmcast.cli.main"]


def write_recipe(path: Path, steps: int = 6, train: int = 2, test: int = 1, **extra) -> Path:
    recipe = {"simulation": {"steps": steps, "splits": {"train": train, "test": test}, "shard_size": 1},
              "scenario": {"n_agents_range": [6, 7]}, **extra}
    path.write_text(yaml.safe_dump(recipe))
    return path


def run_cli(*args: str, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    """The real command in a fresh process (used where a process boundary matters)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run([*SWARMCAST, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


class InProcess:
    """``swarmcast.cli.main.main`` in this process (same code path, no interpreter start-up)."""

    def __init__(self, capsys, monkeypatch, cwd: Path) -> None:
        self.capsys, self.cwd = capsys, cwd
        monkeypatch.chdir(cwd)

    def __call__(self, *args: str) -> subprocess.CompletedProcess:
        from swarmcast.cli.main import main

        self.capsys.readouterr()
        code = main(list(args))
        out = self.capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out.out, out.err)


@pytest.fixture
def cli(capsys, monkeypatch, tmp_path):
    return InProcess(capsys, monkeypatch, tmp_path)


def test_simulate_writes_dataset_manifest_and_mlflow_run(tmp_path):
    recipe = write_recipe(tmp_path / "r.yaml")
    out = tmp_path / "ds"
    res = run_cli("simulate", "--config", str(recipe), "--out", str(out), "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "MLflow run" in res.stdout and str(out) in res.stdout
    manifest = read_manifest(out)
    assert manifest["status"] == "complete" and manifest["episodes"] == {"train": 2, "test": 1}
    assert manifest["versions"]["torch"] and "plugin:Oracle" in manifest["versions"]
    assert len(manifest["episode_stats"]) == 3
    train = load_episodes(out, "train")
    assert train[keys.AGENT_PLAN].shape[:2] == (2, 6) and train[keys.AGENT_PLAN].shape[-2:] == (16, 3)
    assert train[keys.AGENT_POS].shape[1] == 7
    assert train[keys.AGENT_NEIGHBOURS].shape[-1] == 4
    assert (tmp_path / "runs" / "mlflow.db").is_file()
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'runs' / 'mlflow.db'}")
    exp = client.get_experiment_by_name("swarmcast-simulate")
    (run,) = client.search_runs([exp.experiment_id])
    assert "train/cost/total" in run.data.metrics and run.data.tags["dataset_hash"] == manifest["config_hash"]
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id, "plots")}
    assert "plots/train_distance_over_time.png" in artifacts and "plots/train_top_view.png" in artifacts
    # a finished dataset is never overwritten silently
    before = (out / "manifest.json").stat().st_mtime_ns
    again = run_cli("simulate", "--config", str(recipe), "--out", str(out), "--no-progress", cwd=tmp_path)
    assert again.returncode == 0 and "already complete" in again.stdout
    assert (out / "manifest.json").stat().st_mtime_ns == before
    # another config into the same folder is refused, naming both hashes and the fix
    other = write_recipe(tmp_path / "other.yaml", steps=7)
    refused = run_cli("simulate", "--config", str(other), "--out", str(out), "--no-progress", cwd=tmp_path)
    assert refused.returncode == 2 and "another config" in refused.stderr and "--out" in refused.stderr


def test_killed_run_resumes_and_loses_at_most_the_shard_in_flight(tmp_path):
    recipe = write_recipe(tmp_path / "r.yaml", steps=12, train=4, test=0, tracking={"enabled": False})
    out = tmp_path / "ds"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([*SWARMCAST, "simulate", "--config", str(recipe), "--out", str(out), "--no-progress"],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                            start_new_session=True)
    marker = out / "shards" / "train" / "00000" / ".complete"
    deadline = time.time() + 300
    while not marker.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert marker.exists(), "the first shard never completed"
    assert read_manifest(out)["status"] == "in_progress"
    first_mtime = marker.stat().st_mtime_ns
    res = run_cli("simulate", "--config", str(recipe), "--out", str(out), "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert marker.stat().st_mtime_ns == first_mtime  # the finished shard was kept, not redone
    resumed = load_episodes(out, "train")
    fresh_out = tmp_path / "fresh"
    assert run_cli("simulate", "--config", str(recipe), "--out", str(fresh_out), "--no-progress",
                   cwd=tmp_path).returncode == 0
    fresh = load_episodes(fresh_out, "train")
    for key in (keys.AGENT_POS, keys.AGENT_PLAN, keys.AGENT_CONTROL_POINTS):
        assert torch.equal(resumed[key], fresh[key])


@pytest.mark.slow
def test_two_ddp_ranks_give_the_same_dataset_as_one(tmp_path):
    recipe = write_recipe(tmp_path / "r.yaml", steps=5, train=3, test=1, tracking={"enabled": False})
    one, two = tmp_path / "one", tmp_path / "two"
    assert run_cli("simulate", "--config", str(recipe), "--out", str(one), "--no-progress",
                   cwd=tmp_path).returncode == 0
    res = run_cli("simulate", "--config", str(recipe), "--out", str(two), "--devices", "2", "--strategy", "ddp",
                  "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    for split in ("train", "test"):
        a, b = load_episodes(one, split), load_episodes(two, split)
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), (split, key)


@pytest.mark.parametrize(
    ("recipe", "expected"),
    [
        ({"simulation": {"stepz": 3}}, "simulation.stepz"),
        ({"simulation": {"steps": "many"}}, "simulation.steps must be an integer"),
        ({"scenario": {"init": "grid"}}, "scenario.init"),
        ({"dmpc": {"r_min": -1}}, "r_min"),
        ({"bogus": 1}, "unknown key 'bogus'"),
    ],
)
def test_bad_recipes_name_the_field(cli, tmp_path, recipe, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(recipe))
    res = cli("simulate", "--config", str(path), "--out", str(tmp_path / "ds"))
    assert res.returncode == 2
    assert expected in res.stderr
    assert not (tmp_path / "ds").exists()


def test_impossible_gap_filter_is_a_clear_error(cli, tmp_path):
    recipe = write_recipe(tmp_path / "r.yaml", scenario={"gap_range": [20.0, 30.0]})
    res = cli("simulate", "--config", str(recipe), "--out", str(tmp_path / "ds"))
    assert res.returncode == 2 and "gap_range" in res.stderr


def test_missing_and_malformed_config(cli, tmp_path):
    res = cli("simulate", "--config", str(tmp_path / "nope.yaml"))
    assert res.returncode == 2 and "does not exist" in res.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("simulation: [unclosed\n")
    res = cli("simulate", "--config", str(bad))
    assert res.returncode == 2 and "not valid YAML" in res.stderr


def test_foreign_and_corrupt_datasets_are_refused(cli, tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    recipe = write_recipe(tmp_path / "r.yaml")
    res = cli("simulate", "--config", str(recipe), "--out", str(foreign))
    assert res.returncode == 2 and "not a swarmcast dataset" in res.stderr
    assert (foreign / "notes.txt").read_text() == "mine"  # nothing already there is lost
    with pytest.raises(DatasetError, match=r"no manifest\.json"):
        load_episodes(foreign)
    (foreign / "manifest.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(DatasetError, match="not a swarmcast dataset manifest"):
        load_episodes(foreign)
    (foreign / "manifest.json").write_text("{broken")
    with pytest.raises(DatasetError, match="corrupt"):
        load_episodes(foreign)


def test_deleted_shard_is_reported_with_the_fix(cli, tmp_path):
    recipe = write_recipe(tmp_path / "r.yaml", steps=3, train=2, test=0, tracking={"enabled": False})
    out = tmp_path / "ds"
    assert cli("simulate", "--config", str(recipe), "--out", str(out), "--no-progress").returncode == 0
    (out / "shards" / "train" / "00001" / ".complete").unlink()
    with pytest.raises(DatasetError, match="rerun `swarmcast simulate`"):
        load_episodes(out, "train")
