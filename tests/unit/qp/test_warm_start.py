"""Warm starts of the condensed solver (:mod:`swarmcast.qp.condensed.warm`): agreement with cold solves on a
recorded closed-loop DMPC QP sequence, gradients of warm-accepted solves (against cold and finite
differences), the fallback on a wrong active set, injected bad warm points, shape changes, the
gathered polish against the full one, and the warm-started interior point of the fallback."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
import torch

from swarmcast.qp import SoftQP
from swarmcast.qp.condensed import warm as warm_module
from swarmcast.qp.condensed.solver import solve_structured
from swarmcast.qp.condensed.warm import WarmStart

FIELDS = [f.name for f in dataclasses.fields(SoftQP)]
MH = 96  # hard rows of the DMPC QP


def take(qp: SoftQP, idx: list[int] | slice) -> SoftQP:
    return SoftQP(*(getattr(qp, f)[idx] for f in FIELDS))


def take_warm(ws: WarmStart, idx: list[int] | slice) -> WarmStart:
    return WarmStart(ws.x[idx], ws.ineq_dual[idx], ws.active[idx], ws.usable[idx])


@pytest.fixture(scope="module")
def sequence(one_thread):
    """``[(qp, cold solution)]`` of 14 consecutive closed-loop steps of two tiny-preset oracle scenarios
    (every drone's DMPC QP, solved cold), starting at step 4."""
    from swarmcast.data.simulate import oracle_rollout
    from swarmcast.data.simulate_config import SimulateConfig
    from swarmcast.sim.scenario import sample_scenarios
    from swarmcast_plugins.controllers import dmpc as dmpc_module

    cfg = SimulateConfig()
    cfg.scenario = type(cfg.scenario)(n_agents_range=(6, 8))
    env, policy = oracle_rollout(cfg, sample_scenarios([11, 12], cfg.scenario), 100)
    ctl = next(m for m in policy.modules() if isinstance(m, dmpc_module.DMPC))
    ctl.warm_start = False
    recorded = []
    real = dmpc_module.solve_soft

    def recording(qp, **kw):
        sol = real(qp, **kw)
        recorded.append((qp, sol))
        return sol

    td = env.reset()
    mp = pytest.MonkeyPatch()
    mp.setattr(dmpc_module, "solve_soft", recording)
    try:
        with torch.no_grad():
            for _ in range(18):
                _, td = env.step_and_maybe_reset(policy(td))
    finally:
        mp.undo()
    return recorded[4:]


def soft_active(sol) -> torch.Tensor:
    """``[B]`` True where some soft row of the solution is active (its slack's bound is not)."""
    ms = (sol.ineq_dual.shape[-1] - MH) // 2
    return (sol.ineq_dual[:, MH : MH + ms] > 1e-7).any(-1)


def test_warm_agrees_with_cold_on_a_recorded_closed_loop(sequence):
    accepted = soft_on = soft_off = 0
    total = 0
    for (_, prev), (qp, cold) in itertools.pairwise(sequence):
        warm = solve_structured(qp, warm_start=WarmStart.from_solution(prev))
        assert warm.ok.all() and cold.ok.all()
        assert warm.warm is not None and warm.warm.dtype == torch.bool
        scale = 1.0 + cold.objective.abs()
        # The solver's tolerance: relative gap 100·tol on the polished answers (objective), and the
        # plan itself (x) to 1e-4 m in the worst, weakly curved direction.
        assert ((warm.objective - cold.objective).abs() <= 1e-7 * scale).all()
        assert (warm.x - cold.x).abs().max() <= 1e-4
        assert (warm.iterations[warm.warm] == 0).all()
        assert (warm.primal_residual[warm.warm] <= 1e-8).all()
        act = soft_active(cold)
        accepted += int(warm.warm.sum())
        soft_on += int((warm.warm & act).sum())
        soft_off += int((warm.warm & ~act).sum())
        total += qp.batch
    assert accepted >= 0.5 * total
    assert soft_on > 0 and soft_off > 0  # both kinds of QP were answered warm


def _with_grad(qp: SoftQP, names: tuple[str, ...]) -> tuple[SoftQP, dict[str, torch.Tensor]]:
    leaves = {n: getattr(qp, n).detach().clone().requires_grad_(True) for n in names}
    return dataclasses.replace(qp, **leaves), leaves


def test_gradients_of_a_warm_accepted_solve_match_cold_and_finite_differences(sequence):
    qp, cold = sequence[6]
    idx = torch.nonzero(soft_active(cold)).flatten()[:3].tolist() or [0, 1, 2]
    qp, cold_sol = take(qp, idx), None
    ws = WarmStart.from_solution(solve_structured(qp))
    weights = torch.randn(qp.batch, qp.n_variables, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    grads = {}
    for mode in ("cold", "warm"):
        qpg, leaves = _with_grad(qp, ("q", "g", "h"))
        sol = solve_structured(qpg, warm_start=ws if mode == "warm" else None)
        if mode == "warm":
            assert sol.warm.all()
        else:
            cold_sol = sol
        (sol.x * weights).sum().backward()
        grads[mode] = {n: t.grad.clone() for n, t in leaves.items()}
    for n in ("q", "g", "h"):
        assert torch.allclose(grads["warm"][n], grads["cold"][n], atol=1e-7, rtol=1e-6), n
    # Central finite differences of the warm-started solve on a few entries of q and g.
    eps = 1e-6
    for name, (b, j) in (("q", (0, 5)), ("q", (1, 30)), ("g", (0, 0)), ("g", (2, 70))):
        vals = []
        for sign in (1.0, -1.0):
            t = getattr(qp, name).clone()
            t[b, j] += sign * eps
            sol = solve_structured(dataclasses.replace(qp, **{name: t}), warm_start=ws)
            assert sol.warm.all()
            vals.append(float((sol.x * weights).sum()))
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert fd == pytest.approx(float(grads["warm"][name][b, j]), rel=1e-4, abs=1e-6), (name, b, j)
    assert cold_sol is not None and cold_sol.ok.all()


def test_a_changed_active_set_falls_back_to_the_interior_point(sequence):
    qp, cold = sequence[5]
    ws = WarmStart.from_solution(cold)
    # Every soft row forced active (most are inactive: their slack's bound is the active one).
    wrong = ws.active.clone()
    ms = qp.n_soft
    wrong[:, MH : MH + ms] = True
    wrong[:, MH + ms :] = False
    bad = dataclasses.replace(ws, active=wrong)
    sol = solve_structured(qp, warm_start=bad, warm_rounds=1)
    assert not sol.warm.any()
    assert sol.ok.all() and (sol.iterations > 0).all()
    assert (sol.x - cold.x).abs().max() <= 1e-4
    # The correct guess on the same problem is accepted.
    assert solve_structured(qp, warm_start=ws).warm.all()


def test_an_injected_infeasible_or_non_optimal_warm_point_is_caught(sequence, monkeypatch):
    qp, cold = sequence[5]
    ws = WarmStart.from_solution(cold)
    # Infeasible: no row active (the unconstrained minimiser violates the hard and soft rows).
    empty = dataclasses.replace(ws, active=torch.zeros_like(ws.active))
    sol = solve_structured(qp, warm_start=empty, warm_rounds=1)
    assert not sol.warm.any() and sol.ok.all()
    # NaN in the carried point: that sample is solved cold.
    nan = dataclasses.replace(ws, x=ws.x.clone())
    nan.x[0, 3] = float("nan")
    sol = solve_structured(qp, warm_start=nan)
    assert not bool(sol.warm[0]) and bool(sol.warm[1:].all()) and bool(sol.ok.all())
    # A point the active-set solve claims but which is not optimal (moved off the solution): the
    # exact residual check rejects it, and the cold answer is returned.
    real = warm_module.polish_gathered

    def lying_polish(*args, **kwargs):
        y, s, T, L, ok = real(*args, **kwargs)
        return y + 1e-3, s, T, L, torch.ones_like(ok)

    monkeypatch.setattr(warm_module, "polish_gathered", lying_polish)
    sol = solve_structured(qp, warm_start=ws)
    assert not sol.warm.any() and sol.ok.all()
    assert ((sol.objective - cold.objective).abs() <= 1e-7 * (1 + cold.objective.abs())).all()


def test_a_warm_start_of_another_shape_falls_back_to_cold(sequence):
    qp, cold = sequence[5]
    ws = WarmStart.from_solution(cold)
    # Another batch size (a drone left the swarm).
    sol = solve_structured(take(qp, slice(1, None)), warm_start=ws)
    assert not sol.warm.any() and sol.ok.all()
    assert (sol.x - cold.x[1:]).abs().max() <= 1e-4
    # Another number of soft rows (a neighbour slot fewer): the rows of the last soft rows dropped.
    ms = qp.n_soft
    fewer = dataclasses.replace(qp, F=qp.F[:, :-16], g=qp.g[:, :-16], slack_linear=qp.slack_linear[:, :-16],
                                slack_quadratic=qp.slack_quadratic[:, :-16])
    sol = solve_structured(fewer, warm_start=ws)
    assert not sol.warm.any() and sol.ok.all()
    assert fewer.n_soft == ms - 16


def test_from_solution_marks_failed_samples_unusable(sequence):
    _, cold = sequence[0]
    failed = dataclasses.replace(cold, status=cold.status.clone())
    failed.status[0] = 1
    ws = WarmStart.from_solution(failed)
    assert not bool(ws.usable[0]) and bool(ws.usable[1:].all())
    with pytest.raises(ValueError, match="ineq_dual"):
        WarmStart.from_solution(dataclasses.replace(cold, ineq_dual=None))


def _reduced(qp: SoftQP):
    from swarmcast.qp.condensed.interior_point import problem_scales
    from swarmcast.qp.condensed.reduction import reduce_softqp

    sys, status, _ = reduce_softqp(qp, 1e-10)
    hscale, qscale, kappa = problem_scales(sys)
    return sys, status, kappa, 1e-9 * torch.stack([hscale, qscale, qscale], -1)


def test_the_gathered_polish_gives_the_full_polish_answers(sequence):
    """Every round on the soft rows the guess can move only: the same accepted samples and the same
    points as the polish over every row, on the recorded closed loop (guesses right and wrong)."""
    from swarmcast.qp.condensed.system import polish
    from swarmcast.qp.condensed.warm import _scaled, polish_gathered

    compared = accepted = 0
    for (_, prev), (qp, _) in itertools.pairwise(sequence[:8]):
        ws = WarmStart.from_solution(prev)
        sys, _, kappa, tol = _reduced(qp)
        y, s, L = _scaled(sys, ws.x, ws.ineq_dual)
        full = polish(sys, y, s, torch.zeros_like(L), L, kappa, tol, rounds=3, active=ws.active)
        gathered = polish_gathered(sys, y, s, L, ws.active, kappa, tol, rounds=3)
        assert torch.equal(full[4], gathered[4])
        ok = full[4]
        for a, b in zip(full[:4], gathered[:4], strict=True):
            assert (a[ok] - b[ok]).abs().max() <= 1e-9 * (1 + a[ok].abs().max())
        compared += qp.batch
        accepted += int(ok.sum())
    assert 0 < accepted < compared  # some guesses right, some wrong


def test_a_soft_row_the_guess_dropped_enters_the_next_gathered_round(sequence):
    """A guess that misses an active soft row (the gathered round does not carry it) is rejected by
    the full-row check and repaired by the active-set correction over every row."""
    from swarmcast.qp.condensed.warm import _scaled, polish_gathered

    qp, cold = sequence[5]
    idx = torch.nonzero(soft_active(cold)).flatten()[:4].tolist()
    assert idx, "the recorded sequence has QPs with an active soft row"
    qp, cold = take(qp, idx), take_solution(cold, idx)
    ws = WarmStart.from_solution(cold)
    ms = qp.n_soft
    missing = ws.active.clone()
    missing[:, MH : MH + ms] = False  # every soft row inactive, every slack at its bound
    missing[:, MH + ms :] = True
    sys, _, kappa, tol = _reduced(qp)
    y, s, L = _scaled(sys, ws.x, ws.ineq_dual)
    one = polish_gathered(sys, y, s, L, missing, kappa, tol, rounds=1)
    assert not one[4].any()
    three = polish_gathered(sys, y, s, L, missing, kappa, tol, rounds=3)
    assert three[4].any()
    right = polish_gathered(sys, y, s, L, ws.active, kappa, tol, rounds=1)
    ok = three[4]
    assert (three[0][ok] - right[0][ok]).abs().max() <= 1e-8 * (1 + right[0].abs().max())


def take_solution(sol, idx):
    return dataclasses.replace(sol, **{f.name: getattr(sol, f.name)[idx] for f in dataclasses.fields(sol)
                                       if isinstance(getattr(sol, f.name), torch.Tensor)})


def test_a_rejected_guess_restarts_the_interior_point_from_the_warm_point(sequence):
    """The fallback's interior point starts from the previous solution (lifted into the interior):
    the same answers as a cold start in fewer iterations; ``warm_interior: 0`` is the cold start."""
    totals = {0.0: 0, 0.3: 0}
    for (_, prev), (qp, cold) in itertools.pairwise(sequence[:8]):
        ws = WarmStart.from_solution(prev)
        # warm_rounds=1 and a wrong guess on every sample: all of them go to the interior point.
        wrong = ws.active.clone()
        wrong[:, MH : MH + qp.n_soft] = True
        wrong[:, MH + qp.n_soft :] = False
        bad = dataclasses.replace(ws, active=wrong)
        for theta in totals:
            sol = solve_structured(qp, warm_start=bad, warm_rounds=1, warm_interior=theta)
            assert not sol.warm.any() and sol.ok.all()
            assert ((sol.objective - cold.objective).abs() <= 1e-7 * (1 + cold.objective.abs())).all()
            totals[theta] += int(sol.iterations.sum())
        if not totals[0.0]:
            continue
    cold_its = sum(int(c.iterations.sum()) for (_, c) in sequence[1:8])
    assert totals[0.0] == cold_its
    assert totals[0.3] < 0.8 * totals[0.0]


def test_a_warm_interior_start_that_does_not_finish_is_rerun_cold(sequence):
    """With a budget too small to finish from the warm point (a far-off previous solution), the cold
    rerun still solves every sample."""
    qp, _ = sequence[6]
    _, other = sequence[0]
    ws = WarmStart.from_solution(other)
    far = dataclasses.replace(ws, x=ws.x + 5.0, ineq_dual=ws.ineq_dual * 50 + 10,
                              active=torch.zeros_like(ws.active))
    sol = solve_structured(qp, warm_start=far, warm_rounds=1, warm_interior=1e-9)
    assert sol.ok.all() and not sol.warm.any()
    # Those samples used the whole budget (40) from the warm point, then the cold iterations on top.
    assert (sol.iterations > 40).any()
    assert (sol.x - solve_structured(qp).x).abs().max() <= 1e-4
