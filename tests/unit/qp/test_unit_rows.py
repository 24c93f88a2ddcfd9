"""Box bounds as unit rows in the condensed solver (``UnitSplitRows``): the split block acts exactly as
the dense rows it replaces, the bound-heavy family takes that path, and its solutions and gradients
equal those of the dense-row path and of finite differences."""

import pytest
import torch

import swarmcast.qp.condensed.reduction as reduction
from qp_families import bounds
from swarmcast.qp import QPStatus, solve
from swarmcast.qp.condensed.detect import DenseStructure
from swarmcast.qp.condensed.system import RowBlock, UnitSplitRows

F64 = torch.float64


def mixed_rows(batch: int = 5, k: int = 7, seed: int = 0) -> torch.Tensor:
    """``[B, 9, k]``: four unit rows of either sign (one column repeated) between five dense rows."""
    gen = torch.Generator().manual_seed(seed)
    M = torch.randn(batch, 9, k, generator=gen, dtype=F64)
    for row, col, sign in ((1, 3, 1.0), (2, 0, -1.0), (5, 3, -1.0), (8, 6, 1.0)):
        M[:, row] = 0.0
        M[:, row, col] = sign * (0.5 + torch.rand(batch, generator=gen, dtype=F64))
    return M


def test_split_rows_act_as_the_dense_rows():
    M = mixed_rows()
    split, plain = UnitSplitRows.from_rows(M, min_fraction=0.0), RowBlock(M, shared=False)
    assert isinstance(split, UnitSplitRows) and split.n_unit == 4 and split.m == 9
    gen = torch.Generator().manual_seed(1)
    y, u = torch.randn(5, 7, generator=gen, dtype=F64), torch.randn(5, 9, generator=gen, dtype=F64)
    d = torch.rand(5, 9, generator=gen, dtype=F64)
    torch.testing.assert_close(split.mv(y), plain.mv(y), rtol=0, atol=1e-13)
    torch.testing.assert_close(split.rmv(u), plain.rmv(u), rtol=0, atol=1e-13)
    torch.testing.assert_close(split.gram(d), M.mT @ (d[..., None] * M), rtol=0, atol=1e-12)
    rows = torch.tensor([4, 1])
    torch.testing.assert_close(split.subset(rows).mv(y[rows]), plain.mv(y)[rows], rtol=0, atol=1e-13)


def test_rows_without_a_unit_row_stay_one_dense_block():
    M = torch.randn(3, 4, 5, dtype=F64)
    assert type(UnitSplitRows.from_rows(M)) is RowBlock


def reduced(problem):
    Q, q, G, h, A, b = problem
    qp, _, _ = DenseStructure.trivial(q.shape[-1], G.shape[-2]).soft_qp(Q, q, G, h, A, b)
    return reduction.reduce_softqp(qp, rank_tol=1e-12)[0]


def test_the_bound_family_takes_the_unit_row_path():
    sys = reduced(bounds(batch=3, seed=0))
    assert isinstance(sys.hard, UnitSplitRows)
    assert sys.hard.n_unit == 120 and sys.hard.dense.m == 20


@pytest.fixture
def dense_rows_only(monkeypatch):
    """The condensed solver with every hard row dense (the path before unit rows)."""
    def plain(GN, shared, p):
        return RowBlock(GN, shared=shared)
    return lambda: monkeypatch.setattr(reduction, "_hard_rows", plain)


def test_solutions_and_gradients_equal_the_dense_row_path(one_thread, dense_rows_only):
    def solve_with_grads():
        Q, q, G, h, A, b = (t.clone().requires_grad_(True) for t in bounds(batch=6, seed=3))
        sol = solve(Q, q, G, h, A, b, backend="condensed")
        weights = torch.linspace(-1.0, 1.0, q.shape[-1], dtype=F64)
        (sol.x * weights).sum().backward()
        return sol, [t.grad for t in (Q, q, G, h)]

    split_sol, split_grads = solve_with_grads()
    dense_rows_only()
    plain_sol, plain_grads = solve_with_grads()
    assert (split_sol.status == int(QPStatus.SOLVED)).all()
    active = (split_sol.x.abs() > 0.4).sum()
    assert int(active) > 0  # some bounds are active, so the bound rows matter
    torch.testing.assert_close(split_sol.x, plain_sol.x, rtol=0, atol=1e-8)
    for ours, theirs in zip(split_grads, plain_grads, strict=True):
        torch.testing.assert_close(ours, theirs, rtol=1e-6, atol=1e-7)


