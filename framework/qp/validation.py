"""Per-sample validation of batched dense QP data: which samples a backend can solve, and why not.

:func:`validate` flags the samples that cannot be solved (NaN/inf, non-symmetric or non-convex
``Q``); :func:`initial_status` seeds a backend's status with ``INVALID_INPUT`` for them. Whole-call
errors (shapes, dtypes) are :mod:`swarmcast.qp.inputs`'s job, and assembling the result is
:mod:`swarmcast.qp.results`'s.

Example:
    >>> import torch
    >>> from swarmcast.qp.inputs import prepare_dense
    >>> from swarmcast.qp.validation import validate
    >>> Q = torch.tensor([[1.0, 0.0], [0.0, -1.0]], dtype=torch.float64)  # not convex
    >>> q = torch.zeros(2, 2, dtype=torch.float64); G = torch.eye(2, dtype=torch.float64)
    >>> Q, q, G, h, A, b = prepare_dense(Q, q, G, torch.ones(2, dtype=torch.float64), None, None)
    >>> checked = validate(Q, q, G, h, A, b)
    >>> checked.valid.tolist(), checked.reasons[0]
    ([False, False], 'Q is not positive semidefinite (min eigenvalue -1)')
"""

from __future__ import annotations

import dataclasses

import torch

from swarmcast.qp.solution import QPStatus

#: Relative tolerance of the symmetry and positive-semidefiniteness checks on ``Q``.
PSD_TOL = 1e-9


@dataclasses.dataclass
class Validation:
    """Outcome of :func:`validate`, all ``[B]``: ``valid`` (solvable), ``definite`` (``Q`` has a
    Cholesky factor, which qpth needs), and a reason per invalid sample index."""

    valid: torch.Tensor
    definite: torch.Tensor
    reasons: dict[int, str]


def validate(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor,
    b: torch.Tensor,
    tol: float = PSD_TOL,
) -> Validation:
    """Check each sample: finite data, symmetric ``Q`` and ``λ_min(Q) ≥ -tol·scale``.

    ``scale`` is ``max|Qᵢᵢ|`` (which bounds every ``|Qᵢⱼ|`` of a PSD matrix). Built to cost little
    next to a solve: finiteness is tested on per-sample sums (an overflowing sum counts as inf),
    symmetry on ``max(Q - Qᵀ)`` (antisymmetric, so its max is its max modulus), and definiteness by
    one batched Cholesky of ``Q`` (lower triangle); only the samples where that fails pay for an
    eigenvalue decomposition of the symmetric part. Runs without gradient tracking.
    """
    with torch.no_grad():
        B, n = q.shape
        finite = torch.ones(B, dtype=torch.bool, device=q.device)
        for t in (Q, q, G, h, A, b):
            if t.numel() > 0:
                finite &= torch.isfinite(t.reshape(B, -1).sum(-1))
        Qf = Q if bool(finite.all()) else torch.where(
            finite[:, None, None], Q, torch.eye(n, dtype=Q.dtype, device=Q.device))
        if n == 0:
            ones = torch.ones(B, dtype=torch.bool, device=q.device)
            return Validation(valid=finite, definite=ones, reasons=_reasons(finite, ones, ones, None, None))
        scale = torch.diagonal(Qf, dim1=-2, dim2=-1).abs().amax(-1).clamp_min(torch.finfo(Q.dtype).tiny)
        asym = (Qf - Qf.transpose(-1, -2)).reshape(B, -1).amax(-1)
        symmetric = asym <= tol * scale
        _, info = torch.linalg.cholesky_ex(Qf)
        definite = (info == 0) & finite & symmetric
        psd = definite.clone()
        min_eig = torch.full((B,), float("inf"), dtype=Q.dtype, device=Q.device)
        suspect = finite & symmetric & ~definite
        if bool(suspect.any()):
            Qs = Qf[suspect]
            min_eig[suspect] = torch.linalg.eigvalsh(0.5 * (Qs + Qs.transpose(-1, -2)))[:, 0]
            psd |= suspect & (min_eig >= -tol * scale)
        return Validation(valid=finite & symmetric & psd, definite=definite,
                          reasons=_reasons(finite, symmetric, psd, asym, min_eig))


def _reasons(
    finite: torch.Tensor,
    symmetric: torch.Tensor,
    psd: torch.Tensor,
    asym: torch.Tensor | None,
    min_eig: torch.Tensor | None,
) -> dict[int, str]:
    reasons: dict[int, str] = {}
    for i in torch.nonzero(~(finite & symmetric & psd)).flatten().tolist():
        if not finite[i]:
            reasons[i] = "NaN, inf or overflowing values in the data"
        elif not symmetric[i] and asym is not None:
            reasons[i] = f"Q is not symmetric (max |Q - Qᵀ| {float(asym[i]):.3g})"
        elif min_eig is not None:
            reasons[i] = f"Q is not positive semidefinite (min eigenvalue {float(min_eig[i]):.3g})"
    return reasons


def initial_status(validation: Validation) -> torch.Tensor:
    """``[B]`` int64 status: ``INVALID_INPUT`` where validation failed, ``NUMERICAL`` elsewhere."""
    return torch.where(
        validation.valid,
        torch.full_like(validation.valid, int(QPStatus.NUMERICAL), dtype=torch.int64),
        torch.full_like(validation.valid, int(QPStatus.INVALID_INPUT), dtype=torch.int64),
    )
