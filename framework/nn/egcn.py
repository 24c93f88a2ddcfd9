"""Dense, masked EGCN-O (evolving GCN, "O" variant) for the tiny j-centred communication graphs
(docs/predictors.md §2.3).

Graphs have at most 5 nodes (node 0 = target j, nodes 1..4 = its nearest UAVs in comm range) at each
of T = 20 history steps, so a dense ``einsum`` GCN over ``[B, T, 5, 5]`` beats any sparse graph
library (torch_geometric_temporal does not even import with torch 2.13, docs/predictors.md §5).

- :func:`normalized_adjacency`: ``Â_t = D^{-1/2}(A_t + I)D^{-1/2}`` restricted to valid nodes;
  masked nodes get all-zero rows and columns, so they neither send nor receive anything.
- :class:`EGCNOLayer`: ``Z_t = ReLU(Â_t X_t W_t)`` with ``W_t = LSTM(W_{t-1})`` and ``W_0`` learnable.
  The LSTMCell ``(d_in → d_in)`` runs on the ``d_out`` columns of W as its batch, the previous W is
  both its input and its hidden state, and it keeps its own cell state. W_t never sees the data,
  so the T matrices are computed once per forward and shared by the whole batch.
- :class:`EGCNOInteraction`: two layers (6 → 128 → 128) and the readout
  ``g = ReLU(FC([e_T, mean_t e_t]))`` of node 0's embeddings ``e_t`` (§2.3, §8 item 1), or
  ``ReLU(FC(e_T))`` with ``readout="last"`` (ablation).

Example:
    >>> import torch
    >>> from swarmcast.nn.egcn import EGCNOInteraction
    >>> net = EGCNOInteraction()
    >>> x, mask = torch.randn(4, 20, 5, 6), torch.ones(4, 20, 5, dtype=torch.bool)
    >>> adj = torch.ones(4, 20, 5, 5)
    >>> tuple(net(x, mask, adj).shape), tuple(net.layers[0].evolve(20).shape)
    ((4, 128), (20, 6, 128))
    >>> sum(p.numel() for p in net.parameters())
    182480
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

Readout = Literal["last_mean", "last"]


def normalized_adjacency(adj: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Symmetrically normalised adjacency with self-loops over the valid nodes only.

    Args:
        adj: ``[..., N, N]`` float {0,1} (need not be symmetric; it is used as given).
        mask: ``[..., N]`` bool, True for real nodes.

    Returns:
        ``[..., N, N]`` ``Â = D^{-1/2}(A' + I')D^{-1/2}`` with ``A' = A ⊙ m mᵀ``, ``I' = diag(m)``;
        rows and columns of masked nodes are exactly zero (their degree is 0 and ``0^{-1/2}`` is
        replaced by 0 rather than inf).
    """
    m = mask.to(adj.dtype)
    pair = m[..., :, None] * m[..., None, :]
    # Self-loops are set (not added) so an adjacency that already carries a diagonal is not doubled.
    eye = torch.eye(adj.shape[-1], dtype=torch.bool, device=adj.device)
    a = torch.where(eye, m[..., :, None].expand_as(adj), adj * pair)
    deg = a.sum(-1)
    d = torch.where(deg > 0, deg.clamp_min(1e-12).rsqrt(), torch.zeros_like(deg))
    return d[..., :, None] * a * d[..., None, :]


