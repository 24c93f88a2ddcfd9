"""``Ideal`` channel: every broadcast plan reaches every neighbour at the next step (the oracle's radio).

Reads/writes: see :class:`swarmcast.sim.comm.MessageChannel` (``("message","received"|"age"|"valid")``,
``("agents","neighbours")``). Ages are always 1.

Example:
    >>> from swarmcast_plugins.channels.ideal import Ideal
    >>> Ideal().n_neighbours
    4
"""

from __future__ import annotations

from swarmcast.sim.comm import MessageChannel


class Ideal(MessageChannel):
    """Perfect, synchronous delivery on the K-nearest communication graph."""
