"""PIQP backend: the sparse proximal interior-point solver, one CPU solve per batch sample.

``solve_dense`` converts each sample to ``scipy.sparse`` CSC (the upper triangle of ``Q``, which
is all PIQP reads; see :func:`swarmcast.qp.sparse.csc_batch`), solves
``min ½xᵀQx + qᵀx  s.t.  Gx ≤ h, Ax = b`` with ``piqp.SparseSolver`` and returns a
:class:`QPSolution` with duals in the convention ``Qx + q + Gᵀλ + Aᵀν = 0``, ``λ ≥ 0`` (PIQP's
``z_u`` and ``y`` are already in it). Not differentiable: ``x`` is a plain tensor on the input's
device.

PIQP's ``setup(P, c, A, b, G, h_l, h_u, x_l, x_u)`` takes the *lower* bound as its sixth
positional argument; the upper bound ``h`` is passed as ``h_u=`` by name.

Example:
    >>> import torch
    >>> from swarmcast.qp.piqp_backend import solve_dense
    >>> eye = torch.eye(2, dtype=torch.float64).expand(1, 2, 2)
    >>> Q, q, G, h = eye, -torch.ones(1, 2, dtype=torch.float64), eye, torch.full((1, 2), 0.5).double()
    >>> sol = solve_dense(Q, q, G, h, None, None)
    >>> [round(v, 6) for v in sol.x[0].tolist()], [round(v, 6) for v in sol.ineq_dual[0].tolist()]
    ([0.5, 0.5], [0.5, 0.5])
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import piqp
import torch

from swarmcast.qp.backend import Capabilities
from swarmcast.qp.inputs import prepare_dense
from swarmcast.qp.results import finalize, map_status
from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.sparse import csc_batch, to_numpy
from swarmcast.qp.validation import initial_status, validate

CAPABILITIES = Capabilities(name="piqp", differentiable=False, devices=("cpu",), batched=False, structured=False,
                            duals=True, iterations=True, output_dtype="input")

KKTSolver = Literal[
    "sparse_ldlt", "sparse_ldlt_eq_cond", "sparse_ldlt_ineq_cond", "sparse_ldlt_cond", "sparse_multistage"
]

_STATUS = {
    "PIQP_SOLVED": QPStatus.SOLVED,
    "PIQP_MAX_ITER_REACHED": QPStatus.MAX_ITER,
    "PIQP_PRIMAL_INFEASIBLE": QPStatus.INFEASIBLE,
    "PIQP_DUAL_INFEASIBLE": QPStatus.DUAL_INFEASIBLE,
}


def solve_dense(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
    *,
    eps_abs: float = 1e-9,
    eps_rel: float = 1e-10,
    max_iter: int = 250,
    kkt_solver: KKTSolver = "sparse_ldlt",
    residual_tol: float = 1e-6,
    verbose: bool = False,
) -> QPSolution:
    """Solve a batch of dense QPs with PIQP, sample by sample (shapes as in :mod:`swarmcast.qp.solve`).

    ``eps_abs``/``eps_rel`` are PIQP's absolute/relative primal and dual tolerances, ``max_iter``
    its iteration limit; ``residual_tol`` is the relative residual a ``SOLVED`` sample must meet
    (see :func:`swarmcast.qp.results.finalize`).
    """
    Q, q, G, h, A, b = prepare_dense(Q, q, G, h, A, b)
    checked = validate(Q, q, G, h, A, b)
    B, n = q.shape
    m, p = G.shape[1], A.shape[1]
    qn, hn, bn = to_numpy(q, h, b)
    P_list, G_list, A_list = csc_batch(Q, upper=True), csc_batch(G), csc_batch(A)
    x = np.zeros((B, n))
    lam = np.zeros((B, m))
    nu = np.zeros((B, p))
    iterations = np.zeros(B, dtype=np.int64)
    status = initial_status(checked)
    details = dict(checked.reasons)
    kkt = getattr(piqp, kkt_solver)

    for i in torch.nonzero(checked.valid).flatten().tolist():
        solver = piqp.SparseSolver()
        settings = solver.settings
        settings.eps_abs, settings.eps_rel, settings.max_iter = eps_abs, eps_rel, max_iter
        settings.verbose, settings.kkt_solver = verbose, kkt
        solver.setup(
            P_list[i],
            qn[i],
            A=A_list[i] if p else None,
            b=bn[i] if p else None,
            G=G_list[i] if m else None,
            h_u=hn[i] if m else None,  # by name: the sixth positional argument is the lower bound
        )
        result_status = solver.solve()
        result = solver.result
        status[i] = int(map_status(result_status.name, _STATUS))
        if status[i] != int(QPStatus.SOLVED):
            details[i] = f"piqp status {result_status.name}"
        x[i] = result.x
        if m:
            lam[i] = result.z_u
        if p:
            nu[i] = result.y
        iterations[i] = result.info.iter

    x_t, lam_t, nu_t = (torch.as_tensor(a, dtype=q.dtype, device=q.device) for a in (x, lam, nu))
    return finalize(
        Q, q, G, h, A, b,
        x=x_t, ineq_dual=lam_t, eq_dual=nu_t, status=status,
        iterations=torch.as_tensor(iterations, device=q.device), details=details,
        residual_tol=residual_tol, solver="piqp",
    )