def test_gradient_through_the_bounds_matches_finite_differences(one_thread):
    Q, q, G, h, A, b = bounds(batch=2, seed=4)
    weights = torch.linspace(-1.0, 1.0, q.shape[-1], dtype=F64)

    def loss(h_):
        return float((solve(Q, q, G, h_, A, b, backend="condensed").x * weights).sum())

    h_var = h.clone().requires_grad_(True)
    (solve(Q, q, G, h_var, A, b, backend="condensed").x * weights).sum().backward()
    x = solve(Q, q, G, h, A, b, backend="condensed").x
    # the upper bounds of the active columns: rows 0..59 are x ≤ u
    active = torch.nonzero((G[0, :60] @ x[0] - h[0, :60]).abs() < 1e-7).flatten()
    assert len(active) > 0
    eps = 1e-6
    for row in active[:3].tolist():
        e = torch.zeros_like(h)
        e[0, row] = eps
        fd = (loss(h + e) - loss(h - e)) / (2 * eps)
        assert abs(fd - float(h_var.grad[0, row])) <= 1e-5 * (1.0 + abs(fd)), (row, fd, h_var.grad[0, row])


@pytest.mark.parametrize("batch", [1, 3])
def test_a_column_major_q_without_soft_rows_or_equalities_is_solved(one_thread, batch):
    """Without slacks the Newton matrix starts as a copy of Q itself: a column-major Q (a transposed
    view, a Fortran-order array) must give the same answer as a row-major one."""
    Q, q, G, h, A, b = bounds(batch=batch, seed=6)
    column_major = Q.mT.contiguous().mT
    assert not column_major.is_contiguous()
    ours = solve(column_major, q, G, h, A, b, backend="condensed")
    reference = solve(Q.contiguous(), q, G, h, A, b, backend="condensed")
    assert (ours.status == int(QPStatus.SOLVED)).all()
    torch.testing.assert_close(ours.x, reference.x, rtol=0, atol=1e-10)


def test_a_few_bound_rows_among_many_dense_rows_stay_one_dense_block():
    M = torch.randn(2, 10, 6, dtype=F64)
    M[:, 0] = 0.0
    M[:, 0, 2] = 1.0  # one unit row of ten
    assert type(UnitSplitRows.from_rows(M)) is RowBlock
    assert isinstance(UnitSplitRows.from_rows(M, min_fraction=0.1), UnitSplitRows)


def test_a_gram_product_of_sparse_weights_reads_only_the_weighted_rows_and_is_exact():
    """The polish weights a few rows per sample: the gathered Gram product equals ``Mᵀ diag(d) M``,
    with samples that weight many rows (the dense product) mixed into the same batch."""
    import torch

    from swarmcast.qp.condensed.system import RowBlock

    gen = torch.Generator().manual_seed(5)
    B, m, k = 40, 130, 27
    M = torch.randn(B, m, k, generator=gen, dtype=torch.float64)
    d = torch.rand(B, m, generator=gen, dtype=torch.float64)
    d = torch.where(torch.rand(B, m, generator=gen) < 0.06, d, 0.0)
    d[3] = torch.rand(m, generator=gen, dtype=torch.float64)  # one sample weights every row
    d[4] = 0.0  # and one none
    rows = RowBlock(M, shared=False)
    assert rows._gram_sparse(d) is not None  # the gathered path is the one taken
    expected = M.mT @ (d[:, :, None] * M)
    assert torch.allclose(rows.gram(d, sparse=True), expected, rtol=1e-13, atol=1e-12)
    dense = torch.rand(B, m, generator=gen, dtype=torch.float64)
    assert rows._gram_sparse(dense) is None
    assert torch.allclose(rows.gram(dense, sparse=True), M.mT @ (dense[:, :, None] * M), rtol=1e-13, atol=1e-12)
