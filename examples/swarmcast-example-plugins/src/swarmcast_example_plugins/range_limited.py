"""``RangeLimited`` channel: a radio that only reaches ``radius`` metres, on top of complete sensing.

Neighbour slots are still chosen from what every drone *senses* (the K nearest or closest-approach
drones, at any distance), but a broadcast plan only arrives where sender and receiver are within
``radius`` of each other. A neighbour that is sensed but out of radio range keeps its last received
plan, ageing by one per step, so the predictor sees ``("message","age") > 1``. Everything else
(buffers, ages, slot gathering, specs) is :class:`swarmcast.sim.comm.MessageChannel`; this class only
overrides its :meth:`~swarmcast.sim.comm.MessageChannel.delivered` hook::

    reads   ("agents","pos_measured") [S,N,3] m, ("agents","vel") [S,N,3], ("agents","mask") [S,N],
            ("agents","prev_plan") [S,N,P,3] m (what each drone broadcast at the end of last step)
    writes  ("agents","neighbours") [S,N,K], ("message","received") [S,N,K,P,3] m,
            ("message","age") [S,N,K] int64 steps since sent, ("message","valid") [S,N,K] bool

Example:
    >>> from swarmcast_example_plugins import RangeLimited
    >>> RangeLimited(radius=2.5).radius
    2.5
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel
from tensordict import TensorDictBase


class RangeLimited(MessageChannel):
    """Messages arrive only between drones at most ``radius`` metres apart.

    Args:
        radius: radio range, metres (> 0; ``math.inf`` is the ``Ideal`` channel).
        n_neighbours: K neighbour slots per drone (``swarmcast simulate`` passes ``dmpc.n_neighbours``).
        neighbour_rule, lookahead: how slots are chosen, see :class:`swarmcast.sim.comm.MessageChannel`.
    """

    def __init__(
        self,
        radius: float = 3.0,
        n_neighbours: int = 4,
        neighbour_rule: Literal["nearest", "closest_approach"] = "closest_approach",
        lookahead: float = 1.6,
    ) -> None:
        # comm_range stays infinite: sensing picks the slots, the radio decides what arrives.
        super().__init__(n_neighbours=n_neighbours, comm_range=math.inf, neighbour_rule=neighbour_rule,
                         lookahead=lookahead)
        if not radius > 0:
            raise ValueError(f"RangeLimited.radius must be > 0 metres, got {radius}")
        self.radius = float(radius)

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N(receiver), N(sender)]`` bool: sender within ``radius`` of the receiver."""
        # Sensed positions: the base class already reads them, and 4 mm of noise is immaterial here.
        pos = td[keys.AGENT_POS_MEASURED]
        return torch.cdist(pos, pos) <= self.radius
