"""``Periodic`` channel: drones broadcast every ``period`` steps (5, 2.5, 1.25 Hz at ΔT = 0.2 s for 1, 2, 4).

Reads/writes: see :class:`swarmcast.sim.comm.MessageChannel`::

    reads   ("agents","pos_measured"|"vel") [S,N,3], ("agents","mask") [S,N], ("agents","prev_plan") [S,N,P,3]
    writes  ("agents","neighbours") [S,N,K], ("message","received") [S,N,K,P,3],
            ("message","age") [S,N,K] int64, ("message","valid") [S,N,K] bool

Every drone broadcasts at the end of step k-1 for the steps k (counted from the reset, k = 0) with
``(k - phase) % period == 0``; those messages arrive at step k with age 1. Between arrivals the
ages grow 1, 2, ..., ``period``. At reset the initial (hover) plan counts as received (age 1), so
with ``phase > 0`` the first ages are 2..phase+1 before the first arrival at ``k = phase``.
``period = 1`` is :class:`~swarmcast_plugins.channels.ideal.Ideal`.

Example:
    >>> from swarmcast_plugins.channels.periodic import Periodic
    >>> ch = Periodic(period=2)
    >>> [bool(ch.delivered_at(k)) for k in range(1, 5)]
    [False, True, False, True]
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel


class Periodic(MessageChannel):
    """Synchronous broadcasts every ``period`` steps, offset by ``phase`` steps (``0 <= phase < period``)."""

    def __init__(self, period: int = 1, phase: int = 0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if isinstance(period, bool) or int(period) != period or period < 1:
            raise ValueError(f"Periodic.period must be an integer >= 1 (steps between broadcasts), got {period!r}")
        if isinstance(phase, bool) or int(phase) != phase or not 0 <= phase < period:
            raise ValueError(f"Periodic.phase must be an integer in [0, period={int(period)}), got {phase!r}")
        self.period = int(period)
        self.phase = int(phase)

    @property
    def transmissions_per_step(self) -> float:
        """One broadcast every ``period`` steps."""
        return 1.0 / self.period

    def delivered_at(self, step_index: int) -> bool:
        """Whether the broadcasts arrive at step ``step_index`` (since reset)."""
        return (step_index - self.phase) % self.period == 0

    def delivered(self, td: TensorDictBase, step_index: int) -> torch.Tensor:
        """``[S, N, N]`` bool: all links at arrival steps, none otherwise."""
        S, N = td[keys.AGENT_MASK].shape
        return torch.full((S, N, N), self.delivered_at(step_index), dtype=torch.bool, device=td.device)