class EGCNOLayer(nn.Module):
    """One EGCN-O layer: a GCN whose weight matrix evolves over time through an LSTM.

    Shapes: ``a_hat [B, T, N, N]``, ``x [B, T, N, d_in]`` → ``[B, T, N, d_out]``.
    Parameters: ``W_0 [d_in, d_out]`` + ``LSTMCell(d_in, d_in)``
    (``d_in d_out + 8 d_in² + 8 d_in``; 1,104 for 6→128, 148,480 for 128→128).
    """

    def __init__(self, d_in: int, d_out: int) -> None:
        super().__init__()
        self.d_in, self.d_out = d_in, d_out
        self.w0 = nn.Parameter(torch.empty(d_in, d_out))
        nn.init.xavier_uniform_(self.w0)  # glorot, as IBM's and PyG-Temporal's EGCN-O
        self.cell = nn.LSTMCell(d_in, d_in)

    def evolve(self, steps: int) -> torch.Tensor:
        """``[steps, d_in, d_out]`` weights ``W_1..W_T``, ``W_t = LSTM^t(W_0)``.

        Step t's GCN uses the already evolved ``W_t`` (IBM's order), so ``W_0`` itself is never
        applied to data; it only seeds the sequence.
        """
        h = self.w0.t()  # [d_out, d_in]: the columns of W are the LSTM batch
        c = torch.zeros_like(h)
        out = []
        for _ in range(steps):
            h, c = self.cell(h, (h, c))
            out.append(h.t())
        return torch.stack(out)

    def forward(
        self, a_hat: torch.Tensor, x: torch.Tensor, weights: torch.Tensor | None = None
    ) -> torch.Tensor:
        if weights is None:
            weights = self.evolve(x.shape[-3])
        # No bias: a masked node's row of Â is zero, so its output stays exactly ReLU(0) = 0.
        return F.relu(torch.einsum("ntab,ntbi,tio->ntao", a_hat, x, weights))


class EGCNOInteraction(nn.Module):
    """EG interaction module: two EGCN-O layers on the dynamic graph + node-0 readout.

    Shapes: ``x [B, T, N, in_dim]`` node features (positions relative to j /S_P and velocities
    /S_V), ``mask [B, T, N]`` bool, ``adj [B, T, N, N]`` → ``g [B, out_dim]``.

    Args:
        in_dim: node feature width (6).
        hidden: width of both GCN layers (128).
        out_dim: width of ``g`` (128).
        readout: ``"last_mean"`` = ``[e_T, mean_t e_t]`` (default, §8 item 1), ``"last"`` = ``e_T``.
    """

    def __init__(
        self, in_dim: int = 6, hidden: int = 128, out_dim: int = 128, readout: Readout = "last_mean"
    ) -> None:
        super().__init__()
        if readout not in ("last_mean", "last"):
            raise ValueError(f"readout must be 'last_mean' or 'last', got {readout!r}")
        self.readout = readout
        self.layers = nn.ModuleList([EGCNOLayer(in_dim, hidden), EGCNOLayer(hidden, hidden)])
        self.fc = nn.Linear(hidden * (2 if readout == "last_mean" else 1), out_dim)

    def forward(self, x: torch.Tensor, mask: torch.Tensor, adj: torch.Tensor) -> torch.Tensor:
        a_hat = normalized_adjacency(adj, mask)
        # where, not multiply: a masked slot may hold NaN/garbage and 0 * NaN would still leak.
        z = torch.where(mask[..., None], x, torch.zeros((), dtype=x.dtype, device=x.device))
        steps = x.shape[-3]
        last = len(self.layers) - 1
        for n, layer in enumerate(self.layers):
            # The readout needs node 0 only, and row 0 of ReLU(Â X W) is ReLU(Â[0] X W): the last
            # layer propagates that one row (N times less work; equal up to rounding).
            z = layer(a_hat[..., :1, :] if n == last else a_hat, z, layer.evolve(steps))
        e = z[:, :, 0]  # [B, T, hidden]: node 0 = target j
        if self.readout == "last":
            return F.relu(self.fc(e[:, -1]))
        # Mean over the steps at which j is a real node (always all of them with left-padded histories).
        w = mask[:, :, 0].to(e.dtype)[..., None]
        mean = (e * w).sum(1) / w.sum(1).clamp_min(1.0)
        return F.relu(self.fc(torch.cat([e[:, -1], mean], dim=-1)))
