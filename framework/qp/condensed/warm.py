"""Warm starts of the condensed solver: guess the active set from a previous solution, solve its
equality-constrained KKT system once (batched), verify it, and hand every sample that fails to the
interior point.

A :class:`WarmStart` carries a previous solution in the layout of :class:`~swarmcast.qp.solution.QPSolution`
(``x = [w; s]``, multipliers of the rows ``[hard; soft; s ≥ 0]``) and a guessed active set, already mapped
onto the new problem's rows by the caller (the DMPC controller maps neighbour slots,
:mod:`swarmcast.dmpc.warm`). :func:`warm_solve` runs the polish of
:func:`~swarmcast.qp.condensed.system.polish` on that guess (``warm_rounds`` solves, each after a
primal–dual active-set correction) and accepts a sample only when its primal violation, negative
multipliers and stationarity are below the solver's tolerance *and* its exact merit (residuals and
complementarity gap, :func:`~swarmcast.qp.condensed.interior_point.merit`) passes the same check as a
cold polished answer. A warm start of another shape (batch, variables or rows) is ignored.

Example:
    >>> from swarmcast.qp.condensed.solver import solve_structured
    >>> from swarmcast.qp.condensed.warm import WarmStart
    >>> from swarmcast.qp.structured import SoftQP
    >>> qp = SoftQP.random(batch=3, n=6, mh=4, ms=5, p=2, seed=0)
    >>> cold = solve_structured(qp)
    >>> warm = solve_structured(qp, warm_start=WarmStart.from_solution(cold))
    >>> warm.warm.tolist(), bool((warm.x - cold.x).abs().max() < 1e-7)
    ([True, True, True], True)
"""

from __future__ import annotations

import dataclasses

import torch

from swarmcast.qp.condensed.interior_point import merit, problem_scales
from swarmcast.qp.condensed.options import CondensedOptions
from swarmcast.qp.condensed.system import ReducedSystem, Tensor, amax, polish
from swarmcast.qp.solution import QPSolution

#: A multiplier counts as active above this fraction of ``1 + ‖λ‖∞`` of its sample.
ACTIVE_TOL = 1e-7


@dataclasses.dataclass
class WarmStart:
    """A previous solution and its active set, mapped onto the rows of the problem about to be solved.

    Shapes (``B`` batch, ``n`` plan variables, ``ms`` soft rows, ``m = mh + 2ms``): ``x [B, n + ms]``
    (``z = [w; s]``), ``ineq_dual [B, m]`` (rows ``[hard; soft; s ≥ 0]``), ``active [B, m]`` bool,
    ``usable [B]`` bool (False: no guess for this sample, it is solved cold).
    """

    x: Tensor
    ineq_dual: Tensor
    active: Tensor
    usable: Tensor

    @staticmethod
    def from_solution(sol: QPSolution, active_tol: float = ACTIVE_TOL) -> WarmStart:
        """The warm start of a ``condensed`` solution: rows with ``λ > active_tol (1 + ‖λ‖∞)`` are
        active; only solved samples are usable."""
        if sol.ineq_dual is None:
            raise ValueError("a warm start needs the inequality multipliers (ineq_dual) of the solution")
        lam = sol.ineq_dual.detach().to(torch.float64)
        active = lam > active_tol * (1.0 + amax(lam))[:, None]
        return WarmStart(x=sol.x.detach().to(torch.float64), ineq_dual=lam, active=active, usable=sol.ok.clone())

    def fits(self, batch: int, n: int, mh: int, ms: int) -> bool:
        """Whether this warm start has the shapes of a problem with these sizes."""
        m = mh + 2 * ms
        return (tuple(self.x.shape) == (batch, n + ms) and tuple(self.ineq_dual.shape) == (batch, m)
                and tuple(self.active.shape) == (batch, m) and tuple(self.usable.shape) == (batch,))


def warm_solve(
    sys: ReducedSystem, warm: WarmStart, undecided: Tensor, opts: CondensedOptions
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Solve the guessed active set of every sample and verify it; returns the scaled ``y, s, T, L``
    of the reduced problem and ``[B]`` accepted (only ``undecided`` usable samples can be)."""
    mh, ms = sys.hard.m, sys.soft.m
    n = sys.w_p.shape[-1]
    dev = sys.qN.device
    x, lam = warm.x.to(dev), warm.ineq_dual.to(dev)
    usable = warm.usable.to(dev) & undecided & torch.isfinite(x).all(-1) & torch.isfinite(lam).all(-1)
    x = torch.where(usable[:, None], x, 0.0)
    lam = torch.where(usable[:, None], lam, 0.0)
    # Scaled variables: w = w_p + N y (N orthonormal), s' = s / ν_s, rows divided by their ν.
    y = sys.null_rmv(x[:, :n] - sys.w_p)
    s = x[:, n:] / sys.nu_s
    L = torch.cat([lam[:, :mh] * sys.nu_h, lam[:, mh : mh + ms] * sys.nu_s, lam[:, mh + ms :] * sys.nu_s], -1)
    hscale, qscale, kappa = problem_scales(sys)
    tol = opts.tol * torch.stack([hscale, qscale, qscale], -1)
    y, s, T, L, ok = polish(sys, y, s, torch.zeros_like(L), L, kappa, tol, rounds=max(1, opts.warm_rounds),
                            active=warm.active.to(dev) & usable[:, None])
    # The same exact check as a cold polished answer (residuals and complementarity at the point).
    ok = ok & usable & (merit(sys, y, s, T, L, hscale, qscale) <= 100 * opts.tol)
    return y, s, T, L, ok
