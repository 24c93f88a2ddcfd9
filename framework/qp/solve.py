"""One entry point for every QP backend: ``solve`` (qpth's dense convention) and ``solve_soft``.

Backends (``Backend``): ``piqp`` (sparse interior point, CPU), ``clarabel`` (robust interior point,
CPU), ``qpth`` (batched dense PDIPM with KKT backward, CPU/GPU; always run with tuned settings) and
``condensed`` (ours: slacks eliminated in closed form, batched torch, differentiable). Each is a
module that conforms to :class:`~swarmcast.qp.backend.QPBackend`: its declared ``CAPABILITIES``
and ``solve_dense(Q, q, G, h, A, b, **options) -> QPSolution``; a ``structured`` one (``condensed``)
also has ``solve_structured(SoftQP, **options)``. :data:`REGISTRY` imports a module on first use so
that importing ``swarmcast.qp`` stays cheap. Shapes and dtypes are checked in
:mod:`swarmcast.qp.inputs`.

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
import logging
from collections.abc import Callable, Mapping
from typing import Literal, cast, get_args

import torch

from swarmcast.qp.backend import LazyBackend, QPBackend, StructuredQPBackend
from swarmcast.qp.inputs import check_soft, prepare_dense
from swarmcast.qp.solution import QPSolution
from swarmcast.qp.structured import SoftQP

_log = logging.getLogger(__name__)
Backend = Literal["piqp", "clarabel", "qpth", "condensed"]
BACKENDS: tuple[str, ...] = get_args(Backend)
#: Every backend by name; each conforms to :class:`~swarmcast.qp.backend.QPBackend` and imports its
#: module on first use.
REGISTRY: Mapping[str, LazyBackend] = {
    "piqp": LazyBackend("swarmcast.qp.piqp_backend"),
    "clarabel": LazyBackend("swarmcast.qp.clarabel_backend"),
    "qpth": LazyBackend("swarmcast.qp.qpth_backend"),
    "condensed": LazyBackend("swarmcast.qp.condensed.solver"),
}


def get_backend(backend: str) -> QPBackend:
    """The backend module registered as ``backend`` (``ValueError`` listing the names if there is none).

    >>> get_backend("clarabel").CAPABILITIES.differentiable
    False
    """
    if backend not in REGISTRY:
        raise ValueError(f"unknown QP backend {backend!r}; choose one of {list(BACKENDS)}")
    return REGISTRY[backend].load()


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
    module = get_backend(backend)
    Q, q, G, h, A, b = prepare_dense(Q, q, G, h, A, b)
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
    """Solve a structured :class:`SoftQP`; ``x`` is ``z = [w; s]`` as in :meth:`SoftQP.to_dense`.

    A backend that declares ``structured`` gets the :class:`SoftQP` itself, any other its dense form.
    Shapes and dtypes are checked first (:func:`swarmcast.qp.inputs.check_soft`).
    """
    module = get_backend(backend)
    check_soft(qp)
    fields = [f.name for f in dataclasses.fields(SoftQP)]
    if module.CAPABILITIES.structured:
        structured = cast(StructuredQPBackend, module)
        return split_when_out_of_memory(
            lambda *t: structured.solve_structured(SoftQP(**dict(zip(fields, t, strict=True))), **options),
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

