"""``DistanceLoss`` channel: a random radio whose links fail more often the farther apart the drones are.

At every step k ≥ 1 the broadcast of sender j is lost on its way to receiver i with probability::

    p_ij = p_near + (p_far − p_near) · min(1, d_ij / radius)

(``d_ij`` the *sensed* distance), independently per directed link and step; beyond ``radius`` the
loss probability stays ``p_far``. A lost message leaves i's previous copy of j's plan, one step
older (``("message","age") > 1``). The draws come from the scenario's own ``"distance_loss"``
stream (:func:`swarmcast.sim.comm.channel_generator`, one ``n × n`` block per step over its ``n``
real drones through :func:`swarmcast.sim.comm.link_uniforms`), so a scenario's losses depend only on
its seed, never on which scenarios share its batch or on the global torch RNG. Everything else is
:class:`swarmcast.sim.comm.MessageChannel`::

    reads   ("agents","pos_measured"|"vel") [S,N,3], ("agents","mask") [S,N], ("agents","prev_plan") [S,N,P,3],
            ("scenario","seed") [S] int64
    writes  ("agents","neighbours") [S,N,K], ("message","received") [S,N,K,P,3] m,
            ("message","age") [S,N,K] int64, ("message","valid") [S,N,K] bool

Example:
    >>> import torch
    >>> from swarmcast_example_plugins import DistanceLoss
    >>> channel = DistanceLoss(p_far=0.5, radius=4.0)
    >>> channel.loss_probability(torch.tensor([0.0, 2.0, 8.0])).tolist()
    [0.0, 0.25, 0.5]
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel, channel_generator, link_uniforms
from tensordict import TensorDictBase


class DistanceLoss(MessageChannel):
    """Message loss growing linearly with the sensed distance, from ``p_near`` (0 m) to ``p_far`` (≥ ``radius``).

    Args:
        p_near: loss probability between co-located drones ([0, 1]).
        p_far: loss probability at ``radius`` metres and beyond ([0, 1]).
        radius: distance (m, > 0) at which the loss probability reaches ``p_far``.
        **kwargs: :class:`swarmcast.sim.comm.MessageChannel`'s ``n_neighbours``, ``comm_range``,
            ``neighbour_rule``, ``lookahead`` (``swarmcast simulate`` passes ``n_neighbours``).
    """

    extra_in_keys = (keys.SCENARIO_SEED,)
    stream: ClassVar[str] = "distance_loss"

    def __init__(self, p_near: float = 0.0, p_far: float = 0.5, radius: float = 4.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name, p in (("p_near", p_near), ("p_far", p_far)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"DistanceLoss.{name} must be a probability in [0, 1], got {p}")
        if not radius > 0:
            raise ValueError(f"DistanceLoss.radius must be > 0 metres, got {radius}")
        self.p_near, self.p_far, self.radius = float(p_near), float(p_far), float(radius)
        self._generators: list[torch.Generator] = []

    def loss_probability(self, distance: torch.Tensor) -> torch.Tensor:
        """Loss probability of a link at ``distance`` metres (any shape)."""
        return self.p_near + (self.p_far - self.p_near) * (distance / self.radius).clamp(max=1.0)

    def reset_state(self, td: TensorDictBase) -> None:
        """One generator per scenario, from its seed."""
        self._generators = [channel_generator(int(s), self.stream) for s in td[keys.SCENARIO_SEED]]

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N(receiver), N(sender)]`` bool: ``U >= p_ij`` per directed link."""
        pos = td[keys.AGENT_POS_MEASURED].to(torch.float64)  # [S,N,3]
        # Pairwise differences, not cdist: exact, so a scenario's distances do not depend on its batch.
        distance = (pos[:, :, None, :] - pos[:, None, :, :]).norm(dim=-1)  # [S,N,N] m
        u = link_uniforms(self._generators, td[keys.AGENT_MASK])[:, 0]  # [S,N,N] float64, per scenario
        return u >= self.loss_probability(distance)
