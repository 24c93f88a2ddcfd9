"""The reduced KKT system of the condensed QP solver: reduction, active-set polish, implicit backward.

The condensed solver (:mod:`swarmcast.qp.condensed.solver`) eliminates the equalities with an orthonormal
null-space basis ``N`` (``w = w_p + N y``) and every slack in closed form, so each linear system it
solves is one ``k × k`` SPD matrix (``k = n - p``, 27 in the DMPC QP)::

    H(D) = Nᵀ Q N + G'ᵀ diag(D_h) G' + F'ᵀ diag(D_s) F'      with  D_s = D₁ (c₂ + D₂) / (c₂ + D₁ + D₂)

where ``G' = diag(1/ν_h) G N`` and ``F' = diag(1/ν_s) F N`` are the row-normalised reduced rows and
``D₁, D₂`` belong to a soft row and its slack's ``s ≥ 0``. The same ``H`` serves three purposes:

- the interior-point Newton step (``D = λ / t``);
- the *polish*: the KKT system of the equality QP on the estimated active set (``D = 1/δ`` on active
  rows, 0 elsewhere) with iterative refinement, which removes the ``√μ`` error that nearly degenerate
  rows leave in an interior-point iterate;
- the backward: the adjoint of the KKT conditions at the solution (``D = λ / (t + δ)``).

Example:
    >>> import torch
    >>> from swarmcast.qp.condensed.backward import RowBlock
    >>> rows = RowBlock(torch.ones(1, 2, 3, dtype=torch.float64), shared=True)
    >>> tuple(rows.mv(torch.ones(4, 3, dtype=torch.float64)).shape)
    (4, 2)
"""

from __future__ import annotations

import dataclasses

import torch

from swarmcast.qp.solution import QPStatus
from swarmcast.qp.structured import SoftQP

Tensor = torch.Tensor
_F64 = torch.float64

# Chunk of the batch for the per-sample Gram products: keeps the scaled copy of the rows in L2 cache,
# which measured ~2x faster than one batched call at batch 1400 (the temporary is 40 MB otherwise).
_GRAM_CHUNK = 96


def amax(x: Tensor) -> Tensor:
    """``[B]`` ``‖x‖∞`` over the last dim (0 for an empty one); two reductions, no ``|x|`` temporary."""
    if not x.shape[-1]:
        return x.new_zeros(x.shape[0])
    return torch.maximum(x.amax(-1), x.amin(-1).neg_())


def where_rows(mask: Tensor, a: Tensor, b: Tensor | float) -> Tensor:
    """``a`` where ``mask [B]`` else ``b`` (``where``, so NaN in the other branch cannot leak)."""
    m = mask.view(-1, *([1] * (a.dim() - 1)))
    return torch.where(m, a, torch.as_tensor(b, dtype=a.dtype, device=a.device))


class RowBlock:
    """Constraint rows ``M`` acting on the reduced variable ``y [B, k]``.

    Shapes: ``M [B, m, k]`` (batched) or ``[1, m, k]`` with ``shared=True`` (one matrix for the whole
    batch, e.g. the DMPC dynamic-feasibility rows). Shared rows turn every product into one GEMM over
    the batch; the Gram product ``Mᵀ diag(d) M`` then is ``d @ vec(M_r M_rᵀ)``.
    """

    def __init__(self, M: Tensor, shared: bool) -> None:
        self.shared = shared
        self.m, self.k = int(M.shape[-2]), int(M.shape[-1])
        if shared:
            self.M = M.reshape(self.m, self.k).contiguous()  # [m, k]
            self.Mt: Tensor | None = None
            self.outer: Tensor | None = (self.M[:, :, None] * self.M[:, None, :]).reshape(self.m, self.k**2)
        else:
            self.M = M.contiguous()  # [B, m, k]
            self.Mt = M.transpose(-1, -2).contiguous()  # [B, k, m], rows as a right operand of bmm
            self.outer = None

    def mv(self, y: Tensor) -> Tensor:
        """``[B, m]`` ``M y`` for ``y [B, k]``."""
        if self.shared:
            return y @ self.M.T
        # [B,1,k] @ [B,k,m]: a row-vector GEMM per sample, ~3x faster than [B,m,k] @ [B,k,1] here.
        return torch.bmm(y.unsqueeze(1), self.Mt).squeeze(1)

    def rmv(self, u: Tensor) -> Tensor:
        """``[B, k]`` ``Mᵀ u`` for ``u [B, m]``."""
        if self.shared:
            return u @ self.M
        return torch.bmm(u.unsqueeze(1), self.M).squeeze(1)

    def subset(self, rows: Tensor) -> RowBlock:
        """The rows of the batch samples ``rows [b]`` (shared rows are kept as they are)."""
        if self.shared:
            return self
        out = RowBlock.__new__(RowBlock)
        out.shared, out.m, out.k, out.outer = False, self.m, self.k, None
        out.M, out.Mt = self.M[rows], self.Mt[rows]
        return out

    def gram(self, d: Tensor) -> Tensor:
        """``[B, k, k]`` ``Mᵀ diag(d) M`` for ``d [B, m]``."""
        B = d.shape[0]
        if self.m == 0:
            return d.new_zeros(B, self.k, self.k)
        if self.shared:
            return torch.mm(d, self.outer).view(B, self.k, self.k)
        assert self.Mt is not None
        if B <= _GRAM_CHUNK:
            return torch.bmm(self.Mt * d[:, None, :], self.M)
        H = d.new_empty(B, self.k, self.k)
        for i in range(0, B, _GRAM_CHUNK):
            j = i + _GRAM_CHUNK
            torch.bmm(self.Mt[i:j] * d[i:j, None, :], self.M[i:j], out=H[i:j])
        return H


