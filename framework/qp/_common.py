"""Helpers shared by the QP backends: input preparation, per-sample validation, result assembly.

Every backend follows the same three steps, and this module holds the parts that do not depend
on the solver:

1. :func:`prepare` broadcasts the arguments to a batch dim and checks their shapes (a whole-call
   error raises ``ValueError``);
2. :func:`validate` flags the samples that cannot be solved (NaN/inf, non-symmetric or non-convex
   ``Q``) as :attr:`QPStatus.INVALID_INPUT`;
3. :func:`finalize` zeroes failed iterates, computes residuals and objective, downgrades a
   ``SOLVED`` whose residuals are not small to ``NUMERICAL``, and builds the :class:`QPSolution`
   with a message per non-solved sample.

Example:
    >>> import torch
    >>> from swarmcast.qp._common import prepare, validate
    >>> Q = torch.tensor([[1.0, 0.0], [0.0, -1.0]], dtype=torch.float64)  # not convex
    >>> q = torch.zeros(2, 2, dtype=torch.float64); G = torch.eye(2, dtype=torch.float64)
    >>> Q, q, G, h, A, b = prepare(Q, q, G, torch.ones(2, dtype=torch.float64), None, None)
    >>> checked = validate(Q, q, G, h, A, b)
    >>> checked.valid.tolist(), checked.reasons[0]
    ([False, False], 'Q is not positive semidefinite (min eigenvalue -1)')
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np
import scipy.sparse as sp
import torch

from swarmcast.qp import residuals
from swarmcast.qp.solution import QPSolution, QPStatus

#: Relative tolerance of the symmetry and positive-semidefiniteness checks on ``Q``.
PSD_TOL = 1e-9

_DESCRIPTION = {
    QPStatus.MAX_ITER: "iteration limit reached",
    QPStatus.INFEASIBLE: "primal infeasible",
    QPStatus.NUMERICAL: "numerical failure",
    QPStatus.INVALID_INPUT: "invalid input",
    QPStatus.DUAL_INFEASIBLE: "dual infeasible (unbounded below)",
}


def prepare(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Broadcast to a batch dim and check shapes, as :func:`swarmcast.qp.solve` does (idempotent)."""
    from swarmcast.qp.solve import _check_dense_shapes, broadcast_dense  # solve imports us lazily

    Q, q, G, h, A, b = broadcast_dense(Q, q, G, h, A, b)
    _check_dense_shapes(Q, q, G, h, A, b)
    return Q, q, G, h, A, b


@dataclasses.dataclass
class Validation:
    """Outcome of :func:`validate`, all ``[B]``: ``valid`` (solvable), ``definite`` (``Q`` has a
    Cholesky factor, which qpth needs), and a reason per invalid sample index."""

    valid: torch.Tensor
    definite: torch.Tensor
    reasons: dict[int, str]


def validate(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor,
    b: torch.Tensor,
    tol: float = PSD_TOL,
) -> Validation:
    """Check each sample: finite data, symmetric ``Q`` and ``λ_min(Q) ≥ -tol·scale``.

    ``scale`` is ``max|Qᵢᵢ|`` (which bounds every ``|Qᵢⱼ|`` of a PSD matrix). Built to cost little
    next to a solve: finiteness is tested on per-sample sums (an overflowing sum counts as inf),
    symmetry on ``max(Q - Qᵀ)`` (antisymmetric, so its max is its max modulus), and definiteness by
    one batched Cholesky of ``Q`` (lower triangle); only the samples where that fails pay for an
    eigenvalue decomposition of the symmetric part. Runs without gradient tracking.
    """
    with torch.no_grad():
        B, n = q.shape
        finite = torch.ones(B, dtype=torch.bool, device=q.device)
        for t in (Q, q, G, h, A, b):
            if t.numel() > 0:
                finite &= torch.isfinite(t.reshape(B, -1).sum(-1))
        Qf = Q if bool(finite.all()) else torch.where(
            finite[:, None, None], Q, torch.eye(n, dtype=Q.dtype, device=Q.device))
        if n == 0:
            ones = torch.ones(B, dtype=torch.bool, device=q.device)
            return Validation(valid=finite, definite=ones, reasons=_reasons(finite, ones, ones, None, None))
        scale = torch.diagonal(Qf, dim1=-2, dim2=-1).abs().amax(-1).clamp_min(torch.finfo(Q.dtype).tiny)
        asym = (Qf - Qf.transpose(-1, -2)).reshape(B, -1).amax(-1)
        symmetric = asym <= tol * scale
        _, info = torch.linalg.cholesky_ex(Qf)
        definite = (info == 0) & finite & symmetric
        psd = definite.clone()
        min_eig = torch.full((B,), float("inf"), dtype=Q.dtype, device=Q.device)
        suspect = finite & symmetric & ~definite
        if bool(suspect.any()):
            Qs = Qf[suspect]
            min_eig[suspect] = torch.linalg.eigvalsh(0.5 * (Qs + Qs.transpose(-1, -2)))[:, 0]
            psd |= suspect & (min_eig >= -tol * scale)
        return Validation(valid=finite & symmetric & psd, definite=definite,
                          reasons=_reasons(finite, symmetric, psd, asym, min_eig))


