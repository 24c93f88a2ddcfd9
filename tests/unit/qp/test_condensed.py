"""Tests of the condensed QP backend (:mod:`swarmcast.qp.condensed.solver`): accuracy against Clarabel,
degenerate and empty structure, implicit gradients against finite differences and qpth, the dense
entry point and structure detection, and per-sample statuses on bad inputs."""

from __future__ import annotations

import dataclasses
import functools
import importlib.util

import pytest
import torch

from swarmcast.qp import QPStatus, SoftQP, solve, solve_soft
from swarmcast.qp.condensed.detect import detect_structure
from swarmcast.qp.condensed.solver import from_dense, solve_dense, solve_structured

F64 = torch.float64
FIELDS = [f.name for f in dataclasses.fields(SoftQP)]


def take(qp: SoftQP, idx: list[int] | slice) -> SoftQP:
    """The sub-batch ``idx`` of ``qp``."""
    return SoftQP(*(getattr(qp, f)[idx] for f in FIELDS))


def materialise(qp: SoftQP) -> SoftQP:
    """Contiguous copies of every field (no shared, expanded tensors)."""
    return SoftQP(*(getattr(qp, f).clone().contiguous() for f in FIELDS))


@functools.cache
def _dmpc_matrices():
    from swarmcast.dmpc.problem import DMPCConfig, DMPCMatrices

    return DMPCMatrices.from_config(DMPCConfig())


def dmpc_qps(batch: int, seed: int) -> SoftQP:
    """Real DMPC QPs (n=54, ms=130, mh=96, p=27) from the builder, with varied speeds, goals,
    pinned accelerations and some empty (padded) neighbour slots."""
    from swarmcast.dmpc.problem import build_dmpc_qp, example_inputs

    inputs = example_inputs(batch=batch, seed=seed)
    gen = torch.Generator().manual_seed(1000 + seed)

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=gen, dtype=F64)

    # Pinned velocities near the 1.5 m/s bound make dynamic-feasibility rows active.
    vel = uniform(-1.4, 1.4, batch, 3)
    acc = uniform(-0.8, 0.8, batch, 3)
    times = 0.2 * torch.arange(16, dtype=F64)[None, :, None]
    direction = torch.nn.functional.normalize(torch.randn(batch, 3, generator=gen, dtype=F64), dim=-1)
    inputs = dataclasses.replace(
        inputs,
        vel=vel,
        reference=torch.stack([inputs.pos, vel, acc], dim=1),
        own_plan=inputs.pos[:, None, :] + vel[:, None, :] * times,
        neighbour_valid=torch.rand(inputs.neighbour_valid.shape, generator=gen) > 0.25,
        goal=inputs.pos + direction * uniform(1.0, 18.0, batch, 1),
    )
    qp, _ = build_dmpc_qp(inputs, _dmpc_matrices())
    return qp


def clarabel(qp: SoftQP, tol: float = 1e-10):
    ref = solve_soft(qp, backend="clarabel", tol=tol, max_iter=400)
    assert bool(ref.ok.all()), ref.message
    return ref


def assert_solved(sol, qp: SoftQP, ref=None, tol_x: float = 1e-6, tol_res: float = 1e-7) -> None:
    assert sol.status.tolist() == [int(QPStatus.SOLVED)] * qp.batch, sol.message
    assert float(sol.primal_residual.max()) <= tol_res
    assert float(sol.dual_residual.max()) <= tol_res
    if ref is not None:
        assert float((sol.x - ref.x).abs().max()) <= tol_x


# --------------------------------------------------------------------------------------------------
# Accuracy


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_instances_match_clarabel(seed: int) -> None:
    qp = SoftQP.random(batch=8, n=12, mh=8, ms=15, p=3, seed=seed)
    sol = solve_structured(qp)
    assert_solved(sol, qp, clarabel(qp))
    assert torch.allclose(sol.objective, qp.objective(sol.x), rtol=0, atol=1e-12)
    assert bool((sol.iterations > 0).all()) and bool((sol.iterations <= 40).all())


