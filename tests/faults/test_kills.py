"""Commands stopped mid-run by a signal: one line, nothing finished lost, a rerun resumes; and a
checkpoint folder ``reproduce`` must retrain is moved aside, never deleted."""

import signal
import subprocess
import sys
import time

import pytest
import yaml


@pytest.mark.parametrize(("stop", "code", "line"), [
    (signal.SIGTERM, 143, "terminated by SIGTERM; rerun the same command to resume"),
    (signal.SIGINT, 130, "interrupted; rerun the same command to resume"),
])
def test_simulate_stopped_by_a_signal_says_one_line_and_resumes(tmp_path, stop, code, line):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({"simulation": {"steps": 20, "splits": {"train": 2}, "shard_size": 1},
                                      "scenario": {"n_agents_range": [6, 7]}, "tracking": {"enabled": False}}))
    out = tmp_path / "ds"
    command = [sys.executable, "-m", "swarmcast.cli.main", "simulate", "--config", str(recipe), "--out", str(out),
               "--no-progress"]
    proc = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = out / "shards" / "train" / "00000" / ".complete"
    deadline = time.time() + 300
    while not first.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(stop)
    _, err = proc.communicate(timeout=120)
    assert first.exists()
    assert proc.returncode == code, err
    assert "Traceback" not in err and line in err
    before = first.stat().st_mtime_ns
    res = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert first.stat().st_mtime_ns == before  # the shard finished before the signal was kept


def test_reproduce_moves_a_folder_it_must_retrain_aside_with_its_files(tmp_path):
    from swarmcast.experiments.reproduce import backup

    folder = tmp_path / "runs/checkpoints/small/eg"
    folder.mkdir(parents=True)
    (folder / "best.ckpt").write_bytes(b"weights trained by hand")
    moved = backup(folder)
    assert not folder.exists()
    assert moved.parent == folder.parent and moved.name.startswith("eg.bak-")
    assert (moved / "best.ckpt").read_bytes() == b"weights trained by hand"
