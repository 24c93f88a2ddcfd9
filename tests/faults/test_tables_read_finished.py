"""``swarmcast tables`` reads only sweeps that finished, and says which run it read: a sweep killed
with SIGKILL mid-cell never reaches a table; rerun, it finishes and the table names its record, the
commit and the code fingerprint that wrote it. Real processes, a real sweep, a real SIGKILL."""

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

CLI = [sys.executable, "-m", "swarmcast.cli.main"]


def tables(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, "tables", "--sweep", "killed"], cwd=root, capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)


@pytest.mark.slow
def test_a_sigkilled_sweep_is_never_read_and_the_finished_rerun_is_named(tmp_path):
    from conftest import scenario_dataset
    from swarmcast.core.fingerprint import code_fingerprint

    scenario_dataset(tmp_path, test_seeds=(100000, 100001, 100002))
    sweep = {"sweep": "killed", "preset": "mine", "dataset": "datasets/scenarios", "scenarios_per_batch": 1,
             "output_dir": "runs/eval/mine", "defaults": {"steps": 40},
             "cells": [{"label": "oracle", "reference": True, "predictor": {"class_path": "Oracle"}},
                       {"label": "cv", "predictor": {"class_path": "ConstantVelocity"}}]}
    (tmp_path / "killed.yaml").write_text(yaml.safe_dump(sweep))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([*CLI, "sweep", "--config", "killed.yaml"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    episodes = tmp_path / "runs/eval/mine/cells"
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline and not list(episodes.glob("*/episodes/*.pt")):
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be killed: " + proc.stderr.read()[-1500:]
    proc.kill()  # mid-cell: the first episode is written, the sweep's record is not
    proc.wait()

    before = tables(tmp_path)
    assert "no finished run of sweep 'killed'" in before.stdout, before.stdout + before.stderr
    assert "| oracle |" not in before.stdout

    rerun = subprocess.run([*CLI, "sweep", "--config", "killed.yaml"], cwd=tmp_path, capture_output=True, text=True,
                           env=env, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    after = tables(tmp_path)
    assert after.returncode == 0, after.stderr[-2000:]
    record = (tmp_path / "runs/eval/mine/killed/record.json").resolve()
    read = [line for line in after.stdout.splitlines() if line.startswith("Read for killed:")]
    assert len(read) == 1, after.stdout
    match = re.fullmatch(r"Read for killed: seed 0 (\S+) \(finished (\S+), commit (\S+), code (\w+)\)", read[0])
    assert match, read[0]
    assert Path(match[1]) == record
    assert match[4] == code_fingerprint()
    assert match[3] != "unknown"
    assert "| oracle | 1 |" in after.stdout and "| cv | 1 |" in after.stdout
