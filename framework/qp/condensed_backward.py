"""The reduced KKT system of the condensed QP solver, and its implicit-differentiation backward.

The condensed solver (:mod:`swarmcast.qp.condensed`) eliminates the equalities with an orthonormal
null-space basis ``N`` (``w = w_p + N y``) and every slack in closed form, so each interior-point
Newton system is one ``k × k`` SPD matrix (``k = n - p``, 27 in the DMPC QP)::

    H(D) = Nᵀ Q N + G'ᵀ diag(D_h) G' + F'ᵀ diag(D_s) F'      with  D_s = D₁ (c₂ + D₂) / (c₂ + D₁ + D₂)

where ``G' = diag(1/ν_h) G N`` and ``F' = diag(1/ν_s) F N`` are the row-normalised reduced rows. This
module holds those rows (:class:`RowBlock`, shared across the batch when the data is), the assembly
of ``H``, and the backward pass: the adjoint of the KKT conditions at the solution is the same ``H``
at the final iterate (complementarity damped by ``δ``), so the backward costs one more ``k × k``
factorisation and a few matrix-vector products per sample.

Example:
    >>> import torch
    >>> from swarmcast.qp.condensed_backward import RowBlock
    >>> rows = RowBlock(torch.ones(1, 2, 3, dtype=torch.float64), shared=True)
    >>> tuple(rows.mv(torch.ones(4, 3, dtype=torch.float64)).shape)
    (4, 2)
"""

from __future__ import annotations

import dataclasses

import torch

Tensor = torch.Tensor

# Chunk of the batch for the per-sample Gram products: keeps the scaled copy of the rows in L2 cache,
# which measured ~2x faster than one batched call at batch 1400 (the temporary is 40 MB otherwise).
_GRAM_CHUNK = 96


class RowBlock:
    """Constraint rows ``M`` acting on the reduced variable ``y [B, k]``.

    Shapes: ``M [B, m, k]`` (batched) or ``[1, m, k]`` / ``[m, k]`` with ``shared=True`` (one matrix for the
    whole batch, e.g. the DMPC dynamic-feasibility rows). Shared rows turn every product into one GEMM
    over the batch; the Gram product ``Mᵀ diag(d) M`` then is ``d @ vec(M_r M_rᵀ)``.
    """

    def __init__(self, M: Tensor, shared: bool) -> None:
        self.shared = shared
        self.m, self.k = int(M.shape[-2]), int(M.shape[-1])
        if shared:
            self.M = (M[0] if M.dim() == 3 else M).contiguous()  # [m, k]
            self.Mt: Tensor | None = None
            self.outer: Tensor | None = (self.M[:, :, None] * self.M[:, None, :]).reshape(self.m, -1)
        else:
            self.M = M.contiguous()  # [B, m, k]
            self.Mt = M.transpose(-1, -2).contiguous()  # [B, k, m], rows as a right operand of bmm
            self.outer = None

    def dense(self, batch: int) -> Tensor:
        """``[B, m, k]`` view of the rows."""
        return self.M.expand(batch, self.m, self.k) if self.shared else self.M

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

    def add_gram(self, H: Tensor, d: Tensor) -> None:
        """``H [B, k, k] += Mᵀ diag(d) M`` in place, ``d [B, m]``."""
        if self.m == 0:
            return
        if self.shared:
            H.view(H.shape[0], -1).addmm_(d, self.outer)
            return
        assert self.Mt is not None
        for i in range(0, H.shape[0], _GRAM_CHUNK):
            j = i + _GRAM_CHUNK
            H[i:j].baddbmm_(self.Mt[i:j] * d[i:j, None, :], self.M[i:j])


def batched_mv(M: Tensor, x: Tensor) -> Tensor:
    """``[B, m]`` ``M x`` for ``M [B, m, n]`` (possibly expanded) and ``x [B, n]``."""
    if M.shape[-2] == 0:
        return x.new_zeros(x.shape[0], 0)
    if M.dim() == 3 and M.stride(0) == 0:
        return x @ M[0].T
    return torch.bmm(M, x.unsqueeze(-1)).squeeze(-1)


def batched_rmv(M: Tensor, u: Tensor) -> Tensor:
    """``[B, n]`` ``Mᵀ u`` for ``M [B, m, n]`` (possibly expanded) and ``u [B, m]``."""
    if M.shape[-2] == 0:
        return u.new_zeros(u.shape[0], M.shape[-1])
    if M.dim() == 3 and M.stride(0) == 0:
        return u @ M[0]
    return torch.bmm(u.unsqueeze(1), M).squeeze(1)