def test_dmpc_instances_match_clarabel_and_hit_hard_bounds() -> None:
    qp = dmpc_qps(batch=10, seed=3)
    sol = solve_structured(qp)
    ref = clarabel(qp)
    assert_solved(sol, qp, ref)
    rel_obj = (sol.objective - ref.objective).abs() / (1 + ref.objective.abs())
    assert float(rel_obj.max()) <= 1e-10
    # Active dynamic bounds: exactly tight where the multiplier is positive, and the same rows as Clarabel.
    w = sol.x[:, : qp.n_plan]
    slack = qp.h - (qp.G @ w.unsqueeze(-1)).squeeze(-1)
    lam = sol.ineq_dual[:, : qp.n_hard]
    active = lam > 1e-6
    assert int(active.sum()) > 0
    assert float(slack[active].abs().max()) <= 1e-9
    assert bool((slack >= -1e-9).all()) and bool((lam >= 0).all())
    ref_slack = qp.h - (qp.G @ ref.x[:, : qp.n_plan].unsqueeze(-1)).squeeze(-1)
    assert float(ref_slack[active].abs().max()) <= 1e-6


def test_degenerate_duplicated_and_padded_rows() -> None:
    base = SoftQP.random(batch=4, n=10, mh=6, ms=8, p=2, seed=5)
    f = {name: getattr(base, name) for name in FIELDS}
    # Duplicate every hard row and two soft rows; add two padded soft rows (F = 0, g = 1).
    f["G"], f["h"] = torch.cat([f["G"], f["G"]], 1), torch.cat([f["h"], f["h"]], 1)
    dup = [0, 3]
    pad_F = torch.zeros(4, 2, 10, dtype=F64)
    f["F"] = torch.cat([f["F"], f["F"][:, dup], pad_F], 1)
    f["g"] = torch.cat([f["g"], f["g"][:, dup], torch.ones(4, 2, dtype=F64)], 1)
    for name in ("slack_linear", "slack_quadratic"):
        f[name] = torch.cat([f[name], f[name][:, dup], f[name][:, :2]], 1)
    qp = SoftQP(**f)
    sol = solve_structured(qp)
    ref = clarabel(qp)
    assert_solved(sol, qp, ref)
    # Duplicated hard rows and padded soft rows leave the optimum alone (duplicated soft rows do not:
    # each copy is penalised); padded slacks are 0 and their s ≥ 0 rows carry the whole c₁.
    n_soft = base.n_soft + len(dup)
    plain = dataclasses.replace(qp, G=base.G, h=base.h, F=f["F"][:, :n_soft], g=f["g"][:, :n_soft],
                                slack_linear=f["slack_linear"][:, :n_soft],
                                slack_quadratic=f["slack_quadratic"][:, :n_soft])
    w_ref = solve_structured(plain).x[:, : base.n_plan]
    assert float((sol.x[:, : qp.n_plan] - w_ref).abs().max()) <= 1e-8
    assert float(sol.x[:, -2:].abs().max()) <= 1e-12
    lam_pad = sol.ineq_dual[:, -2:]
    assert torch.allclose(lam_pad, f["slack_linear"][:, -2:], rtol=1e-9, atol=1e-9)


def test_empty_and_all_padded_neighbour_rows() -> None:
    hard = SoftQP.random(batch=3, n=9, mh=6, ms=0, p=2, seed=7)
    assert hard.n_soft == 0
    sol = solve_structured(hard)
    assert_solved(sol, hard, clarabel(hard))
    padded = dataclasses.replace(
        hard, F=torch.zeros(3, 5, 9, dtype=F64), g=torch.ones(3, 5, dtype=F64),
        slack_linear=torch.full((3, 5), 1e4, dtype=F64), slack_quadratic=torch.full((3, 5), 200.0, dtype=F64))
    sol_pad = solve_structured(padded)
    assert_solved(sol_pad, padded)
    assert float((sol_pad.x[:, :9] - sol.x).abs().max()) <= 1e-9
    assert float(sol_pad.x[:, 9:].abs().max()) <= 1e-12


