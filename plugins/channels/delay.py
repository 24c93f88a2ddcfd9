"""``Delay`` channel: every broadcast arrives ``steps`` steps late (latency), with age ``steps + 1``.

Reads/writes: see :class:`swarmcast.sim.comm.MessageChannel`::

    reads   ("agents","pos_measured"|"vel") [S,N,3], ("agents","mask") [S,N], ("agents","prev_plan") [S,N,P,3]
    writes  ("agents","neighbours") [S,N,K], ("message","received") [S,N,K,P,3],
            ("message","age") [S,N,K] int64, ("message","valid") [S,N,K] bool

The plan broadcast at the end of step k-1 (``prev_plan`` seen at step k) arrives at step
``k + steps`` with age ``steps + 1``; a queue keeps the last ``steps + 1`` broadcasts. Until the first
one arrives (steps 1..``steps`` after a reset) the initial (hover) plan stays in the buffer, its age
growing 2..``steps + 1``; from then on every age is ``steps + 1``. ``steps = 0`` is
:class:`~swarmcast_plugins.channels.ideal.Ideal`. Under ``delivery: graph`` a message reaches i only
if its sender was i's neighbour when it was sent and still is when it arrives.

Example:
    >>> from swarmcast_plugins.channels.delay import Delay
    >>> Delay(steps=2).steps
    2
"""

from __future__ import annotations

from collections import deque
from typing import Any

import torch
from tensordict import TensorDictBase

from swarmcast.sim.comm import MessageChannel


class Delay(MessageChannel):
    """Constant latency of ``steps`` control steps on every link (``steps >= 0``)."""

    def __init__(self, steps: int = 1, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if isinstance(steps, bool) or int(steps) != steps or steps < 0:
            raise ValueError(f"Delay.steps must be an integer >= 0 (control steps of latency), got {steps!r}")
        self.steps = int(steps)
        self._queue: deque[torch.Tensor] = deque(maxlen=self.steps + 1)

    def reset_state(self, td: TensorDictBase) -> None:
        """Empty the queue of past broadcasts."""
        self._queue = deque(maxlen=self.steps + 1)

    @property
    def link_memory(self) -> int:
        """A released message travelled on the graph of ``steps`` steps before last step's."""
        return self.steps

    def outgoing(self, td: TensorDictBase, step_index: int) -> tuple[torch.Tensor, int] | None:
        """Queue this step's broadcast; release the one sent ``steps`` steps earlier, if any."""
        self._queue.append(self.sent_plans(td).clone())
        if len(self._queue) <= self.steps:
            return None
        return self._queue[0], self.steps
