"""Damaged files of a closed-loop folder (a truncated episode, ``summary.json`` or ``cell.json``, e.g. a
killed run or a full disk) are named, moved aside (never deleted) and recomputed on the rerun, instead of
a traceback."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory) -> Path:
    from conftest import scenario_dataset

    return scenario_dataset(tmp_path_factory.mktemp("damaged"), test_seeds=(100000, 100001))


def truncate(path: Path) -> bytes:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path.read_bytes()


def cv_cell(folder: Path):
    from swarmcast.eval.task import ClosedLoopEval

    return ClosedLoopEval(row="CV", predictor={"class_path": "ConstantVelocity"}, output_dir=str(folder), steps=2)


def test_a_truncated_episode_is_moved_aside_and_simulated_again(capsys, tmp_path: Path):
    module = cv_cell(tmp_path)
    (tmp_path / "episodes").mkdir()
    good, bad = tmp_path / "episodes" / "1.pt", tmp_path / "episodes" / "2.pt"
    torch.save({"seed": 1, "metrics": {"x": torch.ones(3)}}, good)
    torch.save({"seed": 2, "metrics": {"x": torch.ones(300)}}, bad)
    kept = truncate(bad)
    assert module.episode_done(1)
    assert not module.episode_done(2)  # to be simulated again
    assert not bad.exists()
    (moved,) = (tmp_path / "episodes").glob("2.pt.damaged-*")
    assert moved.read_bytes() == kept  # never deleted
    assert f"{bad} is not a readable episode" in capsys.readouterr().out


def test_loading_a_damaged_episode_names_the_file_and_the_fix(tmp_path: Path):
    from swarmcast.data.manifest import DatasetError

    module = cv_cell(tmp_path)
    module._dm = SimpleNamespace(seeds=[7])
    (tmp_path / "episodes").mkdir()
    path = tmp_path / "episodes" / "7.pt"
    torch.save({"seed": 7, "metrics": {"x": torch.ones(300)}}, path)
    truncate(path)
    with pytest.raises(DatasetError, match=rf"episode file {path} is damaged .*rerun the same command"):
        module.load_records()
    assert list((tmp_path / "episodes").glob("7.pt.damaged-*"))


@pytest.mark.parametrize("content", ['{"tags": {"cell_hash": "ab', "[1, 2]"])
def test_a_damaged_summary_is_moved_aside(capsys, tmp_path: Path, content: str):
    from swarmcast.eval.episodes import read_json_file

    path = tmp_path / "summary.json"
    path.write_text(content)
    assert read_json_file(path, "the cell is evaluated again") is None
    (moved,) = tmp_path.glob("summary.json.damaged-*")
    assert moved.read_text() == content and not path.exists()
    assert f"{path} is" in capsys.readouterr().out


def test_a_finished_cell_with_a_damaged_episode_is_not_done(tmp_path: Path, scenarios: Path):
    from swarmcast.eval.task import ScenarioDataModule

    module = cv_cell(tmp_path)
    module.prepare(ScenarioDataModule(str(scenarios)))
    (tmp_path / "episodes").mkdir()
    for seed in (100000, 100001):
        torch.save({"seed": seed, "metrics": {"x": torch.ones(300)}}, tmp_path / "episodes" / f"{seed}.pt")
    assert module.episodes_done()
    truncate(tmp_path / "episodes" / "100001.pt")
    assert not module.episodes_done()  # the sweep evaluates the cell again instead of crashing in its figures


def test_a_damaged_cell_stamp_sets_the_episodes_aside(tmp_path: Path, scenarios: Path):
    from swarmcast.eval.task import ScenarioDataModule

    module = cv_cell(tmp_path)
    dm = ScenarioDataModule(str(scenarios))
    strategy = SimpleNamespace(barrier=lambda: None)
    module._trainer = SimpleNamespace(datamodule=dm, is_global_zero=True, strategy=strategy)  # rank 0 of one
    (tmp_path / "episodes").mkdir()
    torch.save({"seed": 100000, "metrics": {}}, tmp_path / "episodes" / "100000.pt")
    (tmp_path / "cell.json").write_text('{"cell_hash": "12')  # which configuration made the episodes? unknown
    module.setup("test")
    assert json.loads((tmp_path / "cell.json").read_text())["cell_hash"] == module.cell_hash()
    assert list(tmp_path.glob("cell.json.damaged-*"))
    (aside,) = tmp_path.glob("episodes.bak-*")
    assert (aside / "100000.pt").is_file() and not list((tmp_path / "episodes").iterdir())