def test_only_equalities_and_no_constraints() -> None:
    qp = SoftQP.random(batch=2, n=5, mh=0, ms=0, p=2, seed=8)
    sol = solve_structured(qp)
    assert_solved(sol, qp)
    Q, q, A, b = qp.Q, qp.q, qp.A, qp.b
    K = torch.cat([torch.cat([Q, A.mT], -1), torch.cat([A, torch.zeros(2, 2, 2, dtype=F64)], -1)], -2)
    exact = torch.linalg.solve(K, torch.cat([-q, b], -1))
    assert float((sol.x - exact[:, :5]).abs().max()) <= 1e-10
    free = dataclasses.replace(qp, A=qp.A[:, :0], b=qp.b[:, :0])
    sol_free = solve_structured(free)
    assert float((sol_free.x + torch.linalg.solve(Q, q)).abs().max()) <= 1e-10


def test_shared_and_materialised_data_agree() -> None:
    qp = dmpc_qps(batch=3, seed=4)  # Q, G, A and the slack costs are expanded views
    assert qp.Q.stride(0) == 0 and qp.G.stride(0) == 0
    a, b = solve_structured(qp), solve_structured(materialise(qp))
    assert float((a.x - b.x).abs().max()) <= 1e-9
    assert a.status.tolist() == b.status.tolist()


def test_batching_chunking_and_retries_do_not_change_answers() -> None:
    qp = dmpc_qps(batch=4, seed=6)
    alone = torch.cat([solve_structured(take(qp, [i])).x for i in range(qp.batch)])
    # Small chunks, a check every 2 iterations (compaction), an early polish that is rejected for
    # sample 3 (which then resumes the interior point), and no checks at all: same optimum each time.
    for options in ({}, {"chunk_size": 2, "check_every": 2}, {"polish_at": 0.1},
                    {"check_every": 0, "max_iter": 20}):
        sol = solve_structured(qp, **options)
        assert bool(sol.ok.all()), (options, sol.message)
        assert float((sol.x - alone).abs().max()) <= 1e-8, options


# --------------------------------------------------------------------------------------------------
# Gradients


def _fd_check(qp: SoftQP, names: list[str], probes: int = 4, eps: float = 1e-6, seed: int = 0) -> None:
    """Implicit gradients of ``⟨v, z⟩`` against central differences of the solver itself.

    Samples are solved independently, so every perturbed copy goes into one batched solve.
    """
    gen = torch.Generator().manual_seed(seed)
    base = {name: getattr(qp, name).clone().contiguous() for name in FIELDS}
    v = torch.randn(qp.batch, qp.n_variables, generator=gen, dtype=F64)
    leaves = {name: t.clone().requires_grad_(name in names) for name, t in base.items()}
    sol = solve_structured(SoftQP(**leaves))
    assert bool(sol.ok.all()), sol.message
    (sol.x * v).sum().backward()
    picks: dict[str, torch.Tensor] = {}
    for name in names:
        grad = leaves[name].grad.reshape(-1)
        big = torch.nonzero(grad.abs() > 1e-6 * grad.abs().max()).flatten()
        assert len(big), f"{name}: the gradient vanishes, pick an instance where it does not"
        picks[name] = torch.cat([big[torch.randint(len(big), (probes,), generator=gen)],
                                 torch.randint(grad.numel(), (1,), generator=gen)])
    copies, samples = [], []
    for name, pick in picks.items():
        per_sample = base[name][0].numel()
        for i in pick.tolist():
            for step in (eps, -eps):
                b = i // per_sample
                data = {k: t[b : b + 1].clone() for k, t in base.items()}
                data[name].view(-1)[i - b * per_sample] += step
                if name == "Q":  # Q must stay symmetric: perturb its mirror entry too
                    r, c = divmod(i - b * per_sample, data[name].shape[-1])
                    if r != c:
                        data[name][0, c, r] += step
                copies.append(data)
                samples.append(b)
    batch = SoftQP(**{k: torch.cat([c[k] for c in copies]) for k in FIELDS})
    perturbed = solve_structured(batch)
    assert bool(perturbed.ok.all()), perturbed.message
    losses = (perturbed.x * v[samples]).sum(-1).view(-1, 2)
    fd_all = (losses[:, 0] - losses[:, 1]) / (2 * eps)
    start = 0
    for name, pick in picks.items():
        fd = fd_all[start : start + len(pick)]
        start += len(pick)
        an = leaves[name].grad.reshape(-1)[pick]
        if name == "Q":  # a symmetric step moves Q_rc and Q_cr: the derivative is their gradients' sum
            grad = leaves[name].grad
            n = grad.shape[-1]
            for k, i in enumerate(pick.tolist()):
                b, (r, c) = i // (n * n), divmod(i % (n * n), n)
                if r != c:
                    an[k] = an[k] + grad[b, c, r]
        rel = float((fd - an).abs().max() / fd.abs().max())
        assert rel <= 1e-4, f"{name}: relative error {rel:.2e}"


