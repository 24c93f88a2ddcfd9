"""Recover the soft-constraint structure of a dense (qpth-style) QP, and map results back to it.

A dense variable ``x_j`` is a *slack* when, over the whole batch, it appears with a negative
coefficient ``-c`` in exactly one general row ``r`` and in exactly one bound row ``-d x_j ≤ 0``,
nowhere else in ``G``, not in ``A``, and only on the diagonal of ``Q``. Substituting ``s = c x_j`` turns
row ``r`` into ``F_r w - s ≤ g_r`` and the bound into ``s ≥ 0``, with slack cost
``(q_j / c) s + ½ (Q_jj / c²) s²`` — exactly a :class:`~swarmcast.qp.structured.SoftQP`. The DMPC QP's
dense form (``z = [w | ε | δ | ζ]``) has 130 such slacks.

Example:
    >>> import torch
    >>> from swarmcast.qp.condensed.detect import from_dense
    >>> from swarmcast.qp.structured import SoftQP
    >>> qp = SoftQP.random(batch=2, n=4, mh=2, ms=3, p=1, seed=0)
    >>> from_dense(*qp.to_dense()).n_soft
    3
"""

from __future__ import annotations

import dataclasses

import torch

from swarmcast.qp.structured import SoftQP

Tensor = torch.Tensor


