"""The condensed solver's interior point: Mehrotra predictor–corrector on the reduced, row-scaled problem.

:func:`interior_point` runs the batch in phases, each its own function: the starting point
(:func:`starting_point`), the residuals and merit from cached row products (:func:`_residuals_at`),
the per-sample convergence, infeasibility and stall verdicts (:func:`_judge`), the compaction of the
samples still running (:func:`_compact`), and one Newton step (:func:`_newton_step`: one
factorisation, the affine predictor, Mehrotra's centring, the corrector, the step to the boundary).
:func:`merit` is the exact merit at an iterate, recomputed from the rows.

Example:
    >>> import torch
    >>> from swarmcast.qp.condensed.interior_point import interior_point, merit
    >>> from swarmcast.qp.condensed.options import CondensedOptions
    >>> from swarmcast.qp.condensed.reduction import reduce_softqp
    >>> from swarmcast.qp.structured import SoftQP
    >>> sys, status, _ = reduce_softqp(SoftQP.random(batch=3, n=6, mh=4, ms=5, p=2, seed=0), 1e-10)
    >>> ipm = interior_point(sys, status, CondensedOptions(), tol=1e-9, max_iter=40)
    >>> ipm.converged.tolist(), bool((merit(sys, ipm.y, ipm.s, ipm.T, ipm.L, ipm.hscale, ipm.qscale) < 1e-8).all())
    ([True, True, True], True)
"""

from __future__ import annotations

import dataclasses

import torch

from swarmcast.qp.condensed.options import CondensedOptions
from swarmcast.qp.condensed.system import Factor, ReducedSystem, amax, eliminate, kkt_residuals, where_rows

Tensor = torch.Tensor
_F64 = torch.float64


@dataclasses.dataclass
class IPMResult:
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
class _Iterate:
    """An iterate of the reduced, row-scaled problem with its cached row products (batch first).

    ``y [B,k]``, slacks ``s [B,ms]``, row slacks ``T [B,m]`` and multipliers ``L [B,m]`` of the rows
    ``[hard; soft; s ≥ 0]`` (``m = mh + 2ms``); ``AR = a(y,s) - h [B,m]`` and
    ``GL = G'ᵀλ_h + F'ᵀλ₁ [B,k]`` are updated with every step instead of re-reading the rows.
    """

    y: Tensor
    s: Tensor
    T: Tensor
    L: Tensor
    AR: Tensor
    GL: Tensor

    def take(self, keep: Tensor) -> _Iterate:
        """The samples ``keep`` (indices) of this iterate."""
        return _Iterate(*(t[keep] for t in (self.y, self.s, self.T, self.L, self.AR, self.GL)))


@dataclasses.dataclass
class _Residuals:
    """The residuals at an iterate (all batch first): ``r = a - h + t [B,m]``, stationarity in ``y``
    (``ry [B,k]``) and ``s`` (``rs [B,ms]``), ``TL = t ∘ λ [B,m]``, ``gap = tᵀλ [B]`` and the merit
    ``phi [B]`` (the largest scaled residual or relative gap)."""

    r: Tensor
    ry: Tensor
    rs: Tensor
    TL: Tensor
    gap: Tensor
    phi: Tensor

    def take(self, keep: Tensor) -> _Residuals:
        """The samples ``keep`` (indices) of these residuals."""
        return _Residuals(*(t[keep] for t in (self.r, self.ry, self.rs, self.TL, self.gap, self.phi)))


@dataclasses.dataclass
class _Progress:
    """The interior point's per-sample bookkeeping.

    Full batch ``[B]``: the outcome masks, iteration counts and ``out`` (every sample's best
    iterate, written back when the batch is compacted and at the end). Current (compacted) batch:
    ``idx`` (its samples' indices in the full batch), ``cur`` (its system), its scales, ``active``
    (still iterating), and the best iterate, merit and iteration seen so far.
    """

    converged: Tensor
    infeasible: Tensor
    failed: Tensor
    stalled: Tensor
    iterations: Tensor
    out: list[Tensor]
    idx: Tensor
    cur: ReducedSystem
    hscale: Tensor
    qscale: Tensor
    active: Tensor
    best: list[Tensor]
    phi_best: Tensor
    it_best: Tensor

    @staticmethod
    def start(sys: ReducedSystem, x: _Iterate, active: Tensor, hscale: Tensor, qscale: Tensor) -> _Progress:
        """Nothing decided yet; the starting point is every sample's best iterate."""
        B, dev = sys.batch, sys.qN.device
        flags = [torch.zeros(B, dtype=torch.bool, device=dev) for _ in range(4)]
        return _Progress(
            *flags, iterations=torch.zeros(B, dtype=torch.int64, device=dev),
            out=[x.y.clone(), x.s.clone(), x.T.clone(), x.L.clone()], idx=torch.arange(B, device=dev),
            cur=sys, hscale=hscale, qscale=qscale, active=active, best=[x.y, x.s, x.T, x.L],
            phi_best=torch.full((B,), float("inf"), dtype=_F64, device=dev),
            it_best=torch.zeros(B, dtype=torch.int64, device=dev))

    def save_best(self) -> None:
        """Write the current batch's best iterates into ``out``."""
        for buf, b in zip(self.out, self.best, strict=True):
            buf[self.idx] = b


