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

from swarmcast.qp.backend import Capabilities
from swarmcast.qp.condensed.adjoint import dense_gradients, kkt_adjoint, structured_gradients
from swarmcast.qp.condensed.detect import DenseStructure, detect_structure, from_dense
from swarmcast.qp.condensed.interior_point import IPMResult, interior_point, merit, problem_scales
from swarmcast.qp.condensed.options import CondensedOptions
from swarmcast.qp.condensed.reduction import reduce_softqp
from swarmcast.qp.condensed.system import ReducedSystem, amax, batched_mv, batched_rmv, polish, where_rows
from swarmcast.qp.condensed.warm import WarmStart, warm_interior_start, warm_solve
from swarmcast.qp.inputs import check_soft, prepare_dense
from swarmcast.qp.residuals import dual_residual, objective, primal_residual
from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.structured import SoftQP

__all__ = ["CAPABILITIES", "CondensedOptions", "WarmStart", "from_dense", "solve_dense", "solve_structured"]

Tensor = torch.Tensor
_F64 = torch.float64
CAPABILITIES = Capabilities(name="condensed", differentiable=True, devices=("cpu", "cuda"), batched=True,
                            structured=True, duals=True, iterations=True, output_dtype="float64",
                            warm_start=True)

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
    warm: Tensor | None = None


#: An interior starting point ``(y, s, T, L)`` of the reduced, scaled problem.
_Start = tuple[Tensor, Tensor, Tensor, Tensor]

_STATUS_WHY = {
    QPStatus.MAX_ITER: "iteration limit reached before the tolerances were met",
    QPStatus.INFEASIBLE: "hard constraints infeasible (Farkas certificate from diverging multipliers)",
    QPStatus.NUMERICAL: "interior point stalled or lost positive definiteness before reaching tol",
}


