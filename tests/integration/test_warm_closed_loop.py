"""The DMPC controller's warm starts in the closed loop: the same flight as cold (cost and collisions),
most QPs answered warm, and a reset or a new swarm shape starts cold."""

import pytest
import torch

STEPS = 40


def _fly(cfg, seeds, warm: bool):
    from swarmcast.data.simulate import oracle_rollout
    from swarmcast.sim.metrics import MetricsConfig, episode_metrics
    from swarmcast.sim.rollout import run_episodes, to_episodes
    from swarmcast.sim.scenario import sample_scenarios
    from swarmcast_plugins.controllers.dmpc import DMPC

    scenarios = sample_scenarios(seeds, cfg.scenario)
    env, policy = oracle_rollout(cfg, scenarios, STEPS)
    ctl = next(m for m in policy.modules() if isinstance(m, DMPC))
    ctl.warm_start = warm
    rollout = run_episodes(env, policy, STEPS)
    metrics_cfg = MetricsConfig.from_dmpc(cfg.dmpc)
    metrics = episode_metrics(to_episodes(rollout, scenarios, metrics_cfg), metrics_cfg)
    return metrics, ctl


def test_warm_started_closed_loop_flies_like_the_cold_one(oracle_config, one_thread):
    cold, cold_ctl = _fly(oracle_config, [11, 12], warm=False)
    warm, warm_ctl = _fly(oracle_config, [11, 12], warm=True)
    assert cold_ctl.warm_solves == 0 and cold_ctl.failures == 0 and warm_ctl.failures == 0
    assert warm_ctl.warm_solves >= 0.5 * warm_ctl.solves
    assert float(warm["total"].sum()) == pytest.approx(float(cold["total"].sum()), rel=5e-3)
    assert int(warm["collisions"].sum()) == int(cold["collisions"].sum())


def test_a_reset_or_another_swarm_starts_cold(oracle_config, one_thread):
    from swarmcast.data.simulate import oracle_rollout
    from swarmcast.sim.scenario import sample_scenarios
    from swarmcast_plugins.controllers.dmpc import DMPC

    env, policy = oracle_rollout(oracle_config, sample_scenarios([11], oracle_config.scenario), 100)
    ctl = next(m for m in policy.modules() if isinstance(m, DMPC))
    with torch.no_grad():
        td = env.reset()
        for _ in range(4):
            _, td = env.step_and_maybe_reset(policy(td))
        assert ctl.warm_solves > 0
        before = ctl.warm_solves
        policy(env.reset())  # the swarm is back at its start: no drone continues its plan
        assert ctl.warm_solves == before
        # Another swarm (another shape) with the first one's state still kept: solved cold.
        env2, policy2 = oracle_rollout(oracle_config, sample_scenarios([11, 12], oracle_config.scenario), 100)
        ctl2 = next(m for m in policy2.modules() if isinstance(m, DMPC))
        ctl2._warm = ctl._warm
        policy2(env2.reset())
        assert ctl2.warm_solves == 0
    ctl.reset_warm_start()
    assert ctl._warm is None
