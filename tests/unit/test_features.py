"""Predictor features and the prediction DataModule on a small real dataset (oracle DMPC, 25 steps).

Each feature is checked against a plain per-sample re-implementation (Python loops over a subset
of samples) from the stored episode keys, so the vectorised gathers cannot share a bug with it.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.core.keys import S_P, S_V
from swarmcast.data import DatasetError, load_episodes
from swarmcast.data.datamodule import PredictionDataModule
from swarmcast.data.features import (
    FeatureConfig,
    build_features,
    build_samples,
    count_samples,
    graph_node_ids,
    iter_sample_chunks,
    sample_index,
)

STEPS = 25
CFG = FeatureConfig()


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    """A complete dataset folder: train = 2 scenarios (one shard), test = 1, 6–7 drones, 25 steps."""
    from swarmcast.data.simulate import run_simulate
    from swarmcast.data.simulate_config import SimulateConfig

    cfg = SimulateConfig()
    cfg.scenario = dataclasses.replace(cfg.scenario, n_agents_range=(6, 7))
    cfg.simulation.steps = STEPS
    cfg.simulation.splits = {"train": 2, "test": 1}
    cfg.simulation.shard_size = 2
    # An unlimited range: every drone has its 4 neighbour slots filled, which the checks below count on.
    cfg.channel.init_args = {"comm_range": float("inf")}
    cfg.tracking.enabled = False
    cfg.output_dir = str(tmp_path_factory.mktemp("features") / "ds")
    run_simulate(cfg, show_progress=False)
    return cfg.output_dir


@pytest.fixture(scope="module")
def episodes(dataset_dir):
    return load_episodes(dataset_dir, "train")


@pytest.fixture(scope="module")
def samples(episodes):
    return build_samples(episodes, CFG)


@pytest.fixture(scope="module")
def probe(samples):
    """Sample rows to check one by one: every k = 0, 1, 19, 20, 24 sample plus a random spread."""
    k = samples[keys.SAMPLE_INDEX][:, 1]
    edge = torch.nonzero(torch.isin(k, torch.tensor([0, 1, 19, 20, STEPS - 1]))).flatten()
    spread = torch.randperm(samples.batch_size[0], generator=torch.Generator().manual_seed(0))[:80]
    return torch.unique(torch.cat([edge[::3], spread])).tolist()


def _hist_time(k: int, offset: int) -> int:
    """Time of history slot ``offset`` (0 = k − H) with the left padding."""
    return max(k - CFG.history + offset, 0)


def test_sample_count_is_every_valid_directed_neighbour_pair(episodes, samples):
    nbr, mask = episodes[keys.AGENT_NEIGHBOURS], episodes[keys.AGENT_MASK]
    expected = set()
    for s in range(nbr.shape[0]):
        for k in range(nbr.shape[1]):
            for i in range(nbr.shape[2]):
                if mask[s, i]:
                    expected |= {(s, k, i, int(j)) for j in nbr[s, k, i] if j >= 0}
    rows = [tuple(r) for r in samples[keys.SAMPLE_INDEX].tolist()]
    assert len(rows) == len(set(rows)) == len(expected) == count_samples(episodes)
    assert set(rows) == expected
    assert samples.batch_size[0] == sum(int(n) * 4 for n in episodes[keys.SCENARIO_N_AGENTS]) * STEPS
    for key in (keys.TARGET_POS_HIST, keys.SWARM_POS_HIST, keys.GRAPH_ADJ, keys.PREV_PRED_MEAN,
                keys.TARGET_PLAN):
        assert samples[key].dtype == torch.float32


def test_shapes_match_the_contract(samples):
    B = samples.batch_size[0]
    shapes = {
        keys.SAMPLE_INDEX: (B, 4), keys.FRAME_ORIGIN: (B, 3), keys.TARGET_POS_HIST: (B, 21, 3),
        keys.SWARM_POS_HIST: (B, 21, 13, 3), keys.SWARM_MASK: (B, 13), keys.GRAPH_POS: (B, 20, 5, 3),
        keys.GRAPH_VEL: (B, 20, 5, 3), keys.GRAPH_MASK: (B, 20, 5), keys.GRAPH_ADJ: (B, 20, 5, 5),
        keys.OBSTACLE_PARAMS: (B, 2, 6), keys.CONTEXT_GOAL: (B, 3), keys.PREV_PRED_MEAN: (B, 16, 3),
        keys.PREV_PRED_VALID: (B,), keys.MSG_ORIGIN: (B, 3), keys.SENDER_PLAN: (B, 16, 3),
        keys.TARGET_PLAN: (B, 16, 3),
    }
    for key, shape in shapes.items():
        assert tuple(samples[key].shape) == shape, key


def test_target_history_origin_plans_and_goal(episodes, samples, probe):
    pm, plan = episodes[keys.AGENT_POS_MEASURED], episodes[keys.AGENT_PLAN]
    for b in probe:
        s, k, _i, j = samples[keys.SAMPLE_INDEX][b].tolist()
        origin = pm[s, k, j]
        assert torch.equal(samples[keys.FRAME_ORIGIN][b], origin)
        assert torch.equal(samples[keys.MSG_ORIGIN][b], origin)
        hist = samples[keys.TARGET_POS_HIST][b]
        assert torch.equal(hist[-1], torch.zeros(3))
        for h in range(CFG.history + 1):  # includes the left padding with p̂_j(0) before k = 20
            torch.testing.assert_close(hist[h] * S_P + origin, pm[s, _hist_time(k, h), j], atol=1e-5, rtol=0)
        assert torch.equal(samples[keys.TARGET_PLAN][b], plan[s, k, j])
        torch.testing.assert_close(samples[keys.SENDER_PLAN][b], (plan[s, k, j] - origin) / S_P)
        goal = episodes[keys.SCENARIO_GOAL][s]
        torch.testing.assert_close(samples[keys.CONTEXT_GOAL][b], (goal - origin) / S_P)
    early = samples[keys.SAMPLE_INDEX][:, 1] < CFG.history
    assert early.any() and (~early).any()


def test_swarm_history_is_every_other_real_drone_in_id_order(episodes, samples, probe):
    pm, n_agents = episodes[keys.AGENT_POS_MEASURED], episodes[keys.SCENARIO_N_AGENTS]
    for b in probe:
        s, k, _i, j = samples[keys.SAMPLE_INDEX][b].tolist()
        others = [a for a in range(int(n_agents[s])) if a != j]
        mask = samples[keys.SWARM_MASK][b]
        assert mask[: len(others)].all() and not mask[len(others):].any()
        swarm = samples[keys.SWARM_POS_HIST][b]
        assert torch.equal(swarm[:, len(others):], torch.zeros_like(swarm[:, len(others):]))
        for slot, a in enumerate(others):
            for h in (0, 10, CFG.history):
                expected = (pm[s, _hist_time(k, h), a] - pm[s, k, j]) / S_P
                torch.testing.assert_close(swarm[h, slot], expected, atol=1e-6, rtol=0)


def test_graph_nodes_are_the_targets_comm_neighbours(episodes, samples, probe):
    """Nodes 1..4 are j's communication neighbours at each history step (the channel's rule, stored in
    the dataset: the nearest drones by sensed position)."""
    pm, n_agents = episodes[keys.AGENT_POS_MEASURED], episodes[keys.SCENARIO_N_AGENTS]
    stored = episodes[keys.AGENT_NEIGHBOURS]
    ids = graph_node_ids(episodes, samples[keys.SAMPLE_INDEX], CFG)
    for b in probe:
        s, k, _i, j = samples[keys.SAMPLE_INDEX][b].tolist()
        assert (ids[b, :, 0] == j).all()
        assert samples[keys.GRAPH_MASK][b].all()  # >= 6 drones and unlimited comm range: 4 neighbours always
        for g in range(CFG.history):
            t = _hist_time(k, g + 1)
            n = int(n_agents[s])
            nearest = stored[s, t, j]
            assert ids[b, g, 1:].tolist() == nearest.tolist()
            assert j not in nearest.tolist() and int(nearest.max()) < n
            nodes = [j, *nearest.tolist()]
            expected = (pm[s, t, nodes] - pm[s, k, j]) / S_P
            torch.testing.assert_close(samples[keys.GRAPH_POS][b, g], expected, atol=1e-6, rtol=0)


def test_graph_velocities_follow_each_drone_by_id(episodes, samples, probe):
    pm = episodes[keys.AGENT_POS_MEASURED]
    ids = graph_node_ids(episodes, samples[keys.SAMPLE_INDEX], CFG)
    for b in probe:
        s, k, _i, _j = samples[keys.SAMPLE_INDEX][b].tolist()
        for g in range(CFG.history):
            t, t_prev = _hist_time(k, g + 1), _hist_time(k, g)
            nodes = ids[b, g]  # the same drones at t and t − 1, whatever slots they held at t − 1
            expected = (pm[s, t, nodes] - pm[s, t_prev, nodes]) / (CFG.dt * S_V)
            torch.testing.assert_close(samples[keys.GRAPH_VEL][b, g], expected, atol=1e-4, rtol=0)
    k = samples[keys.SAMPLE_INDEX][:, 1]
    padded = samples[keys.GRAPH_VEL][k == 0]
    assert torch.equal(padded, torch.zeros_like(padded))  # left padding: zero velocity


def test_graph_adjacency_is_the_symmetric_comm_relation(episodes, samples, probe):
    nbr = episodes[keys.AGENT_NEIGHBOURS]
    adj = samples[keys.GRAPH_ADJ]
    assert torch.equal(adj, adj.transpose(-1, -2))
    assert (adj.diagonal(dim1=-2, dim2=-1) == 0).all()
    assert set(adj.unique().tolist()) <= {0.0, 1.0}
    # Node 0's own neighbours are the other nodes, so its row is the node mask (minus itself).
    assert torch.equal(adj[..., 0, 1:], samples[keys.GRAPH_MASK][..., 1:].float())
    ids = graph_node_ids(episodes, samples[keys.SAMPLE_INDEX], CFG)
    for b in probe:
        s, k, _i, _j = samples[keys.SAMPLE_INDEX][b].tolist()
        for g in (0, CFG.history // 2, CFG.history - 1):
            t = _hist_time(k, g + 1)
            nodes = ids[b, g].tolist()
            for x, a in enumerate(nodes):
                for y, c in enumerate(nodes):
                    linked = x != y and (c in nbr[s, t, a].tolist() or a in nbr[s, t, c].tolist())
                    assert adj[b, g, x, y] == float(linked)
    assert (adj[..., 1:, 1:].sum((-1, -2)) > 0).any()  # some neighbour-neighbour links exist


def test_prev_pred_is_the_realigned_previous_plan(episodes, samples):
    plan, nbr = episodes[keys.AGENT_PLAN], episodes[keys.AGENT_NEIGHBOURS]
    pm = episodes[keys.AGENT_POS_MEASURED]
    valid, mean = samples[keys.PREV_PRED_VALID], samples[keys.PREV_PRED_MEAN]
    seen = {True: 0, False: 0}
    for b, (s, k, i, j) in enumerate(samples[keys.SAMPLE_INDEX].tolist()):
        was_neighbour = k > 0 and j in nbr[s, k - 1, i].tolist()
        assert bool(valid[b]) == was_neighbour
        seen[was_neighbour] += 1
        origin = pm[s, k, j]
        if was_neighbour and b % 7 == 0:
            prev = plan[s, k - 1, j]
            expected = torch.cat([prev[1:], prev[-1:]]) - origin  # the one shift rule: hold the last sample
            torch.testing.assert_close(mean[b], expected / S_P, atol=1e-6, rtol=0)
        elif not was_neighbour:  # cold start: constant velocity from the last sensed step
            v = (pm[s, k, j] - pm[s, max(k - 1, 0), j]) / CFG.dt
            expected = v[None] * torch.arange(16.0)[:, None] * CFG.dt / S_P
            torch.testing.assert_close(mean[b], expected, atol=1e-5, rtol=0)
    assert seen[True] > 0 and seen[False] > 0
    assert not valid[samples[keys.SAMPLE_INDEX][:, 1] == 0].any()


def test_prev_pred_noise_hits_the_configured_share_of_valid_samples(episodes, samples):
    cfg = FeatureConfig(prev_pred_noise=0.25, prev_pred_noise_fraction=0.5)
    noisy = build_samples(episodes, cfg, generator=torch.Generator().manual_seed(3))
    diff = noisy[keys.PREV_PRED_MEAN] - samples[keys.PREV_PRED_MEAN]
    hit = diff.abs().amax((-1, -2)) > 0
    valid = samples[keys.PREV_PRED_VALID]
    assert not hit[~valid].any()
    assert abs(hit[valid].float().mean().item() - 0.5) < 0.05
    assert abs((diff[hit] * S_P).std().item() - 0.25) < 0.01
    for key in (keys.TARGET_PLAN, keys.GRAPH_POS, keys.PREV_PRED_VALID):
        assert torch.equal(noisy[key], samples[key])


def test_obstacles_larger_centre_y_first(episodes, samples):
    centre, axes = episodes[keys.OBSTACLE_CENTER], episodes[keys.OBSTACLE_AXES]
    index = samples[keys.SAMPLE_INDEX]
    params, origin = samples[keys.OBSTACLE_PARAMS], samples[keys.FRAME_ORIGIN]
    assert (params[:, 0, 1] > params[:, 1, 1]).all()
    for b in range(0, index.shape[0], 97):
        s = int(index[b, 0])
        order = sorted(range(centre.shape[1]), key=lambda m: -float(centre[s, m, 1]))
        for slot, m in enumerate(order):
            torch.testing.assert_close(params[b, slot, :3] * S_P + origin[b], centre[s, m], atol=1e-5, rtol=0)
            torch.testing.assert_close(params[b, slot, 3:] * S_P, axes[s, m])
    flipped = episodes.clone()
    flipped[keys.OBSTACLE_CENTER] = centre.flip(1)
    flipped[keys.OBSTACLE_AXES] = axes.flip(1)
    assert torch.equal(build_features(flipped, index[:50], CFG)[keys.OBSTACLE_PARAMS], params[:50])


def test_chunks_steps_and_goal_flag(episodes, samples):
    chunks = list(iter_sample_chunks(episodes, CFG, chunk_size=700))
    assert [c.batch_size[0] for c in chunks][:-1] == [700] * (len(chunks) - 1)
    joined = torch.cat(chunks)
    assert (joined == samples).all()
    late = build_samples(episodes, CFG, steps=slice(20, None))
    assert (late[keys.SAMPLE_INDEX][:, 1] >= 20).all()
    assert late.batch_size[0] == (samples[keys.SAMPLE_INDEX][:, 1] >= 20).sum()
    no_goal = build_features(episodes, sample_index(episodes)[:5], FeatureConfig(include_goal=False))
    assert keys.CONTEXT_GOAL not in no_goal.keys(include_nested=True)


def test_builder_refuses_a_config_the_episodes_cannot_serve(episodes):
    with pytest.raises(ValueError, match=r"horizon P = 16 .*features\.horizon = 12"):
        build_samples(episodes, FeatureConfig(horizon=12))
    with pytest.raises(ValueError, match=r"N = 14 .*max_swarm = 10"):
        build_samples(episodes, FeatureConfig(max_swarm=10))
    with pytest.raises(ValueError, match="prev_pred_noise_fraction"):
        FeatureConfig(prev_pred_noise_fraction=2.0)


def test_datamodule_splits_by_scenario_and_yields_tensordict_batches(dataset_dir):
    dm = PredictionDataModule(dataset_dir, batch_size=64, successful_only=False, val_fraction=0.5, seed=1)
    dm.setup("fit")
    summary = dm.summary
    assert summary is not None and summary.prebuilt and summary.test_source == "test"
    assert set(summary.train_scenarios).isdisjoint(summary.val_scenarios)
    assert sorted(summary.train_scenarios + summary.val_scenarios) == [0, 1]
    train_s = set(dm.dataset_for("train").index[:, 0].tolist())
    val_s = set(dm.dataset_for("val").index[:, 0].tolist())
    assert train_s == set(summary.train_scenarios) and val_s == set(summary.val_scenarios)
    again = PredictionDataModule(dataset_dir, successful_only=False, val_fraction=0.5, seed=1)
    again.setup()
    assert again.summary.val_scenarios == summary.val_scenarios  # deterministic by seed
    batch = next(iter(dm.train_dataloader()))
    assert isinstance(batch, TensorDict) and batch.batch_size == torch.Size([64])
    assert batch[keys.GRAPH_ADJ].shape == (64, 20, 5, 5)
    assert batch[keys.SWARM_POS_HIST].shape == (64, 21, 13, 3)
    test = next(iter(dm.test_dataloader()))
    assert test[keys.TARGET_PLAN].shape == (64, 16, 3)
    assert len(dm.dataset_for("test")) == summary.samples["test"] > 0
    # Lazy (per-batch) building gives the same samples as pre-building.
    lazy = PredictionDataModule(dataset_dir, batch_size=64, successful_only=False, val_fraction=0.5, seed=1,
                                prebuild_max_bytes=0)
    lazy.setup()
    assert not lazy.summary.prebuilt
    assert (next(iter(lazy.val_dataloader())) == next(iter(dm.val_dataloader()))).all()


def test_datamodule_subsamples_deterministically(dataset_dir):
    a = PredictionDataModule(dataset_dir, successful_only=False, max_samples=300, seed=2)
    b = PredictionDataModule(dataset_dir, successful_only=False, max_samples=300, seed=2)
    a.setup()
    b.setup()
    assert a.summary.samples["train"] == 300
    assert torch.equal(a.dataset_for("train").index, b.dataset_for("train").index)
    ratio = a.summary.samples["val"] / a.summary.available["val"]
    assert abs(ratio - 300 / a.summary.available["train"]) < 0.01


def test_datamodule_refuses_mismatched_datasets(dataset_dir):
    with pytest.raises(DatasetError, match=r"P = 16.*expected_horizon = 12"):
        PredictionDataModule(dataset_dir, successful_only=False, expected_horizon=12).setup()
    with pytest.raises(DatasetError, match=r"N = 14.*expected_max_agents = 10"):
        PredictionDataModule(dataset_dir, successful_only=False, expected_max_agents=10).setup()
    with pytest.raises(DatasetError, match=r"model\.dt = 0\.2.*features\.dt = 0\.1"):
        PredictionDataModule(dataset_dir, successful_only=False, features={"dt": 0.1}).setup()
    with pytest.raises(DatasetError, match="successful_only: false"):
        PredictionDataModule(dataset_dir, successful_only=True).setup()  # 25 steps never reach the goal
    with pytest.raises(ValueError, match=r"features\.history = 10 but expected_history = 20"):
        PredictionDataModule(dataset_dir, features=FeatureConfig(history=10))


def test_aged_messages_are_the_senders_features_of_step_k_minus_a(episodes, samples, probe):
    """``message_ages = A``: row ``a − 1`` is what build_features gives as ("sender","plan") and
    ("message","origin") for the same (s, i, j) at step k − a; rows before step 0 are invalid zeros."""
    from swarmcast.data.features import SENDER_AGED_VALID, SENDER_ORIGIN_AGED, SENDER_PLAN_AGED

    ages = 3
    index = samples[keys.SAMPLE_INDEX][probe]
    aged = build_features(episodes, index, dataclasses.replace(CFG, message_ages=ages))
    assert aged[SENDER_PLAN_AGED].shape == (len(probe), ages, 16, 3)
    assert aged[SENDER_ORIGIN_AGED].shape == (len(probe), ages, 3)
    assert (aged.exclude(SENDER_PLAN_AGED, SENDER_ORIGIN_AGED, SENDER_AGED_VALID) == samples[probe]).all()
    seen_invalid = False
    for a in range(1, ages + 1):
        earlier = index.clone()
        earlier[:, 1] -= a
        ok = earlier[:, 1] >= 0
        assert torch.equal(aged[SENDER_AGED_VALID][:, a - 1], ok)
        then = build_features(episodes, earlier[ok], CFG)
        torch.testing.assert_close(aged[SENDER_PLAN_AGED][ok, a - 1], then[keys.SENDER_PLAN])
        torch.testing.assert_close(aged[SENDER_ORIGIN_AGED][ok, a - 1], then[keys.MSG_ORIGIN])
        assert not aged[SENDER_PLAN_AGED][~ok, a - 1].any() and not aged[SENDER_ORIGIN_AGED][~ok, a - 1].any()
        seen_invalid |= bool((~ok).any())
    assert seen_invalid  # the probe holds k = 0 and 1 samples
    assert SENDER_PLAN_AGED not in samples.keys(include_nested=True)  # off by default
    with pytest.raises(ValueError, match="message_ages must be >= 0"):
        FeatureConfig(message_ages=-1)


def test_the_validation_split_carries_the_aged_messages_the_model_calibrates_with(dataset_dir):
    """The data module adds ``message_ages`` to the validation batches only, as the attached task asks."""
    from types import SimpleNamespace

    from swarmcast.data.features import SENDER_PLAN_AGED
    from swarmcast.train.task import PredictionTask
    from swarmcast_plugins.predictors.evolvegcn import EvolveGCN
    from swarmcast_plugins.predictors.vae import VAE

    for predictor, ages in ((VAE(hidden=8, message_ages=5), 5), (EvolveGCN(hidden=8), 0)):
        dm = PredictionDataModule(dataset_dir, batch_size=16, successful_only=False, val_fraction=0.5, seed=1)
        dm.trainer = SimpleNamespace(lightning_module=PredictionTask(predictor), world_size=1, global_rank=0)
        dm.setup("fit")
        val, train = next(iter(dm.val_dataloader())), next(iter(dm.train_dataloader()))
        assert SENDER_PLAN_AGED not in train.keys(include_nested=True)
        if ages:
            assert val[SENDER_PLAN_AGED].shape == (16, ages, 16, 3)
        else:
            assert SENDER_PLAN_AGED not in val.keys(include_nested=True)
        assert dm.features.message_ages == 0 and dm.hparams["features"]["message_ages"] == 0
