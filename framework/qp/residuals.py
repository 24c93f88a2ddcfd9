"""Residuals and objective of a batched dense QP at a candidate solution (backend-independent).

Example:
    >>> import torch
    >>> from swarmcast.qp.residuals import primal_residual
    >>> G = torch.eye(2).unsqueeze(0); h = torch.zeros(1, 2); x = torch.tensor([[1.0, -1.0]])
    >>> float(primal_residual(x, G, h, None, None)[0])
    1.0
"""

from __future__ import annotations

import torch


def _bmv(M: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return (M @ x.unsqueeze(-1)).squeeze(-1)


def primal_residual(
    x: torch.Tensor, G: torch.Tensor, h: torch.Tensor, A: torch.Tensor | None, b: torch.Tensor | None
) -> torch.Tensor:
    """``[B]`` ``max(‖(Gx-h)₊‖∞, ‖Ax-b‖∞)`` for ``x [B,n]``, ``G [B,m,n]``, ``A [B,p,n]``."""
    res = (_bmv(G, x) - h).clamp_min(0).amax(-1) if G.shape[-2] > 0 else x.new_zeros(x.shape[0])
    if A is not None and A.shape[-2] > 0:
        res = torch.maximum(res, (_bmv(A, x) - b).abs().amax(-1))
    return res


def dual_residual(
    x: torch.Tensor,
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    lam: torch.Tensor | None,
    A: torch.Tensor | None,
    nu: torch.Tensor | None,
) -> torch.Tensor:
    """``[B]`` stationarity ``‖Qx + q + Gᵀλ + Aᵀν‖∞`` (NaN when ``lam`` is unknown)."""
    if lam is None:
        return torch.full((x.shape[0],), float("nan"), dtype=x.dtype, device=x.device)
    r = _bmv(Q, x) + q + _bmv(G.transpose(-1, -2), lam)
    if A is not None and nu is not None and A.shape[-2] > 0:
        r = r + _bmv(A.transpose(-1, -2), nu)
    return r.abs().amax(-1)


def objective(x: torch.Tensor, Q: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``[B]`` ``½ xᵀQx + qᵀx``."""
    return 0.5 * (x * _bmv(Q, x)).sum(-1) + (q * x).sum(-1)
