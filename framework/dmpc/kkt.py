"""The KKT layer of the paper's training loss: target j's own DMPC QP, rebuilt from the dataset with
*predicted* neighbour plans, solved by a differentiable backend (paper Sec. III-B, docs/predictors.md §4.1).

For a primary sample (scenario s, step k, ego i, target j) the QP needs j's state at k, j's
pinned reference, j's previous plan (its linearisation), the obstacles, the goal and the plans
of j's neighbours ``N_j(k)`` — which the predictor supplies. Only the agent-safety and cohesion
rows depend on those plans, so ``∂U*/∂Ũ_n`` flows through ``F, g`` of the soft rows.

Example:
    >>> from swarmcast.dmpc.kkt import KKTLayer
    >>> KKTLayer(backend="clarabel").backend
    'clarabel'
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.dmpc.problem import DMPCConfig, DMPCInputs, DMPCMatrices, build_dmpc_qp, plan_from_solution
from swarmcast.qp import QPStatus, solve_soft
from swarmcast.qp.solve import Backend
from swarmcast.sim.bezier import shift_plan


def target_qp_inputs(episodes: TensorDictBase, index: torch.Tensor) -> tuple[DMPCInputs, torch.Tensor]:
    """j's QP inputs at k for ``index [B,4] = (s, k, i, j)``, with the logged oracle neighbour plans.

    Returns ``(inputs, neighbour_ids [B,K])``. ``inputs.neighbour_plans`` holds the plans j's QP
    actually used in the dataset (``shift(U_n^{k-1})``); replace it with predictions for the KKT loss.
    """
    s, k, j = index[:, 0], index[:, 1], index[:, 3]
    pos_meas = episodes[keys.AGENT_POS_MEASURED]  # [S,T,N,3]
    vel = episodes[keys.AGENT_VEL]  # [S,T+1,N,3]
    plans = episodes[keys.AGENT_PLAN]  # [S,T,N,P,3]
    nbrs = episodes[keys.AGENT_NEIGHBOURS][s, k, j]  # [B,K]
    start = episodes[keys.AGENT_POS][:, 0]  # [S,N,3] (hover plan before the first step)
    P = plans.shape[-2]
    km1 = (k - 1).clamp_min(0)

    def previous_plan(agent: torch.Tensor) -> torch.Tensor:
        """``U^{k-1}`` of ``agent`` ([B] or [B,K] ids); the hover plan at the start before step 0."""
        lead = (-1,) + (1,) * (agent.dim() - 1)
        ss, kk = s.view(lead), km1.view(lead)
        hover = start[ss, agent][..., None, :].expand(*agent.shape, P, 3)
        first = (k == 0).view(*lead, 1, 1)
        return torch.where(first, hover, plans[ss, kk, agent])

    safe = nbrs.clamp_min(0)
    inputs = DMPCInputs(
        pos=pos_meas[s, k, j].double(), vel=vel[s, k, j].double(),
        reference=episodes[keys.AGENT_REFERENCE][s, k, j].double(),
        own_plan=shift_plan(previous_plan(j)).double(),
        neighbour_plans=shift_plan(previous_plan(safe)).double(),
        neighbour_pos=pos_meas[s[:, None], k[:, None], safe].double(),
        neighbour_vel=vel[s[:, None], k[:, None], safe].double(),
        neighbour_valid=nbrs >= 0,
        obstacle_center=episodes[keys.OBSTACLE_CENTER][s].double(),
        obstacle_axes=episodes[keys.OBSTACLE_AXES][s].double(),
        goal=_goal(episodes, s, j),
    )
    return inputs, nbrs


def _goal(episodes: TensorDictBase, s: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """``[B, 3]`` drone ``j``'s migration point in scenario ``s``: the goal plus its own offset where
    the scenarios give one (``goal_spread > 0``)."""
    goal = episodes[keys.SCENARIO_GOAL][s].double()
    if keys.AGENT_GOAL_OFFSET in episodes.keys(include_nested=True):
        goal = goal + episodes[keys.AGENT_GOAL_OFFSET][s, j].double()
    return goal


class KKTLayer(torch.nn.Module):
    """``U*_QP = F w*(Ũ_N)``: j's plan from its QP with predicted neighbour plans, differentiable.

    Args:
        backend: a differentiable backend (``condensed`` or ``qpth``).
        config: the DMPC weights (must match the dataset's recipe).
    """

    def __init__(self, backend: Backend = "condensed", config: DMPCConfig | None = None) -> None:
        super().__init__()
        self.backend = backend
        self.matrices = DMPCMatrices.from_config(config or DMPCConfig())

    def forward(self, inputs: DMPCInputs, neighbour_plans: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``neighbour_plans [B,K,P,3]`` (world, grad) -> ``(U* [B,P,3] float64, ok [B] bool)``."""
        staged = DMPCInputs(**{**inputs.__dict__, "neighbour_plans": neighbour_plans.double()})
        mats = self.matrices
        if mats.Q.device != neighbour_plans.device:
            self.matrices = mats = mats.to(neighbour_plans.device)
        qp, info = build_dmpc_qp(staged, mats)
        sol = solve_soft(qp, backend=self.backend)
        _, plan, _ = plan_from_solution(sol.x, info.origin, mats)
        ok = (sol.status == int(QPStatus.SOLVED)) & torch.isfinite(plan).flatten(1).all(-1)
        return torch.where(ok[:, None, None], plan, 0.0), ok
