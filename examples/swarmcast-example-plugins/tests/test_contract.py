"""The example plugins pass swarmcast's contract checks, are found through their entry points, and
behave as documented. Run after installing the package: ``pip install -e . && pytest``."""

import math

import pytest
import torch
from swarmcast.core import keys
from swarmcast.core.registry import registry, resolve_class_path
from swarmcast.testing import check_channel, check_controller, check_predictor, tiny_env, tiny_samples
from tensordict import TensorDict

from swarmcast_example_plugins import DampedVelocity, DistanceLoss, LinearCodec, RangeLimited, WideDMPC
from swarmcast_example_plugins.damped_velocity import DV_MEAN
from swarmcast_example_plugins.linear_codec import LC_MEAN

FUSION = {"prior": {"class_path": "DampedVelocity"}, "observation": {"class_path": "LinearCodec"}}


# --- the contract checks swarmcast runs on every registered plugin ----------------------------------
@pytest.mark.parametrize("init_args", [None, {"learn_tau": False}, {"tau": 0.5}])
def test_damped_velocity_contract(init_args):
    check_predictor(DampedVelocity, init_args)


@pytest.mark.parametrize("init_args", [None, {"latent_dim": 4}, {"message_source": "encode"}])
def test_linear_codec_contract(init_args):
    check_predictor(LinearCodec, init_args)  # includes the codec checks (shapes, age, closed loop)


@pytest.mark.parametrize("init_args", [FUSION, {**FUSION, "message_source": "encode"}])
def test_fusion_of_the_example_predictors_contract(init_args):
    # BayesFusion is swarmcast's; resolved by name like any plugin, its children by their entry points.
    check_predictor(registry("predictors").get("BayesFusion"), init_args)


@pytest.mark.parametrize("init_args", [None, {"radius": 1.0, "neighbour_rule": "nearest"}])
def test_range_limited_contract(init_args):
    check_channel(RangeLimited, init_args)


@pytest.mark.parametrize("init_args", [None, {"p_near": 0.2, "p_far": 0.9, "radius": 2.0, "neighbour_rule": "nearest"}])
def test_distance_loss_contract(init_args):
    check_channel(DistanceLoss, init_args)  # includes batch and global-RNG independence


@pytest.mark.parametrize("init_args", [None, {"margin": 3.0, "warm_start": False}])
def test_wide_dmpc_contract(init_args):
    check_controller(WideDMPC, init_args)  # built as the framework builds it (with the DMPC problem)


# --- registration: entry-point name = class name = YAML short class_path ----------------------------
@pytest.mark.parametrize(("kind", "cls"), [("predictors", DampedVelocity), ("predictors", LinearCodec),
                                           ("channels", RangeLimited), ("channels", DistanceLoss),
                                           ("controllers", WideDMPC)])
def test_found_through_entry_points(kind, cls):
    assert registry(kind).get(cls.__name__) is cls
    assert resolve_class_path(kind, cls.__name__) is cls
    record = next(r for r in registry(kind).records() if r.name == cls.__name__)
    assert record.distribution == "swarmcast-example-plugins"


# --- behaviour ----------------------------------------------------------------------------------------
def test_wide_dmpc_widens_the_problem_it_is_given():
    import dataclasses

    from swarmcast.dmpc.problem import DMPCConfig

    given = DMPCConfig(r_min=0.2, q_eft=50.0)
    wide = WideDMPC(margin=2.5, config=given)
    assert wide.config == dataclasses.replace(given, r_min=0.5) and given.r_min == 0.2  # a copy, not an edit
    with pytest.raises(ValueError, match="margin"):
        WideDMPC(margin=0.5)


