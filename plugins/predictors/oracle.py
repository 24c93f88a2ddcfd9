"""``Oracle`` predictor: a neighbour's last received plan, shifted by its age (the DMPC oracle row).

With the ``Ideal`` channel every message has age 1, so this is ``shift(U_j^{k-1})`` — exactly the
information the paper's DMPC uses. A slot with no message on its link (``("message","valid")``
False: a new neighbour under graph delivery, or a broken link) is predicted at constant velocity
from what the observer senses of it, ``p̂_ij(k) + v_j h ΔT`` for samples h = 0..P-1 (sample 0 is
now), instead of a shifted zero buffer::

    reads   ("message","received") [S,N,K,P,3] m, ("message","age") [S,N,K], ("message","valid") [S,N,K],
            ("agents","neighbours") [S,N,K], ("agents","pos_measured") [S,N,3] m, ("agents","vel") [S,N,3],
            ("agents","pos_observed") [S,N,N,3] m (if present: the observer's own view of the slot)
    writes  ("pred","mean") [S,N,K,P,3] m, ("pred","std") [S,N,K,P,3] (zeros: deterministic)

Example:
    >>> from swarmcast_plugins.predictors.oracle import Oracle
    >>> Oracle().in_keys[0], Oracle().dt
    (('message', 'received'), 0.2)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.sim.bezier import shift_plan
from swarmcast.sim.comm import gather_neighbour_states


class Oracle(Predictor):
    """Previous plans, re-aligned to now by shifting each slot by its message age; constant velocity
    from the sensed state where a slot has no message. ``dt`` is the plan's sample spacing ΔT (s)."""

    in_keys = [keys.MSG_RECEIVED, keys.MSG_AGE, keys.MSG_VALID, keys.AGENT_NEIGHBOURS, keys.AGENT_POS_MEASURED,
               keys.AGENT_VEL]

    def __init__(self, dt: float = 0.2) -> None:
        super().__init__()
        if not dt > 0:
            raise ValueError(f"Oracle.dt must be > 0 seconds (the plan's sample spacing), got {dt}")
        self.dt = float(dt)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        received = tensordict[keys.MSG_RECEIVED]
        shifted = shift_plan(received, tensordict[keys.MSG_AGE].clamp_min(0))
        pos, vel = gather_neighbour_states(tensordict)  # [S,N,K,3] the observer's view
        steps = torch.arange(received.shape[-2], dtype=received.dtype, device=received.device) * self.dt
        cv = pos.to(received.dtype)[..., None, :] + vel.to(received.dtype)[..., None, :] * steps[:, None]
        mean = torch.where(tensordict[keys.MSG_VALID][..., None, None], shifted, cv)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, torch.zeros_like(mean))
        return tensordict
