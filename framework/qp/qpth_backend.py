"""qpth backend: batched dense primal-dual interior point with a KKT backward (differentiable).

``solve_dense`` runs ``qpth.qp.QPFunction`` on the whole batch at once, always with tuned
settings (qpth's defaults, ``eps=1e-12, notImprovedLim=3, maxIter=20``, stop after a few
iterations on DMPC-like problems and return the starting point with only a printed warning). Around
the call it

- validates each sample (:func:`swarmcast.qp.validation.validate`) and also requires a positive
  *definite* ``Q`` (qpth factorises it); a sample that fails runs as a trivial stand-in problem so
  that the rest of the batch is unaffected;
- row-normalises ``G`` and ``h`` (raw row norms of 1–49 made qpth stop early with violations up
  to 50); the norms are treated as constants, which is exact because each row's solution is
  invariant to its positive scaling, so gradients stay correct;
- passes a dummy row ``0·x ≤ 1`` when there are no inequalities and an empty tensor when there
  are no equalities, which is what qpth accepts;
- checks the residuals itself, since qpth returns no status: a sample whose primal residual
  exceeds ``residual_tol·(1 + max(|h|, |b|))`` or whose iterate is not finite is ``NUMERICAL``
  (its ``x`` zeros);
- retries sample by sample if the batched call raises (a singular factorisation in one sample,
  e.g. rank-deficient ``A``, otherwise fails the whole batch).

``x`` keeps the autograd graph: gradients flow to ``Q, q, G, h, A, b`` through qpth's backward
(every argument arrives batched, so qpth returns per-sample gradients, and autograd sums them over
an expanded, shared argument). qpth returns no duals and no iteration count: ``ineq_dual`` and
``eq_dual`` are ``None``, ``dual_residual`` is NaN and ``iterations`` is ``-1``.

Threads: this backend leaves torch's thread count alone. With torch 2.13 (CPU build, MKL), any
call of ``torch.set_num_threads(k)`` with ``k > 1`` (even to the current value) makes the next
*batched* ``torch.linalg.lu_factor``/``solve`` print "oneMKL ERROR: Parameter 6 was incorrect on
entry to DLASWP" and hang; qpth factorises with exactly those calls. To run single-threaded, set
``OMP_NUM_THREADS=1`` before starting Python, or call ``torch.set_num_threads(1)`` and never raise
it again in that process.

Example:
    >>> import torch
    >>> from swarmcast.qp.qpth_backend import solve_dense
    >>> eye = torch.eye(2, dtype=torch.float64).expand(1, 2, 2)
    >>> Q, q, G, h = eye, -torch.ones(1, 2, dtype=torch.float64), eye, torch.full((1, 2), 0.5).double()
    >>> sol = solve_dense(Q, q, G, h, None, None)
    >>> [round(v, 6) for v in sol.x[0].tolist()], int(sol.status[0])
    ([0.5, 0.5], 0)
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from qpth.qp import QPFunction

from swarmcast.qp.backend import Capabilities
from swarmcast.qp.inputs import prepare_dense
from swarmcast.qp.results import finalize
from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.validation import initial_status, validate

CAPABILITIES = Capabilities(name="qpth", differentiable=True, devices=("cpu", "cuda"), batched=True,
                            structured=False, duals=False, iterations=False, output_dtype="input")


def solve_dense(
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor | None,
    b: torch.Tensor | None,
    *,
    eps: float = 1e-8,
    not_improved_lim: int = 30,
    max_iter: int = 30,
    residual_tol: float = 1e-6,
) -> QPSolution:
    """Solve a batch of dense QPs with qpth in one batched call (shapes as in :mod:`swarmcast.qp.solve`).

    ``eps``, ``not_improved_lim`` and ``max_iter`` are qpth's ``eps``, ``notImprovedLim`` and
    ``maxIter`` (the whole batch stops on its worst member; running far past convergence turns
    iterates NaN, so keep ``max_iter`` near 30).
    """
    Q, q, G, h, A, b = prepare_dense(Q, q, G, h, A, b)
    checked = validate(Q, q, G, h, A, b)
    status = initial_status(checked)
    details = dict(checked.reasons)
    B, n = q.shape
    dt = torch.float64
    Qd, qd, Gd, hd, Ad, bd = (t.to(dt) for t in (Q, q, G, h, A, b))

    with torch.no_grad():
        for i in torch.nonzero(checked.valid & ~checked.definite).flatten().tolist():
            details[i] = "Q is singular; qpth needs a positive definite Q"
        run = checked.valid & checked.definite
        status[run] = int(QPStatus.SOLVED)  # provisional: finalize checks the residuals

        norms = Gd.detach().norm(dim=-1)
        norms = torch.where(norms > 0, norms, torch.ones_like(norms))

    # Samples that must not run become min ½|x|² s.t. 0·x ≤ 1, [I 0]x = 0 (solution 0).
    keep3, keep2 = run[:, None, None], run[:, None]
    Qr = torch.where(keep3, Qd, torch.eye(n, dtype=dt, device=Q.device))
    qr = torch.where(keep2, qd, torch.zeros_like(qd))
    Gr = torch.where(keep3, Gd / norms.unsqueeze(-1), torch.zeros_like(Gd))
    hr = torch.where(keep2, hd / norms, torch.ones_like(hd))
    Ar = torch.where(keep3, Ad, torch.eye(Ad.shape[1], n, dtype=dt, device=Q.device))
    br = torch.where(keep2, bd, torch.zeros_like(bd))
    if Gr.shape[1] == 0:
        Gr, hr = Qr.new_zeros(B, 1, n), Qr.new_ones(B, 1)

    qp = QPFunction(eps=eps, verbose=-1, notImprovedLim=not_improved_lim, maxIter=max_iter, check_Q_spd=False)
    try:
        x = _call(qp, Qr, qr, Gr, hr, Ar, br)
    except RuntimeError:
        rows = []
        for i in range(B):
            try:
                rows.append(_call(qp, *(t[i : i + 1] for t in (Qr, qr, Gr, hr, Ar, br))))
            except RuntimeError as err:
                rows.append(qr.new_zeros(1, n))
                status[i] = int(QPStatus.NUMERICAL)
                details[i] = f"qpth raised: {str(err).strip().splitlines()[0][:100]}"
        x = torch.cat(rows)

    sol = finalize(
        Qd, qd, Gd, hd, Ad, bd,
        x=x, ineq_dual=None, eq_dual=None, status=status,
        iterations=torch.full((B,), -1, dtype=torch.int64, device=q.device), details=details,
        residual_tol=residual_tol, solver="qpth",
    )
    sol.x = sol.x.to(q.dtype)
    return sol


def _call(
    qp: Callable[..., torch.Tensor | None],
    Q: torch.Tensor,
    q: torch.Tensor,
    G: torch.Tensor,
    h: torch.Tensor,
    A: torch.Tensor,
    b: torch.Tensor,
) -> torch.Tensor:
    """One qpth call (``verbose=-1`` silences its only print, the "inaccurate solution" warning)."""
    if A.shape[1] == 0:
        A, b = Q.new_empty(0), Q.new_empty(0)  # qpth's spelling of "no equalities"
    x = qp(Q, q, G, h, A, b)
    if x is None:  # qpth returns its (empty) best iterate when the first factorisation fails
        raise RuntimeError("qpth failed in its first iteration")
    return x

