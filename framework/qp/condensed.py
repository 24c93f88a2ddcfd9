"""Condensed QP backend: a batched Mehrotra interior point that eliminates every slack in closed form.

Job: solve a batch of :class:`~swarmcast.qp.structured.SoftQP` problems (the DMPC QP: 54 plan variables
``w``, 130 soft rows each with its own slack ``s_r``, 96 hard rows, 27 equalities) fast, accurately and
differentiably, in float64 torch. Per sample and iteration the work is one ``k × k`` Cholesky
(``k = n - p``, 27 in the DMPC QP) instead of a dense 184-variable KKT system:

- equalities are eliminated once with an orthonormal null-space basis, ``w = w_p + N y``;
- hard and soft rows are normalised, each slack's Newton block is 1-D and is eliminated analytically,
  so the Newton matrix is ``H = NᵀQN + G'ᵀD_hG' + F'ᵀD_sF'`` (see :mod:`.condensed_backward`);
- all samples iterate together with per-sample masks; converged samples freeze; the only host
  synchronisation is an optional early-exit test every ``check_every`` iterations;
- failures become per-sample :class:`~swarmcast.qp.solution.QPStatus` values, never exceptions;
- gradients come from implicit differentiation of the KKT conditions at the solution
  (``torch.autograd.Function``), zero for samples that did not solve.

``solve_dense`` accepts a qpth-style dense QP, recovers the slack structure with
:func:`~swarmcast.qp.condensed_detect.from_dense` and treats every row as hard when there is none.

Example:
    >>> import torch
    >>> from swarmcast.qp.condensed import solve_structured
    >>> from swarmcast.qp.structured import SoftQP
    >>> sol = solve_structured(SoftQP.random(batch=2, n=6, mh=4, ms=5, p=2, seed=0))
    >>> sol.status.tolist()
    [0, 0]
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import torch

from swarmcast.qp.condensed_backward import (
    ReducedSystem,
    RowBlock,
    batched_mv,
    batched_rmv,
    dense_gradients,
    kkt_adjoint,
    structured_gradients,
)
from swarmcast.qp.condensed_detect import DenseStructure, detect_structure, from_dense
from swarmcast.qp.residuals import dual_residual, objective, primal_residual
from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.structured import SoftQP

__all__ = ["CondensedOptions", "from_dense", "solve_dense", "solve_structured"]

Tensor = torch.Tensor
_F64 = torch.float64
import os
_DEBUG = bool(os.environ.get("CDEBUG"))
_HIST: list = []


@dataclasses.dataclass(frozen=True)
class CondensedOptions:
    """Solver settings (all keyword options of :func:`solve_structured` / :func:`solve_dense`).

    - ``tol``: stop when scaled primal and dual residuals and the relative gap are below it.
    - ``max_iter``: fixed iteration budget (samples still running then get ``MAX_ITER``).
    - ``check_every``: every so many iterations, stop the whole batch if all samples are done
      (one host synchronisation); 0 never stops early.
    - ``step_fraction``: fraction of the step to the boundary of the positive orthant.
    - ``regularisation``: added to the diagonal of each Newton matrix (does not move the solution).
    - ``infeasible_tol``: tolerance of the Farkas certificate for infeasible hard rows.
    - ``rank_tol``: relative pivot below which the equalities count as rank-deficient.
    - ``backward_damping``: ``δ`` in ``D = λ / (t + δ)`` of the backward's complementarity block.
    """

    tol: float = 1e-9
    max_iter: int = 40
    check_every: int = 5
    step_fraction: float = 0.99
    regularisation: float = 1e-10
    infeasible_tol: float = 1e-9
    rank_tol: float = 1e-10
    backward_damping: float = 1e-8


@dataclasses.dataclass
class _Core:
    """Forward result in original units plus what the backward needs (``T, L`` scaled)."""

    w: Tensor
    s: Tensor
    lam_h: Tensor
    lam_1: Tensor
    lam_2: Tensor
    nu: Tensor
    status: Tensor
    iterations: Tensor
    messages: list[str]
    sys: ReducedSystem
    T: Tensor
    L: Tensor


def _amax(x: Tensor) -> Tensor:
    """``[B]`` ``‖x‖∞`` over the last dim (0 for an empty one)."""
    return x.abs().amax(-1) if x.shape[-1] else x.new_zeros(x.shape[0])


def _is_shared(t: Tensor) -> bool:
    """True when every sample of ``t [B, ...]`` is the same (expanded view or equal values)."""
    if t.shape[0] <= 1 or t.stride(0) == 0 or t.numel() == 0:
        return True
    return bool(torch.equal(t, t[:1].expand_as(t)))


def _finite(t: Tensor, batch: int) -> Tensor:
    """``[B]`` True where all of one sample's entries are finite."""
    if t.numel() == 0:
        return torch.ones(batch, dtype=torch.bool, device=t.device)
    return t.isfinite().reshape(batch, -1).all(-1)


