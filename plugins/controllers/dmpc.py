"""``DMPC`` controller: every real drone solves its QP (docs/dmpc.md §3) from the same information set.

Synchronous Jacobi DMPC: all QPs of all scenarios are built and solved as one batch. A failed
solve never raises: the drone repeats its previous plan shifted (and, after 3 consecutive
failures, hovers), and the failure is recorded in ``("agents","qp_status")``.

With ``warm_start=True`` (the default) and a backend that takes warm starts (``condensed``), each
drone's previous solution is kept in the controller and carried into its next QP
(:func:`swarmcast.dmpc.warm.carry_warm_start`): the guessed active set is solved and verified, and the
drones whose guess fails are solved cold (docs/dmpc.md §8.2). A drone's warm state is used only while
the env hands back the plan this controller returned for it (a reset, a new swarm or another batch
shape starts it cold); ``warm_start=False`` solves every QP cold::

    reads   ("agents","pos_measured"|"vel") [S,N,3], ("agents","pos_observed") [S,N,N,3] (if present:
            each drone's view of its neighbours and sensed drones), ("agents","reference") [S,N,3,3],
            ("agents","prev_plan") [S,N,P,3], ("agents","control_points") [S,N,54],
            ("agents","fail_streak") [S,N], ("agents","mask") [S,N], ("agents","neighbours") [S,N,K],
            ("pred","mean") [S,N,K,P,3], ("scenario","goal"|"obstacle_center"|"obstacle_axes"),
            ("agents","goal_offset") [S,N,3] m (if present: each drone's own migration point is the
            goal plus its offset, the scenarios' goal_spread)
    writes  ("agents","plan") [S,N,P,3] m, ("agents","next_reference") [S,N,3,3],
            ("agents","control_points") [S,N,54] (last successful, world frame, float64),
            ("agents","qp_status") [S,N], ("agents","fail_streak") [S,N],
            ("qp","iterations") [S,N], ("qp","primal_residual") [S,N], ("qp","planned_cost") [S,N],
            ("qp","planned_terms") [S,N,5] (migration, effort, safe-agent, safe-obstacle, cohesion over
            the horizon at the solution; NaN for a failed QP, 0 for padded drones)

Construction: ``DMPC(backend="condensed", config=None, model=None, solver_options=None,
warm_start=True)``. The framework builds it as ``DMPC(**init_args, **context)`` with the context of
:func:`swarmcast.core.contracts.controller_context` (``config`` = the dataset's ``dmpc:`` section,
``model``, ``backend``, ``solver_options``). ``config`` is a
:class:`swarmcast.dmpc.problem.DMPCConfig`, a frozen dataclass (the cost weights and radii of
:class:`swarmcast.sim.costs.CostWeights` plus the QP's bounds and options): copy it with changes by
``dataclasses.replace(config, r_min=0.3)``, never in place. A controller that wraps this one takes
``config`` (and ``**kwargs`` for the rest), changes its copy and passes both on (``WideDMPC`` in
``examples/swarmcast-example-plugins``).

Example:
    >>> import dataclasses
    >>> from swarmcast.dmpc.problem import DMPCConfig
    >>> from swarmcast_plugins.controllers.dmpc import DMPC
    >>> DMPC(backend="clarabel").backend
    'clarabel'
    >>> wide = DMPC(config=dataclasses.replace(DMPCConfig(), r_min=0.3))
    >>> wide.config.r_min, DMPCConfig().r_min
    (0.3, 0.15)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import CONTROLLER_OUT_KEYS, Controller
from swarmcast.dmpc.problem import (
    DMPCConfig,
    DMPCInputs,
    DMPCMatrices,
    build_dmpc_qp,
    plan_from_solution,
    planned_terms,
    reference_at,
)
from swarmcast.dmpc.warm import carry_warm_start
from swarmcast.qp import Backend, QPSolution, QPStatus, solve_soft
from swarmcast.qp.condensed.warm import WarmStart
from swarmcast.qp.solve import get_backend
from swarmcast.qp.structured import SoftQP
from swarmcast.sim.bezier import shift_plan
from swarmcast.sim.comm import gather_neighbour_states
from swarmcast.sim.dynamics import ModelConfig
from swarmcast.sim.neighbours import gather_agents, gather_observed, observed_positions, sensed_neighbours

HOVER_AFTER_FAILURES = 3
PLANNED_COST = keys.QP_PLANNED_COST


class DMPC(Controller):
    """Batched DMPC policy. ``backend`` picks the QP solver (see :mod:`swarmcast.qp.solve`).

    Args:
        backend: QP backend name; ``solver_options`` are passed to it.
        config: QP weights, radii and options (:class:`swarmcast.dmpc.problem.DMPCConfig`, a frozen
            dataclass: ``dataclasses.replace`` makes a changed copy), or a dict of its fields;
            default the paper's. Kept as ``self.config`` (validated).
        model: drone model (:class:`swarmcast.sim.dynamics.ModelConfig`), or a dict of its fields.
        warm_start: carry each drone's previous solution into its next QP (only for a backend whose
            capabilities declare ``warm_start``); ``False`` solves every step cold.
    """

    in_keys = [
        keys.AGENT_POS_MEASURED, keys.AGENT_VEL, keys.AGENT_REFERENCE, keys.AGENT_PREV_PLAN,
        keys.AGENT_CONTROL_POINTS, keys.AGENT_FAIL_STREAK, keys.AGENT_MASK, keys.AGENT_NEIGHBOURS,
        keys.PRED_MEAN, keys.SCENARIO_GOAL, keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES,
    ]
    out_keys = [*CONTROLLER_OUT_KEYS, keys.QP_ITERATIONS, keys.QP_PRIMAL_RESIDUAL, PLANNED_COST, keys.QP_PLANNED_TERMS]

    def __init__(
        self,
        backend: Backend = "condensed",
        config: DMPCConfig | dict[str, Any] | None = None,
        model: ModelConfig | dict[str, Any] | None = None,
        solver_options: dict[str, Any] | None = None,
        warm_start: bool = True,
    ) -> None:
        super().__init__()
        self.backend = backend
        self.config = DMPCConfig(**config) if isinstance(config, dict) else (config or DMPCConfig())
        self.model = ModelConfig(**model) if isinstance(model, dict) else (model or ModelConfig())
        self.config.validate()
        self.model.validate()
        self.solver_options = dict(solver_options or {})
        self.matrices = DMPCMatrices.from_config(self.config, self.model)
        self.failures = 0  # QPs failed since construction (also per step in qp_status)
        self.warm_start = bool(warm_start) and get_backend(backend).CAPABILITIES.warm_start
        self.warm_solves = 0  # QPs answered by their verified warm start since construction
        self.solves = 0
        self._warm: dict[str, torch.Tensor] | None = None

    def reset_warm_start(self) -> None:
        """Forget every drone's previous solution (the next step is solved cold)."""
        self._warm = None

    def _warm_guess(self, td: TensorDictBase, sel: tuple[torch.Tensor, ...], qp: SoftQP) -> WarmStart | None:
        """The carried warm start of the drones ``sel``, or ``None`` (no state, or another shape)."""
        st = self._warm
        ids = td[keys.AGENT_NEIGHBOURS]
        if st is None or st["plan"].shape != td[keys.AGENT_PREV_PLAN].shape or st["ids"].shape != ids.shape \
                or st["x"].shape[-1] != qp.n_variables or st["lam"].shape[-1] != qp.n_inequalities:
            return None
        # A drone continues its own flight only if the env hands back the plan we returned for it.
        same = (td[keys.AGENT_PREV_PLAN][sel] == st["plan"][sel]).flatten(1).all(-1)
        prev = WarmStart(x=st["x"][sel], ineq_dual=st["lam"][sel], active=st["active"][sel],
                         usable=st["ok"][sel] & same)
        return carry_warm_start(prev, st["ids"][sel], ids[sel], n_plan=qp.n_plan, n_hard=qp.n_hard,
                                horizon=self.matrices.layout.horizon)

    def _keep_warm(self, td: TensorDictBase, sel: tuple[torch.Tensor, ...], sol: QPSolution,
                   out_plan: torch.Tensor) -> None:
        """Store every drone's solution ``[S, N, …]`` for the next step's warm start."""
        S, N = td[keys.AGENT_MASK].shape
        new = WarmStart.from_solution(sol)
        st = {"x": new.x, "lam": new.ineq_dual, "active": new.active, "ok": new.usable}
        full = {}
        for name, v in st.items():
            full[name] = v.new_zeros(S, N, *v.shape[1:])
            full[name][sel] = v
        full["ids"] = td[keys.AGENT_NEIGHBOURS].clone()
        full["plan"] = out_plan.clone()
        self._warm = full

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = tensordict
        mask = td[keys.AGENT_MASK]
        S, N = mask.shape
        sel = mask.nonzero(as_tuple=True)  # (scenario, drone) of every real drone
        scen = sel[0]
        nb_pos, nb_vel = gather_neighbour_states(td)
        ids = td[keys.AGENT_NEIGHBOURS]
        pred = td[keys.PRED_MEAN]
        # A predictor that returns NaN must not take the DMPC down: hold that neighbour in place.
        finite = torch.isfinite(pred).flatten(-2).all(-1)
        pred = torch.where(finite[..., None, None], pred, nb_pos[..., None, :])
        prev_plan = td[keys.AGENT_PREV_PLAN]
        inputs = DMPCInputs(
            pos=td[keys.AGENT_POS_MEASURED][sel].double(), vel=td[keys.AGENT_VEL][sel].double(),
            reference=td[keys.AGENT_REFERENCE][sel].double(),
            own_plan=shift_plan(prev_plan[sel]).double(),
            neighbour_plans=pred[sel].double(), neighbour_pos=nb_pos[sel].double(),
            neighbour_vel=nb_vel[sel].double(), neighbour_valid=ids[sel] >= 0,
            obstacle_center=td[keys.OBSTACLE_CENTER][scen].double(),
            obstacle_axes=td[keys.OBSTACLE_AXES][scen].double(),
            goal=self._goals(td, sel),
            **self._sensed(td, ids, sel),
        )
        inputs.check()
        mats = self.matrices if self.matrices.Q.device == inputs.pos.device else self.matrices.to(inputs.pos.device)
        qp, info = build_dmpc_qp(inputs, mats)
        guess = self._warm_guess(td, sel, qp) if self.warm_start else None
        extra = {"warm_start": guess} if guess is not None else {}
        sol = solve_soft(qp, backend=self.backend, **self.solver_options, **extra)
        self.solves += sol.batch_size
        self.warm_solves += int(sol.warm.sum()) if sol.warm is not None else 0
        w, plan, next_ref = plan_from_solution(sol.x.detach(), info.origin, mats)
        ok = sol.ok

        # Fallback on failure: repeat the previous plan shifted; hover after repeated failures.
        streak = torch.where(ok, 0, td[keys.AGENT_FAIL_STREAK][sel] + 1)
        last_w = td[keys.AGENT_CONTROL_POINTS][sel].double()
        fb_plan = shift_plan(prev_plan[sel]).double()
        fb_ref = reference_at(last_w, mats, sample=(streak + 1).clamp(max=mats.layout.horizon - 1))
        hover = streak >= HOVER_AFTER_FAILURES
        rho0 = inputs.reference[:, 0]
        hover_ref = torch.stack([rho0, torch.zeros_like(rho0), torch.zeros_like(rho0)], dim=-2)
        fb_plan = torch.where(hover[:, None, None], rho0[:, None, :].expand_as(fb_plan), fb_plan)
        fb_ref = torch.where(hover[:, None, None], hover_ref, fb_ref)
        plan = torch.where(ok[:, None, None], plan, fb_plan)
        next_ref = torch.where(ok[:, None, None], next_ref, fb_ref)
        w = torch.where(ok[:, None], w, last_w)
        self.failures += int((~ok).sum())

        out_plan = td[keys.AGENT_POS_MEASURED][:, :, None, :].expand(S, N, mats.layout.horizon, 3).clone()
        out_plan[sel] = plan.to(out_plan.dtype)
        if self.warm_start:
            self._keep_warm(td, sel, sol, out_plan)
        out_ref = td[keys.AGENT_REFERENCE].clone()
        out_ref[sel] = next_ref.to(out_ref.dtype)
        out_w = td[keys.AGENT_CONTROL_POINTS].clone().double()
        out_w[sel] = w
        planned = sol.objective.detach() + info.constant
        terms = planned_terms(sol.x.detach(), info, mats)
        full_terms = torch.zeros(S, N, terms.shape[-1], dtype=torch.float64, device=mask.device)  # padding: 0
        full_terms[sel] = torch.where(ok[:, None], terms, float("nan"))
        td.set(keys.QP_PLANNED_TERMS, full_terms)
        results = {
            keys.AGENT_PLAN: out_plan, keys.AGENT_NEXT_REFERENCE: out_ref, keys.AGENT_CONTROL_POINTS: out_w,
            keys.AGENT_QP_STATUS: (sol.status, torch.int64), keys.AGENT_FAIL_STREAK: (streak, torch.int64),
            keys.QP_ITERATIONS: (sol.iterations, torch.int64),
            keys.QP_PRIMAL_RESIDUAL: (sol.primal_residual.detach(), torch.float64),
            PLANNED_COST: (torch.where(ok, planned, float("nan")), torch.float64),
        }
        for key, value in results.items():
            if isinstance(value, tuple):
                values, dtype = value
                full = torch.zeros(S, N, dtype=dtype, device=mask.device)
                full[sel] = values.to(dtype)
                value = full
            td.set(key, value)
        return td

    @staticmethod
    def _goals(td: TensorDictBase, sel: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """``[B, 3]`` each real drone's migration point: the scenario's goal, plus the drone's own
        ``AGENT_GOAL_OFFSET`` where the scenarios give one (``goal_spread > 0``)."""
        goal = td[keys.SCENARIO_GOAL][sel[0]].double()
        offset = td.get(keys.AGENT_GOAL_OFFSET, None)
        return goal if offset is None else goal + offset[sel].double()

    def _sensed(self, td: TensorDictBase, ids: torch.Tensor, sel: tuple[torch.Tensor, ...]) -> dict[str, Any]:
        """``sensed_pos/vel/valid`` of the real drones (``collision_neighbours: sensed``; else nothing):
        the drones sensed within ``sensing_range`` that are not communication neighbours, as each
        drone senses them (``("agents","pos_observed")`` when the sensing model writes it)."""
        c = self.config
        if c.sensed_slots == 0:
            return {}
        pos, vel = observed_positions(td), td[keys.AGENT_VEL]  # each drone's own view of the others
        lookahead = self.matrices.layout.horizon * self.matrices.layout.dt
        sensed = sensed_neighbours(pos, vel, td[keys.AGENT_MASK], ids, c.n_sensed, c.sensing_range, lookahead)
        return {"sensed_pos": gather_observed(pos, sensed)[sel].double(),
                "sensed_vel": gather_agents(vel, sensed)[sel].double(), "sensed_valid": sensed[sel] >= 0}

    def describe(self) -> dict[str, Any]:
        """Resolved configuration (for run configs and manifests)."""
        return {"backend": self.backend, "config": dataclasses.asdict(self.config),
                "model": dataclasses.asdict(self.model), "solver_options": self.solver_options,
                "warm_start": self.warm_start}


__all__ = ["DMPC", "HOVER_AFTER_FAILURES", "PLANNED_COST", "QPStatus"]
