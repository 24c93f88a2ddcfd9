"""The piqp, clarabel and qpth backends against each other and on constructed edge cases."""

from __future__ import annotations

import functools

import pytest
import torch

from swarmcast.qp import QPStatus, SoftQP, solve
from swarmcast.qp import qpth_backend as qpth_module
from swarmcast.qp.solution import QPSolution

F64 = torch.float64
BACKENDS = ("piqp", "clarabel", "qpth")
SEEDS = (0, 1, 2)


@functools.cache
def random_dense(seed: int) -> tuple[torch.Tensor, ...]:
    return SoftQP.random(batch=6, n=10, mh=5, ms=8, p=2, seed=seed).to_dense()


@functools.cache
def reference(seed: int) -> QPSolution:
    return solve(*random_dense(seed), backend="clarabel", tol=1e-10)


def constructed(batch: int = 3, seed: int = 0) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
    """A QP with known solution ``x*`` and strictly complementary active set (rows 0, 1 active).

    Returns ``((Q, q, G, h, A, b), x*, λ*)``: ``n = 4``, ``m = 4`` (two active rows with
    ``λ ∈ [1, 2]``, two inactive with slack ≥ 0.5), ``p = 1``.
    """
    gen = torch.Generator().manual_seed(seed)
    n, m, p = 4, 4, 1
    L = torch.randn(batch, n, n, generator=gen, dtype=F64) * 0.3
    Q = L @ L.mT + torch.eye(n, dtype=F64)
    G = torch.randn(batch, m, n, generator=gen, dtype=F64)
    A = torch.randn(batch, p, n, generator=gen, dtype=F64)
    x = torch.randn(batch, n, generator=gen, dtype=F64)
    zeros = torch.zeros(batch, 2, dtype=F64)
    lam = torch.cat([1 + torch.rand(batch, 2, generator=gen, dtype=F64), zeros], -1)
    nu = torch.randn(batch, p, generator=gen, dtype=F64)
    slack = torch.cat([zeros, 0.5 + torch.rand(batch, 2, generator=gen, dtype=F64)], -1)
    q = -(_mv(Q, x) + _mv(G.mT, lam) + _mv(A.mT, nu))
    return (Q, q, G, _mv(G, x) + slack, A, _mv(A, x)), x, lam


def _mv(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (M @ v.unsqueeze(-1)).squeeze(-1)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("backend", ["piqp", "qpth"])
def test_primal_matches_clarabel(backend: str, seed: int) -> None:
    sol = solve(*random_dense(seed), backend=backend)
    ref = reference(seed)
    assert ref.ok.all() and sol.ok.all(), sol.message
    assert sol.x.dtype == F64 and sol.status.dtype == torch.int64 and sol.x.shape == ref.x.shape
    assert (sol.x - ref.x).abs().max() <= 1e-5
    assert (sol.objective - ref.objective).abs().max() <= 1e-6 * (1 + ref.objective.abs().max())
    assert sol.message == []


@pytest.mark.parametrize("seed", SEEDS)
def test_piqp_duals_match_clarabel(seed: int) -> None:
    Q, q, G, h, A, b = random_dense(seed)
    sol, ref = solve(Q, q, G, h, A, b, backend="piqp"), reference(seed)
    assert sol.ineq_dual is not None and ref.ineq_dual is not None
    assert sol.eq_dual is not None and ref.eq_dual is not None
    scale = 1 + ref.ineq_dual.abs().max()
    assert (sol.ineq_dual - ref.ineq_dual).abs().max() <= 1e-5 * scale
    assert (sol.eq_dual - ref.eq_dual).abs().max() <= 1e-5 * scale
    for s in (sol, ref):
        assert s.ineq_dual.min() >= -1e-8
        assert s.dual_residual.max() <= 1e-6 * (1 + q.abs().max())
        assert s.primal_residual.max() <= 1e-8


def test_qpth_has_no_duals() -> None:
    sol = solve(*random_dense(0), backend="qpth")
    assert sol.ineq_dual is None and sol.eq_dual is None
    assert torch.isnan(sol.dual_residual).all() and (sol.iterations == -1).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_known_solution_and_active_rows(backend: str) -> None:
    (Q, q, G, h, A, b), x_star, lam_star = constructed()
    sol = solve(Q, q, G, h, A, b, backend=backend)
    assert sol.ok.all(), sol.message
    assert (sol.x - x_star).abs().max() <= 1e-6
    gap = h - (G @ sol.x.unsqueeze(-1)).squeeze(-1)
    assert gap[:, :2].abs().max() <= 1e-6  # active
    assert gap[:, 2:].min() >= 0.4  # inactive
    if sol.ineq_dual is not None:
        assert (sol.ineq_dual - lam_star).abs().max() <= 1e-6


@pytest.mark.parametrize("backend", BACKENDS)
def test_bound_becomes_active(backend: str) -> None:
    """The unconstrained minimiser (x0 = 2) violates the hard row x0 ≤ 1, so the row is active."""
    n = 3
    Q = torch.eye(n, dtype=F64)
    q = torch.tensor([[-2.0, 0.5, 0.0]], dtype=F64)
    G = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=F64)
    h = torch.tensor([1.0, 5.0], dtype=F64)
    assert float(G[0] @ torch.linalg.solve(Q, -q[0])) > float(h[0])  # the free minimiser violates row 0
    sol = solve(Q, q, G, h, backend=backend)  # no equalities
    assert sol.ok.all(), sol.message
    assert abs(float(h[0] - G[0] @ sol.x[0])) <= 1e-6  # row 0 active
    torch.testing.assert_close(sol.x[0], torch.tensor([1.0, -0.5, 0.0], dtype=F64), atol=1e-6, rtol=0)
    if sol.ineq_dual is not None:
        torch.testing.assert_close(sol.ineq_dual[0], torch.tensor([1.0, 0.0], dtype=F64), atol=1e-6, rtol=0)


