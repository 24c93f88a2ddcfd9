"""``DampedVelocity`` predictor: the target keeps its sensed velocity, decaying to hover with time constant τ.

The last sensed velocity ``v̂_j`` (finite difference of the last two sensed positions) decays
exponentially, so the predicted offset saturates at ``v̂_j τ`` instead of growing without bound::

    Ũ_j[h] = p̂_j(k) + v̂_j τ (1 − exp(−h ΔT / τ)),   h = 0..P-1 (sample 0 is now)

τ → ∞ is :class:`~swarmcast_plugins.predictors.constant_velocity.ConstantVelocity`, τ → 0 is hover.
τ is one learnable scalar (``log τ``, so it stays positive) unless ``learn_tau=False``; it trains
with ``PredictionTask`` like any other predictor (the L2 or KKT loss reaches it through the mean)::

    reads   ("target","pos_hist") [*B,H+1,3] (target frame: origin p̂_j(k), / S_P),
            ("frame","origin") [*B,3] m (world)
    writes  ("pred","mean") [*B,P,3] m (world), ("pred","std") [*B,P,3] zeros (deterministic)

Example:
    >>> from swarmcast_example_plugins import DampedVelocity
    >>> round(DampedVelocity(tau=2.0).tau.item(), 6)
    2.0
"""

from __future__ import annotations

import math

import torch
from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from tensordict import TensorDictBase
from torch import nn


class DampedVelocity(Predictor):
    """Constant velocity that decays to hover; ``tau`` (s) is learnable.

    Args:
        tau: initial time constant of the velocity decay, seconds (> 0).
        learn_tau: make ``log τ`` a parameter (True) or a fixed buffer (False).
        horizon: P predicted samples (16).
        dt: sample period ΔT of the plans and of the sensed history, seconds (0.2).
    """

    in_keys = [keys.TARGET_POS_HIST, keys.FRAME_ORIGIN]

    def __init__(self, tau: float = 2.0, learn_tau: bool = True, horizon: int = 16, dt: float = 0.2) -> None:
        super().__init__()
        if not tau > 0:
            raise ValueError(f"DampedVelocity.tau must be > 0 seconds, got {tau}")
        self.horizon, self.dt = horizon, dt
        log_tau = torch.tensor(math.log(tau))
        if learn_tau:
            self.log_tau = nn.Parameter(log_tau)
        else:
            self.register_buffer("log_tau", log_tau)  # saved with the state_dict either way

    @property
    def tau(self) -> torch.Tensor:
        return self.log_tau.exp()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        hist = tensordict[keys.TARGET_POS_HIST] * keys.S_P  # [*B,H+1,3] m, origin at p̂_j(k)
        vel = (hist[..., -1, :] - hist[..., -2, :]) / self.dt  # [*B,3] m/s
        t = torch.arange(self.horizon, dtype=hist.dtype, device=hist.device) * self.dt  # [P] s
        tau = self.tau.to(hist.dtype)
        travel = tau * -torch.expm1(-t / tau)  # [P] s: ∫₀ᵗ exp(−s/τ) ds, accurate for small t/τ
        mean = tensordict[keys.FRAME_ORIGIN][..., None, :] + hist[..., -1:, :] + vel[..., None, :] * travel[:, None]
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, torch.zeros_like(mean))
        return tensordict
