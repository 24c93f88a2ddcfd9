"""The written interface of a QP backend: what :func:`swarmcast.qp.solve` calls and what it may assume.

A backend is a module that conforms to :class:`QPBackend`: a :class:`Capabilities` record named
``CAPABILITIES`` and ``solve_dense(Q, q, G, h, A, b, **options) -> QPSolution`` (shapes in
:mod:`swarmcast.qp.solve`). A backend that declares ``structured`` also conforms to
:class:`StructuredQPBackend`: ``solve_structured(SoftQP, **options)`` uses the slack structure
instead of the dense form. The four backends are ``swarmcast.qp.piqp_backend``,
``clarabel_backend``, ``qpth_backend`` and ``condensed.solver``; ``swarmcast.qp.solve.REGISTRY``
holds one :class:`LazyBackend` per name, which imports its module on first use (importing qpth
imports cvxpy, which takes seconds).

Example:
    >>> from swarmcast.qp.backend import QPBackend, StructuredQPBackend
    >>> from swarmcast.qp.condensed import solver
    >>> isinstance(solver, QPBackend), isinstance(solver, StructuredQPBackend)
    (True, True)
    >>> solver.CAPABILITIES.differentiable, solver.CAPABILITIES.devices
    (True, ('cpu', 'cuda'))
"""

from __future__ import annotations

import dataclasses
import importlib
from types import ModuleType
from typing import Any, Literal, Protocol, runtime_checkable

import torch

from swarmcast.qp.solution import QPSolution
from swarmcast.qp.structured import SoftQP


@dataclasses.dataclass(frozen=True)
class Capabilities:
    """What a backend declares about itself (checked against its behaviour in tests/unit/qp).

    - ``name``: the name :func:`swarmcast.qp.solve` knows it by;
    - ``differentiable``: ``x`` keeps the autograd graph, so gradients reach ``Q, q, G, h, A, b``
      (and the :class:`SoftQP` fields through ``solve_structured``); otherwise ``x`` is a plain
      tensor;
    - ``devices``: the device types it computes on; data on another device is copied to the CPU for
      the solve, and the results come back on the input's device either way;
    - ``batched``: the whole batch is one computation (else one solver call per sample);
    - ``structured``: it has ``solve_structured`` (:class:`StructuredQPBackend`);
    - ``duals``: it returns ``ineq_dual`` and ``eq_dual`` (else ``None`` and a NaN dual residual);
    - ``iterations``: it counts iterations (else ``-1`` per sample);
    - ``output_dtype``: ``"input"`` (``x`` in the dtype of ``q``) or ``"float64"`` (always float64);
      every backend computes in float64 and accepts any floating dtype;
    - ``warm_start``: ``solve_structured`` takes ``warm_start=`` (a
      :class:`~swarmcast.qp.condensed.warm.WarmStart`) and reports ``QPSolution.warm``.
    """

    name: str
    differentiable: bool
    devices: tuple[str, ...]
    batched: bool
    structured: bool
    duals: bool
    iterations: bool
    output_dtype: Literal["input", "float64"]
    warm_start: bool = False


@runtime_checkable
class QPBackend(Protocol):
    """A QP backend module: its declared capabilities and the dense solve (qpth's convention)."""

    CAPABILITIES: Capabilities

    def solve_dense(
        self,
        Q: torch.Tensor,
        q: torch.Tensor,
        G: torch.Tensor,
        h: torch.Tensor,
        A: torch.Tensor | None,
        b: torch.Tensor | None,
        **options: Any,
    ) -> QPSolution:
        """Solve ``min ½xᵀQx + qᵀx s.t. Gx ≤ h, Ax = b`` for a batch; bad samples become statuses."""
        ...


@runtime_checkable
class StructuredQPBackend(QPBackend, Protocol):
    """A backend that also solves the structured :class:`SoftQP` (``x = [w; s]``) directly."""

    def solve_structured(self, qp: SoftQP, **options: Any) -> QPSolution:
        """Solve a batched :class:`SoftQP` through its slack structure."""
        ...


class LazyBackend:
    """A registered backend whose module is imported on first use; conforms to :class:`QPBackend`.

    ``solve_dense`` looks the module's function up at each call, so a patched module is honoured.

    >>> lazy = LazyBackend("swarmcast.qp.clarabel_backend")
    >>> lazy.CAPABILITIES.name, isinstance(lazy, QPBackend), isinstance(lazy.load(), QPBackend)
    ('clarabel', True, True)
    """

    def __init__(self, module: str) -> None:
        self.module = module

    def load(self) -> ModuleType:
        """The backend module (imported now if it was not yet)."""
        return importlib.import_module(self.module)

    @property
    def CAPABILITIES(self) -> Capabilities:
        """The module's declared :class:`Capabilities`."""
        return self.load().CAPABILITIES

    def solve_dense(
        self,
        Q: torch.Tensor,
        q: torch.Tensor,
        G: torch.Tensor,
        h: torch.Tensor,
        A: torch.Tensor | None,
        b: torch.Tensor | None,
        **options: Any,
    ) -> QPSolution:
        """The module's ``solve_dense``."""
        return self.load().solve_dense(Q, q, G, h, A, b, **options)

    def __repr__(self) -> str:
        return f"LazyBackend({self.module!r})"
