"""Reduction of a ``SoftQP`` to the condensed solver's system: input checks, the null-space basis of
the equalities, row normalisation (:func:`reduce_softqp` → :class:`~swarmcast.qp.condensed.system.ReducedSystem`).

Example:
    >>> from swarmcast.qp.condensed.reduction import reduce_softqp
    >>> callable(reduce_softqp)
    True
"""

from __future__ import annotations

import torch

from swarmcast.qp.condensed.system import (
    _F64,
    ReducedSystem,
    RowBlock,
    Tensor,
    UnitSplitRows,
    batched_mv,
    batched_rmv,
    cholesky_upper,
    where_rows,
)
from swarmcast.qp.solution import QPStatus
from swarmcast.qp.structured import SoftQP
from swarmcast.qp.validation import PSD_TOL

#: Relative tolerance of the symmetry check on ``Q``: the one the other backends use.
SYMMETRY_TOL = PSD_TOL


def _is_shared(t: Tensor) -> bool:
    """True when every sample of ``t [B, ...]`` is the same (expanded view or equal values)."""
    if t.shape[0] <= 1 or t.stride(0) == 0 or t.numel() == 0:
        return True
    if not torch.equal(t[0], t[1]):  # cheap early exit for per-sample data
        return False
    return bool(torch.equal(t, t[:1].expand_as(t)))


def _finite(t: Tensor, batch: int) -> Tensor:
    """``[B]`` True where all of one sample's entries are finite."""
    if t.numel() == 0:
        return torch.ones(batch, dtype=torch.bool, device=t.device)
    if t.shape[0] > 1 and t.stride(0) == 0:
        return _finite(t[:1], 1).expand(batch)
    # max/min propagate NaN and expose ±inf, without the temporaries of isfinite().
    x = t.reshape(batch, -1)
    return torch.isfinite(x.amax(-1)) & torch.isfinite(x.amin(-1))


