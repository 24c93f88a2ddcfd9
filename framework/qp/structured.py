"""The soft-constrained QP structure the DMPC builder produces, and its dense (qpth) form.

``SoftQP`` keeps the slack structure explicit: plan variables ``w`` (n, 54 in the DMPC QP) with a
dense Hessian block, hard rows on ``w`` (dynamic bounds), soft rows each owning one slack ``s_r``
with linear + quadratic cost, and equalities on ``w``::

    min_{w,s}  ½ wᵀQw + qᵀw + Σ_r (c1_r s_r + ½ c2_r s_r²)
    s.t.       G w ≤ h            (hard,  [B, mh, n])
               F w - s ≤ g        (soft,  [B, ms, n])
               s ≥ 0
               A w = b            (equal, [B, p, n])

Its dense form is the qpth convention over ``z = [w; s]`` (``n + ms`` variables) with
inequalities ordered ``[hard; soft; s ≥ 0]``, which is exactly the paper's DMPC layout
(``z = [w | ε | δ | ζ]``, rows dyn, saf, coh, obs, nonneg).

Example:
    >>> import torch
    >>> from swarmcast.qp.structured import SoftQP
    >>> qp = SoftQP.random(batch=2, n=4, mh=2, ms=3, p=1, seed=0)
    >>> Q, q, G, h, A, b = qp.to_dense()
    >>> tuple(G.shape)
    (2, 8, 7)
"""

from __future__ import annotations

import dataclasses

import torch


@dataclasses.dataclass
class SoftQP:
    """Batched soft-constrained QP (all tensors float64, leading batch dim ``B``).

    Shapes: ``Q [B,n,n]``, ``q [B,n]``, ``G [B,mh,n]``, ``h [B,mh]``, ``F [B,ms,n]``, ``g [B,ms]``,
    ``slack_linear [B,ms]`` (c1 ≥ 0), ``slack_quadratic [B,ms]`` (c2 > 0), ``A [B,p,n]``, ``b [B,p]``.
    ``Q`` may be expanded (a stride-0 view) when shared across the batch.
    """

    Q: torch.Tensor
    q: torch.Tensor
    G: torch.Tensor
    h: torch.Tensor
    F: torch.Tensor
    g: torch.Tensor
    slack_linear: torch.Tensor
    slack_quadratic: torch.Tensor
    A: torch.Tensor
    b: torch.Tensor

    @property
    def batch(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_plan(self) -> int:
        return int(self.q.shape[-1])

    @property
    def n_soft(self) -> int:
        return int(self.g.shape[-1])

    @property
    def n_hard(self) -> int:
        return int(self.h.shape[-1])

    @property
    def n_variables(self) -> int:
        return self.n_plan + self.n_soft

    @property
    def n_inequalities(self) -> int:
        return self.n_hard + 2 * self.n_soft

    def to_dense(self) -> tuple[torch.Tensor, ...]:
        """Return ``(Q, q, G, h, A, b)`` over ``z = [w; s]`` in qpth's batched dense convention.

        Shapes: ``Q [B,nz,nz]``, ``q [B,nz]``, ``G [B,mh+2ms,nz]``, ``h [B,mh+2ms]``,
        ``A [B,p,nz]``, ``b [B,p]`` with ``nz = n + ms``.
        """
        B, n, ms, mh = self.batch, self.n_plan, self.n_soft, self.n_hard
        dt, dev = self.q.dtype, self.q.device
        nz = n + ms
        Q = torch.zeros(B, nz, nz, dtype=dt, device=dev)
        Q[:, :n, :n] = self.Q
        Q[:, n:, n:] = torch.diag_embed(self.slack_quadratic)
        q = torch.cat([self.q, self.slack_linear], dim=-1)
        eye = torch.eye(ms, dtype=dt, device=dev).expand(B, ms, ms)
        G = torch.zeros(B, mh + 2 * ms, nz, dtype=dt, device=dev)
        G[:, :mh, :n] = self.G
        G[:, mh : mh + ms, :n] = self.F
        G[:, mh : mh + ms, n:] = -eye
        G[:, mh + ms :, n:] = -eye
        h = torch.cat([self.h, self.g, torch.zeros(B, ms, dtype=dt, device=dev)], dim=-1)
        A = torch.cat([self.A, torch.zeros(B, self.A.shape[1], ms, dtype=dt, device=dev)], dim=-1)
        return Q, q, G, h, A, self.b

    def objective(self, z: torch.Tensor) -> torch.Tensor:
        """``[B]`` objective at ``z [B, n+ms]`` (without any dropped constant)."""
        w, s = z[:, : self.n_plan], z[:, self.n_plan :]
        quad = 0.5 * torch.einsum("bi,bij,bj->b", w, self.Q, w)
        return quad + (self.q * w).sum(-1) + (self.slack_linear * s + 0.5 * self.slack_quadratic * s**2).sum(-1)

    @staticmethod
    def random(
        batch: int, n: int, mh: int, ms: int, p: int, seed: int = 0, dtype: torch.dtype = torch.float64
    ) -> SoftQP:
        """A random feasible instance (strictly feasible hard rows at a known point), for tests."""
        gen = torch.Generator().manual_seed(seed)

        def randn(*shape: int) -> torch.Tensor:
            return torch.randn(*shape, generator=gen, dtype=dtype)

        L = randn(batch, n, n)
        Q = L @ L.transpose(-1, -2) / n + 0.1 * torch.eye(n, dtype=dtype)
        w0 = randn(batch, n)
        A = randn(batch, p, n)
        G = randn(batch, mh, n)
        F = randn(batch, ms, n)
        h = (G @ w0.unsqueeze(-1)).squeeze(-1) + torch.rand(batch, mh, generator=gen, dtype=dtype) + 0.1
        g = (F @ w0.unsqueeze(-1)).squeeze(-1) + randn(batch, ms)  # some soft rows violated at w0
        return SoftQP(
            Q=Q,
            q=randn(batch, n),
            G=G,
            h=h,
            F=F,
            g=g,
            slack_linear=torch.rand(batch, ms, generator=gen, dtype=dtype) * 10,
            slack_quadratic=torch.rand(batch, ms, generator=gen, dtype=dtype) * 5 + 0.5,
            A=A,
            b=(A @ w0.unsqueeze(-1)).squeeze(-1),
        )