def test_gradients_match_finite_differences_random() -> None:
    qp = SoftQP.random(batch=2, n=8, mh=5, ms=9, p=2, seed=3)
    _fd_check(qp, ["q", "h", "g", "F", "b", "A", "G", "Q", "slack_linear", "slack_quadratic"])


def test_gradients_match_finite_differences_dmpc() -> None:
    # Seed 3, sample 1 has active dynamic bounds, so ∂/∂h is not zero.
    # Data entries are O(1–1e3) and the solution is accurate to ~1e-10: a step of 1e-4 keeps the
    # difference quotient's rounding noise well below the 1e-4 tolerance.
    _fd_check(materialise(take(dmpc_qps(batch=2, seed=3), [1])), ["q", "h", "g", "F", "b"], probes=3, eps=1e-4)


def test_gradients_are_zero_for_failed_samples() -> None:
    qp = materialise(SoftQP.random(batch=3, n=6, mh=4, ms=5, p=2, seed=9))
    qp.q[1, 0] = float("nan")
    q = qp.q.clone().requires_grad_(True)
    h = qp.h.clone().requires_grad_(True)
    sol = solve_structured(dataclasses.replace(qp, q=q, h=h))
    assert sol.status.tolist() == [0, int(QPStatus.INVALID_INPUT), 0]
    sol.x.sum().backward()
    assert bool(torch.isfinite(q.grad).all()) and float(q.grad[1].abs().max()) == 0.0
    assert float(h.grad[1].abs().max()) == 0.0 and float(q.grad[0].abs().max()) > 0.0


@pytest.mark.skipif(importlib.util.find_spec("swarmcast.qp.qpth_backend") is None,
                    reason="swarmcast.qp.qpth_backend is not available in this checkout")
def test_gradients_match_qpth() -> None:
    qp = SoftQP.random(batch=3, n=6, mh=4, ms=5, p=2, seed=11)
    dense = [t.clone() for t in qp.to_dense()]
    v = torch.randn(3, qp.n_variables, generator=torch.Generator().manual_seed(0), dtype=F64)
    grads = {}
    for backend in ("condensed", "qpth"):
        leaves = [t.clone().requires_grad_(True) for t in dense]
        sol = solve(*leaves, backend=backend)
        assert bool(sol.ok.all()), sol.message
        (sol.x * v).sum().backward()
        grads[backend] = [t.grad for t in leaves]
    # qpth stops at ~1e-8 relative accuracy, so its gradients agree to a few 1e-6 (observed ~1e-7).
    for name, ours, theirs in zip("QqGhAb", grads["condensed"], grads["qpth"], strict=True):
        rel = float((ours - theirs).abs().max() / theirs.abs().max())
        assert rel <= 1e-4, f"d/d{name}: relative difference {rel:.2e}"


# --------------------------------------------------------------------------------------------------
# Dense entry point and structure detection


