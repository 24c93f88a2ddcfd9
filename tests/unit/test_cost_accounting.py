"""Every cost term, incurred and planned, against a hand computation on a two-drone episode
(docs/dmpc.md §5): incurred terms from the true positions and executed references in numpy, planned
terms by stepping the drone model and sampling the Bézier reference independently of the QP builder."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swarmcast.core import keys
from swarmcast.dmpc.problem import DMPCConfig
from swarmcast.sim.bezier import PlanLayout, evaluate
from swarmcast.sim.costs import COST_NAMES
from swarmcast.sim.dynamics import ModelConfig, discrete_model
from swarmcast.sim.metrics import MetricsConfig, episode_metrics

STEPS = 6


@pytest.fixture(scope="module")
def episode():
    from swarmcast.core.registry import role_class
    from swarmcast.sim.rollout import build_rollout, run_episodes, to_episodes
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios

    torch.set_num_threads(1)
    scenarios = sample_scenarios([5], ScenarioConfig(n_agents_range=(2, 2), max_agents=3))
    # Hand-placed: 3.0 m apart along y (cohesion violated by 0.5 m at r_coh = 2.5), a padded third slot.
    scenarios[keys.AGENT_POS][0, :2] = torch.tensor([[1.0, -1.5, 0.0], [1.0, 1.5, 0.0]])
    dmpc = DMPCConfig()
    env, policy = build_rollout(scenarios, STEPS, role_class("oracle")(), model=ModelConfig(), dmpc=dmpc, sigma=0.0)
    rollout = run_episodes(env, policy, STEPS)
    return to_episodes(rollout, scenarios, MetricsConfig.from_dmpc(dmpc)), dmpc


def test_incurred_terms_by_hand(episode):
    eps, dmpc = episode
    pos = eps[keys.AGENT_POS][0, 1:, :2].double().numpy()  # [T, 2, 3], k = 1..T
    ref = eps[keys.AGENT_REFERENCE][0, :, :2].double().numpy()  # [T, 2, 3, 3]
    goal = eps[keys.SCENARIO_GOAL][0].double().numpy()
    metrics = episode_metrics(eps, MetricsConfig.from_dmpc(dmpc))
    migration = dmpc.q_mig * ((pos - goal) ** 2).sum()
    effort = dmpc.q_eft * (ref[:, :, 2] ** 2).sum()
    gap = np.linalg.norm(pos[:, 0] - pos[:, 1], axis=-1)  # each drone's only neighbour is the other
    c = np.maximum(gap - dmpc.r_coh, 0.0)
    cohesion = 2 * (dmpc.l_coh * c + dmpc.q_coh * c**2).sum()
    e = np.linalg.norm((pos[:, 0] - pos[:, 1]) / np.array(dmpc.collision_scaling), axis=-1)
    v = np.maximum(dmpc.r_min - e, 0.0)
    safe_agent = 2 * (dmpc.l_saf * v + dmpc.q_saf * v**2).sum()
    assert cohesion > 100  # the hand-placed start violates cohesion: the term is exercised, not 0 = 0
    for name, expected in (("migration", migration), ("effort", effort), ("cohesion", cohesion),
                           ("safe_agent", safe_agent)):
        assert math.isclose(float(metrics[name][0]), expected, rel_tol=1e-9, abs_tol=1e-9), name
    vel = eps[keys.AGENT_VEL][0, :, :2].double().numpy()
    drone = dmpc.q_eft * (((vel[1:] - vel[:-1]) / 0.2) ** 2).sum()
    assert math.isclose(float(metrics["effort_drone"][0]), drone, rel_tol=1e-9)
    # The executed reference sampled at 0.01 s inside each step: starts at ρ2 and sums 20 samples per step.
    w = eps[keys.AGENT_CONTROL_POINTS][0, :, :2].double()
    t = torch.arange(20, dtype=torch.float64) * 0.01
    fine = dmpc.q_eft * float(evaluate(w, PlanLayout(), t, order=2).square().sum())
    assert math.isclose(float(metrics["effort_fine"][0]), fine, rel_tol=1e-9)
    torch.testing.assert_close(evaluate(w, PlanLayout(), t[:1], order=2)[..., 0, :], torch.as_tensor(ref[:, :, 2]),
                               atol=1e-5, rtol=0)


def test_planned_terms_by_hand(episode):
    """Migration by stepping x(k+1) = A x + B u over the plan's inputs; effort from the Bézier
    curve's second derivative at the 16 sample times; they match the controller's planned terms."""
    eps, dmpc = episode
    model = ModelConfig()
    A, B = (m.double().numpy() for m in discrete_model(model))
    layout = PlanLayout(dt=model.dt)
    goal = eps[keys.SCENARIO_GOAL][0].double().numpy()
    terms = eps[keys.QP_PLANNED_TERMS][0].double().numpy()  # [T, N, 5]
    metrics = episode_metrics(eps, MetricsConfig.from_dmpc(dmpc))
    for k in range(1, STEPS):
        for i in range(2):
            x = np.concatenate([eps[keys.AGENT_POS_MEASURED][0, k, i].double().numpy(),
                                eps[keys.AGENT_VEL][0, k, i].double().numpy()])
            plan = eps[keys.AGENT_PLAN][0, k, i].double().numpy()  # u(k+h|k), h = 0..15
            migration = 0.0
            for h in range(layout.horizon):
                x = A @ x + B @ plan[h]
                migration += dmpc.q_mig * ((x[:3] - goal) ** 2).sum()
            w = eps[keys.AGENT_CONTROL_POINTS][0, k, i].double()
            times = torch.arange(layout.horizon, dtype=torch.float64) * layout.dt
            effort = dmpc.q_eft * float(evaluate(w, layout, times, order=2).square().sum())
            assert math.isclose(terms[k, i, 0], migration, rel_tol=1e-4), (k, i)
            assert math.isclose(terms[k, i, 1], effort, rel_tol=1e-4, abs_tol=1e-3), (k, i)
            assert terms[k, i, 4] > 0  # cohesion slack pays for the 3 m gap
    assert (terms[:, 2] == 0).all()  # the padded slot has no QP
    total = eps[keys.QP_PLANNED_COST][0, :, :2].double().numpy()
    np.testing.assert_allclose(terms[:, :2].sum(-1), total, rtol=1e-7)  # the five sum to objective + constant
    for n, name in enumerate(COST_NAMES):
        assert math.isclose(float(metrics[f"planned_{name}"][0]), float(np.nansum(terms[:, :2, n])), rel_tol=1e-9)


def test_a_range_without_neighbours_is_flown_and_reported():
    """A communication range shorter than the start spacing (0.7 m): nobody has a neighbour. The
    swarm still flies (every slot empty), the metrics report 0 neighbours and the isolated
    drone-steps, and a learned predictor in the loop has nothing to predict — no crash."""
    from swarmcast.core.registry import instantiate
    from swarmcast.data.features import FeatureConfig
    from swarmcast.predictors.closed_loop_predictor import ClosedLoopPredictor
    from swarmcast.sim.rollout import build_rollout, run_episodes, to_episodes
    from swarmcast.testing import TINY_AGENTS, _scenarios

    torch.set_num_threads(1)
    dmpc = DMPCConfig()
    eg = instantiate({"class_path": "EvolveGCN", "init_args": {"hidden": 8}}, "predictors").eval()
    predictor = ClosedLoopPredictor(eg, FeatureConfig(max_swarm=TINY_AGENTS - 1))
    scenarios = _scenarios()
    env, policy = build_rollout(scenarios, 4, predictor, model=ModelConfig(), dmpc=dmpc, sigma=0.004,
                                channels=[{"class_path": None, "init_args": {"comm_range": 0.3}}])
    episodes = to_episodes(run_episodes(env, policy, 4), scenarios, MetricsConfig.from_dmpc(dmpc))
    metrics = episode_metrics(episodes, MetricsConfig.from_dmpc(dmpc))
    assert bool((episodes[keys.AGENT_NEIGHBOURS] == -1).all())
    assert torch.equal(metrics["comm_neighbours"], torch.zeros(2, dtype=metrics["comm_neighbours"].dtype))
    real = episodes[keys.AGENT_MASK].sum(-1).double() * 4
    assert torch.equal(metrics["isolated_steps"], real)
    assert bool(torch.isfinite(episodes[keys.AGENT_PLAN][episodes[keys.AGENT_MASK][:, None].expand(-1, 4, -1)]).all())
