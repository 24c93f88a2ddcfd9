"""The example plugins pass swarmcast's contract checks, are found through their entry points, and
behave as documented. Run after installing the package: ``pip install -e . && pytest``."""

import math

import pytest
import torch
from swarmcast.core import keys
from swarmcast.core.registry import registry, resolve_class_path
from swarmcast.testing import check_channel, check_predictor, tiny_env, tiny_samples
from tensordict import TensorDict

from swarmcast_example_plugins import DampedVelocity, RangeLimited


# --- the contract checks swarmcast runs on every registered plugin ----------------------------------
@pytest.mark.parametrize("init_args", [None, {"learn_tau": False}, {"tau": 0.5}])
def test_damped_velocity_contract(init_args):
    check_predictor(DampedVelocity, init_args)


@pytest.mark.parametrize("init_args", [None, {"radius": 1.0, "neighbour_rule": "nearest"}])
def test_range_limited_contract(init_args):
    check_channel(RangeLimited, init_args)


# --- registration: entry-point name = class name = YAML short class_path ----------------------------
def test_found_through_entry_points():
    assert registry("predictors").get("DampedVelocity") is DampedVelocity
    assert registry("channels").get("RangeLimited") is RangeLimited
    assert resolve_class_path("predictors", "DampedVelocity") is DampedVelocity
    record = next(r for r in registry("channels").records() if r.name == "RangeLimited")
    assert record.distribution == "swarmcast-example-plugins"


# --- behaviour ----------------------------------------------------------------------------------------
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
