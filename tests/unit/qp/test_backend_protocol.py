"""Every registered QP backend conforms to :class:`swarmcast.qp.backend.QPBackend`, and what it declares
in its ``CAPABILITIES`` is true of it; the whole-call checks of :mod:`swarmcast.qp.inputs` hold on
every entry point (``solve``, ``solve_soft`` and each backend's own ``solve_dense``)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import torch

from swarmcast.qp import BACKENDS, QPStatus, SoftQP, solve, solve_soft
from swarmcast.qp.backend import Capabilities, LazyBackend, QPBackend, StructuredQPBackend
from swarmcast.qp.inputs import check_soft
from swarmcast.qp.solve import REGISTRY, get_backend

F64 = torch.float64


def tiny_qp(dtype: torch.dtype = F64) -> tuple[torch.Tensor, ...]:
    """A batch of 2 QPs (``n = 3``, ``m = 3``, ``p = 1``) with a known, strictly complementary active
    set: rows 0 and 1 active with ``λ ∈ {1, 2}``, row 2 inactive by 0.7."""
    gen = torch.Generator().manual_seed(4)
    B, n = 2, 3
    L = torch.randn(B, n, n, generator=gen, dtype=F64) * 0.3
    Q = L @ L.mT + torch.eye(n, dtype=F64)
    G = torch.randn(B, 3, n, generator=gen, dtype=F64)
    A = torch.randn(B, 1, n, generator=gen, dtype=F64)
    x = torch.randn(B, n, generator=gen, dtype=F64)
    lam = torch.tensor([[1.0, 2.0, 0.0]], dtype=F64).expand(B, 3)
    nu = torch.randn(B, 1, generator=gen, dtype=F64)
    q = -(mv(Q, x) + mv(G.mT, lam) + mv(A.mT, nu))
    h = mv(G, x) + torch.tensor([0.0, 0.0, 0.7], dtype=F64)
    return tuple(t.to(dtype) for t in (Q, q, G, h, A, mv(A, x)))


def mv(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (M @ v.unsqueeze(-1)).squeeze(-1)


def active_set_solution(Q, q, G, h, A, b) -> torch.Tensor:
    """``x`` of ``tiny_qp`` from its KKT system on the active rows 0, 1 (a differentiable reference)."""
    C, d = torch.cat([G[:, :2], A], 1), torch.cat([h[:, :2], b], 1)
    n, k = Q.shape[-1], C.shape[1]
    K = torch.cat([torch.cat([Q, C.mT], -1), torch.cat([C, Q.new_zeros(Q.shape[0], k, k)], -1)], 1)
    return torch.linalg.solve(K, torch.cat([-q, d], -1))[:, :n]


def test_the_registry_holds_one_conforming_backend_per_name() -> None:
    assert tuple(REGISTRY) == BACKENDS
    for name, lazy in REGISTRY.items():
        module = get_backend(name)
        assert isinstance(lazy, LazyBackend) and isinstance(lazy, QPBackend) and isinstance(module, QPBackend)
        assert isinstance(module.CAPABILITIES, Capabilities) and module.CAPABILITIES.name == name
        assert lazy.CAPABILITIES is module.CAPABILITIES
        assert isinstance(module, StructuredQPBackend) == module.CAPABILITIES.structured, name
        assert set(module.CAPABILITIES.devices) <= {"cpu", "cuda"} and "cpu" in module.CAPABILITIES.devices


def test_an_unknown_backend_is_refused_with_the_names() -> None:
    with pytest.raises(ValueError, match=r"unknown QP backend 'osqp'; choose one of \['piqp', 'clarabel'"):
        get_backend("osqp")


def test_importing_the_registry_imports_no_backend() -> None:
    heavy = ["swarmcast.qp.piqp_backend", "swarmcast.qp.clarabel_backend", "swarmcast.qp.qpth_backend",
             "swarmcast.qp.condensed.solver", "qpth", "scipy", "cvxpy", "piqp", "clarabel"]
    code = f"import sys, swarmcast.qp; print(sorted(set(sys.modules) & set({heavy!r})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("backend", BACKENDS)
def test_declared_differentiability_is_true(backend: str) -> None:
    """A differentiable backend's gradient of ``x`` w.r.t. ``q``, ``h`` and ``G`` equals the active-set
    KKT system's; a non-differentiable one returns ``x`` without a graph."""
    caps = get_backend(backend).CAPABILITIES
    Q, q, G, h, A, b = (t.clone().requires_grad_(True) for t in tiny_qp())
    sol = solve(Q, q, G, h, A, b, backend=backend)
    assert sol.ok.all(), sol.message
    assert torch.allclose(sol.x.detach(), active_set_solution(Q, q, G, h, A, b).detach(), atol=1e-6)
    if not caps.differentiable:
        assert not sol.x.requires_grad
        return
    weights = torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.7, -1.1]], dtype=F64)
    grads = torch.autograd.grad((sol.x * weights).sum(), (q, h, G))
    expected = torch.autograd.grad((active_set_solution(Q, q, G, h, A, b) * weights).sum(), (q, h, G))
    for got, want in zip(grads, expected, strict=True):
        assert torch.allclose(got, want, atol=1e-5, rtol=1e-4), (got, want)