def _reasons(
    finite: torch.Tensor,
    symmetric: torch.Tensor,
    psd: torch.Tensor,
    asym: torch.Tensor | None,
    min_eig: torch.Tensor | None,
) -> dict[int, str]:
    reasons: dict[int, str] = {}
    for i in torch.nonzero(~(finite & symmetric & psd)).flatten().tolist():
        if not finite[i]:
            reasons[i] = "NaN, inf or overflowing values in the data"
        elif not symmetric[i] and asym is not None:
            reasons[i] = f"Q is not symmetric (max |Q - Qᵀ| {float(asym[i]):.3g})"
        elif min_eig is not None:
            reasons[i] = f"Q is not positive semidefinite (min eigenvalue {float(min_eig[i]):.3g})"
    return reasons


def map_status(name: str, table: Mapping[str, QPStatus]) -> QPStatus:
    """A solver's status name to :class:`QPStatus`; names missing from ``table`` are ``NUMERICAL``."""
    return table.get(name, QPStatus.NUMERICAL)


def finalize(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor,
    b: torch.Tensor,
    *,
    x: torch.Tensor,
    status: torch.Tensor,
    iterations: torch.Tensor,
    ineq_dual: torch.Tensor | None,
    eq_dual: torch.Tensor | None,
    details: Mapping[int, str],
    residual_tol: float,
    solver: str,
) -> QPSolution:
    """Assemble the :class:`QPSolution` from a backend's raw per-sample results.

    - ``status`` (``[B]`` int64) is the solver's status mapped to :class:`QPStatus`; samples already
      marked ``INVALID_INPUT`` keep it. A ``SOLVED`` sample is downgraded to ``NUMERICAL`` when its
      iterate is not finite, when its primal residual exceeds ``residual_tol·(1 + max(|h|, |b|))``,
      or (duals known) when its dual residual exceeds ``residual_tol·(1 + max(|q|, |Qx|))``.
    - ``x`` keeps its autograd graph (qpth); non-finite or invalid-input samples become zeros
      (through ``torch.where``, so gradients of the others are untouched). Duals likewise.
    - Residuals and objective are diagnostics, computed without gradient; NaN for invalid input.
    - ``details`` adds solver-specific text to the message of a non-solved sample.
    """
    status = status.clone()
    invalid = status == int(QPStatus.INVALID_INPUT)
    with torch.no_grad():
        finite = torch.isfinite(x).all(-1)
        for dual in (ineq_dual, eq_dual):
            if dual is not None and dual.shape[-1] > 0:
                finite &= torch.isfinite(dual).all(-1)
    keep = finite & ~invalid
    x = torch.where(keep[:, None], x, torch.zeros_like(x))
    if ineq_dual is not None:
        ineq_dual = torch.where(keep[:, None], ineq_dual, torch.zeros_like(ineq_dual))
    if eq_dual is not None:
        eq_dual = torch.where(keep[:, None], eq_dual, torch.zeros_like(eq_dual))

    with torch.no_grad():
        xd = x.detach()
        primal = residuals.primal_residual(xd, G, h, A, b)
        dual = residuals.dual_residual(xd, Q, q, G, ineq_dual, A, eq_dual)
        objective = residuals.objective(xd, Q, q)
        rhs_scale = 1 + _max_abs(h, b)
        cost_scale = 1 + _max_abs(q, (Q @ xd.unsqueeze(-1)).squeeze(-1))
        primal_bad = ~(primal <= residual_tol * rhs_scale)
        dual_bad = ~(dual <= residual_tol * cost_scale) if ineq_dual is not None else torch.zeros_like(finite)
        solved = status == int(QPStatus.SOLVED)
        downgrade = solved & (~finite | primal_bad | dual_bad)
        status[downgrade] = int(QPStatus.NUMERICAL)
        nan = torch.full_like(primal, float("nan"))
        primal, dual, objective = (torch.where(invalid, nan, t) for t in (primal, dual, objective))

        messages: list[str] = []
        for i in torch.nonzero(status != int(QPStatus.SOLVED)).flatten().tolist():
            code = QPStatus(int(status[i]))
            text = f"sample {i}: {_DESCRIPTION[code]}"
            if bool(downgrade[i]):
                if not finite[i]:
                    text += f" ({solver} returned a non-finite iterate)"
                else:
                    text += f" ({solver}'s iterate fails the residual check: primal {float(primal[i]):.3g}"
                    text += f", dual {float(dual[i]):.3g})" if ineq_dual is not None else ")"
            elif i in details:
                text += f" ({details[i]})"
            messages.append(text)

    return QPSolution(
        x=x,
        status=status.to(torch.int64),
        iterations=iterations.to(torch.int64),
        primal_residual=primal,
        dual_residual=dual,
        objective=objective,
        ineq_dual=ineq_dual,
        eq_dual=eq_dual,
        message=messages,
    )


