"""Contract checks a plugin author can run on their own predictor, controller or channel.

Each ``check_*`` builds the plugin from its defaults (or the given ``init_args``), runs it on a
tiny real env (2 scenarios, up to 8 drones, real DMPC QPs where needed) and raises
``AssertionError`` naming the rule of :mod:`swarmcast.core.contracts` it broke: declared keys,
output shapes, finiteness, reading only declared keys, loss terms, gradients, state_dict round
trips; message predictors (codec shapes, age re-alignment, the closed loop over a lossy channel),
fusions (a probabilistic prior), channels (TorchRL specs, per-scenario random streams: the same
scenario gives the same deliveries whatever shares its batch and whatever the global RNG).
The reference components (sensing model, perfect channel, controller, oracle) are the framework's
roles (:func:`swarmcast.core.registry.role_class`).

Example:
    >>> from swarmcast.core.registry import role_class
    >>> from swarmcast.testing import check_predictor
    >>> check_predictor(role_class("oracle"))
"""

from __future__ import annotations

import functools
import io
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import check_env_specs

from swarmcast.core import keys
from swarmcast.core.contracts import (
    Channel,
    Controller,
    FusedPredictor,
    MessagePredictor,
    Predictor,
    check_fusion_inputs,
    message_codec,
)
from swarmcast.core.registry import instantiate
from swarmcast.data.features import FeatureConfig, build_samples
from swarmcast.data.simulate import simulate_shard
from swarmcast.data.simulate_config import SimulateConfig
from swarmcast.dmpc.problem import DMPCConfig
from swarmcast.predictors.closed_loop_predictor import PRED_FALLBACK, ClosedLoopPredictor
from swarmcast.sim.bezier import shift_plan
from swarmcast.sim.comm import MessageChannel
from swarmcast.sim.dynamics import ModelConfig
from swarmcast.sim.rollout import build_controller, build_transforms, make_env, make_policy, run_episodes
from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios

TINY_SEEDS = (0, 1)
TINY_AGENTS = 8
P = 16


class AlternateLinks(MessageChannel):
    """A deterministic lossy channel for contract checks: the link ``j → i`` delivers at step ``k``
    only when ``i + j + k`` is even, so every run sees fresh, stale (age 2) and lost messages."""

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        S, N = td[keys.AGENT_MASK].shape
        ids = torch.arange(N, device=td.device)
        return ((ids[:, None] + ids[None, :] + step_index) % 2 == 0).expand(S, N, N)


def _scenarios(seeds: tuple[int, ...] = TINY_SEEDS):
    return sample_scenarios(list(seeds), ScenarioConfig(n_agents_range=(6, TINY_AGENTS), max_agents=TINY_AGENTS))


def tiny_env(transforms: list[Channel] | None = None, max_steps: int = 3, seeds: tuple[int, ...] = TINY_SEEDS):
    """A 2-scenario env (≤ 8 drones) with the sensing role (σ = 4 mm) and the given channels
    (default: the perfect-channel role)."""

    if transforms is None:
        transforms = build_transforms(0.004)
    return make_env(_scenarios(seeds), transforms, max_steps=max_steps)


@functools.cache
def _tiny_episodes() -> TensorDictBase:
    cfg = SimulateConfig()
    cfg.scenario = ScenarioConfig(n_agents_range=(6, TINY_AGENTS), max_agents=TINY_AGENTS)
    cfg.simulation.steps = 4
    return simulate_shard(cfg, list(TINY_SEEDS))


def tiny_samples(n: int = 24) -> TensorDictBase:
    """``n`` per-sample feature TensorDicts ``[n]`` (docs/predictors.md §1 keys) from a tiny real rollout."""

    samples = build_samples(_tiny_episodes(), FeatureConfig(max_swarm=TINY_AGENTS - 1))
    return samples[torch.linspace(0, samples.batch_size[0] - 1, n).long()].clone()


def _with_messages(samples: TensorDictBase, predictor: Any) -> TensorDictBase:
    """Received-message keys a channel would provide: every other sample has a fresh latent."""

    declared = set(predictor.in_keys)
    B = samples.batch_size[0]
    codec = message_codec(predictor)
    if keys.MSG_Z in declared and codec is not None:
        samples.set(keys.MSG_Z, torch.randn(B, codec.latent_dim, generator=torch.Generator().manual_seed(0)))
    if keys.MSG_VALID in declared:
        samples.set(keys.MSG_VALID, torch.arange(B) % 2 == 0)
    if keys.MSG_AGE in declared:
        samples.set(keys.MSG_AGE, torch.ones(B, dtype=torch.int64))
    return samples


