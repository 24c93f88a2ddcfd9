"""Bézier matrices against an independent de Casteljau evaluation."""

import torch

from swarmcast.sim.bezier import PlanLayout, shift_plan

LAYOUT = PlanLayout()


def de_casteljau(points: torch.Tensor, s: float) -> torch.Tensor:
    """Evaluate a Bézier curve with control points ``[d+1, ...]`` at ``s`` by repeated interpolation."""
    pts = points.clone()
    while pts.shape[0] > 1:
        pts = (1 - s) * pts[:-1] + s * pts[1:]
    return pts[0]


def reference_by_casteljau(w: torch.Tensor, t: float) -> torch.Tensor:
    cp = w.reshape(LAYOUT.n_segments, LAYOUT.n_points, 3)
    seg = min(int(t / LAYOUT.segment_duration + 1e-9), LAYOUT.n_segments - 1)
    return de_casteljau(cp[seg], t / LAYOUT.segment_duration - seg)


def test_position_samples_match_de_casteljau():
    w = torch.randn(LAYOUT.n_control, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    U = (LAYOUT.sample_matrix_3d(0) @ w).reshape(LAYOUT.horizon, 3)
    for h in range(LAYOUT.horizon):
        torch.testing.assert_close(U[h], reference_by_casteljau(w, h * LAYOUT.dt), rtol=0, atol=1e-12)


def test_derivative_samples_match_finite_differences_of_de_casteljau():
    w = torch.randn(LAYOUT.n_control, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    V = (LAYOUT.sample_matrix_3d(1) @ w).reshape(LAYOUT.horizon, 3)
    Acc = (LAYOUT.sample_matrix_3d(2) @ w).reshape(LAYOUT.horizon, 3)
    eps = 1e-4
    for h in range(1, LAYOUT.horizon - 1):
        t = h * LAYOUT.dt
        if abs(t / LAYOUT.segment_duration - round(t / LAYOUT.segment_duration)) < 1e-9:
            continue  # junction: one-sided derivative differs unless the curve is continuous there
        f = lambda tt: reference_by_casteljau(w, tt)  # noqa: E731
        torch.testing.assert_close(V[h], (f(t + eps) - f(t - eps)) / (2 * eps), rtol=0, atol=1e-6)
        torch.testing.assert_close(Acc[h], (f(t + eps) - 2 * f(t) + f(t - eps)) / eps**2, rtol=0, atol=1e-4)


def test_bernstein_rows_sum_to_one_and_known_values():
    G0 = LAYOUT.sample_matrix(0)
    torch.testing.assert_close(G0.sum(-1), torch.ones(LAYOUT.horizon, dtype=torch.float64))
    expected = torch.tensor([0.32768, 0.4096, 0.2048, 0.0512, 0.0064, 0.00032], dtype=torch.float64)
    torch.testing.assert_close(G0[1, :6], expected)
    assert G0[15, 17] == 1.0  # last sample is the end of segment 2


def test_equality_rows_enforce_c2_continuity_and_initial_reference():
    A = LAYOUT.equality_matrix_3d()
    assert torch.linalg.matrix_rank(A) == 27
    rho = torch.tensor([[1.0, 2.0, 3.0], [0.1, -0.2, 0.3], [0.5, 0.0, -0.5]], dtype=torch.float64)
    b = torch.zeros(27, dtype=torch.float64)
    b[:9] = rho.reshape(9)
    # A random plan satisfying the equalities: minimum-norm solution plus a null-space component.
    w = torch.linalg.pinv(A) @ b + (torch.eye(54, dtype=torch.float64) - torch.linalg.pinv(A) @ A) @ (
        torch.randn(54, dtype=torch.float64))
    torch.testing.assert_close(A @ w, b, atol=1e-9, rtol=0)
    eps = 1e-6
    f = lambda tt: reference_by_casteljau(w, tt)  # noqa: E731
    torch.testing.assert_close(f(0.0), rho[0], atol=1e-9, rtol=0)
    torch.testing.assert_close((f(eps) - f(0.0)) / eps, rho[1], atol=1e-4, rtol=0)
    for junction in (1.0, 2.0):
        cp = w.reshape(3, 6, 3)
        s = int(junction)
        left, right = cp[s - 1], cp[s]
        torch.testing.assert_close(de_casteljau(left, 1.0), de_casteljau(right, 0.0), atol=1e-9, rtol=0)
        # first and second derivatives from the control-point differences (T_s = 1)
        torch.testing.assert_close(5 * (left[5] - left[4]), 5 * (right[1] - right[0]), atol=1e-8, rtol=0)
        torch.testing.assert_close(20 * (left[5] - 2 * left[4] + left[3]), 20 * (right[2] - 2 * right[1] + right[0]),
                                   atol=1e-7, rtol=0)


def test_shift_plan_holds_last_sample_and_accepts_per_slot_ages():
    plan = torch.arange(16.0)[:, None].expand(16, 3)[None, None].expand(1, 2, 16, 3)
    shifted = shift_plan(plan, 1)
    assert shifted[0, 0, 0, 0] == 1 and shifted[0, 0, -1, 0] == 15
    per_slot = shift_plan(plan, torch.tensor([[0, 3]]))
    assert per_slot[0, 0, 0, 0] == 0 and per_slot[0, 1, 0, 0] == 3 and per_slot[0, 1, -1, 0] == 15
