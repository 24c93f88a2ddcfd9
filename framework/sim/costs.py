"""The paper's five costs (docs/dmpc.md §3, §5): their names and the weights and radii that price them.

One place for both, shared by the DMPC QP (:class:`swarmcast.dmpc.problem.DMPCConfig` is a
:class:`CostWeights`) and the closed-loop metrics (:class:`swarmcast.sim.metrics.MetricsConfig` is
one too), so that the metrics price the executed motion with the QP's own weights.

Example:
    >>> from swarmcast.sim.costs import COST_NAMES, CostWeights
    >>> COST_NAMES[0], CostWeights().q_eft, list(CostWeights().weights())[:3]
    ('migration', 70.0, ['n_neighbours', 'q_mig', 'l_saf'])
"""

from __future__ import annotations

import dataclasses

#: The paper's five costs, in the order of ``("qp","planned_terms")``, of
#: :func:`swarmcast.dmpc.problem.planned_terms` and of the metrics.
COST_NAMES = ("migration", "effort", "safe_agent", "safe_obstacle", "cohesion")


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Weights and radii of the five costs (defaults: the paper's DMPC values).

    ``q_mig`` migration, ``q_eft`` effort; ``l_saf``/``q_saf`` the linear/quadratic price of a
    safety violation (inter-agent and obstacle), ``l_coh``/``q_coh`` of a cohesion violation;
    ``r_min`` the safety radius and ``r_coh`` the cohesion radius (m) in the E-norm
    ``‖Θ⁻¹ d‖`` with ``Θ = collision_scaling``; the pair costs use the ``n_neighbours`` nearest.
    """

    n_neighbours: int = 4
    q_mig: float = 1.0
    l_saf: float = 1e4
    q_saf: float = 1e2
    l_coh: float = 1e3
    q_coh: float = 10.0
    q_eft: float = 70.0
    r_min: float = 0.15
    r_coh: float = 2.5
    collision_scaling: tuple[float, float, float] = (1.0, 1.0, 2.0)

    def weights(self) -> dict[str, object]:
        """Just the cost weights of this object (of a subclass too: not its extra fields), by name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(CostWeights)}
