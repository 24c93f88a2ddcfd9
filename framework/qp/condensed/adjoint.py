"""Implicit differentiation of the condensed QP solution: the KKT adjoint at the solution and the
gradients it gives for the structured (``SoftQP``) and dense (qpth-style) inputs.

Example:
    >>> from swarmcast.qp.condensed.adjoint import kkt_adjoint
    >>> callable(kkt_adjoint)
    True
"""

from __future__ import annotations

import dataclasses

import torch

from swarmcast.qp.condensed.system import (
    ReducedSystem,
    Tensor,
    _active_weight,
    batched_mv,
    batched_rmv,
    eliminate,
    kkt_residuals,
    where_rows,
)


@dataclasses.dataclass
class Adjoint:
    """Solution of the transposed KKT system for an incoming gradient (original units).

    ``a_w [B, n]``, ``a_s [B, ms]`` (primal adjoint), ``at_h [B, mh]``, ``at_1 [B, ms]``, ``at_2 [B, ms]``
    (``diag(λ) a_λ`` of the hard, soft and ``s ≥ 0`` rows), ``a_nu [B, p]``.
    """

    a_w: Tensor
    a_s: Tensor
    at_h: Tensor
    at_1: Tensor
    at_2: Tensor
    a_nu: Tensor

    def masked(self, keep: Tensor) -> Adjoint:
        """Zero the samples where ``keep [B]`` is False."""
        return Adjoint(*(where_rows(keep, getattr(self, f.name), 0.0) for f in dataclasses.fields(self)))


def kkt_adjoint(
    sys: ReducedSystem, T: Tensor, L: Tensor, exact: Tensor, g_w: Tensor, g_s: Tensor, damping: float,
    refine: int = 2,
) -> Adjoint:
    """Solve ``Kᵀ a = [g_w; g_s; 0; 0]`` for the QP's KKT matrix ``K`` at the solution.

    ``T, L [B, mh + 2ms]`` are the scaled slacks and multipliers of rows ``[hard; soft; s ≥ 0]``.
    Where ``exact [B]`` (a polished, complementary solution) the system is the equality QP of the
    active rows (``L > 0``), solved like :func:`polish` with ``refine`` refinement steps. Elsewhere
    (an interior iterate) the complementarity block is damped, ``D = λ / (t + δ)``, so weakly active
    or degenerate rows give a bounded gradient instead of 0/0.
    """
    act = exact[:, None] & (L > 0)
    D = torch.where(act, _active_weight(sys)[:, None], torch.where(exact[:, None], 0.0, L / (T + damping)))
    fac = sys.factor(D)
    nu_s = sys.nu_s
    # Scaled problem: y, s' = s/ν_s, rows divided by their ν; its gradient input is (Nᵀg_w, ν_s g_s).
    gy, gs = sys.null_rmv(g_w), nu_s * g_s
    zero = torch.zeros_like(D)
    st = eliminate(sys, fac, zero, zero, -gy, -gs)
    a_y, a_s, da = st.dy, st.ds, st.da
    at = D * da
    for _ in range(refine):
        # Residuals of the unregularised system: stationarity, and a(a) = 0 on exactly active rows.
        ey, es, _ = kkt_residuals(sys, a_y, a_s, at)
        ey, es = ey - sys.qN - gy, es - sys.c1s - gs
        r = torch.where(act, da, 0.0)
        st = eliminate(sys, fac, r, zero, ey, es)
        a_y, a_s = a_y + st.dy, a_s + st.ds
        da = da + st.da
        at = at + D * (st.da + r)
    mh, ms = sys.hard.m, sys.soft.m
    a_w = sys.null_mv(a_y)
    at_h = at[:, :mh] / sys.nu_h
    at_1, at_2 = at[:, mh : mh + ms] / nu_s, at[:, mh + ms :] / nu_s
    a_s = nu_s * a_s
    stat = g_w - batched_mv(sys.Q, a_w) - batched_rmv(sys.G, at_h) - batched_rmv(sys.F, at_1)
    return Adjoint(a_w=a_w, a_s=a_s, at_h=at_h, at_1=at_1, at_2=at_2, a_nu=sys.range_solve(stat))


def _outer2(u1: Tensor, v1: Tensor, u2: Tensor, v2: Tensor, scale: float = -1.0) -> Tensor:
    """``[B, m, n]`` ``scale · (u₁v₁ᵀ + u₂v₂ᵀ)`` as one rank-2 ``bmm`` (writes the output once)."""
    return torch.bmm(torch.stack([u1, u2], -1), torch.stack([v1, v2], 1)).mul_(scale)


def structured_gradients(
    adj: Adjoint, w: Tensor, s: Tensor, lam_h: Tensor, lam_1: Tensor, nu: Tensor, needed: set[str]
) -> dict[str, Tensor]:
    """Gradients of the loss w.r.t. the :class:`~swarmcast.qp.structured.SoftQP` fields in ``needed``.

    Differentiating the KKT conditions (OptNet): ``dL = -aᵀ(dQ z + dq + dGᵀλ + dAᵀν) - ãᵀ(dG z - dh)
    - a_νᵀ(dA z - db)``; pass an already :meth:`Adjoint.masked` adjoint to zero failed samples.
    """
    a_w, a_s, at_h, at_1, a_nu = adj.a_w, adj.a_s, adj.at_h, adj.at_1, adj.a_nu
    make = {
        "Q": lambda: _outer2(a_w, w, w, a_w, -0.5),
        "q": lambda: -a_w,
        "G": lambda: _outer2(lam_h, a_w, at_h, w),
        "h": lambda: at_h,
        "F": lambda: _outer2(lam_1, a_w, at_1, w),
        "g": lambda: at_1,
        "slack_linear": lambda: -a_s,
        "slack_quadratic": lambda: -a_s * s,
        "A": lambda: _outer2(nu, a_w, a_nu, w),
        "b": lambda: a_nu,
    }
    return {name: make[name]() for name in needed}


def dense_gradients(
    a_x: Tensor, at: Tensor, a_nu: Tensor, x: Tensor, lam: Tensor, nu: Tensor, needed: set[str]
) -> dict[str, Tensor]:
    """Gradients w.r.t. the dense ``(Q, q, G, h, A, b)`` in ``needed``, from the dense adjoint
    ``a_x [B,nz]``, ``ã [B,m]``, ``a_ν [B,p]``."""
    make = {
        "Q": lambda: _outer2(a_x, x, x, a_x, -0.5),
        "q": lambda: -a_x,
        "G": lambda: _outer2(lam, a_x, at, x),
        "h": lambda: at,
        "A": lambda: _outer2(nu, a_x, a_nu, x),
        "b": lambda: a_nu,
    }
    return {name: make[name]() for name in needed}