@dataclasses.dataclass
class ReducedSystem:
    """What the interior point and the backward share (scaled rows, original data, null space).

    Shapes (``B`` batch, ``n`` plan variables, ``k = n - p``, ``mh`` hard and ``ms`` soft rows):
    ``QN [B|1, k, k]`` (``Nᵀ Q N``), ``N [B|1, n, k]``, ``Y [B|1, n, p]`` and ``R [B|1, p, p]`` with
    ``Aᵀ = Y R``; ``hard``/``soft`` :class:`RowBlock` (``G'``, ``F'``); ``nu_h [B|1, mh]``,
    ``nu_s [B, ms]`` row scales; ``c2s [B, ms]`` scaled slack curvature ``c₂ ν_s²``; the original
    ``Q, G, F, A`` (float64, detached, ``[B, ·, n]``).
    """

    QN: Tensor
    N: Tensor
    Y: Tensor
    R: Tensor
    hard: RowBlock
    soft: RowBlock
    nu_h: Tensor
    nu_s: Tensor
    c2s: Tensor
    Q: Tensor
    G: Tensor
    F: Tensor
    A: Tensor

    @property
    def batch(self) -> int:
        return int(self.c2s.shape[0])

    def hessian(self, Dh: Tensor, Ds: Tensor) -> Tensor:
        """``[B, k, k]`` ``Nᵀ Q N + G'ᵀ diag(Dh) G' + F'ᵀ diag(Ds) F'``."""
        B, k = self.batch, self.QN.shape[-1]
        H = self.QN.expand(B, k, k).clone()
        self.hard.add_gram(H, Dh)
        self.soft.add_gram(H, Ds)
        return H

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
        """Zero the samples where ``keep [B]`` is False (``where``, so NaN there cannot leak)."""

        def z(t: Tensor) -> Tensor:
            return torch.where(keep[:, None], t, torch.zeros((), dtype=t.dtype, device=t.device))

        return Adjoint(*(z(getattr(self, f.name)) for f in dataclasses.fields(self)))


def kkt_adjoint(
    sys: ReducedSystem, T: Tensor, L: Tensor, g_w: Tensor, g_s: Tensor, damping: float
) -> Adjoint:
    """Solve ``Kᵀ a = [g_w; g_s; 0; 0]`` for the QP's KKT matrix ``K`` at the final iterate.

    ``T, L [B, mh + 2ms]`` are the scaled slacks and multipliers of rows ``[hard; soft; s ≥ 0]``. The
    complementarity block is damped, ``D = λ / (t + δ)``, so weakly active or degenerate rows (both ``t``
    and ``λ`` near 0) give a bounded, well-defined gradient instead of 0/0.
    """
    mh, ms = sys.hard.m, sys.soft.m
    D = L / (T + damping)
    Dh, D1, D2 = D[:, :mh], D[:, mh : mh + ms], D[:, mh + ms :]
    K = sys.c2s + D1 + D2
    Ds = D1 * (sys.c2s + D2) / K
    H = sys.hessian(Dh, Ds)
    U, _ = torch.linalg.cholesky_ex(H, upper=True)
    nu_s = sys.nu_s
    rhs = sys.null_rmv(g_w) + sys.soft.rmv(nu_s * (D1 / K) * g_s)
    a_y = torch.linalg.solve_triangular(U.mT, rhs.unsqueeze(-1), upper=False)
    a_y = torch.linalg.solve_triangular(U, a_y, upper=True).squeeze(-1)
    a_w = sys.null_mv(a_y)
    Fa_s = sys.soft.mv(a_y)  # F' a_y, scaled rows
    Fa = nu_s * Fa_s
    # In scaled units D₁' = ν_s² D₁ and K' = ν_s² K; these are the original-unit formulas.
    a_s = nu_s * (nu_s * g_s + D1 * Fa_s) / K
    at_h = Dh * sys.hard.mv(a_y) / sys.nu_h
    at_1 = D1 * (Fa - a_s) / nu_s**2
    at_2 = -D2 * a_s / nu_s**2
    stat = g_w - batched_mv(sys.Q, a_w) - batched_rmv(sys.G, at_h) - batched_rmv(sys.F, at_1)
    a_nu = sys.range_solve(stat)
    return Adjoint(a_w=a_w, a_s=a_s, at_h=at_h, at_1=at_1, at_2=at_2, a_nu=a_nu)


def structured_gradients(
    adj: Adjoint, w: Tensor, s: Tensor, lam_h: Tensor, lam_1: Tensor, nu: Tensor
) -> dict[str, Tensor]:
    """Gradients of the loss w.r.t. the :class:`~swarmcast.qp.structured.SoftQP` fields.

    Differentiating the KKT conditions (OptNet): ``dL = -aᵀ(dQ z + dq + dGᵀλ + dAᵀν) - ãᵀ(dG z - dh)
    - a_νᵀ(dA z - db)``; pass an already :meth:`Adjoint.masked` adjoint to zero failed samples.
    """
    a_w, a_s, at_h, at_1, a_nu = adj.a_w, adj.a_s, adj.at_h, adj.at_1, adj.a_nu
    outer = a_w[:, :, None] * w[:, None, :]
    return {
        "Q": -0.5 * (outer + outer.mT),
        "q": -a_w,
        "G": -lam_h[:, :, None] * a_w[:, None, :] - at_h[:, :, None] * w[:, None, :],
        "h": at_h,
        "F": -lam_1[:, :, None] * a_w[:, None, :] - at_1[:, :, None] * w[:, None, :],
        "g": at_1,
        "slack_linear": -a_s,
        "slack_quadratic": -a_s * s,
        "A": -nu[:, :, None] * a_w[:, None, :] - a_nu[:, :, None] * w[:, None, :],
        "b": a_nu,
    }


def dense_gradients(
    a_x: Tensor, at: Tensor, a_nu: Tensor, x: Tensor, lam: Tensor, nu: Tensor
) -> dict[str, Tensor]:
    """Gradients w.r.t. a dense ``(Q, q, G, h, A, b)`` from the dense adjoint ``a_x [B,nz]``, ``ã [B,m]``."""
    outer = a_x[:, :, None] * x[:, None, :]
    return {
        "Q": -0.5 * (outer + outer.mT),
        "q": -a_x,
        "G": -lam[:, :, None] * a_x[:, None, :] - at[:, :, None] * x[:, None, :],
        "h": at,
        "A": -nu[:, :, None] * a_x[:, None, :] - a_nu[:, :, None] * x[:, None, :],
        "b": a_nu,
    }
