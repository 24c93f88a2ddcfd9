"""``swarmcast test`` of a closed-loop recipe: bad input is one line and exit 2 before any work (it was a
``ValueError`` traceback for ``scenarios_per_batch: 0``, and ``--ckpt_path`` went to Lightning's own
``torch.load`` of whatever file it named)."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import run_cli, scenario_dataset

RECIPE = """__task__: closed_loop
trainer: {accelerator: cpu, devices: 1}
model:
  row: Oracle
  predictor: {class_path: Oracle}
  output_dir: ${cwd}/runs/eval/oracle
data:
  dataset: ${cwd}/datasets/scenarios
  scenarios_per_batch: 1
"""


def _lines(err: str) -> list[str]:
    return [line for line in err.strip().splitlines() if line.strip()]


@pytest.mark.parametrize("value", ["0", "-3"])
def test_no_scenarios_per_batch_is_one_line_naming_the_field(capsys, tmp_path: Path, value: str):
    scenario_dataset(tmp_path)
    (tmp_path / "cl.yaml").write_text(RECIPE)
    rc, err = run_cli(capsys, tmp_path, "test", "--config", "cl.yaml", "--data.scenarios_per_batch", value)
    assert rc == 2 and len(_lines(err)) == 1 and "Traceback" not in err, err
    assert "data.scenarios_per_batch must be an integer >= 1" in err and f"got {value}" in err
    assert not (tmp_path / "runs" / "eval" / "oracle").exists()  # refused before any episode


def test_a_ckpt_path_is_refused_naming_model_checkpoint_and_the_file_is_never_loaded(capsys, tmp_path: Path):
    scenario_dataset(tmp_path)
    (tmp_path / "cl.yaml").write_text(RECIPE)
    hostile = tmp_path / "hostile.ckpt"
    hostile.write_bytes(b"not a checkpoint at all")
    rc, err = run_cli(capsys, tmp_path, "test", "--config", "cl.yaml", "--ckpt_path", hostile)
    assert rc == 2 and len(_lines(err)) == 1 and "Traceback" not in err, err
    assert f"--model.checkpoint {hostile}" in err
    assert not (tmp_path / "runs" / "eval" / "oracle").exists()


def test_an_unknown_model_key_is_one_line_with_the_close_name_and_the_valid_keys(capsys, tmp_path: Path):
    scenario_dataset(tmp_path)
    typo = RECIPE.replace("  row: Oracle\n", "  row: Oracle\n  contoller: {class_path: DMPC}\n")
    (tmp_path / "cl.yaml").write_text(typo)
    rc, err = run_cli(capsys, tmp_path, "test", "--config", "cl.yaml")
    lines = _lines(err)
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err and "usage" not in err, err
    assert "model: unknown key 'contoller' (did you mean 'controller'?)" in lines[0] and "valid keys: row," in lines[0]
    assert not (tmp_path / "runs" / "eval" / "oracle").exists()
