"""The paper's closed-loop metrics (docs/dmpc.md §5): incurred costs, distances, collisions, success.

Everything is computed from an episode TensorDict in the dataset layout (batch ``[S]``)::

    reads  ("agents","pos") [S,T+1,N,3] true positions, ("agents","mask") [S,N],
           ("agents","reference") [S,T,N,3,3] (ρ2 = executed reference acceleration f̈ᵏ(0)),
           ("scenario","goal") [S,3], ("scenario","obstacle_center"|"obstacle_axes") [S,M,3],
           optionally ("agents","vel") [S,T+1,N,3], ("agents","control_points") [S,T,N,54],
           ("agents","neighbours") [S,T,N,K] (comm graph), ("qp","planned_cost") [S,T,N],
           ("qp","planned_terms") [S,T,N,5]

Two accountings of the paper's five costs (docs/dmpc.md §5). *Incurred* (the headline, what the
executed motion costs): summed over steps k = 1..T (positions) or 0..T-1 (effort, the executed
input) and drones; the pair terms use each drone's K nearest real drones by true position at step
k. *Planned*: the QP's own terms over its 16-sample horizon at each solution (``planned_<term>``).
Two more effort accountings are reported to compare magnitudes with the paper: ``effort_drone``
(the drone's own acceleration Δv/ΔT) and ``effort_fine`` (the executed reference acceleration sampled
every ``effort_substep`` s inside each step, as a simulator integrating at a finer rate would add it
up). Distances follow Swarmlab: min / mean / max over the directed neighbour pairs.
``cohesion_after_15`` is the incurred cohesion accrued from step :data:`COHESION_FROM_STEP` (15) on,
after the start transient that sets most of the whole-episode value (same units as ``cohesion``).

Example:
    >>> from swarmcast.sim.metrics import MetricsConfig
    >>> MetricsConfig().r_coll
    0.07
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.sim.bezier import PlanLayout, evaluate
from swarmcast.sim.costs import COST_NAMES, CostWeights
from swarmcast.sim.geometry import ellipsoid_closest_point
from swarmcast.sim.neighbours import nearest_neighbours

#: The first step k whose cohesion ``cohesion_after_15`` counts (steps 1..14 are the start transient).
COHESION_FROM_STEP = 15


@dataclasses.dataclass(frozen=True)
class MetricsConfig(CostWeights):
    """The cost weights and radii (:class:`~swarmcast.sim.costs.CostWeights`, defaults = the paper's
    DMPC weights), plus the collision radius ``r_coll`` (m), the ``goal_tolerance`` (m), the step
    ``dt`` (s) and the ``effort_substep`` (s) of the fine effort accounting."""

    r_coll: float = 0.07
    goal_tolerance: float = 1.0
    dt: float = 0.2
    effort_substep: float = 0.01

    @staticmethod
    def from_dmpc(dmpc_config: CostWeights, **overrides: float) -> MetricsConfig:
        """The metrics priced with a DMPC config's own cost weights (``overrides`` by name on top)."""
        return MetricsConfig(**{**dmpc_config.weights(), **overrides})


def _penalty(violation: torch.Tensor, linear: float, quadratic: float) -> torch.Tensor:
    v = violation.clamp_min(0)
    return linear * v + quadratic * v**2


def pair_distances(pos: torch.Tensor, mask: torch.Tensor, scaling: tuple[float, float, float]):
    """Euclidean and E-norm distances of all pairs: ``([S,T,N,N], [S,T,N,N])``, inf on invalid pairs."""
    theta_inv = 1.0 / torch.tensor(scaling, dtype=pos.dtype, device=pos.device)
    diff = pos[:, :, :, None, :] - pos[:, :, None, :, :]
    N = pos.shape[2]
    valid = mask[:, None, :, None] & mask[:, None, None, :] & ~torch.eye(N, dtype=torch.bool, device=pos.device)
    eucl = torch.where(valid, diff.norm(dim=-1), torch.inf)
    enorm = torch.where(valid, (diff * theta_inv).norm(dim=-1), torch.inf)
    return eucl, enorm


