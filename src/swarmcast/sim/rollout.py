"""Run closed-loop episodes: build the transformed env and the policy, roll out, and reshape the
rollout into the dataset's episode layout.

A rollout TensorDict has batch ``[S, T]`` (time last, TorchRL's convention). :func:`to_episodes`
turns it into batch ``[S]`` with time as the second dimension of each entry, adding the final
state so that ``("agents","pos")`` is ``[S, T+1, N, 3]`` (see ``docs/dataset.md``).

Example:
    >>> from swarmcast.sim.rollout import EPISODE_STEP_KEYS
    >>> ("agents", "plan") in EPISODE_STEP_KEYS
    True
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import Compose, EnvBase, TransformedEnv

from swarmcast.core import keys
from swarmcast.sim.env import SwarmEnv
from swarmcast.core.contracts import Channel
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
)
EPISODE_STATIC_KEYS: tuple[tuple[str, ...], ...] = (
    keys.SCENARIO_SEED, keys.SCENARIO_N_AGENTS, keys.SCENARIO_GOAL, keys.OBSTACLE_CENTER,
    keys.OBSTACLE_AXES, keys.OBSTACLE_GAP, keys.AGENT_MASK,
)


def make_env(scenarios: TensorDictBase, transforms: list[Channel], max_steps: int, **env_kwargs) -> EnvBase:
    """A :class:`SwarmEnv` over ``scenarios`` with the sensing/channel ``transforms`` in order."""
    return TransformedEnv(SwarmEnv(scenarios, max_steps=max_steps, **env_kwargs), Compose(*transforms))


def make_policy(predictor: TensorDictModuleBase, controller: TensorDictModuleBase) -> TensorDictSequential:
    """Predict neighbours' plans, then plan: the policy the env rolls out."""
    return TensorDictSequential(predictor, controller)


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
