"""``Oracle`` predictor: a neighbour's last received plan, shifted by its age (the DMPC oracle row).

With the ``Ideal`` channel every message has age 1, so this is ``shift(U_j^{k-1})`` — exactly the
information the paper's DMPC uses::

    reads   ("message","received") [S,N,K,P,3] m, ("message","age") [S,N,K], ("message","valid") [S,N,K]
    writes  ("pred","mean") [S,N,K,P,3] m, ("pred","std") [S,N,K,P,3] (zeros: deterministic)

Example:
    >>> from swarmcast_plugins.predictors.oracle import Oracle
    >>> Oracle().in_keys[0]
    ('message', 'received')
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.sim.bezier import shift_plan


class Oracle(Predictor):
    """Previous plans, re-aligned to now by shifting each slot by its message age."""

    in_keys = [keys.MSG_RECEIVED, keys.MSG_AGE, keys.MSG_VALID]

    def __init__(self) -> None:
        super().__init__()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        received = tensordict[keys.MSG_RECEIVED]
        mean = shift_plan(received, tensordict[keys.MSG_AGE].clamp_min(0))
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, torch.zeros_like(mean))
        return tensordict