def _max_abs(*rows: torch.Tensor) -> torch.Tensor:
    """``[B]`` largest ``|entry|`` over the last dims of ``[B, k]`` tensors (0 when all are empty)."""
    joined = torch.cat([r.abs() for r in rows], dim=-1)
    return joined.amax(-1) if joined.shape[-1] else joined.new_zeros(joined.shape[0])


def initial_status(validation: Validation) -> torch.Tensor:
    """``[B]`` int64 status: ``INVALID_INPUT`` where validation failed, ``NUMERICAL`` elsewhere."""
    return torch.where(
        validation.valid,
        torch.full_like(validation.valid, int(QPStatus.NUMERICAL), dtype=torch.int64),
        torch.full_like(validation.valid, int(QPStatus.INVALID_INPUT), dtype=torch.int64),
    )


def to_numpy(*tensors: torch.Tensor) -> tuple[np.ndarray, ...]:
    """Detached float64 CPU numpy arrays (views where possible) for the CPU solvers."""
    return tuple(t.detach().to("cpu", torch.float64).numpy() for t in tensors)


def csc_batch(M: torch.Tensor, upper: bool = False) -> list[sp.csc_matrix]:
    """Per-sample ``scipy.sparse`` CSC matrices of ``M [B, r, c]`` (``upper``: its upper triangle).

    One batched ``torch.nonzero`` over the transposed batch yields every sample's entries already
    in CSC order; this is about twice as fast as ``csc_matrix(dense)`` sample by sample, and each
    sample keeps its own sparsity pattern (no explicit zeros).
    """
    T = M.detach().to("cpu", torch.float64).transpose(1, 2)
    if upper:
        T = T.tril()  # the transpose's lower triangle is M's upper triangle
    B, c, r = T.shape
    bi, ci, ri = torch.nonzero(T).unbind(1)
    data = T[bi, ci, ri].numpy()
    counts = torch.bincount(bi * c + ci, minlength=B * c).view(B, c)
    indptr = torch.zeros(B, c + 1, dtype=torch.int64)
    torch.cumsum(counts, 1, out=indptr[:, 1:])
    starts = [0, *indptr[:, -1].cumsum(0).tolist()]
    rows, indptr_np = ri.to(torch.int32).numpy(), indptr.to(torch.int32).numpy()
    return [
        sp.csc_matrix((data[starts[i] : starts[i + 1]], rows[starts[i] : starts[i + 1]], indptr_np[i]),
                      shape=(r, c))
        for i in range(B)
    ]
