"""Training sees the closed loop's previous-prediction input: replaying a predictor over a stored
episode gives, step by step, exactly what ``ClosedLoopPredictor`` fed it in that episode; and the
framework has one shift rule for a previous plan (hold the last sample)."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictSequential

from swarmcast.core import keys
from swarmcast.data.features import REPLAY_PREV_MEAN, REPLAY_PREV_VALID, FeatureConfig, build_features, sample_index
from swarmcast.predictors.closed_loop_predictor import PRED_PREV_INPUT, PRED_PREV_VALID, ClosedLoopPredictor
from swarmcast.predictors.replay import replay_previous_predictions

STEPS = 12


@pytest.fixture(scope="module")
def observed():
    """A rollout driven by the oracle while a small EvolveGCN predicts alongside (its inputs recorded)."""
    from swarmcast.core.registry import instantiate, role_class
    from swarmcast.dmpc.problem import DMPCConfig
    from swarmcast.sim.dynamics import ModelConfig
    from swarmcast.sim.metrics import MetricsConfig
    from swarmcast.sim.rollout import build_controller, build_transforms, make_env, run_episodes, to_episodes
    from swarmcast.testing import TINY_AGENTS, _scenarios

    torch.set_num_threads(1)
    torch.manual_seed(0)
    eg = instantiate({"class_path": "EvolveGCN", "init_args": {"hidden": 16}}, "predictors").eval()
    features = FeatureConfig(max_swarm=TINY_AGENTS - 1)
    scenarios = _scenarios()
    # Common-mode sensing: the replay rebuilds the closed loop's inputs from the stored self-estimates
    # (datasets keep no per-observer views), so it is exact only when every observer sees the same draw.
    sensing = {"class_path": "MeasurementNoise", "init_args": {"per_observer": False}}
    env = make_env(scenarios, build_transforms(0.004, sensing), max_steps=STEPS)
    policy = TensorDictSequential(ClosedLoopPredictor(eg, features), role_class("oracle")(),
                                  build_controller(None, DMPCConfig(), ModelConfig(), "condensed"))
    rollout = run_episodes(env, policy, STEPS)
    episodes = to_episodes(rollout, scenarios, MetricsConfig())
    return eg, features, rollout, episodes


def test_replay_equals_what_the_closed_loop_fed(observed):
    eg, features, rollout, episodes = observed
    replay = replay_previous_predictions(eg, episodes, features)
    fed, fed_valid = rollout.get(PRED_PREV_INPUT), rollout.get(PRED_PREV_VALID)  # [S,T,N,K,...]
    assert torch.equal(replay.get(REPLAY_PREV_VALID), fed_valid)
    assert fed_valid[:, 1:].any() and not fed_valid[:, 0].any()  # real previous predictions after k = 0
    torch.testing.assert_close(replay.get(REPLAY_PREV_MEAN), fed, atol=1e-5, rtol=0)


def test_training_features_carry_the_replayed_inputs(observed):
    eg, features, rollout, episodes = observed
    replayed = episodes.clone()
    replay = replay_previous_predictions(eg, episodes, features)
    for key in (REPLAY_PREV_MEAN, REPLAY_PREV_VALID):
        replayed.set(key, replay.get(key))
    index = sample_index(replayed)
    samples = build_features(replayed, index, features)
    fed, fed_valid = rollout.get(PRED_PREV_INPUT), rollout.get(PRED_PREV_VALID)
    nbr = episodes.get(keys.AGENT_NEIGHBOURS)
    checked = 0
    for b in range(0, index.shape[0], 7):
        s, k, i, j = index[b].tolist()
        slot = int((nbr[s, k, i] == j).nonzero()[0])
        assert bool(samples[keys.PREV_PRED_VALID][b]) == bool(fed_valid[s, k, i, slot])
        if fed_valid[s, k, i, slot]:
            origin = samples[keys.FRAME_ORIGIN][b]
            torch.testing.assert_close(samples[keys.PREV_PRED_MEAN][b] * keys.S_P + origin, fed[s, k, i, slot],
                                       atol=1e-5, rtol=0)
            checked += 1
    assert checked > 20


def test_one_shift_rule_holds_the_last_sample(observed):
    """Without a replay the previous plan is U_j^{k-1} advanced one sample with the last one held,
    as the closed loop shifts its previous prediction (swarmcast.sim.bezier.shift_plan)."""
    _, features, _, episodes = observed
    index = sample_index(episodes, steps=slice(3, 4))
    samples = build_features(episodes, index, features)
    plan = episodes.get(keys.AGENT_PLAN)
    for b in range(index.shape[0]):
        s, k, _i, j = index[b].tolist()
        if not samples[keys.PREV_PRED_VALID][b]:
            continue
        world = samples[keys.PREV_PRED_MEAN][b] * keys.S_P + samples[keys.FRAME_ORIGIN][b]
        expected = torch.cat([plan[s, k - 1, j, 1:], plan[s, k - 1, j, -1:]])
        torch.testing.assert_close(world, expected, atol=1e-5, rtol=0)
        assert torch.equal(world[-1], world[-2])
