"""``swarmcast fit|test`` faults: a damaged, hostile or foreign ``--ckpt_path``, an MLflow server that
does not answer, two fits into one checkpoint folder, and weights trained on ``--data.dataset`` flown
on other scenarios. Real subprocesses of the CLI, real files, a real sqlite store."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
CLI = [str(Path(sys.executable).with_name("swarmcast"))]  # the installed command
SHORT = ["--trainer.max_epochs", "1", "--trainer.limit_train_batches", "1", "--trainer.limit_val_batches", "1"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def swarmcast(cwd: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True, env=ENV, timeout=timeout)


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err[-3000:]
    return lines[0]


class RunsCode:
    """Unpickled with ``weights_only=False``, this would create ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _damaged(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind}.ckpt"
    if kind == "text":
        path.write_text("hello, I am not a checkpoint\n")
    elif kind == "truncated":
        torch.save({"state_dict": {"predictor.w": torch.zeros(1000)}, "swarmcast_predictor": "VAE"}, path)
        path.write_bytes(path.read_bytes()[:2000])
    else:  # hostile
        torch.save({"state_dict": {"predictor.w": RunsCode(tmp_path / "code-ran")}}, path)
    return path


@pytest.mark.parametrize(("kind", "command"), [("text", "fit"), ("truncated", "fit"), ("hostile", "fit"),
                                               ("hostile", "test")])
def test_a_damaged_or_hostile_ckpt_path_is_one_line_before_lightning_loads_it(tmp_path, kind, command):
    ckpt = _damaged(tmp_path, kind)
    res = swarmcast(tmp_path, command, "--config", str(REPO / "recipes/tiny/vae.yaml"), "--ckpt_path", str(ckpt))
    assert res.returncode == 2, res.stderr[-3000:]
    line = one_line(res.stderr)
    assert f"--ckpt_path: {ckpt}" in line
    assert {"text": "is not a checkpoint", "truncated": "may be truncated",
            "hostile": "will not run code"}[kind] in line
    assert not (tmp_path / "code-ran").exists()  # the pickle's code never ran


@pytest.mark.parametrize("kind", ["text", "truncated"])
def test_every_other_path_that_loads_a_checkpoint_says_one_line(tmp_path, kind):
    """``model.init_from`` and a sweep cell's / closed-loop recipe's checkpoint (KeyError 101 before)."""
    import yaml

    from swarmcast.predictors.weights import CheckpointError, build_predictor, trained_predictor
    from swarmcast.train.task import PredictionTask

    ckpt = _damaged(tmp_path, kind)
    with pytest.raises(CheckpointError, match=r"model\.init_from") as init_from:
        PredictionTask(build_predictor({"class_path": "VAE", "init_args": {"latent_dim": 4, "hidden": 8}}),
                       init_from=str(ckpt))
    recipe = tmp_path / "vae.yaml"
    recipe.write_text(yaml.safe_dump({"__base__": str(REPO / "recipes/tiny/vae.yaml")}))
    with pytest.raises(CheckpointError) as cell:
        trained_predictor(recipe, ckpt)
    for err in (init_from.value, cell.value):
        assert str(ckpt) in str(err) and "\n" not in str(err)


def _finished_run(root: Path) -> str:
    from swarmcast.core.store import prepare_store
    from swarmcast.core.tracking import StoreClient, default_tracking_uri

    uri = default_tracking_uri(root / "runs")
    exp = prepare_store(uri, "swarmcast-train")
    client = StoreClient(uri)
    run = client.create_run(exp, run_name="tiny/vae")
    client.set_terminated(run.info.run_id, "FINISHED")
    return run.info.run_id


def _status(root: Path, run_id: str) -> str:
    from swarmcast.core.tracking import StoreClient, default_tracking_uri

    return StoreClient(default_tracking_uri(root / "runs")).get_run(run_id).info.status


@pytest.mark.parametrize("command", ["fit", "test"])
def test_a_ckpt_path_of_another_predictor_is_refused_and_its_finished_run_stays_finished(tmp_path, command):
    from swarmcast.predictors.weights import PREDICTOR_TAG, RUN_ID_TAG

    run_id = _finished_run(tmp_path)
    ckpt = tmp_path / "vae.ckpt"
    torch.save({"state_dict": {}, PREDICTOR_TAG: "VAE", RUN_ID_TAG: run_id, "epoch": 3}, ckpt)
    res = swarmcast(tmp_path, command, "--config", str(REPO / "recipes/tiny/eg.yaml"), "--ckpt_path", str(ckpt))
    assert res.returncode == 2, res.stderr[-3000:]
    line = one_line(res.stderr)
    assert f"--ckpt_path: {ckpt} holds a VAE predictor" in line and "builds EvolveGCN" in line
    assert _status(tmp_path, run_id) == "FINISHED"


