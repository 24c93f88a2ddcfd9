"""The large family's oracle is collision-free through the funnel (``recipes/large/simulate.yaml``,
docs/dmpc.md §6.1): a 150-drone episode, shortened to the steps in which the whole swarm crosses the
funnel, with no collision pair-step and every pair's E-distance at or above the collision radius
(the family's sensed rows, per-drone goals and 1 m/s bound; whole episodes: docs/dmpc.md §6.1)."""

import dataclasses
from pathlib import Path

import pytest

from swarmcast.core import keys
from swarmcast.data.simulate_config import load_simulate_config, split_seeds
from swarmcast.sim.metrics import MetricsConfig, episode_metrics

LARGE = Path(__file__).resolve().parents[2] / "recipes/large/simulate.yaml"
STEPS = 90  # the last drone is past the funnel's narrowest section by then (asserted below)


@pytest.mark.slow
def test_the_oracle_flies_150_drones_through_the_funnel_without_collision(one_thread):
    from swarmcast.data.simulate import simulate_shard

    cfg = load_simulate_config(LARGE, steps=STEPS)
    assert cfg.dmpc.collision_neighbours == "sensed" and cfg.scenario.goal_spread > 0
    cfg.scenario = dataclasses.replace(cfg.scenario, n_agents_range=(150, 150))
    episodes = simulate_shard(cfg, [split_seeds(cfg)["test"][0]])
    mask = episodes[keys.AGENT_MASK][0]
    assert int(mask.sum()) == 150
    # the swarm crossed the funnel: every drone is past its narrowest section (the obstacle centres) at the end
    pos = episodes[keys.AGENT_POS][0, :, mask]  # [T+1, 150, 3]
    narrowest = float((episodes[keys.OBSTACLE_CENTER][0, :, 0]).max())
    assert float(pos[0, :, 0].max()) < narrowest - 8.0 and float(pos[-1, :, 0].min()) > narrowest
    metrics = episode_metrics(episodes, MetricsConfig.from_dmpc(cfg.dmpc))
    assert int(metrics["collisions"].sum()) == 0
    assert float(metrics["min_distance_e"].min()) >= MetricsConfig().r_coll
    assert int(episodes[keys.EPISODE_QP_FAILURES].sum()) == 0
