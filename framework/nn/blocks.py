"""Small building blocks the learned predictors share: batch flattening, cold-start extrapolation, decoder.

- :func:`flat` / :func:`unflat`: every predictor accepts arbitrary leading batch dims ``[*B]``
  (``[B]`` in training, ``[S, N, K]`` in closed loop); the networks run on ``[n = prod(B), ...]``.
- :func:`constant_velocity_offsets`: the target-frame straight-line plan used when no previous
  prediction exists (docs/predictors.md §2.3 (i), §8 item 4).
- :class:`SeqDecoder`: context vector repeated P times → LSTM → per-step heads; with
  ``gaussian=True`` it also returns a softplus std (EG, §2.3 (iv)); with ``hidden_fc=True`` it has
  a per-step ``FC+ReLU`` before the output head (§2.1).

Example:
    >>> import torch
    >>> from swarmcast.nn.blocks import SeqDecoder, constant_velocity_offsets
    >>> hist = torch.zeros(2, 21, 3)
    >>> hist[:, -2, 0] = -0.1  # moving +x by 0.1 (scaled) per step
    >>> constant_velocity_offsets(hist, horizon=16)[0, :3, 0]
    tensor([0.0000, 0.1000, 0.2000])
    >>> mean, std = SeqDecoder(in_dim=8, hidden=16, horizon=16, gaussian=True)(torch.zeros(2, 8))
    >>> tuple(mean.shape), bool((std > 0).all())
    ((2, 16, 3), True)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn

from swarmcast.core.keys import NestedKey


def flat(td: TensorDictBase, key: NestedKey, batch_shape: torch.Size) -> torch.Tensor:
    """``td[key]`` ``[*B, *event]`` reshaped to ``[prod(B), *event]``."""
    x = td.get(key)
    return x.reshape(-1, *x.shape[len(batch_shape) :])


def unflat(x: torch.Tensor, batch_shape: torch.Size) -> torch.Tensor:
    """``[prod(B), *event]`` back to ``[*B, *event]``."""
    return x.reshape(*batch_shape, *x.shape[1:])


def constant_velocity_offsets(pos_hist: torch.Tensor, horizon: int) -> torch.Tensor:
    """Straight-line plan from the last two history samples, in the history's own frame and units.

    Args:
        pos_hist: ``[n, H+1, 3]`` positions ``k-H..k`` (target frame, /S_P).

    Returns:
        ``[n, P, 3]`` positions ``p(k) + h v`` for ``h = 0..P-1`` — plan sample 0 is at time k
        (``t_h = h ΔT``, see :mod:`swarmcast.sim.bezier`), so it starts at the current position.
    """
    last = pos_hist[:, -1]
    vel = last - pos_hist[:, -2]  # per step; left-padded histories give zero velocity
    h = torch.arange(horizon, dtype=pos_hist.dtype, device=pos_hist.device)
    return last[:, None, :] + h[None, :, None] * vel[:, None, :]


class SeqDecoder(nn.Module):
    """Repeat a context vector P times, run an LSTM, and read per-step outputs.

    Shapes: ``context [n, in_dim]`` → ``out [n, P, out_dim]`` (and ``std [n, P, out_dim]`` if
    ``gaussian``, ``softplus(·) + std_floor``, same units as ``out``; else ``None``).

    Args:
        in_dim: context width (e.g. 384 or 256).
        hidden: LSTM width and per-step FC width.
        horizon: P output steps.
        out_dim: per-step output width (3).
        hidden_fc: insert ``FC(hidden→hidden)+ReLU`` per step before the output head(s).
        gaussian: add the parallel std head (EG).
        std_floor: added to the softplus so the std never collapses (scaled units).
    """

    def __init__(
        self,
        in_dim: int,
        hidden: int = 128,
        horizon: int = 16,
        out_dim: int = 3,
        hidden_fc: bool = False,
        gaussian: bool = False,
        std_floor: float = 5e-4,
    ) -> None:
        super().__init__()
        self.horizon = horizon
        self.std_floor = std_floor
        self.lstm = nn.LSTM(in_dim, hidden, batch_first=True)
        self.fc = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU()) if hidden_fc else nn.Identity()
        self.mean_head = nn.Linear(hidden, out_dim)
        self.std_head = nn.Linear(hidden, out_dim) if gaussian else None

    def forward(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        seq = context[:, None, :].expand(-1, self.horizon, -1)
        h, _ = self.lstm(seq)
        h = self.fc(h)
        mean = self.mean_head(h)
        if self.std_head is None:
            return mean, None
        return mean, F.softplus(self.std_head(h)) + self.std_floor


@torch.no_grad()
def set_rmse_buffer(buffer: torch.Tensor, residuals: torch.Tensor, floor: float = 1e-3) -> torch.Tensor:
    """Set a ``[P, 3]`` std buffer in place to the per-step, per-axis RMSE of residuals ``[n, P, 3]`` (m),
    floored at ``floor``; returns a copy (a calibrated std for predictors without a std head)."""
    if residuals.shape[-2:] != buffer.shape:
        raise ValueError(f"residuals must be [n, {buffer.shape[0]}, {buffer.shape[1]}], got {tuple(residuals.shape)}")
    rmse = residuals.reshape(-1, *buffer.shape).to(buffer.dtype).pow(2).mean(0).sqrt()
    buffer.copy_(rmse.clamp_min(floor))
    return buffer.clone()
