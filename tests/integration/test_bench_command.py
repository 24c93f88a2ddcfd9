"""``swarmcast bench``: the GPU check's script runs on the CPU at the tiny size (what CI can run), times
every stage, writes its JSON, and refuses ``--device cuda`` on a machine without CUDA in one line."""

import json
import os
import subprocess
import sys

import pytest
import torch

CLI = [sys.executable, "-m", "swarmcast.cli.main", "bench"]
STAGES = ("QP forward, batch 28", "QP forward + backward, batch 28", "closed-loop step, 2 scenarios",
          "closed-loop step, 2 scenarios, warm start", "KKT training step, batch 28")


@pytest.mark.slow
def test_bench_runs_every_stage_on_the_cpu_at_the_tiny_size(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run([*CLI, "--device", "cpu", "--size", "tiny", "--out", str(out)], capture_output=True,
                         text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert tuple(rows) == STAGES
    for stage, row in rows.items():
        assert isinstance(row["cpu_ms"], float) and row["cpu_ms"] > 0, (stage, row)
        assert f"| {stage} | {row['cpu_ms']:.3f} |" in res.stdout, res.stdout
    warm = rows["closed-loop step, 2 scenarios, warm start"]
    assert 0.0 < warm["warm_accepted"] <= 1.0 and warm["iterations"] >= 0.0, warm
    assert "warm_accepted" not in rows["closed-loop step, 2 scenarios"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_bench_on_cuda_without_a_device_is_one_clear_error(tmp_path, capsys):
    from conftest import run_cli

    rc, err = run_cli(capsys, tmp_path, "bench", "--device", "cuda", "--size", "tiny")
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "--device cuda" in err and "--device cpu" in err, err