def _infeasible_batch() -> tuple[torch.Tensor, ...]:
    """Sample 0 has the contradictory rows x0 ≤ -1 and -x0 ≤ -1; sample 1 is feasible."""
    (Q, q, G, h, A, b), _, _ = constructed(batch=2)
    G, h = G.clone(), h.clone()
    G[0, :2] = 0.0
    G[0, 0, 0], G[0, 1, 0] = 1.0, -1.0
    h[0, :2] = -1.0
    return Q, q, G, h, A, b


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_hard_rows(backend: str) -> None:
    sol = solve(*_infeasible_batch(), backend=backend)
    if backend == "qpth":
        assert int(sol.status[0]) != QPStatus.SOLVED
    else:
        assert int(sol.status[0]) == QPStatus.INFEASIBLE
        assert sol.message[0].startswith("sample 0: primal infeasible")
    assert int(sol.status[1]) == QPStatus.SOLVED
    assert torch.isfinite(sol.x).all()
    assert len(sol.message) == 1 and sol.message[0].startswith("sample 0:")


def test_qpth_prints_nothing_on_a_failed_sample(capsys: pytest.CaptureFixture[str]) -> None:
    sol = solve(*_infeasible_batch(), backend="qpth")
    assert int(sol.status[0]) != QPStatus.SOLVED
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("backend", BACKENDS)
def test_nan_sample_is_invalid_input(backend: str) -> None:
    Q, q, G, h, A, b = (t.clone() for t in random_dense(0))
    G[2, 1, 3] = float("nan")
    q[4, 0] = float("inf")
    sol = solve(Q, q, G, h, A, b, backend=backend)
    assert sol.status.tolist() == [0, 0, int(QPStatus.INVALID_INPUT), 0, int(QPStatus.INVALID_INPUT), 0]
    assert (sol.x[[2, 4]] == 0).all() and torch.isfinite(sol.x).all()
    assert (sol.x[[0, 1, 3, 5]] - reference(0).x[[0, 1, 3, 5]]).abs().max() <= 1e-5
    assert [m.split(":")[0] for m in sol.message] == ["sample 2", "sample 4"]
    assert "NaN" in sol.message[0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_non_convex_or_asymmetric_q_is_invalid_input(backend: str) -> None:
    Q, q, G, h, A, b = (t.clone() for t in random_dense(1))
    Q[1] = Q[1] - 2 * torch.linalg.eigvalsh(Q[1])[-1] * torch.eye(Q.shape[-1], dtype=F64)  # negative definite
    Q[3, 0, 1] += 0.5  # not symmetric
    sol = solve(Q, q, G, h, A, b, backend=backend)
    invalid = int(QPStatus.INVALID_INPUT)
    assert sol.status.tolist() == [0, invalid, 0, invalid, 0, 0], sol.message
    assert "positive semidefinite" in sol.message[0] and "symmetric" in sol.message[1]


@pytest.mark.parametrize("backend", BACKENDS)
def test_shared_q_and_g_broadcast(backend: str) -> None:
    Q, q, G, h, A, b = random_dense(2)
    shared = solve(Q[0], q, G[0], h, A[0], b, backend=backend)
    batched = solve(Q[0].expand_as(Q).clone(), q, G[0].expand_as(G).clone(), h, A[0].expand_as(A).clone(), b,
                    backend=backend)
    assert shared.ok.all() and batched.ok.all()
    assert shared.batch_size == q.shape[0]
    assert (shared.x - batched.x).abs().max() <= 1e-9


@pytest.mark.parametrize("backend", ["piqp", "clarabel"])
def test_iteration_limit_is_max_iter(backend: str) -> None:
    sol = solve(*random_dense(0), backend=backend, max_iter=2)
    assert (sol.status == int(QPStatus.MAX_ITER)).all()
    assert all("iteration limit" in m for m in sol.message)


@pytest.mark.parametrize("backend", BACKENDS)
def test_unbounded_below(backend: str) -> None:
    """Q = 0 is convex but x0 is unbounded below; qpth cannot factorise a singular Q at all."""
    Q = torch.zeros(1, 2, 2, dtype=F64)
    q = torch.tensor([[-1.0, 0.0]], dtype=F64)
    G = torch.tensor([[[0.0, 1.0], [0.0, -1.0]]], dtype=F64)
    h = torch.ones(1, 2, dtype=F64)
    sol = solve(Q, q, G, h, backend=backend)
    expected = QPStatus.NUMERICAL if backend == "qpth" else QPStatus.DUAL_INFEASIBLE
    assert int(sol.status[0]) == expected, sol.message


def test_qpth_rank_deficient_equalities_fail_only_that_sample() -> None:
    Q, q, G, h, A, b = (t.clone() for t in random_dense(0))
    A[3, 1] = A[3, 0]
    b[3, 1] = b[3, 0]
    sol = solve(Q, q, G, h, A, b, backend="qpth")
    assert int(sol.status[3]) == QPStatus.NUMERICAL
    others = [0, 1, 2, 4, 5]
    assert sol.ok[others].all()
    assert (sol.x[others] - reference(0).x[others]).abs().max() <= 1e-5


def test_qpth_gradients_match_finite_differences() -> None:
    (Q, q, G, h, A, b), _, _ = constructed(batch=2, seed=3)
    c = torch.randn(2, 4, generator=torch.Generator().manual_seed(7), dtype=F64)
    leaves = [t.clone().requires_grad_(True) for t in (Q, q, G, h, A, b)]
    sol = qpth_module.solve_dense(*leaves)
    assert sol.ok.all(), sol.message
    (sol.x * c).sum().backward()
    assert all(t.grad is not None and torch.isfinite(t.grad).all() for t in leaves)

    def loss(q_: torch.Tensor, h_: torch.Tensor) -> torch.Tensor:
        ref = solve(Q, q_, G, h_, A, b, backend="clarabel", tol=1e-12)
        assert ref.ok.all()
        return (ref.x * c).sum(-1)  # samples are independent: one column per sample

    delta = 1e-5
    for index, (base, grad) in enumerate(((q, leaves[1].grad), (h, leaves[3].grad))):
        fd = torch.zeros_like(base)
        for j in range(base.shape[1]):
            step = torch.zeros_like(base)
            step[:, j] = delta
            args_plus = (base + step, h) if index == 0 else (q, base + step)
            args_minus = (base - step, h) if index == 0 else (q, base - step)
            fd[:, j] = (loss(*args_plus) - loss(*args_minus)) / (2 * delta)
        rel = (grad - fd).norm() / fd.norm()
        assert rel <= 1e-4, (index, rel, grad, fd)


def test_qpth_x_keeps_graph_and_zeroes_invalid_samples() -> None:
    Q, q, G, h, A, b = (t.clone() for t in random_dense(0))
    q[1, 0] = float("nan")
    q.requires_grad_(True)
    sol = solve(Q, q, G, h, A, b, backend="qpth")
    assert sol.x.requires_grad and int(sol.status[1]) == QPStatus.INVALID_INPUT
    sol.x.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all() and (q.grad[1] == 0).all()


@pytest.mark.parametrize(
    ("name", "mutate"),
    [
        ("Q", lambda a: {**a, "Q": a["Q"][:, :-1, :-1]}),
        ("h", lambda a: {**a, "h": a["h"][:, :-1]}),
        ("A", lambda a: {**a, "A": a["A"][:, :, :-1]}),
        ("q", lambda a: {**a, "q": a["q"].unsqueeze(-1)}),
        ("G", lambda a: {**a, "G": a["G"][:3]}),
    ],
)
def test_wrong_shape_raises_naming_the_argument(name: str, mutate) -> None:
    args = dict(zip("Q q G h A b".split(), random_dense(0), strict=True))
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        solve(**mutate(args), backend="piqp")
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        qpth_module.solve_dense(*mutate(args).values())
