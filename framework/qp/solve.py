"""One entry point for every QP backend: ``solve`` (qpth's dense convention) and ``solve_soft``.

Backends (``Backend``): ``piqp`` (sparse interior point, CPU), ``clarabel`` (robust interior point,
CPU), ``qpth`` (batched dense PDIPM with KKT backward, CPU/GPU; always run with tuned settings) and
``condensed`` (ours: slacks eliminated in closed form, batched torch, differentiable). Each backend
module exposes ``solve_dense(Q, q, G, h, A, b, **options) -> QPSolution``; ``condensed`` also
exposes ``solve_structured(SoftQP, **options)``. Modules are imported lazily so that importing
``swarmcast.qp`` stays cheap.

Shapes (qpth convention; an argument without the batch dim is shared across the batch):
``Q [B,n,n] | [n,n]``, ``q [B,n] | [n]``, ``G [B,m,n] | [m,n]``, ``h [B,m] | [m]``,
``A [B,p,n] | [p,n] | None``, ``b [B,p] | [p] | None``.

Example:
    >>> import torch
    >>> from swarmcast.qp import solve
    >>> Q = torch.eye(2, dtype=torch.float64); q = -torch.ones(1, 2, dtype=torch.float64)
    >>> G = torch.eye(2, dtype=torch.float64); h = 0.5 * torch.ones(2, dtype=torch.float64)
    >>> sol = solve(Q, q, G, h, backend="clarabel")
    >>> [round(v, 6) for v in sol.x[0].tolist()]
    [0.5, 0.5]
"""

from __future__ import annotations

import importlib
from typing import Literal, get_args

import torch

from swarmcast.qp.solution import QPSolution
from swarmcast.qp.structured import SoftQP

Backend = Literal["piqp", "clarabel", "qpth", "condensed"]
BACKENDS: tuple[str, ...] = get_args(Backend)
_MODULES = {
    "piqp": "swarmcast.qp.piqp_backend",
    "clarabel": "swarmcast.qp.clarabel_backend",
    "qpth": "swarmcast.qp.qpth_backend",
    "condensed": "swarmcast.qp.condensed",
}


def _backend_module(backend: str):
    if backend not in _MODULES:
        raise ValueError(f"unknown QP backend {backend!r}; choose one of {list(BACKENDS)}")
    return importlib.import_module(_MODULES[backend])


def broadcast_dense(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
) -> tuple[torch.Tensor, ...]:
    """Give every argument the batch dimension (expanded views, no copies); empty A/b if None."""
    batch = max(t.shape[0] for t, nd in ((Q, 3), (q, 2), (G, 3), (h, 2), (A, 3), (b, 2))
                if t is not None and t.dim() == nd) if any(
        t is not None and t.dim() == nd for t, nd in ((Q, 3), (q, 2), (G, 3), (h, 2), (A, 3), (b, 2))
    ) else 1
    n = q.shape[-1]

    def lift(t: torch.Tensor, nd: int) -> torch.Tensor:
        return t.expand(batch, *t.shape[-(nd - 1):]) if t.dim() == nd else t.unsqueeze(0).expand(
            batch, *t.shape)

    if A is None or b is None:
        A = q.new_zeros(0, n)
        b = q.new_zeros(0)
    return lift(Q, 3), lift(q, 2), lift(G, 3), lift(h, 2), lift(A, 3), lift(b, 2)


def solve(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None = None,
    b: torch.Tensor | None = None,
    backend: Backend = "piqp",
    **options: object,
) -> QPSolution:
    """Solve ``min ½xᵀQx + qᵀx s.t. Gx ≤ h, Ax = b`` for a batch; never raises on a bad sample.

    Invalid arguments for the whole call (wrong shapes, unknown backend) raise ``ValueError``;
    a bad *sample* (NaN, infeasible, non-convex) becomes its :class:`QPStatus`.
    """
    Q, q, G, h, A, b = broadcast_dense(Q, q, G, h, A, b)
    _check_dense_shapes(Q, q, G, h, A, b)
    return _backend_module(backend).solve_dense(Q, q, G, h, A, b, **options)


def solve_soft(qp: SoftQP, backend: Backend = "piqp", **options: object) -> QPSolution:
    """Solve a structured :class:`SoftQP`; ``x`` is ``z = [w; s]`` as in :meth:`SoftQP.to_dense`."""
    module = _backend_module(backend)
    if hasattr(module, "solve_structured"):
        return module.solve_structured(qp, **options)
    return module.solve_dense(*qp.to_dense(), **options)


def _check_dense_shapes(Q, q, G, h, A, b) -> None:
    B, n = q.shape
    expected = {"Q": (Q, (B, n, n)), "G": (G, (B, G.shape[1], n)), "h": (h, (B, G.shape[1])),
                "A": (A, (B, A.shape[1], n)), "b": (b, (B, A.shape[1]))}
    for name, (t, shape) in expected.items():
        if tuple(t.shape) != shape:
            raise ValueError(f"QP argument {name} has shape {tuple(t.shape)}, expected {shape} "
                             f"(batch {B}, {n} variables); see swarmcast.qp.solve's docstring")