def episode_metrics(episodes: TensorDictBase, config: MetricsConfig | None = None) -> TensorDict:
    """Per-episode metrics ``[S]`` (costs in raw units; divide by 1e5 for the paper's tables).

    Keys: the five incurred costs and ``total``; ``cohesion_after_15`` (cohesion from step 15 on,
    not part of ``total``); ``planned_total`` (when the episodes carry it);
    ``min_distance``, ``avg_distance``, ``max_distance`` (m, neighbour pairs), ``min_distance_e``
    (E-norm, all pairs), ``min_obstacle_distance`` (m), ``collisions`` (pairs·steps below r_coll
    plus drone·steps with obstacle distance below r_coll), ``goal_distance`` (min over time of the
    centroid's distance to the goal), ``reached``, ``success``; and per step ``min_distance_t``,
    ``avg_distance_t``, ``max_distance_t``, ``min_obstacle_distance_t`` ``[S,T]``.
    """
    c = config or MetricsConfig()
    pos_all = episodes[keys.AGENT_POS].to(torch.float64)
    mask = episodes[keys.AGENT_MASK]
    pos = pos_all[:, 1:]  # p(k), k = 1..T
    S, T, N, _ = pos.shape
    m = mask[:, None, :].to(torch.float64)
    goal = episodes[keys.SCENARIO_GOAL].to(torch.float64)
    own_goal = goal[:, None, None]  # [S,1,1,3]; each drone's own point with goal_spread > 0
    if keys.AGENT_GOAL_OFFSET in episodes.keys(include_nested=True):
        own_goal = own_goal + episodes[keys.AGENT_GOAL_OFFSET].to(torch.float64)[:, None]

    migration = (c.q_mig * ((pos - own_goal) ** 2).sum(-1) * m).sum((1, 2))
    accel = episodes[keys.AGENT_REFERENCE][..., 2, :].to(torch.float64)
    effort = (c.q_eft * (accel**2).sum(-1) * m).sum((1, 2))

    eucl, enorm = pair_distances(pos, mask, c.collision_scaling)
    flat_mask = mask[:, None].expand(S, T, N).reshape(S * T, N)
    nbr = nearest_neighbours(pos.reshape(S * T, N, 3), flat_mask, c.n_neighbours).reshape(S, T, N, -1)
    nvalid = nbr >= 0
    d_nb = torch.gather(eucl, 3, nbr.clamp_min(0))
    e_nb = torch.gather(enorm, 3, nbr.clamp_min(0))
    safe_agent = torch.where(nvalid, _penalty(c.r_min - e_nb, c.l_saf, c.q_saf), 0.0).sum((1, 2, 3))
    cohesion_t = torch.where(nvalid, _penalty(d_nb - c.r_coh, c.l_coh, c.q_coh), 0.0).sum((2, 3))  # [S,T]
    cohesion = cohesion_t.sum(1)
    cohesion_after_15 = cohesion_t[:, COHESION_FROM_STEP - 1:].sum(1)  # column t is step k = t + 1

    centre = episodes[keys.OBSTACLE_CENTER].to(torch.float64)
    axes = episodes[keys.OBSTACLE_AXES].to(torch.float64)
    M = centre.shape[1]
    _, sd, _ = ellipsoid_closest_point(pos[:, :, :, None, :], centre[:, None, None], axes[:, None, None])
    sd = torch.where(mask[:, None, :, None], sd, torch.inf)  # [S,T,N,M]
    safe_obstacle = torch.where(torch.isfinite(sd), _penalty(c.r_min - sd, c.l_saf, c.q_saf), 0.0).sum((1, 2, 3))

    d_min_t = torch.where(nvalid, d_nb, torch.inf).amin((2, 3))
    d_max_t = torch.where(nvalid, d_nb, -torch.inf).amax((2, 3))
    count = nvalid.sum((2, 3)).clamp_min(1)
    d_avg_t = torch.where(nvalid, d_nb, 0.0).sum((2, 3)) / count
    obs_min_t = sd.amin((2, 3)) if M > 0 else torch.full((S, T), torch.inf, dtype=pos.dtype)
    upper = torch.triu(torch.ones(N, N, dtype=torch.bool, device=pos.device), 1)
    pair_coll = ((enorm < c.r_coll) & upper).sum((1, 2, 3))
    obs_coll = (sd < c.r_coll).sum((1, 2, 3))
    n_real = mask.sum(-1).clamp_min(1).to(torch.float64)
    centroid = (pos * m[..., None]).sum(2) / n_real[:, None, None]
    goal_distance = (centroid - goal[:, None]).norm(dim=-1).amin(-1)
    collisions = pair_coll + obs_coll
    reached = goal_distance <= c.goal_tolerance
    out = {
        "migration": migration, "effort": effort, "safe_agent": safe_agent,
        "safe_obstacle": safe_obstacle, "cohesion": cohesion, "cohesion_after_15": cohesion_after_15,
        "total": migration + effort + safe_agent + safe_obstacle + cohesion,
        "min_distance": d_min_t.amin(-1), "avg_distance": d_avg_t.mean(-1), "max_distance": d_max_t.amax(-1),
        "min_distance_e": enorm.amin((1, 2, 3)), "min_obstacle_distance": obs_min_t.amin(-1),
        "collisions": collisions, "goal_distance": goal_distance, "reached": reached,
        "success": reached & (collisions == 0),
        "min_distance_t": d_min_t, "avg_distance_t": d_avg_t, "max_distance_t": d_max_t,
        "min_obstacle_distance_t": obs_min_t,
    }
    present = set(episodes.keys(include_nested=True))
    if keys.QP_PLANNED_COST in present:
        planned = episodes[keys.QP_PLANNED_COST].to(torch.float64)
        out["planned_total"] = torch.where(mask[:, None], torch.nan_to_num(planned), 0.0).sum((1, 2))
    if keys.QP_PLANNED_TERMS in present:
        terms = torch.nan_to_num(episodes[keys.QP_PLANNED_TERMS].to(torch.float64)) * m[..., None]
        for n, name in enumerate(COST_NAMES):
            out[f"planned_{name}"] = terms[..., n].sum((1, 2))
    out.update(_effort_accountings(episodes, c, m, present))
    if keys.AGENT_NEIGHBOURS in present:
        comm = (episodes[keys.AGENT_NEIGHBOURS] >= 0).sum(-1).to(torch.float64) * m  # [S,T,N]
        steps = m.expand_as(comm).sum((1, 2)).clamp_min(1)
        out["comm_neighbours"] = comm.sum((1, 2)) / steps
        several = (mask.sum(-1) > 1)[:, None, None]
        out["isolated_steps"] = ((comm == 0) & (m > 0) & several).sum((1, 2)).to(torch.float64)
    return TensorDict(out, batch_size=[S])


