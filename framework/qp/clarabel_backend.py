"""Clarabel backend: the robust conic interior-point solver, one CPU solve per batch sample.

``solve_dense`` writes each sample as Clarabel's conic form ``min ½xᵀPx + qᵀx  s.t.
Mx + s = r, s ∈ K`` with ``M = [A; G]``, ``r = [b; h]`` and ``K = {0}ᵖ × ℝ₊ᵐ`` (``ZeroConeT`` then
``NonnegativeConeT``), ``P`` the upper triangle of ``Q`` in CSC. Clarabel's dual ``z`` satisfies
``Px + q + Mᵀz = 0``, so ``z = [ν; λ]`` is already in the convention ``Qx + q + Gᵀλ + Aᵀν = 0``,
``λ ≥ 0``. Not differentiable: ``x`` is a plain tensor on the input's device.

Example:
    >>> import torch
    >>> from swarmcast.qp.clarabel_backend import solve_dense
    >>> eye = torch.eye(2, dtype=torch.float64).expand(1, 2, 2)
    >>> Q, q, G, h = eye, -torch.ones(1, 2, dtype=torch.float64), eye, torch.full((1, 2), 0.5).double()
    >>> sol = solve_dense(Q, q, G, h, None, None)
    >>> [round(v, 6) for v in sol.x[0].tolist()], [round(v, 6) for v in sol.ineq_dual[0].tolist()]
    ([0.5, 0.5], [0.5, 0.5])
"""

from __future__ import annotations

from typing import Literal

import clarabel
import numpy as np
import torch

from swarmcast.qp.backend import Capabilities
from swarmcast.qp.inputs import prepare_dense
from swarmcast.qp.results import finalize, map_status
from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.sparse import csc_batch, to_numpy
from swarmcast.qp.validation import initial_status, validate

CAPABILITIES = Capabilities(name="clarabel", differentiable=False, devices=("cpu",), batched=False,
                            structured=False, duals=True, iterations=True, output_dtype="input")

DirectSolveMethod = Literal["auto", "qdldl", "faer"]

# "Almost" and stalled outcomes count as solved only if the residual check in finalize passes.
_STATUS = {
    "Solved": QPStatus.SOLVED,
    "AlmostSolved": QPStatus.SOLVED,
    "InsufficientProgress": QPStatus.SOLVED,
    "MaxIterations": QPStatus.MAX_ITER,
    "MaxTime": QPStatus.MAX_ITER,
    "PrimalInfeasible": QPStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": QPStatus.INFEASIBLE,
    "DualInfeasible": QPStatus.DUAL_INFEASIBLE,
    "AlmostDualInfeasible": QPStatus.DUAL_INFEASIBLE,
}


def solve_dense(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
    *,
    tol: float = 1e-10,
    max_iter: int = 200,
    direct_solve_method: DirectSolveMethod = "auto",
    residual_tol: float = 1e-6,
    verbose: bool = False,
) -> QPSolution:
    """Solve a batch of dense QPs with Clarabel, sample by sample (shapes as in :mod:`swarmcast.qp.solve`).

    ``tol`` sets Clarabel's ``tol_gap_abs``, ``tol_gap_rel`` and ``tol_feas``; the infeasibility
    tolerances keep their defaults (1e-8) so that tightening ``tol`` does not make feasible problems
    look infeasible. ``AlmostSolved`` and ``InsufficientProgress`` (what Clarabel reports when it
    stalls just short of a very tight ``tol``) become ``SOLVED`` only if the residuals pass
    ``residual_tol`` (see :func:`swarmcast.qp.results.finalize`).
    """
    Q, q, G, h, A, b = prepare_dense(Q, q, G, h, A, b)
    checked = validate(Q, q, G, h, A, b)
    B, n = q.shape
    m, p = G.shape[1], A.shape[1]
    qn, rhs = to_numpy(q, torch.cat([b, h], dim=-1))
    P_list, M_list = csc_batch(Q, upper=True), csc_batch(torch.cat([A, G], dim=1))
    x = np.zeros((B, n))
    z = np.zeros((B, p + m))
    iterations = np.zeros(B, dtype=np.int64)
    status = initial_status(checked)
    details = dict(checked.reasons)

    settings = clarabel.DefaultSettings()
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    settings.max_iter, settings.verbose = max_iter, verbose
    settings.direct_solve_method = direct_solve_method
    cones = ([clarabel.ZeroConeT(p)] if p else []) + ([clarabel.NonnegativeConeT(m)] if m else [])

    for i in torch.nonzero(checked.valid).flatten().tolist():
        solution = clarabel.DefaultSolver(P_list[i], qn[i], M_list[i], rhs[i], cones, settings).solve()
        name = str(solution.status)
        status[i] = int(map_status(name, _STATUS))
        if name != "Solved":
            details[i] = f"clarabel status {name}"
        x[i] = solution.x
        z[i] = solution.z
        iterations[i] = solution.iterations

    x_t, nu_t, lam_t = (torch.as_tensor(a, dtype=q.dtype, device=q.device) for a in (x, z[:, :p], z[:, p:]))
    return finalize(
        Q, q, G, h, A, b,
        x=x_t, ineq_dual=lam_t, eq_dual=nu_t, status=status,
        iterations=torch.as_tensor(iterations, device=q.device), details=details,
        residual_tol=residual_tol, solver="clarabel",
    )
