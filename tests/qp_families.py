"""Dense (qpth-style) QP families of different shapes for checking and timing the generic solve path
(``solve(Q, q, G, h, A, b, backend=...)``): the DMPC QP in its dense form, a bound-heavy family and
random feasible problems built the way qpth's own tests build theirs. A test helper (tests/unit/qp and
tests/benchmarks import it as ``qp_families``: tests/conftest.py puts tests/ on ``sys.path``).

Every family returns ``(Q, q, G, h, A, b)`` float64 with batch first: ``Q [B,n,n]`` symmetric
positive definite, ``q [B,n]``, ``G [B,m,n]``, ``h [B,m]``, ``A [B,p,n]``, ``b [B,p]``; every sample is
feasible by construction. Deterministic in ``seed``.

========== ==== ===== ==== ==================================================================
family       n    m    p   shape
========== ==== ===== ==== ==================================================================
dmpc        184   356   27  the DMPC QP of a mid-flight drone, its 130 slacks as variables
bounds       60   140    0  box bounds on every variable (120 rows) plus 20 dense rows
qpth         50    40   10  ``Q = LLᵀ + 10⁻³I``, dense ``G``, ``A``; ``h = Gz₀ + s₀``, ``b = Az₀``
========== ==== ===== ==== ==================================================================

Example:
    >>> from qp_families import FAMILIES
    >>> Q, q, G, h, A, b = FAMILIES["bounds"](batch=3)
    >>> tuple(Q.shape), tuple(G.shape), tuple(A.shape)
    ((3, 60, 60), (3, 140, 60), (3, 0, 60))
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from swarmcast.dmpc.problem import DMPCConfig, DMPCMatrices, build_dmpc_qp, midflight_inputs

F64 = torch.float64
Dense = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


def bounds(batch: int, seed: int = 0, n: int = 60, general: int = 20) -> Dense:
    """Box bounds ``-u ≤ x ≤ u`` on every variable, ``general`` dense rows and a dense, fairly
    ill-conditioned ``Q`` (eigenvalues 10⁻²…10²) whose unconstrained minimum lies outside the box."""
    gen = torch.Generator().manual_seed(seed)
    basis, _ = torch.linalg.qr(torch.randn(batch, n, n, generator=gen, dtype=F64))
    eig = torch.logspace(-2, 2, n, dtype=F64)
    Q = basis @ torch.diag_embed(eig.expand(batch, n)) @ basis.transpose(-1, -2)
    Q = 0.5 * (Q + Q.transpose(-1, -2))
    q = 5.0 * torch.randn(batch, n, generator=gen, dtype=F64)
    upper = 0.5 + torch.rand(batch, n, generator=gen, dtype=F64)
    eye = torch.eye(n, dtype=F64).expand(batch, n, n)
    rows = torch.randn(batch, general, n, generator=gen, dtype=F64)
    slack = torch.rand(batch, general, generator=gen, dtype=F64)
    G = torch.cat([eye, -eye, rows], dim=1)
    h = torch.cat([upper, upper, slack], dim=1)  # x = 0 is strictly feasible
    return Q, q, G, h, torch.zeros(batch, 0, n, dtype=F64), torch.zeros(batch, 0, dtype=F64)


def qpth(batch: int, seed: int = 0, n: int = 50, m: int = 40, p: int = 10) -> Dense:
    """Random feasible problems in the manner of qpth's tests: ``Q = LLᵀ + 10⁻³I``, dense ``G`` and
    ``A``, a point ``z₀`` and slack ``s₀ > 0`` with ``h = Gz₀ + s₀`` and ``b = Az₀``."""
    gen = torch.Generator().manual_seed(seed)
    L = torch.randn(batch, n, n, generator=gen, dtype=F64)
    Q = L @ L.transpose(-1, -2) + 1e-3 * torch.eye(n, dtype=F64)
    q = torch.randn(batch, n, generator=gen, dtype=F64)
    G = torch.randn(batch, m, n, generator=gen, dtype=F64)
    A = torch.randn(batch, p, n, generator=gen, dtype=F64)
    z0 = torch.randn(batch, n, generator=gen, dtype=F64)
    s0 = torch.rand(batch, m, generator=gen, dtype=F64)
    h = (G @ z0[..., None])[..., 0] + s0
    b = (A @ z0[..., None])[..., 0]
    return Q, q, G, h, A, b


def midflight_dense_qps(batch: int, seed: int = 0) -> Dense:
    """The DMPC QPs of :func:`swarmcast.dmpc.problem.midflight_inputs` in the dense (qpth) form
    (n = 184 with the 130 slacks as variables, m = 356, p = 27).

    >>> Q, q, G, h, A, b = midflight_dense_qps(2)
    >>> tuple(Q.shape), tuple(G.shape), tuple(A.shape)
    ((2, 184, 184), (2, 356, 184), (2, 27, 184))
    """
    qp, _ = build_dmpc_qp(midflight_inputs(batch, seed), DMPCMatrices.from_config(DMPCConfig()))
    return tuple(t.to(F64) for t in qp.to_dense())


FAMILIES: dict[str, Callable[..., Dense]] = {"dmpc": midflight_dense_qps, "bounds": bounds, "qpth": qpth}
