"""``WideDMPC`` controller: swarmcast's DMPC with a wider safety radius (``r_min × margin``).

It wraps the default controller through its documented constructor: the framework builds a
controller as ``cls(**init_args, **context)`` (:func:`swarmcast.core.contracts.controller_context`:
the dataset's DMPC problem ``config``, the drone ``model``, ``backend``, ``solver_options``), so
``WideDMPC`` takes the problem it is given, copies it with a larger ``r_min``
(``dataclasses.replace``: :class:`swarmcast.dmpc.problem.DMPCConfig` is a frozen dataclass) and
hands the copy and everything else to :class:`~swarmcast_plugins.controllers.dmpc.DMPC`. Reads and
writes the same keys as ``DMPC``; the drones keep at least ``margin`` times the dataset's
distance in their own QPs (the metrics still count collisions at the dataset's ``r_min``).

Example:
    >>> from swarmcast.dmpc.problem import DMPCConfig
    >>> from swarmcast_example_plugins import WideDMPC
    >>> WideDMPC(margin=2.0, config=DMPCConfig(r_min=0.15)).config.r_min
    0.3
"""

from __future__ import annotations

import dataclasses
from typing import Any

from swarmcast.dmpc.problem import DMPCConfig
from swarmcast_plugins.controllers.dmpc import DMPC


class WideDMPC(DMPC):
    """DMPC whose safety radius is ``margin`` times the problem's ``r_min``.

    Args:
        margin: factor on ``config.r_min`` (>= 1).
        config: the DMPC problem (:class:`~swarmcast.dmpc.problem.DMPCConfig` or a dict of its
            fields; the framework passes the dataset's); default the paper's.
        **kwargs: ``DMPC``'s other arguments (``backend``, ``model``, ``solver_options``, ``warm_start``).
    """

    def __init__(self, margin: float = 2.0, config: DMPCConfig | dict[str, Any] | None = None, **kwargs: Any) -> None:
        if isinstance(margin, bool) or not isinstance(margin, int | float) or not margin >= 1:
            raise ValueError(f"margin must be a number >= 1, got {margin!r}")
        base = DMPCConfig(**config) if isinstance(config, dict) else (config or DMPCConfig())
        super().__init__(config=dataclasses.replace(base, r_min=base.r_min * float(margin)), **kwargs)
        self.margin = float(margin)
