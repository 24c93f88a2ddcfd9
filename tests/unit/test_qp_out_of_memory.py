"""A QP batch that runs out of memory is solved in halves, not a crash: the answers equal one call's,
a batch of one that does not fit and any other error still raise. The allocation failure is
injected into the backend (our own error path); the solves themselves are real."""

import pytest
import torch

from swarmcast.qp import solve, solve_soft


def dmpc_qps(batch: int):
    from swarmcast.dmpc.problem import DMPCConfig, DMPCMatrices, build_dmpc_qp, midflight_inputs

    qp, _ = build_dmpc_qp(midflight_inputs(batch, seed=3), DMPCMatrices.from_config(DMPCConfig()))
    return qp


def fails_above(real, limit: int, sizes: list[int], error: type[Exception] = torch.OutOfMemoryError):
    """``real`` that raises ``error`` (as the allocator would) for a batch larger than ``limit``."""

    def call(*args, **kwargs):
        first = args[0]
        size = first.q.shape[0] if hasattr(first, "q") else first.shape[0]
        sizes.append(size)
        if size > limit:
            raise error("CUDA out of memory. Tried to allocate 2.00 GiB")
        return real(*args, **kwargs)

    return call


def test_an_out_of_memory_structured_batch_is_solved_in_halves_with_the_same_answers(monkeypatch):
    import swarmcast.qp.condensed.solver as condensed

    qp = dmpc_qps(40)
    whole = solve_soft(qp, backend="condensed")
    sizes: list[int] = []
    monkeypatch.setattr(condensed, "solve_structured", fails_above(condensed.solve_structured, 12, sizes))
    split = solve_soft(qp, backend="condensed")
    assert sizes[0] == 40 and max(s for s in sizes if s <= 12) <= 12 and len(sizes) > 3
    assert torch.equal(split.status, whole.status)
    assert torch.allclose(split.x, whole.x, atol=1e-6, rtol=0)
    assert split.x.shape == whole.x.shape and split.ineq_dual.shape == whole.ineq_dual.shape


def test_an_out_of_memory_dense_batch_is_split_too(monkeypatch):
    import swarmcast.qp.clarabel_backend as clarabel

    Q, q, G, h, A, b = dmpc_qps(6).to_dense()
    whole = solve(Q, q, G, h, A, b, backend="clarabel")
    sizes: list[int] = []
    monkeypatch.setattr(clarabel, "solve_dense", fails_above(clarabel.solve_dense, 2, sizes,
                                                             lambda m: RuntimeError(f"DefaultCPUAllocator: can't "
                                                                                    f"allocate memory: {m}")))
    split = solve(Q, q, G, h, A, b, backend="clarabel")
    assert sizes[:3] == [6, 3, 1]
    assert torch.equal(split.status, whole.status) and torch.allclose(split.x, whole.x, atol=1e-9, rtol=0)


def test_a_single_qp_that_does_not_fit_and_other_errors_still_raise(monkeypatch):
    import swarmcast.qp.condensed.solver as condensed

    real = condensed.solve_structured
    qp = dmpc_qps(4)
    sizes: list[int] = []
    monkeypatch.setattr(condensed, "solve_structured", fails_above(real, 0, sizes))
    with pytest.raises(torch.OutOfMemoryError):
        solve_soft(qp, backend="condensed")
    assert sizes == [4, 2, 1]  # split down to one QP, which still does not fit

    def broken(*args, **kwargs):
        sizes.append(-1)
        raise RuntimeError("expected a symmetric Q")

    sizes.clear()
    monkeypatch.setattr(condensed, "solve_structured", broken)
    with pytest.raises(RuntimeError, match="symmetric"):
        solve_soft(qp, backend="condensed")
    assert sizes == [-1]  # not a memory error: raised at once, never split