def _effort_accountings(episodes: TensorDictBase, c: MetricsConfig, m: torch.Tensor, present: set) -> dict:
    """``effort_drone`` and ``effort_fine`` (see the module docstring), when the episodes carry their inputs."""
    out = {}
    if keys.AGENT_VEL in present:
        vel = episodes[keys.AGENT_VEL].to(torch.float64)  # [S,T+1,N,3]
        accel = (vel[:, 1:] - vel[:, :-1]) / c.dt
        out["effort_drone"] = (c.q_eft * accel.square().sum(-1) * m).sum((1, 2))
    if keys.AGENT_CONTROL_POINTS in present:
        w = episodes[keys.AGENT_CONTROL_POINTS].to(torch.float64)  # [S,T,N,54] decided at k, run over [t_k, t_k+ΔT)
        n_sub = max(1, round(c.dt / c.effort_substep))
        t = torch.arange(n_sub, dtype=torch.float64) * (c.dt / n_sub)
        a = evaluate(w, PlanLayout(dt=c.dt), t, order=2)  # [S,T,N,n_sub,3]
        out["effort_fine"] = (c.q_eft * a.square().sum(-1).sum(-1) * m).sum((1, 2))
    return out


def summarise(metrics: TensorDictBase) -> dict[str, float]:
    """Scenario means (and worst cases) of the per-episode metrics, as plain floats for logging."""
    out: dict[str, float] = {}
    names = (*COST_NAMES, "total", "cohesion_after_15", "planned_total", *(f"planned_{n}" for n in COST_NAMES),
             "effort_drone", "effort_fine")
    for name in names:
        if name in metrics.keys():
            out[f"cost/{name}"] = float(metrics[name].mean()) / 1e5
    if "comm_neighbours" in metrics.keys():
        out["comm/neighbours"] = float(metrics["comm_neighbours"].mean())
        out["comm/isolated_steps"] = float(metrics["isolated_steps"].sum())
    for name in ("min_distance", "avg_distance", "max_distance", "min_distance_e", "min_obstacle_distance"):
        out[f"distance/{name}"] = float(metrics[name].mean())
    out["distance/min_distance_worst"] = float(metrics["min_distance"].min())
    out["distance/min_distance_e_worst"] = float(metrics["min_distance_e"].min())
    out["distance/min_obstacle_distance_worst"] = float(metrics["min_obstacle_distance"].min())
    out["safety/collisions"] = float(metrics["collisions"].sum())
    out["episode/success_rate"] = float(metrics["success"].double().mean())
    out["episode/reached_rate"] = float(metrics["reached"].double().mean())
    out["episode/goal_distance"] = float(metrics["goal_distance"].mean())
    out["episode/count"] = float(metrics.batch_size[0])
    return out
