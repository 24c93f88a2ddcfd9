"""``SwarmEnv``: a batched TorchRL environment of S funnel scenarios with up to N drones each.

Batch ``[S]``; drones are padded to ``N`` with ``("agents","mask")``. The env owns the physics
(Crazyflie closed-loop model, docs/dmpc.md §1) and the episode clock; sensing noise and the channel are
transforms, the DMPC controller is the policy. The action is the plan each drone decided::

    reads  (action)  ("agents","plan") [S,N,P,3] m, ("agents","next_reference") [S,N,3,3],
                     ("agents","control_points") [S,N,54] m, ("agents","qp_status") [S,N],
                     ("agents","fail_streak") [S,N]
    writes (obs)     ("agents","pos"|"vel"|"pos_measured") [S,N,3], ("agents","reference") [S,N,3,3]
                     (ρ0, ρ1, ρ2 pinned for this step), ("agents","prev_plan") [S,N,P,3] (the plan
                     broadcast last step, U^{k-1}), ("agents","control_points"|"qp_status"|
                     "fail_streak"), ("scenario", ...) static keys, ("step_count",) [S,1]
    reward           [S,1] minus the incurred migration cost of the step (q_mig Σ_i ‖p_i - p_mig‖²)

The input applied at step k is the pinned reference ρ0 (decided at k-1), so ``u = reference[...,0]``.

Example:
    >>> from swarmcast.sim.env import SwarmEnv
    >>> from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios
    >>> env = SwarmEnv(sample_scenarios([0, 1], ScenarioConfig()), max_steps=5)
    >>> env.reset()["agents", "pos"].shape
    torch.Size([2, 14, 3])
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from swarmcast.core import keys
from swarmcast.sim.bezier import PlanLayout
from swarmcast.sim.dynamics import ModelConfig, discrete_model

_STATIC_KEYS = (keys.SCENARIO_SEED, keys.SCENARIO_N_AGENTS, keys.SCENARIO_GOAL, keys.OBSTACLE_CENTER,
                keys.OBSTACLE_AXES, keys.AGENT_MASK)


def check_scenarios(scenarios: TensorDictBase) -> None:
    """``ValueError`` unless ``scenarios`` is a ``[S]`` batch with S ≥ 1 and at least one drone in each."""
    if scenarios.batch_dims != 1:
        raise ValueError(f"scenarios must have batch size [S] (one scenario per row), got {list(scenarios.batch_size)}")
    if scenarios.batch_size[0] == 0:
        raise ValueError("scenarios is empty (S = 0): a SwarmEnv needs at least one scenario; pass "
                         "sample_scenarios(seeds, config) with at least one seed")
    if keys.AGENT_MASK not in scenarios.keys(include_nested=True):
        raise ValueError(f"scenarios has no {keys.AGENT_MASK} entry; build them with sample_scenarios(seeds, config)")
    mask = scenarios[keys.AGENT_MASK]
    empty = torch.nonzero(~mask.reshape(mask.shape[0], -1).any(-1)).flatten().tolist()
    if mask.shape[-1] == 0 or empty:
        seeds = scenarios.get(keys.SCENARIO_SEED, None)
        which = f"scenario {empty[0]}" + (f" (seed {int(seeds[empty[0]])})" if seeds is not None and empty else "")
        raise ValueError(f"{which if empty else 'every scenario'} has no drones ({keys.AGENT_MASK} all false or "
                         f"N = 0): a SwarmEnv needs at least one drone per scenario; check scenario.n_agents_range")


class SwarmEnv(EnvBase):
    """Batched DMPC swarm environment over a fixed set of scenarios (see the module docstring).

    Args:
        scenarios: TensorDict ``[S]`` from :func:`swarmcast.sim.scenario.sample_scenarios` (static keys and
            initial ``("agents","pos")``).
        max_steps: episode length K (150 = 30 s at ΔT = 0.2 s).
        model: the closed-loop drone model; ``q_mig`` weights the reward.
    """

    batch_locked = True

    def __init__(
        self,
        scenarios: TensorDictBase,
        max_steps: int = 150,
        model: ModelConfig | None = None,
        q_mig: float = 1.0,
        device: torch.device | str = "cpu",
    ) -> None:
        check_scenarios(scenarios)
        super().__init__(device=device, batch_size=scenarios.batch_size)
        if max_steps <= 0:
            raise ValueError(f"max_steps must be > 0, got {max_steps}")
        self.scenarios = scenarios.to(device)
        self.max_steps = max_steps
        self.model = model or ModelConfig()
        self.layout = PlanLayout(dt=self.model.dt)
        self.q_mig = q_mig
        A, B = discrete_model(self.model)
        self.register_buffer("_A", A.to(device))
        self.register_buffer("_B", B.to(device))
        self._make_specs()

    @property
    def n_agents_max(self) -> int:
        return int(self.scenarios[keys.AGENT_MASK].shape[-1])

    def _make_specs(self) -> None:
        (S,), N = self.batch_size, self.n_agents_max
        P, M = self.layout.horizon, int(self.scenarios[keys.OBSTACLE_CENTER].shape[-2])
        f32, dev = torch.float32, self.device
        u = lambda *shape: Unbounded(shape=(S, *shape), dtype=f32, device=dev)  # noqa: E731
        agents = Composite(
            mask=Categorical(2, shape=(S, N), dtype=torch.bool, device=dev),
            pos=u(N, 3), vel=u(N, 3), pos_measured=u(N, 3), reference=u(N, 3, 3), prev_plan=u(N, P, 3),
            control_points=Unbounded(shape=(S, N, self.layout.n_control), dtype=torch.float64, device=dev),
            qp_status=Bounded(0, 5, shape=(S, N), dtype=torch.int64, device=dev),
            fail_streak=Bounded(0, 1000, shape=(S, N), dtype=torch.int64, device=dev),
            shape=(S,), device=dev,
        )
        if self._has_goal_offset:
            agents["goal_offset"] = u(N, 3)
        scenario = Composite(
            seed=Unbounded(shape=(S,), dtype=torch.int64, device=dev),
            n_agents=Bounded(0, N, shape=(S,), dtype=torch.int64, device=dev),
            goal=u(3), obstacle_center=u(M, 3), obstacle_axes=u(M, 3), shape=(S,), device=dev,
        )
        self.observation_spec = Composite(
            agents=agents, scenario=scenario,
            step_count=Bounded(0, self.max_steps, shape=(S, 1), dtype=torch.int64, device=dev),
            shape=(S,), device=dev,
        )
        action_agents = Composite(
            plan=u(N, P, 3), next_reference=u(N, 3, 3),
            control_points=Unbounded(shape=(S, N, self.layout.n_control), dtype=torch.float64, device=dev),
            qp_status=Bounded(0, 5, shape=(S, N), dtype=torch.int64, device=dev),
            fail_streak=Bounded(0, 1000, shape=(S, N), dtype=torch.int64, device=dev),
            shape=(S,), device=dev,
        )
        self.full_action_spec = Composite(agents=action_agents, shape=(S,), device=dev)
        self.reward_spec = Unbounded(shape=(S, 1), dtype=f32, device=dev)
        flag = lambda: Categorical(2, shape=(S, 1), dtype=torch.bool, device=dev)  # noqa: E731
        self.full_done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(S,), device=dev)

    @property
    def _has_goal_offset(self) -> bool:
        """Whether the scenarios give each drone its own migration point (``goal_spread > 0``)."""
        return keys.AGENT_GOAL_OFFSET in self.scenarios.keys(include_nested=True)

    def _static(self) -> TensorDict:
        extra = (keys.AGENT_GOAL_OFFSET,) if self._has_goal_offset else ()
        return self.scenarios.select(*_STATIC_KEYS, *extra).clone()

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        (S,), N, P = self.batch_size, self.n_agents_max, self.layout.horizon
        pos = self.scenarios[keys.AGENT_POS].to(torch.float32).clone()
        zeros3 = torch.zeros_like(pos)
        reference = torch.stack([pos, zeros3, zeros3], dim=-2)
        hover = pos[:, :, None, :].expand(S, N, P, 3).clone()
        out = self._static()
        out.update({
            keys.AGENT_POS: pos, keys.AGENT_VEL: zeros3.clone(), keys.AGENT_POS_MEASURED: pos.clone(),
            keys.AGENT_REFERENCE: reference, keys.AGENT_PREV_PLAN: hover,
            keys.AGENT_CONTROL_POINTS: pos.to(torch.float64).repeat(1, 1, self.layout.n_control_axis),
            keys.AGENT_QP_STATUS: torch.zeros(S, N, dtype=torch.int64, device=self.device),
            keys.AGENT_FAIL_STREAK: torch.zeros(S, N, dtype=torch.int64, device=self.device),
            keys.STEP_COUNT: torch.zeros(S, 1, dtype=torch.int64, device=self.device),
            "done": torch.zeros(S, 1, dtype=torch.bool, device=self.device),
            "terminated": torch.zeros(S, 1, dtype=torch.bool, device=self.device),
            "truncated": torch.zeros(S, 1, dtype=torch.bool, device=self.device),
        })
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = self.scenarios[keys.AGENT_MASK]
        plan = tensordict[keys.AGENT_PLAN]
        next_ref = tensordict[keys.AGENT_NEXT_REFERENCE]
        for name, value in ((keys.AGENT_PLAN, plan), (keys.AGENT_NEXT_REFERENCE, next_ref)):
            bad = ~torch.isfinite(value).flatten(2).all(-1) & mask
            if bad.any():
                s, i = (int(v) for v in bad.nonzero()[0])
                raise ValueError(f"action {name} is NaN/inf for scenario {s}, drone {i}: the controller must "
                                 "return finite plans (use its fallback on a failed QP)")
        pos, vel = tensordict[keys.AGENT_POS], tensordict[keys.AGENT_VEL]
        u = tensordict[keys.AGENT_REFERENCE][..., 0, :]
        x = torch.cat([pos, vel], -1).to(torch.float64)
        nxt = x @ self._A.T + u.to(torch.float64) @ self._B.T
        real = mask[..., None]
        new_pos = torch.where(real, nxt[..., :3].to(pos.dtype), pos)
        new_vel = torch.where(real, nxt[..., 3:].to(vel.dtype), vel)
        step_count = tensordict[keys.STEP_COUNT] + 1
        goal = self.scenarios[keys.SCENARIO_GOAL][:, None, :]
        if self._has_goal_offset:
            goal = goal + self.scenarios[keys.AGENT_GOAL_OFFSET]
        migration = ((new_pos - goal) ** 2).sum(-1).mul(mask).sum(-1, keepdim=True) * self.q_mig
        truncated = step_count >= self.max_steps
        out = self._static()
        out.update({
            keys.AGENT_POS: new_pos, keys.AGENT_VEL: new_vel, keys.AGENT_POS_MEASURED: new_pos.clone(),
            keys.AGENT_REFERENCE: torch.where(real[..., None], next_ref.to(torch.float32),
                                              tensordict[keys.AGENT_REFERENCE]),
            keys.AGENT_PREV_PLAN: plan.to(torch.float32),
            keys.AGENT_CONTROL_POINTS: tensordict[keys.AGENT_CONTROL_POINTS].to(torch.float64),
            keys.AGENT_QP_STATUS: tensordict[keys.AGENT_QP_STATUS],
            keys.AGENT_FAIL_STREAK: tensordict[keys.AGENT_FAIL_STREAK],
            keys.STEP_COUNT: step_count, "reward": -migration.to(torch.float32),
            "done": truncated.clone(), "terminated": torch.zeros_like(truncated), "truncated": truncated,
        })
        return out

    def _set_seed(self, seed: int | None) -> None:
        # Scenarios carry their own seeds (geometry, starts, noise streams); the env adds no randomness.
        return None
