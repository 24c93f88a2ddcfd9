"""Batched torch QP data in the forms the CPU solvers (PIQP, Clarabel) take: numpy and scipy CSC.

Example:
    >>> import torch
    >>> from swarmcast.qp.sparse import csc_batch
    >>> M = torch.tensor([[[1.0, 2.0], [0.0, 3.0]]], dtype=torch.float64)
    >>> csc_batch(M, upper=True)[0].toarray().tolist()
    [[1.0, 2.0], [0.0, 3.0]]
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch


def to_numpy(*tensors: torch.Tensor) -> tuple[np.ndarray, ...]:
    """Detached float64 CPU numpy arrays (views where possible) for the CPU solvers."""
    return tuple(t.detach().to("cpu", torch.float64).numpy() for t in tensors)


def csc_batch(M: torch.Tensor, upper: bool = False) -> list[sp.csc_matrix]:
    """Per-sample ``scipy.sparse`` CSC matrices of ``M [B, r, c]`` (``upper``: its upper triangle).

    One batched ``torch.nonzero`` over the transposed batch yields every sample's entries already
    in CSC order; this is about twice as fast as ``csc_matrix(dense)`` sample by sample, and each
    sample keeps its own sparsity pattern (no explicit zeros).
    """
    T = M.detach().to("cpu", torch.float64).transpose(1, 2)
    if upper:
        T = T.tril()  # the transpose's lower triangle is M's upper triangle
    B, c, r = T.shape
    bi, ci, ri = torch.nonzero(T).unbind(1)
    data = T[bi, ci, ri].numpy()
    counts = torch.bincount(bi * c + ci, minlength=B * c).view(B, c)
    indptr = torch.zeros(B, c + 1, dtype=torch.int64)
    torch.cumsum(counts, 1, out=indptr[:, 1:])
    starts = [0, *indptr[:, -1].cumsum(0).tolist()]
    rows, indptr_np = ri.to(torch.int32).numpy(), indptr.to(torch.int32).numpy()
    return [
        sp.csc_matrix((data[starts[i] : starts[i + 1]], rows[starts[i] : starts[i + 1]], indptr_np[i]),
                      shape=(r, c))
        for i in range(B)
    ]