def test_the_active_set_reference_is_the_finite_difference_derivative() -> None:
    """The reference above is the true derivative: central differences of Clarabel's solution agree."""
    Q, q, G, h, A, b = tiny_qp()
    weights = torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.7, -1.1]], dtype=F64)
    qv = q.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad((active_set_solution(Q, qv, G, h, A, b) * weights).sum(), qv)
    step = 1e-5
    for i in range(q.shape[-1]):
        e = torch.zeros_like(q)
        e[:, i] = step
        plus = solve(Q, q + e, G, h, A, b, backend="clarabel", tol=1e-12).x
        minus = solve(Q, q - e, G, h, A, b, backend="clarabel", tol=1e-12).x
        fd = ((plus - minus) * weights).sum(-1) / (2 * step)
        assert torch.allclose(fd, grad[:, i], atol=1e-5), (i, fd, grad[:, i])


@pytest.mark.parametrize("backend", BACKENDS)
def test_declared_duals_iterations_and_output_dtype_are_true(backend: str) -> None:
    caps = get_backend(backend).CAPABILITIES
    sol = solve(*tiny_qp(torch.float32), backend=backend)
    assert sol.ok.all(), sol.message
    assert sol.x.dtype == (torch.float32 if caps.output_dtype == "input" else F64)
    if caps.duals:
        assert sol.ineq_dual is not None and sol.eq_dual is not None
        assert torch.allclose(sol.ineq_dual.double(), torch.tensor([[1.0, 2.0, 0.0]] * 2, dtype=F64), atol=1e-4)
        assert torch.isfinite(sol.dual_residual).all()
    else:
        assert sol.ineq_dual is None and sol.eq_dual is None and torch.isnan(sol.dual_residual).all()
    assert (sol.iterations > 0).all() if caps.iterations else (sol.iterations == -1).all()


def _counting(monkeypatch: pytest.MonkeyPatch, owner: object, attr: str) -> list[int]:
    """Count the calls of ``owner.attr`` (patched for the test)."""
    calls: list[int] = []
    real = getattr(owner, attr)

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, attr, counted)
    return calls


def _solver_entry(backend: str) -> tuple[object, str]:
    """The call that does one backend's numerical work: per sample (piqp, clarabel) or per batch."""
    module = get_backend(backend)
    if backend == "piqp":
        return module.piqp, "SparseSolver"
    if backend == "clarabel":
        return module.clarabel, "DefaultSolver"
    if backend == "qpth":
        return module, "_call"
    import swarmcast.qp.condensed.solver as condensed

    return condensed, "interior_point"


