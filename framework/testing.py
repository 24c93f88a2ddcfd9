"""Contract checks a plugin author can run on their own predictor, controller or channel.

Each ``check_*`` builds the plugin from its defaults, runs it on a tiny real env (2 scenarios, up
to 8 drones, real DMPC QPs where needed) and raises ``AssertionError`` with a clear message when
the contract is broken: declared keys, output shapes, finiteness, and that it reads only the keys
it declares.

Example:
    >>> from swarmcast.testing import check_predictor
    >>> from swarmcast_plugins.predictors.oracle import Oracle
    >>> check_predictor(Oracle)
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from swarmcast import keys
from swarmcast.interfaces import Channel, Controller, Predictor

TINY_SEEDS = (0, 1)
TINY_AGENTS = 8


def tiny_env(transforms: list[Channel] | None = None, max_steps: int = 3):
    """A 2-scenario env (≤ 8 drones) with sensing noise and the given channel (default ``Ideal``)."""
    from swarmcast.rollout import make_env
    from swarmcast.scenario import ScenarioConfig, sample_scenarios
    from swarmcast_plugins.channels.ideal import Ideal
    from swarmcast_plugins.channels.measurement_noise import MeasurementNoise

    scenarios = sample_scenarios(list(TINY_SEEDS), ScenarioConfig(n_agents_range=(6, TINY_AGENTS),
                                                                  max_agents=TINY_AGENTS))
    return make_env(scenarios, transforms if transforms is not None else [MeasurementNoise(0.004), Ideal()],
                    max_steps=max_steps)


def tiny_observation() -> TensorDictBase:
    """A reset observation of :func:`tiny_env`, with the oracle's predictions filled in."""
    from swarmcast_plugins.predictors.oracle import Oracle

    return Oracle()(tiny_env().reset())


def _build(cls: type, init_args: dict[str, Any] | None) -> Any:
    try:
        return cls(**(init_args or {}))
    except Exception as err:  # noqa: BLE001 - report any failure as a contract violation
        raise AssertionError(f"{cls.__name__} cannot be built from its defaults: {err!r}") from err


def check_predictor(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A predictor writes finite ``("pred","mean"|"std")`` ``[S,N,K,P,3]`` from its declared keys only."""
    assert issubclass(cls, Predictor), f"{cls.__name__} must derive from swarmcast.interfaces.Predictor"
    predictor = _build(cls, init_args)
    obs = tiny_observation()
    declared = list(predictor.in_keys)
    missing = [k for k in declared if k not in obs.keys(include_nested=True)]
    assert not missing, f"{cls.__name__} declares in_keys the env does not provide: {missing}"
    only_declared = obs.select(*declared).clone()
    out = predictor(only_declared)
    S, N = obs[keys.AGENT_MASK].shape
    K, P = obs[keys.AGENT_NEIGHBOURS].shape[-1], obs[keys.AGENT_PREV_PLAN].shape[-2]
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        assert key in out.keys(include_nested=True), f"{cls.__name__} did not write {key}"
        assert tuple(out[key].shape) == (S, N, K, P, 3), f"{cls.__name__} {key} has shape {tuple(out[key].shape)}"
    valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    assert bool(torch.isfinite(out[keys.PRED_MEAN][valid]).all()), f"{cls.__name__} predicted NaN/inf"
    assert bool((out[keys.PRED_STD][valid] >= 0).all()), f"{cls.__name__} wrote a negative std"


def check_controller(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A controller writes the env's action keys, finite for real drones, and the env accepts them."""
    assert issubclass(cls, Controller), f"{cls.__name__} must derive from swarmcast.interfaces.Controller"
    controller = _build(cls, init_args)
    env = tiny_env()
    from swarmcast_plugins.predictors.oracle import Oracle

    obs = Oracle()(env.reset())
    declared = list(controller.in_keys)
    missing = [k for k in declared if k not in obs.keys(include_nested=True)]
    assert not missing, f"{cls.__name__} declares in_keys the env does not provide: {missing}"
    out = controller(obs.select(*declared).clone())
    for key in env.full_action_spec.keys(True, True):
        assert key in out.keys(include_nested=True), f"{cls.__name__} did not write action key {key}"
        assert out[key].shape == env.full_action_spec[key].shape, (
            f"{cls.__name__} {key} has shape {tuple(out[key].shape)}, expected {tuple(env.full_action_spec[key].shape)}")
    mask = obs[keys.AGENT_MASK]
    assert bool(torch.isfinite(out[keys.AGENT_PLAN][mask]).all()), f"{cls.__name__} planned NaN/inf"
    step_in = obs.clone().update(out.select(*env.full_action_spec.keys(True, True)))
    env.step(step_in)


def check_channel(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A channel composes with the env (TorchRL spec check passes) and writes its declared out_keys."""
    from torchrl.envs.utils import check_env_specs

    assert issubclass(cls, Channel), f"{cls.__name__} must derive from swarmcast.interfaces.Channel"
    channel = _build(cls, init_args)
    from swarmcast_plugins.channels.ideal import Ideal

    transforms = [channel] if isinstance(channel, Ideal) or keys.MSG_RECEIVED in channel.out_keys else [
        channel, Ideal()]
    env = tiny_env(transforms)
    check_env_specs(env, seed=0)
    td = env.reset()
    for key in channel.out_keys:
        assert key in td.keys(include_nested=True), f"{cls.__name__} did not write {key}"


CHECKS = {"predictors": check_predictor, "controllers": check_controller, "channels": check_channel}
