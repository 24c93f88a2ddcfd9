"""Grid sweeps (rows × points with a control row) and the benchmark's recipes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from swarmcast.core.config import ConfigError
from swarmcast.experiments.sweeps import SweepConfig, load_sweep
from swarmcast.sim.scenario import ScenarioConfig, _sample_arrays

ROOT = Path(__file__).resolve().parents[2]


def _grid(**kw) -> SweepConfig:
    rows = [{"label": "C", "predictor": {"class_path": "Oracle"}},
            {"label": "L", "recipe": "r.yaml", "tags": {"x": "1"}},
            {"label": "S", "recipe": "s.yaml", "only_points": ["p0"]}]
    points = [{"label": "p0", "reference": True},
              {"label": "p1", "channels": [{"class_path": "Periodic", "init_args": {"period": 2}}], "tags": {"y": "2"}}]
    return SweepConfig(sweep="g", dataset="d", axis="rate", control="C", rows=rows, points=points, **kw)


def test_a_grid_flies_every_row_at_every_point_paired_with_its_control():
    cfg = _grid()
    cells = {c["label"]: c for c in cfg.cells}
    assert list(cells) == ["C @ p0", "L @ p0", "S @ p0", "C @ p1", "L @ p1"]  # S only where asked
    assert cells["L @ p1"]["tags"] == {"x": "1", "y": "2", "row": "L", "point": "p1", "axis": "rate",
                                       "control_of": "C @ p1"}
    assert cells["L @ p1"]["channels"][0]["init_args"] == {"period": 2}  # the point's channel reaches the row
    assert cells["C @ p0"]["reference"] is True and "reference" not in cells["C @ p1"]
    assert cells["C @ p1"]["tags"]["control"] == "true" and cells["C @ p0"]["tags"]["ideal"] == "true"
    assert "only_points" not in cells["S @ p0"] and cells["L @ p0"]["recipe"] == "r.yaml"


def test_a_control_that_is_not_a_row_is_refused_naming_the_rows(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("sweep: g\ndataset: d\ncontrol: Nope\nrows: [{label: A, predictor: {class_path: Oracle}}]\n"
                    "points: [{label: p}]\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: .*control 'Nope' is not the label of one of its rows \['A'\]"):
        load_sweep(path)


def test_rows_without_points_are_refused(tmp_path):
    path = tmp_path / "half.yaml"
    path.write_text("sweep: g\ndataset: d\nrows: [{label: A, predictor: {class_path: Oracle}}]\n")
    with pytest.raises(ConfigError, match="a grid needs both rows and points"):
        load_sweep(path)


@pytest.mark.parametrize("name", ["table1", "rate", "loss", "burst", "delay", "bits"])
def test_every_benchmark_sweep_parses_with_its_control_at_every_point(name):
    cfg = load_sweep(ROOT / "recipes" / "benchmark" / "sweeps" / f"{name}.yaml")
    controls = [c for c in cfg.cells if c["tags"].get("control") == "true"]
    assert len(controls) == len(cfg.points)
    labels = {c["label"] for c in cfg.cells}
    assert all(c["tags"]["control_of"] in labels for c in cfg.cells if "control_of" in c["tags"])
    assert sum(bool(c.get("reference")) for c in cfg.cells) == 1


def test_stratified_sizes_hold_each_size_equally_often():
    cfg = ScenarioConfig(n_agents_draw="stratified").validate()
    sizes = Counter(_sample_arrays(1_100_000 + i, cfg).n_agents for i in range(18))
    assert sizes == {n: 2 for n in range(6, 15)}
    uniform = ScenarioConfig().validate()
    assert len({_sample_arrays(1_100_000 + i, uniform).n_agents for i in range(18)}) > 1


def test_an_unknown_size_draw_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"ScenarioConfig\.n_agents_draw: must be uniform or stratified"):
        ScenarioConfig(n_agents_draw="sorted").validate()


def test_only_rows_flies_the_named_rows_and_refuses_unknown_ones(tmp_path):
    path = ROOT / "recipes" / "benchmark" / "sweeps" / "rate.yaml"
    cfg = load_sweep(path, ["Oracle (stale)"])
    assert {c["tags"]["row"] for c in cfg.cells} == {"Oracle (stale)"} and len(cfg.cells) == len(cfg.points)
    with pytest.raises(ConfigError, match=r"rows \['Nope'\] are not rows of its grid"):
        load_sweep(path, ["Nope"])