@pytest.mark.parametrize("backend", BACKENDS)
def test_declared_batching_is_true(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A batched backend's solver runs once (condensed: at most twice, the polish retry) for 8 QPs; a
    per-sample one runs once per QP."""
    qp = SoftQP.random(batch=8, n=6, mh=3, ms=4, p=1, seed=2)
    calls = _counting(monkeypatch, *_solver_entry(backend))
    sol = solve(*qp.to_dense(), backend=backend)
    assert sol.ok.all(), sol.message
    if get_backend(backend).CAPABILITIES.batched:
        assert 1 <= len(calls) <= 2
    else:
        assert len(calls) == 8


@pytest.mark.parametrize("backend", BACKENDS)
def test_declared_structure_decides_what_solve_soft_calls(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    module = get_backend(backend)
    qp = SoftQP.random(batch=3, n=6, mh=3, ms=4, p=1, seed=1)
    dense = _counting(monkeypatch, module, "solve_dense")
    structured = _counting(monkeypatch, module, "solve_structured") if module.CAPABILITIES.structured else []
    assert solve_soft(qp, backend=backend).ok.all()
    assert (len(structured), len(dense)) == ((1, 0) if module.CAPABILITIES.structured else (0, 1))


@pytest.mark.parametrize("backend", BACKENDS)
def test_declared_devices_are_true(backend: str) -> None:
    """Results come back on the input's device; a CUDA backend computes there (checked with a GPU)."""
    caps = get_backend(backend).CAPABILITIES
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    reference = solve(*tiny_qp(), backend="clarabel", tol=1e-12).x
    for device in devices:
        sol = solve(*(t.to(device) for t in tiny_qp()), backend=backend)
        assert sol.x.device.type == device and sol.status.device.type == device
        assert sol.ok.all() and torch.allclose(sol.x.cpu(), reference, atol=1e-6)
    if "cuda" in caps.devices and torch.cuda.is_available():
        Q, q, G, h, A, b = (t.cuda().requires_grad_(True) for t in tiny_qp())
        x = solve(Q, q, G, h, A, b, backend=backend).x
        assert x.is_cuda and (not caps.differentiable or x.grad_fn is not None)


@pytest.mark.parametrize("backend", BACKENDS)
def test_each_backend_checks_its_own_input(backend: str) -> None:
    """A backend called directly refuses what ``solve`` refuses, with the same message."""
    module = get_backend(backend)
    Q, q, G, h, A, b = tiny_qp()
    with pytest.raises(ValueError, match=r"QP argument q has dtype torch\.int64: QP data must be floating point"):
        module.solve_dense(Q, q.long(), G, h, A, b)
    with pytest.raises(ValueError, match=r"QP argument G has dtype torch\.float32 but q has torch\.float64"):
        module.solve_dense(Q, q, G.float(), h, A, b)
    with pytest.raises(ValueError, match=r"QP argument h has shape \(2, 2\), expected \(2, 3\)"):
        module.solve_dense(Q, q, G, h[:, :2], A, b)


@pytest.mark.parametrize(
    ("field", "change", "message"),
    [
        ("F", lambda t: t[:, :, :-1], r"SoftQP field F has shape \(2, 4, 5\), expected \(2, 4, 6\)"),
        ("slack_linear", lambda t: t[:1], r"SoftQP field slack_linear has shape \(1, 4\), expected \(2, 4\)"),
        ("q", lambda t: t[0], r"SoftQP field q has shape \(6,\): expected 2 dimensions"),
        ("g", lambda t: t.long(), r"SoftQP field g has dtype torch\.int64: QP data must be floating point"),
    ],
)
def test_a_bad_softqp_names_the_field(field: str, change, message: str) -> None:
    qp = SoftQP.random(batch=2, n=6, mh=3, ms=4, p=1, seed=0)
    bad = dataclasses.replace(qp, **{field: change(getattr(qp, field))})
    with pytest.raises(ValueError, match=message):
        check_soft(bad)
    for backend in ("condensed", "piqp"):
        with pytest.raises(ValueError, match=message):
            solve_soft(bad, backend=backend)
    sol = solve_soft(qp, backend="condensed")
    assert sol.status.tolist() == [QPStatus.SOLVED] * 2