def _safe(bad: Tensor, t: Tensor, value: Tensor | float) -> Tensor:
    """Replace the samples of ``t`` where ``bad [B]`` by ``value`` (keeps NaN out of batched kernels)."""
    mask = bad.view(-1, *([1] * (t.dim() - 1)))
    return torch.where(mask, torch.as_tensor(value, dtype=t.dtype, device=t.device), t)


def _reduce(qp: SoftQP, opts: CondensedOptions) -> tuple[ReducedSystem, dict[str, Tensor], Tensor, list[str]]:
    """Validate, eliminate the equalities and normalise the rows of a float64 SoftQP.

    Returns the :class:`ReducedSystem`, the reduced vectors (``qN [B,k]``, ``hh [B,mh]``, ``gg [B,ms]``,
    ``c1s [B,ms]``, ``w_p [B,n]``), an ``[B]`` int64 status seed (``-1`` = to be solved) and messages.
    """
    Q, q, G, h, F, g = qp.Q, qp.q, qp.G, qp.h, qp.F, qp.g
    c1, c2, A, b = qp.slack_linear, qp.slack_quadratic, qp.A, qp.b
    B, n, p, dev = qp.batch, qp.n_plan, int(qp.b.shape[-1]), q.device
    status = torch.full((B,), -1, dtype=torch.int64, device=dev)
    messages = [""] * B

    finite = torch.ones(B, dtype=torch.bool, device=dev)
    for t in (Q, q, G, h, F, g, c1, c2, A, b):
        finite &= _finite(t, B)
    bad = ~finite
    if bool(bad.any()):
        eye_n = torch.eye(n, dtype=_F64, device=dev)
        Q, q, G, F = _safe(bad, Q, eye_n), _safe(bad, q, 0.0), _safe(bad, G, 0.0), _safe(bad, F, 0.0)
        h, g, c1, c2 = _safe(bad, h, 1.0), _safe(bad, g, 1.0), _safe(bad, c1, 1.0), _safe(bad, c2, 1.0)
        A, b = _safe(bad, A, torch.eye(p, n, dtype=_F64, device=dev)), _safe(bad, b, 0.0)
    _flag(status, messages, bad, QPStatus.INVALID_INPUT, "NaN or inf in the QP data")

    # Convexity: Q + tiny·I must factor and slack curvatures must be ≥ 0.
    Q_shared = _is_shared(Q)
    Qs = 0.5 * (Q + Q.mT)
    Qc = Qs[:1] if Q_shared else Qs
    scale = Qc.diagonal(dim1=-2, dim2=-1).abs().amax(-1).clamp_min(1.0)
    eye_n = torch.eye(n, dtype=_F64, device=dev)
    _, info = torch.linalg.cholesky_ex(Qc + (1e-11 * scale)[:, None, None] * eye_n)
    nonconvex = (info != 0).expand(B) | (c2 < 0).any(-1)
    _flag(status, messages, nonconvex, QPStatus.INVALID_INPUT, "non-convex objective (Q or slack curvature)")
    if bool(nonconvex.any()):
        Qs = _safe(nonconvex, Qs.expand(B, n, n), eye_n)
        c2 = _safe(nonconvex, c2, 1.0)
        Q_shared = _is_shared(Qs)

    # Equalities: Aᵀ = [Y N] [R; 0]; N spans null(A), w_p = Y R⁻ᵀ b is the least-norm particular point.
    A_shared = _is_shared(A)
    N, Y, R, rankdef = _null_space(A[:1] if A_shared else A, opts.rank_tol)
    rankdef = rankdef.expand(B)
    _flag(status, messages, rankdef, QPStatus.INVALID_INPUT, "rank-deficient equality constraints")
    if bool(rankdef.any()):
        A = _safe(rankdef, A.expand(B, p, n), torch.eye(p, n, dtype=_F64, device=dev))
        A_shared = _is_shared(A)
        N, Y, R, _ = _null_space(A[:1] if A_shared else A, opts.rank_tol)
    if p:
        Rb = R.expand(B, p, p)
        u = torch.linalg.solve_triangular(Rb.mT, b.unsqueeze(-1), upper=False).squeeze(-1)
        w_p = batched_mv(Y.expand(B, n, p), u)
    else:
        w_p = q.new_zeros(B, n)

    Qr = Qs[:1] if Q_shared else Qs
    QN = N.mT @ Qr @ N  # [1|B, k, k]
    qN = batched_rmv(N.expand(B, *N.shape[-2:]), q + batched_mv(Qs.expand(B, n, n), w_p))

    G_shared = _is_shared(G) and A_shared
    GN = (G[:1] if G_shared else G) @ N
    F_shared = _is_shared(F) and A_shared
    FN = (F[:1] if F_shared else F) @ N
    hp = h - batched_mv(G, w_p)
    gp = g - batched_mv(F, w_p)

    # Row normalisation in the reduced space; rows that lose all dependence on y keep scale 1.
    nG = torch.linalg.vector_norm(G[:1] if G_shared else G, dim=-1)
    nGN = torch.linalg.vector_norm(GN, dim=-1)
    nu_h = torch.where(nGN > 1e-9 * nG, nGN, torch.ones_like(nGN))
    # Soft rows: only shrink large rows (a small scale would inflate the slack costs c₂ν²).
    nu_s1 = torch.linalg.vector_norm(FN, dim=-1).clamp_min(1.0)  # [1|B, ms]
    nu_s = nu_s1.expand(B, -1)
    sys = ReducedSystem(
        QN=QN,
        N=N,
        Y=Y,
        R=R,
        hard=RowBlock(GN / nu_h[..., None], shared=G_shared),
        soft=RowBlock(FN / nu_s1[..., None], shared=F_shared),
        nu_h=nu_h,
        nu_s=nu_s,
        c2s=c2 * nu_s**2,
        Q=Qs.expand(B, n, n),
        G=G.expand(B, *G.shape[-2:]),
        F=F.expand(B, *F.shape[-2:]),
        A=A.expand(B, p, n),
    )
    vecs = {"qN": qN, "hh": hp / nu_h, "gg": gp / nu_s, "c1s": c1 * nu_s, "w_p": w_p}
    return sys, vecs, status, messages