def tiny_observation() -> TensorDictBase:
    """A reset observation of :func:`tiny_env`, with the oracle's predictions filled in."""
    return instantiate(None, "predictors", role="oracle")(tiny_env().reset())


def _build(cls: type, init_args: dict[str, Any] | None) -> Any:
    try:
        return cls(**(init_args or {}))
    except Exception as err:
        raise AssertionError(f"{cls.__name__} cannot be built from its defaults: {err!r}") from err


def _env_level(predictor: Predictor, obs: TensorDictBase) -> bool:
    return all(k in obs.keys(include_nested=True) for k in predictor.in_keys)


def check_predictor(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A predictor writes finite ``("pred","mean"|"std")`` ``[*B,P,3]`` from its declared keys only.

    It runs on the env observation (batch ``[S,N,K]`` of neighbour slots) when its in_keys are
    env keys, else on per-sample features ``[B]`` built from a tiny real rollout. Parametric
    predictors must also return finite scalar loss terms, pass gradients to every parameter and
    survive a state_dict round trip. Message predictors and fusions get their own checks
    (:func:`check_message_predictor`, :func:`check_fusion`).
    """
    assert issubclass(cls, Predictor), f"{cls.__name__} must derive from swarmcast.core.contracts.Predictor"
    predictor = _build(cls, init_args)
    declared = list(predictor.in_keys)
    obs = tiny_observation()
    if _env_level(predictor, obs):
        source, batch = obs, tuple(obs[keys.AGENT_NEIGHBOURS].shape)
        valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    else:
        source = _with_messages(tiny_samples(), predictor)
        missing = [k for k in declared if k not in source.keys(include_nested=True)]
        assert not missing, f"{cls.__name__} declares in_keys neither the env nor the features provide: {missing}"
        batch = tuple(source.batch_size)
        valid = torch.ones(batch, dtype=torch.bool)
    torch.manual_seed(0)
    out = predictor(source.select(*declared).clone())
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        assert key in out.keys(include_nested=True), f"{cls.__name__} did not write {key}"
        shape = tuple(out[key].shape)
        assert shape[-2:] == (P, 3) and shape[:-2] == batch, f"{cls.__name__} {key} has shape {shape}"
    assert bool(torch.isfinite(out[keys.PRED_MEAN][valid]).all()), f"{cls.__name__} predicted NaN/inf"
    assert bool((out[keys.PRED_STD][valid] >= 0).all()), f"{cls.__name__} wrote a negative std"
    if predictor.probabilistic and not _env_level(predictor, obs):
        assert bool((out[keys.PRED_STD][valid] > 0).all()), (
            f"{cls.__name__} says probabilistic = True but wrote a zero std (a fusion would ignore every message)")
    if isinstance(predictor, FusedPredictor):
        check_fusion(cls, init_args)
    elif isinstance(predictor, MessagePredictor):
        check_message_predictor(cls, init_args)
    params = [p for p in predictor.parameters() if p.requires_grad]
    if not params:
        return
    _check_training(cls, init_args, source)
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


def _training_args(cls: type, init_args: dict[str, Any] | None) -> dict[str, Any]:
    """Predictors with a sender side train end to end (``message_source="encode"``)."""
    args = dict(init_args or {})
    if issubclass(cls, MessagePredictor | FusedPredictor):
        args.setdefault("message_source", "encode")
    return args


def _check_training(cls: type, init_args: dict[str, Any] | None, source: TensorDictBase) -> None:
    """Loss terms are finite scalars whose names cover ``loss_weights``; every parameter gets a gradient from them."""
    model = _build(cls, _training_args(cls, init_args))
    model.train()
    batch = source.clone()
    if keys.TARGET_PLAN not in batch.keys(include_nested=True):
        batch.set(keys.TARGET_PLAN, tiny_samples(batch.batch_size[0])[keys.TARGET_PLAN])
    out = model(batch.select(*model.in_keys, keys.TARGET_PLAN, strict=False).clone())
    terms = model.loss_terms(out, batch)
    assert isinstance(terms, dict) and terms, f"{cls.__name__}.loss_terms must return a non-empty dict"
    for name, value in terms.items():
        assert torch.is_tensor(value) and value.dim() == 0, f"{cls.__name__} loss term {name!r} is not a scalar"
        assert bool(torch.isfinite(value)), f"{cls.__name__} loss term {name!r} is not finite"
    unknown = sorted(set(model.loss_weights) - set(terms))
    assert not unknown, f"{cls.__name__}.loss_weights names {unknown}, which loss_terms does not return"
    residuals = model.calibration_residuals(out, batch)
    assert isinstance(residuals, dict), f"{cls.__name__}.calibration_residuals must return a dict"
    model.calibrate({k: v.detach() for k, v in residuals.items()})
    sum(terms.values()).backward()
    dead = [name for name, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not dead, f"{cls.__name__}: no loss term sends a gradient to {dead[:5]}"


def check_message_predictor(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """The codec contract: ``latent_dim`` numbers per message, ``encode``/``decode`` shapes, re-alignment
    of a stale message by its age, and a closed loop over a lossy channel."""

    model = _build(cls, init_args)
    assert isinstance(model, MessagePredictor), f"{cls.__name__} must derive from MessagePredictor"
    L = model.latent_dim
    assert isinstance(L, int) and L >= 1, f"{cls.__name__}.latent_dim must be an int >= 1, got {L!r}"
    model.eval()
    samples = tiny_samples(8)
    sent = model.encode(samples.select(*model.encoder_in_keys).clone())
    z = sent.get(keys.MSG_Z)
    assert tuple(z.shape) == (8, L), f"{cls.__name__}.encode wrote ('message','z') {tuple(z.shape)}, expected (8, {L})"
    received = samples.select(*[k for k in model.decoder_in_keys if k != keys.MSG_Z]).clone()
    received.set(keys.MSG_Z, z)
    fresh = model.decode(received.clone())[keys.PRED_MEAN]
    assert tuple(fresh.shape) == (8, P, 3), f"{cls.__name__}.decode wrote ('pred','mean') {tuple(fresh.shape)}"
    stale = received.clone()
    stale.set(keys.MSG_AGE, torch.full((8,), 2, dtype=torch.int64))
    aligned = model.decode(stale)[keys.PRED_MEAN]
    assert torch.allclose(aligned, shift_plan(fresh, 2), atol=1e-5), (
        f"{cls.__name__}.decode must re-align a message of age a by a samples (shift_plan), as the "
        "closed loop delivers stale messages")
    model.for_closed_loop()
    assert model.message_source == "received", f"{cls.__name__}.for_closed_loop must decode received messages"
    _run_closed_loop(model, cls.__name__)


def check_fusion(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A fusion has a probabilistic prior with a positive std and a message predictor observation,
    and runs in the closed loop over a lossy channel (fresh messages fused, the prior elsewhere)."""

    model = _build(cls, init_args)
    assert isinstance(model, FusedPredictor), f"{cls.__name__} must derive from FusedPredictor"
    try:
        check_fusion_inputs(model.prior, model.observation, cls.__name__)
    except TypeError as err:
        raise AssertionError(str(err)) from err
    prior = model.prior.eval()
    out = prior(tiny_samples(8).select(*prior.in_keys).clone())
    assert bool((out[keys.PRED_STD] > 0).all()), (
        f"{cls.__name__}: the prior {type(prior).__name__} wrote a zero std, so the fusion would ignore every message")
    _run_closed_loop(model.eval().for_closed_loop(), cls.__name__)


def _run_closed_loop(predictor: Predictor, name: str, steps: int = 3) -> None:
    wrapped = ClosedLoopPredictor(predictor.eval(), _contract_features())
    transforms = build_transforms(0.004, channels=[AlternateLinks()])
    env = make_env(_scenarios(), transforms, max_steps=steps)

    policy = make_policy(wrapped, build_controller(None, DMPCConfig(), ModelConfig(), "condensed"))
    torch.manual_seed(0)
    rollout = run_episodes(env, policy, steps)
    ages = rollout.get(keys.MSG_AGE)
    assert bool((ages >= 2).any()), "the contract check's lossy channel delivered no stale message"
    plans = rollout.get(keys.AGENT_PLAN)
    mask = rollout.get(keys.AGENT_MASK)
    assert bool(torch.isfinite(plans[mask]).all()), f"{name}: the closed loop over a lossy channel produced NaN plans"
    fallbacks = rollout.get(PRED_FALLBACK)
    valid = rollout.get(keys.AGENT_NEIGHBOURS) >= 0
    assert not bool((fallbacks & valid & (ages <= 1)).all()), (
        f"{name}: every prediction with a fresh message fell back to constant velocity (NaN or no message used)")


def _contract_features():
    return FeatureConfig(max_swarm=TINY_AGENTS - 1)


def check_controller(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A controller writes the env's action keys, finite for real drones, and the env accepts them."""

    assert issubclass(cls, Controller), f"{cls.__name__} must derive from swarmcast.core.contracts.Controller"
    try:
        controller = build_controller({"class_path": cls, "init_args": dict(init_args or {})}, DMPCConfig(),
                                      ModelConfig(), "condensed")
    except Exception as err:
        raise AssertionError(f"{cls.__name__} cannot be built the way the framework builds controllers: {err}") from err
    env = tiny_env()
    obs = instantiate(None, "predictors", role="oracle")(env.reset())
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


def _hold(obs: TensorDictBase) -> TensorDictBase:
    """A boring action: every drone repeats its last plan shifted and keeps its reference."""

    action = obs.clone()
    action.set(keys.AGENT_PLAN, shift_plan(obs[keys.AGENT_PREV_PLAN]))
    action.set(keys.AGENT_NEXT_REFERENCE, obs[keys.AGENT_REFERENCE])
    return action


def _channel_trace(channel_factory: Any, seeds: tuple[int, ...], global_seed: int, steps: int = 4) -> list[dict]:
    """Per step, per scenario: what the channel wrote, with the env batch ``seeds``."""
    channel = channel_factory()
    transforms = [channel] if keys.MSG_RECEIVED in channel.out_keys else [channel, _perfect_channel()]
    if keys.AGENT_POS_MEASURED not in channel.out_keys:

        transforms = build_transforms(0.004)[:1] + transforms
    env = tiny_env(transforms, max_steps=steps + 1, seeds=seeds)
    torch.manual_seed(global_seed)
    td = env.reset()
    trace = []
    for _ in range(steps):
        trace.append({key: td[key].clone() for key in channel.out_keys})
        td = env.step(_hold(td))["next"]
    return trace


def check_channel(cls: type, init_args: dict[str, Any] | None = None) -> None:
    """A channel composes with the env (TorchRL spec check passes), writes its declared out_keys, and
    draws from per-scenario streams: scenario 0 sees the same outputs alone, second in a batch, and
    under another global torch seed."""

    assert issubclass(cls, Channel), f"{cls.__name__} must derive from swarmcast.core.contracts.Channel"
    channel = _build(cls, init_args)
    transforms = [channel] if keys.MSG_RECEIVED in channel.out_keys else [channel, _perfect_channel()]
    env = tiny_env(transforms)
    check_env_specs(env, seed=0)
    td = env.reset()
    for key in channel.out_keys:
        assert key in td.keys(include_nested=True), f"{cls.__name__} did not write {key}"
    alone = _channel_trace(lambda: _build(cls, init_args), (TINY_SEEDS[0],), global_seed=0)
    second = _channel_trace(lambda: _build(cls, init_args), (TINY_SEEDS[1], TINY_SEEDS[0]), global_seed=1)
    for step, (a, b) in enumerate(zip(alone, second, strict=True)):
        for key in a:
            if not torch.equal(a[key][0], b[key][1]):
                raise AssertionError(
                    f"{cls.__name__}: at step {step} {key} of scenario {TINY_SEEDS[0]} changes with the batch it is "
                    "in or with the global torch seed; draw from per-scenario streams "
                    "(swarmcast.sim.comm.channel_generator), never the global RNG")


CHECKS = {"predictors": check_predictor, "controllers": check_controller, "channels": check_channel}


def _perfect_channel() -> Any:
    """The ``channel`` role's component (delivers every message), for a channel that only senses."""
    return instantiate(None, "channels", role="channel")
