"""NaN states and bad actions get clear errors naming the field; a NaN prediction is contained."""

import pytest
import torch

from swarmcast.core import keys
from swarmcast.dmpc.problem import example_inputs
from swarmcast.testing import tiny_env


def test_nan_plan_from_a_controller_is_refused_with_the_key_and_drone():
    env = tiny_env()
    td = env.reset()
    S, N = td[keys.AGENT_MASK].shape
    td.set(keys.AGENT_PLAN, torch.zeros(S, N, 16, 3))
    td.set(keys.AGENT_NEXT_REFERENCE, torch.zeros(S, N, 3, 3))
    td.set(keys.AGENT_CONTROL_POINTS, torch.zeros(S, N, 54, dtype=torch.float64))
    td.set(keys.AGENT_QP_STATUS, torch.zeros(S, N, dtype=torch.int64))
    td.set(keys.AGENT_FAIL_STREAK, torch.zeros(S, N, dtype=torch.int64))
    td[keys.AGENT_PLAN][1, 2, 5, 0] = float("nan")
    with pytest.raises(ValueError, match=r"'agents', 'plan'.*scenario 1, drone 2"):
        env.step(td)


def test_nan_dmpc_input_names_the_field():
    inputs = example_inputs(batch=2)
    inputs.vel[1, 0] = float("nan")
    with pytest.raises(ValueError, match="'vel'"):
        inputs.check()


def test_nan_prediction_is_contained_by_the_dmpc():
    from swarmcast_plugins.controllers.dmpc import DMPC
    from swarmcast_plugins.predictors.oracle import Oracle

    env = tiny_env()
    td = Oracle()(env.reset())
    td[keys.PRED_MEAN][0, 0, 0] = float("nan")  # a broken predictor for one neighbour slot
    out = DMPC()(td)
    mask = td[keys.AGENT_MASK]
    assert bool(torch.isfinite(out[keys.AGENT_PLAN][mask]).all())
    assert bool((out[keys.AGENT_QP_STATUS][mask] == 0).all())
