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

import functools
import io
from typing import Any

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Channel, Controller, Predictor

TINY_SEEDS = (0, 1)
TINY_AGENTS = 8


def tiny_env(transforms: list[Channel] | None = None, max_steps: int = 3):
    """A 2-scenario env (≤ 8 drones) with sensing noise and the given channel (default ``Ideal``)."""
    from swarmcast.sim.rollout import make_env
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios
    from swarmcast_plugins.channels.ideal import Ideal
    from swarmcast_plugins.channels.measurement_noise import MeasurementNoise

    scenarios = sample_scenarios(list(TINY_SEEDS), ScenarioConfig(n_agents_range=(6, TINY_AGENTS),
                                                                  max_agents=TINY_AGENTS))
    return make_env(scenarios, transforms if transforms is not None else [MeasurementNoise(0.004), Ideal()],
                    max_steps=max_steps)


@functools.cache
def _tiny_episodes() -> TensorDictBase:
    from swarmcast.sim.scenario import ScenarioConfig
    from swarmcast.data.simulate import SimulateConfig, simulate_shard

    cfg = SimulateConfig()
    cfg.scenario = ScenarioConfig(n_agents_range=(6, TINY_AGENTS), max_agents=TINY_AGENTS)
    cfg.simulation.steps = 4
    return simulate_shard(cfg, list(TINY_SEEDS))


def tiny_samples(n: int = 24) -> TensorDictBase:
    """``n`` per-sample feature TensorDicts ``[n]`` (predictors.md §1 keys) from a tiny real rollout."""
    from swarmcast.data.features import FeatureConfig, build_samples

    episodes = _tiny_episodes()
    samples = build_samples(episodes, FeatureConfig(max_swarm=TINY_AGENTS - 1))
    return samples[torch.linspace(0, samples.batch_size[0] - 1, n).long()].clone()


def _latent_dim(predictor: Any) -> int | None:
    for owner in (predictor, getattr(predictor, "observation", None)):
        if owner is not None and isinstance(getattr(owner, "latent_dim", None), int):
            return owner.latent_dim
    return None


def _with_messages(samples: TensorDictBase, predictor: Any) -> TensorDictBase:
    """Received-message keys a channel would provide: every other sample has a fresh latent."""
    declared = set(predictor.in_keys)
    B = samples.batch_size[0]
    latent = _latent_dim(predictor)
    if keys.MSG_Z in declared and latent is not None:
        samples.set(keys.MSG_Z, torch.randn(B, latent, generator=torch.Generator().manual_seed(0)))
    if keys.MSG_VALID in declared:
        samples.set(keys.MSG_VALID, torch.arange(B) % 2 == 0)
    if keys.MSG_AGE in declared:
        samples.set(keys.MSG_AGE, torch.ones(B, dtype=torch.int64))
    return samples


def tiny_observation() -> TensorDictBase:
    """A reset observation of :func:`tiny_env`, with the oracle's predictions filled in."""
    from swarmcast_plugins.predictors.oracle import Oracle

    return Oracle()(tiny_env().reset())


def _build(cls: type, init_args: dict[str, Any] | None) -> Any:
    try:
        return cls(**(init_args or {}))
    except Exception as err:
        raise AssertionError(f"{cls.__name__} cannot be built from its defaults: {err!r}") from err


def check_predictor(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A predictor writes finite ``("pred","mean"|"std")`` ``[*B,P,3]`` from its declared keys only.

    It runs on the env observation (batch ``[S,N,K]`` of neighbour slots) when its in_keys are
    env keys, else on per-sample features ``[B]`` built from a tiny real rollout. Parametric
    predictors must also pass gradients to every parameter and survive a state_dict round trip.
    """
    assert issubclass(cls, Predictor), f"{cls.__name__} must derive from swarmcast.core.contracts.Predictor"
    predictor = _build(cls, init_args)
    declared = list(predictor.in_keys)
    obs = tiny_observation()
    if all(k in obs.keys(include_nested=True) for k in declared):
        source, batch = obs, tuple(obs[keys.AGENT_NEIGHBOURS].shape)
        valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    else:
        source = _with_messages(tiny_samples(), predictor)
        missing = [k for k in declared if k not in source.keys(include_nested=True)]
        assert not missing, f"{cls.__name__} declares in_keys neither the env nor the features provide: {missing}"
        batch = tuple(source.batch_size)
        valid = torch.ones(batch, dtype=torch.bool)
    P = 16
    torch.manual_seed(0)
    out = predictor(source.select(*declared).clone())
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        assert key in out.keys(include_nested=True), f"{cls.__name__} did not write {key}"
        shape = tuple(out[key].shape)
        assert shape[-2:] == (P, 3) and shape[:-2] == batch, f"{cls.__name__} {key} has shape {shape}"
    assert bool(torch.isfinite(out[keys.PRED_MEAN][valid]).all()), f"{cls.__name__} predicted NaN/inf"
    assert bool((out[keys.PRED_STD][valid] >= 0).all()), f"{cls.__name__} wrote a negative std"
    params = [p for p in predictor.parameters() if p.requires_grad]
    if not params:
        return
    _check_gradients(cls, init_args, source)
    buffer = io.BytesIO()
    torch.save(predictor.state_dict(), buffer)
    twin = _build(cls, init_args)
    buffer.seek(0)
    twin.load_state_dict(torch.load(buffer, weights_only=True))
    predictor.eval()
    twin.eval()
    torch.manual_seed(1)
    a = predictor(source.select(*declared).clone())[keys.PRED_MEAN]
    torch.manual_seed(1)
    b = twin(source.select(*declared).clone())[keys.PRED_MEAN]
    assert torch.allclose(a, b), f"{cls.__name__}: a state_dict round trip changes its predictions"


def _check_gradients(cls: type, init_args: dict[str, Any] | None, source: TensorDictBase) -> None:
    """Every parameter gets a gradient in the training configuration.

    Predictors with a sender side (``message_source``) are trained end to end with the sender's
    encoder in the graph (``message_source="encode"``), so that is the configuration checked.
    """
    import inspect

    args = dict(init_args or {})
    if "message_source" in inspect.signature(cls).parameters:
        args["message_source"] = "encode"
    model = _build(cls, args)
    model.train()
    out = model(source.select(*model.in_keys, strict=False).clone())
    (out[keys.PRED_MEAN].sum() + out[keys.PRED_STD].sum()).backward()
    dead = [name for name, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not dead, f"{cls.__name__}: no gradient reaches {dead[:5]}"


def check_controller(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A controller writes the env's action keys, finite for real drones, and the env accepts them."""
    assert issubclass(cls, Controller), f"{cls.__name__} must derive from swarmcast.core.contracts.Controller"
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
            f"{cls.__name__} {key} has shape {tuple(out[key].shape)}, "
            f"expected {tuple(env.full_action_spec[key].shape)}")
    mask = obs[keys.AGENT_MASK]
    assert bool(torch.isfinite(out[keys.AGENT_PLAN][mask]).all()), f"{cls.__name__} planned NaN/inf"
    step_in = obs.clone().update(out.select(*env.full_action_spec.keys(True, True)))
    env.step(step_in)


def check_channel(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A channel composes with the env (TorchRL spec check passes) and writes its declared out_keys."""
    from torchrl.envs.utils import check_env_specs

    assert issubclass(cls, Channel), f"{cls.__name__} must derive from swarmcast.core.contracts.Channel"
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