def interior_point(
    sys: ReducedSystem, status: Tensor, opts: CondensedOptions, tol: float, max_iter: int,
    start: tuple[Tensor, Tensor, Tensor, Tensor] | None = None,
) -> IPMResult:
    """Mehrotra predictor–corrector on the reduced, row-scaled problem (``w`` eliminated to ``y``).

    Variables: ``y [B,k]``, slacks ``s [B,ms]``, and for the rows ``[hard; soft; s ≥ 0]``
    (``m = mh + 2ms``) the row slacks ``T [B,m]`` and multipliers ``L [B,m]`` (:class:`_Iterate`).
    Each iteration: residuals and merit (:func:`_residuals_at`), the per-sample verdicts
    (:func:`_judge`), at a check the compaction of the samples still running (:func:`_compact`), and
    one Newton step (:func:`_newton_step`). ``start`` warm-starts from an interior iterate.
    """
    x = starting_point(sys, opts.regularisation, start)
    hscale, qscale, kappa = problem_scales(sys)
    pr = _Progress.start(sys, x, status < 0, hscale, qscale)
    for it in range(max_iter + 1):
        res = _residuals_at(pr.cur, x, pr.hscale, pr.qscale)
        checkpoint = bool(opts.check_every) and it % opts.check_every == 0 and it > 0
        _judge(pr, x, res, it, tol, opts, certify=checkpoint or it == max_iter or not opts.check_every)
        if it == max_iter:
            break
        if checkpoint:
            n_active = int(pr.active.sum())
            if n_active == 0:
                break
            if n_active <= opts.compact_fraction * len(pr.idx):
                x, res = _compact(pr, x, res)
        x = _newton_step(pr, x, res, opts)

    pr.save_best()
    y, s, T, L = pr.out
    return IPMResult(y=y, s=s, T=T, L=L, converged=pr.converged, infeasible=pr.infeasible,
                      failed=pr.failed, stalled=pr.stalled, iterations=pr.iterations,
                      kappa=kappa, hscale=hscale, qscale=qscale)


def problem_scales(sys: ReducedSystem) -> tuple[Tensor, Tensor, Tensor]:
    """``[B]`` ``(hscale, qscale, κ)``: the merit's row and cost scales, ``1 + max(‖h'‖∞, ‖g'‖∞)`` and
    ``1 + max(‖q_N‖∞, ‖c₁'‖∞)``, and the polish's active-row threshold ``max(‖q_N‖∞, ‖c₁'‖∞, 1)``."""
    cost = torch.maximum(amax(sys.qN), amax(sys.c1s))
    return 1.0 + torch.maximum(amax(sys.hh), amax(sys.gg)), 1.0 + cost, cost.clamp_min(1.0)


def starting_point(
    sys: ReducedSystem, reg: float, start: tuple[Tensor, Tensor, Tensor, Tensor] | None
) -> _Iterate:
    """CVXOPT's starting point, or the warm start ``(y, s, T, L)`` (an interior iterate, ``T, L > 0``).

    CVXOPT's: minimise ``½yᵀQy + qᵀy + c(s) + ½κ‖a(y,s) - h‖²``, i.e. one elimination with
    ``D = κ`` from ``(y, s, λ) = 0``; ``κ`` puts the initial multipliers on the scale of the costs.
    Then ``T`` and ``L`` are shifted into the positive orthant where they are not (≥ 1e-8).
    """
    B, mh, ms = sys.batch, sys.hard.m, sys.soft.m
    m = mh + 2 * ms
    hfull = sys.rhs
    if start is None:
        kc = torch.maximum(amax(sys.qN), amax(sys.c1s)).clamp_min(1.0)[:, None]
        zero = torch.zeros(B, m, dtype=_F64, device=sys.qN.device)
        st = eliminate(sys, sys.factor(kc.expand(B, m), reg), -hfull, zero, sys.qN, sys.c1s)
        y, s = st.dy, st.ds
        AR = st.da - hfull
        T, L = -AR, AR * kc
        if m:
            for X, unit in ((T, torch.ones_like(kc)), (L, kc)):
                lo = (X / unit).amin(-1, keepdim=True)
                X.add_(torch.where(lo < 1e-8, 1.0 - lo, 0.0) * unit)
    else:
        y, s, T, L = (t.clone() for t in start)
        AR = sys.rows(y, s) - hfull
    GL = sys.hard.rmv(L[:, :mh]) + sys.soft.rmv(L[:, mh : mh + ms])
    return _Iterate(y=y, s=s, T=T, L=L, AR=AR, GL=GL)


