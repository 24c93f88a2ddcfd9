"""The ``condensed`` backend: a batched, differentiable interior-point solver for the DMPC QP family
(equalities eliminated once, slacks eliminated analytically, one small Cholesky per iteration)."""

from swarmcast.qp.condensed.solver import *  # noqa: F403
from swarmcast.qp.condensed.solver import __all__ as _solver_all

__all__ = list(_solver_all)
