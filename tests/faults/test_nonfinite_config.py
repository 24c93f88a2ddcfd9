"""A config number that YAML reads as inf or NaN (``.inf``, ``.nan``, ``1.0e400``) is refused before any
work: one line naming the recipe, the field and the fix, exit 2 (it used to give a traceback, a NaN
conversion error or a "complete" dataset of failed QPs)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import run_cli

BASE = {"simulation": {"steps": 2, "splits": {"train": 1}}, "tracking": {"enabled": False}}


def one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(("section", "field", "text"), [
    ("sensing", "sigma", ".inf"), ("model", "dt", ".inf"), ("scenario", "goal", "[.inf, 0.0, 0.0]"),
    ("scenario", "min_spacing", ".nan"), ("dmpc", "q_eft", "1.0e400"), ("dmpc", "q_eft", "-.inf"),
])
def test_a_non_finite_number_is_one_line_naming_the_file_and_field(capsys, tmp_path: Path, section, field, text):
    recipe = tmp_path / "sim.yaml"
    recipe.write_text(yaml.safe_dump(BASE) + f"{section}:\n  {field}: {text}\n")
    rc, err = run_cli(capsys, tmp_path, "simulate", "--config", recipe, "--out", tmp_path / "ds", "--no-progress")
    line = one_line(err)
    assert rc == 2
    assert str(recipe) in line and f"{section}.{field}" in line and "not a finite number" in line
    assert "write a finite value" in line
    assert not (tmp_path / "ds").exists()  # refused before any work


def test_the_terminal_shows_the_one_line(tmp_path: Path):
    recipe = tmp_path / "sim.yaml"
    recipe.write_text(yaml.safe_dump(BASE) + "dmpc:\n  q_eft: 1.0e400\n")
    done = subprocess.run([sys.executable, "-m", "swarmcast.cli", "simulate", "--config", str(recipe), "--out",
                           str(tmp_path / "ds"), "--no-progress"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2, done.stderr
    assert "dmpc.q_eft = inf is not a finite number" in one_line(done.stderr)
