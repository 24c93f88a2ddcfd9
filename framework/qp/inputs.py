"""Whole-call checks of QP data, in one place: dimensions, batch sizes, shapes and dtypes.

:func:`prepare_dense` is what :func:`swarmcast.qp.solve` and every backend's ``solve_dense`` run
first: it broadcasts the qpth-style arguments to one batch (:func:`broadcast_dense`) and checks them
(:func:`check_dense`); :func:`check_soft` does the same for a :class:`SoftQP`. Each raises one
``ValueError`` naming the first bad argument. Per-sample problems (NaN, non-convex ``Q``) are not
whole-call errors; :mod:`swarmcast.qp.validation` turns them into statuses.

Example:
    >>> import torch
    >>> from swarmcast.qp.inputs import prepare_dense
    >>> Q, q, G, h, A, b = prepare_dense(torch.eye(2), torch.zeros(3, 2), torch.eye(2), torch.ones(2), None, None)
    >>> tuple(Q.shape), tuple(A.shape)
    ((3, 2, 2), (3, 0, 2))
    >>> prepare_dense(torch.eye(2), torch.zeros(3, 2), torch.eye(3), torch.ones(3), None, None)
    Traceback (most recent call last):
    ...
    ValueError: QP argument G has shape (3, 3, 3), expected (3, 3, 2) (batch 3, 2 variables); see ...
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch

from swarmcast.qp.structured import SoftQP

DenseQP = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


def prepare_dense(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
) -> DenseQP:
    """Broadcast to one batch and check shapes and dtypes (idempotent); empty ``A``/``b`` if ``None``.

    Shapes in: ``Q [B,n,n] | [n,n]``, ``q [B,n] | [n]``, ``G [B,m,n] | [m,n]``, ``h [B,m] | [m]``,
    ``A [B,p,n] | [p,n] | None``, ``b [B,p] | [p] | None``; out: every argument batched.
    """
    dense = broadcast_dense(Q, q, G, h, A, b)
    check_dense(*dense)
    return dense


def broadcast_dense(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
) -> DenseQP:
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

    Qb, qb, Gb, hb, Ab, bb = (lift(t, nd) for t, nd in args.values())
    return Qb, qb, Gb, hb, Ab, bb


def check_dense(
    Q: torch.Tensor, q: torch.Tensor, G: torch.Tensor, h: torch.Tensor, A: torch.Tensor, b: torch.Tensor
) -> None:
    """Batched arguments of matching shapes (``ValueError`` naming the first that is not) and dtypes."""
    B, n = q.shape
    expected = {"Q": (Q, (B, n, n)), "G": (G, (B, G.shape[1], n)), "h": (h, (B, G.shape[1])),
                "A": (A, (B, A.shape[1], n)), "b": (b, (B, A.shape[1]))}
    for name, (t, shape) in expected.items():
        if tuple(t.shape) != shape:
            raise ValueError(f"QP argument {name} has shape {tuple(t.shape)}, expected {shape} "
                             f"(batch {B}, {n} variables); see swarmcast.qp.solve's docstring")
    check_dtypes({"q": q, "Q": Q, "G": G, "h": h, "A": A, "b": b}, what="QP argument")


def check_soft(qp: SoftQP) -> None:
    """Every :class:`SoftQP` field batched, of the documented shape and floating point.

    The fields may differ in dtype: the structured solve computes in float64 and returns each
    field's gradient in its own dtype. (The dense path asks for one dtype: :func:`check_dense`.)
    The sizes are read from ``q [B,n]``, ``h [B,mh]``, ``g [B,ms]`` and ``b [B,p]``; the first field
    that does not match raises ``ValueError`` naming it.
    """
    for name, nd in (("q", 2), ("h", 2), ("g", 2), ("b", 2)):
        t = getattr(qp, name)
        if t.dim() != nd:
            raise ValueError(f"SoftQP field {name} has shape {tuple(t.shape)}: expected {nd} dimensions "
                             "(batch first); see swarmcast.qp.structured.SoftQP")
    (B, n), mh, ms, p = qp.q.shape, qp.h.shape[-1], qp.g.shape[-1], qp.b.shape[-1]
    expected = {"Q": (B, n, n), "q": (B, n), "G": (B, mh, n), "h": (B, mh), "F": (B, ms, n), "g": (B, ms),
                "slack_linear": (B, ms), "slack_quadratic": (B, ms), "A": (B, p, n), "b": (B, p)}
    for name, shape in expected.items():
        actual = tuple(getattr(qp, name).shape)
        if actual != shape:
            raise ValueError(f"SoftQP field {name} has shape {actual}, expected {shape} (batch {B}, {n} plan "
                             f"variables, {mh} hard rows, {ms} soft rows, {p} equalities); "
                             "see swarmcast.qp.structured.SoftQP")
    check_dtypes({f.name: getattr(qp, f.name) for f in dataclasses.fields(SoftQP)}, what="SoftQP field",
                 same=False)


def check_dtypes(tensors: Mapping[str, torch.Tensor], what: str, same: bool = True) -> None:
    """Every tensor floating point and, if ``same``, of the first one's dtype (``ValueError`` naming the
    first that is not)."""
    first, reference = next(iter(tensors.items()))
    for name, t in tensors.items():
        if not t.is_floating_point():
            raise ValueError(f"{what} {name} has dtype {t.dtype}: QP data must be floating point (float64 "
                             "recommended; convert with .double())")
        if same and t.dtype != reference.dtype:
            raise ValueError(f"{what} {name} has dtype {t.dtype} but {first} has {reference.dtype}; give every "
                             "argument the same floating dtype (e.g. .double() on all of them)")
