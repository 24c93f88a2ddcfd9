"""The batched result record every QP backend returns, and the per-sample status codes.

A failed solve never raises in the middle of a rollout: it becomes a status per sample, and the
caller decides (the DMPC controller falls back to the previous plan, shifted).

Example:
    >>> import torch
    >>> from swarmcast.qp.solution import QPStatus
    >>> int(QPStatus.SOLVED)
    0
"""

from __future__ import annotations

import dataclasses
import enum

import torch


class QPStatus(enum.IntEnum):
    """Per-sample outcome of a QP solve (stored as int64 in datasets)."""

    SOLVED = 0
    MAX_ITER = 1  # stopped at the iteration limit without meeting tolerances
    INFEASIBLE = 2  # primal (hard part) infeasible
    NUMERICAL = 3  # NaN/inf iterates, failed factorisation, residual check failed
    INVALID_INPUT = 4  # NaN/inf in the data, non-convex Q, bad shapes of one sample
    DUAL_INFEASIBLE = 5  # unbounded below


@dataclasses.dataclass
class QPSolution:
    """Batched QP solution for ``min ½ xᵀQx + qᵀx  s.t.  Gx ≤ h, Ax = b``.

    Shapes (``B`` batch, ``n`` variables, ``m`` inequalities, ``p`` equalities):

    - ``x``: ``[B, n]`` primal solution (NaN-free; the starting point or zeros where failed)
    - ``ineq_dual``: ``[B, m]`` multipliers λ ≥ 0 of ``Gx ≤ h`` or ``None``
    - ``eq_dual``: ``[B, p]`` multipliers ν of ``Ax = b`` or ``None``
    - ``status``: ``[B]`` int64 :class:`QPStatus`
    - ``iterations``: ``[B]`` int64
    - ``primal_residual``: ``[B]`` float64, ``max(‖(Gx-h)₊‖∞, ‖Ax-b‖∞)``
    - ``dual_residual``: ``[B]`` float64, ``‖Qx+q+Gᵀλ+Aᵀν‖∞`` (NaN when duals are unknown)
    - ``objective``: ``[B]`` float64, ``½ xᵀQx + qᵀx``
    - ``warm``: ``[B]`` bool, True where the answer is a verified warm start (the guessed active set
      solved and checked; no interior-point iteration), False where it came from the cold path;
      ``None`` when no warm start was offered (every backend but ``condensed``, and cold calls)
    """

    x: torch.Tensor
    status: torch.Tensor
    iterations: torch.Tensor
    primal_residual: torch.Tensor
    dual_residual: torch.Tensor
    objective: torch.Tensor
    ineq_dual: torch.Tensor | None = None
    eq_dual: torch.Tensor | None = None
    message: list[str] = dataclasses.field(default_factory=list)
    warm: torch.Tensor | None = None

    @property
    def ok(self) -> torch.Tensor:
        """``[B]`` bool, True where the sample solved."""
        return self.status == int(QPStatus.SOLVED)

    @property
    def batch_size(self) -> int:
        return int(self.x.shape[0])
