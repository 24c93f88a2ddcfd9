"""``Lossy`` channel: each directed link drops each broadcast independently with probability ``p_loss``.

Reads/writes: see :class:`swarmcast.sim.comm.MessageChannel`, plus the scenario seed::

    reads   ("agents","pos_measured"|"vel") [S,N,3], ("agents","mask") [S,N], ("agents","prev_plan") [S,N,P,3],
            ("scenario","seed") [S] int64
    writes  ("agents","neighbours") [S,N,K], ("message","received") [S,N,K,P,3],
            ("message","age") [S,N,K] int64, ("message","valid") [S,N,K] bool

At every step k >= 1 the link sender j -> receiver i delivers last step's broadcast with probability
``1 - p_loss`` (i.i.d. over links and steps); a lost message leaves i's previous copy of j's plan,
one step older. The draws come from the scenario's own ``"lossy"`` stream
(:func:`swarmcast.sim.comm.channel_generator`, distinct from the sensing noise), one ``n × n`` block per
step over its ``n`` real drones, so a scenario's losses depend only on its seed.

Example:
    >>> from swarmcast_plugins.channels.lossy import Lossy
    >>> Lossy(p_loss=0.25).p_loss
    0.25
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel, channel_generator, link_uniforms


class Lossy(MessageChannel):
    """Independent (Bernoulli) message loss with probability ``p_loss`` per directed link per step."""

    extra_in_keys = (keys.SCENARIO_SEED,)
    stream: ClassVar[str] = "lossy"

    def __init__(self, p_loss: float = 0.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not 0.0 <= p_loss <= 1.0:
            raise ValueError(f"Lossy.p_loss must be a probability in [0, 1], got {p_loss}")
        self.p_loss = float(p_loss)
        self._generators: list[torch.Generator] = []

    def reset_state(self, td: TensorDictBase) -> None:
        """One generator per scenario, from its seed."""
        self._generators = [channel_generator(int(s), self.stream) for s in td[keys.SCENARIO_SEED]]

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N, N]`` bool: ``U >= p_loss`` per link (all when ``p_loss = 0``, none when 1)."""
        u = link_uniforms(self._generators, td[keys.AGENT_MASK])[:, 0]
        return u >= self.p_loss
