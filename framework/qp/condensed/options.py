"""The condensed solver's settings: :class:`CondensedOptions` (the keyword options of its solves).

Example:
    >>> from swarmcast.qp.condensed.options import CondensedOptions
    >>> CondensedOptions(tol=1e-8).max_iter
    40
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class CondensedOptions:
    """Solver settings (the keyword options of :func:`solve_structured` and :func:`solve_dense`).

    - ``tol``: a sample is solved when its scaled primal and dual residuals and relative gap are
      below ``tol`` (residuals over ``1 + ‖h‖∞`` and ``1 + max(‖q‖∞, ‖c₁‖∞)`` of the scaled problem).
    - ``max_iter``: fixed iteration budget; samples still running then get ``MAX_ITER``.
    - ``check_every``: every so many iterations stop the whole batch if every sample is done (one
      host synchronisation); 0 always runs ``max_iter`` iterations.
    - ``step_fraction``: fraction of the step to the boundary of the positive orthant.
    - ``compact_fraction``: at a check, continue on the running samples only once they are at most
      this fraction of the current batch (gathers their data; 0 never compacts).
    - ``stall_window``: a sample whose merit (once below 1e-6) has not improved for this many
      iterations stops; rounding then dominates and its best iterate goes to the polish.
    - ``polish``: finish with an exact solve on the active set (accepted per sample if it validates).
    - ``polish_at``: merit at which the interior point stops to polish; samples whose polish is
      rejected resume the interior point down to ``tol`` and are polished again.
    - ``chunk_size``: solve the batch in chunks of this many samples (0: all at once; ``None``:
      96 per torch thread, which keeps one chunk's rows and vectors in cache).
    - ``regularisation``: added to the Newton matrix diagonal (does not move the solution).
    - ``infeasible_tol``: tolerance of the Farkas certificate for infeasible hard rows.
    - ``rank_tol``: relative pivot below which the equalities count as rank-deficient.
    - ``backward_damping``: ``δ`` in ``D = λ / (t + δ)`` of the backward's complementarity block.
    - ``warm_rounds``: solves of a warm start's guessed active set (the first on the guess, each
      further one after a primal–dual active-set correction); 1 takes the guess or falls back.
    - ``warm_interior``: where a warm guess is rejected, start the interior point from the warm
      start's point with its row slacks and multipliers lifted to at least ``warm_interior`` (times
      ``κ`` for the multipliers) instead of the cold start; 0 starts those samples cold. A sample
      that does not finish from there is rerun cold.
    """

    tol: float = 1e-9
    max_iter: int = 40
    check_every: int = 5
    step_fraction: float = 0.99
    stall_window: int = 5
    compact_fraction: float = 0.7
    polish: bool = True
    polish_at: float = 1e-7
    chunk_size: int | None = None
    regularisation: float = 1e-10
    infeasible_tol: float = 1e-9
    rank_tol: float = 1e-10
    backward_damping: float = 1e-8
    warm_rounds: int = 3
    warm_interior: float = 0.3