def test_dense_solve_equals_structured_solve() -> None:
    qp = SoftQP.random(batch=4, n=8, mh=5, ms=10, p=2, seed=3)
    s1, s2 = solve_structured(qp), solve_dense(*qp.to_dense())
    assert float((s1.x - s2.x).abs().max()) <= 1e-12
    assert float((s1.ineq_dual - s2.ineq_dual).abs().max()) <= 1e-10
    assert float((s1.eq_dual - s2.eq_dual).abs().max()) <= 1e-10
    assert float((s1.objective - s2.objective).abs().max()) <= 1e-9
    assert s2.status.tolist() == [0] * 4 and float(s2.dual_residual.max()) <= 1e-9
    s3 = solve_dense(*qp.to_dense(), structure="none")  # every row hard: same optimum
    assert float((s1.x - s3.x).abs().max()) <= 1e-9


def test_dense_gradients_match_finite_differences() -> None:
    qp = SoftQP.random(batch=2, n=6, mh=4, ms=5, p=2, seed=4)
    dense = [t.clone() for t in qp.to_dense()]
    v = torch.randn(2, qp.n_variables, generator=torch.Generator().manual_seed(1), dtype=F64)
    leaves = [t.clone().requires_grad_(True) for t in dense]
    (solve_dense(*leaves).x * v).sum().backward()
    m_h = qp.n_hard
    nq = dense[0].shape[-1]
    # (argument, flat index): a hard row entry, a soft row's slack coefficient, h, q, Q, A, b.
    cases = [(2, 3), (2, (m_h + 1) * (6 + 5) + 6 + 1), (3, 1), (1, 2), (0, 8), (4, 3), (5, 1)]
    for arg, i in cases:
        def loss(step: float, arg: int = arg, i: int = i) -> float:
            data = [t.clone() for t in dense]
            data[arg].view(-1)[i] += step
            if arg == 0:  # Q stays symmetric: its mirror entry moves too
                r, c = divmod(i % (nq * nq), nq)
                if r != c:
                    data[0][i // (nq * nq), c, r] += step
            return float((solve_dense(*data).x * v).sum())

        fd = (loss(1e-6) - loss(-1e-6)) / 2e-6
        an = float(leaves[arg].grad.reshape(-1)[i])
        r, c = divmod(i % (nq * nq), nq)
        if arg == 0 and r != c:  # the mirror entry's gradient
            an += float(leaves[0].grad[i // (nq * nq), c, r])
        assert abs(fd - an) <= 1e-4 * max(1.0, abs(fd)), (arg, i, fd, an)


def test_from_dense_recovers_the_structure() -> None:
    qp = SoftQP.random(batch=3, n=7, mh=4, ms=6, p=2, seed=6)
    dense = qp.to_dense()
    rec = from_dense(*dense)
    assert rec is not None
    for name in FIELDS:
        assert torch.equal(getattr(rec, name), getattr(qp, name)), name
    # Scaled slack columns, permuted variables and rows, scaled rows: same structure, same optimum.
    Q, q, G, h, A, b = dense
    nz, gen = qp.n_variables, torch.Generator().manual_seed(0)
    scale = torch.ones(nz, dtype=F64)
    scale[7:] = 0.5 + torch.rand(6, generator=gen, dtype=F64)
    perm, rperm = torch.randperm(nz, generator=gen), torch.randperm(G.shape[1], generator=gen)
    Qp = (Q * scale[:, None] * scale[None, :])[:, perm][:, :, perm]
    Gp = 3.0 * (G * scale)[:, :, perm][:, rperm]
    st = detect_structure(Qp, (q * scale)[:, perm], Gp, 3.0 * h[:, rperm], (A * scale)[:, :, perm], b)
    assert st is not None and st.s_cols.numel() == 6
    sol = solve_dense(Qp, (q * scale)[:, perm], Gp, 3.0 * h[:, rperm], (A * scale)[:, :, perm], b)
    x = torch.empty_like(sol.x)
    x[:, perm] = sol.x
    assert float((x * scale - solve_structured(qp).x).abs().max()) <= 1e-9
    # A dense QP without slacks: no structure, solved with every row hard.
    plain = SoftQP.random(batch=2, n=6, mh=5, ms=0, p=1, seed=2)
    dense_plain = plain.to_dense()
    assert from_dense(*dense_plain) is None
    ref = solve(*dense_plain, backend="clarabel")
    sol_plain = solve(*dense_plain, backend="condensed")
    assert float((sol_plain.x - ref.x).abs().max()) <= 1e-6 and bool(sol_plain.ok.all())


# --------------------------------------------------------------------------------------------------
# Statuses


def test_bad_samples_get_statuses_and_the_rest_solve() -> None:
    qp = SoftQP.random(batch=7, n=8, mh=5, ms=7, p=2, seed=1)
    f = {name: getattr(qp, name).clone() for name in FIELDS}
    f["q"][1, 0] = float("nan")
    f["Q"][2] = -torch.eye(8, dtype=F64)  # non-convex
    f["A"][3, 1], f["b"][3, 1] = f["A"][3, 0], f["b"][3, 0]  # duplicated equality: rank-deficient
    f["G"][4, :2] = 0.0
    f["G"][4, 0, 0], f["G"][4, 1, 0], f["h"][4, :2] = 1.0, -1.0, -1.0  # w₀ ≤ -1 and w₀ ≥ 1
    f["G"][5, 0] = 0.0
    f["G"][5, 0, :], f["h"][5, 0] = f["A"][5, 0], f["b"][5, 0] - 1.0  # a·w ≤ b - 1 while a·w = b
    sol = solve_structured(SoftQP(**f))
    expected = [QPStatus.SOLVED, QPStatus.INVALID_INPUT, QPStatus.INVALID_INPUT, QPStatus.INVALID_INPUT,
                QPStatus.INFEASIBLE, QPStatus.INFEASIBLE, QPStatus.SOLVED]
    assert sol.status.tolist() == [int(s) for s in expected], sol.message
    assert all(sol.message[i] for i in range(1, 6)) and not sol.message[0]
    assert "rank" in sol.message[3] and "non-convex" in sol.message[2]
    assert bool(torch.isfinite(sol.x).all()) and bool(torch.isfinite(sol.ineq_dual).all())
    alone = solve_structured(SoftQP(**{k: t[[0, 6]] for k, t in f.items()}))
    assert float((alone.x - sol.x[[0, 6]]).abs().max()) <= 1e-12


def test_iteration_limit_gives_max_iter() -> None:
    qp = SoftQP.random(batch=2, n=8, mh=5, ms=7, p=2, seed=1)
    sol = solve_structured(qp, max_iter=2, polish=False)
    assert sol.status.tolist() == [int(QPStatus.MAX_ITER)] * 2
    assert bool(torch.isfinite(sol.x).all()) and sol.iterations.tolist() == [2, 2]


def test_dispatcher_options_and_dtypes() -> None:
    qp = SoftQP.random(batch=2, n=6, mh=4, ms=5, p=2, seed=0)
    via_soft = solve_soft(qp, backend="condensed")
    via_dense = solve(*qp.to_dense(), backend="condensed", check_every=0)
    assert float((via_soft.x - via_dense.x).abs().max()) <= 1e-12
    with pytest.raises(TypeError, match="unknown condensed-solver options"):
        solve_soft(qp, backend="condensed", eps=1e-3)
    with pytest.raises(ValueError, match="structure"):
        solve_dense(*qp.to_dense(), structure="guess")  # type: ignore[arg-type]
    q32 = qp.q.float().requires_grad_(True)
    sol32 = solve_structured(dataclasses.replace(qp, q=q32))
    assert sol32.x.dtype == F64 and float((sol32.x.detach() - via_soft.x).abs().max()) <= 1e-6
    sol32.x.sum().backward()
    assert q32.grad is not None and q32.grad.dtype == torch.float32
