"""``scenarios_per_batch: 0`` in a sweep is one line naming the recipe and the field, exit 2 (it was a
traceback from the data module, after the sweep had started)."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import run_cli


@pytest.mark.parametrize("value", [0, -1])
def test_a_sweep_with_no_scenarios_per_batch_is_one_line(capsys, tmp_path: Path, value: int):
    from conftest import scenario_dataset

    scenario_dataset(tmp_path)
    recipe = tmp_path / "sw.yaml"
    recipe.write_text(f"sweep: s\ndataset: datasets/scenarios\nscenarios_per_batch: {value}\n"
                      "cells:\n- {label: cv, predictor: {class_path: ConstantVelocity}}\n")
    rc, err = run_cli(capsys, tmp_path, "sweep", "--config", recipe)
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(recipe) in lines[0] and "scenarios_per_batch must be >= 1" in lines[0] and f"got {value}" in lines[0]
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("*.pt"))
