"""Condensed QP backend: a batched Mehrotra interior point that eliminates every slack in closed form.

Job: solve a batch of :class:`~swarmcast.qp.structured.SoftQP` problems (the DMPC QP: 54 plan variables
``w``, 130 soft rows each with its own slack ``s_r``, 96 hard rows, 27 equalities) fast, accurately and
differentiably, in float64 torch. Per sample and iteration the work is one ``k × k`` Cholesky
(``k = n - p``, 27 in the DMPC QP), reused by the predictor and the corrector, instead of a dense
184-variable KKT system:

- equalities are eliminated once with an orthonormal null-space basis, ``w = w_p + N y``;
- rows are normalised and each slack's Newton block is 1-D and eliminated analytically, so the
  Newton matrix is ``H = NᵀQN + G'ᵀD_hG' + F'ᵀD_sF'`` (see :mod:`swarmcast.qp.condensed.system`);
- all samples iterate together with per-sample masks and finished samples freeze; the only host
  synchronisation is a check every ``check_every`` iterations, which ends the batch when every sample
  is done and otherwise compacts the batch to the samples still running;
- the batch is solved in cache-sized chunks; within a chunk no value of one sample affects another;
- at merit ``polish_at`` each sample's iterate is polished on its active set (an exact equality-QP
  solve with refinement and primal–dual active-set corrections, validated per sample), which removes
  the ``√μ`` error that nearly degenerate rows leave; rejected samples resume the interior point;
- failures become per-sample :class:`~swarmcast.qp.solution.QPStatus` values, never exceptions, and
  every ``SOLVED`` answer passes an exact residual check at the returned point;
- gradients come from implicit differentiation of the KKT conditions at the solution
  (``torch.autograd.Function``; the active-set KKT system of a polished solution), zero for samples
  that did not solve.

``solve_dense`` takes a qpth-style dense QP, recovers its slack structure
(:func:`~swarmcast.qp.condensed.detect.from_dense`) and treats every row as hard when there is none.

Example:
    >>> import torch
    >>> from swarmcast.qp.condensed.solver import solve_structured
    >>> from swarmcast.qp.structured import SoftQP
    >>> sol = solve_structured(SoftQP.random(batch=2, n=6, mh=4, ms=5, p=2, seed=0))
    >>> sol.status.tolist()
    [0, 0]
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import torch

from swarmcast.qp.condensed.adjoint import dense_gradients, kkt_adjoint, structured_gradients
from swarmcast.qp.condensed.detect import DenseStructure, detect_structure, from_dense
from swarmcast.qp.condensed.reduction import reduce_softqp
from swarmcast.qp.condensed.system import (
    ReducedSystem,
    amax,
    batched_mv,
    batched_rmv,
    eliminate,
    kkt_residuals,
    polish,
    where_rows,
)
from swarmcast.qp.residuals import dual_residual, objective, primal_residual
from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.structured import SoftQP

__all__ = ["CondensedOptions", "from_dense", "solve_dense", "solve_structured"]

Tensor = torch.Tensor
_F64 = torch.float64


@dataclasses.dataclass(frozen=True)
class CondensedOptions:
    """Solver settings (the keyword options of :func:`solve_structured` and :func:`solve_dense`).

    - ``tol``: a sample is solved when its scaled primal and dual residuals and relative gap are
      below ``tol`` (residuals over ``1 + ‖h‖∞`` and ``1 + max(‖q‖∞, ‖c₁‖∞)`` of the scaled problem).
    - ``max_iter``: fixed iteration budget; samples still running then get ``MAX_ITER``.
    - ``check_every``: every so many iterations stop the whole batch if every sample is done (one
      host synchronisation); 0 always runs ``max_iter`` iterations.
    - ``step_fraction``: fraction of the step to the boundary of the positive orthant.
    - ``compact_fraction``: at a check, continue on the running samples only once they are at most
      this fraction of the current batch (gathers their data; 0 never compacts).
    - ``stall_window``: a sample whose merit (once below 1e-6) has not improved for this many
      iterations stops; rounding then dominates and its best iterate goes to the polish.
    - ``polish``: finish with an exact solve on the active set (accepted per sample if it validates).
    - ``polish_at``: merit at which the interior point stops to polish; samples whose polish is
      rejected resume the interior point down to ``tol`` and are polished again.
    - ``chunk_size``: solve the batch in chunks of this many samples (0: all at once; ``None``:
      96 per torch thread, which keeps one chunk's rows and vectors in cache).
    - ``regularisation``: added to the Newton matrix diagonal (does not move the solution).
    - ``infeasible_tol``: tolerance of the Farkas certificate for infeasible hard rows.
    - ``rank_tol``: relative pivot below which the equalities count as rank-deficient.
    - ``backward_damping``: ``δ`` in ``D = λ / (t + δ)`` of the backward's complementarity block.
    """

    tol: float = 1e-9
    max_iter: int = 40
    check_every: int = 5
    step_fraction: float = 0.99
    stall_window: int = 5
    compact_fraction: float = 0.7
    polish: bool = True
    polish_at: float = 1e-7
    chunk_size: int | None = None
    regularisation: float = 1e-10
    infeasible_tol: float = 1e-9
    rank_tol: float = 1e-10
    backward_damping: float = 1e-8


@dataclasses.dataclass
class _IPMResult:
    """Best iterate of the interior point and per-sample outcome masks (``[B]`` bool)."""

    y: Tensor
    s: Tensor
    T: Tensor
    L: Tensor
    converged: Tensor
    infeasible: Tensor
    failed: Tensor
    stalled: Tensor
    iterations: Tensor
    kappa: Tensor
    hscale: Tensor
    qscale: Tensor


@dataclasses.dataclass
class _Core:
    """Forward result in original units plus what the backward needs (``T, L`` scaled)."""

    w: Tensor
    s: Tensor
    lam_h: Tensor
    lam_1: Tensor
    lam_2: Tensor
    nu: Tensor
    status: Tensor
    iterations: Tensor
    messages: list[str]
    sys: ReducedSystem
    T: Tensor
    L: Tensor
    polished: Tensor


def _interior_point(
    sys: ReducedSystem, status: Tensor, opts: CondensedOptions, tol: float, max_iter: int,
    start: tuple[Tensor, Tensor, Tensor, Tensor] | None = None,
) -> _IPMResult:
    """Mehrotra predictor–corrector on the reduced, row-scaled problem (``w`` eliminated to ``y``).

    Variables: ``y [B,k]``, slacks ``s [B,ms]``, and for the rows ``[hard; soft; s ≥ 0]``
    (``m = mh + 2ms``) the row slacks ``T [B,m]`` and multipliers ``L [B,m]``. Row products are
    cached and updated with the step (``G'y``, ``F'y``, ``G'ᵀλ``, ``F'ᵀλ``), so an iteration reads
    the per-sample rows only for the Gram product and the two eliminations. At each check the
    samples still running are compacted into a smaller batch once they are few enough.
    """
    B, mh, ms = sys.batch, sys.hard.m, sys.soft.m
    m = mh + 2 * ms
    S1, S2 = slice(mh, mh + ms), slice(mh + ms, m)
    dev = sys.qN.device
    reg, eta, m_ = opts.regularisation, opts.step_fraction, max(m, 1)

    # Starting point (CVXOPT's): minimise ½yᵀQy + qᵀy + c(s) + ½κ‖a(y,s) - h‖², i.e. one elimination
    # with D = κ from (y, s, λ) = 0; κ puts the initial multipliers on the scale of the costs.
    kap = torch.maximum(amax(sys.qN), amax(sys.c1s)).clamp_min(1.0)
    kc = kap[:, None]
    hfull = sys.rhs
    zero = torch.zeros(B, m, dtype=_F64, device=dev)
    if start is None:
        st = eliminate(sys, sys.factor(kc.expand(B, m), reg), -hfull, zero, sys.qN, sys.c1s)
        y, s = st.dy, st.ds
        # Caches updated with every step instead of re-reading the rows: AR = a(y,s) - h, GL = G'ᵀλ_h + F'ᵀλ₁.
        AR = st.da - hfull
        T, L = -AR, AR * kc
        if m:
            for X, unit in ((T, torch.ones_like(kc)), (L, kc)):
                lo = (X / unit).amin(-1, keepdim=True)
                X.add_(torch.where(lo < 1e-8, 1.0 - lo, 0.0) * unit)
    else:  # warm start from an interior iterate (T, L > 0)
        y, s, T, L = (t.clone() for t in start)
        AR = sys.rows(y, s) - hfull
    GL = sys.hard.rmv(L[:, :mh]) + sys.soft.rmv(L[:, S1])

    hscale_full = 1.0 + torch.maximum(amax(sys.hh), amax(sys.gg))
    qscale_full = 1.0 + torch.maximum(amax(sys.qN), amax(sys.c1s))
    converged, infeasible, failed, stalled = (torch.zeros(B, dtype=torch.bool, device=dev) for _ in range(4))
    iters = torch.zeros(B, dtype=torch.int64, device=dev)
    out = [y.clone(), s.clone(), T.clone(), L.clone()]  # best iterate of every sample
    idx = torch.arange(B, device=dev)  # the samples in the current (compacted) batch
    cur, hscale, qscale = sys, hscale_full, qscale_full
    active = status < 0
    best = [y, s, T, L]
    phi_best = torch.full((B,), float("inf"), dtype=_F64, device=dev)
    it_best = torch.zeros(B, dtype=torch.int64, device=dev)

    def max_step(dT: Tensor, dL: Tensor) -> Tensor:
        # Largest α with T + α dT ≥ 0 and L + α dL ≥ 0 is 1 / max(-dT/T, -dL/L).
        if not m:
            return torch.zeros(dT.shape[0], dtype=_F64, device=dev)
        return -torch.minimum((dT / T).amin(-1), (dL / L).amin(-1))

    for it in range(max_iter + 1):
        qN, c1, c2 = cur.qN, cur.c1s, cur.c2s
        L1 = L[:, S1]
        r = AR + T
        Qy = cur.qmv(y)
        ry = Qy + qN + GL
        rs = torch.addcmul(c1, c2, s).sub_(L1).sub_(L[:, S2])
        TL = T * L
        gap = TL.sum(-1)
        # Gap relative to the size of the objective's terms: the reduced objective drops a constant and
        # can pass through 0, which would make |objective| a useless scale.
        cost = ((0.5 * (y * Qy).sum(-1)).add_((qN * y).sum(-1).abs_()).add_((c1 * s).sum(-1).abs_())
                .add_(0.5 * (c2 * s * s).sum(-1)).clamp_min_(1.0))
        phi = torch.maximum(torch.maximum(amax(r) / hscale, torch.maximum(amax(ry), amax(rs)) / qscale),
                            gap / cost)
        better = active & (phi < phi_best)
        best = [where_rows(better, a, b) for a, b in zip((y, s, T, L), best, strict=True)]
        phi_best = torch.where(better, phi, phi_best)
        it_best = torch.where(better, it, it_best)
        done = active & (phi <= tol)
        checkpoint = bool(opts.check_every) and it % opts.check_every == 0 and it > 0
        if checkpoint or it == max_iter or not opts.check_every:
            # Farkas certificate for the hard rows: λ ≥ 0 with G'ᵀλ ≈ 0 and h'ᵀλ < 0 (soft rows can always
            # be met by their slack, so only hard multipliers diverge on an infeasible problem).
            Lh = L[:, :mh]
            lnorm = amax(Lh).clamp_min(1e-300)
            cert = (active & ~done & (amax(cur.hard.rmv(Lh)) <= opts.infeasible_tol * lnorm)
                    & (-(cur.hh * Lh).sum(-1) > 1e3 * opts.infeasible_tol * lnorm * hscale))
        else:
            cert = torch.zeros_like(active)
        # Stalling only matters near the float64 floor; early on, slow phases are normal.
        stall = active & ~done & (phi_best <= 1e-6) & (it - it_best >= opts.stall_window)
        converged[idx] |= done
        infeasible[idx] |= cert
        stalled[idx] |= stall
        active = active & ~(done | cert | stall)
        if it == max_iter:
            break
        if checkpoint:
            n_active = int(active.sum())
            if n_active == 0:
                break
            if n_active <= opts.compact_fraction * len(idx):
                for buf, b in zip(out, best, strict=True):
                    buf[idx] = b
                keep = torch.nonzero(active).flatten()
                idx, cur = idx[keep], cur.subset(keep)
                y, s, T, L, AR, GL = (t[keep] for t in (y, s, T, L, AR, GL))
                best = [b[keep] for b in best]
                hscale, qscale = hscale[keep], qscale[keep]
                phi_best, it_best, active = phi_best[keep], it_best[keep], active[keep]
                r, ry, rs, TL, gap = r[keep], ry[keep], rs[keep], TL[keep], gap[keep]

        D = L / T
        fac = cur.factor(D, reg)
        mu = gap / m_
        Dr = D * r
        # Predictor (affine scaling), then Mehrotra's corrector with the same factorisation.
        st = eliminate(cur, fac, r, L, ry, rs, Dr)
        dT = (r + st.da).neg_()
        dL = torch.addcmul(L, D, dT).neg_()
        a_aff = (1.0 / max_step(dT, dL).clamp_min(1.0))[:, None]
        mu_aff = (torch.addcmul(T, a_aff, dT).mul_(torch.addcmul(L, a_aff, dL))).sum(-1) / m_
        sigma = (mu_aff / mu.clamp_min(1e-300)).clamp(0.0, 1.0) ** 3
        rc_t = TL.addcmul_(dT, dL).sub_((sigma * mu)[:, None]).div_(T)
        st = eliminate(cur, fac, r, rc_t, ry, rs, Dr)
        dT = (r + st.da).neg_()
        dL = torch.addcmul(rc_t, D, dT).neg_()
        alpha = eta / max_step(dT, dL).clamp_min(eta)

        bad = active & ((fac.info != 0) | ~torch.isfinite(alpha))
        failed[idx] |= bad
        active = active & ~bad
        # Frozen samples take a zero step. A failed one may carry NaN from here on, confined to its own
        # rows of every batched kernel; its best iterate (kept above) is what it returns.
        a = torch.where(active, alpha, 0.0)[:, None]
        dGL = st.dual_products(cur, fac, dL[:, :mh])
        y = y.addcmul(a, st.dy)
        s = s.addcmul(a, st.ds)
        T = T.addcmul(a, dT)
        L = L.addcmul(a, dL)
        AR = AR.addcmul(a, st.da)
        GL = GL.addcmul(a, dGL)
        iters[idx] += active.to(torch.int64)

    for buf, b in zip(out, best, strict=True):
        buf[idx] = b
    return _IPMResult(y=out[0], s=out[1], T=out[2], L=out[3], converged=converged, infeasible=infeasible,
                      failed=failed, stalled=stalled, iterations=iters,
                      kappa=torch.maximum(amax(sys.qN), amax(sys.c1s)).clamp_min(1.0),
                      hscale=hscale_full, qscale=qscale_full)


def _merit(sys: ReducedSystem, y: Tensor, s: Tensor, T: Tensor, L: Tensor, hscale: Tensor, qscale: Tensor
           ) -> Tensor:
    """``[B]`` exact ``max(‖a - h + t‖∞ / hs, max(‖r_y‖∞, ‖r_s‖∞) / qs, tᵀλ / cost)`` at an iterate."""
    ry, rs, ar = kkt_residuals(sys, y, s, L)
    Qy = sys.qmv(y)
    cost = (0.5 * (y * Qy).sum(-1) + (sys.qN * y).sum(-1).abs() + (sys.c1s * s).sum(-1).abs()
            + 0.5 * (sys.c2s * s * s).sum(-1)).clamp_min(1.0)
    return torch.maximum(torch.maximum(amax(ar + T) / hscale, torch.maximum(amax(ry), amax(rs)) / qscale),
                         (T * L).sum(-1) / cost)


_STATUS_WHY = {
    QPStatus.MAX_ITER: "iteration limit reached before the tolerances were met",
    QPStatus.INFEASIBLE: "hard constraints infeasible (Farkas certificate from diverging multipliers)",
    QPStatus.NUMERICAL: "interior point stalled or lost positive definiteness before reaching tol",
}


def _polish_into(
    sys: ReducedSystem, ipm: _IPMResult, rows: Tensor, y: Tensor, s: Tensor, T: Tensor, L: Tensor,
    polished: Tensor, opts: CondensedOptions,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Polish the samples ``rows [B]`` (bool) and keep the accepted ones."""
    tol = opts.tol * torch.stack([ipm.hscale, ipm.qscale, ipm.qscale], -1)
    py, ps, pT, pL, ok = polish(sys, y, s, T, L, ipm.kappa, tol)
    ok = ok & rows & ~ipm.infeasible
    return (where_rows(ok, py, y), where_rows(ok, ps, s), where_rows(ok, pT, T), where_rows(ok, pL, L),
            polished | ok)


def _solve_reduced(
    sys: ReducedSystem, status: Tensor, opts: CondensedOptions
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, _IPMResult]:
    """Interior point to ``polish_at``, polish, resume the rejected samples to ``tol``, polish again.

    Returns the scaled ``y, s, T, L``, the ``[B]`` polished flags and the interior-point record.
    """
    undecided = status < 0
    # Stop the interior point at polish_at, polish, and resume only the samples whose polish failed.
    early = opts.polish and opts.polish_at > opts.tol
    ipm = _interior_point(sys, status, opts, opts.polish_at if early else opts.tol, opts.max_iter)
    y, s_sc, T, L = ipm.y, ipm.s, ipm.T, ipm.L
    polished = torch.zeros_like(undecided)
    if opts.polish:
        y, s_sc, T, L, polished = _polish_into(sys, ipm, undecided, y, s_sc, T, L, polished, opts)
        retry = undecided & ~polished & ~ipm.infeasible & ~ipm.failed
        rows = torch.nonzero(retry).flatten()
        left = opts.max_iter - int(ipm.iterations[rows].max()) if len(rows) else 0
        if early and left > 0:
            sub = sys.subset(rows)
            ipm2 = _interior_point(sub, status[rows], opts, opts.tol, left,
                                   start=(y[rows], s_sc[rows], T[rows], L[rows]))
            for name in ("converged", "infeasible", "failed", "stalled"):
                getattr(ipm, name)[rows] = getattr(ipm2, name)
            ipm.iterations[rows] += ipm2.iterations
            # Only the retried samples take the new iterates; the others keep their polished solution.
            y, s_sc, T, L = (t.clone() for t in (y, s_sc, T, L))
            y[rows], s_sc[rows], T[rows], L[rows] = ipm2.y, ipm2.s, ipm2.T, ipm2.L
            y, s_sc, T, L, polished = _polish_into(sys, ipm, retry, y, s_sc, T, L, polished, opts)

    return y, s_sc, T, L, polished, ipm


def _solve_core(fields: tuple[Tensor, ...], opts: CondensedOptions) -> _Core:
    """Forward solve on detached float64 SoftQP fields ``(Q, q, G, h, F, g, c1, c2, A, b)``."""
    qp = SoftQP(*(t.detach() for t in fields))
    sys, status, messages = reduce_softqp(qp, opts.rank_tol)
    undecided = status < 0
    B = sys.batch
    chunk = 96 * torch.get_num_threads() if opts.chunk_size is None else opts.chunk_size
    if chunk and B > chunk:
        # Chunks keep each iteration's vectors and rows in cache (~30 % faster at batch 1400 here).
        parts = [_solve_reduced(sys.subset(torch.arange(i, min(B, i + chunk), device=qp.q.device)),
                                status[i : i + chunk], opts) for i in range(0, B, chunk)]
        y, s_sc, T, L, polished = (torch.cat([p[j] for p in parts]) for j in range(5))
        ipm = _IPMResult(*(torch.cat([getattr(p[5], f.name) for p in parts])
                           for f in dataclasses.fields(_IPMResult)))
    else:
        y, s_sc, T, L, polished, ipm = _solve_reduced(sys, status, opts)

    # The loop judged convergence on cached residuals, so every returned iterate gets an exact check
    # (a polished one was validated with unclamped multipliers, hence the margin).
    merit = _merit(sys, y, s_sc, T, L, ipm.hscale, ipm.qscale)
    good = torch.where(polished, merit <= 100 * opts.tol, ipm.converged & (merit <= opts.tol))
    code = status.clone()
    code[undecided & good] = int(QPStatus.SOLVED)
    code[(code < 0) & ipm.infeasible] = int(QPStatus.INFEASIBLE)
    finite = torch.isfinite(y).all(-1) & torch.isfinite(L).all(-1) & torch.isfinite(s_sc).all(-1)
    code[(code < 0) & (ipm.failed | ipm.stalled | polished | ~finite)] = int(QPStatus.NUMERICAL)
    code[code < 0] = int(QPStatus.MAX_ITER)

    mh, ms, nu_s = sys.hard.m, sys.soft.m, sys.nu_s
    w = sys.w_p + sys.null_mv(y)
    s = nu_s * s_sc
    lam_h, lam_1, lam_2 = L[:, :mh] / sys.nu_h, L[:, mh : mh + ms] / nu_s, L[:, mh + ms :] / nu_s
    # ν from stationarity in w: Aᵀν = -(Qw + q + Gᵀλ_h + Fᵀλ₁), least squares on range(Aᵀ).
    nu = -sys.range_solve(batched_mv(sys.Q, w) + qp.q + batched_rmv(sys.G, lam_h) + batched_rmv(sys.F, lam_1))
    for c, why in _STATUS_WHY.items():
        for i in torch.nonzero(code == int(c)).flatten().tolist():
            messages[i] = messages[i] or why
    # Unusable samples return zeros (QPSolution promises a NaN-free x).
    keep = (code != int(QPStatus.INVALID_INPUT)) & (code != int(QPStatus.NUMERICAL)) & finite
    w, s, lam_h, lam_1, lam_2, nu = (where_rows(keep, t, 0.0) for t in (w, s, lam_h, lam_1, lam_2, nu))
    return _Core(w=w, s=s, lam_h=lam_h, lam_1=lam_1, lam_2=lam_2, nu=nu, status=code,
                 iterations=ipm.iterations, messages=messages, sys=sys, T=T, L=L, polished=polished)


def _residuals(core: _Core, qp: SoftQP) -> tuple[Tensor, Tensor]:
    """``[B]`` primal and dual residuals of the dense form, computed on the structure (same numbers)."""
    sys, w, s = core.sys, core.w, core.s
    prim = torch.cat([batched_mv(sys.G, w) - qp.h, batched_mv(sys.F, w) - s - qp.g, -s], -1)
    pres = prim.clamp_min(0.0).amax(-1) if prim.shape[-1] else w.new_zeros(w.shape[0])
    pres = torch.maximum(pres, amax(batched_mv(sys.A, w) - qp.b))
    rw = (batched_mv(sys.Q, w) + qp.q + batched_rmv(sys.G, core.lam_h) + batched_rmv(sys.F, core.lam_1)
          + batched_rmv(sys.A, core.nu))
    rs = qp.slack_linear + qp.slack_quadratic * s - core.lam_1 - core.lam_2
    return pres, torch.maximum(amax(rw), amax(rs))


class _StructuredFn(torch.autograd.Function):
    """``z = [w; s]`` of a SoftQP with the implicit KKT backward."""

    @staticmethod
    def forward(ctx: Any, holder: dict[str, _Core], opts: CondensedOptions, *fields: Tensor) -> Tensor:
        core = _solve_core(fields, opts)
        holder["core"] = core
        ctx.core, ctx.damping = core, opts.backward_damping
        return torch.cat([core.w, core.s], -1)

    @staticmethod
    def backward(ctx: Any, grad_z: Tensor) -> tuple[Tensor | None, ...]:
        core: _Core = ctx.core
        n = core.w.shape[-1]
        adj = kkt_adjoint(core.sys, core.T, core.L, core.polished, grad_z[:, :n], grad_z[:, n:], ctx.damping)
        adj = adj.masked(core.status == int(QPStatus.SOLVED))
        names = [f.name for f in dataclasses.fields(SoftQP)]
        needed = {nm for i, nm in enumerate(names) if ctx.needs_input_grad[i + 2]}
        grads = structured_gradients(adj, core.w, core.s, core.lam_h, core.lam_1, core.nu, needed)
        return (None, None, *(grads.get(nm) for nm in names))


def _options(options: dict[str, Any]) -> CondensedOptions:
    valid = {f.name for f in dataclasses.fields(CondensedOptions)}
    unknown = set(options) - valid
    if unknown:
        raise TypeError(f"unknown condensed-solver options {sorted(unknown)}; valid: {sorted(valid)}")
    return CondensedOptions(**options)


def solve_structured(qp: SoftQP, **options: Any) -> QPSolution:
    """Solve a batched :class:`SoftQP`; differentiable w.r.t. every field when inputs require grad.

    Shapes: see :class:`SoftQP`. Returns ``x = [w; s] [B, n+ms]`` (the layout of
    :meth:`SoftQP.to_dense`), ``ineq_dual [B, mh+2ms]`` ordered ``[hard; soft; s ≥ 0]``,
    ``eq_dual [B, p]``, per-sample status, iterations, dense-form residuals and objective.
    Options: the fields of :class:`CondensedOptions`.
    """
    opts = _options(options)
    fields = tuple(getattr(qp, f.name).to(_F64) for f in dataclasses.fields(SoftQP))
    holder: dict[str, _Core] = {}
    if torch.is_grad_enabled() and any(t.requires_grad for t in fields):
        z = _StructuredFn.apply(holder, opts, *fields)
        core = holder["core"]
    else:
        core = _solve_core(fields, opts)
        z = torch.cat([core.w, core.s], -1)
    pres, dres = _residuals(core, SoftQP(*(t.detach() for t in fields)))
    return QPSolution(
        x=z,
        status=core.status,
        iterations=core.iterations,
        primal_residual=pres,
        dual_residual=dres,
        objective=SoftQP(*fields).objective(z),
        ineq_dual=torch.cat([core.lam_h, core.lam_1, core.lam_2], -1),
        eq_dual=core.nu,
        message=core.messages,
    )


class _DenseFn(torch.autograd.Function):
    """Dense ``x`` of a qpth-style QP solved through its detected slack structure; dense KKT backward."""

    @staticmethod
    def forward(
        ctx: Any, holder: dict[str, Any], opts: CondensedOptions, st: DenseStructure, *dense: Tensor
    ) -> Tensor:
        soft, c, d = st.soft_qp(*(t.detach() for t in dense))
        core = _solve_core(tuple(getattr(soft, f.name) for f in dataclasses.fields(SoftQP)), opts)
        x = st.scatter_x(core.w, core.s / c)
        lam = st.scatter_rows(core.lam_h, core.lam_1, core.lam_2 * c / d)
        holder.update(core=core, lam=lam)
        ctx.core, ctx.st, ctx.c, ctx.d, ctx.x, ctx.lam = core, st, c, d, x, lam
        ctx.damping = opts.backward_damping
        return x

    @staticmethod
    def backward(ctx: Any, grad_x: Tensor) -> tuple[Tensor | None, ...]:
        core: _Core = ctx.core
        st: DenseStructure = ctx.st
        g_w, g_xs = st.gather_x(grad_x)
        # x_slack = s / c: the slack part of the gradient and of the adjoint carry a 1/c, and the bound
        # row -d·x ≤ 0 is (d/c) times the structured row -s ≤ 0.
        adj = kkt_adjoint(core.sys, core.T, core.L, core.polished, g_w, g_xs / ctx.c, ctx.damping)
        adj = adj.masked(core.status == int(QPStatus.SOLVED))
        a_x = st.scatter_x(adj.a_w, adj.a_s / ctx.c)
        at = st.scatter_rows(adj.at_h, adj.at_1, adj.at_2 * ctx.c / ctx.d)
        names = ("Q", "q", "G", "h", "A", "b")
        needed = {nm for i, nm in enumerate(names) if ctx.needs_input_grad[i + 3]}
        grads = dense_gradients(a_x, at, adj.a_nu, ctx.x, ctx.lam, core.nu, needed)
        return (None, None, None, *(grads.get(nm) for nm in names))


def solve_dense(
    Q: Tensor,
    q: Tensor,
    G: Tensor,
    h: Tensor,
    A: Tensor | None = None,
    b: Tensor | None = None,
    structure: Literal["auto", "none"] = "auto",
    **options: Any,
) -> QPSolution:
    """Solve ``min ½xᵀQx + qᵀx s.t. Gx ≤ h, Ax = b`` (qpth convention, batched, differentiable).

    Shapes: ``Q [B,nz,nz]``, ``q [B,nz]``, ``G [B,m,nz]``, ``h [B,m]``, ``A [B,p,nz]``, ``b [B,p]``
    (unbatched arguments are broadcast as in :func:`swarmcast.qp.solve.broadcast_dense`). With
    ``structure="auto"`` slack variables are detected (:func:`from_dense`) and eliminated; with
    ``"none"``, or when none are found, every variable is a plan variable and every row is hard.
    """
    if structure not in ("auto", "none"):
        raise ValueError(f"structure must be 'auto' or 'none', got {structure!r}")
    opts = _options(options)
    from swarmcast.qp.solve import broadcast_dense  # solve imports this module lazily

    dense = tuple(t.to(_F64) for t in broadcast_dense(Q, q, G, h, A, b))
    st = detect_structure(*(t.detach() for t in dense)) if structure == "auto" else None
    if st is None:
        st = DenseStructure.trivial(dense[1].shape[-1], dense[2].shape[-2], device=dense[1].device)
    holder: dict[str, Any] = {}
    if torch.is_grad_enabled() and any(t.requires_grad for t in dense):
        x = _DenseFn.apply(holder, opts, st, *dense)
    else:
        with torch.no_grad():
            x = _DenseFn.apply(holder, opts, st, *dense)
    core: _Core = holder["core"]
    Qd, qd, Gd, hd, Ad, bd = (t.detach() for t in dense)
    xd = x.detach()
    return QPSolution(
        x=x,
        status=core.status,
        iterations=core.iterations,
        primal_residual=primal_residual(xd, Gd, hd, Ad, bd),
        dual_residual=dual_residual(xd, Qd, qd, Gd, holder["lam"], Ad, core.nu),
        objective=objective(x, dense[0], dense[1]),
        ineq_dual=holder["lam"],
        eq_dual=core.nu,
        message=core.messages,
    )
