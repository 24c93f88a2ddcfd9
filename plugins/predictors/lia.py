"""``LIA`` predictor (Zhu et al., RA-L 2021; docs/predictors.md §2.1): sensing-only, sees the whole swarm.

LSTM encoder over j's own velocities (query), one shared LSTM over every other UAV's relative
position + velocity history, one FC per obstacle; the per-object vectors are max-pooled over objects
(masked), concatenated with the query, repeated P times and decoded by an LSTM into per-step
velocities, integrated from p̂_j(k). LIA is deterministic: its std is a per-step, per-axis validation
RMSE held in the buffer ``rmse`` (set by :meth:`LIA.calibrate` from validation residuals)::

    reads   ("frame","origin") [*B,3] m world, ("target","pos_hist") [*B,H+1,3] target frame (/S_P),
            ("swarm","pos_hist") [*B,H+1,13,3] target frame (/S_P), ("swarm","mask") [*B,13] bool,
            ("obstacles","params") [*B,2,6] (/S_P), ("context","goal") [*B,3] (use_goal only)
    writes  ("lia","mean") [*B,P,3] m world, ("pred","mean") (a copy),
            ("pred","std") [*B,P,3] m (buffer, no gradient)

Positions: ``u(k+h) = p̂_j(k) + ΔT Σ_{s≤h} v_s`` for h = 0..P-1, ``v_s = S_V · (network output)``.
Parameters: 353,155 (+512 with use_goal=True).

Example:
    >>> from swarmcast_plugins.predictors.lia import LIA
    >>> sum(p.numel() for p in LIA().parameters())
    353155
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.core.keys import NestedKey
from swarmcast.nn.blocks import SeqDecoder, flat, set_rmse_buffer, unflat
from swarmcast.nn.losses import l2

LIA_MEAN: NestedKey = ("lia", "mean")  # [*B, P, 3] m world, LIA's own prediction (survives a fusion)

_BASE_IN_KEYS: tuple[NestedKey, ...] = (
    keys.FRAME_ORIGIN,
    keys.TARGET_POS_HIST,
    keys.SWARM_POS_HIST,
    keys.SWARM_MASK,
    keys.OBSTACLE_PARAMS,
)


class LIA(Predictor):
    """LSTM encoder–decoder with max-pooled interaction over other UAVs and obstacles.

    Args:
        hidden: width of every LSTM and FC layer (128).
        history: H velocity samples (20; the history holds H+1 positions).
        horizon: P output steps (16).
        dt: ΔT between samples, s (0.2).
        obstacle_features: numbers per obstacle (3 centre + 3 semi-axes).
        use_goal: add ``("context","goal")`` as one more pooled object (FC(3→hidden)+ReLU;
            docs/predictors.md §8 item 6).
        std_init: initial std buffer value, metres, until :meth:`estimate_std` is called.
    """

    # The std is a calibrated (validation RMSE) constant, so downstream fusion may use it.
    probabilistic = True
    in_keys = _BASE_IN_KEYS
    out_keys = (keys.PRED_MEAN, keys.PRED_STD, LIA_MEAN)

    rmse: torch.Tensor

    def __init__(
        self,
        hidden: int = 128,
        history: int = 20,
        horizon: int = 16,
        dt: float = 0.2,
        obstacle_features: int = 6,
        use_goal: bool = False,
        std_init: float = 0.5,
    ) -> None:
        super().__init__()
        self.hidden, self.history, self.horizon, self.dt = hidden, history, horizon, dt
        self.use_goal = use_goal
        if use_goal:
            self.in_keys = [*_BASE_IN_KEYS, keys.CONTEXT_GOAL]
        self.query_lstm = nn.LSTM(3, hidden, batch_first=True)
        self.other_lstm = nn.LSTM(6, hidden, batch_first=True)
        self.obstacle_fc = nn.Sequential(nn.Linear(obstacle_features, hidden), nn.ReLU())
        self.goal_fc = nn.Sequential(nn.Linear(3, hidden), nn.ReLU()) if use_goal else None
        self.decoder = SeqDecoder(2 * hidden, hidden, horizon, 3, hidden_fc=True, gaussian=False)
        self.register_buffer("rmse", torch.full((horizon, 3), float(std_init)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        origin = tensordict.get(keys.FRAME_ORIGIN)
        batch_shape = origin.shape[:-1]
        n = batch_shape.numel()
        # Positions are /S_P per step; velocities enter the networks as (m/s) / S_V.
        to_vel = keys.S_P / (self.dt * keys.S_V)
        hist = flat(tensordict, keys.TARGET_POS_HIST, batch_shape)  # [n, H+1, 3]
        v_target = (hist[:, 1:] - hist[:, :-1]) * to_vel  # [n, H, 3]
        _, (h_q, _) = self.query_lstm(v_target)
        q = h_q[-1]

        swarm = flat(tensordict, keys.SWARM_POS_HIST, batch_shape)  # [n, H+1, M, 3]
        mask = flat(tensordict, keys.SWARM_MASK, batch_shape).bool()  # [n, M]
        n_others, steps = swarm.shape[-2], swarm.shape[1] - 1
        # Padded slots may hold garbage/NaN: zero them before the LSTM, exclude them from the max.
        swarm = torch.where(
            mask[:, None, :, None], swarm, torch.zeros((), dtype=swarm.dtype, device=swarm.device)
        )
        rel_pos = swarm[:, 1:] - hist[:, 1:, None]  # relative to j at every history step
        rel_vel = (swarm[:, 1:] - swarm[:, :-1]) * to_vel - v_target[:, :, None]
        seq = torch.cat([rel_pos, rel_vel], dim=-1).permute(0, 2, 1, 3).reshape(n * n_others, steps, 6)
        # Only the real UAVs go through the LSTM (padded slots are excluded from the max below anyway).
        real = torch.nonzero(mask.reshape(-1)).flatten()
        others = seq.new_zeros(n * n_others, self.hidden)
        if real.numel():
            _, (h_o, _) = self.other_lstm(seq[real])
            others = others.index_put((real,), h_o[-1])
        others = others.reshape(n, n_others, self.hidden)

        objects = [others, self.obstacle_fc(flat(tensordict, keys.OBSTACLE_PARAMS, batch_shape))]
        masks = [mask, torch.ones(objects[1].shape[:2], dtype=torch.bool, device=mask.device)]
        if self.goal_fc is not None:
            objects.append(self.goal_fc(flat(tensordict, keys.CONTEXT_GOAL, batch_shape))[:, None])
            masks.append(torch.ones(n, 1, dtype=torch.bool, device=mask.device))
        obj, obj_mask = torch.cat(objects, dim=1), torch.cat(masks, dim=1)
        pooled = obj.masked_fill(~obj_mask[..., None], float("-inf")).amax(dim=1)
        pooled = torch.where(torch.isfinite(pooled), pooled, torch.zeros_like(pooled))  # no objects at all

        vel, _ = self.decoder(torch.cat([q, pooled], dim=-1))  # [n, P, 3] in units of S_V
        offset = self.dt * keys.S_V * vel.cumsum(dim=1)  # metres
        mean = origin[..., None, :] + unflat(offset, batch_shape)
        std = self.rmse.to(mean.dtype).expand(*batch_shape, self.horizon, 3)
        tensordict.set(LIA_MEAN, mean)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, std)
        return tensordict

    def estimate_std(self, residuals: torch.Tensor, floor: float = 1e-3) -> torch.Tensor:
        """Set the std buffer to the per-step, per-axis RMSE of residuals ``[n, P, 3]`` (m); returns it."""
        return set_rmse_buffer(self.rmse, residuals, floor)

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return {"l2": l2(outputs.get(LIA_MEAN), batch.get(keys.TARGET_PLAN))}

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return {"prediction": (outputs.get(LIA_MEAN) - batch.get(keys.TARGET_PLAN)).detach()}

    def calibrate(self, residuals: dict[str, torch.Tensor]) -> None:
        if "prediction" in residuals:
            self.estimate_std(residuals["prediction"].to(self.rmse.device))