def _polish_into(
    sys: ReducedSystem, ipm: IPMResult, rows: Tensor, y: Tensor, s: Tensor, T: Tensor, L: Tensor,
    polished: Tensor, opts: CondensedOptions,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Polish the samples ``rows [B]`` (bool) and keep the accepted ones."""
    tol = opts.tol * torch.stack([ipm.hscale, ipm.qscale, ipm.qscale], -1)
    py, ps, pT, pL, ok = polish(sys, y, s, T, L, ipm.kappa, tol)
    ok = ok & rows & ~ipm.infeasible
    return (where_rows(ok, py, y), where_rows(ok, ps, s), where_rows(ok, pT, T), where_rows(ok, pL, L),
            polished | ok)


def _solve_reduced(
    sys: ReducedSystem, status: Tensor, opts: CondensedOptions, start: _Start | None = None
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, IPMResult]:
    """Interior point to ``polish_at``, polish, resume the rejected samples to ``tol``, polish again.

    ``start`` is an interior starting point ``(y, s, T, L)`` (default: the cold one). Returns the
    scaled ``y, s, T, L``, the ``[B]`` polished flags and the interior-point record.
    """
    undecided = status < 0
    # Stop the interior point at polish_at, polish, and resume only the samples whose polish failed.
    early = opts.polish and opts.polish_at > opts.tol
    ipm = interior_point(sys, status, opts, opts.polish_at if early else opts.tol, opts.max_iter, start=start)
    y, s_sc, T, L = ipm.y, ipm.s, ipm.T, ipm.L
    polished = torch.zeros_like(undecided)
    if opts.polish:
        y, s_sc, T, L, polished = _polish_into(sys, ipm, undecided, y, s_sc, T, L, polished, opts)
        retry = undecided & ~polished & ~ipm.infeasible & ~ipm.failed
        rows = torch.nonzero(retry).flatten()
        left = opts.max_iter - int(ipm.iterations[rows].max()) if len(rows) else 0
        if early and left > 0:
            sub = sys.subset(rows)
            ipm2 = interior_point(sub, status[rows], opts, opts.tol, left,
                                   start=(y[rows], s_sc[rows], T[rows], L[rows]))
            for name in ("converged", "infeasible", "failed", "stalled"):
                getattr(ipm, name)[rows] = getattr(ipm2, name)
            ipm.iterations[rows] += ipm2.iterations
            # Only the retried samples take the new iterates; the others keep their polished solution.
            y, s_sc, T, L = (t.clone() for t in (y, s_sc, T, L))
            y[rows], s_sc[rows], T[rows], L[rows] = ipm2.y, ipm2.s, ipm2.T, ipm2.L
            y, s_sc, T, L, polished = _polish_into(sys, ipm, retry, y, s_sc, T, L, polished, opts)

    return y, s_sc, T, L, polished, ipm


def _solve_cold(
    sys: ReducedSystem, status: Tensor, opts: CondensedOptions, start: _Start | None = None
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, IPMResult]:
    """:func:`_solve_reduced` in cache-sized chunks of the batch (``opts.chunk_size``)."""
    B = sys.batch
    chunk = 96 * torch.get_num_threads() if opts.chunk_size is None else opts.chunk_size
    if not (chunk and B > chunk):
        return _solve_reduced(sys, status, opts, start)
    # Chunks keep each iteration's vectors and rows in cache (~30 % faster at batch 1400 here).
    parts = [_solve_reduced(sys.subset(torch.arange(i, min(B, i + chunk), device=status.device)),
                            status[i : i + chunk], opts,
                            None if start is None else tuple(t[i : i + chunk] for t in start))  # type: ignore[arg-type]
             for i in range(0, B, chunk)]
    y, s_sc, T, L, polished = (torch.cat([p[j] for p in parts]) for j in range(5))
    ipm = IPMResult(*(torch.cat([getattr(p[5], f.name) for p in parts]) for f in dataclasses.fields(IPMResult)))
    return y, s_sc, T, L, polished, ipm


def _solve_warm(
    sys: ReducedSystem, status: Tensor, opts: CondensedOptions, warm: WarmStart
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, IPMResult, Tensor]:
    """The verified warm start where it is accepted, the cold path on the other samples only.

    Returns what :func:`_solve_cold` does plus ``[B]`` accepted; accepted samples count 0 iterations
    and are ``polished`` (their backward is the active-set KKT system, as for a cold polished one).
    """
    wy, ws, wT, wL, accepted = warm_solve(sys, warm, status < 0, opts)
    hscale, qscale, kappa = problem_scales(sys)
    flag = torch.zeros_like(accepted)
    ipm = IPMResult(y=wy, s=ws, T=wT, L=wL, converged=accepted.clone(), infeasible=flag.clone(),
                    failed=flag.clone(), stalled=flag.clone(),
                    iterations=torch.zeros(sys.batch, dtype=torch.int64, device=flag.device),
                    kappa=kappa, hscale=hscale, qscale=qscale)
    y, s_sc, T, L, polished = wy, ws, wT, wL, accepted.clone()
    rows = torch.nonzero(~accepted).flatten()
    if len(rows):
        sub = sys.subset(rows)
        start = warm_interior_start(sub, warm, rows, opts) if opts.warm_interior else None
        cy, cs, cT, cL, cpol, cold = _solve_cold(sub, status[rows], opts, start)
        if start is not None:
            # A warm-started interior point that did not finish is rerun from the cold start.
            again = torch.nonzero((status[rows] < 0) & ~cpol & ~cold.converged).flatten()
            if len(again):
                ay, as_, aT, aL, apol, acold = _solve_cold(sub.subset(again), status[rows][again], opts)
                cy[again], cs[again], cT[again], cL[again], cpol[again] = ay, as_, aT, aL, apol
                for f in dataclasses.fields(IPMResult):
                    value = getattr(acold, f.name)
                    if f.name == "iterations":
                        value = value + cold.iterations[again]
                    getattr(cold, f.name)[again] = value
        y, s_sc, T, L = (t.clone() for t in (y, s_sc, T, L))
        y[rows], s_sc[rows], T[rows], L[rows], polished[rows] = cy, cs, cT, cL, cpol
        for f in dataclasses.fields(IPMResult):
            getattr(ipm, f.name)[rows] = getattr(cold, f.name)
    return y, s_sc, T, L, polished, ipm, accepted


def _solve_core(fields: tuple[Tensor, ...], opts: CondensedOptions, warm: WarmStart | None = None) -> _Core:
    """Forward solve on detached float64 SoftQP fields ``(Q, q, G, h, F, g, c1, c2, A, b)``, warm-started
    where ``warm`` fits the problem's shapes (else cold, as without one)."""
    qp = SoftQP(*(t.detach() for t in fields))
    sys, status, messages = reduce_softqp(qp, opts.rank_tol)
    undecided = status < 0
    accepted = None
    if warm is not None and warm.fits(qp.batch, qp.n_plan, qp.n_hard, qp.n_soft):
        y, s_sc, T, L, polished, ipm, accepted = _solve_warm(sys, status, opts, warm)
    else:
        y, s_sc, T, L, polished, ipm = _solve_cold(sys, status, opts)
        if warm is not None:
            accepted = torch.zeros_like(undecided)

    # The loop judged convergence on cached residuals, so every returned iterate gets an exact check
    # (a polished one was validated with unclamped multipliers, hence the margin).
    exact = merit(sys, y, s_sc, T, L, ipm.hscale, ipm.qscale)
    good = torch.where(polished, exact <= 100 * opts.tol, ipm.converged & (exact <= opts.tol))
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
    if accepted is not None:
        accepted = accepted & (code == int(QPStatus.SOLVED))
    return _Core(w=w, s=s, lam_h=lam_h, lam_1=lam_1, lam_2=lam_2, nu=nu, status=code,
                 iterations=ipm.iterations, messages=messages, sys=sys, T=T, L=L, polished=polished,
                 warm=accepted)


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
    def forward(ctx: Any, holder: dict[str, _Core], opts: CondensedOptions, warm: WarmStart | None,
                *fields: Tensor) -> Tensor:
        core = _solve_core(fields, opts, warm)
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
        needed = {nm for i, nm in enumerate(names) if ctx.needs_input_grad[i + 3]}
        grads = structured_gradients(adj, core.w, core.s, core.lam_h, core.lam_1, core.nu, needed)
        return (None, None, None, *(grads.get(nm) for nm in names))


def _options(options: dict[str, Any]) -> CondensedOptions:
    valid = {f.name for f in dataclasses.fields(CondensedOptions)}
    unknown = set(options) - valid
    if unknown:
        raise TypeError(f"unknown condensed-solver options {sorted(unknown)}; valid: {sorted(valid)}")
    return CondensedOptions(**options)


def solve_structured(qp: SoftQP, warm_start: WarmStart | None = None, **options: Any) -> QPSolution:
    """Solve a batched :class:`SoftQP`; differentiable w.r.t. every field when inputs require grad.

    Shapes: see :class:`SoftQP`. Returns ``x = [w; s] [B, n+ms]`` (the layout of
    :meth:`SoftQP.to_dense`), ``ineq_dual [B, mh+2ms]`` ordered ``[hard; soft; s ≥ 0]``,
    ``eq_dual [B, p]``, per-sample status, iterations, dense-form residuals and objective.
    Options: the fields of :class:`CondensedOptions`. Shapes and dtypes are checked first
    (:func:`swarmcast.qp.inputs.check_soft`). ``warm_start`` (:class:`~swarmcast.qp.condensed.warm.WarmStart`)
    is tried first where it fits the problem's shapes; ``QPSolution.warm`` then tells the verified
    warm answers (0 iterations) from the cold ones.
    """
    check_soft(qp)
    opts = _options(options)
    fields = tuple(getattr(qp, f.name).to(_F64) for f in dataclasses.fields(SoftQP))
    holder: dict[str, _Core] = {}
    if torch.is_grad_enabled() and any(t.requires_grad for t in fields):
        z = _StructuredFn.apply(holder, opts, warm_start, *fields)
        core = holder["core"]
    else:
        core = _solve_core(fields, opts, warm_start)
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
        warm=core.warm,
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
    (unbatched arguments are broadcast and all are checked by :func:`swarmcast.qp.inputs.prepare_dense`). With
    ``structure="auto"`` slack variables are detected (:func:`from_dense`) and eliminated; with
    ``"none"``, or when none are found, every variable is a plan variable and every row is hard.
    """
    if structure not in ("auto", "none"):
        raise ValueError(f"structure must be 'auto' or 'none', got {structure!r}")
    opts = _options(options)
    dense = tuple(t.to(_F64) for t in prepare_dense(Q, q, G, h, A, b))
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
