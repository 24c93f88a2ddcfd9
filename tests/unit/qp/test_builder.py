"""The DMPC QP builder: structure, invariances, and solutions checked against physics and Clarabel."""

import dataclasses

import pytest
import torch

from swarmcast.dmpc.problem import (
    DMPCConfig,
    DMPCMatrices,
    build_dmpc_qp,
    example_inputs,
    plan_from_solution,
)
from swarmcast.qp import solve_soft

MATS = DMPCMatrices.from_config(DMPCConfig())


@pytest.fixture(scope="module")
def built():
    inputs = example_inputs(batch=8, seed=3)
    qp, info = build_dmpc_qp(inputs, MATS)
    sol = solve_soft(qp, backend="clarabel")
    return inputs, qp, info, sol


def test_sizes_match_the_paper_layout(built):
    _, qp, _, _ = built
    assert (qp.n_plan, qp.n_soft, qp.n_hard, qp.A.shape[1]) == (54, 130, 96, 27)
    Q, _q, G, _h, _A, _b = qp.to_dense()
    assert Q.shape[-1] == 184 and G.shape[1] == 356
    assert torch.linalg.eigvalsh(MATS.Q).min() > 0.05  # strictly PD (qpth's Cholesky check)


def test_solution_pins_reference_and_respects_dynamic_bounds(built):
    inputs, _qp, info, sol = built
    assert bool(sol.ok.all())
    w, plan, next_ref = plan_from_solution(sol.x, info.origin, MATS)
    torch.testing.assert_close(plan[:, 0], inputs.reference[:, 0], atol=1e-7, rtol=0)
    c = MATS.config
    vel = (w @ MATS.G1.T).unflatten(-1, (-1, 3))
    acc = (w @ MATS.G2.T).unflatten(-1, (-1, 3))
    constrained = list(range(1, 16, 2))
    assert vel[:, constrained].abs().max() <= c.v_max + 1e-6
    assert acc[:, constrained].abs().max() <= c.a_max + 1e-6
    torch.testing.assert_close(next_ref[:, 0], plan[:, 1], atol=1e-9, rtol=0)


def test_safety_rows_are_conservative(built):
    """With its slack at zero, a safety row guarantees the true E-distance ≥ r_min (convexity)."""
    inputs, _qp, info, sol = built
    c = MATS.config
    w_c = sol.x[:, :54]
    x = torch.cat([torch.zeros_like(inputs.vel), inputs.vel], -1)
    p_i = (x @ MATS.A0.T + w_c @ MATS.Phi.T).unflatten(-1, (16, 3))  # centred predicted positions
    nb_x = torch.cat([inputs.neighbour_pos - info.origin[:, None], inputs.neighbour_vel], -1)
    nb_plan = inputs.neighbour_plans - info.origin[:, None, None]
    p_j = (nb_x @ MATS.A0.T + nb_plan.flatten(-2) @ MATS.Lam.T).unflatten(-1, (16, 3))
    theta_inv = 1 / torch.tensor(c.collision_scaling, dtype=torch.float64)
    dist = ((p_i[:, None] - p_j) * theta_inv).norm(dim=-1)  # [B,K,P]
    eps = sol.x[:, 54 : 54 + 64].reshape(-1, 4, 16)
    tight = eps < 1e-9
    assert bool(tight.any())
    assert bool((dist[tight] >= c.r_min - 1e-6).all())


def test_padded_neighbour_slots_are_trivial():
    inputs = example_inputs(batch=3, seed=1)
    inputs.neighbour_valid[:, 2:] = False
    qp, _ = build_dmpc_qp(inputs, MATS)
    rows = torch.tensor([s * 16 + t for s in (2, 3) for t in range(16)])
    for offset in (0, 64):
        assert torch.count_nonzero(qp.F[:, offset + rows]) == 0
        assert bool((qp.g[:, offset + rows] == 1).all())
    sol = solve_soft(qp, backend="clarabel")
    assert sol.x[:, 54 + rows].abs().max() < 1e-7