def batched_mv(M: Tensor, x: Tensor) -> Tensor:
    """``[B, m]`` ``M x`` for ``M [B, m, n]`` (possibly an expanded view) and ``x [B, n]``."""
    if M.shape[-2] == 0:
        return x.new_zeros(x.shape[0], 0)
    if M.stride(0) == 0:
        return x @ M[0].T
    return torch.bmm(M, x.unsqueeze(-1)).squeeze(-1)


def batched_rmv(M: Tensor, u: Tensor) -> Tensor:
    """``[B, n]`` ``Mᵀ u`` for ``M [B, m, n]`` (possibly an expanded view) and ``u [B, m]``."""
    if M.shape[-2] == 0:
        return u.new_zeros(u.shape[0], M.shape[-1])
    if M.stride(0) == 0:
        return u @ M[0]
    return torch.bmm(u.unsqueeze(1), M).squeeze(1)


@dataclasses.dataclass
class ReducedSystem:
    """The reduced, row-normalised problem over ``y`` plus the original data (all float64).

    Shapes (``B`` batch, ``n`` plan variables, ``k = n - p``, ``mh`` hard and ``ms`` soft rows):
    ``QN [B|1, k, k]`` (``Nᵀ Q N``), ``N [B|1, n, k]``, ``Y [B|1, n, p]`` and ``R [B|1, p, p]`` with
    ``Aᵀ = Y R``; ``hard``/``soft`` rows ``G'``, ``F'``; row scales ``nu_h [B|1, mh]``, ``nu_s [B, ms]``;
    reduced vectors ``qN [B,k]``, ``hh [B,mh]``, ``gg [B,ms]``, ``w_p [B,n]``; scaled slack costs
    ``c1s = c₁ν_s``, ``c2s = c₂ν_s²``; the original ``Q, G, F, A`` as ``[B, ·, n]`` (maybe expanded).
    """

    QN: Tensor
    N: Tensor
    Y: Tensor
    R: Tensor
    hard: RowBlock
    soft: RowBlock
    nu_h: Tensor
    nu_s: Tensor
    qN: Tensor
    hh: Tensor
    gg: Tensor
    c1s: Tensor
    c2s: Tensor
    w_p: Tensor
    Q: Tensor
    G: Tensor
    F: Tensor
    A: Tensor

    @property
    def batch(self) -> int:
        return int(self.qN.shape[0])

    @property
    def rhs(self) -> Tensor:
        """``[B, mh + 2ms]`` right-hand sides of the rows ``[hard; soft; s ≥ 0]``."""
        return torch.cat([self.hh, self.gg, torch.zeros_like(self.gg)], -1)

    def rows(self, y: Tensor, s: Tensor) -> Tensor:
        """``[B, mh + 2ms]`` row values ``[G'y; F'y - s; -s]``."""
        return torch.cat([self.hard.mv(y), self.soft.mv(y) - s, -s], -1)

    def qmv(self, y: Tensor) -> Tensor:
        """``[B, k]`` ``Nᵀ Q N y``."""
        QN = self.QN
        return y @ QN[0] if QN.shape[0] == 1 else torch.bmm(y.unsqueeze(1), QN).squeeze(1)

    def factor(self, D: Tensor, reg: float = 0.0) -> Factor:
        """Factorise ``H(D) + reg·I`` for row weights ``D [B, m]`` (see :class:`Factor`)."""
        B, mh, ms = self.batch, self.hard.m, self.soft.m
        D1, D2 = D[:, mh : mh + ms], D[:, mh + ms :]
        Kinv = (self.c2s + D1 + D2).clamp_min_(1e-300).reciprocal_()
        D1K = D1 * Kinv
        Hs = self.soft.gram(D1K * (self.c2s + D2))
        H = Hs + self.QN
        if self.hard.shared:
            # Shared hard rows: add their Gram in place and recompute G'ᵀdλ with one GEMM when needed.
            H.view(B, -1).addmm_(D[:, :mh], self.hard.outer)
            Hh = None
        else:
            Hh = self.hard.gram(D[:, :mh])
            H += Hh
        if reg:
            H.diagonal(dim1=-2, dim2=-1).add_(reg)
        # A sample whose matrix is not positive definite gets a garbage step; callers freeze it on info.
        U, info = cholesky_upper(H)
        return Factor(U=U, info=info, D=D, D1K=D1K, Kinv=Kinv, Hh=Hh, Hs=Hs)

    def subset(self, rows: Tensor) -> ReducedSystem:
        """The system of the batch samples ``rows [b]`` (shared tensors stay shared)."""
        B = self.batch

        def take(t: Tensor) -> Tensor:
            if t.shape[0] == 1:
                return t
            if t.stride(0) == 0:
                return t[:1].expand(len(rows), *t.shape[1:])
            return t[rows] if t.shape[0] == B else t

        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        kw = {name: v.subset(rows) if isinstance(v, RowBlock) else take(v) for name, v in kw.items()}
        return ReducedSystem(**kw)

    def null_mv(self, y: Tensor) -> Tensor:
        """``[B, n]`` ``N y``."""
        return batched_mv(self.N.expand(y.shape[0], *self.N.shape[-2:]), y)

    def null_rmv(self, x: Tensor) -> Tensor:
        """``[B, k]`` ``Nᵀ x``."""
        return batched_rmv(self.N.expand(x.shape[0], *self.N.shape[-2:]), x)

    def range_solve(self, x: Tensor) -> Tensor:
        """``[B, p]`` ``ν`` with ``Aᵀ ν = x`` in the least-squares sense (exact for ``x ∈ range(Aᵀ)``)."""
        B, p = x.shape[0], self.R.shape[-1]
        if p == 0:
            return x.new_zeros(B, 0)
        Yx = batched_rmv(self.Y.expand(B, *self.Y.shape[-2:]), x)
        return torch.linalg.solve_triangular(self.R.expand(B, p, p), Yx.unsqueeze(-1), upper=True).squeeze(-1)


