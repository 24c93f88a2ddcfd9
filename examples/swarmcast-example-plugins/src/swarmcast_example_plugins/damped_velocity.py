"""``DampedVelocity`` predictor: the target keeps its sensed velocity, decaying to hover with time constant τ.

The last sensed velocity ``v̂_j`` (finite difference of the last two sensed positions) decays
exponentially, so the predicted offset saturates at ``v̂_j τ`` instead of growing without bound::

    Ũ_j[h] = p̂_j(k) + v̂_j τ (1 − exp(−h ΔT / τ)),   h = 0..P-1 (sample 0 is now)

τ → ∞ is :class:`~swarmcast_plugins.predictors.constant_velocity.ConstantVelocity`, τ → 0 is hover.
τ is one learnable scalar (``log τ``, so it stays positive) unless ``learn_tau=False``; it trains
with ``PredictionTask`` like any other predictor (the L2 or KKT loss reaches it through the mean)::

    reads   ("target","pos_hist") [*B,H+1,3] (target frame: origin p̂_j(k), / S_P),
            ("frame","origin") [*B,3] m (world)
    writes  ("damped_velocity","mean"|"std") [*B,P,3] m (its own keys: they survive inside a fusion),
            ("pred","mean") [*B,P,3] m (world), ("pred","std") [*B,P,3] m (copies)

It is probabilistic, so it can be the sensing ``prior`` of a fusion (``BayesFusion``): the std is
the buffer ``rmse`` ``[P,3]`` (m, no gradient), ``std_init`` until :meth:`DampedVelocity.calibrate`
sets it to the per-step, per-axis RMSE of its own prediction on the validation set (``PredictionTask``
calls it after every validation epoch; the buffer travels with the checkpoint).

Example:
    >>> from swarmcast_example_plugins import DampedVelocity
    >>> round(DampedVelocity(tau=2.0).tau.item(), 6)
    2.0
    >>> DampedVelocity.probabilistic, tuple(DampedVelocity().rmse.shape)
    (True, (16, 3))
"""

from __future__ import annotations

import math

import torch
from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.core.keys import NestedKey
from tensordict import TensorDictBase
from torch import nn

# DampedVelocity's own keys (m, world frame).
DV_MEAN: NestedKey = ("damped_velocity", "mean")  # [*B, P, 3] the prediction
DV_STD: NestedKey = ("damped_velocity", "std")  # [*B, P, 3] the calibrated RMSE per step and axis


class DampedVelocity(Predictor):
    """Constant velocity that decays to hover; ``tau`` (s) is learnable.

    Args:
        tau: initial time constant of the velocity decay, seconds (> 0).
        learn_tau: make ``log τ`` a parameter (True) or a fixed buffer (False).
        horizon: P predicted samples (16).
        dt: sample period ΔT of the plans and of the sensed history, seconds (0.2).
        std_init: the std (m, every step and axis) until :meth:`calibrate` (> 0: a fusion needs it).

    Loss terms: ``l2`` of its own prediction. Calibration: ``rmse`` = per-step, per-axis RMSE of the
    validation residuals ``("damped_velocity","mean") − U``.
    """

    probabilistic = True
    in_keys = [keys.TARGET_POS_HIST, keys.FRAME_ORIGIN]
    out_keys = [keys.PRED_MEAN, keys.PRED_STD, DV_MEAN, DV_STD]

    rmse: torch.Tensor

    def __init__(self, tau: float = 2.0, learn_tau: bool = True, horizon: int = 16, dt: float = 0.2,
                 std_init: float = 0.5) -> None:
        super().__init__()
        if not tau > 0:
            raise ValueError(f"DampedVelocity.tau must be > 0 seconds, got {tau}")
        if not std_init > 0:
            raise ValueError(f"DampedVelocity.std_init must be > 0 metres, got {std_init}")
        self.horizon, self.dt = horizon, dt
        log_tau = torch.tensor(math.log(tau))
        if learn_tau:
            self.log_tau = nn.Parameter(log_tau)
        else:
            self.register_buffer("log_tau", log_tau)  # saved with the state_dict either way
        self.register_buffer("rmse", torch.full((horizon, 3), float(std_init)))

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
        std = self.rmse.to(mean.dtype).expand_as(mean)
        tensordict.set(DV_MEAN, mean)
        tensordict.set(DV_STD, std)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, std)
        return tensordict

    # --- training and calibration ---------------------------------------------------------------

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        mean = outputs.get(DV_MEAN)
        return {"l2": (mean - batch.get(keys.TARGET_PLAN).to(mean.dtype)).square().mean()}

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        mean = outputs.get(DV_MEAN)
        return {"residual": (mean - batch.get(keys.TARGET_PLAN).to(mean.dtype)).detach()}

    @torch.no_grad()
    def calibrate(self, residuals: dict[str, torch.Tensor], floor: float = 1e-3) -> None:
        """``rmse`` ← ``sqrt(mean(residual²))`` per step and axis over the validation epoch, ≥ ``floor`` m."""
        res = residuals.get("residual")
        if res is None or res.numel() == 0:
            return
        rms = res.reshape(-1, *self.rmse.shape).to(self.rmse).square().mean(0).sqrt()
        self.rmse.copy_(rms.clamp_min(floor))
