"""Damaged, foreign and half-finished datasets: refused by name on load, repaired by a rerun of
``simulate`` (exactly the damaged shards), and a kill while finalising loses nothing."""

import json
import os
import shutil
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
from swarmcast.data.shards import COMPLETE, shard_dir

SWARMCAST = [sys.executable, "-m", "swarmcast.cli.main"]


def write_recipe(path: Path, seed: int = 0, tracking: bool = False) -> Path:
    recipe = {"simulation": {"steps": 4, "splits": {"train": 3}, "shard_size": 1, "seed": seed},
              "scenario": {"n_agents_range": [6, 7]}, "tracking": {"enabled": tracking}}
    path.write_text(yaml.safe_dump(recipe))
    return path


def simulate(recipe: Path, out: Path, capsys) -> str:
    """``swarmcast simulate`` in this process; returns its stdout (asserts rc 0)."""
    from swarmcast.cli.main import main

    capsys.readouterr()
    code = main(["simulate", "--config", str(recipe), "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return captured.out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Two intact datasets of the same shapes (scenario seeds 0 and 7): ``(recipe, root, other)``."""
    from swarmcast.cli.main import main

    base = tmp_path_factory.mktemp("datasets")
    recipe, other_recipe = write_recipe(base / "a.yaml"), write_recipe(base / "b.yaml", seed=7)
    assert main(["simulate", "--config", str(recipe), "--out", str(base / "a"), "--no-progress"]) == 0
    assert main(["simulate", "--config", str(other_recipe), "--out", str(base / "b"), "--no-progress"]) == 0
    return recipe, base / "a", base / "b"


@pytest.fixture
def dataset(built, tmp_path):
    """A fresh copy of dataset ``a`` for one test to damage, with its recipe and the intact original."""
    recipe, root, _ = built
    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    return recipe, copy, root


def biggest_file(shard: Path) -> Path:
    return max((p for p in shard.rglob("*.memmap")), key=lambda p: p.stat().st_size)


def assert_same_episodes(a: Path, b: Path) -> None:
    x, y = load_episodes(a, "train"), load_episodes(b, "train")
    for key in (keys.AGENT_POS, keys.AGENT_PLAN, keys.SCENARIO_SEED):
        assert torch.equal(x[key], y[key]), key


def test_a_truncated_shard_is_refused_not_read_as_zeros_and_the_evidence_is_kept(dataset):
    _, root, _ = dataset
    victim = biggest_file(shard_dir(root, "train", 1))
    size = victim.stat().st_size
    with open(victim, "r+b") as handle:
        handle.truncate(size // 2)
    with pytest.raises(DatasetError, match=r"00001 is unusable: its files do not match their checksum"):
        load_episodes(root, "train")
    assert victim.stat().st_size == size // 2  # the failed read did not grow the file back


def test_an_edited_byte_is_refused(dataset):
    _, root, _ = dataset
    victim = biggest_file(shard_dir(root, "train", 0))
    with open(victim, "r+b") as handle:
        handle.seek(8)
        byte = handle.read(1)
        handle.seek(8)
        handle.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(DatasetError, match="checksum"):
        load_episodes(root, "train")


def test_a_shard_copied_from_another_dataset_of_the_same_shapes_is_refused(dataset, built):
    _, root, _ = dataset
    other = built[2]
    target = shard_dir(root, "train", 2)
    shutil.rmtree(target)
    shutil.copytree(shard_dir(other, "train", 2), target)
    with pytest.raises(DatasetError, match="belongs to another dataset"):
        load_episodes(root, "train")
    # Its marker rewritten to claim this dataset: the seeds still give it away.
    marker = json.loads((target / COMPLETE).read_text())
    marker["dataset"] = read_manifest(root)["config_hash"]
    (target / COMPLETE).write_text(json.dumps(marker))
    with pytest.raises(DatasetError, match="holds the scenarios"):
        load_episodes(root, "train")
    # And a marker forged to the right seeds over the foreign data: the episodes' own seeds.
    marker["seeds"] = read_manifest(root)["seeds"]["train"][2:3]
    (target / COMPLETE).write_text(json.dumps(marker))
    with pytest.raises(DatasetError, match=r"holds the scenarios|checksum"):
        load_episodes(root, "train")


def test_simulate_repairs_exactly_the_damaged_shards_and_keeps_them_aside(dataset, capsys):
    recipe, root, original = dataset
    with open(biggest_file(shard_dir(root, "train", 1)), "r+b") as handle:
        handle.truncate(10)
    (shard_dir(root, "train", 2) / COMPLETE).unlink()  # a lost marker in a dataset marked complete
    intact = (shard_dir(root, "train", 0) / COMPLETE).stat().st_mtime_ns
    out = simulate(recipe, root, capsys)
    assert "train/00001" in out and "checksum" in out and "train/00002" in out and "simulating it again" in out
    assert (shard_dir(root, "train", 0) / COMPLETE).stat().st_mtime_ns == intact  # untouched
    kept = sorted(p.name for p in (root / "shards" / "train").glob(".damaged-*"))
    assert [name[:14] for name in kept] == [".damaged-00001", ".damaged-00002"]
    assert read_manifest(root)["status"] == "complete"
    assert_same_episodes(root, original)  # the repaired shards are the ones a fresh run writes
    assert "simulating it again" not in simulate(recipe, root, capsys)  # and now it is whole


def test_a_kill_while_finalising_leaves_the_dataset_unfinished_and_a_rerun_finishes_it(tmp_path):
    """SIGKILL once every shard is written but before the report is: the manifest must not say
    complete (it did: a rerun then said "already complete" and the report was never written)."""
    recipe = write_recipe(tmp_path / "r.yaml", tracking=True)
    out = tmp_path / "ds"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    command = [*SWARMCAST, "simulate", "--config", str(recipe), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                            start_new_session=True)
    report = out / "report"
    deadline = time.time() + 300
    while not report.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert report.exists(), "the run never reached its report"
    assert read_manifest(out)["status"] != "complete"
    res = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    assert read_manifest(out)["status"] == "complete"
    assert (report / "train_top_view.png").is_file() and (report / "config.yaml").is_file()


def _edit_manifest(root: Path, rehash: bool) -> None:
    from swarmcast.core.config import config_hash
    from swarmcast.data.manifest import CONFIG_SECTIONS

    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["config"]["dmpc"]["q_eft"] = 7.0  # not what simulated these episodes
    if rehash:  # and its hash made to match: the shards' markers still hold the original
        manifest["config_hash"] = config_hash({k: manifest["config"][k] for k in CONFIG_SECTIONS})
    path.write_text(json.dumps(manifest))


@pytest.mark.parametrize("rehash", [False, True], ids=["config only", "config and its hash"])
def test_an_edited_manifest_config_is_refused_on_load(dataset, capsys, rehash):
    from swarmcast.cli.main import main

    recipe, root, _ = dataset
    _edit_manifest(root, rehash)
    expected = "is not the one its shards were written with" if rehash else "does not hash to its config_hash"
    with pytest.raises(DatasetError, match=expected):
        load_episodes(root, "train")
    capsys.readouterr()
    assert main(["simulate", "--config", str(recipe), "--out", str(root), "--no-progress"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and str(root / "manifest.json") in lines[0] and expected in lines[0], lines
    assert "the manifest was edited; restore the manifest.json" in lines[0]


@pytest.mark.parametrize("damage", ["zero-filled", "foreign"])
def test_a_legacy_ok_marker_does_not_switch_the_shard_checks_off(dataset, built, capsys, damage):
    recipe, root, original = dataset
    target = shard_dir(root, "train", 1)
    if damage == "zero-filled":
        for file in target.rglob("*.memmap"):
            file.write_bytes(bytes(file.stat().st_size))
    else:  # the same shard of a dataset of other scenarios
        shutil.rmtree(target)
        shutil.copytree(shard_dir(built[2], "train", 1), target)
    (target / COMPLETE).write_text("ok\n")  # the one-word marker of datasets written before checksums
    with pytest.raises(DatasetError, match="legacy one-word 'ok' without a checksum"):
        load_episodes(root, "train")
    out = simulate(recipe, root, capsys)  # the rerun moves it aside and simulates it again
    assert "train/00001" in out and "simulating it again" in out
    assert_same_episodes(root, original)
    assert json.loads((target / COMPLETE).read_text())["sha256"]  # a checksummed marker now
