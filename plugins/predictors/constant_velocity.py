"""``ConstantVelocity`` predictor: the floor every learned predictor must beat.

The target keeps its last sensed velocity (finite difference of its last two sensed positions):
``Ũ_j[h] = p̂_j(k) + v̂_j h ΔT``, h = 0..P-1 (sample 0 is now)::

    reads   ("target","pos_hist") [*B,H+1,3] (target frame, / S_P), ("frame","origin") [*B,3] m
    writes  ("pred","mean") [*B,P,3] m (world), ("pred","std") zeros

Example:
    >>> from swarmcast_plugins.predictors.constant_velocity import ConstantVelocity
    >>> ConstantVelocity(horizon=16).horizon
    16
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor


class ConstantVelocity(Predictor):
    """Straight-line extrapolation of the target's sensed motion."""

    in_keys = [keys.TARGET_POS_HIST, keys.FRAME_ORIGIN]

    def __init__(self, horizon: int = 16, dt: float = 0.2) -> None:
        super().__init__()
        self.horizon = horizon
        self.dt = dt

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        hist = tensordict[keys.TARGET_POS_HIST] * keys.S_P  # [*B,H+1,3] m, origin at p̂_j(k)
        vel = (hist[..., -1, :] - hist[..., -2, :]) / self.dt
        steps = torch.arange(self.horizon, dtype=hist.dtype, device=hist.device) * self.dt
        origin = tensordict[keys.FRAME_ORIGIN]
        mean = origin[..., None, :] + hist[..., -1:, :] + vel[..., None, :] * steps[:, None]
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, torch.zeros_like(mean))
        return tensordict
