"""A cached closed-loop cell is stamped by its weights' content: weights rewritten with the same size
and the same (whole-second, or even nanosecond) modification time are other weights."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

from swarmcast.predictors.weights import weights_stamp


def _rewrite_keeping_size_and_time(path: Path, content: bytes) -> None:
    stat = path.stat()
    assert len(content) == stat.st_size
    path.write_bytes(content)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # the old time back, to the nanosecond
    assert path.stat().st_size == stat.st_size and int(path.stat().st_mtime) == int(stat.st_mtime)


def test_weights_rewritten_with_the_same_size_and_mtime_get_another_stamp(tmp_path: Path):
    weights = tmp_path / "best.ckpt"
    weights.write_bytes(b"A" * 4096)
    first = weights_stamp(weights)
    assert weights_stamp(weights) == first
    _rewrite_keeping_size_and_time(weights, b"B" * 4096)
    assert weights_stamp(weights) != first


def test_a_cell_flown_with_rewritten_weights_is_another_cell(tmp_path: Path):
    from conftest import scenario_dataset
    from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule

    dm = ScenarioDataModule(str(scenario_dataset(tmp_path)))
    module = ClosedLoopEval(row="CV", predictor={"class_path": "ConstantVelocity"}, output_dir=str(tmp_path / "cell"))
    module._trainer = SimpleNamespace(datamodule=dm, is_global_zero=True)
    module.prepare(dm)
    weights = tmp_path / "best.ckpt"
    weights.write_bytes(b"A" * 4096)
    module._info["checkpoint"] = str(weights)  # as if the cell's predictor was read from these weights
    first = module.cell_hash()
    _rewrite_keeping_size_and_time(weights, b"B" * 4096)
    module._cell_hash = None
    assert module.cell_hash() != first
