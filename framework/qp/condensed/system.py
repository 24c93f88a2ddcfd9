"""The reduced KKT system of the condensed solver: row blocks, the Newton matrix, its Cholesky, the polish.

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
    >>> from swarmcast.qp.condensed.system import RowBlock
    >>> rows = RowBlock(torch.ones(1, 2, 3, dtype=torch.float64), shared=True)
    >>> tuple(rows.mv(torch.ones(4, 3, dtype=torch.float64)).shape)
    (4, 2)
"""

from __future__ import annotations

import dataclasses

import torch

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

    def gram(self, d: Tensor, sparse: bool = False) -> Tensor:
        """``[B, k, k]`` ``Mᵀ diag(d) M`` for ``d [B, m]``; ``sparse``: the caller expects most weights
        to be 0 (the polish's active sets), so the weighted rows are gathered where that pays."""
        B = d.shape[0]
        if self.m == 0:
            return d.new_zeros(B, self.k, self.k)
        if self.shared:
            return torch.mm(d, self.outer).view(B, self.k, self.k)
        assert self.Mt is not None
        if sparse:
            gathered = self._gram_sparse(d)
            if gathered is not None:
                return gathered
        if B <= _GRAM_CHUNK:
            return torch.bmm(self.Mt * d[:, None, :], self.M)
        H = d.new_empty(B, self.k, self.k)
        for i in range(0, B, _GRAM_CHUNK):
            j = i + _GRAM_CHUNK
            torch.bmm(self.Mt[i:j] * d[i:j, None, :], self.M[i:j], out=H[i:j])
        return H


    def _gram_sparse(self, d: Tensor) -> Tensor | None:
        """``Mᵀ diag(d) M`` reading only the rows with ``d ≠ 0`` (the polish's active sets: a few of
        the DMPC QP's 130 soft rows), or ``None`` when most samples weight most rows. The samples
        that weight at most ``_SPARSE_GRAM_FRACTION`` of their rows have those rows
        gathered to ``[b, c, k]`` (``c`` the most of them, zero-weight rows padding the others); the
        few that weight more take the dense product."""
        B = d.shape[0]
        nz = d != 0
        counts = nz.sum(-1)
        small = counts <= _SPARSE_GRAM_FRACTION * self.m
        n_small = int(small.sum())
        if n_small < _SPARSE_GRAM_MIN_SHARE * B:
            return None
        H = d.new_zeros(B, self.k, self.k)
        rows = torch.nonzero(small).flatten()
        c = int(counts[rows].max()) if n_small else 0
        if c:
            idx = torch.topk(nz[rows].to(torch.int8), c, dim=-1, sorted=False).indices  # [b, c]
            Mg = self.M[rows[:, None], idx]  # [b, c, k]
            H[rows] = torch.bmm(Mg.mT * d[rows[:, None], idx][:, None, :], Mg)
        if n_small < B:
            big = torch.nonzero(~small).flatten()
            assert self.Mt is not None
            H[big] = torch.bmm(self.Mt[big] * d[big, None, :], self.M[big])
        return H


#: A sample's Gram product reads only its weighted rows when it weights at most this fraction of them,
#: and the batch takes that path when at least ``_SPARSE_GRAM_MIN_SHARE`` of its samples do.
_SPARSE_GRAM_FRACTION = 0.3
_SPARSE_GRAM_MIN_SHARE = 0.5


