"""A backend's raw per-sample results as a :class:`QPSolution`: status mapping, residual check, messages.

:func:`finalize` zeroes failed iterates, computes residuals and objective, downgrades a ``SOLVED``
whose residuals are not small to ``NUMERICAL``, and writes a message per non-solved sample;
:func:`map_status` translates a solver's status names.

Example:
    >>> import torch
    >>> from swarmcast.qp.results import finalize
    >>> from swarmcast.qp.inputs import prepare_dense
    >>> dense = prepare_dense(torch.eye(1).double(), -torch.ones(1, 1).double(), torch.eye(1).double(),
    ...                       0.5 * torch.ones(1).double(), None, None)
    >>> sol = finalize(*dense, x=torch.tensor([[0.5]]).double(), status=torch.zeros(1, dtype=torch.int64),
    ...                iterations=torch.ones(1), ineq_dual=torch.tensor([[0.5]]).double(),
    ...                eq_dual=torch.zeros(1, 0).double(), details={}, residual_tol=1e-6, solver="mine")
    >>> sol.status.tolist(), sol.message, float(sol.objective[0])
    ([0], [], -0.375)
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from swarmcast.qp import residuals
from swarmcast.qp.solution import QPSolution, QPStatus

_DESCRIPTION = {
    QPStatus.MAX_ITER: "iteration limit reached",
    QPStatus.INFEASIBLE: "primal infeasible",
    QPStatus.NUMERICAL: "numerical failure",
    QPStatus.INVALID_INPUT: "invalid input",
    QPStatus.DUAL_INFEASIBLE: "dual infeasible (unbounded below)",
}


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