def test_translation_invariance():
    a = example_inputs(batch=4, seed=5)
    shift = torch.tensor([3.0, -1.0, 0.5], dtype=torch.float64)
    b = dataclasses.replace(
        a, pos=a.pos + shift, reference=a.reference.clone(), own_plan=a.own_plan + shift,
        neighbour_plans=a.neighbour_plans + shift, neighbour_pos=a.neighbour_pos + shift,
        obstacle_center=a.obstacle_center + shift, goal=a.goal + shift)
    b.reference[:, 0] += shift
    qa, _ = build_dmpc_qp(a, MATS)
    qb, _ = build_dmpc_qp(b, MATS)
    for name in ("q", "g", "b", "F"):
        torch.testing.assert_close(getattr(qa, name), getattr(qb, name), atol=1e-9, rtol=1e-9)


def test_obstacle_row_uses_first_predicted_violation():
    inputs = example_inputs(batch=1, seed=0)
    # Put the drone just outside the first ellipsoid's surface, flying into it.
    inputs.pos[:] = torch.tensor([[12.0, 0.45, 0.0]], dtype=torch.float64)
    inputs.vel[:] = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    inputs.own_plan[:] = inputs.pos[:, None] + torch.tensor([0.0, 0.2, 0.0], dtype=torch.float64) * torch.arange(
        16, dtype=torch.float64)[:, None]
    _, info = build_dmpc_qp(inputs, MATS)
    assert 1 <= int(info.k_coll[0, 0]) <= 3  # reaches the y = 0.5 surface within a few steps
    assert int(info.k_coll[0, 1]) >= 1


@pytest.mark.parametrize("backend", ["piqp", "qpth"])
def test_backends_agree_with_clarabel_on_built_qps(built, backend):
    _, qp, _, ref = built
    small = dataclasses.replace(qp, **{f.name: getattr(qp, f.name)[:3] for f in dataclasses.fields(qp)})
    sol = solve_soft(small, backend=backend)
    tight = solve_soft(small, backend="clarabel")
    assert bool(sol.ok.all()), sol.message
    assert (sol.x - tight.x).abs().max() <= 1e-5
    del ref


def test_the_rows_carry_gradients_to_the_neighbour_plans_as_finite_differences_say():
    """The KKT loss differentiates the build w.r.t. the predicted neighbour plans: the rows built with
    gradients equal those built without, and d(Σ c·F + Σ d·g)/d(plans) matches central differences."""
    inputs = example_inputs(batch=3, seed=2)
    plans = inputs.neighbour_plans.detach().clone().requires_grad_(True)
    qp, _ = build_dmpc_qp(dataclasses.replace(inputs, neighbour_plans=plans), MATS)
    with torch.no_grad():
        plain, _ = build_dmpc_qp(inputs, MATS)
    assert torch.equal(qp.F.detach(), plain.F) and torch.equal(qp.g.detach(), plain.g)
    gen = torch.Generator().manual_seed(0)
    cF = torch.randn(qp.F.shape, generator=gen, dtype=torch.float64)
    cg = torch.randn(qp.g.shape, generator=gen, dtype=torch.float64)
    (grad,) = torch.autograd.grad((cF * qp.F).sum() + (cg * qp.g).sum(), plans)
    assert float(grad.abs().max()) > 0

    def value(p: torch.Tensor) -> float:
        with torch.no_grad():
            q, _ = build_dmpc_qp(dataclasses.replace(inputs, neighbour_plans=p), MATS)
        return float((cF * q.F).sum() + (cg * q.g).sum())

    eps = 1e-6
    for idx in ((0, 0, 3, 0), (1, 2, 10, 1), (2, 1, 15, 2)):
        up, down = plans.detach().clone(), plans.detach().clone()
        up[idx] += eps
        down[idx] -= eps
        fd = (value(up) - value(down)) / (2 * eps)
        assert fd == pytest.approx(float(grad[idx]), rel=1e-5, abs=1e-7), idx