def _residuals_at(cur: ReducedSystem, x: _Iterate, hscale: Tensor, qscale: Tensor) -> _Residuals:
    """Residuals, complementarity and merit at ``x`` from its cached row products (no row reads).

    The gap is relative to the size of the objective's terms: the reduced objective drops a constant
    and can pass through 0, which would make ``|objective|`` a useless scale.
    """
    mh, ms = cur.hard.m, cur.soft.m
    qN, c1, c2 = cur.qN, cur.c1s, cur.c2s
    y, s, T, L = x.y, x.s, x.T, x.L
    r = x.AR + T
    Qy = cur.qmv(y)
    ry = Qy + qN + x.GL
    rs = torch.addcmul(c1, c2, s).sub_(L[:, mh : mh + ms]).sub_(L[:, mh + ms :])
    TL = T * L
    gap = TL.sum(-1)
    cost = ((0.5 * (y * Qy).sum(-1)).add_((qN * y).sum(-1).abs_()).add_((c1 * s).sum(-1).abs_())
            .add_(0.5 * (c2 * s * s).sum(-1)).clamp_min_(1.0))
    phi = torch.maximum(torch.maximum(amax(r) / hscale, torch.maximum(amax(ry), amax(rs)) / qscale),
                        gap / cost)
    return _Residuals(r=r, ry=ry, rs=rs, TL=TL, gap=gap, phi=phi)


def _judge(
    pr: _Progress, x: _Iterate, res: _Residuals, it: int, tol: float, opts: CondensedOptions, certify: bool
) -> None:
    """Convergence and status check: keep each sample's best iterate and stop the samples that
    converged (merit ``≤ tol``), are certified infeasible (only when ``certify``) or stalled.

    Stalling only matters near the float64 floor (best merit ``≤ 1e-6`` not improved for
    ``stall_window`` iterations); early on, slow phases are normal.
    """
    active, phi = pr.active, res.phi
    better = active & (phi < pr.phi_best)
    pr.best = [where_rows(better, a, b) for a, b in zip((x.y, x.s, x.T, x.L), pr.best, strict=True)]
    pr.phi_best = torch.where(better, phi, pr.phi_best)
    pr.it_best = torch.where(better, it, pr.it_best)
    done = active & (phi <= tol)
    cert = _farkas_certificate(pr, x.L, done, opts.infeasible_tol) if certify else torch.zeros_like(active)
    stall = active & ~done & (pr.phi_best <= 1e-6) & (it - pr.it_best >= opts.stall_window)
    pr.converged[pr.idx] |= done
    pr.infeasible[pr.idx] |= cert
    pr.stalled[pr.idx] |= stall
    pr.active = active & ~(done | cert | stall)


def _farkas_certificate(pr: _Progress, L: Tensor, done: Tensor, infeasible_tol: float) -> Tensor:
    """``[B]`` Farkas certificate for the hard rows: ``λ ≥ 0`` with ``G'ᵀλ ≈ 0`` and ``h'ᵀλ < 0``.

    Soft rows can always be met by their slack, so only hard multipliers diverge on an infeasible
    problem.
    """
    cur = pr.cur
    Lh = L[:, : cur.hard.m]
    lnorm = amax(Lh).clamp_min(1e-300)
    return (pr.active & ~done & (amax(cur.hard.rmv(Lh)) <= infeasible_tol * lnorm)
            & (-(cur.hh * Lh).sum(-1) > 1e3 * infeasible_tol * lnorm * pr.hscale))


def _compact(pr: _Progress, x: _Iterate, res: _Residuals) -> tuple[_Iterate, _Residuals]:
    """Continue on the active samples only: save every sample's best, gather the active ones' data."""
    pr.save_best()
    keep = torch.nonzero(pr.active).flatten()
    pr.idx, pr.cur = pr.idx[keep], pr.cur.subset(keep)
    pr.best = [b[keep] for b in pr.best]
    pr.hscale, pr.qscale = pr.hscale[keep], pr.qscale[keep]
    pr.phi_best, pr.it_best, pr.active = pr.phi_best[keep], pr.it_best[keep], pr.active[keep]
    return x.take(keep), res.take(keep)


