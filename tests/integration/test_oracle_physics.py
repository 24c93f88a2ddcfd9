"""The DMPC oracle in closed loop: safety, bounds, goal reaching, determinism, env specs."""

import torch
from torchrl.envs.utils import check_env_specs

from swarmcast.core import keys
from swarmcast.dmpc.problem import DMPCMatrices
from swarmcast.sim.metrics import MetricsConfig, episode_metrics, pair_distances


def test_no_collision_below_r_coll(oracle_episodes, oracle_config):
    pos = oracle_episodes[keys.AGENT_POS].double()
    mask = oracle_episodes[keys.AGENT_MASK]
    _, enorm = pair_distances(pos, mask, oracle_config.dmpc.collision_scaling)
    assert float(enorm.min()) >= 0.07
    metrics = episode_metrics(oracle_episodes, MetricsConfig.from_dmpc(oracle_config.dmpc))
    assert float(metrics["min_obstacle_distance"].min()) >= 0.07
    assert int(metrics["collisions"].sum()) == 0


def test_reference_speed_and_acceleration_within_bounds(oracle_episodes, oracle_config):
    mats = DMPCMatrices.from_config(oracle_config.dmpc)
    w = oracle_episodes[keys.AGENT_CONTROL_POINTS][oracle_episodes[keys.AGENT_MASK][:, None].expand(
        -1, oracle_config.simulation.steps, -1)]  # [n, 54]
    vel = (w @ mats.G1.T).unflatten(-1, (16, 3))
    acc = (w @ mats.G2.T).unflatten(-1, (16, 3))
    samples = list(range(1, 16, 2))
    assert float(vel[:, samples].abs().max()) <= oracle_config.dmpc.v_max + 1e-5
    assert float(acc[:, samples].abs().max()) <= oracle_config.dmpc.a_max + 1e-5
    # the drones actually move fast: the velocity bound is reached while cruising
    assert float(vel[:, samples].abs().max()) > 0.9 * oracle_config.dmpc.v_max


def test_swarm_reaches_the_goal_and_every_qp_solved(oracle_episodes, oracle_config):
    metrics = episode_metrics(oracle_episodes, MetricsConfig.from_dmpc(oracle_config.dmpc))
    assert bool((metrics["goal_distance"] <= 1.0).all()), metrics["goal_distance"]
    assert bool(oracle_episodes[keys.EPISODE_SUCCESS].all())
    mask = oracle_episodes[keys.AGENT_MASK][:, None]
    assert int(((oracle_episodes[keys.AGENT_QP_STATUS] != 0) & mask).sum()) == 0


def test_applied_input_is_the_pinned_first_plan_sample(oracle_episodes):
    plan = oracle_episodes[keys.AGENT_PLAN]
    ref = oracle_episodes[keys.AGENT_REFERENCE]
    mask = oracle_episodes[keys.AGENT_MASK][:, None].expand(-1, plan.shape[1], -1)
    assert float((plan[..., 0, :] - ref[..., 0, :])[mask].abs().max()) < 1e-4
    # continuity: this step's pinned reference is the previous plan at t = ΔT
    assert float((ref[:, 1:, :, 0] - plan[:, :-1, :, 1])[mask[:, 1:]].abs().max()) < 1e-4


def test_same_seed_same_bits(oracle_config):
    from swarmcast.data.simulate import simulate_shard

    cfg = oracle_config
    short = type(cfg)(**{**cfg.__dict__})
    short.simulation = type(cfg.simulation)(**{**cfg.simulation.__dict__, "steps": 8})
    a = simulate_shard(short, [3, 4])
    b = simulate_shard(short, [3, 4])
    alone = simulate_shard(short, [4])
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    # a scenario's episode does not depend on which scenarios share its batch
    for key in (keys.AGENT_POS, keys.AGENT_POS_MEASURED, keys.AGENT_PLAN):
        torch.testing.assert_close(a[key][1:], alone[key], atol=1e-6, rtol=0)


def test_check_env_specs_on_the_transformed_env():
    from swarmcast.sim.rollout import make_env
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios
    from swarmcast_plugins.channels.ideal import Ideal
    from swarmcast_plugins.channels.measurement_noise import MeasurementNoise

    scenarios = sample_scenarios([0, 1], ScenarioConfig(n_agents_range=(6, 8), max_agents=8))
    env = make_env(scenarios, [MeasurementNoise(0.004), Ideal()], max_steps=5)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td[keys.MSG_RECEIVED].shape == (2, 8, 4, 16, 3)
    assert bool((td[keys.AGENT_NEIGHBOURS][~scenarios[keys.AGENT_MASK]] == -1).all())
