"""The batched DMPC QP of every drone (paper Eq. obj–nonneg; docs/dmpc.md §3), as a structured ``SoftQP``.

Each drone's QP is centred on its own measured position ``p̂_i`` (so data are translation
invariant and O(1–10)). Decision ``z = [w' (54) | ε (K·P) | δ (K·P) | ζ (M or M·P)]`` where
``w' = w - 1₁₈ ⊗ p̂_i`` are the centred Bézier control points. Rows: hard dynamic bounds (96,
pre-normalised), soft inter-agent safety (K·P), cohesion (K·P), obstacle (M or M·P), then, with
``collision_neighbours: sensed`` only, safety against the sensed drones (K_s·P); slacks ≥ 0.

Neighbour plans enter through one tensor, ``DMPCInputs.neighbour_plans [B, K, P, 3]`` (world
frame, the predicted ``Ũ_j``), so a predictor can replace the oracle without touching the builder.

Example:
    >>> from swarmcast.dmpc.problem import DMPCConfig, DMPCMatrices, example_inputs, build_dmpc_qp
    >>> mats = DMPCMatrices.from_config(DMPCConfig())
    >>> qp, info = build_dmpc_qp(example_inputs(batch=2), mats)
    >>> qp.n_plan, qp.n_soft, qp.n_hard, tuple(qp.A.shape)
    (54, 130, 96, (2, 27, 54))
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch

from swarmcast.qp.structured import SoftQP
from swarmcast.sim.bezier import PlanLayout, shift_plan
from swarmcast.sim.costs import CostWeights
from swarmcast.sim.dynamics import ModelConfig, discrete_model, prediction_matrices
from swarmcast.sim.geometry import ellipsoid_closest_point


@dataclasses.dataclass(frozen=True)
class DMPCConfig(CostWeights):
    """Weights, radii and bounds of the DMPC QP (paper values; docs/dmpc.md §3, §9 for the choices).

    The cost weights and radii are the fields of :class:`~swarmcast.sim.costs.CostWeights` (a
    recipe's ``dmpc:`` section stays one flat mapping). ``collision_scaling`` is Θ of the E-norm
    ``‖Θ⁻¹ d‖`` (downwash ellipsoid). ``dyn_samples``: ``odd`` constrains samples h = 1, 3, …, 15;
    ``all`` h = 1..15. ``obstacle_rows``: ``kcoll`` one row per obstacle at the first predicted
    violation; ``all_steps`` one row per obstacle and step.

    ``collision_neighbours`` (an extension, not the paper's; docs/dmpc.md §6.1): ``comm`` (default,
    the paper) constrains only the ``n_neighbours`` communication neighbours; ``sensed`` adds safety
    rows (no cohesion rows) against up to ``n_sensed`` more drones sensed within ``sensing_range`` m
    that are not communication neighbours, ranked by constant-velocity closest approach over the
    horizon. They send no plan: their positions are predicted at constant velocity from the sensed
    position and velocity. Messages keep the paper's rule (nearest ``n_neighbours`` in comm range).
    """

    v_max: float = 1.5
    a_max: float = 1.0
    dyn_samples: Literal["odd", "all"] = "odd"
    obstacle_rows: Literal["kcoll", "all_steps"] = "kcoll"
    migration: Literal["literal", "carrot"] = "literal"
    v_des: float = 0.5
    neighbour_positions: Literal["model", "reference"] = "model"
    n_obstacles: int = 2
    collision_neighbours: Literal["comm", "sensed"] = "comm"
    n_sensed: int = 8
    sensing_range: float = 3.0

    @property
    def sensed_slots(self) -> int:
        """``K_s``: the sensed-drone slots of every QP (0 unless ``collision_neighbours`` is ``sensed``)."""
        return self.n_sensed if self.collision_neighbours == "sensed" else 0

    def validate(self) -> None:
        positive = ("q_mig", "q_saf", "q_coh", "q_eft", "r_min", "r_coh", "v_max", "a_max", "v_des")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"dmpc.{name} must be > 0, got {getattr(self, name)}")
        for name in ("l_saf", "l_coh"):
            if getattr(self, name) < 0:
                raise ValueError(f"dmpc.{name} must be >= 0, got {getattr(self, name)}")
        if self.n_neighbours < 0 or self.n_obstacles < 0:
            raise ValueError("dmpc.n_neighbours and dmpc.n_obstacles must be >= 0")
        if len(self.collision_scaling) != 3 or min(self.collision_scaling) <= 0:
            raise ValueError(f"dmpc.collision_scaling must be 3 positive numbers, got {self.collision_scaling}")
        for name, allowed in (("dyn_samples", ("odd", "all")), ("obstacle_rows", ("kcoll", "all_steps")),
                              ("migration", ("literal", "carrot")),
                              ("neighbour_positions", ("model", "reference")),
                              ("collision_neighbours", ("comm", "sensed"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"dmpc.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.collision_neighbours == "sensed" and not (self.n_sensed >= 1 and self.sensing_range > 0):
            raise ValueError(f"dmpc.collision_neighbours: sensed needs n_sensed >= 1 and sensing_range > 0, got "
                             f"{self.n_sensed} and {self.sensing_range}")


@dataclasses.dataclass
class DMPCInputs:
    """What drone ``i`` knows at step ``k`` (``B`` drones flattened; world frame, float64).

    - ``pos [B,3]`` measured ``p̂_i``; ``vel [B,3]`` velocity (m/s)
    - ``reference [B,3,3]`` ``(ρ0, ρ1, ρ2)``: pinned reference pos/vel/acc at t = 0
    - ``own_plan [B,P,3]`` ``shift(U_i^{k-1})`` (linearisation of own motion)
    - ``neighbour_plans [B,K,P,3]`` predicted ``Ũ_j``; ``neighbour_pos/vel [B,K,3]``; ``neighbour_valid [B,K]``
    - ``obstacle_center/axes [B,M,3]``; ``goal [B,3]``
    - ``sensed_pos/vel [B,K_s,3]``, ``sensed_valid [B,K_s]``: the sensed drones that are not
      neighbours (``collision_neighbours: sensed``); ``None`` = every slot empty
    """

    pos: torch.Tensor
    vel: torch.Tensor
    reference: torch.Tensor
    own_plan: torch.Tensor
    neighbour_plans: torch.Tensor
    neighbour_pos: torch.Tensor
    neighbour_vel: torch.Tensor
    neighbour_valid: torch.Tensor
    obstacle_center: torch.Tensor
    obstacle_axes: torch.Tensor
    goal: torch.Tensor
    sensed_pos: torch.Tensor | None = None
    sensed_vel: torch.Tensor | None = None
    sensed_valid: torch.Tensor | None = None

    def check(self) -> None:
        """Raise ``ValueError`` naming the field on NaN/inf (the env catches NaN states earlier)."""
        for f in dataclasses.fields(self):
            t = getattr(self, f.name)
            if t is not None and t.is_floating_point() and not torch.isfinite(t).all():
                raise ValueError(f"DMPC input {f.name!r} contains NaN or inf; check the state and the predictor")


@dataclasses.dataclass
class BuildInfo:
    """Side products of building: ``origin [B,3]`` (the centring point), ``constant [B]`` (the dropped
    migration constant), ``k_coll [B,M]`` (obstacle row steps, 1-based), ``migration_offset [B,3P]``
    (free response minus migration reference, centred: the migration residual at ``w = 0``)."""

    origin: torch.Tensor
    constant: torch.Tensor
    k_coll: torch.Tensor
    migration_offset: torch.Tensor | None = None


@dataclasses.dataclass
class DMPCMatrices:
    """Constant matrices shared by every drone, step and scenario (built once, float64)."""

    config: DMPCConfig
    layout: PlanLayout
    A: torch.Tensor  # [6,6]
    B: torch.Tensor  # [6,3]
    A0: torch.Tensor  # [3P, 6]
    Lam: torch.Tensor  # [3P, 3P]
    F: torch.Tensor  # [3P, 54] reference positions from control points
    Phi: torch.Tensor  # [3P, 54] predicted positions from control points (Lam @ F)
    G1: torch.Tensor  # [3P, 54] reference velocities
    G2: torch.Tensor  # [3P, 54] reference accelerations
    Aeq: torch.Tensor  # [27, 54]
    Q: torch.Tensor  # [54, 54]
    G_dyn: torch.Tensor  # [n_dyn, 54], rows normalised
    h_dyn: torch.Tensor  # [n_dyn]

    @staticmethod
    def from_config(
        config: DMPCConfig, model: ModelConfig | None = None, layout: PlanLayout | None = None
    ) -> DMPCMatrices:
        model = model or ModelConfig()
        layout = layout or PlanLayout(dt=model.dt)
        A, B = discrete_model(model)
        A0, Lam = prediction_matrices(A, B, layout.horizon)
        F = layout.sample_matrix_3d(0)
        G1, G2 = layout.sample_matrix_3d(1), layout.sample_matrix_3d(2)
        Phi = Lam @ F
        Q = 2 * config.q_mig * Phi.T @ Phi + 2 * config.q_eft * G2.T @ G2
        Q = 0.5 * (Q + Q.T)
        samples = range(1, layout.horizon, 2) if config.dyn_samples == "odd" else range(1, layout.horizon)
        rows, rhs = [], []
        for M, bound in ((G1, config.v_max), (G2, config.a_max)):
            for sign in (1.0, -1.0):
                for h in samples:
                    for axis in range(3):
                        row = sign * M[3 * h + axis]
                        norm = row.norm()
                        rows.append(row / norm)
                        rhs.append(bound / norm)
        return DMPCMatrices(
            config=config, layout=layout, A=A, B=B, A0=A0, Lam=Lam, F=F, Phi=Phi, G1=G1, G2=G2,
            Aeq=layout.equality_matrix_3d(), Q=Q, G_dyn=torch.stack(rows), h_dyn=torch.stack(rhs),
        )

    @property
    def n_soft(self) -> int:
        c, P = self.config, self.layout.horizon
        n_obs = c.n_obstacles * (P if c.obstacle_rows == "all_steps" else 1)
        return 2 * c.n_neighbours * P + n_obs + c.sensed_slots * P

    def to(self, device: torch.device | str) -> DMPCMatrices:
        moved = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k, v in moved.items():
            if isinstance(v, torch.Tensor):
                moved[k] = v.to(device)
        return DMPCMatrices(**moved)


def _predicted_positions(mats: DMPCMatrices, pos_c: torch.Tensor, vel: torch.Tensor, plan_c: torch.Tensor):
    """Model-propagated positions ``[..., P, 3]`` from centred state and centred input plan."""
    x = torch.cat([pos_c, vel], dim=-1)  # [..., 6]
    out = x @ mats.A0.T + plan_c.flatten(-2) @ mats.Lam.T
    return out.unflatten(-1, (-1, 3))


def build_dmpc_qp(inputs: DMPCInputs, mats: DMPCMatrices) -> tuple[SoftQP, BuildInfo]:
    """Build all ``B`` DMPC QPs at once. Returns the centred ``SoftQP`` and :class:`BuildInfo`.

    Soft rows are ordered ``[saf (K,P) | coh (K,P) | obs (M[,P]) | sensed saf (K_s,P)]`` and so are
    the slacks (the last block only with ``collision_neighbours: sensed``). Every position is centred
    on the drone's own measured position (float64).
    """
    B, P = inputs.pos.shape[0], mats.layout.horizon
    dt = torch.float64
    origin = inputs.pos.to(dt)
    zero_pos = torch.zeros_like(origin)
    vel = inputs.vel.to(dt)
    # Own linearisation p̄_i(τ), τ = 1..P, and the free response S_τ A0 x̂_i.
    own_plan_c = inputs.own_plan.to(dt) - origin[:, None, :]
    p_bar = _predicted_positions(mats, zero_pos, vel, own_plan_c)  # [B,P,3]
    free = (torch.cat([zero_pos, vel], -1) @ mats.A0.T).unflatten(-1, (P, 3))  # [B,P,3]
    q, constant, resid = _migration_cost(inputs, mats, origin, free)
    # Every soft row is written into one buffer, block by block (no concatenated copies of the rows).
    K, Ks = inputs.neighbour_plans.shape[1], mats.config.sensed_slots
    F_obs, g_obs, k_coll = _obstacle_rows(inputs, mats, origin, p_bar, free)
    n_obs = F_obs.shape[1]
    F = origin.new_empty(B, 2 * K * P + n_obs + Ks * P, mats.layout.n_control)
    g = origin.new_empty(B, F.shape[1])
    blocks = (0, K * P, 2 * K * P, 2 * K * P + n_obs, F.shape[1])  # saf | coh | obs | sensed saf
    (n_saf, g_saf), (n_coh, g_coh) = _neighbour_rows(inputs, mats, origin, p_bar, free)
    _rows_into(F[:, blocks[0] : blocks[1]], n_saf, mats)
    _rows_into(F[:, blocks[1] : blocks[2]], n_coh, mats)
    F[:, blocks[2] : blocks[3]] = F_obs
    g[:, blocks[0] : blocks[1]], g[:, blocks[1] : blocks[2]] = g_saf.flatten(1), g_coh.flatten(1)
    g[:, blocks[2] : blocks[3]] = g_obs
    if Ks:
        n_sen, g_sen = _sensed_rows(inputs, mats, origin, p_bar, free)
        _rows_into(F[:, blocks[3] :], n_sen, mats)
        g[:, blocks[3] :] = g_sen.flatten(1)
    slack_linear, slack_quadratic = _slack_weights(mats.config, B, K * P, n_obs + Ks * P, origin)
    qp = SoftQP(
        Q=mats.Q.expand(B, -1, -1), q=q, G=mats.G_dyn.expand(B, -1, -1), h=mats.h_dyn.expand(B, -1),
        F=F, g=g,
        slack_linear=slack_linear, slack_quadratic=slack_quadratic,
        A=mats.Aeq.expand(B, -1, -1), b=_equality_rhs(inputs, mats, origin),
    )
    return qp, BuildInfo(origin=origin, constant=constant, k_coll=k_coll, migration_offset=resid)


def _migration_cost(inputs: DMPCInputs, mats: DMPCMatrices, origin: torch.Tensor, free: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The migration term's linear cost ``q [B,54]``, its dropped constant ``[B]`` and the residual
    ``free − reference [B,3P]`` (reference: the goal itself, or the v_des ramp towards it)."""
    c = mats.config
    B, P = origin.shape[0], mats.layout.horizon
    goal_c = inputs.goal.to(origin.dtype) - origin  # [B,3]
    if c.migration == "literal":
        ref = goal_c[:, None, :].expand(B, P, 3)
    else:
        dist = goal_c.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        tau = torch.arange(1, P + 1, dtype=origin.dtype, device=origin.device)[None, :, None]
        ref = torch.minimum(c.v_des * tau * mats.layout.dt, dist[:, None]) * (goal_c / dist)[:, None, :]
    resid = (free - ref).flatten(-2)  # [B,3P]
    return 2 * c.q_mig * resid @ mats.Phi, c.q_mig * (resid**2).sum(-1), resid


def _neighbour_rows(inputs: DMPCInputs, mats: DMPCMatrices, origin: torch.Tensor, p_bar: torch.Tensor,
                    free: torch.Tensor) -> tuple[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    """Linearised safety (ε) then cohesion (δ) rows against the K neighbours, each as ``(n [B,K,P,3],
    g [B,K,P])``: the row of slot k at step τ is ``nᵀ Φ_τ w ≤ g`` (:func:`_rows_into`); empty slots have
    ``n = 0`` and ``g = 1`` (trivially satisfied, shapes fixed)."""
    c = mats.config
    dt = origin.dtype
    nb_pos_c = inputs.neighbour_pos.to(dt) - origin[:, None, :]
    nb_plan_c = inputs.neighbour_plans.to(dt) - origin[:, None, None, :]
    if c.neighbour_positions == "model":
        p_tilde = _predicted_positions(mats, nb_pos_c, inputs.neighbour_vel.to(dt), nb_plan_c)
    else:
        p_tilde = shift_plan(nb_plan_c, 1)
    d_bar = _linearisation_point(p_bar[:, None] - p_tilde, nb_pos_c, c)  # [B,K,P,3]
    valid = inputs.neighbour_valid.to(torch.bool)[:, :, None]  # [B,K,1]
    offset = free[:, None] - p_tilde  # S_τ A0 x̂_i - p̃_j(τ)
    saf = _safety_rows(d_bar, offset, valid, mats)
    m_coh = d_bar / d_bar.norm(dim=-1, keepdim=True)
    g_coh = torch.where(valid, c.r_coh - (m_coh * offset).sum(-1), 1.0)
    return saf, (torch.where(valid[..., None], m_coh, 0.0), g_coh)


def _rows_into(out: torch.Tensor, normals: torch.Tensor, mats: DMPCMatrices) -> None:
    """Write the rows ``nᵀ Φ_τ`` of ``normals [B,K,P,3]`` into ``out [B, K·P, 54]`` (slot-major), in
    place: three multiply-adds over ``out`` instead of a product, a mask and a copy of the rows (one
    differentiable copy when the normals carry gradients)."""
    B, K, P, _ = normals.shape
    view = out.view(B, K, P, out.shape[-1])
    Phi_t = mats.Phi.unflatten(0, (P, 3))  # [P,3,54]
    if torch.is_grad_enabled() and (normals.requires_grad or Phi_t.requires_grad):
        # Differentiated (the KKT loss through the neighbour's QP): out= has no autograd, copy_ has.
        view.copy_(torch.einsum("bkpa,pan->bkpn", normals, Phi_t))
        return
    torch.mul(normals[..., 0, None], Phi_t[:, 0], out=view)
    view.addcmul_(normals[..., 1, None], Phi_t[:, 1])
    view.addcmul_(normals[..., 2, None], Phi_t[:, 2])


def _linearisation_point(d_bar: torch.Tensor, other_pos_c: torch.Tensor, c: DMPCConfig) -> torch.Tensor:
    """``d_bar [B,K,P,3]`` with degenerate points replaced by the measured offset, then by straight up."""
    theta_inv = 1.0 / torch.tensor(c.collision_scaling, dtype=d_bar.dtype, device=d_bar.device)
    fallback = (-other_pos_c)[:, :, None, :].expand_as(d_bar)
    up = torch.tensor([0.0, 0.0, 1e-3], dtype=d_bar.dtype, device=d_bar.device).expand_as(d_bar)
    fallback = torch.where((fallback * theta_inv).norm(dim=-1, keepdim=True) < 1e-6, up, fallback)
    return torch.where((d_bar * theta_inv).norm(dim=-1, keepdim=True) < 1e-6, fallback, d_bar)


def _safety_rows(d_bar: torch.Tensor, offset: torch.Tensor, valid: torch.Tensor, mats: DMPCMatrices
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Linearised E-norm safety rows at ``d_bar`` as ``(n [B,K,P,3], g [B,K,P])`` (the row is
    ``nᵀ Φ_τ w ≤ g``, :func:`_rows_into`), with ``offset`` = free response minus the other drone's
    predicted position; invalid slots have ``n = 0`` and ``g = 1``."""
    c = mats.config
    theta_inv = 1.0 / torch.tensor(c.collision_scaling, dtype=d_bar.dtype, device=d_bar.device)
    xi = (d_bar * theta_inv).norm(dim=-1, keepdim=True)
    n_saf = d_bar * theta_inv**2 / xi  # ∇‖Θ⁻¹d‖
    g_saf = -c.r_min + (n_saf * offset).sum(-1)
    # where, not a product: a NaN in an empty slot's data must not reach the rows.
    return torch.where(valid[..., None], -n_saf, 0.0), torch.where(valid, g_saf, 1.0)


def _sensed_rows(inputs: DMPCInputs, mats: DMPCMatrices, origin: torch.Tensor, p_bar: torch.Tensor,
                 free: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Safety rows against the ``K_s`` sensed drones as ``(n [B,K_s,P,3], g [B,K_s,P])`` (``K_s = 0``
    unless ``collision_neighbours: sensed``; rows as in :func:`_safety_rows`). A sensed drone's
    position is predicted at constant velocity, ``p̃(τ) = p̂ + τ ΔT v̂``; empty slots (and absent
    ``sensed_*`` inputs) are padded."""
    B, P, Ks = origin.shape[0], mats.layout.horizon, mats.config.sensed_slots
    dt, dev = origin.dtype, origin.device
    if Ks == 0:
        return origin.new_zeros(B, 0, P, 3), origin.new_zeros(B, 0, P)
    if inputs.sensed_pos is None:
        pos_c, vel = origin.new_zeros(B, Ks, 3), origin.new_zeros(B, Ks, 3)
        valid = torch.zeros(B, Ks, 1, dtype=torch.bool, device=dev)
    else:
        pos_c, vel = inputs.sensed_pos.to(dt) - origin[:, None, :], inputs.sensed_vel.to(dt)
        valid = inputs.sensed_valid.to(torch.bool)[:, :, None]
    if pos_c.shape[1] != Ks:
        raise ValueError(f"sensed_pos has {pos_c.shape[1]} slots, the config's n_sensed is {Ks}")
    tau = torch.arange(1, P + 1, dtype=dt, device=dev)[:, None] * mats.layout.dt  # [P,1]
    p_tilde = pos_c[:, :, None, :] + tau * vel[:, :, None, :]  # [B,K_s,P,3]
    d_bar = _linearisation_point(p_bar[:, None] - p_tilde, pos_c, mats.config)
    return _safety_rows(d_bar, free[:, None] - p_tilde, valid, mats)


def _obstacle_rows(inputs: DMPCInputs, mats: DMPCMatrices, origin: torch.Tensor, p_bar: torch.Tensor,
                   free: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Obstacle rows ζ: ``F [B,M(·P),54]``, ``g`` and the 1-based step of each obstacle's row ``k_coll [B,M]``
    (``kcoll``: one row per obstacle at its first violating step, else the closest; otherwise every step)."""
    c = mats.config
    B, P = origin.shape[0], mats.layout.horizon
    dev = origin.device
    Phi_t = mats.Phi.unflatten(0, (P, 3))  # [P,3,54]
    centre_c = inputs.obstacle_center.to(origin.dtype) - origin[:, None, :]  # [B,M,3]
    axes = inputs.obstacle_axes.to(origin.dtype)
    M = centre_c.shape[1]
    pts = p_bar[:, None].expand(B, M, P, 3)
    closest, sd, normal = ellipsoid_closest_point(pts, centre_c[:, :, None], axes[:, :, None])
    tau_idx = torch.arange(P, device=dev).expand(B, M, P)
    if c.obstacle_rows != "kcoll":
        F_obs = -torch.einsum("bmpa,pan->bmpn", normal, Phi_t).flatten(1, 2)
        g_obs = (-c.r_min + (normal * (free[:, None] - closest)).sum(-1)).flatten(1, 2)
        return F_obs, g_obs, tau_idx.amin(-1) + 1
    violating = sd < c.r_min
    first = torch.where(violating, tau_idx, P).amin(-1)
    k_idx = torch.where(first < P, first, sd.argmin(-1))  # [B,M] 0-based
    sel = k_idx[..., None, None].expand(B, M, 1, 3)
    nu = normal.gather(2, sel)[:, :, 0]
    qpt = closest.gather(2, sel)[:, :, 0]
    free_k = free[:, None].expand(B, M, P, 3).gather(2, sel)[:, :, 0]
    Phi_k = Phi_t[k_idx]  # [B,M,3,54]
    F_obs = -torch.einsum("bma,bman->bmn", nu, Phi_k)
    g_obs = -c.r_min + (nu * (free_k - qpt)).sum(-1)
    return F_obs, g_obs, k_idx + 1


def _slack_weights(c: DMPCConfig, B: int, n_pair: int, n_obs: int, like: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """The slacks' linear and quadratic weights ``[B, 2·n_pair + n_obs]`` in the soft rows' order."""
    ones = torch.ones(B, 1, dtype=like.dtype, device=like.device)
    slack_linear = torch.cat([c.l_saf * ones.expand(B, n_pair), c.l_coh * ones.expand(B, n_pair),
                              c.l_saf * ones.expand(B, n_obs)], dim=1)
    slack_quadratic = torch.cat([2 * c.q_saf * ones.expand(B, n_pair), 2 * c.q_coh * ones.expand(B, n_pair),
                                 2 * c.q_saf * ones.expand(B, n_obs)], dim=1)
    return slack_linear, slack_quadratic


def _equality_rhs(inputs: DMPCInputs, mats: DMPCMatrices, origin: torch.Tensor) -> torch.Tensor:
    """``b [B, n_eq]``: the pinned initial reference (centred), zeros for the C0..C2 continuity rows."""
    B = origin.shape[0]
    rho = inputs.reference.to(origin.dtype).clone()
    rho[:, 0] = rho[:, 0] - origin
    b = torch.zeros(B, mats.Aeq.shape[0], dtype=origin.dtype, device=origin.device)
    b[:, :9] = rho.reshape(B, 9)
    return b


def planned_terms(z: torch.Tensor, info: BuildInfo, mats: DMPCMatrices) -> torch.Tensor:
    """``[B, 5]`` float64: each objective term of Eq. (obj) at the solution ``z [B, nz]`` over the
    QP's own horizon (:data:`~swarmcast.sim.costs.COST_NAMES` order; the migration term includes the
    constant the QP drops, so the five sum to the objective + ``info.constant``; docs/dmpc.md §5).

    migration ``q_mig Σ_τ ‖p(k+τ|k) − r_τ‖²`` (τ = 1..P), effort ``q_eft Σ_h ‖f̈(t_h)‖²`` (h = 0..P−1),
    safe-agent ``Σ l_saf ε + q_saf ε²``, safe-obstacle ``Σ l_saf ζ + q_saf ζ²``, cohesion
    ``Σ l_coh δ + q_coh δ²``.
    """
    c = mats.config
    n_w = mats.layout.n_control
    z = z.to(torch.float64)
    w = z[:, :n_w]
    slack = z[:, n_w:]
    n_pair = c.n_neighbours * mats.layout.horizon
    n_sensed = c.sensed_slots * mats.layout.horizon
    eps, delta = slack[:, :n_pair], slack[:, n_pair:2 * n_pair]
    zeta = slack[:, 2 * n_pair:slack.shape[1] - n_sensed]
    eps = torch.cat([eps, slack[:, slack.shape[1] - n_sensed:]], dim=1)  # sensed safety counts as safe-agent
    migration = c.q_mig * (info.migration_offset + w @ mats.Phi.T).square().sum(-1)
    effort = c.q_eft * (w @ mats.G2.T).square().sum(-1)

    def penalty(x: torch.Tensor, linear: float, quadratic: float) -> torch.Tensor:
        return (linear * x + quadratic * x.square()).sum(-1)

    return torch.stack([migration, effort, penalty(eps, c.l_saf, c.q_saf), penalty(zeta, c.l_saf, c.q_saf),
                        penalty(delta, c.l_coh, c.q_coh)], dim=-1)


def plan_from_solution(
    z: torch.Tensor, origin: torch.Tensor, mats: DMPCMatrices
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """World-frame ``(control_points [B,54], plan [B,P,3], next_reference [B,3,3])`` from ``z [B,nz]``.

    ``next_reference`` is ``(f, ḟ, f̈)(ΔT)``: the pinned reference of the next step.
    """
    w_c = z[:, : mats.layout.n_control]
    w = (w_c.unflatten(-1, (-1, 3)) + origin[:, None, :]).flatten(-2)
    plan = (w @ mats.F.T).unflatten(-1, (-1, 3))
    return w, plan, reference_at(w, mats, sample=1)


def reference_at(w: torch.Tensor, mats: DMPCMatrices, sample: int | torch.Tensor) -> torch.Tensor:
    """``[B,3,3]`` reference (position, velocity, acceleration) of control points ``w [B,54]`` at
    input sample ``h`` (an int, or a ``[B]`` tensor of per-drone samples)."""
    out = []
    for M in (mats.F, mats.G1, mats.G2):
        rows = M.unflatten(0, (-1, 3))  # [P,3,54]
        if isinstance(sample, int):
            out.append(w @ rows[sample].T)
        else:
            out.append(torch.einsum("ban,bn->ba", rows[sample.clamp(0, rows.shape[0] - 1)], w))
    return torch.stack(out, dim=-2)


def example_inputs(batch: int = 2, seed: int = 0, n_neighbours: int = 4, n_obstacles: int = 2) -> DMPCInputs:
    """A plausible mid-flight input set near the funnel (for docs, tests and benchmarks)."""
    gen = torch.Generator().manual_seed(seed)
    dt = torch.float64
    pos = torch.rand(batch, 3, generator=gen, dtype=dt) * torch.tensor([3.0, 4.0, 1.0], dtype=dt)
    vel = torch.randn(batch, 3, generator=gen, dtype=dt) * 0.3
    plan = pos[:, None, :] + vel[:, None, :] * 0.2 * torch.arange(16, dtype=dt)[None, :, None]
    reference = torch.stack([pos, vel, torch.zeros_like(pos)], dim=1)
    offsets = torch.randn(batch, n_neighbours, 3, generator=gen, dtype=dt) * 0.6
    nb_pos = pos[:, None] + offsets
    nb_plan = nb_pos[:, :, None, :] + vel[:, None, None, :] * 0.2 * torch.arange(16, dtype=dt)[None, None, :, None]
    centres = torch.tensor([[12.0, 4.0, 0.0], [12.0, -4.0, 0.0]], dtype=dt)[:n_obstacles]
    axes = torch.tensor([[6.0, 3.5, 6.0], [6.0, 3.5, 6.0]], dtype=dt)[:n_obstacles]
    return DMPCInputs(
        pos=pos, vel=vel, reference=reference, own_plan=plan, neighbour_plans=nb_plan, neighbour_pos=nb_pos,
        neighbour_vel=vel[:, None].expand(batch, n_neighbours, 3).clone(),
        neighbour_valid=torch.ones(batch, n_neighbours, dtype=torch.bool),
        obstacle_center=centres.expand(batch, -1, -1).clone(), obstacle_axes=axes.expand(batch, -1, -1).clone(),
        goal=torch.tensor([18.0, 0.0, 0.0], dtype=dt).expand(batch, 3).clone(),
    )


def midflight_inputs(batch: int, seed: int = 0) -> DMPCInputs:
    """``batch`` inputs diversified like a swarm mid-flight (benchmarks, ``swarmcast bench``): speeds
    up to 1.4 m/s, pinned accelerations up to 0.8 m/s², goals 1-18 m away in any direction and about
    a quarter of the neighbour slots empty. Deterministic in ``seed``.

    >>> inputs = midflight_inputs(8)
    >>> tuple(inputs.pos.shape), tuple(inputs.neighbour_plans.shape), bool(inputs.neighbour_valid.all())
    ((8, 3), (8, 4, 16, 3), False)
    """

    inputs = example_inputs(batch=batch, seed=seed)
    gen = torch.Generator().manual_seed(1000 + seed)
    f64 = torch.float64

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=gen, dtype=f64)

    vel, acc = uniform(-1.4, 1.4, batch, 3), uniform(-0.8, 0.8, batch, 3)
    times = 0.2 * torch.arange(16, dtype=f64)[None, :, None]
    direction = torch.nn.functional.normalize(torch.randn(batch, 3, generator=gen, dtype=f64), dim=-1)
    return dataclasses.replace(
        inputs, vel=vel, reference=torch.stack([inputs.pos, vel, acc], dim=1),
        own_plan=inputs.pos[:, None, :] + vel[:, None, :] * times,
        neighbour_valid=torch.rand(inputs.neighbour_valid.shape, generator=gen) > 0.25,
        goal=inputs.pos + direction * uniform(1.0, 18.0, batch, 1),
    )

