"""Per-QP solve time of the QP backends on the DMPC size family (``pytest -m bench tests/benchmarks``).

Problems: ``n = 54`` plan variables, ``ms = 130`` soft rows (one slack each), ``mh = 96`` hard rows,
``p = 27`` equalities, i.e. 184 variables and 356 inequalities in the dense form, at batch 14 (one
swarm step) and 140. Synthetic but shaped like the DMPC QP: a well-conditioned dense ``Q``
(eigenvalues in [1, ~5]), rows touching 6 consecutive plan variables, slack linear costs 1e3–1e4,
feasible by construction, ~10 % of the soft rows violated at the feasible point. Every backend is
compared with a tight Clarabel reference (tol 1e-12). With slack costs this large the objective is
O(1e3–1e5) and a relative gap of 1e-10 already allows ‖Δx‖ ≈ 1e-4–1e-3 (strong convexity ≈ 0.5 only
bounds ‖Δx‖² by 4·Δf), so the assertion is a sanity bound (1e-2), and the errors are reported.

Each test stores ``per_qp_ms``, the error and the thread count in ``benchmark.extra_info``; a table
with the speed-up over qpth (same session, same machine) prints at the end of the module. Torch's
thread count is left alone (raising it with ``torch.set_num_threads`` hangs batched LU in this
torch build, see :mod:`swarmcast.qp.qpth_backend`); run with ``OMP_NUM_THREADS=1`` for one thread.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Iterator

import pytest
import torch

from swarmcast.qp import QPSolution, SoftQP, solve, solve_soft

F64 = torch.float64
BACKENDS = ["piqp", "clarabel", "qpth"]
if importlib.util.find_spec("swarmcast.qp.condensed.solver") is not None:
    BACKENDS.append("condensed")
BATCHES = [14, 140]
ROUNDS = {"qpth": {14: 2, 140: 1}}  # qpth is ~0.4 s per QP: one round at batch 140
DEFAULT_ROUNDS = 5


def dmpc_like(batch: int, seed: int = 0, n: int = 54, ms: int = 130, mh: int = 96, p: int = 27,
              row_nnz: int = 6, violated: float = 0.1) -> SoftQP:
    """A feasible DMPC-sized :class:`SoftQP` with sparse rows and a well-conditioned ``Q``.

    A fraction ``violated`` of the soft rows is violated at the feasible point ``w0`` (collisions
    are the exception in a swarm), so a few slacks end up positive at the optimum.
    """
    gen = torch.Generator().manual_seed(seed)

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen, dtype=F64)

    def rand(*shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=gen, dtype=F64)

    def sparse_rows(rows: int) -> torch.Tensor:
        start = torch.randint(0, n - row_nnz + 1, (batch, rows, 1), generator=gen)
        cols = torch.arange(n).view(1, 1, n)
        return randn(batch, rows, n) * ((cols >= start) & (cols < start + row_nnz))

    def mv(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return (M @ v.unsqueeze(-1)).squeeze(-1)

    L = randn(batch, n, n)
    Q = L @ L.mT / (4 * n) + torch.eye(n, dtype=F64)
    w0 = randn(batch, n)
    G, F, A = sparse_rows(mh), sparse_rows(ms), sparse_rows(p)
    return SoftQP(
        Q=Q, q=10 * randn(batch, n), G=G, h=mv(G, w0) + rand(batch, mh) + 0.1, F=F,
        g=mv(F, w0) + torch.where(rand(batch, ms) < violated, -rand(batch, ms), 0.1 + rand(batch, ms)),
        slack_linear=1e3 + 9e3 * rand(batch, ms),
        slack_quadratic=0.5 + 5 * rand(batch, ms), A=A, b=mv(A, w0),
    )


@pytest.fixture(scope="module")
def problems() -> dict[int, tuple[SoftQP, tuple[torch.Tensor, ...], QPSolution]]:
    out = {}
    for batch in BATCHES:
        qp = dmpc_like(batch, seed=batch)
        dense = qp.to_dense()
        ref = solve(*dense, backend="clarabel", tol=1e-12, max_iter=400)
        assert bool(ref.ok.all()), ref.message
        out[batch] = (qp, dense, ref)
    return out


@pytest.fixture(scope="module")
def results(request: pytest.FixtureRequest) -> Iterator[dict[tuple[str, int], dict[str, float]]]:
    table: dict[tuple[str, int], dict[str, float]] = {}
    yield table
    lines = [f"QP backends, DMPC size family (torch threads {torch.get_num_threads()}):",
             f"{'backend':>10} {'batch':>6} {'ms/QP':>9} {'vs qpth':>8} {'max|dx|':>9} {'obj rel':>9} "
             f"{'solved':>7}"]
    for (backend, batch), row in sorted(table.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        qpth = table.get(("qpth", batch))
        speedup = f"{qpth['per_qp_ms'] / row['per_qp_ms']:7.1f}x" if qpth else "      -"
        lines.append(f"{backend:>10} {batch:>6} {row['per_qp_ms']:9.2f} {speedup:>8} "
                     f"{row['max_abs_err']:9.1e} {row['obj_rel_err']:9.1e} {row['solved']:7.0%}")
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled():
        print("\n" + "\n".join(lines))


@pytest.mark.bench
@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_qp_backend_time(benchmark, backend: str, batch: int, problems, results) -> None:
    qp, dense, ref = problems[batch]
    run: Callable[[], QPSolution]
    if backend == "condensed":
        def run() -> QPSolution:
            return solve_soft(qp, backend="condensed")
    else:
        def run() -> QPSolution:
            return solve(*dense, backend=backend)

    rounds = ROUNDS.get(backend, {}).get(batch, DEFAULT_ROUNDS)
    start = time.perf_counter()
    sol = benchmark.pedantic(run, rounds=rounds, iterations=1)
    wall = (time.perf_counter() - start) / rounds
    seconds = benchmark.stats.stats.median if benchmark.stats is not None else wall
    err = float((sol.x - ref.x).abs().max())
    obj_err = float(((sol.objective - ref.objective).abs() / (1 + ref.objective.abs())).max())
    row = {"per_qp_ms": 1e3 * seconds / batch, "max_abs_err": err, "obj_rel_err": obj_err,
           "solved": float(sol.ok.double().mean())}
    benchmark.extra_info.update(row, batch=batch, backend=backend, threads=torch.get_num_threads())
    results[(backend, batch)] = row
    assert bool(sol.ok.all()), sol.message[:5]
    assert err <= 1e-2 and obj_err <= 1e-8
