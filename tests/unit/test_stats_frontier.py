"""The benchmark's statistics and frontier: intervals against hand computations, the breaking-point
rule on synthetic sweeps (monotone, non-monotone, a failed cell), and the tables and frontier files
built from synthetic sweep records with per-episode files (the layout run_sweep writes)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from swarmcast.experiments import stats
from swarmcast.experiments.frontier import breaking_point, breaking_points, frontier, write_frontier
from swarmcast.experiments.tables import build_tables, collect_cells, control_for, mark_orderings, sweep_table

SCENARIOS = (101, 102, 103, 104, 105)


def test_paired_t_interval_on_five_numbers_by_hand():
    cell = {0: dict(zip(SCENARIOS, [3.0, 5.0, 4.0, 6.0, 7.0], strict=True))}
    control = {0: dict(zip(SCENARIOS, [2.0, 4.0, 4.0, 3.0, 5.0], strict=True))}
    iv = stats.paired_difference(cell, control)
    d = np.array([1.0, 1.0, 0.0, 3.0, 2.0])  # mean 1.4, s = sqrt(1.3)
    half = 2.7764451051977987 * math.sqrt(1.3) / math.sqrt(5)  # t(0.975, 4) = 2.776445...
    assert iv.scheme == "t" and iv.scenarios == 5
    assert math.isclose(iv.mean, d.mean()) and math.isclose(iv.low, 1.4 - half) and math.isclose(iv.high, 1.4 + half)
    assert math.isclose(half, 1.41571, rel_tol=1e-4)
    assert iv.sign() == 0  # [-0.016, 2.816]: just contains zero, so an ordering would be inconclusive


def test_interval_sign_and_the_zero_crossing():
    iv = stats.paired_difference({0: {1: 1.0, 2: 0.0, 3: -0.5}}, {0: {1: 0.0, 2: 0.0, 3: 0.0}})
    assert iv.low < 0 < iv.high and iv.sign() == 0
    assert stats.Interval(-1.0, -2.0, -0.5, "t").sign() == -1


def test_a_scenario_on_one_side_only_is_named():
    with pytest.raises(ValueError, match=r"scenario 9 .*'EG'.* not by 'oracle'"):
        stats.paired({0: {1: 1.0, 9: 2.0}}, {0: {1: 1.0}}, "EG", "oracle")
    with pytest.raises(ValueError, match=r"training seed\(s\) \[2\]"):
        stats.paired({0: {1: 1.0}, 2: {1: 1.0}}, {0: {1: 1.0}}, "EG", "oracle")


@pytest.mark.parametrize(("k", "n", "low", "high"), [(0, 10, 0.0, 0.27753), (5, 10, 0.23659, 0.76341),
                                                     (3, 64, 0.01608, 0.12899), (10, 10, 0.72247, 1.0)])
def test_wilson_known_values(k, n, low, high):
    iv = stats.wilson(k, n)
    assert math.isclose(iv.mean, k / n)
    assert math.isclose(iv.low, low, abs_tol=5e-5) and math.isclose(iv.high, high, abs_tol=5e-5)


def test_bootstrap_is_reproducible_and_covers_seed_to_seed_variation():
    rng = np.random.default_rng(0)
    # three training seeds whose levels differ far more than their scenarios scatter
    samples = {s: {c: float(level + 0.01 * rng.standard_normal()) for c in range(20)}
               for s, level in enumerate([1.0, 1.3, 1.6])}
    a, b = stats.mean_interval(samples), stats.mean_interval(samples)
    assert a == b and a.scheme == "bootstrap" and a.seeds == 3 and a.scenarios == 60
    pooled = stats.t_interval([v for per in samples.values() for v in per.values()])
    assert a.low < 1.15 and a.high > 1.45  # spans the seeds' levels
    assert a.high - a.low > pooled[2] - pooled[1]  # wider than a t interval over pooled episodes


def test_breaking_point_rule():
    assert breaking_point([(50.0, False), (100.0, True), (200.0, True)]) == 100.0  # monotone
    assert breaking_point([(50.0, True), (100.0, False), (200.0, True), (400.0, True)]) == 200.0  # non-monotone
    assert breaking_point([(100.0, True), (100.0, False), (200.0, True)]) == 200.0  # two axes at one bits/s
    assert breaking_point([(100.0, True), (200.0, False)]) is None  # never
    assert breaking_point([]) is None
    assert breaking_point([(10.0, True), (20.0, True)]) == 10.0


# --- synthetic sweep records with episode files ---------------------------------------------------

def _write_sweep(tmp_path: Path, sweep: str, cells: list[dict], train_seed: int = 0) -> None:
    """A finished sweep as run_sweep leaves it: episode files per cell, the record and its index line.
    Each cell: label, tags, totals (per scenario, 1e5), collisions, min_e, qp (failures) and optional
    ``only`` (the scenarios it flew)."""
    from swarmcast.eval.episodes import write_episode
    from swarmcast.experiments.sweeps import SweepConfig, write_record

    out = tmp_path / "eval"
    results = []
    for n, c in enumerate(cells):
        cell_hash = f"{sweep}{train_seed}{n}".ljust(16, "0")
        folder = out / "cells" / cell_hash[:16]
        scenarios = c.get("only", SCENARIOS)
        for i, s in enumerate(scenarios):
            total = c["totals"][i] * 1e5
            metrics = {"total": total, "cohesion": 0.5e5, "cohesion_after_15": 0.1e5, "migration": total,
                       "effort": 0.0, "safe_agent": 0.0, "safe_obstacle": 0.0,
                       "collisions": float(c.get("collisions", [0] * 5)[i]), "min_distance_e": c.get("min_e", 0.5)}
            write_episode(folder, s, {"metrics": {k: torch.tensor(float(v)) for k, v in metrics.items()},
                                      "qp_failures": c.get("qp", 0), "fallbacks": 0,
                                      "error_sum": torch.full((16,), c.get("ade", 0.1)), "error_count": 1.0})
        tags = {"cell_hash": cell_hash, **c.get("tags", {})}
        if c.get("reference"):
            tags["reference"] = "true"
        results.append({"label": c["label"], "tags": tags,
                        "metrics": {"cost/total": float(np.mean(c["totals"])), "safety/collisions": 0.0,
                                    "episode/success_rate": 1.0}})
    cfg = SweepConfig(sweep=sweep, dataset="unused", preset="syn", output_dir=str(out),
                      runs_dir=str(tmp_path / "runs"), train_seed=train_seed, cells=[{"label": "x"}])
    write_record(cfg, results, {})


def test_tables_pair_rows_with_their_control_and_mark_the_orderings(tmp_path):
    base = [1.0, 1.1, 1.2, 1.3, 1.4]
    for seed, shift in enumerate([0.0, 0.05, 0.1]):
        _write_sweep(tmp_path, "table1", [
            {"label": "DMPC", "reference": True, "totals": [v + shift for v in base]},
            {"label": "EG", "totals": [v + shift + 0.5 for v in base], "collisions": [1, 0, 0, 2, 0]},
            {"label": "VAE + EG", "totals": [v + shift + 0.1 for v in base], "ade": 0.05},
            {"label": "VAE", "totals": [v + shift + d for v, d in zip(base, [0.1, -0.1, 0.1, -0.1, 0.0],
                                                                          strict=True)]},
            {"label": "LIA", "totals": [v + shift + 0.9 for v in base]},
        ], seed)
    info = collect_cells(tmp_path / "runs", "syn", "table1")
    assert set(info["EG"].episodes["total"]) == {0, 1, 2} and info["EG"].samples("collisions")[0][104] == 2.0
    assert control_for("EG", info) == "DMPC" and control_for("DMPC", info) is None
    table = build_tables(tmp_path / "runs", "syn", only=("table1",))
    eg = next(line for line in table.splitlines() if line.startswith("| EG |"))
    assert "vs DMPC" in eg and "+0.500 [" in eg  # EG − DMPC is 0.5 on every scenario
    assert "6/15 = 40 % [20, 64]" in eg  # episodes with a collision (2 per seed), 3 seeds × 5 scenarios
    assert "two-stage bootstrap" in table
    marked = {n: v for n, _, v, _ in mark_orderings({"table1": info})}
    assert marked[5] == "agrees"  # VAE + EG below EG on every scenario
    assert marked[3] == "not measured" and marked[7] == "not measured"
    assert marked[2] == "disagrees"  # LIA above EG on every scenario, against the paper's LIA < EG
    assert marked[6] == "inconclusive"  # two comparisons agree, the third (KKT rows) is not measured
    vae = {n: t for n, _, _, t in mark_orderings({"table1": info})}[6]
    assert any("VAE + EG − VAE (ade)" in t for t in vae)
    assert "| 5 | VAE + EG is better than EG | agrees |" in table


def test_paired_difference_names_the_missing_scenario_in_the_table(tmp_path):
    _write_sweep(tmp_path, "custom", [
        {"label": "oracle", "tags": {"control": "true"}, "totals": [1.0] * 4, "only": SCENARIOS[:4]},
        {"label": "VAE", "totals": [1.1] * 5}])
    table = sweep_table(tmp_path / "runs", "custom", "syn")
    assert "Δ VAE vs oracle: scenario 105" in table


def test_frontier_breaking_points_and_files(tmp_path):
    # method "VAE" over a rate axis (non-monotone: 400 b/s collides), a failed cell at 50 b/s, a control row
    cells = []
    for bits, collide in ((50, 0), (100, 0), (200, 0), (400, 1), (800, 0), (1600, 0)):
        cells.append({"label": f"VAE {bits}", "totals": [1.0 + 10 / bits] * 5, "collisions": [collide, 0, 0, 0, 0],
                      "qp": 3 if bits == 50 else 0,
                      "tags": {"bits_per_second": str(float(bits)), "row": "VAE", "axis": "rate"}})
        cells.append({"label": f"hold {bits}", "totals": [1.0 + 20 / bits] * 5, "min_e": 0.1 if bits < 800 else 0.5,
                      "tags": {"bits_per_second": str(float(bits)), "row": "hold", "axis": "rate", "control": "true"}})
    cells.append({"label": "never", "totals": [2.0] * 5, "collisions": [0, 1, 0, 0, 0],
                  "tags": {"bits_per_second": "1600", "row": "LIA", "axis": "rate"}})
    cells.append({"label": "unplaced", "totals": [1.0] * 5})
    _write_sweep(tmp_path, "rate", cells)
    points, unplaced = frontier({"rate": collect_cells(tmp_path / "runs", "syn", "rate")}, r_min=0.15)
    assert unplaced == ["rate/unplaced"]
    vae = points["VAE"]
    assert [p.bits_per_second for p in vae] == [50, 100, 200, 400, 800, 1600]
    assert vae[0].failed == "15 QP failures" and not vae[0].safe  # reported, not dropped
    bp = breaking_points(points)
    assert bp["VAE"]["all"] == 800.0 and bp["VAE"]["rate"] == 800.0  # above the unsafe 400 b/s
    assert bp["hold"]["all"] == 800.0  # min E-distance 0.1 < r_min below 800
    assert bp["LIA"]["all"] is None
    paths = write_frontier(tmp_path / "runs", "syn", ["rate", "nosuch"], tmp_path / "report")
    assert [p.name for p in paths] == ["frontier.png", "frontier.md"] and all(p.is_file() for p in paths)
    md = paths[1].read_text()
    assert "| VAE |  | 800 | 800 |" in md and "| LIA |  | never | never |" in md and "| hold | yes | 800 |" in md
    assert "failed: 15 QP failures" in md and "rate/unplaced" in md
    assert paths[0].stat().st_size > 10_000
    assert write_frontier(tmp_path / "runs", "syn", ["nosuch"], tmp_path / "empty") == []


def test_breaking_points_beside_the_ideal_channel_leave_out_only_the_scenarios_the_ideal_control_loses(tmp_path):
    # The ideal-channel control collides on scenario 102 by itself: by the absolute rule nothing is ever
    # safe. Beside it, "VAE" (collides on 102 only above 200 b/s, on 104 at 100 b/s) breaks at 200 b/s;
    # "LIA" collides on 103 at the top and never is.
    cells = [{"label": "ideal", "reference": True, "totals": [1.0] * 5, "collisions": [0, 1, 0, 0, 0],
              "tags": {"bits_per_second": "800", "row": "hold", "axis": "rate", "control": "true"}}]
    for bits, collide in ((100, [0, 1, 0, 1, 0]), (200, [0, 1, 0, 0, 0]), (400, [0, 2, 0, 0, 0])):
        cells.append({"label": f"VAE {bits}", "totals": [1.0] * 5, "collisions": collide,
                      "tags": {"bits_per_second": str(float(bits)), "row": "VAE", "axis": "rate"}})
    cells.append({"label": "LIA", "totals": [1.0] * 5, "collisions": [0, 0, 1, 0, 0],
                  "tags": {"bits_per_second": "800", "row": "LIA", "axis": "rate"}})
    _write_sweep(tmp_path, "rate", cells)
    points, _ = frontier({"rate": collect_cells(tmp_path / "runs", "syn", "rate")}, r_min=0.15)
    absolute, beside = breaking_points(points), breaking_points(points, "vs_ideal")
    assert absolute["VAE"]["all"] is None and absolute["hold"]["all"] is None
    assert beside["VAE"]["all"] == 200.0 and beside["hold"]["all"] == 800.0 and beside["LIA"]["all"] is None
    md = write_frontier(tmp_path / "runs", "syn", ["rate"], tmp_path / "report")[1].read_text()
    assert "left out: the scenarios it does not, 102)" in md and "unsafe, safe beside ideal" in md
