"""Run closed-loop episodes: build the transformed env and the policy, roll out, and reshape the
rollout into the dataset's episode layout.

:func:`build_rollout` is the one place where an env and a policy are assembled from component specs
(``{"class_path", "init_args"}``; sensing model, channels, controller through the registry, with the
framework's roles as defaults): ``swarmcast simulate`` and closed-loop evaluation both use it.

A rollout TensorDict has batch ``[S, T]`` (time last, TorchRL's convention). :func:`to_episodes`
turns it into batch ``[S]`` with time as the second dimension of each entry, adding the final
state so that ``("agents","pos")`` is ``[S, T+1, N, 3]`` (see ``docs/dataset.md``).

Example:
    >>> from swarmcast.sim.rollout import EPISODE_STEP_KEYS
    >>> ("agents", "plan") in EPISODE_STEP_KEYS
    True
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import Compose, EnvBase, TransformedEnv

from swarmcast.core import keys
from swarmcast.core.contracts import Channel, controller_context
from swarmcast.core.registry import instantiate
from swarmcast.sim.env import SwarmEnv
from swarmcast.sim.metrics import MetricsConfig, episode_metrics

# Per-step keys stored in datasets, read from the rollout root (the state and decision at step k).
EPISODE_STEP_KEYS: tuple[tuple[str, ...], ...] = (
    keys.AGENT_POS_MEASURED,
    keys.AGENT_REFERENCE,
    keys.AGENT_PLAN,
    keys.AGENT_CONTROL_POINTS,
    keys.AGENT_NEIGHBOURS,
    keys.AGENT_QP_STATUS,
    keys.QP_ITERATIONS,
    keys.QP_PRIMAL_RESIDUAL,
    keys.QP_PLANNED_COST,
    keys.QP_PLANNED_TERMS,
)
EPISODE_STATIC_KEYS: tuple[tuple[str, ...], ...] = (
    keys.SCENARIO_SEED, keys.SCENARIO_N_AGENTS, keys.SCENARIO_GOAL, keys.OBSTACLE_CENTER,
    keys.OBSTACLE_AXES, keys.OBSTACLE_GAP, keys.AGENT_MASK,
)


def make_env(scenarios: TensorDictBase, transforms: list[Channel], max_steps: int, **env_kwargs) -> EnvBase:
    """A :class:`SwarmEnv` over ``scenarios`` with the sensing/channel ``transforms`` in order."""
    return TransformedEnv(SwarmEnv(scenarios, max_steps=max_steps, **env_kwargs), Compose(*transforms))


def make_policy(predictor: TensorDictModuleBase, controller: TensorDictModuleBase,
                *probes: TensorDictModuleBase) -> TensorDictSequential:
    """Predict neighbours' plans, then plan (then any probes): the policy the env rolls out."""
    return TensorDictSequential(predictor, controller, *probes)


def build_transforms(sigma: float, sensing: Any = None, channels: Sequence[Any] | None = None,
                     channel_defaults: dict[str, Any] | None = None) -> list[Channel]:
    """The env's transforms: the sensing model (role ``sensing`` unless ``sensing`` names one, built
    with ``sigma``), then the channels (role ``channel`` if none), with ``channel_defaults`` (e.g.
    ``n_neighbours``) filling arguments the specs leave out."""

    sensing_spec = sensing if sensing is not None else {}
    transforms = [instantiate(sensing_spec, "channels", role="sensing", where="sensing",
                              context={"sigma": float(sigma)})]
    for n, spec in enumerate(channels or [None]):
        transforms.append(instantiate(spec, "channels", role="channel", where=f"channels[{n}]",
                                      defaults=channel_defaults))
    return transforms


def build_controller(spec: Any, config: Any, model: Any, backend: str,
                     solver_options: dict[str, Any] | None = None) -> TensorDictModuleBase:
    """The controller of ``spec`` (role ``controller`` if None) with the framework's construction context."""

    return instantiate(spec, "controllers", role="controller", where="controller",
                       context=controller_context(config, model, backend, solver_options))


def build_rollout(
    scenarios: TensorDictBase,
    steps: int,
    predictor: TensorDictModuleBase,
    *,
    model: Any,
    dmpc: Any,
    sigma: float,
    sensing: Any = None,
    channels: Sequence[Any] | None = None,
    controller: Any = None,
    backend: str = "condensed",
    solver_options: dict[str, Any] | None = None,
    channel_defaults: dict[str, Any] | None = None,
    probes: Sequence[TensorDictModuleBase] = (),
    device: torch.device | str = "cpu",
) -> tuple[EnvBase, TensorDictSequential]:
    """``(env, policy)`` for ``scenarios``: sensing + channels as transforms, the controller from its
    spec, the given ``predictor`` first and ``probes`` last in the policy. ``dmpc`` (the problem's
    :class:`~swarmcast.dmpc.problem.DMPCConfig`) gives the reward weight, the channels' default
    ``n_neighbours`` and the controller's problem; ``device`` is the env's (and its scenarios')."""
    defaults = {"n_neighbours": dmpc.n_neighbours, **(channel_defaults or {})}
    env = make_env(scenarios, build_transforms(sigma, sensing, channels, defaults), max_steps=steps, model=model,
                   q_mig=dmpc.q_mig, device=device)
    policy = make_policy(predictor, build_controller(controller, dmpc, model, backend, solver_options), *probes)
    return env, policy


def run_episodes(
    env: EnvBase,
    policy: TensorDictModuleBase,
    max_steps: int,
    on_step: Callable[[int], None] | None = None,
) -> TensorDictBase:
    """Roll out ``max_steps`` steps of every scenario; returns the rollout ``[S, T]``."""
    counter = {"k": 0}

    def callback(_env: EnvBase, _td: TensorDictBase) -> None:
        counter["k"] += 1
        if on_step is not None:
            on_step(counter["k"])

    with torch.no_grad():
        return env.rollout(max_steps, policy=policy, break_when_any_done=False, callback=callback)


def to_episodes(rollout: TensorDictBase, scenarios: TensorDictBase,
                metrics_config: MetricsConfig | None = None) -> TensorDict:
    """Dataset layout ``[S]`` from a rollout ``[S, T]``, with ``("episode", ...)`` outcome keys."""
    S, _T = rollout.batch_size
    out = TensorDict({}, batch_size=[S])
    for key in EPISODE_STATIC_KEYS:
        out.set(key, scenarios.get(key).clone())
    if keys.AGENT_GOAL_OFFSET in scenarios.keys(include_nested=True):  # goal_spread > 0 only
        out.set(keys.AGENT_GOAL_OFFSET, scenarios.get(keys.AGENT_GOAL_OFFSET).clone())
    for key in (keys.AGENT_POS, keys.AGENT_VEL):
        series = torch.cat([rollout.get(key), rollout.get(("next", *key))[:, -1:]], dim=1)
        out.set(key, series.contiguous())
    for key in EPISODE_STEP_KEYS:
        if key in rollout.keys(include_nested=True):
            out.set(key, rollout.get(key).contiguous())
    metrics = episode_metrics(out, metrics_config)
    out.set(keys.EPISODE_SUCCESS, metrics["success"])
    out.set(keys.EPISODE_COLLISIONS, metrics["collisions"])
    status = out.get(keys.AGENT_QP_STATUS)
    failed = (status != 0) & out.get(keys.AGENT_MASK)[:, None, :]
    out.set(keys.EPISODE_QP_FAILURES, failed.sum((1, 2)))
    return out