def _max_step(T: Tensor, L: Tensor, dT: Tensor, dL: Tensor) -> Tensor:
    """``[B]`` ``1 / α_max``: the largest ``α`` with ``T + α dT ≥ 0`` and ``L + α dL ≥ 0`` is
    ``1 / max(-dT/T, -dL/L)`` (0 when there are no rows)."""
    if not T.shape[-1]:
        return torch.zeros(dT.shape[0], dtype=_F64, device=dT.device)
    return -torch.minimum((dT / T).amin(-1), (dL / L).amin(-1))


def _affine_direction(
    cur: ReducedSystem, fac: Factor, x: _Iterate, res: _Residuals, D: Tensor, Dr: Tensor
) -> tuple[Tensor, Tensor]:
    """Predictor: the affine-scaling direction ``(dT, dL)`` of the rows (``D = λ / t``)."""
    st = eliminate(cur, fac, res.r, x.L, res.ry, res.rs, Dr)
    dT = (res.r + st.da).neg_()
    dL = torch.addcmul(x.L, D, dT).neg_()
    return dT, dL


def _centring(x: _Iterate, res: _Residuals, dT: Tensor, dL: Tensor) -> Tensor:
    """Mehrotra's ``[B]`` target ``σμ``: ``σ = (μ_aff / μ)³`` from the affine step to the boundary."""
    m_ = max(x.T.shape[-1], 1)
    mu = res.gap / m_
    a_aff = (1.0 / _max_step(x.T, x.L, dT, dL).clamp_min(1.0))[:, None]
    mu_aff = (torch.addcmul(x.T, a_aff, dT).mul_(torch.addcmul(x.L, a_aff, dL))).sum(-1) / m_
    sigma = (mu_aff / mu.clamp_min(1e-300)).clamp(0.0, 1.0) ** 3
    return sigma * mu


def _newton_step(pr: _Progress, x: _Iterate, res: _Residuals, opts: CondensedOptions) -> _Iterate:
    """One predictor–corrector step with one factorisation, a fraction of the step to the boundary.

    The corrector's complementarity residual is ``(t∘λ + dT_aff∘dL_aff - σμ) / t`` (it consumes
    ``res.TL``). A sample whose factorisation failed or whose step is not finite is marked failed.
    Frozen samples take a zero step. A failed one may carry NaN from here on, confined to its own rows
    of every batched kernel; its best iterate (kept in ``pr``) is what it returns.
    """
    cur, T, L = pr.cur, x.T, x.L
    D = L / T
    fac = cur.factor(D, opts.regularisation)
    Dr = D * res.r
    dT, dL = _affine_direction(cur, fac, x, res, D, Dr)
    sigma_mu = _centring(x, res, dT, dL)
    rc_t = res.TL.addcmul_(dT, dL).sub_(sigma_mu[:, None]).div_(T)
    st = eliminate(cur, fac, res.r, rc_t, res.ry, res.rs, Dr)
    dT = (res.r + st.da).neg_()
    dL = torch.addcmul(rc_t, D, dT).neg_()
    eta = opts.step_fraction
    alpha = eta / _max_step(T, L, dT, dL).clamp_min(eta)

    bad = pr.active & ((fac.info != 0) | ~torch.isfinite(alpha))
    pr.failed[pr.idx] |= bad
    pr.active = pr.active & ~bad
    a = torch.where(pr.active, alpha, 0.0)[:, None]
    dGL = st.dual_products(cur, fac, dL[:, : cur.hard.m])
    pr.iterations[pr.idx] += pr.active.to(torch.int64)
    return _Iterate(y=x.y.addcmul(a, st.dy), s=x.s.addcmul(a, st.ds), T=T.addcmul(a, dT), L=L.addcmul(a, dL),
                    AR=x.AR.addcmul(a, st.da), GL=x.GL.addcmul(a, dGL))


def merit(sys: ReducedSystem, y: Tensor, s: Tensor, T: Tensor, L: Tensor, hscale: Tensor, qscale: Tensor
           ) -> Tensor:
    """``[B]`` exact ``max(‖a - h + t‖∞ / hs, max(‖r_y‖∞, ‖r_s‖∞) / qs, tᵀλ / cost)`` at an iterate."""
    ry, rs, ar = kkt_residuals(sys, y, s, L)
    Qy = sys.qmv(y)
    cost = (0.5 * (y * Qy).sum(-1) + (sys.qN * y).sum(-1).abs() + (sys.c1s * s).sum(-1).abs()
            + 0.5 * (sys.c2s * s * s).sum(-1)).clamp_min(1.0)
    return torch.maximum(torch.maximum(amax(ar + T) / hscale, torch.maximum(amax(ry), amax(rs)) / qscale),
                         (T * L).sum(-1) / cost)