def test_a_fit_against_an_mlflow_server_that_does_not_answer_is_one_line_at_once(tmp_path):
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    uri = f"http://127.0.0.1:{port}"
    t0 = time.time()
    res = swarmcast(tmp_path, "fit", "--config", str(REPO / "recipes/tiny/vae.yaml"),
                    "--trainer.logger.init_args.tracking_uri", uri, timeout=200)
    took = time.time() - t0
    assert res.returncode == 2, res.stderr[-3000:]
    assert f"the tracking URI {uri} does not answer" in one_line(res.stderr)
    assert took < 150, took  # the startup of a loaded box; MLflow's own retries took 255 s more


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    from conftest import simulate_short_tiny

    return simulate_short_tiny(tmp_path_factory.mktemp("fit"))


@pytest.mark.slow
def test_a_second_fit_into_a_held_checkpoint_folder_is_refused_and_a_dead_holder_s_lock_is_taken_over(tiny):
    from swarmcast.train.checkpoint_lock import LOCK_NAME

    root = tiny / "lock"
    shutil.copytree(tiny / "datasets", root / "datasets")
    folder = root / "runs/checkpoints/tiny/vae"
    lock = folder / LOCK_NAME
    recipe = ["--config", str(REPO / "recipes/tiny/vae.yaml")]
    first = subprocess.Popen([*CLI, "fit", *recipe, "--trainer.max_epochs", "100000", "--trainer.limit_train_batches",
                              "1", "--trainer.limit_val_batches", "1"], cwd=root, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and first.poll() is None and not (
                lock.is_file() and lock.read_text().strip() == str(first.pid)):
            time.sleep(0.2)
        assert first.poll() is None, first.communicate()[1][-3000:]
        second = swarmcast(root, "fit", *recipe, *SHORT)
        assert second.returncode == 2, second.stderr[-3000:]
        line = one_line(second.stderr)
        assert f"checkpoint folder {folder} is in use" in line and f"pid {first.pid}" in line
    finally:
        first.send_signal(signal.SIGKILL)  # dies holding the lock: its file stays, naming a dead pid
        first.communicate(timeout=60)
    assert lock.read_text().strip() == str(first.pid)
    again = swarmcast(root, "fit", *recipe, *SHORT)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (folder / "best.ckpt").is_file() and not lock.exists()  # released (and removed) at exit


@pytest.mark.slow
def test_weights_fit_on_another_data_dataset_are_refused_on_the_recipe_s_scenarios(tiny, monkeypatch):
    """``--data.dataset`` on the command line: the checkpoint records the dataset fit used, and the
    closed loop checks that one, not the recipe's ``data.dataset`` (which matched: a silent pass)."""
    from swarmcast.core.config import config_hash
    from swarmcast.data.manifest import CONFIG_SECTIONS, DatasetError, read_manifest, write_manifest
    from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule
    from swarmcast.predictors.weights import DATASET_TAG, load_checkpoint

    root = tiny / "regime"
    shutil.copytree(tiny / "datasets", root / "datasets")
    other = root / "datasets/other"
    shutil.copytree(root / "datasets/tiny", other)
    manifest = read_manifest(other)
    manifest["config"]["channel"]["init_args"]["comm_range"] = 3.5  # another regime (the samples as they were)
    # sealed again on purpose (a dataset of another regime, not an edited one): the config's new hash
    # in the manifest and in every shard marker
    sealed = config_hash({k: manifest["config"][k] for k in CONFIG_SECTIONS if k in manifest["config"]})
    manifest["config_hash"] = sealed
    for marker in other.glob("shards/*/[0-9]*/.complete"):
        marker.write_text(json.dumps({**json.loads(marker.read_text()), "dataset": sealed}) + "\n")
    write_manifest(other, manifest)
    recipe = REPO / "recipes/tiny/vae.yaml"
    res = swarmcast(root, "fit", "--config", str(recipe), "--data.dataset", "datasets/other", *SHORT)
    assert res.returncode == 0, res.stderr[-3000:]
    best = root / "runs/checkpoints/tiny/vae/best.ckpt"
    assert load_checkpoint(best)[DATASET_TAG]["path"] == str(other.resolve())
    monkeypatch.chdir(root)  # the recipe's relative paths: data.dataset is datasets/tiny, the scenarios flown
    with pytest.raises(DatasetError, match=f"was trained on {other.resolve()}, whose channel settings differ"):
        ClosedLoopEval(row="VAE", recipe=str(recipe), checkpoint=str(best)).prepare(
            ScenarioDataModule(str(root / "datasets/tiny")))
    ClosedLoopEval(row="VAE", recipe=str(recipe), checkpoint=str(best)).prepare(ScenarioDataModule(str(other)))
