"""The large scenario family (``recipes/large/simulate.yaml``, 50-150 drones): every scenario is valid
(drone count in range, spacing, inside the start box, clear of the obstacles by an independent
distance check), a swarm that cannot be placed is refused before anything is written, and the DMPC
oracle flies a short 150-drone episode without a collision."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from swarmcast.core import keys
from swarmcast.data.simulate_config import load_simulate_config, split_seeds
from swarmcast.sim.scenario import sample_scenarios

REPO = Path(__file__).resolve().parents[2]
LARGE = REPO / "recipes/large/simulate.yaml"


def surface_distance(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, n: int = 600) -> np.ndarray:
    """Distance from each point to a dense grid on the ellipsoid's surface (an upper bound on the
    true distance, within about 0.01 m at this grid for semi-axes up to 8 m)."""
    theta, phi = np.meshgrid(np.linspace(0, math.pi, n // 2), np.linspace(0, 2 * math.pi, n), indexing="ij")
    surface = centre + axes * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                                        np.cos(theta)], -1).reshape(-1, 3)
    return np.array([np.sqrt(((surface - p) ** 2).sum(-1)).min() for p in points])


def test_every_large_scenario_is_spaced_inside_the_box_and_clear_of_the_obstacles():
    cfg = load_simulate_config(LARGE)
    sc = cfg.scenario
    seeds = [s for split in split_seeds(cfg).values() for s in split]
    td = sample_scenarios(seeds, sc)
    low, high = (np.asarray(c) for c in sc.start_box)
    counts = []
    for s in range(len(seeds)):
        mask = td[keys.AGENT_MASK][s].numpy()
        pos = td[keys.AGENT_POS][s].numpy().astype(np.float64)[mask]
        counts.append(len(pos))
        assert sc.n_agents_range[0] <= len(pos) <= sc.n_agents_range[1]
        assert ((pos >= low) & (pos <= high)).all()
        gaps = np.sqrt(((pos[:, None] - pos[None]) ** 2).sum(-1)) + np.eye(len(pos)) * 1e9
        assert gaps.min() >= sc.min_spacing - 1e-5
        for m in range(2):
            centre = td[keys.OBSTACLE_CENTER][s, m].numpy().astype(np.float64)
            axes = td[keys.OBSTACLE_AXES][s, m].numpy().astype(np.float64)
            assert (((pos - centre) / axes) ** 2).sum(-1).min() > 1.0  # outside the ellipsoid itself
            assert surface_distance(pos, centre, axes).min() >= sc.obstacle_inflation - 0.02
        gap = float(td[keys.OBSTACLE_GAP][s])
        assert sc.gap_range[0] <= gap <= sc.gap_range[1]
    assert max(counts) >= 100  # the family is large, not the paper's 6-14


def test_a_swarm_that_cannot_be_placed_is_refused_before_anything_is_written(tmp_path, capsys):
    from conftest import run_cli

    recipe = yaml.safe_load(LARGE.read_text())
    recipe["scenario"].update(n_agents_range=[900, 1000], max_agents=1000)  # under the volume bound, unplaceable
    (tmp_path / "crowded.yaml").write_text(yaml.safe_dump(recipe, sort_keys=False))
    rc, err = run_cli(capsys, tmp_path, "simulate", "--config", "crowded.yaml", "--out", "datasets/crowded")
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for named in ("crowded.yaml", "train scenario 0 (seed 0)", "max_dart_tries=20000", "at most 1562 drones",
                  "min_spacing"):
        assert named in err, (named, err)
    assert not (tmp_path / "datasets").exists()


@pytest.mark.slow
def test_the_oracle_flies_a_short_150_drone_episode_without_collision(one_thread):
    from swarmcast.data.simulate import simulate_shard
    from swarmcast.sim.metrics import MetricsConfig, episode_metrics

    cfg = load_simulate_config(LARGE, steps=12)
    cfg.scenario = dataclasses.replace(cfg.scenario, n_agents_range=(150, 150))
    episodes = simulate_shard(cfg, [split_seeds(cfg)["test"][0]])
    assert int(episodes[keys.AGENT_MASK].sum()) == 150
    metrics = episode_metrics(episodes, MetricsConfig.from_dmpc(cfg.dmpc))
    assert int(metrics["collisions"].sum()) == 0
    assert float(metrics["min_distance"].min()) > cfg.dmpc.r_min * 0.5
    moved = (episodes[keys.AGENT_POS][:, -1] - episodes[keys.AGENT_POS][:, 0]).norm(dim=-1)
    assert torch.isfinite(moved).all() and float(moved[episodes[keys.AGENT_MASK]].mean()) > 0.1


@pytest.mark.parametrize("recipe", ["recipes/large/simulate.yaml", "recipes/large/variants/k12/simulate.yaml"])
def test_the_large_recipes_place_every_scenario(recipe):
    from swarmcast.data.simulate import check_scenarios

    cfg = load_simulate_config(REPO / recipe)
    check_scenarios(cfg, recipe)  # raises, naming the seed, if a scenario cannot be placed
    assert cfg.scenario.max_agents == 150 and cfg.dmpc.n_neighbours == (12 if "k12" in recipe else 4)
    # the family's collision fix (docs/dmpc.md §6.1); the k12 comparison keeps the paper's comm-only rows
    assert cfg.dmpc.collision_neighbours == ("comm" if "k12" in recipe else "sensed")


def test_a_drone_with_a_goal_offset_flies_to_its_own_point_and_the_costs_measure_it(one_thread):
    """With ``goal_spread`` each drone's DMPC migrates to the goal plus its offset: at the end of the
    flight the drones are nearer their own points than the same swarm flown to the one point, and
    the incurred migration cost is measured against each drone's own point."""
    from swarmcast.data.simulate import simulate_shard
    from swarmcast.data.simulate_config import SimulateConfig
    from swarmcast.sim.metrics import MetricsConfig, episode_metrics

    end, own = {}, None
    for spread in (1.0, 0.0):
        cfg = SimulateConfig()
        cfg.scenario = dataclasses.replace(cfg.scenario, n_agents_range=(8, 8), goal_spread=spread)
        episodes = simulate_shard(cfg, [split_seeds(cfg)["test"][0]])
        mask = episodes[keys.AGENT_MASK][0]
        end[spread] = episodes[keys.AGENT_POS][0, -1][mask].double()
        metrics = episode_metrics(episodes, MetricsConfig.from_dmpc(cfg.dmpc))
        pos = episodes[keys.AGENT_POS][0, 1:][:, mask].double()
        goal = episodes[keys.SCENARIO_GOAL][0].double()
        if spread:
            own = goal + episodes[keys.AGENT_GOAL_OFFSET][0][mask].double()
            goal = own
        assert float(metrics["migration"][0]) == pytest.approx(float(((pos - goal) ** 2).sum()), rel=1e-9)
        assert int(metrics["collisions"].sum()) == 0
    assert own is not None and float((own - own.mean(0)).norm(dim=-1).mean()) > 1.0  # the points are apart
    # Each drone's place in the swarm at the end follows its own point's place much more closely.
    rel_own = own - own.mean(0)
    fit = {spread: float(((e - e.mean(0)) - rel_own).norm(dim=-1).mean()) for spread, e in end.items()}
    assert fit[1.0] < 0.6 * fit[0.0], fit
