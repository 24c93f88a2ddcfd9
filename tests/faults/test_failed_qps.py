"""A dataset whose every QP failed is not the oracle's: simulate ends in one line with the counts, exit 2,
and the dataset stays in progress (it used to be "complete", exit 0). Run for real: a cost weight so
large (finite, so the config accepts it) that no QP of the episode solves."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

RECIPE = ("simulation: {steps: 5, splits: {train: 1}, shard_size: 1}\ntracking: {enabled: false}\n"
          "scenario: {n_agents_range: [3, 3]}\ndmpc: {q_eft: 1.0e308}\n")


def simulate(tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmcast.cli", "simulate", "--config", "sim.yaml", "--out", "ds",
                           "--no-progress"], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_a_dataset_in_which_every_qp_failed_is_not_complete(tmp_path: Path):
    (tmp_path / "sim.yaml").write_text(RECIPE)
    for _ in range(2):  # the rerun finds the shards done and refuses again, it does not mark them complete
        done = simulate(tmp_path)
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        assert done.returncode == 2, done.stderr[-2000:]
        assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
        assert "1 episodes have every QP failed" in lines[0] and "15 of 15 QPs failed" in lines[0], lines[0]
        assert "not marked complete" in lines[0] and lines[0].startswith("swarmcast simulate: ds: ")
        assert json.loads((tmp_path / "ds" / "manifest.json").read_text())["status"] == "in_progress"