def test_damped_velocity_limits():
    samples = tiny_samples(16)
    slow = DampedVelocity(tau=1e6, learn_tau=False)(samples.clone())[keys.PRED_MEAN]
    from swarmcast_plugins.predictors.constant_velocity import ConstantVelocity

    straight = ConstantVelocity()(samples.clone())[keys.PRED_MEAN]
    torch.testing.assert_close(slow, straight, atol=1e-4, rtol=0)  # τ → ∞: constant velocity
    fast = DampedVelocity(tau=1e-4, learn_tau=False)(samples.clone())[keys.PRED_MEAN]
    now = samples[keys.FRAME_ORIGIN] + samples[keys.TARGET_POS_HIST][:, -1] * keys.S_P
    torch.testing.assert_close(fast, now[:, None].expand_as(fast), atol=1e-4, rtol=0)  # τ → 0: hover


def test_damped_velocity_learns_tau():
    model = DampedVelocity(tau=2.0)
    samples = tiny_samples(16)
    (model(samples)[keys.PRED_MEAN] - samples[keys.TARGET_PLAN]).square().mean().backward()
    assert model.log_tau.grad is not None and torch.isfinite(model.log_tau.grad)


def test_range_limited_delivers_only_within_radius():
    pos = torch.tensor([[[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [5.0, 0.0, 1.0]]])  # [S=1, N=3, 3]
    td = TensorDict({keys.AGENT_POS_MEASURED: pos, keys.AGENT_MASK: torch.ones(1, 3, dtype=torch.bool)}, [1])
    links = RangeLimited(radius=3.0).delivered(td, step_index=1)
    expected = torch.tensor([[[True, True, False], [True, True, True], [False, True, True]]])
    assert torch.equal(links, expected)


@pytest.mark.parametrize(("radius", "age"), [(math.inf, 1), (1e-3, 4)])
def test_range_limited_messages_age_out_of_range(radius, age):
    env = tiny_env([RangeLimited(radius=radius)], max_steps=3)
    last = env.rollout(3)[:, -1]["next"]  # random actions: only the channel's bookkeeping matters here
    valid = last[keys.MSG_VALID]
    assert bool(valid.any())
    assert bool((last[keys.MSG_AGE][valid] == age).all())  # 1 + steps without delivery


def test_damped_velocity_is_a_calibrated_prior():
    model = DampedVelocity()
    assert model.probabilistic
    samples = tiny_samples(16)
    out = model(samples.clone())
    assert bool((out[keys.PRED_STD] > 0).all())  # before calibration: std_init
    residuals = model.calibration_residuals(out, samples)
    model.calibrate(residuals)
    expected = (out[DV_MEAN] - samples[keys.TARGET_PLAN]).square().mean(0).sqrt().clamp_min(1e-3)
    torch.testing.assert_close(model.rmse, expected)
    torch.testing.assert_close(model(samples.clone())[keys.PRED_STD], expected.expand(16, 16, 3))
    assert "rmse" in model.state_dict()  # travels with the checkpoint


# --- LinearCodec ------------------------------------------------------------------------------------
def test_linear_codec_round_trip_and_age():
    codec = LinearCodec(latent_dim=12).eval()
    samples = tiny_samples(8)
    sent = codec.encode(samples.select(keys.SENDER_PLAN).clone())
    z = sent[keys.MSG_Z]
    assert z.shape == (8, 12)
    torch.testing.assert_close(codec.encode(samples.select(keys.SENDER_PLAN).clone())[keys.MSG_Z], z)  # deterministic
    received = TensorDict({keys.MSG_Z: z, keys.MSG_ORIGIN: samples[keys.MSG_ORIGIN]}, [8])
    fresh = codec.decode(received.clone())
    expected = samples[keys.MSG_ORIGIN][:, None] + keys.S_P * codec.decoder(z).reshape(8, 16, 3)
    torch.testing.assert_close(fresh[LC_MEAN], expected)
    torch.testing.assert_close(fresh[keys.PRED_MEAN], expected)
    received.set(keys.MSG_AGE, torch.full((8,), 3, dtype=torch.int64))
    stale = codec.decode(received)[keys.PRED_MEAN]
    torch.testing.assert_close(stale[:, :13], expected[:, 3:])  # a plan made 3 steps ago, shifted to now
    torch.testing.assert_close(stale[:, 13:], expected[:, -1:].expand(8, 3, 3))  # last sample held


def test_linear_codec_message_source():
    codec = LinearCodec(message_source="received")
    assert list(codec.in_keys) == [keys.MSG_Z, keys.MSG_ORIGIN]
    codec.set_message_source("auto")
    assert list(codec.in_keys) == [keys.SENDER_PLAN, keys.MSG_ORIGIN]
    assert LinearCodec().for_closed_loop().message_source == "received"
    with pytest.raises(ValueError):
        LinearCodec(latent_dim=0)


def test_linear_codec_loss_and_calibration():
    codec = LinearCodec(latent_dim=6)
    samples = tiny_samples(16)
    out = codec(samples.clone())
    terms = codec.loss_terms(out, samples)
    torch.testing.assert_close(terms["l2"], (out[LC_MEAN] - samples[keys.TARGET_PLAN]).square().mean())
    terms["l2"].backward()
    assert codec.encoder.weight.grad is not None and codec.decoder.weight.grad is not None
    residuals = codec.calibration_residuals(out, samples)["reconstruction"]
    codec.calibrate({"reconstruction": residuals})
    torch.testing.assert_close(codec.rmse, residuals.square().mean(0).sqrt().clamp_min(1e-3))


# --- DistanceLoss -----------------------------------------------------------------------------------
def _links(channel: DistanceLoss, pos: torch.Tensor, seeds: list[int], steps: int = 1) -> torch.Tensor:
    S, N = pos.shape[:2]
    td = TensorDict({keys.AGENT_POS_MEASURED: pos, keys.AGENT_MASK: torch.ones(S, N, dtype=torch.bool),
                     keys.SCENARIO_SEED: torch.tensor(seeds)}, [S])
    channel.reset_state(td)
    return torch.stack([channel.delivered(td, step_index=k + 1) for k in range(steps)])


def test_distance_loss_probability():
    channel = DistanceLoss(p_near=0.1, p_far=0.7, radius=4.0)
    p = channel.loss_probability(torch.tensor([0.0, 1.0, 4.0, 10.0]))
    torch.testing.assert_close(p, torch.tensor([0.1, 0.25, 0.7, 0.7]))
    with pytest.raises(ValueError):
        DistanceLoss(p_far=1.5)
    with pytest.raises(ValueError):
        DistanceLoss(radius=0.0)


def test_distance_loss_drops_far_links_more_often():
    pos = torch.tensor([[[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [20.0, 0.0, 1.0]]])  # 0.5 m and ≥ 19.5 m apart
    links = _links(DistanceLoss(p_near=0.0, p_far=0.8, radius=4.0), pos, [3], steps=400).double()
    near = links[:, 0, 0, 1].mean()  # loss 0.1
    far = links[:, 0, 0, 2].mean()  # loss 0.8
    assert abs(float(near) - 0.9) < 0.06 and abs(float(far) - 0.2) < 0.06
    assert bool(links[:, 0, 0, 0].all())  # a drone is at distance 0 of itself: p_near = 0


def test_distance_loss_streams_are_per_scenario():
    pos = torch.randn(2, 5, 3, generator=torch.Generator().manual_seed(0)) * 3
    both = _links(DistanceLoss(), pos, [7, 11], steps=5)
    alone = _links(DistanceLoss(), pos[1:], [11], steps=5)
    torch.manual_seed(123)  # the global RNG plays no part
    again = _links(DistanceLoss(), pos[1:], [11], steps=5)
    assert torch.equal(both[:, 1], alone[:, 0]) and torch.equal(alone, again)


@pytest.mark.parametrize(("p_far", "age"), [(0.0, 1), (1.0, 4)])
def test_distance_loss_messages_age(p_far, age):
    env = tiny_env([DistanceLoss(p_near=p_far, p_far=p_far)], max_steps=3)
    last = env.rollout(3)[:, -1]["next"]
    valid = last[keys.MSG_VALID]
    assert bool(valid.any())
    assert bool((last[keys.MSG_AGE][valid] == age).all())
