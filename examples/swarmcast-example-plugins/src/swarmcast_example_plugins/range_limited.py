"""``RangeLimited`` channel: a message radio that only reaches ``radius`` metres.

Neighbour slots are still chosen by the communication graph of the dataset's regime (the K nearest
within the regime's ``comm_range``, all from sensing), but a broadcast plan only arrives where
sender and receiver are within ``radius`` of each other. A neighbour out of radio range keeps its
last received plan, ageing by one per step, so the predictor sees ``("message","age") > 1``. Everything else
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

from typing import Any

import torch
from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel
from tensordict import TensorDictBase


class RangeLimited(MessageChannel):
    """Messages arrive only between drones at most ``radius`` metres apart.

    Args:
        radius: radio range for messages, metres (> 0; ``math.inf`` is the ``Ideal`` channel).
        **kwargs: :class:`swarmcast.sim.comm.MessageChannel`'s regime arguments (``n_neighbours``,
            ``comm_range``, ``neighbour_rule``, ``lookahead``); left out, a closed-loop cell takes the
            dataset's.
    """

    def __init__(self, radius: float = 3.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not radius > 0:
            raise ValueError(f"RangeLimited.radius must be > 0 metres, got {radius}")
        self.radius = float(radius)

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N(receiver), N(sender)]`` bool: sender within ``radius`` of the receiver."""
        # Sensed positions: the base class already reads them, and 4 mm of noise is immaterial here.
        pos = td[keys.AGENT_POS_MEASURED]
        return torch.cdist(pos, pos) <= self.radius