class UnitSplitRows(RowBlock):
    """Rows of which some are *unit rows* ``coef · y_col`` (box bounds), the rest a dense :class:`RowBlock`.

    A unit row's Gram product ``coef² d eᵢeᵢᵀ`` is one entry of the diagonal, so a bound-heavy QP pays
    for its dense rows only (``O(k² m_dense)`` instead of ``O(k² m)`` per Newton matrix). Shapes:
    ``dense`` over the rows ``dense_rows [md]``; ``unit_rows [mu]`` act on the columns ``unit_cols [mu]``
    with coefficients ``coef [B|1, mu]``; ``m = md + mu`` rows in their original order.

    Example:
        >>> import torch
        >>> M = torch.tensor([[[2.0, 0.0], [1.0, 1.0], [0.0, -1.0]]], dtype=torch.float64)
        >>> rows = UnitSplitRows.from_rows(M)
        >>> y = torch.tensor([[1.0, 3.0]], dtype=torch.float64)
        >>> rows.mv(y).tolist(), rows.n_unit
        ([[2.0, 4.0, -3.0]], 2)
        >>> bool(torch.allclose(rows.gram(torch.ones(1, 3, dtype=torch.float64)), M.mT @ M))
        True
    """

    def __init__(self, dense: RowBlock, dense_rows: Tensor, unit_rows: Tensor, unit_cols: Tensor,
                 coef: Tensor) -> None:
        self.dense, self.dense_rows, self.unit_rows, self.unit_cols, self.coef = (
            dense, dense_rows, unit_rows, unit_cols, coef)
        self.shared, self.outer, self.M, self.Mt = False, None, None, None  # type: ignore[assignment]
        self.m, self.k = dense.m + int(unit_rows.numel()), dense.k

    @property
    def n_unit(self) -> int:
        return int(self.unit_rows.numel())

    @staticmethod
    def unit_pattern(M: Tensor) -> tuple[Tensor, Tensor]:
        """``(is_unit [m], column [m])``: rows with exactly one nonzero entry over the whole batch."""
        nz = (M != 0).any(0)
        return nz.sum(-1) == 1, nz.to(torch.int8).argmax(-1)

    @staticmethod
    def from_rows(M: Tensor, min_fraction: float = 0.5) -> RowBlock:
        """The rows ``M [B, m, k]`` split into unit rows and a dense block when at least ``min_fraction``
        of them are unit rows (a plain block otherwise: a few bounds do not pay for the split)."""
        is_unit, col = UnitSplitRows.unit_pattern(M)
        if not bool(is_unit.any()) or int(is_unit.sum()) < min_fraction * M.shape[-2]:
            return RowBlock(M, shared=False)
        unit_rows = torch.nonzero(is_unit).flatten()
        dense_rows = torch.nonzero(~is_unit).flatten()
        unit_cols = col[unit_rows]
        coef = M[:, unit_rows, unit_cols]
        return UnitSplitRows(RowBlock(M[:, dense_rows], shared=False), dense_rows, unit_rows, unit_cols, coef)

    def mv(self, y: Tensor) -> Tensor:
        out = y.new_empty(y.shape[0], self.m)
        out[:, self.dense_rows] = self.dense.mv(y)
        out[:, self.unit_rows] = y[:, self.unit_cols] * self.coef
        return out

    def rmv(self, u: Tensor) -> Tensor:
        out = self.dense.rmv(u[:, self.dense_rows])
        return out.index_add_(1, self.unit_cols, u[:, self.unit_rows] * self.coef)

    def subset(self, rows: Tensor) -> RowBlock:
        coef = self.coef if self.coef.shape[0] == 1 else self.coef[rows]
        return UnitSplitRows(self.dense.subset(rows), self.dense_rows, self.unit_rows, self.unit_cols, coef)

    def gram(self, d: Tensor, sparse: bool = False) -> Tensor:
        return self.add_gram_(d.new_zeros(d.shape[0], self.k, self.k), d)

    def add_gram_(self, H: Tensor, d: Tensor) -> Tensor:
        """``H += Mᵀ diag(d) M`` in place (``H [B, k, k]``, ``d [B, m]``); returns ``H``."""
        dense = self.dense
        if dense.m:
            assert dense.Mt is not None
            dd = d[:, self.dense_rows]
            for i in range(0, d.shape[0], _GRAM_CHUNK):
                j = i + _GRAM_CHUNK
                H[i:j].baddbmm_(dense.Mt[i:j] * dd[i:j, None, :], dense.M[i:j])
        H.diagonal(dim1=-2, dim2=-1).index_add_(1, self.unit_cols, d[:, self.unit_rows] * self.coef**2)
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

    def factor(self, D: Tensor, reg: float = 0.0, sparse: bool = False) -> Factor:
        """Factorise ``H(D) + reg·I`` for row weights ``D [B, m]`` (see :class:`Factor`); ``sparse``:
        most weights are 0 (an active set), read only the weighted soft rows (:meth:`RowBlock.gram`)."""
        B, mh, ms = self.batch, self.hard.m, self.soft.m
        D1, D2 = D[:, mh : mh + ms], D[:, mh + ms :]
        Kinv = (self.c2s + D1 + D2).clamp_min_(1e-300).reciprocal_()
        D1K = D1 * Kinv
        # Without soft rows there is no H_s to keep (F'ᵀdλ₁ = 0).
        Hs = self.soft.gram(D1K * (self.c2s + D2), sparse=sparse) if ms else None
        k = self.QN.shape[-1]
        # A fresh row-major H: the in-place Gram updates below view it flat, and QN may be the
        # caller's (possibly column-major) Q itself.
        H = Hs + self.QN if Hs is not None else self.QN.expand(B, k, k).clone(memory_format=torch.contiguous_format)
        if self.hard.shared:
            # Shared hard rows: add their Gram in place and recompute G'ᵀdλ with one GEMM when needed.
            H.view(B, -1).addmm_(D[:, :mh], self.hard.outer)
            Hh = None
        elif isinstance(self.hard, UnitSplitRows):
            # Mostly bounds: G'ᵀdλ costs less than H_h dy (only the dense rows), so H_h is not kept.
            self.hard.add_gram_(H, D[:, :mh])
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
        """The reduced system of the batch samples ``rows [b]`` for the solve (shared tensors stay shared).

        The original ``Q, G, F, A`` are not gathered: only the full system's are read (the multipliers
        of the equalities, the residuals, the backward), so a subset carries them with an empty batch
        and any use of them fails loudly instead of costing a copy of ``F`` per subset.
        """
        B = self.batch

        def take(t: Tensor) -> Tensor:
            if t.shape[0] == 1:
                return t
            if t.stride(0) == 0:
                return t[:1].expand(len(rows), *t.shape[1:])
            return t[rows] if t.shape[0] == B else t

        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        kw = {name: (v.subset(rows) if isinstance(v, RowBlock)
                     else v[:0] if name in _ORIGINALS else take(v)) for name, v in kw.items()}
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


