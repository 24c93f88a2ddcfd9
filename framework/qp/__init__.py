"""Batched QP solving behind one small interface (see :mod:`swarmcast.qp.solve`)."""

from swarmcast.qp.solution import QPSolution, QPStatus
from swarmcast.qp.solve import BACKENDS, Backend, solve, solve_soft
from swarmcast.qp.structured import SoftQP

__all__ = ["BACKENDS", "Backend", "QPSolution", "QPStatus", "SoftQP", "solve", "solve_soft"]
