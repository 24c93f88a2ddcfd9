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

from swarmcast.qp.condensed.interior_point import merit, problem_scales, starting_point
from swarmcast.qp.condensed.options import CondensedOptions
from swarmcast.qp.condensed.system import (
    ReducedSystem,
    RowBlock,
    Tensor,
    accept_round,
    amax,
    correct_active_set,
    polish_round,
    where_rows,
)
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


def _scaled(sys: ReducedSystem, x: Tensor, lam: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(y, s', L)``: a solution ``x = [w; s]`` and its multipliers in the reduced, scaled variables
    (``w = w_p + N y``, ``s' = s / ν_s``, rows divided by their ``ν``)."""
    mh, ms = sys.hard.m, sys.soft.m
    n = sys.w_p.shape[-1]
    y = sys.null_rmv(x[:, :n] - sys.w_p)
    s = x[:, n:] / sys.nu_s
    L = torch.cat([lam[:, :mh] * sys.nu_h, lam[:, mh : mh + ms] * sys.nu_s, lam[:, mh + ms :] * sys.nu_s], -1)
    return y, s, L


def _usable_point(warm: WarmStart, dev: torch.device, rows: Tensor, undecided: Tensor | None = None
                  ) -> tuple[Tensor, Tensor, Tensor]:
    """``(x, λ, usable)`` of the warm start's samples ``rows``: usable where flagged, finite (and
    ``undecided`` if given); the others zeroed (so no NaN reaches a solve)."""
    x, lam = warm.x.to(dev)[rows], warm.ineq_dual.to(dev)[rows]
    usable = warm.usable.to(dev)[rows] & torch.isfinite(x).all(-1) & torch.isfinite(lam).all(-1)
    if undecided is not None:
        usable = usable & undecided
    return torch.where(usable[:, None], x, 0.0), torch.where(usable[:, None], lam, 0.0), usable


def warm_interior_start(
    sys: ReducedSystem, warm: WarmStart, rows: Tensor, opts: CondensedOptions
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The interior point's start for the samples ``rows [b]`` (``sys`` is their system) whose warm
    guess was rejected: the warm start's point with its row slacks lifted to ``≥ θ`` and multipliers to
    ``≥ θκ`` (``θ = opts.warm_interior``), the cold start where the warm start is not usable."""
    x, lam, usable = _usable_point(warm, sys.qN.device, rows)
    y, s, L = _scaled(sys, x, lam)
    _, _, kappa = problem_scales(sys)
    theta = opts.warm_interior
    T = (sys.rhs - sys.rows(y, s)).clamp_min(theta)
    L = torch.maximum(L, theta * kappa[:, None])
    if not bool(usable.all()):
        cold = starting_point(sys, opts.regularisation, None)
        y, s, T, L = (where_rows(usable, a, b) for a, b in ((y, cold.y), (s, cold.s), (T, cold.T), (L, cold.L)))
    return y, s, T, L


def warm_solve(
    sys: ReducedSystem, warm: WarmStart, undecided: Tensor, opts: CondensedOptions
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Solve the guessed active set of every sample and verify it; returns the scaled ``y, s, T, L``
    of the reduced problem and ``[B]`` accepted (only ``undecided`` usable samples can be)."""
    dev = sys.qN.device
    x, lam, usable = _usable_point(warm, dev, torch.arange(sys.batch, device=dev), undecided)
    y, s, L = _scaled(sys, x, lam)
    hscale, qscale, kappa = problem_scales(sys)
    tol = opts.tol * torch.stack([hscale, qscale, qscale], -1)
    y, s, T, L, ok = polish_gathered(sys, y, s, L, warm.active.to(dev) & usable[:, None], kappa, tol,
                                     rounds=max(1, opts.warm_rounds))
    # The same exact check as a cold polished answer (residuals and complementarity at the point).
    ok = ok & usable & (merit(sys, y, s, T, L, hscale, qscale) <= 100 * opts.tol)
    return y, s, T, L, ok


def polish_gathered(
    sys: ReducedSystem, y: Tensor, s: Tensor, L: Tensor, active: Tensor, kappa: Tensor, tol: Tensor,
    rounds: int = 3, refine: int = 3,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The polish of :func:`~swarmcast.qp.condensed.system.polish` from the guess ``active [B, m]``,
    each round solved on the soft rows the guess can move only.

    A soft row whose own row is inactive and whose slack sits at ``s = 0`` (``s ≥ 0`` active: most of
    the DMPC QP's 130) has ``s = 0``, ``λ₁ = 0`` and ``λ₂ = c₁`` in its equality system and adds nothing
    to the others, so each round gathers the remaining soft rows (``[B, c]``, padded with inert rows)
    and runs :func:`~swarmcast.qp.condensed.system.polish_round` on that smaller system. The dropped
    rows are put back, and every row is checked for feasibility, on the full system once per round;
    the rejected samples get the same primal–dual active-set correction as ``polish``, over all rows
    (a dropped row that the iterate violates enters the next round). Returns what ``polish`` does.
    """
    mh, ms = sys.hard.m, sys.soft.m
    B = sys.batch
    out = [y.clone(), s.clone(), torch.zeros_like(L), L.clone()]
    accepted = torch.zeros(B, dtype=torch.bool, device=y.device)
    act, lam = active, torch.where(active, L, 0.0)
    idx, cur = torch.arange(B, device=y.device), sys
    for rnd in range(rounds):
        keep = act[:, mh : mh + ms] | ~act[:, mh + ms :]
        sub, cols, valid = _gather_soft_rows(cur, keep)
        c = cols.shape[1]

        act_g = torch.cat([act[:, :mh], _take(act[:, mh : mh + ms], cols, valid, False),
                           _take(act[:, mh + ms :], cols, valid, True)], -1)
        lam_g = torch.cat([lam[:, :mh], _take(lam[:, mh : mh + ms], cols, valid, 0.0),
                           _take(lam[:, mh + ms :], cols, valid, 1.0)], -1)
        yg, sg, lg, _, ok = polish_round(sub, y, _take(s, cols, valid, 0.0), lam_g, act_g, tol, refine)
        # Back to every row: the dropped soft rows have s = 0, λ₁ = 0, λ₂ = c₁ (stationarity in s).
        y = yg
        s = torch.zeros_like(s).scatter_(1, cols, torch.where(valid, sg, 0.0))
        c1 = cur.c1s.expand(len(idx), ms)
        lam = torch.cat([lg[:, :mh],
                         torch.zeros_like(s).scatter_(1, cols, torch.where(valid, lg[:, mh : mh + c], 0.0)),
                         c1.clone().scatter_(1, cols, torch.where(valid, lg[:, mh + c :], c1.gather(1, cols)))], -1)
        t = cur.rhs - cur.rows(y, s)
        ok = ok & (amax(t.clamp_max(0.0)) <= tol[:, 0])
        accept_round(out, accepted, idx, ok, (y, s, t, lam))
        if rnd == rounds - 1 or bool(ok.all()):
            break
        idx, cur, y, s, lam, act, kappa, tol = correct_active_set(ok, idx, cur, y, s, lam, t, kappa, tol)
    return (*out, accepted)


def _take(t: Tensor, cols: Tensor, valid: Tensor, pad: float | bool) -> Tensor:
    """``[B, c]`` the entries ``cols`` of ``t [B, ms]``, ``pad`` in the padding slots (``valid`` False)."""
    return torch.where(valid, t.gather(1, cols), pad)


def _gather_soft_rows(sys: ReducedSystem, keep: Tensor) -> tuple[ReducedSystem, Tensor, Tensor]:
    """The system restricted to the soft rows ``keep [B, ms]`` of each sample: ``(system, cols [B, c],
    valid [B, c])``, ``c`` the most rows a sample keeps. A padding slot (``valid`` False) is an inert row
    ``0·y - s ≤ 1`` with unit slack costs; the original ``Q, G, F, A`` are not carried."""
    B, ms = keep.shape
    c = int(keep.sum(-1).max()) if B else 0
    cols = torch.topk(keep.to(torch.int8), c, dim=-1).indices if c else keep.new_zeros(B, 0, dtype=torch.int64)
    valid = keep.gather(1, cols)
    M = sys.soft.M if not sys.soft.shared else sys.soft.M.expand(B, *sys.soft.M.shape)
    Mg = M[torch.arange(B, device=keep.device)[:, None], cols] * valid[..., None]

    sub = dataclasses.replace(
        sys, soft=RowBlock(Mg, shared=False),
        **{name: _take(getattr(sys, name).expand(B, ms), cols, valid, 1.0) for name in ("nu_s", "gg", "c1s", "c2s")},
        Q=sys.Q[:0], G=sys.G[:0], F=sys.F[:0], A=sys.A[:0])
    return sub, cols, valid
