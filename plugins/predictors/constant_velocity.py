"""``ConstantVelocity`` predictor: the floor every learned predictor must beat.

Each neighbour keeps its sensed velocity: ``Ũ_j[h] = p̂_j + v_j h ΔT``, h = 0..P-1 (sample 0 is now)::

    reads   ("agents","pos_measured") [S,N,3], ("agents","vel") [S,N,3], ("agents","neighbours") [S,N,K]
    writes  ("pred","mean") [S,N,K,P,3] m, ("pred","std") zeros

Example:
    >>> from swarmcast_plugins.predictors.constant_velocity import ConstantVelocity
    >>> ConstantVelocity(horizon=16).horizon
    16
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from swarmcast import keys
from swarmcast.comm import gather_neighbour_states
from swarmcast.interfaces import Predictor


class ConstantVelocity(Predictor):
    """Straight-line extrapolation of each neighbour's sensed state."""

    in_keys = [keys.AGENT_POS_MEASURED, keys.AGENT_VEL, keys.AGENT_NEIGHBOURS]

    def __init__(self, horizon: int = 16, dt: float = 0.2) -> None:
        super().__init__()
        self.horizon = horizon
        self.dt = dt

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pos, vel = gather_neighbour_states(tensordict)  # [S,N,K,3]
        steps = torch.arange(self.horizon, dtype=pos.dtype, device=pos.device) * self.dt
        mean = pos[..., None, :] + vel[..., None, :] * steps[:, None]
        valid = tensordict[keys.AGENT_NEIGHBOURS] >= 0
        mean = torch.where(valid[..., None, None], mean, 0.0)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, torch.zeros_like(mean))
        return tensordict