def _null_space(A: Tensor, rank_tol: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``N [b,n,k]``, ``Y [b,n,p]``, ``R [b,p,p]`` with ``Aᵀ = Y R`` and ``[b]`` rank-deficiency flags."""
    b_, p, n = A.shape
    if p == 0:
        eye = torch.eye(n, dtype=_F64, device=A.device).expand(b_, n, n)
        return eye, A.new_zeros(b_, n, 0), A.new_zeros(b_, 0, 0), torch.zeros(b_, dtype=torch.bool)
    if p > n:
        eye = torch.eye(n, dtype=_F64, device=A.device).expand(b_, n, n)
        return eye[..., n:], A.new_zeros(b_, n, p), torch.eye(p, dtype=_F64).expand(b_, p, p), \
            torch.ones(b_, dtype=torch.bool)
    Qf, Rf = torch.linalg.qr(A.mT, mode="complete")
    R = Rf[:, :p, :]
    d = R.diagonal(dim1=-2, dim2=-1).abs()
    rankdef = d.amin(-1) <= rank_tol * d.amax(-1).clamp_min(1e-300)
    return Qf[:, :, p:].contiguous(), Qf[:, :, :p].contiguous(), R.contiguous(), rankdef.to(A.device)


def _flag(status: Tensor, messages: list[str], mask: Tensor, code: QPStatus, why: str) -> None:
    """Set ``status`` to ``code`` where ``mask`` and no earlier failure; record ``why``."""
    new = mask & (status < 0)
    if not bool(new.any()):
        return
    status[new] = int(code)
    for i in torch.nonzero(new).flatten().tolist():
        messages[i] = why


def _interior_point(
    sys: ReducedSystem, v: dict[str, Tensor], status: Tensor, opts: CondensedOptions
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Mehrotra predictor–corrector on the reduced, row-scaled problem (``w`` eliminated to ``y``).

    Variables: ``y [B,k]``, slacks ``s [B,ms]``, and for the rows ``[hard; soft; s ≥ 0]``
    (``m = mh + 2ms``) the slacks ``T [B,m]`` and multipliers ``L [B,m]``. Returns ``y, s, T, L``,
    the ``[B]`` status codes (``-1`` still unsolved → ``MAX_ITER`` by the caller) and iterations.
    """
    qN, hh, gg, c1, c2 = v["qN"], v["hh"], v["gg"], v["c1s"], sys.c2s
    hard, soft = sys.hard, sys.soft
    B, k, mh, ms = qN.shape[0], qN.shape[1], hard.m, soft.m
    m = mh + 2 * ms
    H_, S1, S2 = slice(0, mh), slice(mh, mh + ms), slice(mh + ms, m)
    QN = sys.QN

    def qmv(y: Tensor) -> Tensor:
        return y @ QN[0] if QN.shape[0] == 1 else torch.bmm(y.unsqueeze(1), QN).squeeze(1)

    def factor(Dh: Tensor, Ds: Tensor) -> tuple[Tensor, Tensor]:
        H = sys.hessian(Dh, Ds)
        H.diagonal(dim1=-2, dim2=-1).add_(opts.regularisation)
        return torch.linalg.cholesky_ex(H, upper=True)

    def back(U: Tensor, rhs: Tensor) -> Tensor:
        z = torch.linalg.solve_triangular(U.mT, rhs.unsqueeze(-1), upper=False)
        return torch.linalg.solve_triangular(U, z, upper=True).squeeze(-1)

    # Starting point (CVXOPT's): minimise ½yᵀQy + qᵀy + c(s) + ½κ‖a(y,s) - h‖², i.e. one Newton-type
    # solve with D = κ; κ puts the initial multipliers on the scale of the costs.
    kap = torch.maximum(_amax(qN), _amax(c1)).clamp_min(1.0)
    kc = kap[:, None]
    den = c2 + 2 * kc
    U0, _ = factor(kc.expand(B, mh), kc * (c2 + kc) / den)
    y = back(U0, -qN + hard.rmv(kc * hh) + soft.rmv(kc * ((c2 + kc) * gg - c1) / den))
    Fy = soft.mv(y)
    s = (kc * (Fy - gg) - c1) / den
    z = torch.cat([kc * (hard.mv(y) - hh), kc * (Fy - s - gg), -kc * s], -1)
    T, L = -z / kc, z
    if m:
        for X, unit in ((T, torch.ones_like(kc)), (L, kc)):
            lo = (X / unit).amin(-1, keepdim=True)
            X.add_(torch.where(lo < 1e-8, 1.0 - lo, 0.0) * unit)

    hscale = 1.0 + torch.maximum(_amax(hh), _amax(gg))
    qscale = 1.0 + torch.maximum(_amax(qN), _amax(c1))
    active = status < 0
    conv = torch.zeros_like(active)
    infeas = torch.zeros_like(active)
    failed = torch.zeros_like(active)
    iters = torch.zeros(B, dtype=torch.int64, device=qN.device)
    eta = opts.step_fraction
    m_ = max(m, 1)

    for it in range(opts.max_iter + 1):
        Lh, L1, L2 = L[:, H_], L[:, S1], L[:, S2]
        Fy = soft.mv(y)
        r = torch.cat([hard.mv(y) - hh, Fy - s - gg, -s], -1).add_(T)
        glam = hard.rmv(Lh)
        Qy = qmv(y)
        ry = Qy + qN + glam + soft.rmv(L1)
        rs = c1 + c2 * s - L1 - L2
        TL = T * L
        gap = TL.sum(-1)
        pobj = 0.5 * (y * Qy).sum(-1) + (qN * y).sum(-1) + (c1 * s + 0.5 * c2 * s * s).sum(-1)
        pres = _amax(r) / hscale
        dres = torch.maximum(_amax(ry), _amax(rs)) / qscale
        done = active & (pres <= opts.tol) & (dres <= opts.tol) & (gap <= opts.tol * pobj.abs().clamp_min(1.0))
        # Farkas certificate for the hard rows: λ ≥ 0 with G'ᵀλ ≈ 0 and h'ᵀλ < 0 (soft rows are always
        # satisfiable, so only hard multipliers can diverge).
        lnorm = _amax(Lh).clamp_min(1e-300)
        cert = (
            active
            & (_amax(glam) <= opts.infeasible_tol * lnorm)
            & (-(hh * Lh).sum(-1) > 1e3 * opts.infeasible_tol * lnorm * hscale)
            & ~done
        )
        if _DEBUG:
            _HIST.append((y.clone(), s.clone(), T.clone(), L.clone()))
            print(it, "pres %.2e dres %.2e gap %.2e pobj %.6e minT %.1e minL %.1e" % (pres[0], dres[0], gap[0], pobj[0], T[0].min(), L[0].min()))
        conv |= done
        infeas |= cert
        active &= ~(done | cert)
        if it == opts.max_iter:
            break
        if opts.check_every and it % opts.check_every == 0 and not bool(active.any()):
            break

        D = L / T
        D1, D2 = D[:, S1], D[:, S2]
        Kinv = 1.0 / (c2 + D1 + D2)
        U, info = factor(D[:, H_], D1 * (c2 + D2) * Kinv)
        Dr = D * r

        def newton(rc: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
            # Eliminate the row slacks and multipliers, then each soft slack (a 1-D block), see module doc.
            rcT = rc / T
            vv = Dr - rcT
            e = vv[:, S1] + vv[:, S2] - rs
            u1 = vv[:, S1] - D1 * e * Kinv
            dy = back(U, -ry - hard.rmv(vv[:, H_]) - soft.rmv(u1))
            Fdy = soft.mv(dy)
            ds = (D1 * Fdy + e) * Kinv
            dT = torch.cat([hard.mv(dy), Fdy - ds, -ds], -1).add_(r).neg_()
            dL = -D * dT - rcT
            return dy, ds, dT, dL

        def max_step(dT: Tensor, dL: Tensor) -> Tensor:
            if not m:
                return torch.full((B,), float("inf"), dtype=_F64, device=T.device)
            return torch.maximum((-dT / T).amax(-1), (-dL / L).amax(-1))

        mu = gap / m_
        dy, ds, dT, dL = newton(TL)
        a_aff = 1.0 / max_step(dT, dL).clamp_min(1.0)
        ac = a_aff[:, None]
        mu_aff = ((T + ac * dT) * (L + ac * dL)).sum(-1) / m_
        sigma = (mu_aff / mu.clamp_min(1e-300)).clamp(0.0, 1.0) ** 3
        dy, ds, dT, dL = newton(TL + dT * dL - (sigma * mu)[:, None])
        alpha = eta / max_step(dT, dL).clamp_min(eta)

        bad = active & ((info != 0) | ~torch.isfinite(alpha))
        failed |= bad
        active &= ~bad
        a = torch.where(active, alpha, 0.0)
        upd = active[:, None]
        ac = a[:, None]
        y = torch.where(upd, y + ac * dy, y)
        s = torch.where(upd, s + ac * ds, s)
        T = torch.where(upd, T + ac * dT, T)
        L = torch.where(upd, L + ac * dL, L)
        iters += active.to(torch.int64)

    code = status.clone()
    undecided = code < 0
    code[undecided & conv] = int(QPStatus.SOLVED)
    code[undecided & infeas] = int(QPStatus.INFEASIBLE)
    code[undecided & failed] = int(QPStatus.NUMERICAL)
    finite = torch.isfinite(y).all(-1) & torch.isfinite(L).all(-1) & torch.isfinite(s).all(-1)
    code[(code < 0) & ~finite] = int(QPStatus.NUMERICAL)
    code[code < 0] = int(QPStatus.MAX_ITER)
    return y, s, T, L, code, iters


_STATUS_WHY = {
    QPStatus.MAX_ITER: "iteration limit reached before the tolerances were met",
    QPStatus.INFEASIBLE: "hard constraints infeasible (Farkas certificate from diverging multipliers)",
    QPStatus.NUMERICAL: "Newton matrix lost positive definiteness or iterates became non-finite",
}


def _solve_core(fields: tuple[Tensor, ...], opts: CondensedOptions) -> _Core:
    """Forward solve on detached float64 SoftQP fields ``(Q, q, G, h, F, g, c1, c2, A, b)``."""
    qp = SoftQP(*(t.detach() for t in fields))
    sys, v, status, messages = _reduce(qp, opts)
    y, s_sc, T, L, code, iters = _interior_point(sys, v, status, opts)
    mh, ms = sys.hard.m, sys.soft.m
    nu_s = sys.nu_s
    w = v["w_p"] + sys.null_mv(y)
    s = nu_s * s_sc
    lam_h = L[:, :mh] / sys.nu_h
    lam_1 = L[:, mh : mh + ms] / nu_s
    lam_2 = L[:, mh + ms :] / nu_s
    # ν from stationarity in w: Aᵀν = -(Qw + q + Gᵀλ_h + Fᵀλ₁), least squares on range(Aᵀ).
    grad = batched_mv(sys.Q, w) + qp.q + batched_rmv(sys.G, lam_h) + batched_rmv(sys.F, lam_1)
    nu = -sys.range_solve(grad)
    for c, why in _STATUS_WHY.items():
        mask = code == int(c)
        for i in torch.nonzero(mask).flatten().tolist():
            messages[i] = messages[i] or why
    # Unusable samples return zeros (QPSolution promises NaN-free x).
    dead = (code == int(QPStatus.INVALID_INPUT)) | (code == int(QPStatus.NUMERICAL))
    w, s = _safe(dead, w, 0.0), _safe(dead, s, 0.0)
    lam_h, lam_1, lam_2, nu = (_safe(dead, t, 0.0) for t in (lam_h, lam_1, lam_2, nu))
    return _Core(w=w, s=s, lam_h=lam_h, lam_1=lam_1, lam_2=lam_2, nu=nu, status=code, iterations=iters,
                 messages=messages, sys=sys, T=T, L=L)


def _residuals(core: _Core, qp: SoftQP) -> tuple[Tensor, Tensor]:
    """``[B]`` primal and dual residuals of the dense form, computed on the structure (same numbers)."""
    sys, w, s = core.sys, core.w, core.s
    prim = torch.cat([batched_mv(sys.G, w) - qp.h, batched_mv(sys.F, w) - s - qp.g, -s], -1)
    pres = prim.clamp_min(0.0).amax(-1) if prim.shape[-1] else w.new_zeros(w.shape[0])
    pres = torch.maximum(pres, _amax(batched_mv(sys.A, w) - qp.b))
    rw = (batched_mv(sys.Q, w) + qp.q + batched_rmv(sys.G, core.lam_h) + batched_rmv(sys.F, core.lam_1)
          + batched_rmv(sys.A, core.nu))
    rs = qp.slack_linear + qp.slack_quadratic * s - core.lam_1 - core.lam_2
    return pres, torch.maximum(_amax(rw), _amax(rs))


class _StructuredFn(torch.autograd.Function):
    """``z = [w; s]`` of a SoftQP with the implicit KKT backward."""

    @staticmethod
    def forward(ctx: Any, holder: dict[str, _Core], opts: CondensedOptions, *fields: Tensor) -> Tensor:
        core = _solve_core(fields, opts)
        holder["core"] = core
        ctx.core, ctx.damping = core, opts.backward_damping
        return torch.cat([core.w, core.s], -1)

    @staticmethod
    def backward(ctx: Any, grad_z: Tensor) -> tuple[Tensor | None, ...]:
        core: _Core = ctx.core
        n = core.w.shape[-1]
        adj = kkt_adjoint(core.sys, core.T, core.L, grad_z[:, :n], grad_z[:, n:], ctx.damping)
        adj = adj.masked(core.status == int(QPStatus.SOLVED))
        grads = structured_gradients(adj, core.w, core.s, core.lam_h, core.lam_1, core.nu)
        names = [f.name for f in dataclasses.fields(SoftQP)]
        return (None, None, *(grads[nm] if ctx.needs_input_grad[i + 2] else None for i, nm in enumerate(names)))


def _options(options: dict[str, Any]) -> CondensedOptions:
    valid = {f.name for f in dataclasses.fields(CondensedOptions)}
    unknown = set(options) - valid
    if unknown:
        raise TypeError(f"unknown condensed-solver options {sorted(unknown)}; valid: {sorted(valid)}")
    return CondensedOptions(**options)


def solve_structured(qp: SoftQP, **options: Any) -> QPSolution:
    """Solve a batched :class:`SoftQP`; differentiable w.r.t. every field when inputs require grad.

    Shapes: see :class:`SoftQP`. Returns ``x = [w; s] [B, n+ms]`` (the layout of
    :meth:`SoftQP.to_dense`), ``ineq_dual [B, mh+2ms]`` ordered ``[hard; soft; s ≥ 0]``,
    ``eq_dual [B, p]``, per-sample status, iterations, dense-form residuals and objective.
    Options: the fields of :class:`CondensedOptions`.
    """
    opts = _options(options)
    fields = tuple(getattr(qp, f.name).to(_F64) for f in dataclasses.fields(SoftQP))
    holder: dict[str, _Core] = {}
    if torch.is_grad_enabled() and any(t.requires_grad for t in fields):
        z = _StructuredFn.apply(holder, opts, *fields)
        core = holder["core"]
    else:
        core = _solve_core(fields, opts)
        z = torch.cat([core.w, core.s], -1)
    qp64 = SoftQP(*fields)
    pres, dres = _residuals(core, SoftQP(*(t.detach() for t in fields)))
    return QPSolution(
        x=z,
        status=core.status,
        iterations=core.iterations,
        primal_residual=pres,
        dual_residual=dres,
        objective=qp64.objective(z),
        ineq_dual=torch.cat([core.lam_h, core.lam_1, core.lam_2], -1),
        eq_dual=core.nu,
        message=core.messages,
    )


class _DenseFn(torch.autograd.Function):
    """Dense ``x`` of a qpth-style QP solved through its detected slack structure, dense KKT backward."""

    @staticmethod
    def forward(
        ctx: Any, holder: dict[str, Any], opts: CondensedOptions, st: DenseStructure, *dense: Tensor
    ) -> Tensor:
        soft, c, d = st.soft_qp(*(t.detach() for t in dense))
        core = _solve_core(tuple(getattr(soft, f.name) for f in dataclasses.fields(SoftQP)), opts)
        x = st.scatter_x(core.w, core.s / c)
        lam = st.scatter_rows(core.lam_h, core.lam_1, core.lam_2 * c / d)
        holder.update(core=core, x=x, lam=lam)
        ctx.core, ctx.st, ctx.c, ctx.d, ctx.x, ctx.lam = core, st, c, d, x, lam
        ctx.damping = opts.backward_damping
        return x

    @staticmethod
    def backward(ctx: Any, grad_x: Tensor) -> tuple[Tensor | None, ...]:
        core: _Core = ctx.core
        st: DenseStructure = ctx.st
        g_w, g_xs = st.gather_x(grad_x)
        # x_s = s / c, so the slack part of the gradient and of the adjoint carry a 1/c.
        adj = kkt_adjoint(core.sys, core.T, core.L, g_w, g_xs / ctx.c, ctx.damping)
        adj = adj.masked(core.status == int(QPStatus.SOLVED))
        a_x = st.scatter_x(adj.a_w, adj.a_s / ctx.c)
        at = st.scatter_rows(adj.at_h, adj.at_1, adj.at_2 * ctx.c / ctx.d)
        grads = dense_gradients(a_x, at, adj.a_nu, ctx.x, ctx.lam, core.nu)
        names = ("Q", "q", "G", "h", "A", "b")
        return (None, None, None, *(grads[nm] if ctx.needs_input_grad[i + 3] else None
                                    for i, nm in enumerate(names)))


def solve_dense(
    Q: Tensor,
    q: Tensor,
    G: Tensor,
    h: Tensor,
    A: Tensor | None = None,
    b: Tensor | None = None,
    structure: Literal["auto", "none"] = "auto",
    **options: Any,
) -> QPSolution:
    """Solve ``min ½xᵀQx + qᵀx s.t. Gx ≤ h, Ax = b`` (qpth convention, batched; differentiable).

    Shapes: ``Q [B,nz,nz]``, ``q [B,nz]``, ``G [B,m,nz]``, ``h [B,m]``, ``A [B,p,nz]``, ``b [B,p]``
    (see :func:`swarmcast.qp.solve.broadcast_dense` for unbatched arguments). With
    ``structure="auto"`` slack variables are detected (:func:`from_dense`) and eliminated; with
    ``"none"``, or when none are found, every variable is a plan variable and every row is hard.
    """
    if structure not in ("auto", "none"):
        raise ValueError(f"structure must be 'auto' or 'none', got {structure!r}")
    opts = _options(options)
    from swarmcast.qp.solve import broadcast_dense

    dense = tuple(t.to(_F64) for t in broadcast_dense(Q, q, G, h, A, b))
    st = detect_structure(*(t.detach() for t in dense)) if structure == "auto" else None
    if st is None:
        st = DenseStructure.trivial(dense[1].shape[-1], dense[2].shape[-2], device=dense[1].device)
    holder: dict[str, Any] = {}
    if torch.is_grad_enabled() and any(t.requires_grad for t in dense):
        x = _DenseFn.apply(holder, opts, st, *dense)
    else:
        with torch.no_grad():
            x = _DenseFn.apply(holder, opts, st, *dense)
    core: _Core = holder["core"]
    Qd, qd, Gd, hd, Ad, bd = (t.detach() for t in dense)
    xd = x.detach()
    return QPSolution(
        x=x,
        status=core.status,
        iterations=core.iterations,
        primal_residual=primal_residual(xd, Gd, hd, Ad, bd),
        dual_residual=dual_residual(xd, Qd, qd, Gd, holder["lam"], Ad, core.nu),
        objective=objective(x, dense[0], dense[1]),
        ineq_dual=holder["lam"],
        eq_dual=core.nu,
        message=core.messages,
    )