# Up to this batch size (CPU), factorise with a loop of LAPACK calls: torch's batched Cholesky zeroes
# the other triangle in a parallel region that, with a busy second core, costs a scheduler time slice
# (~10 ms measured on 2 cores) however small the batch.
_LOOP_CHOLESKY_MAX_BATCH = 64


def cholesky_upper(H: Tensor) -> tuple[Tensor, Tensor]:
    """``(U, info)``: upper Cholesky factors of ``H [B, k, k]`` (SPD), ``info [B]`` 0 where it worked.

    Only the upper triangle of ``U`` is meaningful (the triangular solves below read nothing else).
    """
    if H.device.type != "cpu" or H.shape[0] > _LOOP_CHOLESKY_MAX_BATCH or H.shape[-1] == 0:
        return torch.linalg.cholesky_ex(H, upper=True)
    from scipy.linalg.lapack import dpotrf

    Hn = H.detach().contiguous().numpy()
    U = torch.empty_like(H)
    Un = U.numpy()
    info = torch.zeros(H.shape[0], dtype=torch.int32)
    for i in range(Hn.shape[0]):
        # H[i] is symmetric, so its transpose is the same matrix in the Fortran order LAPACK wants.
        c, info[i] = dpotrf(Hn[i].T, lower=0, clean=0, overwrite_a=0)
        Un[i] = c
    return U, info


def cholesky_solve(U: Tensor, rhs: Tensor) -> Tensor:
    """``[B, k]`` ``(UᵀU)⁻¹ rhs`` (two triangular solves: ~2x faster than ``cholesky_solve`` here)."""
    z = torch.linalg.solve_triangular(U.mT, rhs.unsqueeze(-1), upper=False)
    return torch.linalg.solve_triangular(U, z, upper=True).squeeze(-1)


