"""3-D U-Net blocks of the Y-Net predictor (docs/predictors.md §2.2): encoder, heatmap decoder, soft-argmax.

A 3-D transcription of the reference Y-Net (``HarshayuGirase/Human-Path-Prediction/ynet/model.py``):

- :class:`UNetEncoder3d`: stage 0 = ``Conv3d(3³)+ReLU``; every further stage = ``MaxPool`` →
  2 × ``(Conv3d(3³)+ReLU)``; one extra ``MaxPool`` at the end. Returns every stage's features
  (``len(channels) + 1`` volumes, finest first).
- :class:`UNetDecoder3d`: centre block (2 convs, doubling the coarsest width) → per level trilinear
  upsampling + ``Conv3d(3³)`` (halving the width), concatenation with the encoder skip, 2 ×
  ``(Conv3d+ReLU)``; a ``1³`` head gives one logit volume per output step. ``extra_channels`` are
  channels concatenated to *every* encoder feature (the trajectory decoder's waypoint heatmaps).
- :func:`soft_argmax3d`: softmax over all voxels of each volume, expectation of the voxel centres.

Pooling halves every axis that is at least 2 voxels long (others keep size 1) and upsampling goes
back to the exact skip size, so any grid works — the defaults (16×32×32, 4 levels) pool
exactly by 2 as in the reference; coarser grids (8×16×16) keep the same number of levels.

Volumes are ``[n, C, D, H, W]`` (D = z, H = y, W = x).

Example:
    >>> import torch
    >>> enc = UNetEncoder3d(3, (4, 8))
    >>> [tuple(f.shape[1:]) for f in enc(torch.zeros(1, 3, 4, 8, 8))]
    [(4, 4, 8, 8), (8, 2, 4, 4), (8, 1, 2, 2)]
    >>> dec = UNetDecoder3d((4, 8), (8, 4), out_channels=5)
    >>> tuple(dec(enc(torch.zeros(1, 3, 4, 8, 8))).shape)
    (1, 5, 4, 8, 8)
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import torch
import torch.nn.functional as F
from torch import nn


def _conv(c_in: int, c_out: int) -> nn.Conv3d:
    return nn.Conv3d(c_in, c_out, kernel_size=3, stride=1, padding=1)


def _double_conv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(_conv(c_in, c_out), nn.ReLU(inplace=True), _conv(c_out, c_out), nn.ReLU(inplace=True))


def pool_kernel(size: Sequence[int]) -> tuple[int, ...]:
    """Max-pool kernel (= stride) that halves every axis of at least 2 voxels and keeps size-1 axes."""
    return tuple(2 if s >= 2 else 1 for s in size)


class _Pool(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = pool_kernel(x.shape[-3:])
        return F.max_pool3d(x, kernel_size=k, stride=k)


class UNetEncoder3d(nn.Module):
    """Y-Net encoder in 3-D. ``forward(x [n, in_channels, D, H, W])`` → list of ``len(channels)+1``
    feature volumes (stage outputs, then the final pooled one; widths ``[*channels, channels[-1]]``)."""

    def __init__(self, in_channels: int, channels: Sequence[int] = (16, 32, 32, 64)) -> None:
        super().__init__()
        channels = list(channels)
        if not channels:
            raise ValueError("the encoder needs at least one stage")
        self.channels = channels
        stages = [nn.Sequential(_conv(in_channels, channels[0]), nn.ReLU(inplace=True))]
        for c_in, c_out in pairwise(channels):
            stages.append(nn.Sequential(_Pool(), _double_conv(c_in, c_out)))
        stages.append(_Pool())
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


class UNetDecoder3d(nn.Module):
    """Y-Net goal/trajectory decoder in 3-D: encoder features (finest first) → ``[n, out_channels, D, H, W]`` logits.

    Args:
        encoder_channels: the encoder's stage widths (``UNetEncoder3d.channels``).
        decoder_channels: widths of the decoder levels, coarsest first (one per encoder stage).
        out_channels: logit volumes (one per future step).
        extra_channels: channels concatenated to every encoder feature before decoding (the
            trajectory decoder's waypoint heatmaps, pooled to each scale); 0 for the goal decoder.
    """

    def __init__(
        self,
        encoder_channels: Sequence[int] = (16, 32, 32, 64),
        decoder_channels: Sequence[int] = (64, 32, 32, 16),
        out_channels: int = 16,
        extra_channels: int = 0,
    ) -> None:
        super().__init__()
        enc = [c + extra_channels for c in encoder_channels][::-1]  # coarsest first
        dec = list(decoder_channels)
        if len(dec) != len(enc):
            raise ValueError(f"decoder_channels needs one width per encoder stage ({len(enc)}), got {dec}")
        self.extra_channels = extra_channels
        centre = enc[0]
        self.center = _double_conv(centre, 2 * centre)
        up_in = [2 * centre, *dec[:-1]]
        up_out = [c // 2 for c in up_in]
        self.upsample_conv = nn.ModuleList(_conv(i, o) for i, o in zip(up_in, up_out, strict=True))
        self.decoder = nn.ModuleList(
            _double_conv(e + u, d) for e, u, d in zip(enc, up_out, dec, strict=True)
        )
        self.head = nn.Conv3d(dec[-1], out_channels, kernel_size=1)

    def forward(self, features: Sequence[torch.Tensor]) -> torch.Tensor:
        features = list(features)[::-1]
        x = self.center(features[0])
        for skip, up, block in zip(features[1:], self.upsample_conv, self.decoder, strict=True):
            x = F.interpolate(x, size=skip.shape[-3:], mode="trilinear", align_corners=False)
            x = block(torch.cat([up(x), skip], dim=1))
        return self.head(x)


def pool_to(features: Sequence[torch.Tensor], maps: torch.Tensor) -> list[torch.Tensor]:
    """Concatenate ``maps [n, c, D, H, W]`` (average-pooled to each feature's size) to every feature."""
    out = []
    for f in features:
        m = maps if tuple(f.shape[-3:]) == tuple(maps.shape[-3:]) else F.adaptive_avg_pool3d(maps, f.shape[-3:])
        out.append(torch.cat([f, m.to(f.dtype)], dim=1))
    return out


def soft_argmax3d(logits: torch.Tensor, centres: Sequence[torch.Tensor]) -> torch.Tensor:
    """Expected voxel centre under ``softmax`` over each volume.

    Args:
        logits: ``[..., D, H, W]``.
        centres: ``(x [W], y [H], z [D])`` voxel-centre coordinates along each axis.

    Returns:
        ``[..., 3]`` coordinates ``(x, y, z)``, inside the box of voxel centres.
    """
    xs, ys, zs = centres
    lead, (D, H, W) = logits.shape[:-3], logits.shape[-3:]
    prob = torch.softmax(logits.reshape(*lead, D * H * W), dim=-1).reshape(*lead, D, H, W)
    x = (prob.sum(dim=(-3, -2)) * xs).sum(-1)
    y = (prob.sum(dim=(-3, -1)) * ys).sum(-1)
    z = (prob.sum(dim=(-2, -1)) * zs).sum(-1)
    return torch.stack([x, y, z], dim=-1)
