"""Speed and accuracy of the condensed QP backend on a batch of 1400 real DMPC QPs (``make bench``).

Problems: the builder's DMPC QP (:mod:`swarmcast.dmpc.problem`; ``n = 54``, ``ms = 130``, ``mh = 96``,
``p = 27``) for 1400 drones with varied speeds, pinned accelerations, goals and empty neighbour slots.
Measured in one run: the forward and forward+backward time per QP at batch 1400 (torch threads left at
their default, and in a subprocess with one thread), PIQP on a 140-QP sub-batch (the per-QP ratio is
the speed-up), qpth forward+backward on 14 QPs, and the error against Clarabel on 20 QPs. Every number
lands in ``benchmark.extra_info``; a summary table prints at the end of the module.

The thread count of this process is never changed: with this torch build, raising it after lowering
it hangs batched LU factorisations later in the session (see :mod:`swarmcast.qp.qpth_backend`).
Running ``python tests/benchmarks/test_condensed_bench.py`` prints the single-thread timings as JSON.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest
import torch

from swarmcast.qp import SoftQP, solve, solve_soft
from swarmcast.qp.condensed.solver import solve_structured

F64 = torch.float64
BATCH, PIQP_BATCH, QPTH_BATCH, ACCURACY_BATCH = 1400, 140, 14, 20
GRAD_FIELDS = ("q", "h", "g", "F", "b")


def dmpc_batch(batch: int, seed: int = 0) -> SoftQP:
    """``batch`` DMPC QPs from the builder, diversified like a swarm mid-flight."""
    from swarmcast.dmpc.problem import DMPCConfig, DMPCMatrices, build_dmpc_qp, midflight_inputs

    qp, _ = build_dmpc_qp(midflight_inputs(batch, seed), DMPCMatrices.from_config(DMPCConfig()))
    return qp


def take(qp: SoftQP, n: int) -> SoftQP:
    return SoftQP(*(getattr(qp, f.name)[:n] for f in dataclasses.fields(SoftQP)))


def with_grad(qp: SoftQP) -> tuple[SoftQP, list[torch.Tensor]]:
    """A copy of ``qp`` whose fields in :data:`GRAD_FIELDS` are leaves that require grad."""
    leaves = {name: getattr(qp, name).clone().requires_grad_(True) for name in GRAD_FIELDS}
    return dataclasses.replace(qp, **leaves), list(leaves.values())


def forward_backward(qp: SoftQP) -> None:
    qp_g, _ = with_grad(qp)
    sol = solve_structured(qp_g)
    sol.x.sum().backward()


def best_of(fn: Callable[[], object], rounds: int) -> float:
    """Minimum wall time of ``rounds`` calls (the machine is shared: the minimum is the least noisy)."""
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def single_thread_timings(rounds: int = 3) -> dict[str, float]:
    """Per-QP milliseconds with one torch thread: forward and forward+backward at batch 1400, and PIQP
    (single-threaded itself) on the 140-QP sub-batch in the same process."""
    torch.set_num_threads(1)
    qp = dmpc_batch(BATCH)
    solve_structured(take(qp, 96))  # warm-up
    fwd = best_of(lambda: solve_structured(qp), rounds)
    fwd_bwd = best_of(lambda: forward_backward(qp), rounds)
    dense = take(qp, PIQP_BATCH).to_dense()
    piqp = best_of(lambda: solve(*dense, backend="piqp"), 2)
    fwd_ms, piqp_ms = 1e3 * fwd / BATCH, 1e3 * piqp / PIQP_BATCH
    return {"threads": 1.0, "forward_ms": fwd_ms, "forward_backward_ms": 1e3 * fwd_bwd / BATCH,
            "forward_backward_over_forward": fwd_bwd / fwd, "piqp_ms": piqp_ms, "speedup_vs_piqp": piqp_ms / fwd_ms}


@pytest.fixture(scope="module")
def qp() -> SoftQP:
    problems = dmpc_batch(BATCH)
    solve_structured(take(problems, 96))  # warm-up (first-call allocations)
    return problems


@pytest.fixture(scope="module")
def results(request: pytest.FixtureRequest) -> Iterator[dict[str, dict[str, float]]]:
    table: dict[str, dict[str, float]] = {}
    yield table
    lines = [f"condensed backend, {BATCH} DMPC QPs (torch threads {torch.get_num_threads()}):"]
    lines += [f"  {name:<28} " + "  ".join(f"{k}={v:.4g}" for k, v in row.items()) for name, row in table.items()]
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled():
        print("\n" + "\n".join(lines))


def _best(benchmark, fallback: float) -> float:
    """Fastest round: other jobs share the box and only ever add time (the median is in the stats)."""
    return benchmark.stats.stats.min if benchmark.stats is not None else fallback


@pytest.mark.bench
def test_condensed_forward(benchmark, qp: SoftQP, results) -> None:
    start = time.perf_counter()
    sol = benchmark.pedantic(lambda: solve_structured(qp), rounds=3, iterations=1)
    seconds = _best(benchmark, (time.perf_counter() - start) / 3)
    row = {"per_qp_ms": 1e3 * seconds / BATCH, "solved": float(sol.ok.double().mean()),
           "iterations_mean": float(sol.iterations.double().mean()), "iterations_max": float(sol.iterations.max()),
           "max_primal_residual": float(sol.primal_residual.max()), "max_dual_residual": float(sol.dual_residual.max())}
    # Other jobs share this 2-core box; with their load, every parallel torch op waits for a core.
    benchmark.extra_info.update(row, batch=BATCH, threads=torch.get_num_threads(), load_average=os.getloadavg())
    results["forward"] = row
    assert bool(sol.ok.all()), sol.message[:3]


@pytest.mark.bench
def test_condensed_forward_backward(benchmark, qp: SoftQP, results) -> None:
    start = time.perf_counter()
    benchmark.pedantic(lambda: forward_backward(qp), rounds=3, iterations=1)
    seconds = _best(benchmark, (time.perf_counter() - start) / 3)
    row = {"per_qp_ms": 1e3 * seconds / BATCH}
    if "forward" in results:
        row["ratio_to_forward"] = row["per_qp_ms"] / results["forward"]["per_qp_ms"]
    benchmark.extra_info.update(row, batch=BATCH, threads=torch.get_num_threads(), grad_fields=GRAD_FIELDS)
    results["forward+backward"] = row


@pytest.mark.bench
def test_condensed_versus_piqp(benchmark, qp: SoftQP, results) -> None:
    sub = take(qp, PIQP_BATCH)
    dense = sub.to_dense()
    piqp_seconds = best_of(lambda: solve(*dense, backend="piqp"), rounds=2)
    condensed_sub = best_of(lambda: solve_soft(sub, backend="condensed"), rounds=2)
    sol = benchmark.pedantic(lambda: solve(*dense, backend="piqp"), rounds=1, iterations=1)
    piqp_ms = 1e3 * piqp_seconds / PIQP_BATCH
    full_ms = results.get("forward", {}).get("per_qp_ms", float("nan"))
    row = {"piqp_per_qp_ms": piqp_ms, "condensed_per_qp_ms_at_140": 1e3 * condensed_sub / PIQP_BATCH,
           "condensed_per_qp_ms_at_1400": full_ms, "speedup_vs_piqp_at_1400": piqp_ms / full_ms,
           "speedup_vs_piqp_at_140": piqp_ms / (1e3 * condensed_sub / PIQP_BATCH),
           "piqp_solved": float(sol.ok.double().mean())}
    benchmark.extra_info.update(row, threads=torch.get_num_threads())
    results["versus PIQP (140 QPs)"] = row


@pytest.mark.bench
@pytest.mark.skipif(importlib.util.find_spec("swarmcast.qp.qpth_backend") is None,
                    reason="swarmcast.qp.qpth_backend is not available in this checkout")
def test_condensed_versus_qpth(benchmark, qp: SoftQP, results) -> None:
    sub = take(qp, QPTH_BATCH)

    def qpth_forward_backward() -> None:
        leaves = [t.clone().requires_grad_(True) for t in sub.to_dense()]
        solve(*leaves, backend="qpth").x.sum().backward()

    seconds = benchmark.pedantic(qpth_forward_backward, rounds=1, iterations=1) or 0.0
    seconds = _best(benchmark, seconds)
    ours = best_of(lambda: forward_backward(sub), rounds=2)
    row = {"qpth_forward_backward_per_qp_ms": 1e3 * seconds / QPTH_BATCH,
           "condensed_forward_backward_per_qp_ms_at_14": 1e3 * ours / QPTH_BATCH}
    if "forward+backward" in results:
        ours_1400 = results["forward+backward"]["per_qp_ms"]
        row["speedup_vs_qpth_at_1400"] = row["qpth_forward_backward_per_qp_ms"] / ours_1400
    benchmark.extra_info.update(row, threads=torch.get_num_threads())
    results["versus qpth (14 QPs, fwd+bwd)"] = row


@pytest.mark.bench
def test_condensed_accuracy_versus_clarabel(benchmark, qp: SoftQP, results) -> None:
    sub = take(qp, ACCURACY_BATCH)
    ref = solve_soft(sub, backend="clarabel", tol=1e-10, max_iter=400)
    sol = benchmark.pedantic(lambda: solve_structured(sub), rounds=1, iterations=1)
    err = (sol.x - ref.x).abs().amax(-1)
    obj = ((sol.objective - ref.objective).abs() / (1 + ref.objective.abs())).max()
    row = {"max_abs_dz": float(err.max()), "median_abs_dz": float(err.median()), "obj_rel_err": float(obj),
           "clarabel_solved": float(ref.ok.double().mean())}
    benchmark.extra_info.update(row, batch=ACCURACY_BATCH, clarabel_tol=1e-10)
    results["accuracy vs Clarabel (20 QPs)"] = row
    assert bool(ref.ok.all()) and bool(sol.ok.all())
    assert row["max_abs_dz"] <= 1e-6


@pytest.mark.bench
def test_condensed_single_thread(benchmark, results) -> None:
    # A subprocess: lowering this process's thread count could not be undone safely (module docstring).
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    start = time.perf_counter()
    out = subprocess.run([sys.executable, __file__], capture_output=True, text=True, env=env, timeout=900,
                         check=True)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    benchmark.extra_info.update(row, batch=BATCH, wall_s=time.perf_counter() - start, load_average=os.getloadavg())
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    if "forward" in results:
        row["default_threads_over_one_thread"] = results["forward"]["per_qp_ms"] / row["forward_ms"]
    results["one thread (subprocess)"] = row


if __name__ == "__main__":
    print(json.dumps(single_thread_timings()))