@dataclasses.dataclass
class Factor:
    """A factorised reduced matrix: upper Cholesky ``U [B,k,k]`` of ``H(D)``, ``info [B]`` (0 = ok),
    the row weights ``D [B,m]``, the soft-slack terms ``1/K = 1/(c₂ + D₁ + D₂)`` and ``D₁/K`` ``[B,ms]``,
    and the hard and soft parts ``Hh``, ``Hs [B,k,k]`` of ``H`` (to update ``G'ᵀλ``, ``F'ᵀλ`` cheaply;
    ``Hh`` is ``None`` for shared hard rows, whose products are one GEMM anyway)."""

    U: Tensor
    info: Tensor
    D: Tensor
    D1K: Tensor
    Kinv: Tensor
    Hh: Tensor | None
    Hs: Tensor


@dataclasses.dataclass
class Step:
    """A solution of the linearised KKT system: ``dy [B,k]``, ``ds [B,ms]``, the change of the row
    values ``da [B,m]``, and the products ``G'dy``, ``F'dy``, ``G'ᵀv_h``, ``F'ᵀu₁`` computed on the way."""

    dy: Tensor
    ds: Tensor
    da: Tensor
    Gdy: Tensor
    Fdy: Tensor
    g_v: Tensor
    f_u: Tensor

    def dual_products(self, sys: ReducedSystem, fac: Factor, dL_h: Tensor) -> Tensor:
        """``G'ᵀdλ_h + F'ᵀdλ₁`` without reading the per-sample rows again: ``dλ₁ = D_s F'dy + u₁``, so
        ``F'ᵀdλ₁ = H_s dy + F'ᵀu₁`` (and likewise for batched hard rows; shared ones take ``G'ᵀdλ_h``)."""
        dy = self.dy.unsqueeze(1)
        out = torch.bmm(dy, fac.Hs).squeeze(1).add_(self.f_u)
        if fac.Hh is None:
            return out.add_(sys.hard.rmv(dL_h))
        return out.add_(torch.bmm(dy, fac.Hh).squeeze(1)).add_(self.g_v)


def eliminate(
    sys: ReducedSystem, fac: Factor, r: Tensor, rc_t: Tensor, ry: Tensor, rs: Tensor, Dr: Tensor | None = None
) -> Step:
    """Solve the linearised KKT system by eliminating the rows and then each soft slack (1-D blocks).

    Equations: ``QN dy + G'ᵀdλ_h + F'ᵀdλ₁ = -r_y``, ``c₂ ds - dλ₁ - dλ₂ = -r_s``, and per row
    ``dλ = D (a(dy, ds) + r) - rc_t`` with ``a(dy, ds) = [G'dy; F'dy - ds; -ds]``. ``Dr = D r`` may be
    passed when it is shared by several solves.
    """
    mh, ms = sys.hard.m, sys.soft.m
    S1, S2 = slice(mh, mh + ms), slice(mh + ms, mh + 2 * ms)
    vv = (fac.D * r if Dr is None else Dr) - rc_t
    e = vv[:, S1] + vv[:, S2] - rs
    u1 = torch.addcmul(vv[:, S1], fac.D1K, e, value=-1.0)
    g_v, f_u = sys.hard.rmv(vv[:, :mh]), sys.soft.rmv(u1)
    dy = cholesky_solve(fac.U, (ry + g_v).add_(f_u).neg_())
    Gdy, Fdy = sys.hard.mv(dy), sys.soft.mv(dy)
    ds = torch.addcmul(e * fac.Kinv, fac.D1K, Fdy)
    da = torch.empty_like(vv)
    da[:, :mh] = Gdy
    torch.sub(Fdy, ds, out=da[:, S1])
    torch.neg(ds, out=da[:, S2])
    return Step(dy=dy, ds=ds, da=da, Gdy=Gdy, Fdy=Fdy, g_v=g_v, f_u=f_u)