def _null_space(A: Tensor, rank_tol: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``N [b,n,k]``, ``Y [b,n,p]``, ``R [b,p,p]`` with ``Aᵀ = Y R``, and ``[b]`` rank-deficiency flags."""
    b_, p, n = A.shape
    dev = A.device
    if p == 0 or p > n:
        # p > n cannot have full row rank: flag it and drop the equalities so the batch still runs.
        eye = torch.eye(n, dtype=_F64, device=dev).expand(b_, n, n)
        flags = torch.full((b_,), p > n, dtype=torch.bool, device=dev)
        return eye, A.new_zeros(b_, n, p), torch.eye(p, dtype=_F64, device=dev).expand(b_, p, p), flags
    Qf, Rf = torch.linalg.qr(A.mT, mode="complete")
    R = Rf[:, :p, :]
    d = R.diagonal(dim1=-2, dim2=-1).abs()
    rankdef = d.amin(-1) <= rank_tol * d.amax(-1).clamp_min(1e-300)
    return Qf[:, :, p:].contiguous(), Qf[:, :, :p].contiguous(), R.contiguous(), rankdef


def _flag(status: Tensor, messages: list[str], mask: Tensor, code: QPStatus, why: str) -> None:
    """Set ``status`` to ``code`` where ``mask`` and no earlier verdict; record ``why``."""
    new = mask & (status < 0)
    if not bool(new.any()):
        return
    status[new] = int(code)
    for i in torch.nonzero(new).flatten().tolist():
        messages[i] = why


def _hard_rows(GN: Tensor, shared: bool, p: int) -> RowBlock:
    """The hard rows' block: per-sample rows without equalities keep their unit rows (box bounds) apart,
    as a diagonal term of the Newton matrix (with equalities a bound row is dense in ``y = Nᵀw``)."""
    if shared or p:
        return RowBlock(GN, shared=shared)
    return UnitSplitRows.from_rows(GN)


def _screen(qp: SoftQP, status: Tensor, messages: list[str]) -> tuple[SoftQP, bool]:
    """Flag the samples that cannot be solved (in ``status``/``messages``) and replace their data.

    Checks, in order: finite data, symmetric ``Q`` (relative to ``max |Qᵢᵢ|``) and a convex
    objective (``Q + tiny·I`` factors, slack curvatures ``≥ 0``). Returns the stand-in problem with
    ``Q`` replaced by its symmetric part ``½(Q + Qᵀ)`` (expanded over the batch), and whether that
    ``Q`` is one matrix shared by every sample.
    """
    Q, q, G, h, F, g = qp.Q, qp.q, qp.G, qp.h, qp.F, qp.g
    c1, c2, A, b = qp.slack_linear, qp.slack_quadratic, qp.A, qp.b
    B, n, p, dev = qp.batch, qp.n_plan, int(qp.b.shape[-1]), q.device
    eye_n = torch.eye(n, dtype=_F64, device=dev)
    eye_pn = torch.eye(p, n, dtype=_F64, device=dev)

    finite = torch.ones(B, dtype=torch.bool, device=dev)
    for t in (Q, q, G, h, F, g, c1, c2, A, b):
        finite &= _finite(t, B)
    bad = ~finite
    if bool(bad.any()):
        ok = finite
        Q, q, G, F = where_rows(ok, Q, eye_n), where_rows(ok, q, 0.0), where_rows(ok, G, 0.0), \
            where_rows(ok, F, 0.0)
        h, g, c1, c2 = where_rows(ok, h, 1.0), where_rows(ok, g, 1.0), where_rows(ok, c1, 1.0), \
            where_rows(ok, c2, 1.0)
        A, b = where_rows(ok, A, eye_pn), where_rows(ok, b, 0.0)
    _flag(status, messages, bad, QPStatus.INVALID_INPUT, "NaN or inf in the QP data")

    # Symmetry, as the other backends check it (relative to max |Q_ii|): the solver uses ½(Q + Qᵀ), so a
    # non-symmetric Q would be solved as another problem.
    Q1 = Q[:1] if Q.shape[0] > 1 and Q.stride(0) == 0 else Q  # one matrix expanded over the batch
    asym = (Q1 - Q1.mT).abs().flatten(1).amax(-1)
    diag = Q1.diagonal(dim1=-2, dim2=-1).abs().amax(-1).clamp_min(torch.finfo(_F64).tiny)
    asymmetric = (asym > SYMMETRY_TOL * diag).expand(B)
    if bool(asymmetric.any()):
        for i in torch.nonzero(asymmetric & (status < 0)).flatten().tolist():
            status[i] = int(QPStatus.INVALID_INPUT)
            messages[i] = f"Q is not symmetric (max |Q - Qᵀ| {float(asym[i if asym.shape[0] > 1 else 0]):.3g})"
        Q = where_rows(~asymmetric, Q.expand(B, n, n), eye_n)

    # Convexity: Q + tiny·I must factor and the slack curvatures must be ≥ 0.
    Q_shared = _is_shared(Q)
    Qc = 0.5 * (Q[:1] + Q[:1].mT) if Q_shared else 0.5 * (Q + Q.mT)
    Qs = Qc.expand(B, n, n)
    scale = Qc.diagonal(dim1=-2, dim2=-1).abs().amax(-1).clamp_min(1.0)
    _, info = cholesky_upper(Qc + (1e-11 * scale)[:, None, None] * eye_n)
    nonconvex = (info != 0).expand(B) | (c2 < 0).any(-1)
    _flag(status, messages, nonconvex, QPStatus.INVALID_INPUT, "non-convex objective (Q or slack curvature)")
    if bool(nonconvex.any()):
        Qs, c2 = where_rows(~nonconvex, Qs.expand(B, n, n), eye_n), where_rows(~nonconvex, c2, 1.0)
        Q_shared = _is_shared(Qs)
    return SoftQP(Q=Qs, q=q, G=G, h=h, F=F, g=g, slack_linear=c1, slack_quadratic=c2, A=A, b=b), Q_shared


def reduce_softqp(qp: SoftQP, rank_tol: float) -> tuple[ReducedSystem, Tensor, list[str]]:
    """Validate a float64 SoftQP, eliminate its equalities and normalise its rows.

    Returns the :class:`ReducedSystem`, a ``[B]`` int64 status seed (``-1``: to be solved, else the
    :class:`QPStatus` of an invalid sample, whose data are replaced by a harmless stand-in so that
    no NaN reaches the batched kernels) and one message per sample.
    """
    B, n, p, dev = qp.batch, qp.n_plan, int(qp.b.shape[-1]), qp.q.device
    status = torch.full((B,), -1, dtype=torch.int64, device=dev)
    messages = [""] * B
    eye_pn = torch.eye(p, n, dtype=_F64, device=dev)
    screened, Q_shared = _screen(qp, status, messages)
    Qs, q, G, h, F, g = screened.Q, screened.q, screened.G, screened.h, screened.F, screened.g
    c1, c2, A, b = screened.slack_linear, screened.slack_quadratic, screened.A, screened.b

    # Equalities: Aᵀ = [Y N][R; 0]; N spans null(A) and w_p = Y R⁻ᵀ b is the least-norm point of Aw = b.
    A_shared = _is_shared(A)
    N, Y, R, rankdef = _null_space(A[:1] if A_shared else A, rank_tol)
    rankdef = rankdef.expand(B)
    _flag(status, messages, rankdef, QPStatus.INVALID_INPUT,
          "rank-deficient equality constraints (A has dependent rows)")
    if bool(rankdef.any()):
        A = where_rows(~rankdef, A.expand(B, p, n), eye_pn)
        A_shared = _is_shared(A)
        N, Y, R, _ = _null_space(A[:1] if A_shared else A, rank_tol)
    if 0 < p <= n:
        u = torch.linalg.solve_triangular(R.expand(B, p, p).mT, b.unsqueeze(-1), upper=False).squeeze(-1)
        w_p = batched_mv(Y.expand(B, n, p), u)
    else:
        w_p = q.new_zeros(B, n)

    if p == 0:  # N = I and w_p = 0
        QN, qN = (Qs[:1] if Q_shared else Qs), q.expand(B, n)
    else:
        QN = N.mT @ (Qs[:1] if Q_shared else Qs) @ N  # [1|B, k, k]
        qN = batched_rmv(N.expand(B, *N.shape[-2:]), q + batched_mv(Qs, w_p))
    G_shared = _is_shared(G) and A_shared
    F_shared = _is_shared(F) and A_shared

    def times_null(M: Tensor, shared: bool) -> Tensor:
        if p == 0:  # N = I: the reduced rows are the rows themselves
            return M[:1] if shared else M
        if shared:
            return M[:1] @ N
        if N.shape[0] == 1:  # one GEMM over all rows of the batch instead of B small ones
            return (M.reshape(-1, n) @ N[0]).view(B, M.shape[1], -1)
        return M @ N

    GN, FN = times_null(G, G_shared), times_null(F, F_shared)

    # Row normalisation in the reduced space; a row that loses all dependence on y keeps scale 1.
    nG = torch.linalg.vector_norm(G[:1] if G_shared else G, dim=-1)
    nGN = torch.linalg.vector_norm(GN, dim=-1)
    nu_h = torch.where(nGN > 1e-9 * nG, nGN, torch.ones_like(nGN))
    # Soft rows only shrink (a scale below 1 would inflate the slack costs c₂ν² and c₁ν).
    nu_s1 = torch.linalg.vector_norm(FN, dim=-1).clamp_min(1.0)
    nu_s = nu_s1.expand(B, -1)
    sys = ReducedSystem(
        QN=QN, N=N, Y=Y, R=R,
        hard=_hard_rows(GN / nu_h[..., None], G_shared, p),
        soft=RowBlock(FN / nu_s1[..., None], shared=F_shared),
        nu_h=nu_h, nu_s=nu_s,
        qN=qN,
        hh=(h - batched_mv(G, w_p)) / nu_h,
        gg=(g - batched_mv(F, w_p)) / nu_s,
        c1s=c1 * nu_s, c2s=c2 * nu_s**2, w_p=w_p,
        Q=Qs, G=G.expand(B, *G.shape[-2:]), F=F.expand(B, *F.shape[-2:]), A=A.expand(B, p, n),
    )
    return sys, status, messages


# --------------------------------------------------------------------------------------------------
# Backward: implicit differentiation of the KKT conditions.