#: The original problem data of a :class:`ReducedSystem` (not carried by its subsets).
_ORIGINALS = frozenset({"Q", "G", "F", "A"})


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
    ``Hh`` is ``None`` for shared hard rows, whose products are one GEMM anyway, and for mostly-bound rows;
    ``Hs`` is ``None`` without soft rows)."""

    U: Tensor
    info: Tensor
    D: Tensor
    D1K: Tensor
    Kinv: Tensor
    Hh: Tensor | None
    Hs: Tensor | None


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
        out = self.f_u.clone() if fac.Hs is None else torch.bmm(dy, fac.Hs).squeeze(1).add_(self.f_u)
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


def polish_round(
    sys: ReducedSystem, y: Tensor, s: Tensor, lam: Tensor, act: Tensor, tol: Tensor, refine: int = 3
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One active-set solve of :func:`polish`: the regularised KKT system with ``D = 1/δ`` on the rows
    ``act [B, m]`` and ``refine`` refinement steps from ``(y, s, λ)`` (``λ`` zero off ``act``).

    Returns the refined ``y, s, λ``, the row slacks ``t = h - a(y, s) [B, m]`` and ``[B]`` whether the
    primal violation, negative multipliers and stationarity are below ``tol [B, 3]``.
    """
    D = torch.where(act, _active_weight(sys)[:, None], 0.0)
    fac = sys.factor(D, sparse=True)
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
    return y, s, lam, t, ok


def polish(
    sys: ReducedSystem, y: Tensor, s: Tensor, T: Tensor, L: Tensor, kappa: Tensor, tol: Tensor,
    rounds: int = 3, refine: int = 3, active: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Solve the equality QP of the active set guessed from an interior iterate (OSQP-style polish).

    Row ``i`` starts active when ``λ_i > κ t_i``, or where ``active [B, m]`` (bool) says so when it
    is given (a warm start's guess: then ``T`` is not read). The regularised KKT system (``a_i - h_i = δλ_i`` on
    active rows, ``λ_i = 0`` on the others) is the reduced ``H`` with ``D = 1/δ`` on active rows;
    ``refine`` steps of iterative refinement against the unregularised system remove the ``δ`` bias.
    A sample is accepted when its primal violation, negative multipliers and stationarity residual
    are below ``tol [B, 3]``; the others get up to ``rounds - 1`` primal–dual active-set updates
    (``active ← λ - κt > 0``), which repair a row misclassified near the end of the interior point.
    Returns ``y, s, T, L`` (``T = t₊``, ``L = λ₊`` where accepted, the inputs elsewhere) and ``[B]``
    accepted.
    """
    act = L > T * kappa[:, None] if active is None else active
    lam = torch.where(act, L, 0.0)
    accepted = torch.zeros(y.shape[0], dtype=torch.bool, device=y.device)
    out = [t.clone() for t in (y, s, T, L)]
    # Each round works on the samples not yet accepted only (their data gathered once per round).
    idx, cur = torch.arange(y.shape[0], device=y.device), sys
    for rnd in range(rounds):
        y, s, lam, t, ok = polish_round(cur, y, s, lam, act, tol, refine)
        accept_round(out, accepted, idx, ok, (y, s, t, lam))
        if rnd == rounds - 1 or bool(ok.all()):
            break
        idx, cur, y, s, lam, act, kappa, tol = correct_active_set(ok, idx, cur, y, s, lam, t, kappa, tol)
    return (*out, accepted)


def accept_round(out: list[Tensor], accepted: Tensor, idx: Tensor, ok: Tensor,
                 point: tuple[Tensor, Tensor, Tensor, Tensor]) -> None:
    """Write the samples ``ok [b]`` of a polish round's ``point = (y, s, t, λ)`` into ``out`` (the full
    batch's ``y, s, T, L``; ``idx [b]`` their indices there) with ``t₊, λ₊``, and flag them accepted."""
    y, s, t, lam = point
    done = idx[ok]
    for buf, val in zip(out, (y, s, t.clamp_min(0.0), lam.clamp_min(0.0)), strict=True):
        buf[done] = val[ok]
    accepted[done] = True


def correct_active_set(
    ok: Tensor, idx: Tensor, cur: ReducedSystem, y: Tensor, s: Tensor, lam: Tensor, t: Tensor,
    kappa: Tensor, tol: Tensor,
) -> tuple[Tensor, ReducedSystem, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The primal–dual active-set correction (``active ← λ - κt > 0``) of the samples a round rejected,
    and everything compacted to them: ``idx, system, y, s, λ, active, κ, tol``."""
    act = (lam - kappa[:, None] * t) > 0
    lam = torch.where(act, lam.clamp_min(0.0), 0.0)
    keep = torch.nonzero(~ok).flatten()
    return idx[keep], cur.subset(keep), y[keep], s[keep], lam[keep], act[keep], kappa[keep], tol[keep]


# --------------------------------------------------------------------------------------------------
# Reduction of a SoftQP: validation, equality elimination, row normalisation.