def kkt_residuals(sys: ReducedSystem, y: Tensor, s: Tensor, L: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(r_y [B,k], r_s [B,ms], a(y,s) - rhs [B,m])``: stationarity in ``y`` and ``s``, row values."""
    mh, ms = sys.hard.m, sys.soft.m
    L1 = L[:, mh : mh + ms]
    ry = sys.qmv(y) + sys.qN + sys.hard.rmv(L[:, :mh]) + sys.soft.rmv(L1)
    rs = sys.c1s + sys.c2s * s - L1 - L[:, mh + ms :]
    return ry, rs, sys.rows(y, s) - sys.rhs


def _active_weight(sys: ReducedSystem) -> Tensor:
    """``[B]`` ``1/δ`` of the active-set systems: large against ``NᵀQN`` (refinement then contracts by
    ~1e-6 per step) yet far from float64 limits (``cond(H) ≲ 1e12`` on the DMPC QP)."""
    diag = sys.QN.diagonal(dim1=-2, dim2=-1).amax(-1)
    return (1e6 * (1.0 + diag)).expand(sys.batch)


def polish(
    sys: ReducedSystem, y: Tensor, s: Tensor, T: Tensor, L: Tensor, kappa: Tensor, tol: Tensor,
    rounds: int = 3, refine: int = 3,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Solve the equality QP of the active set guessed from an interior iterate (OSQP-style polish).

    Row ``i`` starts active when ``λ_i > κ t_i``. The regularised KKT system (``a_i - h_i = δλ_i`` on
    active rows, ``λ_i = 0`` on the others) is the reduced ``H`` with ``D = 1/δ`` on active rows;
    ``refine`` steps of iterative refinement against the unregularised system remove the ``δ`` bias.
    A sample is accepted when its primal violation, negative multipliers and stationarity residual
    are below ``tol [B, 3]``; the others get up to ``rounds - 1`` primal–dual active-set updates
    (``active ← λ - κt > 0``), which repair a row misclassified near the end of the interior point.
    Returns ``y, s, T, L`` (``T = t₊``, ``L = λ₊`` where accepted, the inputs elsewhere) and ``[B]``
    accepted.
    """
    act = L > T * kappa[:, None]
    lam = torch.where(act, L, 0.0)
    weight = _active_weight(sys)[:, None]
    accepted = torch.zeros(y.shape[0], dtype=torch.bool, device=y.device)
    out = (y, s, T, L)
    for rnd in range(rounds):
        D = torch.where(act, weight, 0.0)
        fac = sys.factor(D)
        zero = torch.zeros_like(D)
        for it in range(refine + 1):
            ry, rs, r = kkt_residuals(sys, y, s, lam)
            if it == refine:
                break
            r = torch.where(act, r, 0.0)
            st = eliminate(sys, fac, r, zero, ry, rs)
            y, s, lam = y + st.dy, s + st.ds, lam + D * (st.da + r)
        t = -r
        ok = (
            (fac.info == 0)
            & (amax(t.clamp_max(0.0)) <= tol[:, 0])
            & (amax(lam.clamp_max(0.0)) <= tol[:, 1])
            & (torch.maximum(amax(ry), amax(rs)) <= tol[:, 2])
            & torch.isfinite(y).all(-1)
            & torch.isfinite(lam).all(-1)
        )
        new = ok & ~accepted
        out = tuple(where_rows(new, a, b) for a, b in zip((y, s, t.clamp_min(0.0), lam.clamp_min(0.0)), out,
                                                           strict=True))
        accepted |= ok
        if rnd == rounds - 1 or bool(accepted.all()):
            break
        act = (lam - kappa[:, None] * t) > 0
        lam = torch.where(act, lam.clamp_min(0.0), 0.0)
    return (*out, accepted)


# --------------------------------------------------------------------------------------------------
# Reduction of a SoftQP: validation, equality elimination, row normalisation.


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


def reduce_softqp(qp: SoftQP, rank_tol: float) -> tuple[ReducedSystem, Tensor, list[str]]:
    """Validate a float64 SoftQP, eliminate its equalities and normalise its rows.

    Returns the :class:`ReducedSystem`, a ``[B]`` int64 status seed (``-1``: to be solved, else the
    :class:`QPStatus` of an invalid sample, whose data are replaced by a harmless stand-in so that
    no NaN reaches the batched kernels) and one message per sample.
    """
    Q, q, G, h, F, g = qp.Q, qp.q, qp.G, qp.h, qp.F, qp.g
    c1, c2, A, b = qp.slack_linear, qp.slack_quadratic, qp.A, qp.b
    B, n, p, dev = qp.batch, qp.n_plan, int(qp.b.shape[-1]), q.device
    status = torch.full((B,), -1, dtype=torch.int64, device=dev)
    messages = [""] * B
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

    QN = N.mT @ (Qs[:1] if Q_shared else Qs) @ N  # [1|B, k, k]
    qN = batched_rmv(N.expand(B, *N.shape[-2:]), q + batched_mv(Qs, w_p))
    G_shared = _is_shared(G) and A_shared
    F_shared = _is_shared(F) and A_shared

    def times_null(M: Tensor, shared: bool) -> Tensor:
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
        hard=RowBlock(GN / nu_h[..., None], shared=G_shared),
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