@dataclasses.dataclass(frozen=True)
class DenseStructure:
    """Where a SoftQP's pieces sit in a dense QP over ``z [B, nz]`` with rows ``G [B, m, nz]``.

    Index tensors (int64, shared by the batch): ``w_cols [n]`` plan columns, ``s_cols [ms]`` the slack
    column of each soft row, ``hard_rows [mh]``, ``soft_rows [ms]``, ``bound_rows [ms]`` (``-d x ≤ 0``).
    """

    n_z: int
    n_rows: int
    w_cols: Tensor
    s_cols: Tensor
    hard_rows: Tensor
    soft_rows: Tensor
    bound_rows: Tensor

    @staticmethod
    def trivial(n_z: int, n_rows: int, device: torch.device | None = None) -> DenseStructure:
        """No slacks: every variable is a plan variable and every row is hard."""
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return DenseStructure(n_z, n_rows, torch.arange(n_z, device=device), empty,
                              torch.arange(n_rows, device=device), empty, empty)

    def soft_qp(
        self, Q: Tensor, q: Tensor, G: Tensor, h: Tensor, A: Tensor, b: Tensor
    ) -> tuple[SoftQP, Tensor, Tensor]:
        """The :class:`SoftQP` and the ``[B, ms]`` slack scales ``c`` (soft row) and ``d`` (bound row)."""
        wc, sc, hr, sr, br = self.w_cols, self.s_cols, self.hard_rows, self.soft_rows, self.bound_rows
        c = -G[:, sr, sc]
        d = -G[:, br, sc]
        qp = SoftQP(
            Q=_take(Q, wc, wc),
            q=q[:, wc],
            G=_take(G, hr, wc),
            h=h[:, hr],
            F=_take(G, sr, wc),
            g=h[:, sr],
            slack_linear=q[:, sc] / c,
            slack_quadratic=Q[:, sc, sc] / c**2,
            A=_take(A, torch.arange(A.shape[-2], device=A.device), wc),
            b=b,
        )
        return qp, c, d

    def scatter_x(self, w: Tensor, xs: Tensor) -> Tensor:
        """``[B, nz]`` dense vector from its plan part ``w [B, n]`` and slack part ``xs [B, ms]``."""
        x = w.new_zeros(w.shape[0], self.n_z)
        x[:, self.w_cols] = w
        x[:, self.s_cols] = xs
        return x

    def gather_x(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Plan and slack parts ``([B, n], [B, ms])`` of a dense ``x [B, nz]``."""
        return x[:, self.w_cols], x[:, self.s_cols]

    def scatter_rows(self, vh: Tensor, v1: Tensor, v2: Tensor) -> Tensor:
        """``[B, m]`` dense row vector from its hard, soft and bound parts."""
        out = vh.new_zeros(vh.shape[0], self.n_rows)
        out[:, self.hard_rows] = vh
        out[:, self.soft_rows] = v1
        out[:, self.bound_rows] = v2
        return out


def _take(M: Tensor, rows: Tensor, cols: Tensor) -> Tensor:
    """``M[:, rows][:, :, cols]`` that stays a stride-0 view when ``M`` is shared across the batch (and
    is ``M`` itself when ``rows`` and ``cols`` take everything in order)."""
    if _takes_all(rows, M.shape[-2]) and _takes_all(cols, M.shape[-1]):
        return M
    if M.shape[0] > 1 and M.stride(0) == 0:
        return M[:1][:, rows][:, :, cols].expand(M.shape[0], len(rows), len(cols))
    return M[:, rows][:, :, cols]


def _takes_all(index: Tensor, size: int) -> bool:
    """True when ``index`` is ``0, 1, …, size - 1``."""
    return index.numel() == size and bool(torch.equal(index, torch.arange(size, device=index.device)))


def detect_structure(
    Q: Tensor, q: Tensor, G: Tensor, h: Tensor, A: Tensor | None, b: Tensor | None
) -> DenseStructure | None:
    """Find the slack columns of a batched dense QP (pattern over the whole batch), or ``None``.

    Shapes: ``Q [B,nz,nz]``, ``q [B,nz]``, ``G [B,m,nz]``, ``h [B,m]``, ``A [B,p,nz]``, ``b [B,p]``.
    """
    nz, m = q.shape[-1], G.shape[-2]
    if m == 0 or nz == 0:
        return None
    nzG = (G != 0).any(0).cpu()
    negG = (G < 0).all(0).cpu()
    h_zero = (h == 0).all(0).cpu()
    nzQ = (Q != 0).any(0).cpu()
    nzQ.fill_diagonal_(False)
    q_coupled = nzQ.any(0) | nzQ.any(1)
    in_A = (A != 0).any(0).any(0).cpu() if A is not None and A.numel() else torch.zeros(nz, dtype=torch.bool)
    row_count = nzG.sum(1)
    single = (row_count == 1).tolist()
    claimed: set[int] = set()
    found: list[tuple[int, int, int]] = []  # (soft row, slack column, bound row)
    # A slack column sits in exactly two rows, both negative; only those columns are examined one by one.
    candidates = (nzG.sum(0) == 2) & ~(nzG & ~negG).any(0) & ~q_coupled & ~in_A
    for j in torch.nonzero(candidates).flatten().tolist():
        rows = torch.nonzero(nzG[:, j]).flatten().tolist()
        if len(rows) != 2 or not all(bool(negG[i, j]) for i in rows):
            continue
        bound_like = [i for i in rows if single[i] and bool(h_zero[i])]
        if not bound_like:
            continue
        bound = bound_like[-1]  # two single-entry rows: the later one is the bound (qpth layout)
        soft = rows[0] if rows[1] == bound else rows[1]
        if soft in claimed:
            continue  # a row with two slack candidates keeps the first; the rest stay plan variables
        claimed.update((soft, bound))
        found.append((soft, j, bound))
    if not found:
        return None
    found.sort()
    dev = q.device
    soft_rows = torch.tensor([f[0] for f in found], dtype=torch.int64, device=dev)
    s_cols = torch.tensor([f[1] for f in found], dtype=torch.int64, device=dev)
    bound_rows = torch.tensor([f[2] for f in found], dtype=torch.int64, device=dev)
    used_rows = set(soft_rows.tolist()) | set(bound_rows.tolist())
    slack_cols = set(s_cols.tolist())
    hard_rows = torch.tensor([i for i in range(m) if i not in used_rows], dtype=torch.int64, device=dev)
    w_cols = torch.tensor([j for j in range(nz) if j not in slack_cols], dtype=torch.int64, device=dev)
    return DenseStructure(nz, m, w_cols, s_cols, hard_rows, soft_rows, bound_rows)


def from_dense(
    Q: Tensor, q: Tensor, G: Tensor, h: Tensor, A: Tensor | None = None, b: Tensor | None = None
) -> SoftQP | None:
    """The :class:`SoftQP` hidden in a batched dense QP, or ``None`` when no slack is found.

    Slacks are rescaled to unit coefficient (``s = c x_j``); the SoftQP's ``z = [w; s]`` orders plan
    variables as in the dense ``x`` and slacks by their soft row. Shapes as :func:`detect_structure`.
    """
    if A is None or b is None:
        A, b = q.new_zeros(q.shape[0], 0, q.shape[-1]), q.new_zeros(q.shape[0], 0)
    st = detect_structure(Q, q, G, h, A, b)
    if st is None:
        return None
    return st.soft_qp(Q, q, G, h, A, b)[0]
