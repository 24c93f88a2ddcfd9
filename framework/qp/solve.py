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

A batch that runs out of memory (CUDA's ``OutOfMemoryError``, the CPU allocator's "can't allocate
memory") is solved in halves, recursively, and the halves' solutions concatenated: the same
answers as one call, in more calls. A batch of one that does not fit raises the original error.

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

import dataclasses
import importlib
import logging
from collections.abc import Callable
from typing import Literal, get_args

import torch

from swarmcast.qp.solution import QPSolution
from swarmcast.qp.structured import SoftQP

_log = logging.getLogger(__name__)
Backend = Literal["piqp", "clarabel", "qpth", "condensed"]
BACKENDS: tuple[str, ...] = get_args(Backend)
_MODULES = {
    "piqp": "swarmcast.qp.piqp_backend",
    "clarabel": "swarmcast.qp.clarabel_backend",
    "qpth": "swarmcast.qp.qpth_backend",
    "condensed": "swarmcast.qp.condensed.solver",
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
    """Give every argument the batch dimension (expanded views, no copies); empty A/b if None.

    An argument with one dimension fewer than its batched form (``Q [n,n]``, ``q [n]``, ...) is
    shared across the batch, and so is a batched argument of batch size 1. Any other number of
    dimensions, or two different batch sizes, raises ``ValueError`` naming the argument.
    """
    if A is None or b is None:
        A, b = q.new_zeros(0, q.shape[-1]), q.new_zeros(0)
    args = {"Q": (Q, 3), "q": (q, 2), "G": (G, 3), "h": (h, 2), "A": (A, 3), "b": (b, 2)}
    batch, batch_of = 1, "q"
    for name, (t, nd) in args.items():
        if t.dim() not in (nd - 1, nd):
            raise ValueError(f"QP argument {name} has shape {tuple(t.shape)}: expected {nd} dimensions "
                             f"(batched) or {nd - 1} (shared across the batch)")
        if t.dim() == nd and t.shape[0] != 1:
            if batch != 1 and t.shape[0] != batch:
                raise ValueError(f"QP argument {name} has batch size {t.shape[0]} but {batch_of} has {batch}")
            batch, batch_of = int(t.shape[0]), name

    def lift(t: torch.Tensor, nd: int) -> torch.Tensor:
        core = t.shape[1:] if t.dim() == nd else t.shape
        return t.expand(batch, *core) if t.dim() == nd else t.unsqueeze(0).expand(batch, *core)

    return tuple(lift(t, nd) for t, nd in args.values())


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

    Invalid arguments for the whole call (wrong shapes, an integer dtype or two different dtypes, unknown
    backend) raise ``ValueError`` naming the argument; a bad *sample* (NaN, infeasible, non-convex or
    non-symmetric ``Q``) becomes its :class:`QPStatus` on every backend. A batch of size 0 returns an
    empty :class:`QPSolution` (every field with batch dimension 0) without calling the backend.
    """
    module = _backend_module(backend)
    Q, q, G, h, A, b = broadcast_dense(Q, q, G, h, A, b)
    _check_dense_shapes(Q, q, G, h, A, b)
    _check_dtypes(Q, q, G, h, A, b)
    if q.shape[0] == 0:
        return empty_solution(q, G, A)
    return split_when_out_of_memory(lambda *t: module.solve_dense(*t, **options), Q, q, G, h, A, b)


def empty_solution(q: torch.Tensor, G: torch.Tensor, A: torch.Tensor) -> QPSolution:
    """The solution of a batch of 0 QPs: every field with batch dimension 0 (``x [0, n]`` …)."""
    f64 = dict(dtype=torch.float64, device=q.device)
    none = torch.zeros(0, dtype=torch.int64, device=q.device)
    return QPSolution(x=q.new_zeros(0, q.shape[-1]), status=none, iterations=none.clone(),
                      primal_residual=torch.zeros(0, **f64), dual_residual=torch.zeros(0, **f64),
                      objective=torch.zeros(0, **f64), ineq_dual=q.new_zeros(0, G.shape[-2]),
                      eq_dual=q.new_zeros(0, A.shape[-2]), message=[])


def solve_soft(qp: SoftQP, backend: Backend = "piqp", **options: object) -> QPSolution:
    """Solve a structured :class:`SoftQP`; ``x`` is ``z = [w; s]`` as in :meth:`SoftQP.to_dense`."""
    module = _backend_module(backend)
    fields = [f.name for f in dataclasses.fields(SoftQP)]
    if hasattr(module, "solve_structured"):
        return split_when_out_of_memory(
            lambda *t: module.solve_structured(SoftQP(**dict(zip(fields, t, strict=True))), **options),
            *(getattr(qp, name) for name in fields))
    return split_when_out_of_memory(lambda *t: module.solve_dense(*t, **options), *qp.to_dense())


def is_out_of_memory(error: BaseException) -> bool:
    """Whether ``error`` is an allocation failure (CUDA or the CPU allocator).

    >>> is_out_of_memory(torch.OutOfMemoryError("CUDA out of memory")), is_out_of_memory(RuntimeError("shape"))
    (True, False)
    """
    return isinstance(error, torch.OutOfMemoryError) or (
        isinstance(error, RuntimeError) and ("can't allocate memory" in str(error) or "out of memory" in str(error)))


def split_when_out_of_memory(call: Callable[..., QPSolution], *batched: torch.Tensor | None) -> QPSolution:
    """``call(*batched)``; if it runs out of memory, the same on each half of the batch (recursively),
    concatenated. Every tensor of ``batched`` has the batch first (``None`` passes through)."""
    try:
        return call(*batched)
    except RuntimeError as error:
        size = next(t.shape[0] for t in batched if t is not None)
        if not is_out_of_memory(error) or size < 2:
            raise
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
    half = size // 2
    _log.info("a batch of %d QPs ran out of memory; solving it as %d + %d", size, half, size - half)
    first = split_when_out_of_memory(call, *(None if t is None else t[:half] for t in batched))
    second = split_when_out_of_memory(call, *(None if t is None else t[half:] for t in batched))
    return concatenate_solutions(first, second)


def concatenate_solutions(first: QPSolution, second: QPSolution) -> QPSolution:
    """Two solutions of consecutive parts of one batch as the solution of the whole batch."""
    joined = {}
    for field in dataclasses.fields(QPSolution):
        a, b = getattr(first, field.name), getattr(second, field.name)
        if isinstance(a, torch.Tensor):
            joined[field.name] = torch.cat([a, b])
        elif isinstance(a, list):
            joined[field.name] = a + b
        else:
            joined[field.name] = a
    return QPSolution(**joined)


def _check_dense_shapes(Q, q, G, h, A, b) -> None:
    B, n = q.shape
    expected = {"Q": (Q, (B, n, n)), "G": (G, (B, G.shape[1], n)), "h": (h, (B, G.shape[1])),
                "A": (A, (B, A.shape[1], n)), "b": (b, (B, A.shape[1]))}
    for name, (t, shape) in expected.items():
        if tuple(t.shape) != shape:
            raise ValueError(f"QP argument {name} has shape {tuple(t.shape)}, expected {shape} "
                             f"(batch {B}, {n} variables); see swarmcast.qp.solve's docstring")


def _check_dtypes(Q, q, G, h, A, b) -> None:
    """Every argument floating point and of ``q``'s dtype (``ValueError`` naming the first that is not)."""
    for name, t in {"q": q, "Q": Q, "G": G, "h": h, "A": A, "b": b}.items():
        if not t.is_floating_point():
            raise ValueError(f"QP argument {name} has dtype {t.dtype}: QP data must be floating point (float64 "
                             "recommended; convert with .double())")
        if t.dtype != q.dtype:
            raise ValueError(f"QP argument {name} has dtype {t.dtype} but q has {q.dtype}; give every argument "
                             "the same floating dtype (e.g. .double() on all of them)")
